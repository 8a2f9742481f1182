"""The fixes of the house issue: file modes, output folders, strict JSON, one name per option,
suffix-aware --model, misspelt subcommands, the preview command and one exposure for a series."""

from __future__ import annotations

import json
import math
import os
import stat

import numpy as np
import pytest
from conftest import invoke

from skytool.io.jsonout import dumps


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_outputs_get_the_umask_mode_not_0600(tmp_path, runner):
    old = os.umask(0o022)
    try:
        out = tmp_path / "sky.exr"
        result = invoke(runner, ["render-envmap", "--sun-elevation", "30", "--width", "32", "-o", str(out)])
        assert result.exit_code == 0, result.output
        assert _mode(out) == 0o644
        os.umask(0o077)
        result = invoke(runner, ["render-envmap", "--sun-elevation", "30", "--width", "32", "-o", str(out)])
        assert _mode(out) == 0o600
    finally:
        os.umask(old)


def test_a_missing_output_folder_is_refused_not_created(tmp_path, runner):
    out = tmp_path / "missing" / "sky.exr"
    result = invoke(runner, ["render-envmap", "--sun-elevation", "30", "--width", "32", "-o", str(out)])
    assert result.exit_code == 1 and "does not exist" in result.output
    assert not out.parent.exists()
    result = invoke(runner, ["make-clouds", "--type", "cirrus", "-o", str(tmp_path / "no" / "c.npz")])
    assert result.exit_code == 1 and not (tmp_path / "no").exists()


def test_an_unwritable_folder_is_one_line_not_a_traceback(tmp_path, runner):
    result = invoke(runner, ["render-envmap", "--sun-elevation", "30", "--width", "32", "-o", "/proc/a.exr"])
    assert result.exit_code == 1
    assert "Traceback" not in result.output and "/proc" in result.output


def test_strict_json_has_no_nan_or_infinity():
    text = dumps({"a": math.nan, "b": [1.0, math.inf, -math.inf], "c": np.float32(np.nan), "d": np.arange(2)})
    assert json.loads(text) == {"a": None, "b": [1.0, None, None], "c": None, "d": [0, 1]}
    assert "NaN" not in text and "Infinity" not in text


@pytest.mark.parametrize(
    ("model", "words"),
    [("model.onx", "not a sky model"), ("photo.jpg", "not a sky model"), ("hoseck", "not a model name")],
)
def test_model_errors_know_the_suffix(tmp_path, runner, model, words):
    result = invoke(runner, ["render-envmap", "--model", model, "--sun-elevation", "30", "-o", str(tmp_path / "a.exr")])
    assert result.exit_code == 2 and words in result.output and ".onnx" in result.output


def test_a_missing_neural_model_file_is_named(tmp_path, runner):
    missing = tmp_path / "none.onnx"
    result = invoke(runner, ["render-envmap", "--model", str(missing), "--sun-elevation", "30", "-o", "a.exr"])
    assert result.exit_code == 2 and "no such file" in result.output


def test_misspelt_subcommands_are_errors(runner):
    result = invoke(runner, ["classify", "fitt", "x.exr"])
    assert result.exit_code == 2 and "did you mean 'fit'" in result.output
    result = invoke(runner, ["rendr-envmap"])
    assert result.exit_code == 2 and "render-envmap" in result.output


def test_samples_is_the_old_name_of_spp(tmp_path, runner):
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    base = ["render-envmap", "--sun-elevation", "30", "--width", "32"]
    assert invoke(runner, [*base, "--spp", "4", "-o", str(a)]).exit_code == 0
    with pytest.warns(UserWarning, match="--spp"):
        assert invoke(runner, [*base, "--samples", "4", "-o", str(b)]).exit_code == 0
    from skytool.io.exr import read_image

    assert np.array_equal(read_image(str(a)).pixels, read_image(str(b)).pixels)
    assert invoke(runner, [*base, "--samples", "4", "--spp", "4", "-o", str(b)]).exit_code == 2


def test_preview_command_and_exposure(tmp_path, runner):
    sky = tmp_path / "sky.exr"
    assert invoke(runner, ["render-envmap", "--sun-elevation", "30", "--width", "64", "-o", str(sky)]).exit_code == 0
    result = invoke(runner, ["preview", str(sky), "-o", str(tmp_path / "p.png"), "--exposure", "-2"])
    assert result.exit_code == 0 and "-2.000 EV" in result.output
    from skytool.io.exr import read_image

    png = read_image(str(tmp_path / "p.png")).pixels
    assert png.shape[:2] == (32, 64) and png.max() > 0
    assert invoke(runner, ["preview", str(sky), "-o", str(tmp_path / "p.jpg")]).exit_code == 2


def test_exposure_series_gives_every_preview_one_exposure(tmp_path, runner):
    times = "2026-06-21T06:00+03:00/2026-06-21T12:00+03:00/PT3H"
    args = ["render-envmap", "--time", times, "--lat", "30", "--lon", "31", "--width", "32"]
    out, prev = str(tmp_path / "s_#.exr"), str(tmp_path / "s_#.png")
    result = invoke(runner, [*args, "-o", out, "--preview", prev, "--exposure", "series"])
    assert result.exit_code == 0, result.output
    from skytool.io.exr import read_image

    evs = {read_image(str(tmp_path / f"s_{k}.exr")).metadata["preview_exposure_ev"] for k in range(3)}
    assert len(evs) == 1
    result = invoke(runner, [*args, "-o", out, "--preview", prev])
    evs = {read_image(str(tmp_path / f"s_{k}.exr")).metadata["preview_exposure_ev"] for k in range(3)}
    assert len(evs) == 3  # auto: each frame its own
    assert invoke(runner, [*args, "-o", out, "--exposure", "series"]).exit_code == 2  # series needs --preview


def test_label_previews_carry_the_legend():
    from skytool.classify.output import LEGEND, PALETTE, legend_strip

    strip = legend_strip(720)
    assert strip.shape == (18, 720, 3) and strip.dtype == np.uint8
    colours = {tuple(c) for c in strip.reshape(-1, 3)}
    assert all(tuple(rgb) in colours for rgb in PALETTE.values())
    assert [name for name, _ in LEGEND] == ["clear", "cumulus", "stratocumulus", "cirrus", "overcast", "masked"]
    # the names are drawn: pixels that are neither the background nor a swatch's colour
    known = np.array([(40, 40, 40), *PALETTE.values()])

    def text_pixels(img):
        return int((~(img.reshape(-1, 1, 3) == known[None]).all(axis=2).any(axis=1)).sum())

    assert text_pixels(strip) > 200
    assert text_pixels(legend_strip(60)) == 0  # too narrow for the names: the swatches alone
