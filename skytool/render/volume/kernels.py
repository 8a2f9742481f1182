"""Compiled (numba) kernels of the volumetric path tracer.

Everything per path runs here: phase function evaluation and sampling, the traversal of the coarse
majorant grids, delta tracking (free flights), ratio tracking (transmittance), next-event estimation
of the sun, escape to the sky table, the Lambertian ground bounce and Russian roulette. Pixels run in
parallel (``prange``); each pixel has its own random stream, derived from the seed and the pixel's
index alone, so the output does not depend on the number of threads.

Data layout (see :mod:`skytool.render.volume.scene` for how it is packed):

* grids: ``ext`` (flat float32 extinction [m-1]) and ``typ`` (flat uint8 type index), with per grid
  ``gi`` = [offset, nx, ny, nz, curved, trilinear, type_offset, majorant offset, mnx, mny, mnz] and
  ``gf`` = [x0, y0, h0, dx, dy, dz, mx0, my0, mz0, mdx, mdy, mdz, bx0, by0, bz0, bx1, by1, bz1];
  the majorant grid (flat ``maj``) is axis-aligned in the observer's ENU frame, its cells hold the
  largest extinction that any point inside them can look up, and (bx0..bz1) is its box;
* types: ``tp`` rows [phase, ssa, g, g_draine, alpha, w_draine, label] (phase 0 HG, 1 HG + Draine).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

R_EARTH = 6371.0e3
INV_4PI = 1.0 / (4.0 * math.pi)
MAX_STEPS = 1 << 24  # a safety bound on tracking steps per call (a majorant far above the medium)
# ratio tracking: below this transmittance, Russian roulette (survive with 1/2, weight doubled)
RATIO_RR = 0.05
#: Russian roulette threshold of camera rays (those with a record): their transmittance multiplies the
#: clear sky behind, the solar disc included (1e5 times the sky), so it is tracked almost to the end.
PRIMARY_RR = 1.0e-7
#: Tentative collisions recorded along a primary ray for its single-scattering estimate.
RECORDS = 512

# -- random numbers: splitmix64 per pixel, one state per pixel -------------------------------------------


@njit(cache=True, inline="always")
def _mix(z: np.uint64) -> np.uint64:
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def rand(state: np.ndarray) -> float:
    """A uniform double in [0, 1) from the stream ``state`` (a one-element uint64 array)."""
    state[0] += np.uint64(0x9E3779B97F4A7C15)
    return float(_mix(state[0]) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def seed_state(seed: int, index: int) -> np.ndarray:
    s = np.empty(1, dtype=np.uint64)
    s[0] = _mix(np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(index) * np.uint64(0xD1B54A32D192ED03))
    return s


# -- phase functions --------------------------------------------------------------------------------------


@njit(cache=True)
def hg_eval(cos_t: float, g: float) -> float:
    """Henyey-Greenstein phase function [sr-1] at the cosine of the scattering angle."""
    denom = 1.0 + g * g - 2.0 * g * cos_t
    if denom <= 0.0:  # g = +-1 exactly, at the forward (backward) direction: a delta
        return 1.0e300
    return INV_4PI * (1.0 - g * g) / (denom * math.sqrt(denom))


@njit(cache=True)
def hg_sample_cos(g: float, u: float) -> float:
    """cos theta of a Henyey-Greenstein sample; stable as g tends to 0 and to +-1, u in [0, 1]."""
    if abs(g) >= 1.0 - 1.0e-9:  # a delta: straight on (g = 1) or straight back (g = -1)
        return 1.0 if g > 0.0 else -1.0
    if abs(g) < 1.0e-3:  # the closed form cancels catastrophically; isotropic plus first order in g
        mu = 1.0 - 2.0 * u
        return min(1.0, max(-1.0, mu + g * (1.0 - mu * mu)))
    s = (1.0 - g * g) / (1.0 - g + 2.0 * g * u)
    mu = (1.0 + g * g - s * s) / (2.0 * g)
    return min(1.0, max(-1.0, mu))


@njit(cache=True)
def draine_eval(cos_t: float, g: float, alpha: float) -> float:
    """Draine's phase function [sr-1]: HG times (1 + alpha cos^2) / (1 + alpha (1 + 2 g^2) / 3)."""
    return hg_eval(cos_t, g) * (1.0 + alpha * cos_t * cos_t) / (1.0 + alpha * (1.0 + 2.0 * g * g) / 3.0)


