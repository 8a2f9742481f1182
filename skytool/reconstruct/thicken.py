"""Stratocumulus that the solve finds too dense for a stratocumulus layer is cumulus.

The labels decide each cloud pixel's layer: a stratocumulus pixel becomes a heap in a 400-m layer at
1.5 km, a cumulus one a heap up to 1.2 km deep from 1.2 km. From below, a deep cumulus field and a
stratocumulus sheet can look alike, and the classifier reads a heavily covered cumulus sky as
stratocumulus. The solve tells them apart: to be as dark as a deep cloud's base, a 400-m layer needs
several times the type's typical density. A connected stratocumulus region whose fitted pixels need a
median log-density above ``THICK_LOG_DENSITY`` (relative to the type's typical extinction) is relabelled
cumulus, and the reconstruction is solved again on those labels.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from skytool.clouds.types import CUMULUS, STRATOCUMULUS
from skytool.photo.image import SkyImage
from skytool.reconstruct.target import WorkTarget

#: A stratocumulus region is cumulus when its fitted pixels' median log-density (natural log, relative
#: to the type's typical extinction) is above this: e^0.5 = 1.65 times the typical density.
THICK_LOG_DENSITY = 0.5
#: ... and it holds at least this many fitted work pixels (a few dense pixels are a dark cell edge).
MIN_REGION_PIXELS = 32


def thick_regions(work: WorkTarget, log_density: np.ndarray) -> np.ndarray:
    """(H, W) bool on the work grid: the stratocumulus regions (8-connected) that are cumulus by
    their fitted density. ``log_density`` holds one value per fitted cloud pixel (``work.cloud``)."""
    u = np.full(work.labels.shape, np.nan)
    u[work.cloud] = log_density
    sc = work.cloud & (work.labels == STRATOCUMULUS)
    regions, n = ndimage.label(sc, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return np.zeros(sc.shape, dtype=bool)
    index = np.arange(1, n + 1)
    sizes = ndimage.sum_labels(sc, regions, index)
    medians = ndimage.median(u, regions, index)
    return np.isin(regions, index[(sizes >= MIN_REGION_PIXELS) & (medians > THICK_LOG_DENSITY)])


def relabel_thick(image: SkyImage, labels: np.ndarray, work: WorkTarget, thick: np.ndarray) -> np.ndarray:
    """``labels`` (the image's size) with the stratocumulus pixels that fall in ``thick`` work pixels
    made cumulus."""
    out = labels.copy()
    sc = labels == STRATOCUMULUS
    if not sc.any() or not thick.any():
        return out
    theta = np.broadcast_to(image.theta, labels.shape)[sc]
    phi = np.broadcast_to(image.phi, labels.shape)[sc]
    x, y, inside = work.projection.pixel_of(theta, phi)
    hit = np.zeros(theta.shape, dtype=bool)
    hit[inside] = thick[y[inside].astype(np.int64), x[inside].astype(np.int64)]
    rows, cols = np.nonzero(sc)
    out[rows[hit], cols[hit]] = CUMULUS
    return out
