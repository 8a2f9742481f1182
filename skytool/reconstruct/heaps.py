"""The heaps prior (``shape="heaps"``): cumulus and stratocumulus cells as flat-based domes on their
base as the camera sees it, and distant cumulus on the side away from the sun as towers where their
sunlit faces are (docs/how-it-works.md, reconstruction step 4)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from skytool.clouds.types import CUMULUS, STRATOCUMULUS
from skytool.geometry.frames import angles_from_direction
from skytool.geometry.sun import SunPosition
from skytool.reconstruct.earth import camera_z, height_of, reach
from skytool.reconstruct.target import WorkTarget

#: The heaps prior: a cumulus is as deep as this share of its width (WMO International Cloud Atlas:
#: humilis "of only a slight vertical extent", mediocris "of moderate vertical extent"), under a dome.
HEAP_ASPECT = 0.5
#: The labels that the heaps prior shapes: cumulus, and stratocumulus (its cells, "rounded masses",
#: within its 400-m layer).
HEAP_LABELS = (CUMULUS, STRATOCUMULUS)
#: The heaps that stand as :func:`towers` away from the sun: cumulus, "detached" (WMO). Stratocumulus is
#: a layer ("grey or whitish patch, sheet or layer"), whose cells join: seen low, its underside. With
#: its cells as towers too, the synthetic stratocumulus scene went 7.3 -> 8.8 % at 4 deg (3 seeds).
TOWER_LABELS = (CUMULUS,)
#: The heaps' map of a base has at most this many cells across.
HEAP_MAP_CELLS = 2048


@dataclass
class HeapMap:
    """The base of one heap type (HEAP_LABELS) as the camera sees it, on a square map centred on the
    camera: per cell, the height above the base that the dome of its heap (a connected patch) reaches;
    negative where the towers (:func:`towers`) leave the footprint empty."""

    x0: float
    cell: float
    dome: np.ndarray  # (n, n) [m]
    #: (n, n) [m above the ground]: in a cell between towers, the height above which the tower in front
    #: hides the voxels from the camera (inf elsewhere); None without towers.
    hidden: np.ndarray | None = None
    #: (H, W) bool on the work grid: the type's pixels whose views meet towers; None without towers.
    towered: np.ndarray | None = None

    def at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The dome's height at (x, y) [m] (0 off the map)."""
        return self._lookup(self.dome, x, y, 0.0)

    def hidden_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The height above which the voxels at (x, y) are hidden behind a tower (inf where none are)."""
        return np.full(np.shape(x), np.inf) if self.hidden is None else self._lookup(self.hidden, x, y, np.inf)

    def _lookup(self, grid: np.ndarray, x: np.ndarray, y: np.ndarray, outside: float) -> np.ndarray:
        n = grid.shape[0]
        i = np.floor((x - self.x0) / self.cell).astype(np.int64)
        j = np.floor((y - self.x0) / self.cell).astype(np.int64)
        inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
        out = np.full(np.shape(x), outside)
        out[inside] = grid[j[inside], i[inside]]
        return out


def heap_map(
    work: WorkTarget,
    vol_labels: np.ndarray,
    label: int,
    height: float,
    half: float,
    finest: float,
    top: float | None = None,
    sun: SunPosition | None = None,
) -> HeapMap:
    """The :class:`HeapMap` of the ``label`` pixels of ``vol_labels`` at ``height`` (the base's first
    voxels), over [-half, half]^2: each heap is a dome 2 HEAP_ASPECT times as deep as its radius (the
    farthest any of its cells lies from its edge), over the distance from the edge. With the layer's
    ``top`` and the ``sun``, the footprint on the side away from the sun is cut to :func:`towers`,
    which stand as tall as the layer behind their domed near sides."""
    from scipy.ndimage import distance_transform_edt, maximum
    from scipy.ndimage import label as connected

    cell = max(finest, 2.0 * half / HEAP_MAP_CELLS)
    n = max(1, math.ceil(2.0 * half / cell))
    x0 = -0.5 * n * cell
    xs = x0 + (np.arange(n) + 0.5) * cell
    gx, gy = np.meshgrid(xs, xs, indexing="xy")
    theta, phi = angles_from_direction(np.stack([gx, gy, camera_z(height, gx**2 + gy**2)], axis=-1))
    px, py, _ = work.projection.pixel_of(theta, phi)
    iy, ix = py.astype(np.int64), px.astype(np.int64)
    footprint = (vol_labels[iy, ix] == label) & (theta < np.pi / 2)
    cut = np.zeros(footprint.shape, dtype=bool)
    tall = np.full(footprint.shape, np.nan)
    hidden = towered = None
    if top is not None and sun is not None:
        mine = vol_labels == label
        runs = run_elevations(mine)
        towered = mine & tower_columns(*runs, work.phi, height, top, sun)
        keep, tall, hidden = towers(runs, height, top, gx, gy, iy, ix, footprint, sun)
        cut = footprint & ~keep
        footprint &= keep
    # Zero beyond the map's rim, so that a heap the map cuts is measured from its cut.
    padded = np.pad(footprint, 1)
    d = distance_transform_edt(padded)[1:-1, 1:-1] * cell
    heaps, count = connected(footprint)
    radius = np.zeros(count + 1)
    if count:
        radius[1:] = np.asarray(maximum(d, heaps, np.arange(1, count + 1)))
    r = radius[heaps]
    rel = np.clip(1.0 - d / np.maximum(r, 1e-9), 0.0, 1.0)
    dome = np.where(footprint, 2.0 * HEAP_ASPECT * r * np.sqrt(1.0 - rel**2), 0.0)
    dome = np.where(np.isfinite(tall), tall + cell, dome)
    return HeapMap(x0, cell, np.where(cut, -1.0, dome), hidden, towered)


def towers(
    runs: tuple[np.ndarray, np.ndarray],
    height: float,
    top: float,
    gx: np.ndarray,
    gy: np.ndarray,
    iy: np.ndarray,
    ix: np.ndarray,
    footprint: np.ndarray,
    sun: SunPosition,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which cells of a heap type's ``footprint`` on its base keep their heap, and the height above the
    base of those that stand in towers up to the layer's ``top`` (NaN elsewhere); ``runs`` are
    :func:`run_elevations` of the type's pixels on the work grid, and (``iy``, ``ix``) is each cell's
    pixel.

    A run of the type's pixels down one column of the work grid (one azimuth) lifts to the stretch of
    the base between the rays of its highest and its lowest pixel. Seen low, most of that stretch is
    not cloud base: the camera sees the near faces of heaps farther out, above their bases. Where the
    stretch is longer than a heap is wide (the layer's depth over HEAP_ASPECT) and the heaps' faces
    towards the camera are in sunlight (the sun more than 90 deg of azimuth from the view, and not at
    the zenith), the stretch keeps towers a heap wide. Each tower's near side is a cumulus dome's: a
    quarter ellipse from the base at its front up to the layer's top half a heap's width behind (its
    crest), and the top stays flat behind the crest, where no view reaches it. The nearest tower has
    its crest on the ray of the run's highest pixel, each farther one on the ray that passes under the
    one before's far base edge, but no farther than a heap's width short of the run's far end. Between
    them the base is empty; above the ray under a tower's far edge, which only ever sees that tower,
    its heap goes on (the third array: per cell, the height above which it is kept; inf where nothing
    is).

    A deck's underside, which the hull's footprint makes there, is in the shade of the deck and cannot
    be as bright as a sunlit face at any density: on the synthetic cumulus scene, the brightest fifth
    of the cloud pixels below 15 deg on the far side from the sun showed 23, and the deck's response
    reached 13 at most. Looking towards the sun the camera sees shaded sides, which the deck renders
    as dark as the capture, and towers with sunlit gaps between them do not. A wall's upright face
    takes the sun behind the camera at a slant; the dome's near side leans back into it, as the
    heaps' own tops do (synthetic cumulus at 4 deg 13.3 -> 11.8 %, 3 seeds; docs/how-it-works.md)."""
    i, j = iy[footprint], ix[footprint]
    e_low, e_high = runs[0][i, j], runs[1][i, j]
    width = heap_width(height, top)
    x, y = gx[footprint], gy[footprint]
    rc = np.hypot(x, y)
    active = tower_columns(e_low, e_high, np.arctan2(x, y), height, top, sun)
    far = reach(e_low, height)
    tall = active.copy()
    keep = ~active
    back = np.full(rc.shape, np.nan)  # the far base edge of the tower in front of each cell
    start = np.full(rc.shape, np.nan)  # the front of each cell's tower
    front = first_front(e_high, height, top)
    for _ in range(256):  # each tower lies at least a heap's width beyond the one before
        band = active & (rc >= front) & (rc <= front + width)
        start = np.where(band, front, start)
        keep |= band
        active &= rc > front + width
        if not active.any():
            break
        back = np.where(active, front + width, back)
        e = np.arctan2(camera_z(height, back**2), back)
        # ... but no farther than a heap's width short of the run's far end, where the lowest pixel's ray
        # meets the base: a heap seen just below the last one stands within the footprint.
        front = np.where(active, np.maximum(np.minimum(reach(e, top) - 0.5 * width, far - width), back), front)
    # Behind each tower's face, above the ray that passes under its far base edge, the camera sees
    # nothing: the heap may reach on there at height (every view there is of the tower).
    e_under = np.arctan2(camera_z(height, back**2), back)
    hidden = np.where(tall & ~keep & np.isfinite(back), height_of(rc, rc * np.tan(e_under)), np.inf)
    keep_map = np.zeros(footprint.shape, dtype=bool)
    hidden_map = np.full(footprint.shape, np.inf)
    keep_map[footprint] = keep
    # The near side a quarter ellipse from the front's base to the crest, the top flat behind it.
    to_crest = np.clip((rc - start) / (0.5 * width), 0.0, 1.0)
    profile = (top - height) * np.sqrt(1.0 - (1.0 - to_crest) ** 2)
    tall_map = np.full(footprint.shape, np.nan)
    tall_map[footprint] = np.where(keep & tall, profile, np.nan)
    hidden_map[footprint] = hidden
    return keep_map, tall_map, hidden_map


