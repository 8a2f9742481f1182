"""The path tracer: next-event estimation of the sun, escape to the sky table, the Lambertian ground
bounce and Russian roulette, per pixel in parallel (``prange``).

Each pixel has its own random stream, derived from the seed and the pixel's index alone, so the output
does not depend on the number of threads. The kernels take their arrays as named tuples
(:class:`Medium`, :class:`Light`, :class:`Rays`, :class:`Traced`), whose rows have the named columns of
:mod:`skytool.render.volume.columns`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from skytool.render.volume.columns import (
    GROUND_ALBEDO,
    GROUND_BOUNCE,
    GROUND_CURVED,
    GROUND_SOLID,
    SUN_AIR_MASS,
    SUN_DX,
    SUN_DY,
    SUN_DZ,
    SUN_E0,
    SUN_H_AEROSOL,
    SUN_H_RAYLEIGH,
    SUN_ON,
    SUN_TAU_A,
    SUN_TAU_R,
    TP_LABEL,
    TP_SSA,
)
from skytool.render.volume.phase import phase_eval, phase_sample_cos, rotate_about
from skytool.render.volume.rng import rand, seed_state
from skytool.render.volume.tracking import R_EARTH, RECORDS, free_flight, ground_hit, height_of, transmittance


class Medium(NamedTuple):
    """The packed cloud grids: flat extinction [m-1], type index and majorant, and the rows per grid
    (``gi``, ``gf``) and per type (``tp``)."""

    ext: np.ndarray
    typ: np.ndarray
    maj: np.ndarray
    gi: np.ndarray
    gf: np.ndarray
    tp: np.ndarray


class Light(NamedTuple):
    """The lat-long sky table of the upper hemisphere (h, w, 3), the sun row and the ground row."""

    sky: np.ndarray
    sun: np.ndarray
    ground: np.ndarray


class Rays(NamedTuple):
    """The camera (3,), and per pixel its centre direction, the direction's change across the pixel in
    x and y (N, 3 each), and the pixel's index (N,), which seeds its random stream."""

    camera: np.ndarray
    centre: np.ndarray
    du: np.ndarray
    dv: np.ndarray
    ids: np.ndarray


class Traced(NamedTuple):
    """What the tracer writes per pixel (see :func:`render_pixels`)."""

    radiance: np.ndarray  # (N, 3)
    trans: np.ndarray  # (N,)
    dist: np.ndarray  # (N,)
    labels: np.ndarray  # (N, n_labels)

    @staticmethod
    def zeros(n: int, n_labels: int) -> Traced:
        return Traced(np.zeros((n, 3)), np.zeros(n), np.zeros(n), np.zeros((n, n_labels)))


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
    fr = 1.0 - math.exp(-hh / sun[SUN_H_RAYLEIGH])
    fa = 1.0 - math.exp(-hh / sun[SUN_H_AEROSOL])
    for c in range(3):
        out[c] = sun[SUN_E0 + c] * math.exp(sun[SUN_AIR_MASS] * (sun[SUN_TAU_R + c] * fr + sun[SUN_TAU_A + c] * fa))


@njit(cache=True, parallel=True)
def ray_transmittances(medium: Medium, camera: np.ndarray, directions: np.ndarray, estimates: int, seed: int,
                       out: np.ndarray) -> None:  # fmt: skip
    """The mean of ``estimates`` ratio-tracked transmittances from ``camera`` along each of
    ``directions`` (N, 3) into ``out`` (N,): the light of the solar disc that reaches the camera."""
    ext, typ, maj, gi, gf = medium.ext, medium.typ, medium.maj, medium.gi, medium.gf
    n_types = medium.tp.shape[0]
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


def render_pixels(medium: Medium, light: Light, rays: Rays, spp: int, max_bounces: int, seed: int, out: Traced) -> None:
    """Path-trace ``spp`` jittered rays per pixel of ``rays`` through ``medium``, lit by ``light``, into
    ``out`` (see :func:`_render_pixels`)."""
    _render_pixels(*medium, *light, *rays, spp, max_bounces, seed, *out)