@njit(cache=True)
def phase_eval(tp: np.ndarray, t: int, cos_t: float) -> float:
    if tp[t, 0] == 0.0:
        return hg_eval(cos_t, tp[t, 2])
    w = tp[t, 5]
    return (1.0 - w) * hg_eval(cos_t, tp[t, 2]) + w * draine_eval(cos_t, tp[t, 3], tp[t, 4])


@njit(cache=True)
def phase_sample_cos(tp: np.ndarray, t: int, state: np.ndarray) -> float:
    """cos theta sampled from the type's phase function (the HG + Draine blend by its components;
    Draine's lobe by rejection from HG with acceptance (1 + alpha mu^2) / (1 + alpha))."""
    if tp[t, 0] == 0.0:
        return hg_sample_cos(tp[t, 2], rand(state))
    if rand(state) >= tp[t, 5]:
        return hg_sample_cos(tp[t, 2], rand(state))
    g, alpha = tp[t, 3], tp[t, 4]
    mu = 1.0
    for _ in range(256):  # mean acceptance >= 1 / (1 + alpha) * (1 + alpha / 3); 256 tries never run out
        mu = hg_sample_cos(g, rand(state))
        if rand(state) * (1.0 + alpha) <= 1.0 + alpha * mu * mu:
            break
    return mu


@njit(cache=True)
def rotate_about(d: np.ndarray, cos_t: float, phi: float, out: np.ndarray) -> None:
    """The direction at angle acos(cos_t) from unit ``d``, at azimuth ``phi`` around it."""
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    # an orthonormal basis around d (Duff et al. 2017)
    sign = 1.0 if d[2] >= 0.0 else -1.0
    a = -1.0 / (sign + d[2])
    b = d[0] * d[1] * a
    t1x, t1y, t1z = 1.0 + sign * d[0] * d[0] * a, sign * b, -sign * d[0]
    t2x, t2y, t2z = b, sign + d[1] * d[1] * a, -d[1]
    cp, sp = math.cos(phi) * sin_t, math.sin(phi) * sin_t
    x = cp * t1x + sp * t2x + cos_t * d[0]
    y = cp * t1y + sp * t2y + cos_t * d[1]
    z = cp * t1z + sp * t2z + cos_t * d[2]
    n = math.sqrt(x * x + y * y + z * z)
    out[0], out[1], out[2] = x / n, y / n, z / n


# -- geometry ---------------------------------------------------------------------------------------------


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


# -- the medium ------------------------------------------------------------------------------------------