def heap_width(height: float, top: float) -> float:
    """The width [m] of a heap as deep as its layer (``height`` to ``top``): depth over HEAP_ASPECT."""
    return (top - height) / HEAP_ASPECT


def run_elevations(mine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of the work grid, the lowest and highest elevation [rad] of the run of ``mine`` pixels
    down its column (one azimuth) that the pixel lies in: the lower edge of the run's last row and the
    upper edge of its first, at least 1e-3."""
    n_rows = mine.shape[0]
    rows = np.arange(n_rows)[:, None]
    # Per pixel: the first row below it that is not the type, and the last one above it.
    below = np.minimum.accumulate(np.where(mine, n_rows, rows)[::-1], axis=0)[::-1]
    above = np.maximum.accumulate(np.where(mine, -1, rows), axis=0)
    e_low = np.clip(0.5 * np.pi - below / n_rows * np.pi, 1e-3, None)
    e_high = np.clip(0.5 * np.pi - (above + 1) / n_rows * np.pi, 1e-3, None)
    return e_low, e_high


def tower_columns(
    e_low: np.ndarray, e_high: np.ndarray, azimuth: np.ndarray, height: float, top: float, sun: SunPosition
) -> np.ndarray:
    """Whether each run (its lowest and highest elevation, at ``azimuth`` [rad]) of a heap type of layer
    ``height``-``top`` stands as :func:`towers`: its stretch of base is longer than a heap is wide and
    its faces towards the camera are sunlit (-cos(sun elevation) cos(azimuth to the sun) > 0).

    A run whose first tower (:func:`first_front`) would begin beyond its far end (its lower pixels
    another type: some of Kloofendal's cumulus) has its base cut away with no tower on it. Keeping
    its dome there gave Kloofendal 12.92 % at 4 deg against 13.38 %, but the synthetic cumulus scene
    12.78 % against 12.11 %; moving its tower within the footprint, 13.19 % and 12.83 % (seed 0)."""
    sun_az, sun_el = np.radians(sun.azimuth_deg), np.radians(sun.elevation_deg)
    lit = -np.cos(sun_el) * np.cos(azimuth - sun_az) > 1e-6
    return lit & (reach(e_low, height) - reach(e_high, height) > heap_width(height, top))


def first_front(e_high: np.ndarray, height: float, top: float) -> np.ndarray:
    """The distance [m] of the front of a run's nearest tower (:func:`towers`), whose crest, half a
    heap's width behind, lies on the ray of the run's highest pixel (elevation ``e_high`` [rad]), at the
    layer's ``top``; no nearer than that ray meets the base (``height``)."""
    return np.maximum(reach(e_high, top) - 0.5 * heap_width(height, top), reach(e_high, height))
