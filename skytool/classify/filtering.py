"""Filtering a raw label map (small regions, the majority type within cloud, the overcast rule) and
the whole-sky figures of a map (coverage per type, the dominant type)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from skytool.classify.model import CLASS_IDS, WATER_TYPES
from skytool.clouds.types import CLEAR, LABEL_NAMES, MASKED, STRATOCUMULUS, STRATUS

#: Filtering on the working grid: majority window [px] and the area [px] below which a region is small.
MAJORITY_WINDOW = 7
MIN_REGION = 12
#: Overcast needs the sky within this zenith angle covered but for this fraction of clear pixels.
OVERCAST_ZENITH_DEG = 70.0
OVERCAST_MAX_CLEAR = 0.01
#: The whole sky is called clear below this cloud fraction, else by its most common cloud type.
CLEAR_SKY_BELOW = 0.05


def filter_labels(
    raw: np.ndarray, valid: np.ndarray, window: int | None = None, min_region: int = MIN_REGION, layers: bool = True
) -> np.ndarray:
    """Remove small isolated regions and take the majority cloud type within cloud regions: over a
    ``window`` for every type, and over each whole connected water cloud with ``layers``."""
    window = MAJORITY_WINDOW if window is None else window
    out = raw.copy()
    n = max(CLASS_IDS) + 1
    onehot = np.zeros((*raw.shape, n), dtype=np.float32)
    for c in CLASS_IDS:
        onehot[..., c] = valid & (raw == c)
    counts = ndimage.uniform_filter(onehot, size=(window, window, 1), mode="constant")
    # Small regions (of any class) take the most common other class around them.
    for c in CLASS_IDS:
        regions, nreg = ndimage.label(valid & (out == c))
        if nreg == 0:
            continue
        sizes = np.bincount(regions.ravel(), minlength=nreg + 1)
        small = (sizes < min_region) & (np.arange(nreg + 1) > 0)
        pix = small[regions]
        if pix.any():
            others = counts[pix].copy()
            others[:, c] = -1.0
            out[pix] = np.argmax(others, axis=1)
    # Majority of cloud types within cloud regions: the cloud/clear boundary stays where it is.
    cloud = valid & (out != CLEAR)
    onehot = np.zeros((*raw.shape, n), dtype=np.float32)
    for c in CLASS_IDS:
        if c != CLEAR:
            onehot[..., c] = cloud & (out == c)
    counts = ndimage.uniform_filter(onehot, size=(window, window, 1), mode="constant")
    counts[..., CLEAR] = -1.0
    majority = np.argmax(counts, axis=2)
    out = np.where(cloud, majority, out)
    if layers:
        out = _layer_majority(out, valid)
    return np.where(valid, out, MASKED).astype(np.uint8)


def overcast_rule(labels: np.ndarray, theta: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Overcast means the whole sky covered (8 oktas). Within ``OVERCAST_ZENITH_DEG`` of the zenith,
    where foreshortening does not hide the gaps: if clear sky shows there, overcast pixels are a broken
    layer (stratocumulus); if none does, a stratocumulus layer is an unbroken one (overcast)."""
    upper = valid & (theta < np.radians(OVERCAST_ZENITH_DEG))
    if not upper.any():
        return labels
    clear = np.count_nonzero(upper & (labels == CLEAR)) / np.count_nonzero(upper)
    if clear >= OVERCAST_MAX_CLEAR:
        return np.where(labels == STRATUS, STRATOCUMULUS, labels).astype(labels.dtype)
    return np.where(labels == STRATOCUMULUS, STRATUS, labels).astype(labels.dtype)


def _layer_majority(labels: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Every connected region of water cloud (cumulus, stratocumulus, overcast) takes its majority type.

    Whether a water cloud is heaped, a broken layer or an unbroken one is a property of the cloud, not
    of a pixel: inside one, pixel features cannot tell its parts apart (the thesis' overcast and
    stratocumulus confusion). Cirrus, a separate ice layer, keeps its own regions.
    """
    water = valid & np.isin(labels, WATER_TYPES)
    regions, n = ndimage.label(water)
    if n == 0:
        return labels
    table = np.zeros((n + 1, max(CLASS_IDS) + 1), dtype=np.int64)
    np.add.at(table, (regions[water], labels[water].astype(np.int64)), 1)
    winner = np.argmax(table, axis=1)
    out = labels.copy()
    out[water] = winner[regions[water]]
    return out


def coverage(labels: np.ndarray, weights: np.ndarray) -> dict[str, float]:
    """Solid-angle fraction of the unmasked sky of every class."""
    w = np.broadcast_to(weights, labels.shape)
    sky = labels != MASKED
    total = float(w[sky].sum())
    return {LABEL_NAMES[c]: float(w[labels == c].sum()) / total if total > 0 else 0.0 for c in CLASS_IDS}


def dominant(fractions: dict[str, float]) -> str:
    """The whole-sky type: clear below ``CLEAR_SKY_BELOW`` cloud, else the most common cloud type."""
    cloud = {k: v for k, v in fractions.items() if k != LABEL_NAMES[CLEAR]}
    total = sum(cloud.values())
    if total < CLEAR_SKY_BELOW:
        return LABEL_NAMES[CLEAR]
    return max(cloud, key=lambda k: cloud[k])


# -- the artefact -----------------------------------------------------------------------------------
