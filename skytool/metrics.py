"""Error metrics of DOMAIN.md, so that numbers compare across stages.

* Relative RMSE of an envmap against a reference over the upper hemisphere, all channels, with
  solid-angle weights w: ``sqrt(sum w (p - r)^2 / sum w) / (sum w r / sum w)``.
* Horizontal irradiance ``E = sum L cos(theta) d(omega)`` over the upper hemisphere, and its relative
  error ``|E_p - E_r| / E_r`` per channel.

Both take an optional pixel ``mask`` (the cloud pixels, the valid ones). Path-traced images are noisy,
so the relative RMSE also has a noise-free form: given a second render independent of the first (and a
second reference, when the reference is a render too), ``sum w (p - r)(p' - r')`` has the squared
error of the expected images as its mean, where ``sum w (p - r)^2`` adds both images' variance.

The relative RMSE can also be taken at a coarser scale (``sigma_px``): every image is first smoothed
by a Gaussian within the mask (:func:`smooth_within`), so that it measures how well the shapes and the
shading match, without each pixel's own detail.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # metrics lies below geometry: it takes any projection, and imports none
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


#: The scale of the coarse relative RMSE of the cloud stages (Gaussian sigma): 1.4 pixels of the
#: 128-px evaluation grid. A cloud pixel there is well predicted from its neighbours only to 31-36 %
#: (README), so the per-pixel figure is mostly each pixel's own detail; at this scale it is the shapes.
COARSE_SIGMA_DEG = 4.0


def sigma_px_of(degrees: float, width: int) -> float:
    """A Gaussian sigma of ``degrees`` in pixels of a lat-long grid ``width`` pixels wide."""
    return degrees * width / 360.0


def smooth_within(values: np.ndarray, mask: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian smoothing of ``values`` (H, W) or (H, W, C) over the pixels of ``mask`` (H, W) alone
    (normalised convolution), wrapping across the columns as a lat-long map does in azimuth, and 0
    outside ``mask``. ``sigma_px`` is in pixels of the grid."""
    from scipy.ndimage import gaussian_filter

    v = np.asarray(values, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    den = gaussian_filter(m.astype(np.float64), sigma_px, mode=("nearest", "wrap"))
    if v.ndim == 2:
        num = gaussian_filter(np.where(m, v, 0.0), sigma_px, mode=("nearest", "wrap"))
    else:
        num = gaussian_filter(
            np.where(m[..., None], v, 0.0), (sigma_px, sigma_px, 0.0), mode=("nearest", "wrap", "nearest")
        )
        den = den[..., None]
        m = m[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(m, num / np.maximum(den, 1e-12), 0.0)


def relative_rmse(
    pred: np.ndarray,
    ref: np.ndarray,
    projection: Projection,
    *,
    mask: np.ndarray | None = None,
    pred_b: np.ndarray | None = None,
    ref_b: np.ndarray | None = None,
    sigma_px: float = 0.0,
) -> float:
    """DOMAIN.md's relative RMSE of ``pred`` against ``ref`` (H, W, C) over the upper hemisphere (and
    ``mask``); with ``pred_b`` (and ``ref_b``), independent second renders, its noise-free form; with
    ``sigma_px`` > 0, of the images smoothed within the pixels that count (:func:`smooth_within`)."""
    w, _ = upper_weights(projection, mask)
    if sigma_px > 0:
        inside = w > 0

        def coarse(image: np.ndarray | None) -> np.ndarray | None:
            return None if image is None else smooth_within(image, inside, sigma_px)

        pred, ref = smooth_within(pred, inside, sigma_px), smooth_within(ref, inside, sigma_px)
        pred_b, ref_b = coarse(pred_b), coarse(ref_b)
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


def irradiance_error(
    pred: np.ndarray, ref: np.ndarray, projection: Projection, mask: np.ndarray | None = None
) -> np.ndarray:
    """|E_p - E_r| / E_r per channel (over ``mask`` where it is given)."""
    e_p = horizontal_irradiance(pred, projection, mask)
    e_r = horizontal_irradiance(ref, projection, mask)
    return np.abs(e_p - e_r) / np.abs(e_r)
