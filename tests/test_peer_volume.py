"""Mitsuba 3 volpath as an independent peer of the cloud path tracer, on the same grid and light."""

from __future__ import annotations

import mitsuba  # noqa: F401  (a dev dependency: installed by make test, never skipped)
import numpy as np
import pytest

from skytool.bench import mitsuba_volume as peer
from skytool.clouds.volume import CloudVolume
from skytool.geometry.frames import sun_direction
from skytool.render.volume import integrator
from skytool.render.volume.packing import pack

pytestmark = pytest.mark.peer


@pytest.fixture(scope="module", autouse=True)
def variant():
    try:
        name = peer.set_variant()
    except ImportError:
        pytest.skip("no usable Mitsuba variant")
    if not name.startswith("llvm"):
        pytest.skip("the peer comparison needs a vectorised (llvm) Mitsuba variant")
    return name


def _grid(seed: int = 0) -> CloudVolume:
    """A lumpy cloud 2 km across at 1-1.6 km, optical depths up to about 6."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    n, nz = 24, 12
    blob = gaussian_filter(rng.standard_normal((nz, n, n)), 2.0)
    ext = np.clip(blob / blob.std() - 0.3, 0.0, None) * 0.004
    types = [{"name": "test", "label": 1, "phase": "hg", "g": 0.7, "single_scattering_albedo": 0.99}]
    return CloudVolume(ext.astype(np.float32), np.zeros(ext.shape, np.uint8), (-1000.0, -1000.0, 1000.0),
                       (2000.0 / n, 2000.0 / n, 50.0), types, curved=False, interpolation="nearest")  # fmt: skip


def _ours(volume, dirs, sun, e_sun, sky, spp, seed):
    p = pack([volume], curved=False)
    n = dirs.shape[0]
    traced = integrator.Traced.zeros(n, 5)
    row = np.array([*sun, 1.0, e_sun, e_sun, e_sun, 1.0, 0, 0, 0, 0, 0, 0, 8000.0, 1200.0])
    zero = np.zeros_like(dirs)
    light = integrator.Light(np.full((8, 32, 3), sky), row, np.array([0, 0, 0, 0, 0, 0.0]))
    rays = integrator.Rays(np.zeros(3), dirs, zero, zero, np.arange(n, dtype=np.int64))
    integrator.render_pixels(p.medium, light, rays, spp, 100000, seed, traced)
    return traced.radiance[:, 1] + traced.trans * sky  # scattered light plus the sky seen through the cloud


def test_skytool_and_mitsuba_volpath_agree_within_their_noise():
    volume = _grid()
    sun = sun_direction(35.0, 60.0)
    e_sun, sky = 3.0, 0.2
    rng = np.random.default_rng(4)
    dirs = np.column_stack([rng.uniform(-0.35, 0.35, 12), rng.uniform(-0.35, 0.35, 12), np.ones(12)])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    mscene = peer.scene(volume, sun, e_sun, sky)
    ours = np.array([_ours(volume, dirs, sun, e_sun, sky, 1024, s) for s in range(6)])
    theirs = np.array([peer.radiance(mscene, np.zeros(3), dirs, 1024, s) for s in range(6)])
    m1, m2 = ours.mean(axis=0), theirs.mean(axis=0)
    se = np.sqrt(ours.var(axis=0, ddof=1) / 6 + theirs.var(axis=0, ddof=1) / 6)
    assert np.all(np.abs(m1 - m2) < 4.5 * se + 0.005 * m2), np.column_stack([m1, m2, se])
    assert abs(m1.mean() / m2.mean() - 1.0) < 0.01
    assert np.ptp(m2) > 0.2 * m2.mean()  # the rays see different amounts of cloud: a real test
