"""Aerial perspective: the air between the camera and a cloud.

A cloud seen low on the sky lies tens of kilometres away (a base at 1.5 km, 5 deg above the horizon, is
17 km off), behind the hazy lower atmosphere. Its light reaches the camera dimmed by the air's
extinction ``exp(-tau(s))``, and the air in front of it adds its own in-scattered light (Preetham et
al. 1999, section 6, "aerial perspective": ``L = L0 tau + L_in``). The clear sky in the same direction
is the in-scattered light of the whole line of sight, so the air light in front of a cloud at distance
``s`` is taken as the share of it that the first ``s`` metres hold:

    L_in(s) = L_clear (1 - exp(-tau(s))) / (1 - exp(-tau_inf)),

which is exact for a source function constant along the ray (the sunlight and skylight that the air
scatters change little over the lowest few kilometres). The optical depths are those of the sunlight
(:func:`skytool.render.volume.packing.sun_vector`): Rayleigh and aerosol, each with its own vertical
optical depth and scale height, integrated along the ray over the curved Earth.
"""

from __future__ import annotations

import numpy as np

from skytool.clouds.volume import distance_to_height
from skytool.render.volume.columns import SUN_H_AEROSOL, SUN_H_RAYLEIGH, SUN_TAU_A, SUN_TAU_R
from skytool.render.volume.tracking import R_EARTH

#: Gauss-Legendre nodes per integral (the integrands are smooth: an exponential or a Gaussian in t).
NODES = 32
#: The line of sight "to infinity" ends where the component's density has fallen by exp(-this).
SCALE_HEIGHTS = 14.0

_X, _W = np.polynomial.legendre.leggauss(NODES)


def _column(mu: np.ndarray, s: np.ndarray, camera_m: float, scale_m: float) -> np.ndarray:
    """The integral of ``exp(-h(t) / H)`` over ``t`` from 0 to ``s`` [m] along each ray, h the height
    above the curved Earth (chunks of pixels, so the (N, NODES) arrays stay small)."""
    out = np.empty(mu.shape)
    step = 65536
    for a in range(0, mu.size, step):
        m, d = mu[a : a + step, None], s[a : a + step, None]
        t = 0.5 * d * (_X[None, :] + 1.0)
        rc = R_EARTH + camera_m
        q = t * t + 2.0 * rc * m * t + rc * rc
        h = (q - R_EARTH * R_EARTH) / (np.sqrt(q) + R_EARTH)
        out[a : a + step] = 0.5 * d[:, 0] * (np.exp(-np.maximum(h, 0.0) / scale_m) @ _W)
    return out


def aerial_terms(directions: np.ndarray, distance: np.ndarray, sun_row: np.ndarray,
                 camera_m: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per ray (``directions`` (N, 3) unit, ``distance`` (N,) [m] to the cloud): the air's
    transmittance to the cloud and the share of the clear sky's light that the air in front of it
    holds, both (N, 3) in [0, 1]."""
    mu = np.clip(np.asarray(directions, dtype=np.float64)[:, 2], -1.0, 1.0)
    elevation = np.arcsin(mu)
    s = np.maximum(np.asarray(distance, dtype=np.float64), 0.0)
    tau_s = np.zeros((mu.size, 3))
    tau_inf = np.zeros((mu.size, 3))
    for first, column in ((SUN_TAU_R, SUN_H_RAYLEIGH), (SUN_TAU_A, SUN_H_AEROSOL)):
        scale = float(sun_row[column])
        tau = np.asarray(sun_row[first : first + 3], dtype=np.float64) / scale  # extinction at the ground [m-1]
        far = distance_to_height(elevation, SCALE_HEIGHTS * scale, camera_m)
        tau_s += _column(mu, np.minimum(s, far), camera_m, scale)[:, None] * tau[None, :]
        tau_inf += _column(mu, far, camera_m, scale)[:, None] * tau[None, :]
    transmit = np.exp(-tau_s)
    held = -np.expm1(-tau_s) / np.maximum(-np.expm1(-tau_inf), 1e-12)
    return transmit, np.clip(held, 0.0, 1.0)
