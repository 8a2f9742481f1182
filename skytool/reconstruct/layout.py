"""Clixels: the cloud pixels lifted to their layers over the curved Earth, carved into nested boxes,
and the volume built from per-pixel log-densities."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skytool.clouds.types import LABEL_NAMES, STRATUS, Optics, cloud_type
from skytool.clouds.volume import CloudVolume
from skytool.geometry.frames import angles_from_direction
from skytool.geometry.sun import SunPosition
from skytool.reconstruct.earth import camera_z, reach
from skytool.reconstruct.heaps import HEAP_ASPECT, HEAP_LABELS, TOWER_LABELS, HeapMap, heap_map
from skytool.reconstruct.quality import CLOUD_LABELS, SHAPE_DEFAULT, SHAPES, SLANT_FLOOR, Quality
from skytool.reconstruct.target import WorkTarget


@dataclass
class Part:
    """One box of the volume: its grid, its types, and which cloud pixel each occupied voxel takes its
    density from."""

    origin: tuple[float, float, float]
    voxel: tuple[float, float, float]
    shape: tuple[int, int, int]
    types: list[Optics]
    labels: list[int]  # label id of each entry of types
    voxel_index: np.ndarray  # (M,) flat indices of the occupied voxels
    voxel_pixel: np.ndarray  # (M,) index into the volume's cloud pixels
    voxel_type: np.ndarray  # (M,) index into types

    def describe(self) -> dict[str, Any]:
        return {
            "layers": [LABEL_NAMES[lab] for lab in self.labels],
            "shape_zyx": list(self.shape),
            "voxel_m": list(self.voxel),
            "origin_m": list(self.origin),
            "occupied_voxels": int(self.voxel_index.size),
        }


@dataclass
class Layout:
    """The volume's parts (one box per group of cloud layers) and what the cloud pixels need."""

    parts: list[Part]
    labels: list[int]  # the cloud labels present
    dropped_pixels: int  # cloud pixels whose base lies beyond the grid
    #: Per cloud pixel, the factor on the typical extinction at log-density 0: sin(elevation), at least
    #: 0.05, so that a slanting ray meets about the optical depth that a vertical one does; at least
    #: HEAP_ASPECT for a pixel whose view meets a tower (:func:`towers`), which it crosses about a
    #: heap's width.
    slant: np.ndarray = field(default_factory=lambda: np.ones(0))
    layers_m: dict[str, tuple[float, float]] = field(default_factory=dict)
    shape: str = SHAPE_DEFAULT  # the shape prior (SHAPES)

    @property
    def occupied_voxels(self) -> int:
        return sum(int(p.voxel_index.size) for p in self.parts)


def layer_heights(label: int) -> tuple[float, float]:
    t = cloud_type("overcast" if label == STRATUS else LABEL_NAMES[label])
    return t.base, t.base + t.thickness


def layer_groups(layers: dict[int, tuple[float, float]]) -> list[list[int]]:
    """The labels grouped into height bands that get a box each: layers that overlap, or whose gap is
    narrower than the thinner of them, share one; a wider gap (cumulus below cirrus) is left empty."""
    groups: list[list[int]] = []
    top = -math.inf
    for lab in sorted(layers, key=lambda k: layers[k]):
        lo, hi = layers[lab]
        if groups:
            thinner = min(hi - lo, min(layers[g][1] - layers[g][0] for g in groups[-1]))
            if lo - top < thinner:
                groups[-1].append(lab)
                top = max(top, hi)
                continue
        groups.append([lab])
        top = hi
    return groups


