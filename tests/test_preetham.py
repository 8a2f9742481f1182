"""Preetham 1999 against the reference table, and its hard cases."""

from __future__ import annotations

import numpy as np
import pytest

from skytool.errors import ParameterError
from skytool.sky.preetham1999 import Preetham1999, perez_coefficients, zenith_values


@pytest.fixture(scope="module")
def reference(reference_dir):
    with np.load(reference_dir / "preetham/reference.npz") as d:
        return {k: d[k] for k in d.files}


def test_reproduces_the_reference_table(reference):
    keys = np.stack([reference["turbidity"], reference["solar_elevation_deg"]], axis=1)
    rows = 0
    for t, e in np.unique(keys, axis=0):
        m = np.all(keys == [t, e], axis=1)
        sky = Preetham1999(t, e)
        ct = np.cos(reference["view_theta_rad"][m])
        cg = np.sum(reference["sun_dir"][m] * reference["view_dir"][m], axis=1)
        yxy = sky.yxy(ct, cg)
        np.testing.assert_allclose(yxy[:, 0], reference["Y_kcd_m2"][m], rtol=1e-5)
        np.testing.assert_allclose(yxy[:, 1], reference["x"][m], rtol=1e-5)
        np.testing.assert_allclose(yxy[:, 2], reference["y"][m], rtol=1e-5)
        np.testing.assert_allclose(sky.xyz(ct, cg), reference["XYZ_kcd_m2"][m], rtol=1e-5)
        np.testing.assert_allclose(sky.radiance(ct, cg) * 0.683, reference["rgb_srgb_linear_kcd_m2"][m], rtol=1e-5)
        np.testing.assert_allclose(
            perez_coefficients(t), [reference[k][m][0] for k in ("perez_Y", "perez_x", "perez_y")]
        )
        np.testing.assert_allclose(
            zenith_values(t, sky.sun_zenith),
            [reference[k][m][0] for k in ("Yz_kcd_m2", "xz", "yz")],
            rtol=1e-12,
        )
        rows += int(m.sum())
    assert rows == reference["turbidity"].size


@pytest.mark.parametrize("turbidity", [2.0, 10.0])
@pytest.mark.parametrize("elevation", [0.0, 90.0])
@pytest.mark.parametrize(
    ("ct", "cg"), [(1.0, 0.3), (np.cos(np.radians(89.99)), 0.1), (0.0, 0.0), (-0.5, 0.0), (0.5, 1.0), (0.0, -1.0)]
)
def test_hard_cases_are_finite(turbidity, elevation, ct, cg):
    value = Preetham1999(turbidity, elevation).radiance(ct, cg)
    assert np.all(np.isfinite(value))


def test_horizon_limit_is_continuous():
    sky = Preetham1999(3.0, 20.0)
    at = sky.yxy(0.0, 0.2)
    near = sky.yxy(np.cos(np.radians(89.999)), 0.2)
    np.testing.assert_allclose(at, near, rtol=1e-6)


@pytest.mark.parametrize(("t", "e"), [(1.0, 30.0), (10.5, 30.0), (3.0, -1.0), (3.0, 91.0)])
def test_outside_the_fitted_range_is_a_clear_error(t, e):
    with pytest.raises(ParameterError, match=r"must be in \["):
        Preetham1999(t, e)


def test_scalars_vectors_and_images_agree():
    sky = Preetham1999(4.0, 25.0)
    rng = np.random.default_rng(2)
    ct, cg = rng.uniform(0, 1, (5, 4)), rng.uniform(-1, 1, (5, 4))
    image = sky.radiance(ct, cg)
    np.testing.assert_array_equal(sky.radiance(ct.ravel(), cg.ravel()).reshape(image.shape), image)
    scalars = np.array([sky.radiance(a, b) for a, b in zip(ct.ravel(), cg.ravel(), strict=True)])
    np.testing.assert_allclose(scalars.reshape(image.shape), image, rtol=1e-14)
