"""Error metrics of DOMAIN.md, so that numbers compare across stages.

* Relative RMSE of an envmap against a reference over the upper hemisphere, all channels, with
  solid-angle weights w: ``sqrt(sum w (p - r)^2 / sum w) / (sum w r / sum w)``.
* Horizontal irradiance ``E = sum L cos(theta) d(omega)`` over the upper hemisphere, and its relative
  error ``|E_p - E_r| / E_r`` per channel.

Both take an optional pixel ``mask`` (the cloud pixels, the valid ones). Path-traced images are noisy,
so the relative RMSE also has a noise-free form: given a second render independent of the first (and a
second reference, when the reference is a render too), ``sum w (p - r)(p' - r')`` has the squared
error of the expected images as its mean, where ``sum w (p - r)^2`` adds both images' variance.
"""

from __future__ import annotations

import numpy as np

from skytool.geometry.projection import Projection


def upper_weights(projection: Projection, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Solid angles (H, W) of the pixels whose centres are above the horizon (and in ``mask``), and
    cos(theta) (H, W)."""
    theta, _, valid = projection.angles()
    shape = (projection.height, projection.width)
    theta = np.broadcast_to(theta, shape)
    solid = np.broadcast_to(projection.solid_angles(), shape) * (theta < np.pi / 2.0)
    if valid is not None:
        solid = solid * valid
    if mask is not None:
        solid = solid * mask
    return solid, np.cos(theta)


def relative_rmse(
    pred: np.ndarray,
    ref: np.ndarray,
    projection: Projection,
    *,
    mask: np.ndarray | None = None,
    pred_b: np.ndarray | None = None,
    ref_b: np.ndarray | None = None,
) -> float:
    """DOMAIN.md's relative RMSE of ``pred`` against ``ref`` (H, W, C) over the upper hemisphere (and
    ``mask``); with ``pred_b`` (and ``ref_b``), independent second renders, its noise-free form."""
    w, _ = upper_weights(projection, mask)
    p = np.asarray(pred, dtype=np.float64)
    r = np.asarray(ref, dtype=np.float64)
    wc = w[..., None] * np.ones(p.shape[-1])
    total = wc.sum()
    if total <= 0:
        return float("nan")
    if pred_b is None:
        square = np.sum(wc * (p - r) ** 2) / total
    else:
        rb = r if ref_b is None else np.asarray(ref_b, dtype=np.float64)
        square = max(float(np.sum(wc * (p - r) * (np.asarray(pred_b, dtype=np.float64) - rb)) / total), 0.0)
        r = 0.5 * (r + rb)
    mean = np.sum(wc * r) / total
    return float(np.sqrt(square) / mean) if mean != 0 else float("inf")


def horizontal_irradiance(image: np.ndarray, projection: Projection, mask: np.ndarray | None = None) -> np.ndarray:
    """E per channel: sum of L cos(theta) d(omega) over the upper hemisphere (and ``mask``)."""
    w, cos_theta = upper_weights(projection, mask)
    return np.tensordot(w * cos_theta, np.asarray(image, dtype=np.float64), axes=([0, 1], [0, 1]))


def irradiance_error(pred: np.ndarray, ref: np.ndarray, projection: Projection) -> np.ndarray:
    """|E_p - E_r| / E_r per channel."""
    e_p = horizontal_irradiance(pred, projection)
    e_r = horizontal_irradiance(ref, projection)
    return np.abs(e_p - e_r) / np.abs(e_r)
