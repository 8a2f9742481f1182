"""Mitsuba 3 as an independent peer: its sunsky model and its envmap lookup of our lat-long files."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi  # a dev dependency: installed by make test, never skipped
import numpy as np
import pytest

from skytool.geometry import LatLong
from skytool.geometry.frames import direction_from_angles
from skytool.geometry.sun import sun_from_angles
from skytool.render.envmap import render_sky, write_envmap
from skytool.sky import make_sky

pytestmark = pytest.mark.peer


@pytest.fixture(scope="module", autouse=True)
def variant():
    from skytool.bench.mitsuba_volume import set_variant

    try:
        return set_variant()
    except ImportError:
        pytest.skip("no usable Mitsuba variant")


def _eval(emitter, dirs):
    si = dr.zeros(mi.SurfaceInteraction3f, dirs.shape[0]) if mi.variant().startswith("llvm") else None
    if si is None:  # scalar variant: one direction at a time
        out = []
        for d in dirs:
            s = dr.zeros(mi.SurfaceInteraction3f)
            s.wi = mi.Vector3f(*(-d))
            out.append(np.array(emitter.eval(s)))
        return np.array(out)
    si.wi = mi.Vector3f(*(-dirs.astype(np.float32)).T)
    return np.array(emitter.eval(si)).T


@pytest.mark.parametrize(("elevation", "azimuth", "turbidity", "albedo"), [(30, 120, 3, 0.3), (8, 250, 6, 0.0)])
def test_hosek_agrees_with_mitsuba_sunsky_up_to_its_constant_scale(elevation, azimuth, turbidity, albedo):
    rng = np.random.default_rng(0)
    n = 400 if mi.variant().startswith("llvm") else 60
    theta = np.arccos(rng.uniform(0.02, 1.0, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    dirs = direction_from_angles(theta, phi)
    sun = sun_from_angles(elevation, azimuth)
    emitter = mi.load_dict(
        {
            "type": "sunsky",
            "sun_direction": mi.ScalarVector3f(*[float(v) for v in sun.direction]),
            "turbidity": float(turbidity),
            "albedo": float(albedo),
            "sun_scale": 0.0,
        }
    )
    theirs = _eval(emitter, dirs)
    sky = make_sky("hosek", turbidity=turbidity, albedo=albedo, sun_elevation_deg=elevation)
    ours = sky.radiance(np.cos(theta), dirs @ sun.direction)
    ratio = theirs / ours
    # Mitsuba's sunsky is the same model in the same Z-up frame, scaled by one constant; a rotated or
    # mirrored frame, or a wrong coefficient blend, would spread the ratio far beyond this.
    assert np.std(ratio) / np.mean(ratio) < 1e-4


def test_mitsuba_envmap_with_the_readme_rotation_sees_our_latlong_convention(tmp_path):
    sky = make_sky("hosek", turbidity=3, albedo=0.3, sun_elevation_deg=25)
    result = render_sky(sky, LatLong(1024), sun_from_angles(25, 70), sun_disk=False)
    path = tmp_path / "sky.exr"
    write_envmap(result, str(path))
    emitter = mi.load_dict(
        {"type": "envmap", "filename": str(path), "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], 90)}
    )
    rng = np.random.default_rng(1)
    r = rng.integers(8, 248, 40)
    c = rng.integers(0, 1024, 40)
    theta = (r + 0.5) / 512 * np.pi
    phi = (c + 0.5) / 1024 * 2 * np.pi
    theirs = _eval(emitter, direction_from_angles(theta, phi))
    # Mitsuba filters its texels bilinearly on a slightly different grid, which costs a fraction of a
    # pixel; a rotated or mirrored frame would be wrong by tens of percent.
    np.testing.assert_allclose(theirs, result.pixels[r, c], rtol=1e-2)