def build_layout(
    work: WorkTarget, quality: Quality, shape: str = SHAPE_DEFAULT, sun: SunPosition | None = None
) -> Layout:
    """Lift the cloud pixels to their type's layer and carve the voxels the labels allow (see the module).

    Each group of layers (:func:`layer_groups`) gets its own box, ``quality.layers`` voxels high and as
    wide as its clouds reach, so that a thin layer is resolved however far above it another one lies.
    With the ``sun``, the heaps prior stands the distant heaps on the side away from it as towers
    (:func:`heap_map`)."""
    if shape not in SHAPES:
        raise ValueError(f"shape must be one of {', '.join(SHAPES)}, got {shape!r}")
    cloud = work.volume_cloud
    vol_labels = work.labels if work.filled is None else work.filled
    pix_labels = vol_labels[cloud]
    present = [lab for lab in CLOUD_LABELS if np.any(pix_labels == lab)]
    if not present:
        return Layout([], [], 0, shape=shape)
    layers = {lab: layer_heights(lab) for lab in present}
    elev = np.pi / 2 - work.theta[cloud]
    tops = np.array([layers[int(lab)][1] for lab in pix_labels])
    bases = np.array([layers[int(lab)][0] for lab in pix_labels])
    reach_top, reach_base = reach(elev, tops), reach(elev, bases)
    tower_pixel = np.zeros(pix_labels.size, dtype=bool)
    index_of_pixel = np.full(work.labels.shape, -1, dtype=np.int64)
    index_of_pixel[cloud] = np.arange(int(np.count_nonzero(cloud)))
    parts: list[Part] = []
    boxes: list[tuple[Any, ...]] = []
    dropped = 0
    for group in layer_groups(layers):
        h_lo = min(layers[lab][0] for lab in group)
        h_hi = max(layers[lab][1] for lab in group)
        nz = max(2, quality.layers)
        dz = (h_hi - h_lo) / nz
        mine = np.isin(pix_labels, group)
        half = float(min(quality.max_extent_m, max(np.max(reach_top[mine]) * 1.02, 2.0 * dz)))
        dropped += int(np.count_nonzero(mine & (reach_base > half)))
        # A work pixel seen straight up at the group's base, where the view is finest (NEST_FINEST).
        finest = h_lo * np.pi / work.projection.height
        types = [cloud_type("overcast" if lab == STRATUS else LABEL_NAMES[lab]).optics() for lab in group]
        heaps = {}
        if shape == "heaps":
            for lab in (lab for lab in HEAP_LABELS if lab in group):
                extent = min(half, float(np.max(reach_base[pix_labels == lab])) * 1.02)
                towards = sun if lab in TOWER_LABELS else None
                heaps[lab] = heap_map(
                    work, vol_labels, lab, layers[lab][0] + 0.5 * dz, extent, finest, top=layers[lab][1], sun=towards
                )
                towered = heaps[lab].towered
                if towered is not None:
                    tower_pixel |= towered[cloud]
        for x0, y0, nx, ny, dxy in nested_boxes(half, quality.columns, finest):
            origin = (x0, y0, h_lo)
            voxel = (dxy, dxy, dz)
            carved = _carve(work, vol_labels, index_of_pixel, layers, group, origin, voxel, (nz, ny, nx), heaps)
            if carved[0].size:
                boxes.append((origin, voxel, (nz, ny, nx), types, list(group), *carved))
    # A pixel that the prior would leave without a voxel keeps its lowest ones, on the base.
    kept = np.zeros(int(np.count_nonzero(cloud)), dtype=bool)
    for *_, owner, _, keep in boxes:
        kept[owner[keep]] = True
    for origin, voxel, dims, types, labs, index, owner, kind, keep in boxes:
        orphan = ~kept[owner]
        if np.any(orphan):
            k = index // (dims[1] * dims[2])
            lowest = np.full(kept.size, np.iinfo(np.int64).max)
            np.minimum.at(lowest, owner[orphan], k[orphan])
            keep = keep | (orphan & (k == lowest[owner]))
        if np.any(keep):
            parts.append(Part(origin, voxel, dims, types, labs, index[keep], owner[keep], kind[keep]))
    # A ray through a tower crosses it about a heap's width: HEAP_ASPECT of the layer's depth.
    slant = _slant(elev, tops - bases)
    slant[tower_pixel] = np.maximum(slant[tower_pixel], HEAP_ASPECT)
    return Layout(
        parts=parts,
        labels=present,
        dropped_pixels=dropped,
        slant=slant,
        layers_m={LABEL_NAMES[lab]: layers[lab] for lab in present},
        shape=shape,
    )


