"""Bad or extreme input, as a careless or hostile user gives it: no negative or NaN pixel, no lost
input, no unbounded run, and one line that names what is wrong."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from skytool.clouds.procedural import make_clouds
from skytool.geometry import LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.render.cloudy import render_cloudy
from skytool.render.envmap import render_sky
from skytool.render.volume.render import CloudSettings
from skytool.sky import make_sky
from skytool.sky.colour import LUMA, into_gamut
from skytool.sky.sun_disc import disc_samples

SKYTOOL = [sys.executable, "-m", "skytool"]


def _run(args: list[str], cwd: Path | None = None, **kw) -> subprocess.CompletedProcess:
    """The real command line (main(): one-line errors, exit codes), as a user runs it."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([*SKYTOOL, *args], cwd=cwd, env=env, capture_output=True, text=True, check=False, **kw)


# -- no negative and no NaN pixel ----------------------------------------------------------------------
LOW_SUNS = (0.0, 0.3, 1.0, 2.0, 3.0)


def _states():
    for model, e, t, a in itertools.product(
        ("hosek", "preetham"), LOW_SUNS, (1.0, 2.0, 3.0, 6.0, 10.0), (0.0, 0.5, 1.0)
    ):
        if model == "preetham" and t < 2.0:
            continue
        yield model, e, t, a


def test_clear_skies_at_a_low_sun_have_no_negative_or_nan_value():
    count = 0
    for model, e, t, a in _states():
        sky = make_sky(model, turbidity=t, albedo=a, sun_elevation_deg=e)
        for ground in ("black", "lambert"):
            r = render_sky(sky, LatLong(64), sun_from_angles(e, 120.0), ground=ground)
            assert np.all(np.isfinite(r.pixels)) and r.pixels.min() >= 0.0, (model, e, t, a, ground)
            assert min(r.metadata.get("sun_dni_rgb", [0.0])) >= 0.0, (model, e, t, a)
            count += 1
    assert count == 270  # (hosek 5 x 5 x 3 + preetham 5 x 4 x 3 states) x 2 grounds


def test_cloudy_skies_at_a_low_sun_have_no_negative_or_nan_value():
    volumes = [make_clouds("cumulus", coverage=0.5, extent=6000.0, voxel=200.0, seed=1),
               make_clouds("cirrus", coverage=0.6, extent=20000.0, voxel=800.0, seed=1)]  # fmt: skip
    count = 0
    for model, e, t, a in _states():
        if t not in (1.0, 3.0, 10.0) or a == 0.5 or e == 2.0:
            continue
        sky = make_sky(model, turbidity=t, albedo=a, sun_elevation_deg=e)
        r = render_cloudy(sky, LatLong(32), sun_from_angles(e, 120.0), volumes, CloudSettings(spp=2), ground="lambert")
        assert np.all(np.isfinite(r.pixels)) and r.pixels.min() >= 0.0, (model, e, t, a)
        count += 1
    assert count == 40


def test_the_disc_at_the_horizon_keeps_its_luminance_and_loses_its_negative_blue():
    from skytool.geometry.frames import sun_direction
    from skytool.sky.hosek_wilkie2012 import solar_band_to_rgb, solar_direct_spectral

    d = disc_samples(sun_direction(0.3, 180.0), 1.0, 1.0)
    assert d.radiance.min() >= 0.0 and d.irradiance.min() >= 0.0
    theta = np.arccos(np.clip(d.directions[:, 2], -1, 1))
    gamma = np.arccos(np.clip(d.directions @ sun_direction(0.3, 180.0), -1, 1))
    raw = solar_direct_spectral(1.0, np.pi / 2 - theta, gamma) @ solar_band_to_rgb()
    assert raw.min() < 0.0  # the spectrum itself is outside the sRGB gamut there
    np.testing.assert_allclose(d.radiance @ LUMA, raw @ LUMA, rtol=1e-5)


def test_into_gamut_keeps_luminance_and_leaves_gamut_colours_alone():
    rgb = np.array([[1.0, 0.5, 0.25], [3.0, 1.0, -0.5], [-1.0, -1.0, -1.0], [0.0, 0.0, 0.0]])
    out = into_gamut(rgb)
    assert out.min() >= 0.0
    np.testing.assert_array_equal(out[0], rgb[0])
    np.testing.assert_allclose(out[1] @ LUMA, rgb[1] @ LUMA, rtol=1e-6)
    assert out[1][2] == pytest.approx(0.0, abs=1e-12) and np.all(out[2:] == 0.0)


# -- options and messages ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["render-envmap", "--sun-elevation", "nan", "-o", "x.exr"], "--sun-elevation"),
        (["render-envmap", "--sun-elevation", "30", "--turbidity", "inf", "-o", "x.exr"], "--turbidity"),
        (
            [
                "render-envmap",
                "--sun-elevation",
                "30",
                "--projection",
                "fisheye",
                "--fisheye-rotation",
                "nan",
                "-o",
                "x.exr",
            ],
            "--fisheye-rotation",
        ),
        (["make-clouds", "--base", "nan", "-o", "c.npz"], "--base"),
        (["make-clouds", "--base", "inf", "-o", "c.npz"], "--base"),
        (["render-envmap", "--time", "2026-06-21T12:00+02:00", "--lat", "nan", "--lon", "0", "-o", "x.exr"], "--lat"),
    ],
)
def test_non_finite_numbers_are_refused_by_their_option(tmp_path, args, option):
    done = _run(args, cwd=tmp_path)
    assert done.returncode == 2 and option in done.stderr, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not list(tmp_path.iterdir())


def test_a_scene_with_a_nan_rotation_names_the_setting(tmp_path):
    (tmp_path / "s.toml").write_text(
        "[sun]\nelevation = 30.0\n[render]\nprojection = 'fisheye'\nfisheye_rotation = nan\n"
    )
    done = _run(["render-envmap", "--scene", "s.toml", "-o", "x.exr"], cwd=tmp_path)
    assert done.returncode == 2 and "fisheye-rotation" in done.stderr and not (tmp_path / "x.exr").exists()


def test_a_value_just_out_of_range_is_reported_as_given(tmp_path):
    done = _run(["render-envmap", "--sun-elevation", "90.0000001", "-o", "x.exr"], cwd=tmp_path)
    assert done.returncode == 2 and "90.0000001" in done.stderr and "got 90\n" not in done.stderr


def test_usage_errors_are_one_line(tmp_path):
    for args in (["render-envmap", "--bogus"], ["render-envmap", "--sun-elevation", "30"], ["classify"], ["nosuch"]):
        done = _run(args, cwd=tmp_path)
        assert done.returncode == 2, (args, done.stderr)
        assert len(done.stderr.strip().splitlines()) == 1 and done.stderr.startswith("Error: "), done.stderr
