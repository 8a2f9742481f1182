"""The image on the work grid: target radiance, majority labels, and the masked pixels filled."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from skytool.clouds.types import CIRRUS, CLEAR, MASKED, STRATUS
from skytool.geometry import LatLong
from skytool.geometry.sun import SunPosition
from skytool.photo.image import GLARE_CORE_DEG, SkyImage, angle_to_sun
from skytool.reconstruct.quality import CLOUD_LABELS, CLOUD_SHARE


@dataclass
class WorkTarget:
    """The image on the work grid: target radiance, labels and which pixels count."""

    projection: LatLong
    rgb: np.ndarray  # (H, W, 3) area-averaged radiance of the good input pixels
    labels: np.ndarray  # (H, W) uint8 majority label, MASKED where nothing counts
    valid: np.ndarray  # (H, W) bool: above the horizon and covered by good input pixels
    theta: np.ndarray  # (H, W)
    phi: np.ndarray  # (H, W)

    #: Labels for the volume: ``labels``, with the masked pixels of the sky (glare, saturation) taking
    #: the nearest valid pixel's label, except at the visible sun itself (clear).
    filled: np.ndarray | None = None

    @property
    def cloud(self) -> np.ndarray:
        """The cloud pixels that the optimisation fits."""
        return self.valid & np.isin(self.labels, CLOUD_LABELS)

    @property
    def volume_cloud(self) -> np.ndarray:
        """The cloud pixels of the volume: those fitted and the masked ones among clouds."""
        labels = self.labels if self.filled is None else self.filled
        return (self.theta < np.pi / 2) & np.isin(labels, CLOUD_LABELS)

    def nearest_fitted(self) -> np.ndarray:
        """For each volume cloud pixel, the index (among the fitted cloud pixels) of the nearest one."""
        cloud = self.cloud
        index = np.full(cloud.shape, -1, dtype=np.int64)
        index[cloud] = np.arange(int(np.count_nonzero(cloud)))
        if not cloud.any():
            return np.zeros(int(np.count_nonzero(self.volume_cloud)), dtype=np.int64)
        _, (iy, ix) = distance_transform_edt(~cloud, return_indices=True)
        return index[iy, ix][self.volume_cloud]


def to_work_grid(image: SkyImage, labels: np.ndarray, width: int, disc_visible: bool = True) -> WorkTarget:
    """Area-average ``image`` (and a majority vote of ``labels``) onto a ``width``-wide lat-long grid."""
    proj = LatLong(width)
    h, w = proj.height, proj.width
    good = ~image.masked & (labels != MASKED)
    th, ph = image.theta[good], image.phi[good]
    x, y, inside = proj.pixel_of(th, ph)
    idx = (y.astype(np.int64) * w + x.astype(np.int64))[inside]
    weight = image.projection.solid_angles()
    weight = np.broadcast_to(weight, image.shape)[good][inside]
    n = h * w
    total = np.bincount(idx, weights=weight, minlength=n)
    sums = np.stack(
        [np.bincount(idx, weights=weight * image.pixels[..., c][good][inside], minlength=n) for c in range(3)], axis=-1
    )
    raw = labels[good][inside].astype(np.int64)
    lab = np.where(raw > STRATUS, CLEAR, raw)
    votes = np.zeros((n, STRATUS + 1))
    np.add.at(votes, (idx, lab), weight)
    with np.errstate(invalid="ignore", divide="ignore"):
        rgb = sums / total[:, None]
    th_rows, ph_cols, _ = proj.angles()
    theta = np.broadcast_to(th_rows, (h, w))
    phi = np.broadcast_to(ph_cols, (h, w))
    valid = (total > 0).reshape(h, w) & (theta < np.pi / 2)
    cloud_votes = votes[:, 1:]
    is_cloud = cloud_votes.sum(axis=1) >= CLOUD_SHARE * np.maximum(votes.sum(axis=1), 1e-300)
    out = np.where(is_cloud, 1 + np.argmax(cloud_votes, axis=1), CLEAR).reshape(h, w)
    out = np.where(valid, out, MASKED).astype(np.uint8)
    rgb = np.where(valid[..., None], rgb.reshape(h, w, 3), 0.0)
    work = WorkTarget(proj, rgb.astype(np.float64), out, valid, theta, phi)
    work.filled = fill_masked(work, image.sun if disc_visible else None)
    return work


def fill_masked(work: WorkTarget, sun: SunPosition | None) -> np.ndarray:
    sky = work.theta < np.pi / 2
    holes = sky & ~work.valid
    if not holes.any() or not work.valid.any():
        return work.labels
    _, (iy, ix) = distance_transform_edt(~work.valid, return_indices=True)
    filled = np.where(holes, work.labels[iy, ix], work.labels)
    if sun is not None:
        gamma = np.degrees(angle_to_sun(work.theta, work.phi, sun))
        core = gamma < GLARE_CORE_DEG
        filled = np.where(
            holes & core, disc_label(work.labels[work.valid & ~core & (gamma < 2 * GLARE_CORE_DEG)]), filled
        )
    return filled.astype(np.uint8)


def disc_label(ring: np.ndarray) -> int:
    """The label of the masked core around a visible sun, from the labels of the ring around it.

    Water clouds do not let a solar disc through, so a disc among them is seen through a gap, and
    the core is clear. Cirrus does (optical depth 0.03-3): a disc whose ring is mostly cirrus is seen
    through it, dimmed, and the core is cirrus. Left clear, the synthetic cirrus passed 0.93 of the
    sun where the original passes 0.45 (+35 % irradiance)."""
    if ring.size and np.count_nonzero(ring == CIRRUS) > 0.5 * ring.size:
        return CIRRUS
    return CLEAR