#: Each level of :func:`nested_boxes` is this many times finer than the one around it.
NEST_RATIO = 3
#: The nesting stops at voxels this share of a work pixel or finer (seen straight up at the base). A
#: ray near a cloud's edge crosses the voxels of every height of the layer, each of which can reach half
#: a voxel past its centre's pixel, and a lat-long pixel at zenith angle theta is only sin(theta) of its
#: height wide: at 1.5 (until 2026-12-23) Kloofendal's cumulus covered the clear pixels beside them with
#: 1.7 % of the sky's irradiance that the capture shows as sky (0.5: 1.15 %).
NEST_FINEST = 0.5


def nested_boxes(half: float, columns: int, finest: float) -> list[tuple[float, float, int, int, float]]:
    """Boxes (x0, y0, nx, ny, voxel) that tile the square [-half, half]^2 in nested levels: the outer
    level has ``columns`` voxels across; while its voxels are coarser than NEST_FINEST ``finest``, it
    keeps only a ring (four boxes) and a level NEST_RATIO times finer fills the square inside. Nearby
    clouds, seen large, get fine voxels and distant ones coarse, each a fraction of a work pixel across.

    Every box is a whole number of the renderer's majorant cells (4 voxels) across."""
    n = 4 * max(2, math.ceil(columns / 4))
    ring = 4 * max(1, round(n * (NEST_RATIO - 1) / (2 * NEST_RATIO) / 4))
    boxes = []
    h = half
    while True:
        s = 2 * h / n
        inner = h - ring * s
        if s <= NEST_FINEST * finest or inner <= 0:
            boxes.append((-h, -h, n, n, s))
            return boxes
        mid = n - 2 * ring
        boxes += [
            (-h, -h, n, ring, s),  # south
            (-h, inner, n, ring, s),  # north
            (-h, -inner, ring, mid, s),  # west
            (inner, -inner, ring, mid, s),  # east
        ]
        # The level inside: its n voxels span exactly the ring's hole.
        h = inner


