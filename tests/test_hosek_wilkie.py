"""Hosek-Wilkie 2012 against the original C implementation's tables, and its hard cases."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from skytool.errors import ParameterError
from skytool.sky.colour import band_to_xyz_matrix
from skytool.sky.hosek_wilkie2012 import HosekWilkie2012, solar_direct_spectral


@pytest.fixture(scope="module")
def reference(reference_dir):
    with np.load(reference_dir / "hosek_wilkie/reference_rgb.npz") as d:
        return {k: d[k] for k in d.files}


def _states(ref):
    keys = np.stack([ref["turbidity"], ref["albedo"], ref["solar_elevation_deg"]], axis=1)
    for state in np.unique(keys, axis=0):
        yield state, np.all(keys == state, axis=1)


@pytest.mark.parametrize("channels", ["rgb", "xyz", "spectral"])
def test_reproduces_every_reference_row(reference, channels):
    worst = 0.0
    rows = 0
    for (t, a, e), m in _states(reference):
        sky = HosekWilkie2012(t, a, e, channels)
        cos_theta = np.cos(reference["view_theta_rad"][m])
        cos_gamma = np.sum(reference["sun_dir"][m] * reference["view_dir"][m], axis=1)
        got = sky.radiance(cos_theta, cos_gamma)
        want = reference[channels][m]
        worst = max(worst, float(np.max(np.abs(got - want) / np.abs(want))))
        rows += int(m.sum())
    assert rows == reference["rgb"].shape[0] >= 1632  # the full table (4,896 rows) or the shipped slice
    assert worst < 1e-6


def test_solar_radiance_rows(reference_dir):
    with np.load(reference_dir / "hosek_wilkie/reference_solar_radiance.npz") as d:
        ref = {k: d[k] for k in d.files}
    theta = np.radians(ref["view_theta_deg"])
    gamma = np.radians(ref["gamma_deg"])
    for i in range(ref["turbidity"].size):
        sky = HosekWilkie2012(ref["turbidity"][i], ref["albedo"][i], ref["solar_elevation_deg"][i], "spectral")
        direct = solar_direct_spectral(ref["turbidity"][i], np.pi / 2 - theta[i], gamma[i])
        total = sky.radiance(np.cos(theta[i]), np.cos(gamma[i])) + direct
        np.testing.assert_allclose(total, ref["solar_plus_sky"][i], rtol=1e-6, atol=0)
        np.testing.assert_allclose(direct, ref["direct_only"][i], rtol=1e-6, atol=1e-9)


def test_worked_example_from_provenance():
    sky = HosekWilkie2012(3.0, 0.3, 45.0)
    np.testing.assert_allclose(sky.radiance(1.0, np.cos(np.radians(45.0))), [2.53525, 4.43185, 8.97707], rtol=2e-6)


def test_direct_sun_is_zero_outside_the_disc_and_at_the_antisolar_point():
    gamma = np.radians([0.26, 1.0, 90.0, 179.9, 180.0])
    assert np.all(solar_direct_spectral(3.0, np.radians(30.0), gamma) == 0.0)
    inside = solar_direct_spectral(3.0, np.radians(30.0), np.radians([0.0, 0.1, 0.25]))
    assert np.all(inside > 0) and np.all(np.diff(inside[:, 5]) < 0)  # limb darkening


def test_cmf_integral_of_the_spectral_model_matches_its_xyz_model():
    """An independent check of the shipped CIE 1931 table: the two fitted datasets agree to a few %."""
    w = band_to_xyz_matrix()
    for t, a, e in [(2.0, 0.0, 20.0), (3.0, 0.3, 45.0), (5.0, 1.0, 70.0)]:
        ct, cg = np.array([1.0, 0.7, 0.4]), np.array([0.9, 0.3, -0.2])
        xyz_from_spectrum = HosekWilkie2012(t, a, e, "spectral").radiance(ct, cg) @ w
        xyz = HosekWilkie2012(t, a, e, "xyz").radiance(ct, cg)
        np.testing.assert_allclose(xyz_from_spectrum[:, 1], xyz[:, 1], rtol=0.03)


HARD_VIEWS = {
    "zenith": (1.0, None),
    "theta 89.99": (np.cos(np.radians(89.99)), None),
    "horizon": (0.0, None),
    "below horizon": (-0.3, None),
    "at the sun": (None, 1.0),
    "antisolar": (None, -1.0),
}


@pytest.mark.parametrize(
    ("turbidity", "albedo", "elevation"), list(itertools.product([1.0, 10.0], [0.0, 1.0], [0.0, 90.0]))
)
@pytest.mark.parametrize("view", list(HARD_VIEWS))
def test_hard_cases_are_finite(turbidity, albedo, elevation, view):
    sky = HosekWilkie2012(turbidity, albedo, elevation)
    sun_ct = np.sin(np.radians(elevation))
    ct, cg = HARD_VIEWS[view]
    if ct is None:  # views defined by the sun: at the sun the view zenith cosine is the sun's
        ct = sun_ct if cg > 0 else max(-sun_ct, 0.0)
    if cg is None:
        cg = 0.5 * sun_ct
    value = sky.radiance(ct, cg)
    assert value.shape == (3,)
    assert np.all(np.isfinite(value))


@pytest.mark.parametrize(
    ("param", "kwargs"),
    [
        ("turbidity", {"turbidity": 0.99}),
        ("turbidity", {"turbidity": 10.01}),
        ("turbidity", {"turbidity": float("nan")}),
        ("albedo", {"albedo": -0.01}),
        ("albedo", {"albedo": 1.01}),
        ("sun_elevation", {"sun_elevation_deg": -0.5}),
        ("sun_elevation", {"sun_elevation_deg": 90.5}),
    ],
)
def test_outside_the_validity_range_is_a_clear_error(param, kwargs):
    args = {"turbidity": 3.0, "albedo": 0.3, "sun_elevation_deg": 30.0, **kwargs}
    with pytest.raises(ParameterError) as err:
        HosekWilkie2012(**args)
    assert err.value.param == param
    assert "must be in [" in err.value.message


def test_scalars_vectors_and_images_agree():
    sky = HosekWilkie2012(4.0, 0.2, 25.0)
    rng = np.random.default_rng(1)
    ct = rng.uniform(0, 1, (6, 7))
    cg = rng.uniform(-1, 1, (6, 7))
    image = sky.radiance(ct, cg)
    vector = sky.radiance(ct.ravel(), cg.ravel()).reshape(image.shape)
    scalars = np.array([sky.radiance(a, b) for a, b in zip(ct.ravel(), cg.ravel(), strict=True)]).reshape(image.shape)
    column = sky.radiance(ct[:, :1], cg)  # theta-only (H, 1) broadcast, as a lat-long image uses
    np.testing.assert_array_equal(image, vector)
    np.testing.assert_allclose(scalars, image, rtol=1e-14)
    np.testing.assert_allclose(column, sky.radiance(np.broadcast_to(ct[:, :1], cg.shape), cg), rtol=1e-14)
