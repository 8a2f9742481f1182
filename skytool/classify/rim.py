"""The pixels beside an 8-bit frame's lens circle and its obstructions, decided from the inside."""

from __future__ import annotations

import numpy as np

from skytool.photo.box import rim_of


def union(masks: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    return np.logical_or.reduce(masks) if masks else np.zeros(shape, dtype=bool)


def edge_rings(view: np.ndarray, n: int) -> list[np.ndarray]:
    """The ``n`` rings of ``view`` pixels nearest its edge (4-connected steps), the outermost first."""
    rings, rest = [], view
    for _ in range(n):
        ring = rim_of(rest)
        rings.append(ring)
        rest = rest & ~ring
    return rings


def rim_from_inside(cloud: np.ndarray, sky: np.ndarray, rings: list[np.ndarray], edge: np.ndarray) -> np.ndarray:
    """``cloud`` with the pixels of an 8-bit frame's ``rings`` (:func:`edge_rings`) round its lens
    circle and its obstructions decided from the inside: ring by ring inwards-out, each pixel takes the
    majority decision of the ``sky`` pixels round it that are decided already. Beside the circle's edge
    the colour mixes the sky with what lies beyond (black, or the barrel's white flare glow) over
    a few pixels (``cloudmask.EDGE_PX``), and beside an obstruction with its silhouette: JPEG keeps its colour at half
    resolution in 8x8 blocks. There the frames read as a ring of cloud. (A lat-long image's horizon is
    no lens edge, and an HDR frame has no JPEG: neither is touched.) ``edge``: the rings' union."""
    flat = np.flatnonzero(edge & sky)
    if not flat.size:
        return cloud
    h, w = cloud.shape
    ey, ex = np.divmod(flat, w)
    ring_of = np.zeros(flat.size, dtype=np.int32)
    for i, ring in enumerate(rings):
        ring_of[ring.reshape(-1)[flat]] = i
    # The 8 neighbours of every edge pixel, as flat indices (and whether each lies in the frame).
    steps = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
    inside = np.empty((len(steps), flat.size), dtype=bool)
    near = np.empty((len(steps), flat.size), dtype=np.int64)
    for k, (dy, dx) in enumerate(steps):
        inside[k] = (ey + dy >= 0) & (ey + dy < h) & (ex + dx >= 0) & (ex + dx < w)
        near[k] = np.where(inside[k], flat + dy * w + dx, 0)
    out = cloud.copy()
    out_flat = out.reshape(-1)
    decided = (sky & ~edge).reshape(-1)
    for i in reversed(range(len(rings))):
        pick = ring_of == i
        nb = near[:, pick]
        known = inside[:, pick] & decided[nb]
        count = known.sum(axis=0)
        votes = (known & out_flat[nb]).sum(axis=0)
        have = count > 0
        here = flat[pick]
        out_flat[here[have]] = 2 * votes[have] > count[have]
        decided[here] = True
    return out
