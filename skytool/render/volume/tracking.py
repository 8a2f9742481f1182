"""Tracking through the packed grids: the ray's geometry (boxes, the curved ground), the medium's
lookup, the traversal of the majorant grids, delta tracking (free flights) and ratio tracking
(transmittance)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from skytool.render.volume.columns import (
    GF_BOX_HI,
    GF_BOX_LO,
    GF_DX,
    GF_DY,
    GF_DZ,
    GF_H0,
    GF_MDX,
    GF_MDY,
    GF_MDZ,
    GF_MX0,
    GF_MY0,
    GF_MZ0,
    GF_X0,
    GF_Y0,
    GI_CURVED,
    GI_MAJ_OFFSET,
    GI_MNX,
    GI_MNY,
    GI_MNZ,
    GI_NX,
    GI_NY,
    GI_NZ,
    GI_OFFSET,
    GI_TRILINEAR,
    GI_TYPE_OFFSET,
)
from skytool.render.volume.rng import rand

R_EARTH = 6371.0e3
MAX_STEPS = 1 << 24  # a safety bound on tracking steps per call (a majorant far above the medium)
# ratio tracking: below this transmittance, Russian roulette (survive with 1/2, weight doubled)
RATIO_RR = 0.05
#: Russian roulette threshold of camera rays (those with a record): their transmittance multiplies the
#: clear sky behind, the solar disc included (1e5 times the sky), so it is tracked almost to the end.
PRIMARY_RR = 1.0e-7
#: Tentative collisions recorded along a primary ray for its single-scattering estimate.
RECORDS = 512


@njit(cache=True, inline="always")
def height_of(x: float, y: float, z: float, curved: int) -> float:
    """Height above the ground of ENU point (x, y, z): above the sphere of radius R when curved."""
    if curved == 0:
        return z
    q = x * x + y * y + z * z + 2.0 * R_EARTH * z  # |p + R z|^2 - R^2, without cancellation
    return q / (math.sqrt(q + R_EARTH * R_EARTH) + R_EARTH)


@njit(cache=True)
def ray_box(ox: float, oy: float, oz: float, dx: float, dy: float, dz: float, lo: np.ndarray, hi: np.ndarray) -> tuple:
    """Entry and exit distances (t0, t1) of a ray through an axis-aligned box; t0 > t1 if it misses."""
    t0, t1 = 0.0, 1.0e300
    for a in range(3):
        o = ox if a == 0 else (oy if a == 1 else oz)
        d = dx if a == 0 else (dy if a == 1 else dz)
        if abs(d) < 1.0e-300:
            if o < lo[a] or o > hi[a]:
                return 1.0, 0.0
            continue
        ta, tb = (lo[a] - o) / d, (hi[a] - o) / d
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
    return t0, t1


@njit(cache=True)
def ground_hit(ox: float, oy: float, oz: float, dx: float, dy: float, dz: float, curved: int) -> float:
    """Distance to the ground (the sphere, or the plane z = 0); inf when the ray misses it."""
    if curved == 0:
        if dz >= 0.0 or oz <= 0.0:
            return math.inf
        return -oz / dz
    cz = oz + R_EARTH
    b = ox * dx + oy * dy + cz * dz
    c = height_of(ox, oy, oz, 1) * (height_of(ox, oy, oz, 1) + 2.0 * R_EARTH)
    disc = b * b - c
    if b >= 0.0 or disc < 0.0:
        return math.inf
    t = c / (-b + math.sqrt(disc))  # the nearer root, without cancellation
    return t if t > 0.0 else math.inf


@njit(cache=True)
def lookup(
    ext: np.ndarray, typ: np.ndarray, gi: np.ndarray, gf: np.ndarray, g: int, x: float, y: float, z: float
) -> tuple:
    """(extinction [m-1], global type index) of grid ``g`` at ENU point (x, y, z)."""
    off, nx, ny, nz = gi[g, GI_OFFSET], gi[g, GI_NX], gi[g, GI_NY], gi[g, GI_NZ]
    h = height_of(x, y, z, gi[g, GI_CURVED])
    fx = (x - gf[g, GF_X0]) / gf[g, GF_DX] - 0.5
    fy = (y - gf[g, GF_Y0]) / gf[g, GF_DY] - 0.5
    fz = (h - gf[g, GF_H0]) / gf[g, GF_DZ] - 0.5
    ix, iy, iz = math.floor(fx), math.floor(fy), math.floor(fz)
    if gi[g, GI_TRILINEAR] == 0:  # nearest: the voxel that contains the point
        jx, jy, jz = math.floor(fx + 0.5), math.floor(fy + 0.5), math.floor(fz + 0.5)
        if jx < 0 or jy < 0 or jz < 0 or jx >= nx or jy >= ny or jz >= nz:
            return 0.0, -1
        k = off + (jz * ny + jy) * nx + jx
        return float(ext[k]), gi[g, GI_TYPE_OFFSET] + int(typ[k])
    if ix < -1 or iy < -1 or iz < -1 or ix >= nx or iy >= ny or iz >= nz:
        return 0.0, -1
    wx, wy, wz = fx - ix, fy - iy, fz - iz
    total = 0.0
    best, best_w = -1, -1.0
    for cz in range(2):
        kz = iz + cz
        if kz < 0 or kz >= nz:
            continue
        az = wz if cz == 1 else 1.0 - wz
        for cy in range(2):
            ky = iy + cy
            if ky < 0 or ky >= ny:
                continue
            ay = wy if cy == 1 else 1.0 - wy
            for cx in range(2):
                kx = ix + cx
                if kx < 0 or kx >= nx:
                    continue
                w = az * ay * (wx if cx == 1 else 1.0 - wx)
                k = off + (kz * ny + ky) * nx + kx
                v = float(ext[k])
                total += w * v
                if v > 0.0 and w * v > best_w:
                    best_w, best = w * v, int(typ[k])
    return total, (gi[g, GI_TYPE_OFFSET] + best) if best >= 0 else -1


@njit(cache=True, inline="always")
def _axis(o: float, d: float, t: float, m0: float, mc: float, n: int) -> tuple:
    """DDA set-up along one axis: (cell, step, t of the next cell boundary, t per cell)."""
    c = min(max(math.floor((o + t * d - m0) / mc), 0), n - 1)
    if d > 0.0:
        return c, 1, (m0 + (c + 1) * mc - o) / d, mc / d
    if d < 0.0:
        return c, -1, (m0 + c * mc - o) / d, -mc / d
    return c, 0, math.inf, math.inf


@njit(cache=True)
def track(
    ext: np.ndarray,
    typ: np.ndarray,
    maj: np.ndarray,
    gi: np.ndarray,
    gf: np.ndarray,
    g: int,
    o: np.ndarray,
    d: np.ndarray,
    t_start: float,
    t_end: float,
    ratio: bool,
    state: np.ndarray,
    acc: np.ndarray,
    t_init: float,
    rec: np.ndarray,
    nrec: np.ndarray,
) -> tuple:
    """Delta tracking (``ratio`` False) or ratio tracking through grid ``g`` between t_start and t_end.

    The majorant grid is traversed cell by cell (3D DDA): empty cells are skipped whole, and inside a
    cell tentative collisions are drawn at its majorant. Returns (t, type, T): for delta tracking the
    distance and type of the first real collision (t = inf if none); for ratio tracking the
    transmittance T, starting from ``t_init`` (that of the grids before this one). Ratio tracking
    also adds to ``acc``: acc[0] += p t and acc[1 + type] += p, where p = T sigma / majorant is the
    probability that the first collision is this tentative one, and records (t, p, type) in ``rec``
    while there is room (``nrec[0]`` counts them; -1 once it overflowed).

    Kept whole (over 80 lines): the hot loop of every path, whose traversal state (the cell, step and
    next boundary per axis) lives in scalars, which numba keeps in registers; split into kernels, it
    would pass a dozen of them on at every cell.
    """
    lo = gf[g, GF_BOX_LO : GF_BOX_LO + 3]
    hi = gf[g, GF_BOX_HI : GF_BOX_HI + 3]
    b0, b1 = ray_box(o[0], o[1], o[2], d[0], d[1], d[2], lo, hi)
    t0, t1 = max(b0, t_start), min(b1, t_end)
    if t0 >= t1:
        return math.inf, -1, t_init
    moff, mnx, mny, mnz = gi[g, GI_MAJ_OFFSET], gi[g, GI_MNX], gi[g, GI_MNY], gi[g, GI_MNZ]
    # the starting cell, from a point just inside the box (scalars, not arrays: no heap allocation)
    tp = t0 + 1.0e-9 * (t1 - t0)
    cx, sx, tmx, tdx = _axis(o[0], d[0], tp, gf[g, GF_MX0], gf[g, GF_MDX], mnx)
    cy, sy, tmy, tdy = _axis(o[1], d[1], tp, gf[g, GF_MY0], gf[g, GF_MDY], mny)
    cz, sz, tmz, tdz = _axis(o[2], d[2], tp, gf[g, GF_MZ0], gf[g, GF_MDZ], mnz)
    t = t0
    T = t_init
    steps = 0
    while t < t1:
        if tmx <= tmy and tmx <= tmz:
            a, t_next = 0, tmx
        elif tmy <= tmz:
            a, t_next = 1, tmy
        else:
            a, t_next = 2, tmz
        t_cell = min(t_next, t1)
        mu = float(maj[moff + (cz * mny + cy) * mnx + cx])
        if mu > 0.0:
            while True:
                steps += 1
                if steps > MAX_STEPS:
                    return math.inf, -1, T
                t -= math.log(1.0 - rand(state)) / mu
                if t >= t_cell:
                    break
                sigma, tt = lookup(ext, typ, gi, gf, g, o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2])
                if sigma <= 0.0:
                    continue
                if ratio:
                    p = T * min(sigma / mu, 1.0)
                    acc[0] += p * t
                    if tt >= 0:
                        acc[1 + tt] += p
                    if rec.shape[0] > 0 and nrec[0] >= 0:
                        k = nrec[0]
                        if k < rec.shape[0]:
                            rec[k, 0], rec[k, 1], rec[k, 2] = t, p, float(tt)
                            nrec[0] = k + 1
                        else:
                            nrec[0] = -1
                    T *= max(0.0, 1.0 - sigma / mu)
                    threshold = RATIO_RR if rec.shape[0] == 0 else PRIMARY_RR
                    if T < threshold:  # noqa: SIM300 (T is the transmittance, not a constant)
                        if T <= 0.0 or rand(state) >= 0.5:
                            return math.inf, -1, 0.0
                        T *= 2.0
                elif rand(state) * mu < sigma:
                    return t, tt, 0.0
        t = t_cell
        if t >= t1:
            break
        if a == 0:
            cx += sx
            tmx += tdx
            if cx < 0 or cx >= mnx:
                break
        elif a == 1:
            cy += sy
            tmy += tdy
            if cy < 0 or cy >= mny:
                break
        else:
            cz += sz
            tmz += tdz
            if cz < 0 or cz >= mnz:
                break
    return math.inf, -1, T


@njit(cache=True)
def _next_grid(gf: np.ndarray, o: np.ndarray, d: np.ndarray, t_from: float) -> tuple:
    """The grid whose box the ray enters next after ``t_from``: (grid, t0, t1), grid -1 if none."""
    best, best_t0, best_t1 = -1, math.inf, math.inf
    for g in range(gf.shape[0]):
        b0, b1 = ray_box(
            o[0], o[1], o[2], d[0], d[1], d[2], gf[g, GF_BOX_LO : GF_BOX_LO + 3], gf[g, GF_BOX_HI : GF_BOX_HI + 3]
        )
        b0 = max(b0, t_from)
        if b0 < b1 and b0 < best_t0:
            best, best_t0, best_t1 = g, b0, b1
    return best, best_t0, best_t1


@njit(cache=True)
def free_flight(ext, typ, maj, gi, gf, o, d, state, acc, rec, nrec):
    """The first real collision along the ray through all grids, in the order the ray meets them
    (their boxes do not overlap): (t, type), t = inf if none."""
    t_from = 0.0
    for _ in range(gi.shape[0]):
        g, t0, t1 = _next_grid(gf, o, d, t_from)
        if g < 0:
            break
        t, tt, _ = track(ext, typ, maj, gi, gf, g, o, d, t0, t1, False, state, acc, 1.0, rec, nrec)
        if t < math.inf:
            return t, tt
        t_from = t1 * (1.0 + 1.0e-12) + 1.0e-9
    return math.inf, -1


@njit(cache=True)
def transmittance(ext, typ, maj, gi, gf, o, d, state, acc, rec, nrec):
    """Ratio-tracked transmittance along the ray through all grids, in the order the ray meets them."""
    T = 1.0
    t_from = 0.0
    for _ in range(gi.shape[0]):
        g, t0, t1 = _next_grid(gf, o, d, t_from)
        if g < 0:
            break
        _, _, T = track(ext, typ, maj, gi, gf, g, o, d, t0, t1, True, state, acc, T, rec, nrec)
        if T <= 0.0:
            return 0.0
        t_from = t1 * (1.0 + 1.0e-12) + 1.0e-9
    return T