@njit(cache=True)
def lookup(
    ext: np.ndarray, typ: np.ndarray, gi: np.ndarray, gf: np.ndarray, g: int, x: float, y: float, z: float
) -> tuple:
    """(extinction [m-1], global type index) of grid ``g`` at ENU point (x, y, z)."""
    off, nx, ny, nz = gi[g, 0], gi[g, 1], gi[g, 2], gi[g, 3]
    h = height_of(x, y, z, gi[g, 4])
    fx = (x - gf[g, 0]) / gf[g, 3] - 0.5
    fy = (y - gf[g, 1]) / gf[g, 4] - 0.5
    fz = (h - gf[g, 2]) / gf[g, 5] - 0.5
    ix, iy, iz = math.floor(fx), math.floor(fy), math.floor(fz)
    if gi[g, 5] == 0:  # nearest: the voxel that contains the point
        jx, jy, jz = math.floor(fx + 0.5), math.floor(fy + 0.5), math.floor(fz + 0.5)
        if jx < 0 or jy < 0 or jz < 0 or jx >= nx or jy >= ny or jz >= nz:
            return 0.0, -1
        k = off + (jz * ny + jy) * nx + jx
        return float(ext[k]), gi[g, 6] + int(typ[k])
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
    return total, (gi[g, 6] + best) if best >= 0 else -1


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
    """
    lo = gf[g, 12:15]
    hi = gf[g, 15:18]
    b0, b1 = ray_box(o[0], o[1], o[2], d[0], d[1], d[2], lo, hi)
    t0, t1 = max(b0, t_start), min(b1, t_end)
    if t0 >= t1:
        return math.inf, -1, t_init
    moff, mnx, mny, mnz = gi[g, 7], gi[g, 8], gi[g, 9], gi[g, 10]
    # the starting cell, from a point just inside the box (scalars, not arrays: no heap allocation)
    tp = t0 + 1.0e-9 * (t1 - t0)
    cx, sx, tmx, tdx = _axis(o[0], d[0], tp, gf[g, 6], gf[g, 9], mnx)
    cy, sy, tmy, tdy = _axis(o[1], d[1], tp, gf[g, 7], gf[g, 10], mny)
    cz, sz, tmz, tdz = _axis(o[2], d[2], tp, gf[g, 8], gf[g, 11], mnz)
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
        b0, b1 = ray_box(o[0], o[1], o[2], d[0], d[1], d[2], gf[g, 12:15], gf[g, 15:18])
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


# -- light -----------------------------------------------------------------------------------------------


@njit(cache=True)
def sky_lookup(sky: np.ndarray, d: np.ndarray, out: np.ndarray) -> None:
    """Bilinear lookup of the lat-long sky table (upper hemisphere; the horizon row below it)."""
    h, w = sky.shape[0], sky.shape[1]
    theta = math.acos(min(1.0, max(0.0, d[2])))  # below the horizon: the horizon's radiance
    phi = math.atan2(d[0], d[1])
    if phi < 0.0:
        phi += 2.0 * math.pi
    fy = theta / (0.5 * math.pi) * h - 0.5
    fx = phi / (2.0 * math.pi) * w - 0.5
    iy = math.floor(fy)
    ix = math.floor(fx)
    wy, wx = fy - iy, fx - ix
    y0, y1 = min(max(iy, 0), h - 1), min(max(iy + 1, 0), h - 1)
    x0, x1 = ix % w, (ix + 1) % w
    for c in range(3):
        top = (1.0 - wx) * sky[y0, x0, c] + wx * sky[y0, x1, c]
        bot = (1.0 - wx) * sky[y1, x0, c] + wx * sky[y1, x1, c]
        out[c] = (1.0 - wy) * top + wy * bot


@njit(cache=True)
def sun_at(h: float, sun: np.ndarray, out: np.ndarray) -> None:
    """Solar irradiance [per channel] normal to the beam at height h: the ground value sun[4:7] times
    exp(m (tau_R (1 - exp(-h / H_R)) + tau_A (1 - exp(-h / H_A)))), the atmosphere below h taken off.
    sun = [dx, dy, dz, on, E0 r, g, b, m, tauR r, g, b, tauA r, g, b, H_R, H_A]."""
    hh = max(h, 0.0)
    fr = 1.0 - math.exp(-hh / sun[14])
    fa = 1.0 - math.exp(-hh / sun[15])
    for c in range(3):
        out[c] = sun[4 + c] * math.exp(sun[7] * (sun[8 + c] * fr + sun[11 + c] * fa))


# -- the path tracer --------------------------------------------------------------------------------------


@njit(cache=True, parallel=True)
def ray_transmittances(
    ext: np.ndarray,
    typ: np.ndarray,
    maj: np.ndarray,
    gi: np.ndarray,
    gf: np.ndarray,
    n_types: int,
    camera: np.ndarray,
    directions: np.ndarray,
    estimates: int,
    seed: int,
    out: np.ndarray,
) -> None:
    """The mean of ``estimates`` ratio-tracked transmittances from ``camera`` along each of
    ``directions`` (N, 3) into ``out`` (N,): the light of the solar disc that reaches the camera."""
    for i in prange(directions.shape[0]):
        state = seed_state(seed, i)
        o = np.empty(3)
        d = np.empty(3)
        acc = np.zeros(1 + n_types)
        rec = np.empty((RECORDS, 3))
        nrec = np.zeros(1, dtype=np.int64)
        total = 0.0
        for _s in range(estimates):
            for c in range(3):
                o[c] = camera[c]
                d[c] = directions[i, c]
            nrec[0] = 0
            total += transmittance(ext, typ, maj, gi, gf, o, d, state, acc, rec, nrec)
        out[i] = total / estimates


@njit(cache=True, parallel=True)
def render_pixels(
    ext: np.ndarray,
    typ: np.ndarray,
    maj: np.ndarray,
    gi: np.ndarray,
    gf: np.ndarray,
    tp: np.ndarray,
    n_labels: int,
    sky: np.ndarray,
    sun: np.ndarray,
    ground: np.ndarray,
    camera: np.ndarray,
    centre: np.ndarray,
    du: np.ndarray,
    dv: np.ndarray,
    pixel_ids: np.ndarray,
    spp: int,
    max_bounces: int,
    seed: int,
    radiance: np.ndarray,
    trans: np.ndarray,
    dist: np.ndarray,
    labels: np.ndarray,
) -> None:
    """Path-trace ``spp`` jittered rays per pixel.

    Per pixel it writes ``radiance`` (3): the light scattered towards the camera by the clouds (the
    unscattered background is the caller's: ``trans`` times the clear-sky pixel); ``trans``: the
    transmittance of the primary rays (ratio tracking); ``dist``: the mean distance to the first
    scattering, weighted by its probability (0 where nothing scatters); ``labels`` (n_labels): the
    probability that the first scattering is in each type.
    ground = [albedo r, g, b, bounce on, curved, solid]: without a solid ground (a furnace test),
    downward paths escape to the sky table as upward ones do.
    """
    n = centre.shape[0]
    n_types = tp.shape[0]
    for i in prange(n):
        state = seed_state(seed, pixel_ids[i])
        o = np.empty(3)
        d = np.empty(3)
        nd = np.empty(3)
        thr = np.empty(3)
        lrgb = np.empty(3)
        esun = np.empty(3)
        acc = np.zeros(1 + n_types)
        dummy = np.zeros(1 + n_types)
        nrm = np.empty(3)
        xs = np.empty(3)
        rec = np.empty((RECORDS, 3))
        nrec = np.zeros(1, dtype=np.int64)
        none = np.empty((0, 3))
        nnone = np.zeros(1, dtype=np.int64)
        sum_l = np.zeros(3)
        sum_t = 0.0
        for _s in range(spp):
            u1, u2 = rand(state) - 0.5, rand(state) - 0.5
            for c in range(3):
                d[c] = centre[i, c] + u1 * du[i, c] + u2 * dv[i, c]
            norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            for c in range(3):
                d[c] /= norm
                o[c] = camera[c]
            nrec[0] = 0
            sum_t += transmittance(ext, typ, maj, gi, gf, o, d, state, acc, rec, nrec)
            # Single scattering of sunlight along the primary ray from the ratio-tracked collision
            # probabilities: every tentative collision adds p ssa phase E T_sun, an estimator of the
            # first event's sunlight with far less noise in thin cloud than one delta-tracked event.
            # The delta-tracked path then leaves out the sun at its first event. If the record
            # overflowed, the path's own first event takes the sun instead.
            ratio_sun = sun[3] != 0.0 and nrec[0] >= 0
            if ratio_sun:
                nd[0], nd[1], nd[2] = sun[0], sun[1], sun[2]
                cos_s = d[0] * sun[0] + d[1] * sun[1] + d[2] * sun[2]
                for k in range(nrec[0]):
                    tk, pk, typek = rec[k, 0], rec[k, 1], int(rec[k, 2])
                    if typek < 0:
                        continue
                    if pk < 1.0e-3:  # roulette: deep inside a cloud, most records weigh next to nothing
                        if rand(state) * 1.0e-3 >= pk:
                            continue
                        pk = 1.0e-3
                    for c in range(3):
                        xs[c] = o[c] + tk * d[c]
                    ts = transmittance(ext, typ, maj, gi, gf, xs, nd, state, dummy, none, nnone)
                    if ts > 0.0:
                        w = pk * tp[typek, 1] * phase_eval(tp, typek, cos_s) * ts
                        sun_at(height_of(xs[0], xs[1], xs[2], int(ground[4])), sun, esun)
                        for c in range(3):
                            sum_l[c] += w * esun[c]
            thr[0], thr[1], thr[2] = 1.0, 1.0, 1.0
            # Forced first collision: pick one recorded tentative collision with probability p_k / P
            # and weight the path by P = sum p_k, the probability that the ray scatters at all. Every
            # sample then scatters (unbiased: the expectation is that of the collision estimator),
            # instead of thin cloud scattering in a few samples out of many, as delta tracking has it.
            pending = False
            t_first, tt_first = math.inf, -1
            if nrec[0] >= 0:
                total = 0.0
                for k in range(nrec[0]):
                    if rec[k, 2] >= 0.0:
                        total += rec[k, 1]
                if total <= 0.0:
                    continue
                pick = rand(state) * total
                run = 0.0
                for k in range(nrec[0]):
                    if rec[k, 2] < 0.0:
                        continue
                    run += rec[k, 1]
                    t_first, tt_first = rec[k, 0], int(rec[k, 2])
                    if run >= pick:
                        break
                for c in range(3):
                    thr[c] = total
                pending = True
            events = 0
            primary = True
            while True:
                if pending:
                    t, tt = t_first, tt_first
                    pending = False
                else:
                    t, tt = free_flight(ext, typ, maj, gi, gf, o, d, state, dummy, none, nnone)
                if t == math.inf:
                    if primary:
                        break
                    tg = math.inf
                    if ground[5] != 0.0:
                        tg = ground_hit(o[0], o[1], o[2], d[0], d[1], d[2], int(ground[4]))
                    if tg < math.inf:
                        if ground[3] == 0.0 or events >= max_bounces:
                            break
                        events += 1
                        for c in range(3):
                            o[c] = o[c] + tg * d[c]
                        # the local up of the ground point
                        if ground[4] != 0.0:
                            nx, ny, nz = o[0], o[1], o[2] + R_EARTH
                            nn = math.sqrt(nx * nx + ny * ny + nz * nz)
                            nx, ny, nz = nx / nn, ny / nn, nz / nn
                            o[0] += nx * 0.01
                            o[1] += ny * 0.01
                            o[2] += nz * 0.01
                        else:
                            nx, ny, nz = 0.0, 0.0, 1.0
                            o[2] = 0.01
                        for c in range(3):
                            thr[c] *= ground[c]
                        cs = nx * sun[0] + ny * sun[1] + nz * sun[2]
                        if sun[3] != 0.0 and cs > 0.0:
                            nd[0], nd[1], nd[2] = sun[0], sun[1], sun[2]
                            ts = transmittance(ext, typ, maj, gi, gf, o, nd, state, dummy, none, nnone)
                            if ts > 0.0:
                                sun_at(0.0, sun, esun)
                                for c in range(3):
                                    sum_l[c] += thr[c] * esun[c] * cs * ts / math.pi
                        # cosine-weighted new direction about the normal
                        r2 = rand(state)
                        nrm[0], nrm[1], nrm[2] = nx, ny, nz
                        rotate_about(nrm, math.sqrt(1.0 - r2), 2.0 * math.pi * rand(state), d)
                        continue
                    sky_lookup(sky, d, lrgb)
                    for c in range(3):
                        sum_l[c] += thr[c] * lrgb[c]
                    break
                events += 1
                if events > max_bounces:
                    break
                for c in range(3):
                    o[c] = o[c] + t * d[c]
                first = primary
                primary = False
                ssa = tp[tt, 1]
                for c in range(3):
                    thr[c] *= ssa
                if sun[3] != 0.0 and not (first and ratio_sun):
                    nd[0], nd[1], nd[2] = sun[0], sun[1], sun[2]
                    ts = transmittance(ext, typ, maj, gi, gf, o, nd, state, dummy, none, nnone)
                    if ts > 0.0:
                        ph = phase_eval(tp, tt, d[0] * sun[0] + d[1] * sun[1] + d[2] * sun[2])
                        sun_at(height_of(o[0], o[1], o[2], int(ground[4])), sun, esun)
                        for c in range(3):
                            sum_l[c] += thr[c] * ph * esun[c] * ts
                # Russian roulette once the throughput has fallen (absorption, a dark ground): a path
                # that keeps all its energy (single-scattering albedo 1) is never cut, so no weight grows
                q = max(thr[0], max(thr[1], thr[2]))
                if events >= 3 and q < 0.95:
                    if rand(state) >= q:
                        break
                    for c in range(3):
                        thr[c] /= q
                mu = phase_sample_cos(tp, tt, state)
                rotate_about(d, mu, 2.0 * math.pi * rand(state), nd)
                for c in range(3):
                    d[c] = nd[c]
        for c in range(3):
            radiance[i, c] = sum_l[c] / spp
        trans[i] = sum_t / spp
        opacity = 0.0
        for k in range(n_types):
            opacity += acc[1 + k]
        dist[i] = acc[0] / opacity if opacity > 0.0 else 0.0
        for k in range(n_types):
            lab = int(tp[k, 6])
            if lab < n_labels:
                labels[i, lab] += acc[1 + k] / spp
