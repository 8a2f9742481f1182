"""The canonical working grid of classification.

Any input (a fisheye or a lat-long EXR/HDR, or an 8-bit JPEG/PNG) is resampled onto one canonical
*working grid*: an equidistant fisheye of ``size`` x ``size`` pixels (the zenith at the centre, 90 deg
at the rim). Features and clusters live on that grid, so a classifier works for any input size and
projection, and its patch sizes mean the same angles everywhere. Labels are carried back to every
input pixel through its direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from skytool.geometry import Fisheye, LatLong
from skytool.geometry.projection import Projection
from skytool.photo.box import block_mean
from skytool.photo.image import SkyImage


@dataclass(frozen=True)
class WorkGrid:
    """The canonical equidistant fisheye grid of ``size`` x ``size`` pixels."""

    size: int

    @property
    def fisheye(self) -> Fisheye:
        return Fisheye(self.size, self.size)

    def angles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        theta, phi, inside = self.fisheye.angles()
        return theta, phi, inside & (theta < np.pi / 2.0)


@dataclass
class WorkImage:
    """An image on the working grid: RGB, validity, directions, and how to carry labels back."""

    rgb: np.ndarray  # (S, S, 3) float32
    valid: np.ndarray  # (S, S) bool
    theta: np.ndarray
    phi: np.ndarray
    back_index: np.ndarray  # (H, W) int: flat working-grid index of every input pixel, -1 if none


def input_pixel_scale(projection: Projection, size: int) -> float:
    """Input pixels per working pixel near the zenith."""
    if isinstance(projection, LatLong):
        return projection.height / float(size)
    if isinstance(projection, Fisheye):
        return projection.horizon_radius / (size / 2.0)
    return 1.0


def to_work(image: SkyImage, size: int, use: tuple[str, ...] = ()) -> WorkImage:
    """Resample ``image`` (its unmasked pixels only, and those masked only for the reasons ``use``)
    onto the working grid of ``size``."""
    return to_works(image, size, (use,))[0]


def to_works(image: SkyImage, size: int, uses: tuple[tuple[str, ...], ...]) -> list[WorkImage]:
    """:func:`to_work` for each of ``uses`` at once: the grid's directions, the input's block means
    and the cells of every input pixel are worked out once (the block means over the pixels every use
    keeps, and each use's further pixels added to their blocks)."""
    grid = WorkGrid(size)
    wt, wp, winside = grid.angles()
    f = input_pixel_scale(image.projection, size)
    k = round(f)
    h, w = image.shape
    x, y, inside = image.projection.pixel_of(wt, wp)
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    pool = k >= 2 and h >= 2 * k and w >= 2 * k
    if pool:
        # Area-average k x k blocks first (the input is finer than the grid), then interpolate.
        x, y = x / k, y / k
    coords = np.stack([y - 0.5, x - 0.5])
    wrap = "grid-wrap" if isinstance(image.projection, LatLong) else "nearest"
    index, binside = grid_index(image, size)
    strict = ~image.masked_except(())
    if pool:
        base_rgb = block_mean(np.where(strict[..., None], image.pixels, np.float32(0.0)), k)
        base_weight = block_mean(strict.astype(np.float32), k)
    out: list[WorkImage] = []
    for use in uses:
        keep = ~image.masked_except(use) if use else strict
        if pool:
            rgb, weight = base_rgb, base_weight
            extra = keep & ~strict
            if extra.any():
                hk, wk = rgb.shape[:2]
                ey, ex = np.nonzero(extra[: hk * k, : wk * k])
                block = (ey // k) * wk + ex // k
                add = [np.bincount(block, weights=image.pixels[ey, ex, c], minlength=hk * wk) for c in range(3)]
                rgb = rgb + (np.stack(add, axis=-1) / (k * k)).reshape(hk, wk, 3).astype(np.float32)
                weight = weight + (np.bincount(block, minlength=hk * wk) / (k * k)).reshape(hk, wk).astype(np.float32)
        else:
            rgb = np.where(keep[..., None], image.pixels, np.float32(0.0)).astype(np.float32)
            weight = keep.astype(np.float32)
        wsum = ndimage.map_coordinates(weight, coords, order=1, mode=wrap)
        planes = np.ascontiguousarray(np.moveaxis(rgb, 2, 0))  # (one contiguous plane per channel)
        res = np.stack([ndimage.map_coordinates(p, coords, order=1, mode=wrap) for p in planes], axis=-1)
        valid = winside & np.asarray(inside) & (wsum > 0.5)
        with np.errstate(invalid="ignore", divide="ignore"):
            res = np.where(valid[..., None], res / np.maximum(wsum, 1e-6)[..., None], 0.0).astype(np.float32)
        back = np.where(binside & keep, index, -1)
        out.append(WorkImage(res, valid, wt, wp, back))
    return out


def grid_index(image: SkyImage, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) flat working-grid index of every input pixel's direction, and whether it lies on the grid
    (worked out once per image and size; the arrays are read-only)."""
    if size not in image._grid:
        if input_pixel_scale(image.projection, size) >= 2.0:
            bx, by, inside = _work_pixel_of(image.theta, image.phi, size)
        else:
            # A grid about as fine as the input or finer: input pixel centres fall on cell edges
            # (a 192-px render on 256 cells: every third one), and float32 would break those ties
            # otherwise than float64 always has.
            bx, by, inside = WorkGrid(size).fisheye.pixel_of(image.theta, image.phi)
        ix = np.clip(np.asarray(bx).astype(np.int64), 0, size - 1)
        iy = np.clip(np.asarray(by).astype(np.int64), 0, size - 1)
        index, ok = iy * size + ix, np.array(inside, dtype=bool)
        index.flags.writeable = False
        ok.flags.writeable = False
        image._grid[size] = (index, ok)
    return image._grid[size]


def _work_pixel_of(theta: np.ndarray, phi: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``WorkGrid(size).fisheye.pixel_of`` (equidistant, centred, north up) in float32: a megapixel
    frame's cells in a third of the time; a position moves by under 1e-4 px (on a 1024 px frame, 3 of
    its million pixels change cell)."""
    t = np.clip(np.asarray(theta, dtype=np.float32), np.float32(0.0), np.float32(np.pi / 2.0))
    p = np.asarray(phi, dtype=np.float32)
    r = t * np.float32(size / np.pi)
    half = np.float32(size / 2.0)
    x = half - r * np.sin(p)
    y = half - r * np.cos(p)
    inside = (np.asarray(theta) <= np.pi / 2.0) & (x >= 0) & (x < size) & (y >= 0) & (y < size)
    return x, y, inside


def labels_to_work(labels: np.ndarray, image: SkyImage, size: int, masked: int = 255) -> np.ndarray:
    """Carry a per-pixel label map of ``image`` to the working grid (the label at each grid direction)."""
    wt, wp, winside = WorkGrid(size).angles()
    x, y, inside = image.projection.pixel_of(wt, wp)
    h, w = image.shape
    ix = np.clip(np.asarray(x).astype(np.int64), 0, w - 1)
    iy = np.clip(np.asarray(y).astype(np.int64), 0, h - 1)
    out = labels[iy, ix]
    return np.where(winside & np.asarray(inside), out, masked).astype(labels.dtype)
