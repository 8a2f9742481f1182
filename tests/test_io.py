"""EXR/HDR and NPZ artefact I/O: round trips, self-description, and refusal of bad files."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from skytool.errors import ArtefactError, ParameterError, SkytoolError
from skytool.io.artefacts import read_header, read_npz, write_npz
from skytool.io.exr import read_image, write_exr
from skytool.io.metadata import SCHEMA_VERSIONS, provenance


def _img(h=8, w=16, seed=0):
    return np.random.default_rng(seed).uniform(0, 1e5, (h, w, 3)).astype(np.float32)


def test_exr_round_trip_is_exact_and_carries_metadata(tmp_path):
    px = _img()
    meta = provenance("envmap", model="hosek", model_params={"turbidity": 3.0}, sun_elevation_deg=30.0, samples=1)
    path = tmp_path / "a.exr"
    write_exr(path, px, meta)
    img = read_image(path, expected_kind="envmap")
    np.testing.assert_array_equal(img.pixels, px)
    assert img.channels == ["R", "G", "B"]
    assert img.metadata["model_params"] == {"turbidity": 3.0}
    assert img.metadata["schema_version"] == SCHEMA_VERSIONS["envmap"]
    assert img.metadata["sun_elevation_deg"] == 30.0
    assert "command" in img.metadata and "skytool_version" in img.metadata
    assert not list(tmp_path.glob(".*tmp*")), "temporary file left behind"


def test_non_contiguous_input_is_written_correctly(tmp_path):
    px = _img(8, 32)[:, ::2]
    assert not px.flags.c_contiguous
    write_exr(tmp_path / "b.exr", px, {})
    np.testing.assert_array_equal(read_image(tmp_path / "b.exr").pixels, px)


def test_half_overflow_is_a_clear_error_unless_clamped(tmp_path):
    px = _img()
    px[0, 0, 0] = 1e6
    target = tmp_path / "h.exr"
    with pytest.raises(ParameterError) as err:
        write_exr(target, px, {}, half=True)
    assert err.value.param == "half" and "65504" in err.value.message
    assert not target.exists() and not os.listdir(tmp_path)
    write_exr(target, px, {}, half=True, clamp_half=True)
    back = read_image(target).pixels
    assert back.max() == 65504.0 and np.isfinite(back).all()


def test_half_without_overflow_is_close(tmp_path):
    px = _img() / 10
    write_exr(tmp_path / "h.exr", px, {}, half=True)
    np.testing.assert_allclose(read_image(tmp_path / "h.exr").pixels, px, rtol=1e-3)


def test_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "keep.exr"
    write_exr(target, _img(), {"kind": "envmap"})
    before = target.read_bytes()
    with pytest.raises(ValueError):
        write_exr(target, np.zeros((2, 2, 2, 2)), {})
    assert target.read_bytes() == before


def test_write_into_missing_folder(tmp_path):
    with pytest.raises(SkytoolError, match="does not exist"):
        write_exr(tmp_path / "nope" / "a.exr", _img(), {})


def test_truncated_foreign_and_missing_files_give_one_line_errors(tmp_path):
    good = tmp_path / "good.exr"
    write_exr(good, _img(64, 128), {})
    data = good.read_bytes()
    (tmp_path / "trunc.exr").write_bytes(data[: len(data) // 2])
    (tmp_path / "text.exr").write_text("this is not an image\n")
    for name in ("trunc.exr", "text.exr", "missing.exr"):
        with pytest.raises(ArtefactError) as err:
            read_image(tmp_path / name)
        msg = str(err.value)
        assert name in msg and "\n" not in msg


def test_wrong_kind_is_refused(tmp_path):
    write_exr(tmp_path / "x.exr", _img(), provenance("labels"))
    with pytest.raises(ArtefactError, match="is a skytool labels, expected a envmap"):
        read_image(tmp_path / "x.exr", expected_kind="envmap")
    write_exr(tmp_path / "y.exr", _img(), {})
    with pytest.raises(ArtefactError, match="not a skytool artefact"):
        read_image(tmp_path / "y.exr", expected_kind="envmap")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_input_pixels_are_refused_and_counted(tmp_path, bad):
    px = _img()
    px[1, 2, 0] = bad
    px[3, 4, 2] = bad
    write_exr(tmp_path / "n.exr", px, {})
    with pytest.raises(ArtefactError, match="2 pixel values are NaN or Inf"):
        read_image(tmp_path / "n.exr")
    img = read_image(tmp_path / "n.exr", allow_nonfinite=True)
    assert np.count_nonzero(~np.isfinite(img.pixels)) == 2


def test_reads_a_real_radiance_hdr_capture():
    path = Path(__file__).resolve().parents[1] / "data_samples" / "kloofendal_48d_partly_cloudy_puresky_1k.hdr"
    img = read_image(path)
    assert (img.height, img.width, img.pixels.shape[2]) == (512, 1024, 3)
    assert img.metadata == {} and not img.low_dynamic_range
    assert img.pixels.max() > 1.0  # high dynamic range


def test_npz_round_trip_and_refusals(tmp_path):
    path = tmp_path / "m.npz"
    header = write_npz(path, "sky-model", {"w": np.arange(6.0).reshape(2, 3)}, units="W m-2 sr-1 nm-1")
    got_header, arrays = read_npz(path, "sky-model")
    assert got_header == header and got_header["units"] == "W m-2 sr-1 nm-1"
    np.testing.assert_array_equal(arrays["w"], np.arange(6.0).reshape(2, 3))
    assert read_header(path)["kind"] == "sky-model"
    with pytest.raises(ArtefactError, match="is a skytool sky-model, expected a clouds"):
        read_npz(path, "clouds")
    data = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    (tmp_path / "text.npz").write_text("hello")
    for name in ("trunc.npz", "foreign.npz", "text.npz", "missing.npz"):
        with pytest.raises(ArtefactError) as err:
            read_npz(tmp_path / name, "sky-model")
        assert name in str(err.value) and "\n" not in str(err.value)


def test_npz_newer_schema_is_refused(tmp_path):
    path = tmp_path / "future.npz"
    header = provenance("clouds")
    header["schema_version"] = 99
    np.savez(path, __skytool__=np.array(json.dumps(header)))
    with pytest.raises(ArtefactError, match="schema version 99 is not supported"):
        read_npz(path, "clouds")


def test_npz_refuses_object_arrays(tmp_path):
    with pytest.raises(TypeError):
        write_npz(tmp_path / "o.npz", "labels", {"x": np.array([{}, 1], dtype=object)})