@njit(cache=True, parallel=True)
def _render_pixels(
    ext: np.ndarray,
    typ: np.ndarray,
    maj: np.ndarray,
    gi: np.ndarray,
    gf: np.ndarray,
    tp: np.ndarray,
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

    Called through :func:`render_pixels`, which takes the arrays as named tuples. The kernel itself
    takes them flat: inside a ``prange`` loop, numba 0.6x wrote nothing back to a 1-D array that came
    out of a tuple argument (``trans`` stayed 0), so the tuples are unpacked before the call. The
    function is one loop over the pixels whose body is one path per sample; its events share a dozen
    small state arrays and a record, so it is kept whole (over 80 lines) rather than split into
    kernels that would pass all of them on.

    Per pixel it writes ``radiance`` (3): the light scattered towards the camera by the clouds (the
    unscattered background is the caller's: ``trans`` times the clear-sky pixel); ``trans``: the
    transmittance of the primary rays (ratio tracking); ``dist``: the mean distance to the first
    scattering, weighted by its probability (0 where nothing scatters); ``labels`` (n_labels): the
    probability that the first scattering is in each type.
    The ground row (:mod:`.columns`): without a solid ground (a furnace test),
    downward paths escape to the sky table as upward ones do.
    """
    n_labels = labels.shape[1]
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
            ratio_sun = sun[SUN_ON] != 0.0 and nrec[0] >= 0
            if ratio_sun:
                nd[0], nd[1], nd[2] = sun[SUN_DX], sun[SUN_DY], sun[SUN_DZ]
                cos_s = d[0] * sun[SUN_DX] + d[1] * sun[SUN_DY] + d[2] * sun[SUN_DZ]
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
                        w = pk * tp[typek, TP_SSA] * phase_eval(tp, typek, cos_s) * ts
                        sun_at(height_of(xs[0], xs[1], xs[2], int(ground[GROUND_CURVED])), sun, esun)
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
                    if ground[GROUND_SOLID] != 0.0:
                        tg = ground_hit(o[0], o[1], o[2], d[0], d[1], d[2], int(ground[GROUND_CURVED]))
                    if tg < math.inf:
                        if ground[GROUND_BOUNCE] == 0.0 or events >= max_bounces:
                            break
                        events += 1
                        for c in range(3):
                            o[c] = o[c] + tg * d[c]
                        # the local up of the ground point
                        if ground[GROUND_CURVED] != 0.0:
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
                            thr[c] *= ground[GROUND_ALBEDO + c]
                        cs = nx * sun[SUN_DX] + ny * sun[SUN_DY] + nz * sun[SUN_DZ]
                        if sun[SUN_ON] != 0.0 and cs > 0.0:
                            nd[0], nd[1], nd[2] = sun[SUN_DX], sun[SUN_DY], sun[SUN_DZ]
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
                ssa = tp[tt, TP_SSA]
                for c in range(3):
                    thr[c] *= ssa
                if sun[SUN_ON] != 0.0 and not (first and ratio_sun):
                    nd[0], nd[1], nd[2] = sun[SUN_DX], sun[SUN_DY], sun[SUN_DZ]
                    ts = transmittance(ext, typ, maj, gi, gf, o, nd, state, dummy, none, nnone)
                    if ts > 0.0:
                        ph = phase_eval(tp, tt, d[0] * sun[SUN_DX] + d[1] * sun[SUN_DY] + d[2] * sun[SUN_DZ])
                        sun_at(height_of(o[0], o[1], o[2], int(ground[GROUND_CURVED])), sun, esun)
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
            lab = int(tp[k, TP_LABEL])
            if lab < n_labels:
                labels[i, lab] += acc[1 + k] / spp
