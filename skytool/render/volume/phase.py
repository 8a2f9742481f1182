"""Phase functions of the volume kernels: Henyey-Greenstein and the HG + Draine blend of water clouds,
evaluated and sampled, and the rotation of a direction about another."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from skytool.render.volume.columns import TP_ALPHA, TP_G, TP_G_DRAINE, TP_PHASE, TP_W_DRAINE
from skytool.render.volume.rng import rand

INV_4PI = 1.0 / (4.0 * math.pi)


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
    if tp[t, TP_PHASE] == 0.0:
        return hg_eval(cos_t, tp[t, TP_G])
    w = tp[t, TP_W_DRAINE]
    return (1.0 - w) * hg_eval(cos_t, tp[t, TP_G]) + w * draine_eval(cos_t, tp[t, TP_G_DRAINE], tp[t, TP_ALPHA])


@njit(cache=True)
def phase_sample_cos(tp: np.ndarray, t: int, state: np.ndarray) -> float:
    """cos theta sampled from the type's phase function (the HG + Draine blend by its components;
    Draine's lobe by rejection from HG with acceptance (1 + alpha mu^2) / (1 + alpha))."""
    if tp[t, TP_PHASE] == 0.0:
        return hg_sample_cos(tp[t, TP_G], rand(state))
    if rand(state) >= tp[t, TP_W_DRAINE]:
        return hg_sample_cos(tp[t, TP_G], rand(state))
    g, alpha = tp[t, TP_G_DRAINE], tp[t, TP_ALPHA]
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
