"""The sun in a whole-sky image, where no option or metadata gives it.

HDR: the brightest (lightly smoothed) sky pixel, when it stands three times above the median sky. An
8-bit frame: the round clipped blob that the sun's glare lights most (:func:`_clipped_sun`), since a
well-exposed 8-bit sky is rarely three times darker than its clipped top.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from skytool.geometry.frames import direction_from_angles
from skytool.geometry.sun import SunPosition, sun_from_angles
from skytool.photo.box import box3

#: An 8-bit frame's sun: clipped pixels (at this fraction of the top level or above) ...
SUN_CLIP_LEVEL = 0.97
#: ... in the clipped blob with the most light around it, over this fraction of the frame's size.
SUN_GLARE_SIGMA = 0.04
#: ... counting a blob less the more its area exceeds this many discs of its thickest radius.
SUN_ROUND_MAX = 3.0
#: ... and a blob thinner than this many pixels (at its thickest) in proportion.
SUN_MIN_DEPTH = 4.0


def detect_sun_position(
    lum: np.ndarray, good: np.ndarray, theta: np.ndarray, phi: np.ndarray, *, low_dynamic_range: bool = False
) -> SunPosition | None:
    """The sun at the brightest (lightly smoothed) sky pixel, when it stands out from the sky; in an
    8-bit frame, where the sun is clipped (:func:`_clipped_sun`)."""
    if not good.any():
        return None
    if low_dynamic_range:
        found = _clipped_sun(lum, good, theta, phi)
        if found is not None:
            return found
    values = np.where(good, lum, 0.0)
    smooth = box3(values) / np.maximum(box3(good.astype(np.float32)), np.float32(1e-6))
    smooth = np.where(good, smooth, -1.0)
    iy, ix = np.unravel_index(int(np.argmax(smooth)), smooth.shape)
    median = float(np.median(lum[good]))
    if not smooth[iy, ix] > 3.0 * max(median, 1e-30):
        return None
    # Sub-pixel: the mean direction of the pixels around the peak, weighted by how far they rise
    # above half of it.
    h, w = lum.shape
    ys, xs = slice(max(iy - 4, 0), min(iy + 5, h)), slice(max(ix - 4, 0), min(ix + 5, w))
    patch = np.where(good[ys, xs], lum[ys, xs], 0.0)
    weight = np.maximum(patch - 0.5 * float(patch.max()), 0.0)
    d = direction_from_angles(theta[ys, xs], phi[ys, xs])
    mean = (d * weight[..., None]).sum(axis=(0, 1))
    norm = float(np.linalg.norm(mean))
    if not norm > 0:
        mean, norm = direction_from_angles(theta[iy, ix], phi[iy, ix]), 1.0
    return _sun_towards(mean / norm)


def _clipped_sun(lum: np.ndarray, good: np.ndarray, theta: np.ndarray, phi: np.ndarray) -> SunPosition | None:
    """The sun of an 8-bit frame: the round clipped blob with the brightest surround (the sun's
    glare), at its thickest point.

    An 8-bit sky is rarely three times darker than its clipped sun (a well-exposed median sits at 0.3-0.8
    of the top), so the brightest-pixel test cannot find it; the sun is instead the clipped region that
    its own glare lights up most. A clipped cloud far from the sun has less light around it."""
    values = np.where(good, lum, 0.0).astype(np.float32)
    top = float(values.max())
    if not top > 0:
        return None
    clipped = good & (values >= np.float32(SUN_CLIP_LEVEL * top))
    if np.count_nonzero(clipped) < 4:
        return None
    sigma = SUN_GLARE_SIGMA * min(lum.shape)
    # The glare's light is broad: smoothed on blocks of ``step`` pixels (a kernel of about 4 of them),
    # at a small part of the full frame's cost.
    step = max(1, int(sigma / 4.0))
    broad = _block_smoothed(values, good, step, sigma / step)
    regions, _ = ndimage.label(clipped)
    best, where = -1.0, (0, 0)
    for i, box in enumerate(ndimage.find_objects(regions), start=1):
        if box is None:
            continue
        blob = regions[box] == i
        area = int(np.count_nonzero(blob))
        if area < 4:
            continue
        # The sun's bloom is round: its thickest point (deepest inside the blob, measured on the blob's
        # own box) and its area agree with a disc. A bright horizon band or a clipped cloud edge is
        # long and thin for its area.
        d = ndimage.distance_transform_edt(np.pad(blob, 1))[1:-1, 1:-1]
        k = int(np.argmax(d))
        ky, kx = np.unravel_index(k, d.shape)
        compact = area / (np.pi * max(float(d.flat[k]), 1.0) ** 2)
        y, x = box[0].start + ky, box[1].start + kx
        yx = [[(y + 0.5) / step - 0.5], [(x + 0.5) / step - 0.5]]
        around = float(ndimage.map_coordinates(broad, yx, order=1, mode="nearest")[0])
        # Specks (a pixel or two of clipped horizon) count in proportion to their thickness.
        score = around * min(float(d.flat[k]), SUN_MIN_DEPTH) / max(1.0, compact / SUN_ROUND_MAX)
        if score > best:
            best, where = score, (y, x)
    if best <= 0:
        return None
    iy, ix = where
    return _sun_towards(direction_from_angles(theta[iy, ix], phi[iy, ix]))


def _block_smoothed(values: np.ndarray, good: np.ndarray, step: int, sigma: float) -> np.ndarray:
    """The Gaussian mean of ``values`` over the ``good`` pixels, on blocks of ``step`` x ``step``."""
    h, w = values.shape
    hs, ws = -(-h // step), -(-w // step)
    v = np.zeros((hs * step, ws * step), dtype=np.float32)
    g = np.zeros_like(v)
    v[:h, :w] = np.where(good, values, 0.0)
    g[:h, :w] = good
    v = v.reshape(hs, step, ws, step).sum(axis=(1, 3))
    g = g.reshape(hs, step, ws, step).sum(axis=(1, 3))
    return ndimage.gaussian_filter(v, sigma) / np.maximum(ndimage.gaussian_filter(g, sigma), np.float32(1e-6))


def _sun_towards(d: np.ndarray) -> SunPosition:
    """The sun in the unit direction ``d`` (x east, y north, z up), kept at or above the horizon."""
    elevation = float(np.degrees(np.arcsin(np.clip(d[2], -1.0, 1.0))))
    azimuth = float(np.degrees(np.arctan2(d[0], d[1])))
    return sun_from_angles(min(max(elevation, 0.0), 90.0), azimuth)
