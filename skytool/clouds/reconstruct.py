"""3D clouds from one whole-sky HDR image and its cloud labels (``skytool reconstruct-clouds``).

The steps:

1. **Working grid.** The image and its labels are area-averaged onto a lat-long grid of the upper
   hemisphere (``Quality.work_width`` wide): a target radiance and a majority label per work pixel.
   Masked pixels (saturation, NaN, glare, outside a fisheye) do not count.
2. **Sky behind the clouds.** A clear-sky fit (Hosek-Wilkie turbidity, exposure scale, colour gains
   and a smooth correction, :mod:`skytool.classify.skyfit`) to the clear pixels. It falls back, and
   says so, when fewer than 200 are clear (overcast). The fitted scale also sets the sunlight, as
   Hosek-Wilkie's solar radiance times the scale.
3. **Clixels.** Every cloud pixel is lifted along its ray to the cloud base of its type over the curved
   Earth (:func:`distance_to_height`), and a column of the type's thickness is raised there. The
   volume holds every voxel whose centre, seen from the camera, falls on a pixel of the type whose
   layer holds the voxel's height: the camera's view of the layer, carved by the labels. So the
   reconstruction covers the cloud pixels and nothing else, at any elevation. Water clouds (cumulus,
   stratocumulus, overcast) get water-droplet optics and ice (cirrus) its own (:mod:`skytool.clouds.types`).
   - *Parts.* Layers that lie close together share a box (:func:`layer_groups`); cirrus, 6.6 km above
     cumulus, gets its own, so that each box spends its ``Quality.layers`` voxels on its own clouds.
   - *Nested grids.* Seen from below, a cloud overhead is six times nearer than one at 10 deg
     elevation, and a work pixel spans that much less of it. Each box is therefore a set of nested
     levels (:func:`nested_boxes`), every one ``NEST_RATIO`` times finer than the ring around it, until
     a voxel is about a work pixel across at the base overhead. A coarse voxel overhead would spread
     a cloud's edge over the clear pixels beside it. The parts use nearest lookup, so that they meet
     without blending.
4. **Optimisation.** One log-density per cloud pixel scales the extinction of the voxels that project
   onto it (times sin(elevation), so that a slanting ray meets about the optical depth of a vertical
   one). The volume is path-traced from the camera with skytool's renderer: multiple scattering,
   sunlight of the strength and colour that reaches each point's height, the fitted sky as the light
   of escaping paths, and so the light scattered between clouds.
   - *Response.* The whole field is rendered at a few uniform log-densities (``Quality.levels``). Each
     pixel's luminance, smoothed over its cloud neighbours, against the log-density is its response
     curve, interpolated in log luminance (:func:`floor_curves`).
   - *Solve.* Each pixel takes the log-density whose response is closest to its target luminance and
     colour. Luminance alone does not tell a thin cloud (the sky through it) from a thick one (its
     shaded base); the colour does, blue against white (:func:`solve_densities`).
   - *Refine.* The field is rendered at the chosen densities. Neighbours now differ from the uniform
     fields of the response, so each pixel's curve is scaled by the mean (over the refinements) of
     what its render showed against what the curves predicted (both smoothed alike), and the pixels
     solve again.
   The densities with the lowest error so far are kept (smoothed, so that the renderer's noise does
   not pick them), and Ctrl-C stops with them.
5. **Error.** The re-rendering error is estimated without the renderer's noise: the product of the
   errors of two independent renders has the squared error of the expected rendering as its mean.

Masked pixels among clouds (glare around a sun behind cloud, saturation) take the nearest label and
density, so the volume has no holes there; a visible solar disc stays clear unless it is seen
through cirrus (:func:`disc_label`), and no water-cloud voxel stays on its ray, even where the gap
is narrower than a work pixel (:func:`clear_sun_ray`). Through cirrus, the disc's own brightness,
against the fitted sky's sunlight, measures the cirrus' transmittance towards the sun
(:func:`disc_transmittance`), and the cirrus around the sun takes the density that passes it
(:func:`disc_core`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from skytool.classify.image import LUMA, SkyImage
from skytool.classify.skyfit import ClearSkyFit, FittedSky, fit_clear_sky
from skytool.clouds.types import CIRRUS, CLEAR, CUMULUS, LABEL_NAMES, MASKED, STRATOCUMULUS, STRATUS, cloud_type
from skytool.clouds.volume import EARTH_RADIUS_M, CloudVolume
from skytool.errors import ParameterError
from skytool.geometry import LatLong
from skytool.geometry.frames import angles_from_direction
from skytool.geometry.sun import SunPosition
from skytool.metrics import COARSE_SIGMA_DEG, horizontal_irradiance, relative_rmse, sigma_px_of, smooth_within

CLOUD_LABELS = (CUMULUS, STRATOCUMULUS, CIRRUS, STRATUS)
#: A work pixel counts as cloud when at least this share of its good input pixels is cloud.
CLOUD_SHARE = 0.5
CAMERA_HEIGHT_M = 1.0
SLANT_FLOOR = 0.05


@dataclass(frozen=True)
class Quality:
    """A ``--quality`` preset: resolution of the work grid and of the volume, iterations and samples."""

    name: str
    work_width: int  # lat-long width of the work grid [px]
    columns: int  # voxels across the volume's horizontal extent
    layers: int  # voxels at most over the volume's height
    iterations: int
    spp: int  # samples per pixel of each render in the loop
    final_spp: int  # samples per pixel of each of the two final renders
    max_extent_m: float = 50000.0  # horizontal half-extent at most
    smooth_px: float = 1.5  # Gaussian sigma of the smoothing of rendered luminance [work px]
    #: Log-densities of the response renders: 1/90x to 7.4x the type's typical extinction.
    levels: tuple[float, ...] = (-4.5, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0)


QUALITIES = {
    "draft": Quality("draft", 128, 240, 24, 2, 8, 24),
    "default": Quality("default", 256, 480, 40, 3, 12, 32),
    "high": Quality("high", 384, 640, 64, 4, 32, 128),
}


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
        from scipy.ndimage import distance_transform_edt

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
    work.filled = _fill_masked(work, image.sun if disc_visible else None)
    return work


#: A solar disc in the image is at least this many times the median sky (measured: visible suns
#: 1.3e3-2.6e6, suns behind cloud 1.3-18).
SUN_VISIBLE_RATIO = 200.0


def sun_visible(image: SkyImage) -> bool:
    """Whether the image shows the solar disc: a pixel within 1 deg of the sun that is saturated, or
    at least SUN_VISIBLE_RATIO times the median sky. A sun behind cloud, however bright the cloud
    around it, is not."""
    from skytool.classify.image import angle_to_sun

    if image.sun is None or image.sun.elevation_deg <= 0:
        return False
    near = np.degrees(angle_to_sun(image.theta, image.phi, image.sun)) < 1.0
    if not near.any():
        return False
    if np.any(image.masks.get("saturated", np.zeros(image.shape, dtype=bool))[near]):
        return True
    lum = image.pixels @ LUMA
    sky = (image.theta < np.pi / 2) & ~image.masked
    median = float(np.median(lum[sky])) if sky.any() else 0.0
    return median > 0 and float(np.max(lum[near])) >= SUN_VISIBLE_RATIO * median


def _fill_masked(work: WorkTarget, sun: SunPosition | None) -> np.ndarray:
    from scipy.ndimage import distance_transform_edt

    from skytool.classify.image import GLARE_CORE_DEG, angle_to_sun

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


#: The disc's own light is summed within this angle of the sun [deg] (at least two pixels), against
#: the median of the ring from 1.5 to 3 times as far.
DISC_RADIUS_DEG = 1.0


def disc_transmittance(image: SkyImage, dni_luminance: float) -> float | None:
    """The share of the sunlight that the image's solar disc shows: its light above the sky around it,
    summed over its solid angle, over the direct normal luminance of the fitted clear sky.

    A disc seen through cirrus measures the cloud's transmittance towards the sun directly; the
    densities fitted around it (in the forward-scattering peak, at the masked glare's edge) do not
    (synthetic cirrus: the ring gave 0.59, the disc 0.48, the original 0.45). None where the disc is
    clipped (saturated), not in the image, or the sun below the horizon."""
    from skytool.classify.image import angle_to_sun

    if image.sun is None or image.sun.elevation_deg <= 0 or not dni_luminance > 0:
        return None
    gamma = np.degrees(angle_to_sun(image.theta, image.phi, image.sun))
    omega = np.broadcast_to(image.projection.solid_angles(), image.shape)
    seen = ~image.masks.get("outside", np.zeros(image.shape, dtype=bool)) & np.all(np.isfinite(image.pixels), axis=-1)
    near = seen & (gamma < 3.0 * DISC_RADIUS_DEG)
    if not near.any():
        return None
    pitch = float(np.degrees(np.sqrt(np.median(omega[near]))))
    radius = max(DISC_RADIUS_DEG, 2.0 * pitch)
    core = seen & (gamma < radius)
    ring = seen & (gamma >= 1.5 * radius) & (gamma < 3.0 * radius)
    saturated = image.masks.get("saturated", np.zeros(image.shape, dtype=bool))
    if not core.any() or not ring.any() or np.any(saturated[gamma < radius]):
        return None
    lum = image.pixels @ LUMA
    disc = float(np.sum((lum[core] - np.median(lum[ring])) * omega[core]))
    return float(np.clip(disc / dni_luminance, 0.0, 1.0))


def distance_to_height(elevation_rad: np.ndarray, height_m: float | np.ndarray, camera_m: float = CAMERA_HEIGHT_M):
    """Distance [m] along a ray of ``elevation_rad`` from ``camera_m`` up to ``height_m`` above the curved
    Earth: the root of |c + t d| = R + h, t = -r0 sin(e) + sqrt(r0^2 sin^2(e) + (R + h)^2 - r0^2)."""
    r0 = EARTH_RADIUS_M + camera_m
    rh = EARTH_RADIUS_M + np.asarray(height_m, dtype=np.float64)
    s = np.sin(np.asarray(elevation_rad, dtype=np.float64))
    return -r0 * s + np.sqrt((r0 * s) ** 2 + rh**2 - r0**2)


@dataclass
class Part:
    """One box of the volume: its grid, its types, and which cloud pixel each occupied voxel takes its
    density from."""

    origin: tuple[float, float, float]
    voxel: tuple[float, float, float]
    shape: tuple[int, int, int]
    types: list[dict[str, Any]]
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
    #: 0.05, so that a slanting ray meets about the optical depth that a vertical one does.
    slant: np.ndarray = field(default_factory=lambda: np.ones(0))
    layers_m: dict[str, tuple[float, float]] = field(default_factory=dict)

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


def build_layout(work: WorkTarget, quality: Quality) -> Layout:
    """Lift the cloud pixels to their type's layer and carve the voxels the labels allow (see the module).

    Each group of layers (:func:`layer_groups`) gets its own box, ``quality.layers`` voxels high and as
    wide as its clouds reach, so that a thin layer is resolved however far above it another one lies."""
    cloud = work.volume_cloud
    vol_labels = work.labels if work.filled is None else work.filled
    pix_labels = vol_labels[cloud]
    present = [lab for lab in CLOUD_LABELS if np.any(pix_labels == lab)]
    if not present:
        return Layout([], [], 0)
    layers = {lab: layer_heights(lab) for lab in present}
    elev = np.pi / 2 - work.theta[cloud]
    tops = np.array([layers[int(lab)][1] for lab in pix_labels])
    bases = np.array([layers[int(lab)][0] for lab in pix_labels])
    reach_top = distance_to_height(elev, tops) * np.cos(elev)
    reach_base = distance_to_height(elev, bases) * np.cos(elev)
    index_of_pixel = np.full(work.labels.shape, -1, dtype=np.int64)
    index_of_pixel[cloud] = np.arange(int(np.count_nonzero(cloud)))
    parts: list[Part] = []
    dropped = 0
    for group in layer_groups(layers):
        h_lo = min(layers[lab][0] for lab in group)
        h_hi = max(layers[lab][1] for lab in group)
        nz = max(2, quality.layers)
        dz = (h_hi - h_lo) / nz
        mine = np.isin(pix_labels, group)
        half = float(min(quality.max_extent_m, max(np.max(reach_top[mine]) * 1.02, 2.0 * dz)))
        dropped += int(np.count_nonzero(mine & (reach_base > half)))
        # Voxels as wide as a work pixel seen straight up at the group's base, where the view is finest.
        finest = h_lo * np.pi / work.projection.height
        types = [cloud_type("overcast" if lab == STRATUS else LABEL_NAMES[lab]).optics() for lab in group]
        for x0, y0, nx, ny, dxy in nested_boxes(half, quality.columns, finest):
            origin = (x0, y0, h_lo)
            voxel = (dxy, dxy, dz)
            index, owner, kind = _carve(work, vol_labels, index_of_pixel, layers, group, origin, voxel, (nz, ny, nx))
            if index.size:
                parts.append(Part(origin, voxel, (nz, ny, nx), types, list(group), index, owner, kind))
    return Layout(
        parts=parts,
        labels=present,
        dropped_pixels=dropped,
        slant=_slant(elev, tops - bases),
        layers_m={LABEL_NAMES[lab]: layers[lab] for lab in present},
    )


#: Each level of :func:`nested_boxes` is this many times finer than the one around it.
NEST_RATIO = 3


def nested_boxes(half: float, columns: int, finest: float) -> list[tuple[float, float, int, int, float]]:
    """Boxes (x0, y0, nx, ny, voxel) that tile the square [-half, half]^2 in nested levels: the outer
    level has ``columns`` voxels across; while its voxels are coarser than 1.5 ``finest``, it keeps
    only a ring (four boxes) and a level NEST_RATIO times finer fills the square inside. Nearby clouds,
    seen large, get fine voxels and distant ones coarse, each about a work pixel across.

    Every box is a whole number of the renderer's majorant cells (4 voxels) across."""
    n = 4 * max(2, math.ceil(columns / 4))
    ring = 4 * max(1, round(n * (NEST_RATIO - 1) / (2 * NEST_RATIO) / 4))
    boxes = []
    h = half
    while True:
        s = 2 * h / n
        inner = h - ring * s
        if s <= 1.5 * finest or inner <= 0:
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


def _camera_z(height: Any, r2: np.ndarray) -> np.ndarray:
    """The vertical coordinate, from the camera, of points ``height`` above the curved Earth at the
    squared horizontal distance ``r2`` from it."""
    return np.sqrt(np.maximum((EARTH_RADIUS_M + height) ** 2 - r2, 0.0)) - EARTH_RADIUS_M - CAMERA_HEIGHT_M


def _carve(
    work: WorkTarget,
    vol_labels: np.ndarray,
    index_of_pixel: np.ndarray,
    layers: dict[int, tuple[float, float]],
    group: list[int],
    origin: tuple[float, float, float],
    voxel: tuple[float, float, float],
    shape: tuple[int, int, int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The voxels of one box whose centres, seen from the camera, fall on a pixel of a label of
    ``group`` whose layer holds the voxel's height: (flat voxel indices, owning pixel, type in group)."""
    nz, ny, nx = shape
    xs = origin[0] + (np.arange(nx) + 0.5) * voxel[0]
    ys = origin[1] + (np.arange(ny) + 0.5) * voxel[1]
    gx, gy = np.meshgrid(xs, ys, indexing="xy")  # (ny, nx)
    r2 = gx**2 + gy**2
    type_of_label = np.zeros(256, dtype=np.int64)
    type_of_label[group] = np.arange(len(group))
    voxel_index, voxel_pixel, voxel_type = [], [], []
    for k in range(nz):
        hk = origin[2] + (k + 0.5) * voxel[2]
        holds = [lab for lab in group if layers[lab][0] <= hk <= layers[lab][1]]
        if not holds:
            continue
        z = _camera_z(hk, r2)
        theta, phi_v = angles_from_direction(np.stack([gx, gy, z], axis=-1))
        px, py, _ = work.projection.pixel_of(theta, phi_v)
        pix = (py.astype(np.int64), px.astype(np.int64))
        lab = vol_labels[pix]
        ok = np.isin(lab, holds) & (theta < np.pi / 2)
        flat = np.flatnonzero(ok)
        owner = index_of_pixel[pix].ravel()[flat]
        voxel_index.append(k * ny * nx + flat)
        voxel_pixel.append(owner)
        voxel_type.append(type_of_label[lab.ravel()[flat]])

    def cat(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)

    return cat(voxel_index), cat(voxel_pixel), cat(voxel_type)


def _path(elevation: Any, thickness: Any) -> np.ndarray:
    """The length of a ray at ``elevation`` through a layer of ``thickness``."""
    return thickness / np.maximum(np.sin(elevation), 1e-6)


def _slant(elevation: np.ndarray, thickness: np.ndarray) -> np.ndarray:
    """The factor that gives a ray at ``elevation`` through a layer of ``thickness`` the optical depth of
    a vertical ray: vertical path / slant path."""
    return np.clip(thickness / _path(elevation, thickness), SLANT_FLOOR, 1.0)


def clear_sun_ray(layout: Layout, sun: SunPosition) -> Layout:
    """The layout without the water-cloud voxels that the ray from the camera to a visible disc crosses.

    Water clouds do not let a disc through, so one seen among them is seen through a gap. The gap can
    be narrower than a work pixel: at 128 px across (2.8 deg) the pixel that holds the sun is often
    cloud, and its voxels covered the disc (synthetic stratocumulus at draft: 0.19 of the disc passed
    where the original passes all of it). A voxel goes when its centre lies within half its diagonal
    (and the disc's radius) of the ray; cirrus ones stay, for :func:`disc_core`."""
    from skytool.sky.hosek_wilkie2012 import SOLAR_RADIUS_RAD

    d = np.asarray(sun.direction, dtype=np.float64)
    parts = []
    for part in layout.parts:
        ny, nx = part.shape[1:]
        k, rest = np.divmod(part.voxel_index, ny * nx)
        j, i = np.divmod(rest, nx)
        x = part.origin[0] + (i + 0.5) * part.voxel[0]
        y = part.origin[1] + (j + 0.5) * part.voxel[1]
        h = part.origin[2] + (k + 0.5) * part.voxel[2]
        z = _camera_z(h, x * x + y * y)
        t = x * d[0] + y * d[1] + z * d[2]
        off = np.sqrt(np.maximum(x * x + y * y + z * z - t * t, 0.0))
        reach = 0.5 * math.sqrt(sum(v * v for v in part.voxel)) + t * math.tan(SOLAR_RADIUS_RAD)
        water = np.asarray(part.labels)[part.voxel_type] != CIRRUS
        keep = ~((t > 0) & (off < reach) & water)
        if keep.all():
            parts.append(part)
        elif keep.any():
            parts.append(replace(part, voxel_index=part.voxel_index[keep], voxel_pixel=part.voxel_pixel[keep],
                                 voxel_type=part.voxel_type[keep]))  # fmt: skip
    return replace(layout, parts=parts)


def disc_core(
    work: WorkTarget, layout: Layout, sun: SunPosition, transmittance: float | None
) -> tuple[np.ndarray, np.ndarray] | None:
    """The cirrus pixels of the volume around a visible disc (indices among the volume's cloud pixels),
    and the log-density for each that gives the sun's ray through the layer the measured
    ``transmittance``; None where there is no such pixel or no measurement.

    They are the masked core around the sun and the pixels within 1.5 pixels of it: the sun's ray
    crosses voxels whose centres lie up to about a pixel to its side, and these take the density of
    the pixel that they project onto (at 128 px across, a pixel is 2.8 deg, and often no centre lies
    within the core)."""
    from skytool.classify.image import GLARE_CORE_DEG, angle_to_sun

    if transmittance is None or work.filled is None or sun.elevation_deg <= 0:
        return None
    cloud = work.volume_cloud
    gamma = np.degrees(angle_to_sun(work.theta, work.phi, sun))
    pitch = 180.0 / work.projection.height  # a lat-long pixel's height [deg]
    near = gamma < max(GLARE_CORE_DEG, 1.5 * pitch)
    core = (cloud & near & (work.filled == CIRRUS))[cloud]
    if not core.any():
        return None
    lo, hi = layer_heights(CIRRUS)
    path = float(_path(np.radians(sun.elevation_deg), hi - lo))
    tau = -math.log(max(transmittance, 1e-6))
    typical = cloud_type(LABEL_NAMES[CIRRUS]).extinction
    with np.errstate(divide="ignore"):
        u = np.log(tau / (typical * layout.slant[core] * path))
    return np.flatnonzero(core), np.clip(u, DISC_LOG_DENSITY_MIN, None)


#: The thinnest core of :func:`disc_core` (a disc that shows all of the sun): 1/400 of the typical cirrus.
DISC_LOG_DENSITY_MIN = -6.0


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
            typical = np.array([cloud_type(str(t["name"])).extinction for t in part.types])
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


class Renderer:
    """Path-traces a volume from the camera onto the work grid, lit by the fitted sky and sun."""

    def __init__(self, work: WorkTarget, sky: FittedSky, sun: SunPosition) -> None:
        from skytool.render.cloudy import sky_table
        from skytool.render.volume.render import SKY_TABLE_WIDTH

        self.work, self.sky, self.sun = work, sky, sun
        self.clear = _clear_render(work, sky, sun)
        self.table = sky_table(sky, sun, SKY_TABLE_WIDTH)
        self.dni = sky.sun_irradiance()
        # Trace the cloud pixels and a ring of clear ones around them (the volume's blur reaches there).
        from scipy.ndimage import binary_dilation

        self.only = binary_dilation(work.cloud, iterations=2) & work.valid

    def render(self, volumes: list[CloudVolume], spp: int, seed: int, sunlight: bool = True) -> np.ndarray:
        """The work grid with the clouds; without ``sunlight``, lit by the sky alone."""
        from skytool.render.volume.render import CloudSettings, render_clouds

        if all(v.is_empty() for v in volumes):
            return np.array(self.clear, dtype=np.float64)
        settings = CloudSettings(spp=spp, seed=seed, camera_height=CAMERA_HEIGHT_M)
        out = render_clouds(
            self.clear, self.work.projection, volumes, self.table, self.sun, self.dni if sunlight else None,
            self.sky.turbidity, 0.0, settings, only=self.only,
        )  # fmt: skip
        return out.pixels.astype(np.float64)


def _bracket(levels: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each log-density ``u``, the level below it and its weight towards the next (clipped)."""
    k = np.clip(np.searchsorted(levels, u) - 1, 0, levels.size - 2)
    return k, np.clip((u - levels[k]) / (levels[k + 1] - levels[k]), 0.0, 1.0)


def _curve_at(levels: np.ndarray, curves: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Each pixel's response curve (levels, N), interpolated in log luminance, at its log-density ``u``."""
    k, w = _bracket(levels, u)
    cols = np.arange(u.size)
    lo, hi = np.log(curves[k, cols]), np.log(curves[k + 1, cols])
    return np.exp(lo + w * (hi - lo))


#: A response is kept at least this share of its brightest level (see :func:`floor_curves`).
CURVE_FLOOR = 1e-3


def floor_curves(curves: np.ndarray) -> np.ndarray:
    """Each pixel's response (levels, N), kept at least ``CURVE_FLOOR`` of its own maximum, so that
    it can be interpolated in log luminance.

    A slab many times denser than the type's typical cloud renders black (no path escapes within the
    renderer's bounces), and its log is -inf. The curves used to be replaced by a least-squares
    quadratic in log luminance, through ``log(1e-12)`` at those levels: the zeros decided the fit, and
    the curve came out 5-15 times too bright at the levels that the targets need. The responses are
    already smoothed over each pixel's cloud neighbours, so they are interpolated as they are."""
    return np.maximum(curves, CURVE_FLOOR * curves.max(axis=0, keepdims=True) + 1e-12)


#: Gaussian sigma [work px] of the smoothing behind the error that picks the best volume so far.
CHECK_SMOOTH_PX = 3.0
#: Candidate log-densities of the per-pixel solve, and the pull towards the type's typical density.
SOLVE_STEPS = 81
SOLVE_PRIOR = 0.005
#: Weight of the colour term of the solve, per unit of log(blue / red), against log luminance, and
#: the colour distance beyond which it no longer grows (a pixel with a channel at 0 has a log ratio of
#: +-20; the branches of a cloud differ by about 0.8).
CHROMA_WEIGHT = 1.0
CHROMA_CAP = 1.0


def chroma(rgb: np.ndarray) -> np.ndarray:
    """log(blue / red) of ``rgb`` (..., 3): the sky's blue against the clouds' white."""
    return np.log(np.maximum(rgb[..., 2], 1e-9) / np.maximum(rgb[..., 0], 1e-9))


def _interp_levels(levels: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """``values`` (levels, N), linearly interpolated at each log-density of ``grid``: (grid, N)."""
    k, w = _bracket(levels, grid)
    return values[k] + w[:, None] * (values[k + 1] - values[k])


def solve_densities(
    levels: np.ndarray,
    curves: np.ndarray,
    target: np.ndarray,
    correction: np.ndarray,
    colour: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Per pixel, the log-density whose (corrected) response comes closest to the target luminance in
    log terms, with a weak pull towards 0 (the typical density) where the response is flat.

    ``colour`` = (chroma curves (levels, N), target chroma (N,), group of each pixel (N,)) adds the
    colour's distance. A cloud's luminance does not tell thin from thick: a thin one lets the sky
    through and a thick one shades its base, and both can match the target. Its colour does: a thin
    cloud is blue with the sky behind it, a thick one white (synthetic cumulus: log(B/R) 0.68 where the
    original passes more than half the sky, -0.08 where it is opaque; the luminance matched at both
    ends of the curve). The renderer's cloud colour need not be the camera's, so each group's (type's)
    median offset between the target and the luminance-only solution's colour is taken out first:
    the colour picks between densities, it does not recolour the clouds."""
    grid = np.linspace(levels[0], levels[-1], SOLVE_STEPS)
    log_t = np.log(np.maximum(target, 1e-9))
    scaled = curves * correction
    cost = np.abs(_interp_levels(levels, np.log(scaled), grid) - log_t)  # log of _curve_at at each step
    cost += (SOLVE_PRIOR * grid * grid)[:, None]
    if colour is not None and target.size:
        curve_chroma, target_chroma, groups = colour
        at = _interp_levels(levels, curve_chroma, grid)
        offset = target_chroma - at[np.argmin(cost, axis=0), np.arange(target.size)]
        for g in np.unique(groups):
            mine = groups == g
            offset[mine] = np.median(offset[mine])
        cost += CHROMA_WEIGHT * np.minimum(np.abs(at - (target_chroma - offset)), CHROMA_CAP)
    return grid[np.argmin(cost, axis=0)]


#: The sun's colour gains from the clouds are kept within this factor of the clear sky's.
SUN_COLOUR_RANGE = 2.0


def fit_sun_colour(full: np.ndarray, sky_only: np.ndarray, target: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Per-channel gains (3,) on the sunlight, of unit luminance, that bring the rendered cloud pixels
    (``full`` (N, 3), of which ``sky_only`` is the part lit by the sky) closest to ``target`` (N, 3).

    Clouds scatter all colours alike, so the colour of their sunlit part is the sunlight's as the camera
    saw it. Each pixel counts by ``weight`` over its target luminance squared: relative errors, so
    that the few bright pixels by the sun do not decide alone. Only the colour changes; the brightness
    is the densities' business."""
    sun = np.maximum(full - sky_only, 0.0)
    want = target - sky_only
    w = weight / np.maximum(target @ LUMA, 1e-9) ** 2
    den = np.sum(w[:, None] * sun**2, axis=0)
    if np.any(den <= 0):
        return np.ones(3)
    gain = np.sum(w[:, None] * sun * want, axis=0) / den
    mean_sun = np.sum(w[:, None] * sun, axis=0)
    gain = np.maximum(gain, 1e-6)
    gain *= float(mean_sun @ LUMA) / float((gain * mean_sun) @ LUMA)
    return np.clip(gain, 1.0 / SUN_COLOUR_RANGE, SUN_COLOUR_RANGE)


@dataclass
class Reconstruction:
    volumes: list[CloudVolume]  # the parts of the volume
    work: WorkTarget
    fit: ClearSkyFit
    sun: SunPosition
    layout: Layout
    log_density: np.ndarray
    history: list[dict[str, Any]]
    summary: dict[str, Any]
    render: np.ndarray | None = None  # the final render on the work grid
    interrupted: bool = False


ProgressFn = Callable[[int, int, float], None]


def reconstruct(
    image: SkyImage,
    labels: np.ndarray,
    quality: Quality,
    *,
    seed: int = 0,
    progress: ProgressFn | None = None,
    final_renders: bool = True,
) -> Reconstruction:
    """Reconstruct the clouds of ``image`` (a loaded sky image with its sun) from ``labels`` (its size)."""
    t_start = time.perf_counter()
    if image.sun is None:
        raise ParameterError(
            "sun-elevation", f"{image.path}: no sun position in the metadata and none found in the image; give one"
        )
    sun = image.sun
    if labels.shape != image.shape:
        raise ParameterError("labels", f"labels are {labels.shape}, the image {image.shape}")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    good = ~image.masked
    clear = good & (labels == CLEAR)
    fit = fit_clear_sky(image.pixels, clear, image.theta, image.phi, sun, valid=good & (labels != MASKED), seed=seed)
    timings["sky_fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sky = FittedSky(fit, sun)
    visible = sun_visible(image)
    work = to_work_grid(image, labels, quality.work_width, disc_visible=visible)
    layout = build_layout(work, quality)
    if visible:
        layout = clear_sun_ray(layout, sun)
    timings["lift"] = time.perf_counter() - t0
    cloud = work.cloud
    n_cloud = int(np.count_nonzero(cloud))
    spread = work.nearest_fitted()  # the volume's cloud pixels take the density of the nearest fitted one
    # A disc seen through cirrus: the masked core takes the density that its brightness measures.
    dni = sky.sun_irradiance()
    measured = disc_transmittance(image, float(dni @ LUMA)) if visible and dni is not None else None
    core = disc_core(work, layout, sun, measured)

    def volume_field(u_fitted: np.ndarray) -> np.ndarray:
        """The log-density of every volume pixel from those of the fitted pixels."""
        out = np.array(u_fitted[spread], dtype=np.float64)
        if core is not None:
            out[core[0]] = core[1]
        return out

    u = np.zeros(n_cloud)
    history: list[dict[str, Any]] = []
    interrupted = False
    best_u, best_err = u.copy(), math.inf
    renderer: Renderer | None = None
    if layout.occupied_voxels and n_cloud:
        renderer = Renderer(work, sky, sun)
        target = work.rgb[cloud] @ LUMA
        levels = np.asarray(quality.levels, dtype=np.float64)
        curves = np.zeros((levels.size, n_cloud))
        curve_chroma = np.zeros((levels.size, n_cloud))
        lum_map = np.zeros(work.labels.shape)
        total = levels.size + quality.iterations
        done = 0

        def smoothed_values(values: np.ndarray, sigma: float = quality.smooth_px) -> np.ndarray:
            """Per-cloud-pixel ``values``, smoothed over the cloud neighbours (floored at 1e-9)."""
            lum_map[cloud] = values
            return np.maximum(smooth_within(lum_map, cloud, sigma)[cloud], 1e-9)

        def smoothed(img: np.ndarray, sigma: float = quality.smooth_px) -> np.ndarray:
            return smoothed_values((img @ LUMA)[cloud], sigma)

        try:
            # The response of every pixel to the density of the whole field, at a few levels.
            for k, level in enumerate(levels):
                t_it = time.perf_counter()
                volume = make_volume(layout, volume_field(np.full(n_cloud, level)))
                img = renderer.render(volume, quality.spp, seed=seed + k)
                curves[k] = smoothed(img)
                curve_chroma[k] = np.log(smoothed_values(img[..., 2][cloud]) / smoothed_values(img[..., 0][cloud]))
                err = relative_rmse(img, work.rgb, work.projection, mask=cloud)
                history.append({"stage": "response", "log_density": float(level), "error": err,
                                "seconds": time.perf_counter() - t_it})  # fmt: skip
                done += 1
                if progress is not None:
                    progress(done, total, err)
            curves = floor_curves(curves)
            colour = (curve_chroma, chroma(work.rgb[cloud]), work.labels[cloud])
            u = solve_densities(levels, curves, target, np.ones(n_cloud), colour)
            t_check = smoothed(work.rgb, CHECK_SMOOTH_PX)
            log_ratio = np.zeros(n_cloud)
            for it in range(quality.iterations):
                t_it = time.perf_counter()
                img = renderer.render(make_volume(layout, volume_field(u)), quality.spp, seed=seed + 100 + it)
                actual = smoothed(img)
                err = relative_rmse(img, work.rgb, work.projection, mask=cloud)
                check = smoothed(img, CHECK_SMOOTH_PX)
                log_err = float(np.mean(np.abs(np.log(check / t_check))))
                if log_err < best_err:
                    best_u, best_err = u.copy(), log_err
                history.append({"stage": "refine", "iteration": it, "error": err, "log_error": log_err,
                                "seconds": time.perf_counter() - t_it})  # fmt: skip
                # The neighbours' densities now differ from the uniform fields of the response: each
                # pixel's curve is scaled by the mean (over the renders so far) log ratio of what it
                # showed at its chosen density to what the curves predicted, both smoothed alike, so
                # that the ratio is the neighbours' effect and not the target's own fine structure;
                # the mean averages the noise.
                predicted = smoothed_values(_curve_at(levels, curves, u))
                log_ratio += np.log(np.clip(actual / predicted, 0.2, 5.0))
                u = solve_densities(levels, curves, target, np.exp(log_ratio / (it + 1)), colour)
                done += 1
                if progress is not None:
                    progress(done, total, err)
            if not quality.iterations:
                best_u = u
        except KeyboardInterrupt:
            interrupted = True
    volumes = make_volume(layout, volume_field(best_u) if n_cloud else np.zeros(spread.size))
    if renderer is not None and not interrupted and renderer.dni is not None and n_cloud:
        # The sunlight's colour, from the clouds (the clear-sky fit's colour gains fit the sky).
        full = renderer.render(volumes, quality.spp, seed=seed + 300)[cloud]
        sky_lit = renderer.render(volumes, quality.spp, seed=seed + 301, sunlight=False)[cloud]
        solid = np.broadcast_to(work.projection.solid_angles(), cloud.shape)[cloud]
        gain = fit_sun_colour(full, sky_lit, work.rgb[cloud], solid)
        fit = replace(fit, sun_colour=(float(gain[0]), float(gain[1]), float(gain[2])))
        sky = FittedSky(fit, sun)
        renderer.dni = sky.sun_irradiance()
    timings["optimise"] = time.perf_counter() - t_start - sum(timings.values())
    summary: dict[str, Any] = {
        "image": image.path,
        "image_size": [image.shape[1], image.shape[0]],
        "projection": image.projection.describe()["projection"],
        "sun": {
            **sun.describe(),
            "source": image.sun_source,
            "visible": visible,
            "disc_transmittance": measured,
            "disc_core": "cirrus of the measured transmittance" if core is not None else None,
        },
        "sky_fit": fit.describe(),
        "quality": quality.name,
        "work_grid": {"projection": "latlong", "width": work.projection.width, "cloud_pixels": n_cloud},
        "cloud_pixels_by_type": {
            LABEL_NAMES[lab]: int(np.count_nonzero(work.labels[cloud] == lab)) for lab in layout.labels if n_cloud
        },
        "layers_m": {k: list(v) for k, v in layout.layers_m.items()},
        "dropped_pixels": layout.dropped_pixels,
        "filled_pixels": int(spread.size - n_cloud),
        "parts": [part.describe() for part in layout.parts],
        "occupied_voxels": layout.occupied_voxels,
        "iterations": len(history),
        "interrupted": interrupted,
        "history": history,
        "timings": timings,
    }
    result = Reconstruction(volumes, work, fit, sun, layout, best_u, history, summary, interrupted=interrupted)
    if renderer is not None and final_renders and not interrupted:
        t0 = time.perf_counter()
        a = renderer.render(volumes, quality.final_spp, seed=seed + 7919)
        b = renderer.render(volumes, quality.final_spp, seed=seed + 7920)
        timings["final_render"] = time.perf_counter() - t0
        result.render = 0.5 * (a + b)
        coarse_px = sigma_px_of(COARSE_SIGMA_DEG, work.projection.width)
        summary["error"] = {
            "rel_rmse_cloud": relative_rmse(a, work.rgb, work.projection, mask=cloud, pred_b=b),
            "rel_rmse_cloud_one_render": relative_rmse(a, work.rgb, work.projection, mask=cloud),
            "rel_rmse_cloud_coarse": relative_rmse(
                a, work.rgb, work.projection, mask=cloud, pred_b=b, sigma_px=coarse_px
            ),
            "coarse_sigma_deg": COARSE_SIGMA_DEG,
            "final_spp": quality.final_spp,
            "irradiance_rel": float(_irradiance_error(result.render, work)),
            "definition": "relative RMSE (skytool.metrics, solid-angle weighted) over the cloud pixels of "
            "the work grid, noise-free estimate from two independent renders (coarse: of both smoothed by a "
            "Gaussian of coarse_sigma_deg within those pixels); irradiance: horizontal, over "
            "the valid work pixels (sun glare and saturated pixels excluded), luminance",
        }
    elif renderer is None:
        summary["error"] = {
            "rel_rmse_cloud": 0.0,
            "irradiance_rel": float(_irradiance_error(_clear_render(work, sky, sun), work)),
        }
    summary["seconds"] = time.perf_counter() - t_start
    return result


def _clear_render(work: WorkTarget, sky: FittedSky, sun: SunPosition) -> np.ndarray:
    from skytool.render.envmap import render_sky

    return np.asarray(render_sky(sky, work.projection, sun, sun_disk=False).pixels, dtype=np.float64)


def _irradiance_error(render: np.ndarray, work: WorkTarget) -> float:
    e_r = horizontal_irradiance(render, work.projection, work.valid) @ LUMA
    e_t = horizontal_irradiance(work.rgb, work.projection, work.valid) @ LUMA
    return float(e_r / e_t - 1.0) if e_t > 0 else float("nan")
