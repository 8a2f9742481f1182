"""Filtering a raw label map (small regions, the majority type within cloud, the overcast rule) and
the whole-sky figures of a map (coverage per type, the dominant type)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from skytool.classify.cloudmask import AUTO_MAX_HOSEK_RESIDUAL
from skytool.classify.model import CLASS_IDS, WATER_TYPES
from skytool.clouds.types import CIRRUS, CLEAR, CUMULUS, LABEL_NAMES, MASKED, STRATOCUMULUS, STRATUS

#: Filtering on the working grid: majority window [px] and the area [px] below which a region is small.
MAJORITY_WINDOW = 7
MIN_REGION = 12
#: Overcast needs the sky within this zenith angle covered but for this fraction of clear pixels.
OVERCAST_ZENITH_DEG = 70.0
OVERCAST_MAX_CLEAR = 0.01
#: The whole sky is called clear below this cloud fraction, else by its most common cloud type.
CLEAR_SKY_BELOW = 0.05
#: Stratocumulus is a layer: where water cloud covers at most this fraction (2 oktas) of the sky within
#: ``OVERCAST_ZENITH_DEG`` of the zenith, its detached pieces are heaps (cumulus).
HEAPS_MAX_COVER = 0.25
#: A cirrus region is the thin edge of a water cloud when at least this share of it lies within
#: ``FRINGE_PX`` working pixels of that cloud.
FRINGE_PX = 4
FRINGE_SHARE = 0.5
#: A pixel the classifier calls cloud is clear when its luminance and colour ratios to the fitted clear
#: sky (``q``, ``cq``) lie within this many robust sigmas (at least ``CLEAR_MATCH_FLOOR``) of those of the
#: pixels it calls clear, where at least ``CLEAR_MATCH_MIN_SHARE`` of the sky is clear.
CLEAR_MATCH_SIGMAS = 3.0
CLEAR_MATCH_FLOOR = 0.005
CLEAR_MATCH_MIN_SHARE = 0.2
#: A cirrus region that comes within ``AUREOLE_NEAR_DEG`` of the sun and is smoother than
#: ``AUREOLE_MAX_ROUGH`` (the median |ln L - its 5x5 mean| on the working grid) is the sun's aureole.
AUREOLE_NEAR_DEG = 6.0
AUREOLE_MAX_ROUGH = 0.005
AUREOLE_WINDOW = 5
#: ... and whose log luminance falls with the angle to the sun: a correlation at most this.
AUREOLE_MAX_CORR = -0.5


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


def sky_rules(labels: np.ndarray, theta: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The whole-sky rules on a filtered map: cirrus fringes on water cloud, few heaps, overcast."""
    out = cirrus_fringes(labels, valid)
    out = heaps_rule(out, theta, valid)
    return overcast_rule(out, theta, valid)


