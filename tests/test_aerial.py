"""Aerial perspective: the air between the camera and the clouds (skytool.render.volume.aerial)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from skytool.clouds.types import TYPES
from skytool.clouds.volume import CloudVolume
from skytool.geometry import LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.render.volume.aerial import aerial_terms
from skytool.render.volume.packing import H_AEROSOL, H_RAYLEIGH, sun_vector
from skytool.render.volume.render import CloudSettings, render_clouds
from skytool.render.volume.tracking import R_EARTH

REPO = Path(__file__).resolve().parents[1]


def _row(turbidity: float = 3.0) -> np.ndarray:
    return sun_vector(sun_from_angles(40.0, 120.0), np.ones(3), turbidity, True)


def _taus(row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from skytool.render.volume.columns import SUN_TAU_A, SUN_TAU_R

    return row[SUN_TAU_R : SUN_TAU_R + 3], row[SUN_TAU_A : SUN_TAU_A + 3]


def _slant_depth(elevation_deg: float, s: float, row: np.ndarray, n: int = 200_001) -> np.ndarray:
    """An independent optical depth: the trapezoid rule on a fine grid along the ray over the sphere."""
    tau_r, tau_a = _taus(row)
    e = math.radians(elevation_deg)
    t = np.linspace(0.0, s, n)
    h = np.hypot(t * math.cos(e), R_EARTH + t * math.sin(e)) - R_EARTH
    out = np.zeros(3)
    for tau, scale in ((tau_r, H_RAYLEIGH), (tau_a, H_AEROSOL)):
        out += tau / scale * np.trapezoid(np.exp(-h / scale), t)
    return out


@pytest.mark.parametrize("elevation", [90.0, 30.0, 5.0, 0.5, 0.0])
@pytest.mark.parametrize("distance", [500.0, 4000.0, 30_000.0])
def test_the_air_between_camera_and_cloud_is_the_optical_depth_along_the_ray(elevation, distance):
    row = _row()
    e = math.radians(elevation)
    d = np.array([[math.cos(e), 0.0, math.sin(e)]])
    transmit, held = aerial_terms(d, np.array([distance]), row, 0.0)
    np.testing.assert_allclose(transmit[0], np.exp(-_slant_depth(elevation, distance, row)), rtol=1e-5)
    # Straight up, the integral is closed-form: tau (1 - exp(-s / H)) for each component.
    if elevation == 90.0:
        tau_r, tau_a = _taus(row)
        depth = tau_r * -np.expm1(-distance / H_RAYLEIGH) + tau_a * -np.expm1(-distance / H_AEROSOL)
        np.testing.assert_allclose(transmit[0], np.exp(-depth), rtol=1e-6)
    assert np.all((held >= 0) & (held <= 1)) and np.all(transmit < 1)
    # Blue is scattered more than red: less of it passes, and the air in front holds more of the sky's.
    assert transmit[0, 2] < transmit[0, 0]


def test_the_whole_line_of_sight_holds_all_the_sky_and_the_horizon_its_chapman_depth():
    row = _row()
    tau_r, tau_a = _taus(row)
    d = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    transmit, held = aerial_terms(d, np.array([5.0e6, 5.0e6]), row, 0.0)
    np.testing.assert_allclose(held, 1.0, atol=1e-9)
    # Straight up the whole atmosphere is the vertical optical depth; along the horizon, the Chapman
    # grazing-incidence depth tau sqrt(pi R / (2 H)) of each exponential component (H << R).
    np.testing.assert_allclose(-np.log(transmit[1]), tau_r + tau_a, rtol=1e-5)
    grazing = [math.sqrt(math.pi * R_EARTH / (2 * h)) for h in (H_RAYLEIGH, H_AEROSOL)]
    chapman = tau_r * grazing[0] + tau_a * grazing[1]
    np.testing.assert_allclose(-np.log(transmit[0]), chapman, rtol=0.01)


def test_no_distance_no_air_and_clearer_air_passes_more():
    d = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, math.sqrt(0.75)]])
    transmit, held = aerial_terms(d, np.zeros(2), _row(), 1.0)
    np.testing.assert_allclose(transmit, 1.0)
    np.testing.assert_allclose(held, 0.0)
    hazy, _ = aerial_terms(d, np.full(2, 10_000.0), _row(6.0), 1.0)
    clear, _ = aerial_terms(d, np.full(2, 10_000.0), _row(2.0), 1.0)
    assert np.all(clear > hazy)


def test_a_far_cloud_is_dimmed_by_the_air_and_takes_the_air_light_in_front_of_it():
    """The composite: the clouds' light times the air's transmittance to them, plus the share of the
    clear sky's light that the air in front holds, from optical depths integrated independently here.
    The tracer's random streams do not depend on the switch, so the two renders share every path; a
    far cloud's contrast against the sky falls (Koschmieder)."""
    proj = LatLong(256)
    sun = sun_from_angles(30.0, 90.0)
    # A thick slab 1.0-1.6 km up, 10-25 km away to the north: it fills the sky 2-9 deg up.
    ext = np.full((4, 8, 8), 0.02, np.float32)
    volume = CloudVolume(ext, np.zeros(ext.shape, np.uint8), (-20_000.0, 10_000.0, 1000.0), (5000.0, 1875.0, 150.0),
                         [TYPES["cumulus"].optics()])  # fmt: skip
    clear = np.full((proj.height, proj.width, 3), 0.05, dtype=np.float32)
    table = np.full((64, 256, 3), 0.05)
    renders = {}
    for aerial in (False, True):
        renders[aerial] = render_clouds(clear, proj, [volume], table, sun, np.full(3, 1.0), 3.0, 0.0,
                                        CloudSettings(spp=4, seed=3, aerial=aerial))  # fmt: skip
    # The air light can come from a sky other than the one behind the clouds (the reconstruction's is
    # the capture's clear sky beside them).
    half = render_clouds(clear, proj, [volume], table, sun, np.full(3, 1.0), 3.0, 0.0,
                         CloudSettings(spp=4, seed=3), air=0.5 * clear)  # fmt: skip
    air, bare = renders[True], renders[False]
    assert "aerial_perspective" in air.effects and "aerial_perspective" not in bare.effects
    np.testing.assert_array_equal(air.transmittance, bare.transmittance)
    cloud = (bare.transmittance < 0.5) & (bare.distance > 0)
    assert cloud.sum() > 20
    theta, _, _ = proj.angles()
    theta = np.broadcast_to(theta, cloud.shape)
    row = _row()
    for y, x in np.argwhere(cloud)[:: max(1, int(cloud.sum()) // 12)]:
        elevation = 90.0 - math.degrees(theta[y, x])
        through = np.exp(-_slant_depth(elevation, float(bare.distance[y, x]), row, n=20_001))
        whole = np.exp(-_slant_depth(elevation, 600_000.0, row, n=400_001))
        held = (1.0 - through) / (1.0 - whole)
        tr, c = float(bare.transmittance[y, x]), clear[y, x].astype(np.float64)
        scattered = bare.pixels[y, x] - tr * c
        expected = through * scattered + ((1.0 - tr) * held + tr) * c
        np.testing.assert_allclose(air.pixels[y, x], expected, rtol=2e-3)
        np.testing.assert_allclose(half.pixels[y, x], expected - 0.5 * (1.0 - tr) * held * c, rtol=2e-3)
        assert np.all(np.abs(air.pixels[y, x] - c) < np.abs(bare.pixels[y, x] - c))
        assert np.all(through < 0.8)  # the test is in haze that matters


def test_a_reconstruction_renders_the_air_that_its_image_holds(tmp_path):
    """A photograph always holds the air in front of its clouds; a skytool render holds it where its
    effects say so, and the reconstruction's renders follow (an option overrides)."""
    from skytool.photo.image import load_sky_image
    from skytool.reconstruct.pipeline import air_in_image
    from skytool.render.cloudy import render_cloudy
    from skytool.render.envmap import write_envmap
    from skytool.sky import make_sky

    sun = sun_from_angles(30.0, 90.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.2, sun_elevation_deg=30.0)
    ext = np.full((2, 4, 4), 0.02, np.float32)
    volume = CloudVolume(ext, np.zeros(ext.shape, np.uint8), (-2000.0, -2000.0, 1000.0), (1000.0, 1000.0, 200.0),
                         [TYPES["cumulus"].optics()])  # fmt: skip
    seen = {}
    for aerial in (True, False):
        result = render_cloudy(sky, LatLong(32), sun, [volume], CloudSettings(spp=1, aerial=aerial))
        path = tmp_path / f"air_{aerial}.exr"
        write_envmap(result, str(path))
        image = load_sky_image(str(path))
        assert ("aerial_perspective" in image.metadata["effects"].split(",")) == aerial
        assert image.metadata["cloud_aerial_perspective"] == aerial
        seen[aerial] = air_in_image(image)
    assert seen == {True: True, False: False}
    # A clear skytool render and a capture without metadata are real air.
    clear = render_cloudy(sky, LatLong(32), sun, [], CloudSettings(spp=1))
    write_envmap(clear, str(tmp_path / "clear.exr"))
    assert air_in_image(load_sky_image(str(tmp_path / "clear.exr")))
    assert air_in_image(load_sky_image(str(REPO / "data_samples" / "kloofendal_48d_partly_cloudy_puresky_1k.hdr")))