def _carve(
    work: WorkTarget,
    vol_labels: np.ndarray,
    index_of_pixel: np.ndarray,
    layers: dict[int, tuple[float, float]],
    group: list[int],
    origin: tuple[float, float, float],
    voxel: tuple[float, float, float],
    shape: tuple[int, int, int],
    heaps: dict[int, HeapMap] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The voxels of one box whose centres, seen from the camera, fall on a pixel of a label of
    ``group`` whose layer holds the voxel's height: (flat voxel indices, owning pixel, type in group,
    and whether the heaps prior keeps the voxel; all True without ``heaps``)."""
    nz, ny, nx = shape
    xs = origin[0] + (np.arange(nx) + 0.5) * voxel[0]
    ys = origin[1] + (np.arange(ny) + 0.5) * voxel[1]
    gx, gy = np.meshgrid(xs, ys, indexing="xy")  # (ny, nx)
    r2 = gx**2 + gy**2
    type_of_label = np.zeros(256, dtype=np.int64)
    type_of_label[group] = np.arange(len(group))
    # Per heap label: its dome over each column, and the columns that are that label in the view from
    # its base up to the current height (the flat base every heap stands on).
    domes: dict[int, np.ndarray] = {}
    hidden: dict[int, np.ndarray] = {}
    for heap_label, m in (heaps or {}).items():
        dome = m.at(gx, gy)
        # Every column of a footprint keeps at least its lowest voxel; one that the towers cut
        # (a negative dome) keeps none.
        domes[heap_label] = np.where(dome < 0, -1.0, np.maximum(dome, voxel[2])).ravel()
        if m.hidden is not None:
            hidden[heap_label] = m.hidden_at(gx, gy).ravel()
    standing: dict[int, np.ndarray] = {}
    voxel_index, voxel_pixel, voxel_type, voxel_keep = [], [], [], []
    for k in range(nz):
        hk = origin[2] + (k + 0.5) * voxel[2]
        holds = [lab for lab in group if layers[lab][0] <= hk <= layers[lab][1]]
        if not holds:
            continue
        z = camera_z(hk, r2)
        theta, phi_v = angles_from_direction(np.stack([gx, gy, z], axis=-1))
        px, py, _ = work.projection.pixel_of(theta, phi_v)
        pix = (py.astype(np.int64), px.astype(np.int64))
        lab = vol_labels[pix]
        ok = np.isin(lab, holds) & (theta < np.pi / 2)
        flat = np.flatnonzero(ok)
        labs = lab.ravel()[flat]
        voxel_index.append(k * ny * nx + flat)
        voxel_pixel.append(index_of_pixel[pix].ravel()[flat])
        voxel_type.append(type_of_label[labs])
        keep = np.ones(flat.size, dtype=bool)
        for heap_label in (h for h in domes if h in holds):
            this = (ok & (lab == heap_label)).ravel()
            standing[heap_label] = this & standing.get(heap_label, this)
            mine = labs == heap_label
            under = hk - layers[heap_label][0] <= domes[heap_label][flat[mine]]
            keep[mine] = standing[heap_label][flat[mine]] & under
            if heap_label in hidden:
                keep[mine] |= hk >= hidden[heap_label][flat[mine]]
        voxel_keep.append(keep)

    def cat(parts: list[np.ndarray], dtype: Any = np.int64) -> np.ndarray:
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)

    return cat(voxel_index), cat(voxel_pixel), cat(voxel_type), cat(voxel_keep, bool)


def path_length(elevation: Any, thickness: Any) -> np.ndarray:
    """The length of a ray at ``elevation`` through a layer of ``thickness``."""
    return thickness / np.maximum(np.sin(elevation), 1e-6)


def _slant(elevation: np.ndarray, thickness: np.ndarray) -> np.ndarray:
    """The factor that gives a ray at ``elevation`` through a layer of ``thickness`` the optical depth of
    a vertical ray: vertical path / slant path."""
    return np.clip(thickness / path_length(elevation, thickness), SLANT_FLOOR, 1.0)


def empty_volume() -> CloudVolume:
    """A volume with no cloud, for a sky without cloud pixels."""
    return CloudVolume(np.zeros((1, 1, 1), np.float32), np.zeros((1, 1, 1), np.uint8), (0.0, 0.0, 0.0),
                       (1.0, 1.0, 1.0), [cloud_type("cumulus").optics()])  # fmt: skip


def make_volume(layout: Layout, log_density: np.ndarray) -> list[CloudVolume]:
    """The cloud volume of ``layout``, one part per box, with the per-pixel log-densities ``log_density``."""
    if not layout.parts:
        return [empty_volume()]
    per_pixel = layout.slant * np.exp(log_density)
    volumes = []
    for part in layout.parts:
        size = int(np.prod(part.shape))
        ext = np.zeros(size, dtype=np.float32)
        typ = np.zeros(size, dtype=np.uint8)
        if part.voxel_index.size:
            typical = np.array([cloud_type(t.name).extinction for t in part.types])
            ext[part.voxel_index] = typical[part.voxel_type] * per_pixel[part.voxel_pixel]
            typ[part.voxel_index] = part.voxel_type
        volumes.append(
            CloudVolume(
                extinction=ext.reshape(part.shape),
                type_index=typ.reshape(part.shape),
                origin=part.origin,
                voxel=part.voxel,
                types=part.types,
                interpolation="nearest",
            )
        )
    return volumes