def clear_match_rule(labels: np.ndarray, q: np.ndarray, cq: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Cloud pixels that look exactly like the image's clear sky are clear. The classifier's patch
    features (9 to 81 working pixels wide) see the cloud next to a gap, and call the gap cloud; its own
    ratios to the fitted clear sky (``q``: luminance, ``cq``: R/B) do not lie. The clear pixels set the
    tolerance: ``CLEAR_MATCH_SIGMAS`` robust sigmas of theirs. Not where under ``CLEAR_MATCH_MIN_SHARE``
    of the sky is clear (too few clear pixels, and those mixed with cloud, to set it), nor where the
    clear pixels' colour spreads about the fitted sky by more than ``auto`` allows. Measured on the
    50 held-out renders: 91.67 -> 92.24 % per pixel; at a tolerance of 2 or 4 sigmas 92.27 / 92.18 %;
    without the share rule two mostly covered skies fell by 22 and 32 points."""
    clear = valid & (labels == CLEAR)
    if np.count_nonzero(clear) < max(256, CLEAR_MATCH_MIN_SHARE * np.count_nonzero(valid)):
        return labels
    # Only where the fitted clear sky explains the image (the test of ``auto``): a real capture's clear
    # sky spreads so far about it that thin cloud would match (Kloofendal: 88.4 -> 76.2 % with kmeans).
    spread = float(np.median(np.abs(cq[clear] - np.median(cq[clear]))))
    if spread > AUTO_MAX_HOSEK_RESIDUAL:
        return labels
    out = labels.copy()
    cloud = valid & (labels != CLEAR) & (labels != MASKED)
    near = cloud.copy()
    for values in (q, cq):
        centre = float(np.median(values[clear]))
        sigma = max(1.4826 * float(np.median(np.abs(values[clear] - centre))), CLEAR_MATCH_FLOOR)
        near &= np.abs(values - centre) < CLEAR_MATCH_SIGMAS * sigma
    out[near] = CLEAR
    return out


def aureole_rule(labels: np.ndarray, luminance: np.ndarray, gamma: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Cirrus regions that reach within ``AUREOLE_NEAR_DEG`` of the sun (``gamma`` [rad]) and whose
    luminance is smooth on the working grid are the clear sky's aureole, brighter than the fitted clear
    sky (real aerosol scatters forward more than the model): clear. Measured as the median |ln L - its
    5x5 mean|: the aureole of the CC0 capture rustig koppie 0.0023; real cirrus is smooth too, but less
    (wasteland's sheet 0.012; Kloofendal's cloud regions 0.006-0.03); the held-out renders' cirrus by the
    sun 0.043-0.076 (their path-tracing noise adds to it). Only regions by the sun are judged, and only
    those that fade away from it. For HDR images: in an 8-bit frame the aureole clips, and a clipped
    cloud is as smooth (the bloom rule of :mod:`skytool.classify.cloudmask` decides those)."""
    ice = valid & (labels == CIRRUS)
    if not ice.any():
        return labels
    regions, n = ndimage.label(ice)
    near = np.zeros(n + 1, dtype=bool)
    near[np.unique(regions[ice & (gamma < np.radians(AUREOLE_NEAR_DEG))])] = True
    near[0] = False
    if not near.any():
        return labels
    logl = np.log(np.maximum(luminance, max(float(np.median(luminance[valid])), 1e-30) * 1e-4))
    m = valid.astype(np.float32)
    num = ndimage.uniform_filter(np.where(valid, logl, 0.0).astype(np.float32), AUREOLE_WINDOW, mode="constant")
    den = ndimage.uniform_filter(m, AUREOLE_WINDOW, mode="constant")
    rough = np.abs(logl - num / np.maximum(den, 1e-6))
    out = labels.copy()
    for i in np.flatnonzero(near):
        region = regions == i
        if float(np.median(rough[region])) >= AUREOLE_MAX_ROUGH:
            continue
        # ... and it fades away from the sun, as an aureole does (a flat white patch does not).
        g, lum = gamma[region], logl[region]
        if g.size < 8 or np.std(g) == 0 or np.std(lum) == 0 or np.corrcoef(g, lum)[0, 1] > AUREOLE_MAX_CORR:
            continue
        out[region] = CLEAR
    return out


def heaps_rule(labels: np.ndarray, theta: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Stratocumulus is a sheet or layer (WMO International Cloud Atlas): where the water cloud within
    ``OVERCAST_ZENITH_DEG`` of the zenith covers at most ``HEAPS_MAX_COVER`` of it, there is no layer,
    and its stratocumulus pieces are detached heaps: cumulus."""
    upper = valid & (theta < np.radians(OVERCAST_ZENITH_DEG))
    if not upper.any():
        return labels
    water = np.count_nonzero(upper & np.isin(labels, WATER_TYPES)) / np.count_nonzero(upper)
    if water > HEAPS_MAX_COVER:
        return labels
    return np.where(labels == STRATOCUMULUS, CUMULUS, labels).astype(labels.dtype)


def cirrus_fringes(labels: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """A cirrus region that mostly hugs a water cloud (``FRINGE_SHARE`` of it within ``FRINGE_PX``) is
    that cloud's thin edge, not an ice layer 8 km above it: it takes the type of the nearest water
    pixel."""
    water = valid & np.isin(labels, WATER_TYPES)
    ice = valid & (labels == CIRRUS)
    if not water.any() or not ice.any():
        return labels
    dist, (iy, ix) = ndimage.distance_transform_edt(~water, return_indices=True)
    regions, n = ndimage.label(ice)
    near = np.bincount(regions[ice], weights=(dist[ice] <= FRINGE_PX).astype(np.float64), minlength=n + 1)
    size = np.bincount(regions[ice], minlength=n + 1)
    fringe = (near >= FRINGE_SHARE * np.maximum(size, 1)) & (np.arange(n + 1) > 0)
    pick = fringe[regions] & ice
    out = labels.copy()
    out[pick] = labels[iy[pick], ix[pick]]
    return out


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
