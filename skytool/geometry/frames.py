"""The world frame: ENU (+x east, +y north, +z up), azimuth clockwise from north, theta from +z."""

from __future__ import annotations

import numpy as np


def direction_from_angles(theta: np.ndarray | float, phi: np.ndarray | float, dtype: type = np.float64) -> np.ndarray:
    """Unit vectors (..., 3) for zenith angle ``theta`` [rad] and azimuth ``phi`` [rad].

    ``(sin theta sin phi, sin theta cos phi, cos theta)``: phi = 0 looks north, pi/2 east. The inputs
    broadcast, and the sines and cosines are taken at the inputs' own sizes.
    """
    theta = np.asarray(theta, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    st, ct = np.sin(theta).astype(dtype), np.cos(theta).astype(dtype)
    sp, cp = np.sin(phi).astype(dtype), np.cos(phi).astype(dtype)
    shape = np.broadcast_shapes(theta.shape, phi.shape)
    out: np.ndarray = np.empty((*shape, 3), dtype=dtype)
    np.multiply(st, sp, out=out[..., 0])
    np.multiply(st, cp, out=out[..., 1])
    out[..., 2] = ct
    return out


def angles_from_direction(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zenith angle theta in [0, pi] and azimuth phi in [0, 2 pi) [rad] of vectors (..., 3)."""
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    theta = np.arctan2(np.hypot(x, y), z)
    phi = np.mod(np.arctan2(x, y), 2.0 * np.pi)
    return theta, phi


def cos_angle_to(theta: np.ndarray, phi: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Cosine of the angle between the views (``theta``, ``phi``) [rad] and a unit ``direction`` (3,)."""
    st = np.sin(theta)
    return (st * np.sin(phi)) * direction[0] + (st * np.cos(phi)) * direction[1] + np.cos(theta) * direction[2]


def sun_direction(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit vector towards the sun from its elevation and azimuth [deg]."""
    return direction_from_angles(np.radians(90.0 - elevation_deg), np.radians(azimuth_deg))


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle [rad] between unit vectors, accurate near 0 and pi (atan2 of cross and dot)."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return np.arctan2(cross, dot)
