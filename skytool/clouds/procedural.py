"""Procedural cloud fields, seeded and reproducible: cumulus, stratocumulus, cirrus, overcast stratus.

Each field is built from band-limited noise (white noise smoothed with ``scipy.ndimage`` Gaussian
filters, several octaves) and shaped by type:

* cumulus: separate heaps with flat bases at ``base``, domed tops up to ``base + thickness``, and
  eroded, wispy edges; the coverage is the fraction of the ground area under cloud;
* stratocumulus: a layer of cells broken by gaps, ``thickness`` thick, thinner at the cell edges;
* cirrus: a thin, high sheet of fibrous streaks along a wind direction drawn from the seed;
* stratus: a continuous grey layer (coverage 1 by default) with an undulating base.

The typical extinction, base and thickness of each type come from :mod:`skytool.clouds.types`; all
can be overridden.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from skytool.clouds.types import cloud_type
from skytool.clouds.volume import CloudVolume
from skytool.io.limits import MAX_VOXELS, check_limit, check_memory

#: Default horizontal half-extent [m] and voxel sizes (horizontal, vertical) [m] per type.
GRIDS = {
    "cumulus": (16000.0, 100.0, 50.0),
    "stratocumulus": (16000.0, 100.0, 40.0),
    "stratus": (12000.0, 120.0, 50.0),
    "cirrus": (40000.0, 400.0, 100.0),
}
DEFAULT_COVERAGE = {"cumulus": 0.35, "stratocumulus": 0.7, "cirrus": 0.5, "stratus": 1.0}


def _noise(rng: np.random.Generator, shape: tuple[int, ...], sigma: Any, octaves: int = 4) -> np.ndarray:
    """Band-limited noise of unit standard deviation: octaves of smoothed white noise, halving in size."""
    from scipy.ndimage import gaussian_filter

    out = np.zeros(shape)
    amp = 1.0
    base = np.atleast_1d(np.asarray(sigma, dtype=float))
    for _ in range(octaves):
        s = np.broadcast_to(base, (len(shape),))
        layer = gaussian_filter(rng.standard_normal(shape), sigma=tuple(s), mode="wrap")
        out += amp * layer / max(float(layer.std()), 1e-12)
        amp *= 0.5
        base = np.maximum(base / 2.0, 0.5)
    return out / max(float(out.std()), 1e-12)


def _cover(field: np.ndarray, coverage: float) -> np.ndarray:
    """How far above the threshold that leaves ``coverage`` of the area covered, in units of std."""
    if coverage >= 1.0:
        return field - field.min() + 0.5
    threshold = np.quantile(field, 1.0 - coverage)
    return np.maximum(field - threshold, 0.0)


def make_clouds(
    kind: str,
    *,
    coverage: float | None = None,
    base: float | None = None,
    thickness: float | None = None,
    extinction: float | None = None,
    extent: float | None = None,
    voxel: float | None = None,
    seed: int = 0,
    allow_large: bool = False,
) -> CloudVolume:
    """A procedural cloud field of type ``kind``; ``None`` takes the type's defaults. More than
    MAX_VOXELS voxels, or more memory than is available, is refused (the first unless ``allow_large``)."""
    ctype = cloud_type(kind)
    name = ctype.name
    half, dxy, dz = GRIDS[name]
    half = float(extent) if extent is not None else half
    dxy = float(voxel) if voxel is not None else dxy
    cov = DEFAULT_COVERAGE[name] if coverage is None else float(coverage)
    h0 = ctype.base if base is None else float(base)
    thick = ctype.thickness if thickness is None else float(thickness)
    sigma_t = ctype.extinction if extinction is None else float(extinction)
    for label, value, low, high in (
        ("coverage", cov, 0.0, 1.0),
        ("thickness", thick, 1.0, 30000.0),
        ("extent", half, dxy, 500000.0),
        ("voxel", dxy, 1.0, 100000.0),
        ("base", h0, 0.0, 30000.0),
        ("extinction", sigma_t, 0.0, 10.0),
    ):
        if not (math.isfinite(value) and low <= value <= high):
            raise ValueError(f"{label} must be in [{low:g}, {high:g}], got {value:g}")
    if name != "cirrus":
        dz = min(dz, thick / 8.0)
    n = max(2, round(2.0 * half / dxy))
    margin = 2 if name == "stratus" else 1
    nz = max(2, math.ceil(thick / dz) + margin)
    voxels = n * n * nz
    check_limit("voxel", voxels, MAX_VOXELS, f"a {n}x{n}x{nz} grid of voxels:", allow_large)
    check_memory(voxels * 40.0, f"a {n}x{n}x{nz} cloud grid", "--extent or a larger --voxel")  # float64 noise
    rng = np.random.default_rng(seed)
    h = (np.arange(nz) + 0.5) * dz  # height of voxel centres above the grid's base
    grid_base = h0 - (dz if name == "stratus" else 0.0)
    h_abs = grid_base + h
    ext = np.zeros((nz, n, n))
    if cov > 0:
        if name == "cumulus":
            ext = _cumulus(rng, n, dxy, dz, h_abs, h0, thick, cov)
        elif name == "stratocumulus":
            ext = _stratocumulus(rng, n, dxy, h_abs, h0, thick, cov)
        elif name == "cirrus":
            ext = _cirrus(rng, n, dxy, h_abs, h0, thick, cov)
        else:
            ext = _stratus(rng, n, dxy, h_abs, h0, thick, cov)
    volume = CloudVolume(
        extinction=(sigma_t * ext).astype(np.float32),
        type_index=np.zeros(ext.shape, dtype=np.uint8),
        origin=(-n * dxy / 2.0, -n * dxy / 2.0, grid_base),
        voxel=(dxy, dxy, dz),
        types=[ctype.optics()],
    )
    volume.header["generator"] = {
        "type": name,
        "coverage": cov,
        "base_m": h0,
        "thickness_m": thick,
        "extinction_m-1": sigma_t,
        "half_extent_m": half,
        "seed": seed,
    }
    return volume


def _ramp(x: np.ndarray) -> np.ndarray:
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _cumulus(
    rng: Any, n: int, dxy: float, dz: float, h: np.ndarray, base: float, thick: float, cov: float
) -> np.ndarray:
    heaps = _cover(_noise(rng, (n, n), 1200.0 / dxy, octaves=3), cov)
    scale = np.quantile(heaps[heaps > 0], 0.9) if np.any(heaps > 0) else 1.0
    a = np.clip(heaps / max(scale, 1e-9), 0.0, 1.0)
    top = base + thick * np.sqrt(a)  # domes: tall in the middle of a heap, thin at its rim
    detail = _noise(rng, (h.size, n, n), (150.0 / dz, 250.0 / dxy, 250.0 / dxy), octaves=3)
    hh = h[:, None, None]
    depth = (top[None] - hh) / np.maximum(top[None] - base, 1e-6)  # 1 at the base, 0 at the top
    inside = (hh >= base) & (hh <= top[None]) & (a[None] > 0)
    body = _ramp(depth * 3.0) * _ramp((hh - base) / 40.0)  # soft top, sharp flat base
    erosion = _ramp(2.5 * a[None] + 0.35 * detail)  # wispy rims
    return np.where(inside, body * erosion * (0.8 + 0.2 * np.tanh(detail)), 0.0)


def _stratocumulus(rng: Any, n: int, dxy: float, h: np.ndarray, base: float, thick: float, cov: float) -> np.ndarray:
    cells = _cover(_noise(rng, (n, n), 500.0 / dxy, octaves=3), cov)
    a = _ramp(cells / 0.6)
    top = base + thick * (0.55 + 0.45 * a)
    bottom = base + 0.15 * thick * (1.0 - a)
    hh = h[:, None, None]
    inside = (hh >= bottom[None]) & (hh <= top[None]) & (a[None] > 0)
    rel = (hh - bottom[None]) / np.maximum(top[None] - bottom[None], 1e-6)
    profile = _ramp(rel * 4.0) * _ramp((1.0 - rel) * 3.0)
    return np.where(inside, profile * (0.3 + 0.7 * a[None]), 0.0)


def _cirrus(rng: Any, n: int, dxy: float, h: np.ndarray, base: float, thick: float, cov: float) -> np.ndarray:
    from scipy.ndimage import rotate

    big = int(n * 1.45) + 2
    streaks = _noise(rng, (big, big), (250.0 / dxy, 4000.0 / dxy), octaves=3)
    angle = float(rng.uniform(0.0, 180.0))
    streaks = rotate(streaks, angle, reshape=False, order=1, mode="wrap")
    lo = (big - n) // 2
    a = _ramp(_cover(streaks[lo : lo + n, lo : lo + n], cov) / 0.8)
    centre = base + thick * (0.5 + 0.2 * _noise(rng, (n, n), 6000.0 / dxy, octaves=2))
    half = 0.5 * thick * (0.3 + 0.7 * a)
    hh = h[:, None, None]
    rel = np.abs(hh - centre[None]) / np.maximum(half[None], 1e-6)
    return np.where((rel < 1.0) & (a[None] > 0), a[None] * _ramp((1.0 - rel) * 2.0), 0.0)


def _stratus(rng: Any, n: int, dxy: float, h: np.ndarray, base: float, thick: float, cov: float) -> np.ndarray:
    sheet = _cover(_noise(rng, (n, n), 1500.0 / dxy, octaves=3), cov)
    present = sheet > 0
    undulation = 0.1 * thick * _noise(rng, (n, n), 800.0 / dxy, octaves=2)
    bottom = base + undulation
    top = base + thick + 0.5 * undulation
    hh = h[:, None, None]
    inside = (hh >= bottom[None]) & (hh <= top[None]) & present[None]
    rel = (hh - bottom[None]) / np.maximum(top[None] - bottom[None], 1e-6)
    edge = _ramp(sheet / 0.3) if cov < 1.0 else np.ones_like(sheet)
    return np.where(inside, _ramp(rel * 6.0) * _ramp((1.0 - rel) * 6.0) * edge[None], 0.0)
