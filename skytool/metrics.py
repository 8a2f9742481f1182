"""Error metrics of DOMAIN.md, so that numbers compare across stages.

* Relative RMSE of an envmap against a reference over the upper hemisphere, all channels, with
  solid-angle weights w: ``sqrt(sum w (p - r)^2 / sum w) / (sum w r / sum w)``.
* Horizontal irradiance ``E = sum L cos(theta) d(omega)`` over the upper hemisphere, and its relative
  error ``|E_p - E_r| / E_r`` per channel.
"""

from __future__ import annotations

import numpy as np

from skytool.geometry.projection import Projection


def upper_weights(projection: Projection) -> tuple[np.ndarray, np.ndarray]:
    """Solid angles (H, W) of the pixels whose centres are above the horizon, and cos(theta) (H, W)."""
    theta, _, valid = projection.angles()
    shape = (projection.height, projection.width)
    theta = np.broadcast_to(theta, shape)
    solid = np.broadcast_to(projection.solid_angles(), shape) * (theta < np.pi / 2.0)
    if valid is not None:
        solid = solid * valid
    return solid, np.cos(theta)


def relative_rmse(pred: np.ndarray, ref: np.ndarray, projection: Projection) -> float:
    """DOMAIN.md's relative RMSE of ``pred`` against ``ref`` (H, W, C) over the upper hemisphere."""
    w, _ = upper_weights(projection)
    p = np.asarray(pred, dtype=np.float64)
    r = np.asarray(ref, dtype=np.float64)
    wc = w[..., None] * np.ones(p.shape[-1])
    total = wc.sum()
    rmse = np.sqrt(np.sum(wc * (p - r) ** 2) / total)
    mean = np.sum(wc * r) / total
    return float(rmse / mean) if mean != 0 else float("inf")


def horizontal_irradiance(image: np.ndarray, projection: Projection) -> np.ndarray:
    """E per channel: sum of L cos(theta) d(omega) over the upper hemisphere."""
    w, cos_theta = upper_weights(projection)
    return np.tensordot(w * cos_theta, np.asarray(image, dtype=np.float64), axes=([0, 1], [0, 1]))


def irradiance_error(pred: np.ndarray, ref: np.ndarray, projection: Projection) -> np.ndarray:
    """|E_p - E_r| / E_r per channel."""
    e_p = horizontal_irradiance(pred, projection)
    e_r = horizontal_irradiance(ref, projection)
    return np.abs(e_p - e_r) / np.abs(e_r)
