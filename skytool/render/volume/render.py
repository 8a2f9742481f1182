"""Rendering clouds into an envmap: what is traced, what is evaluated analytically, and the composite.

The clear sky (the analytic or neural model, the solar disc, the ground) is rendered as without
clouds. Then only the pixels whose rays can meet a cloud volume's bounding box (a cone test over the
pixel's footprint) are path-traced, with the sky model tabulated as the light of escaping paths and the
sun as a directional light of the irradiance that reaches each scattering point's height. Each traced
pixel becomes ``L_scattered + T * L_clear``: the scattered light plus the clear sky behind the clouds,
seen through their transmittance. Pixels below the horizon keep the clear-sky ground.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skytool.clouds.types import LABEL_NAMES, MASKED, PHASES
from skytool.clouds.volume import EARTH_RADIUS_M, CloudVolume
from skytool.errors import ParameterError
from skytool.geometry.frames import direction_from_angles
from skytool.geometry.projection import Projection
from skytool.geometry.sun import SunPosition

#: Coarse majorant cells span this many voxels per axis.
MAJORANT_CELL = 4
#: Tentative collisions per majorant cell at least (see :func:`pack`).
MIN_TENTATIVE_PER_CELL = 4.0
#: A pixel is labelled with a cloud type when the clouds hide at least this fraction of the sky behind.
LABEL_OPACITY = 0.05
#: Scale heights [m] of molecules (Rayleigh) and aerosols, for the sunlight at cloud height.
H_RAYLEIGH, H_AEROSOL = 8000.0, 1200.0
#: Effective wavelengths [um] of linear sRGB R, G, B.
RGB_WAVELENGTHS_UM = (0.612, 0.549, 0.465)
SKY_TABLE_WIDTH = 512


@dataclass
class CloudSettings:
    """The quality knobs and switches of a cloudy render."""

    spp: int = 16
    max_bounces: int = 1024
    seed: int = 0
    sun_light: bool = True  # next-event estimation of the sun
    ground_bounce: bool = False  # paths may bounce off a Lambertian ground of the sky's albedo
    curved: bool = True  # heights above the curved Earth (False: a flat Earth, as in Mitsuba)
    camera_height: float = 1.0  # [m] above the ground
    solid_ground: bool = True  # False: no ground at all (furnace tests), paths escape downwards too
    forward_peak: str = "delta"  # water clouds' diffraction peak as unscattered light, or "exact"

    def __post_init__(self) -> None:
        if self.spp < 1:
            raise ParameterError("spp", f"must be at least 1, got {self.spp}")
        if self.max_bounces < 1:
            raise ParameterError("max_bounces", f"must be at least 1, got {self.max_bounces}")
        if self.forward_peak not in ("delta", "exact"):
            raise ParameterError("forward_peak", f"must be delta or exact, got {self.forward_peak!r}")
        if not math.isfinite(self.camera_height) or self.camera_height < 0:
            raise ParameterError("camera_height", f"must be finite and >= 0, got {self.camera_height}")


@dataclass
class PackedClouds:
    """Cloud volumes packed into the flat arrays of :mod:`skytool.render.volume.kernels`."""

    ext: np.ndarray
    typ: np.ndarray
    maj: np.ndarray
    gi: np.ndarray
    gf: np.ndarray
    tp: np.ndarray
    boxes: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    type_names: list[str] = field(default_factory=list)


def _flat_box(volume: CloudVolume, curved: bool) -> tuple[np.ndarray, np.ndarray]:
    """The observer-frame (ENU) box that holds every point where the volume's lookup can be non-zero."""
    lo, hi = volume.bounds()
    if volume.interpolation == "trilinear":
        half = 0.5 * np.array(volume.voxel)  # trilinear support reaches half a voxel beyond the centres
        lo, hi = lo - half, hi + half
    if not curved:
        return lo, hi
    xs, ys = np.array([lo[0], hi[0]]), np.array([lo[1], hi[1]])
    r_max = float(np.sqrt(np.max(xs**2) + np.max(ys**2)))
    r_min = float(np.hypot(np.clip(0.0, lo[0], hi[0]), np.clip(0.0, lo[1], hi[1])))
    r = EARTH_RADIUS_M
    z_lo = math.sqrt(max((r + lo[2]) ** 2 - r_max**2, 0.0)) - r if (r + lo[2]) > r_max else -r
    z_hi = math.sqrt((r + hi[2]) ** 2 - r_min**2) - r
    return np.array([lo[0], lo[1], z_lo]), np.array([hi[0], hi[1], z_hi])


def _type_rows(v: CloudVolume, forward_peak: str) -> tuple[list[list[float]], np.ndarray]:
    """Kernel rows of the volume's types, and the factor on each type's extinction.

    With ``forward_peak="delta"`` the narrow Henyey-Greenstein lobe of the water-cloud blend (g about
    0.995: half its power within 0.24 deg of straight on, narrower than the solar disc and than a
    pixel of any envmap here) is treated as unscattered light, the similarity (delta-scaling)
    transform: extinction times (1 - f ssa), albedo ssa (1 - f) / (1 - f ssa), and the Draine lobe
    alone as the phase function, f = 1 - w_draine being the lobe's share. Next-event estimation of the
    sun through a 0.24 deg lobe is otherwise all fireflies, and paths take twice as many events.
    """
    rows, scale = [], np.ones(len(v.types))
    for k, t in enumerate(v.types):
        phase = PHASES[t["phase"]]
        ssa = float(t["single_scattering_albedo"])
        if phase == PHASES["hg"]:
            rows.append([phase, ssa, t["g"], 0.0, 0.0, 0.0, t["label"]])
            continue
        w = float(t["w_draine"])
        if forward_peak == "delta":
            f = 1.0 - w
            scale[k] = 1.0 - f * ssa
            ssa, w = ssa * (1.0 - f) / (1.0 - f * ssa), 1.0
        rows.append([phase, ssa, t["g_hg"], t["g_draine"], t["alpha"], w, t["label"]])
    return rows, scale


def pack(
    volumes: list[CloudVolume], curved: bool, names: list[str] | None = None, forward_peak: str = "exact"
) -> PackedClouds:
    """Pack the volumes and build their majorant grids; their boxes must not overlap.

    ``forward_peak`` is ``exact`` or ``delta`` (see :func:`_type_rows`)."""
    from skytool.render.volume.kernels import R_EARTH
    from skytool.render.volume.majorant import build_majorant

    assert abs(R_EARTH - EARTH_RADIUS_M) < 1e-6
    ext_parts: list[np.ndarray] = []
    typ_parts: list[np.ndarray] = []
    maj_parts: list[np.ndarray] = []
    gi_rows: list[list[Any]] = []
    gf_rows: list[list[Any]] = []
    tp_rows: list[list[float]] = []
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    type_names: list[str] = []
    offset = maj_offset = type_offset = 0
    for v in volumes:
        nz, ny, nx = v.shape
        lo, hi = _flat_box(v, curved)
        rows, scale = _type_rows(v, forward_peak)
        extinction = v.extinction
        if np.any(scale != 1.0):
            extinction = (v.extinction * scale.astype(np.float32)[v.type_index]).astype(np.float32)
        cell = np.array(v.voxel) * MAJORANT_CELL
        cell[2] = max(cell[2], (hi[2] - lo[2]) / 4096.0)
        dims = np.maximum(1, np.ceil((hi - lo) / cell).astype(np.int64))
        maj = build_majorant(
            extinction,
            np.array(v.origin),
            np.array(v.voxel),
            lo,
            cell,
            dims,
            int(curved),
            int(v.interpolation == "trilinear"),
        )
        # A floor on non-zero majorants, so that a ray draws a few tentative collisions per cell: ratio
        # tracking multiplies by (1 - sigma / majorant) at each, and with a majorant as thin as the
        # medium one draw takes nearly all of the transmittance, which makes it as noisy as a hit-or-miss.
        floor = MIN_TENTATIVE_PER_CELL / float(np.linalg.norm(cell))
        maj = np.where(maj > 0, np.maximum(maj, floor), 0.0).astype(np.float32)
        gi_rows.append(
            [offset, nx, ny, nz, int(curved), int(v.interpolation == "trilinear"), type_offset, maj_offset, *dims]
        )
        # Rays are tracked in the box itself, not in the majorant cells' whole-cell cover of it, so that
        # boxes that meet (the parts of a nested grid) meet exactly.
        top = np.minimum(lo + dims * cell, hi)
        gf_rows.append([*v.origin, *v.voxel, *lo, *cell, *lo, *top])
        boxes.append((lo, top))
        ext_parts.append(extinction.reshape(-1))
        typ_parts.append(v.type_index.reshape(-1))
        maj_parts.append(maj.reshape(-1))
        offset += v.extinction.size
        maj_offset += maj.size
        tp_rows.extend(rows)
        type_names.extend(str(t["name"]) for t in v.types)
        type_offset += len(v.types)
    for a in range(len(boxes)):
        for b in range(a + 1, len(boxes)):
            (alo, ahi), (blo, bhi) = boxes[a], boxes[b]
            # Boxes that meet (the parts of a nested grid) do not overlap, whatever the rounding.
            tol = 1e-6 * max(1.0, float(np.max(np.abs([alo, ahi, blo, bhi]))))
            if np.all(alo < bhi - tol) and np.all(blo < ahi - tol):
                which = f"{names[a]} and {names[b]}" if names else f"volumes {a} and {b}"
                raise ParameterError("clouds", f"{which} overlap; cloud volumes must occupy separate layers or areas")
    return PackedClouds(
        ext=np.ascontiguousarray(np.concatenate(ext_parts), dtype=np.float32),
        typ=np.ascontiguousarray(np.concatenate(typ_parts), dtype=np.uint8),
        maj=np.ascontiguousarray(np.concatenate(maj_parts), dtype=np.float32),
        gi=np.array(gi_rows, dtype=np.int64),
        gf=np.array(gf_rows, dtype=np.float64),
        tp=np.array(tp_rows, dtype=np.float64),
        boxes=boxes,
        type_names=type_names,
    )


def air_mass(elevation_deg: float) -> float:
    """Relative optical air mass (Kasten & Young 1989)."""
    e = max(elevation_deg, 0.0)
    return 1.0 / (math.sin(math.radians(e)) + 0.50572 * (e + 6.07995) ** -1.6364)


def sun_vector(sun: SunPosition, dni_ground: np.ndarray | None, turbidity: float, enabled: bool) -> np.ndarray:
    """The kernel's sun row: direction, on/off, ground DNI and the optical depths that set how much
    brighter (and less reddened) the sunlight is at a height h: the Rayleigh optical depth
    0.008735 lambda^-4.08 and the aerosol one beta lambda^-1.3 with beta = 0.04608 T - 0.04586
    (Preetham et al. 1999), with scale heights of 8 km and 1.2 km."""
    lam = np.array(RGB_WAVELENGTHS_UM)
    tau_r = 0.008735 * lam**-4.08
    beta = max(0.04608 * turbidity - 0.04586, 0.0)
    tau_a = beta * lam**-1.3
    on = enabled and dni_ground is not None and sun.elevation_deg > 0.0
    e0 = np.zeros(3) if dni_ground is None else np.asarray(dni_ground, dtype=np.float64)
    return np.array(
        [*sun.direction, float(on), *e0, air_mass(sun.elevation_deg), *tau_r, *tau_a, H_RAYLEIGH, H_AEROSOL]
    )


def pixel_rays(projection: Projection) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pixel: centre direction, the direction change across the pixel in x and in y, and whether
    the pixel is valid and above the horizon; (H*W, 3) arrays and an (H*W,) mask."""

    def dirs(dx: float, dy: float) -> tuple[np.ndarray, np.ndarray]:
        theta, phi, valid = projection.angles(dx, dy)
        t, p = np.broadcast_arrays(theta, phi)
        ok = np.ones(t.shape, dtype=bool) if valid is None else np.broadcast_to(valid, t.shape)
        return direction_from_angles(t, p).reshape(-1, 3), ok.reshape(-1)

    centre, valid = dirs(0.5, 0.5)
    du = dirs(1.0, 0.5)[0] - dirs(0.0, 0.5)[0]
    dv = dirs(0.5, 1.0)[0] - dirs(0.5, 0.0)[0]
    above = valid & (centre[:, 2] > 0.0)
    return centre, du, dv, above


def rays_meet_boxes(centre: np.ndarray, du: np.ndarray, dv: np.ndarray, camera: np.ndarray, boxes: list) -> np.ndarray:
    """Whether any ray through each pixel's footprint can meet one of the boxes (a conservative cone test)."""
    half_angle = 0.5 * (np.linalg.norm(du, axis=1) + np.linalg.norm(dv, axis=1)) + 1e-9
    hit = np.zeros(centre.shape[0], dtype=bool)
    for lo, hi in boxes:
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        reach = float(np.max(np.linalg.norm(corners - camera, axis=1)))
        margin = (reach * np.tan(np.minimum(half_angle, 1.0)))[:, None]
        blo, bhi = lo[None, :] - margin - camera, hi[None, :] + margin - camera
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / centre
            ta, tb = blo * inv, bhi * inv
        ta = np.where(np.isnan(ta), -np.inf, ta)
        tb = np.where(np.isnan(tb), np.inf, tb)
        t0 = np.max(np.minimum(ta, tb), axis=1)
        t1 = np.min(np.maximum(ta, tb), axis=1)
        hit |= np.maximum(t0, 0.0) <= t1
    return hit


@dataclass
class CloudRender:
    pixels: np.ndarray  # (H, W, 3)
    transmittance: np.ndarray  # (H, W)
    distance: np.ndarray  # (H, W) [m], 0 where nothing scatters
    label: np.ndarray  # (H, W) uint8 label ids
    traced_pixels: int
    timings: dict[str, float]
    effects: list[str]
    #: The share of the solar disc's light (luminance) that passes the clouds, where a disc was given.
    disc_transmittance: float | None = None


def render_clouds(
    clear: np.ndarray,
    projection: Projection,
    volumes: list[CloudVolume],
    sky_table: np.ndarray,
    sun: SunPosition,
    dni_ground: np.ndarray | None,
    turbidity: float,
    ground_albedo: float,
    settings: CloudSettings,
    names: list[str] | None = None,
    only: np.ndarray | None = None,
    disc: Any = None,
) -> CloudRender:
    """Composite the clouds over the clear render ``clear`` (H, W, 3).

    ``only`` (H, W) bool restricts the tracing to those pixels (the others keep ``clear``).

    ``disc`` (:class:`skytool.sky.sun_disc.DiscSamples`, or None) is the solar disc, not in ``clear``:
    each of its samples is dimmed by the transmittance along its own direction and splatted into its
    pixel. A pixel's own transmittance is the mean over the whole pixel, and a pixel is many times the
    disc: at 128 px across, a cirrus pixel passing 0.67 held a disc behind 0.45."""
    from skytool.render.volume.kernels import ray_transmittances, render_pixels

    timings: dict[str, float] = {}
    h, w = projection.height, projection.width
    t0 = time.perf_counter()
    live = [v for v in volumes if not v.is_empty()]
    centre, du, dv, above = pixel_rays(projection)
    camera = np.array([0.0, 0.0, settings.camera_height])
    trans = np.ones(h * w)
    dist = np.zeros(h * w)
    label = np.where(above, 0, MASKED).astype(np.uint8)
    out = np.array(clear, dtype=np.float32, copy=True).reshape(-1, 3)
    effects: list[str] = []
    traced = 0
    if live:
        packed = pack(live, settings.curved, names, settings.forward_peak)
        wanted = above & rays_meet_boxes(centre, du, dv, camera, packed.boxes)
        if only is not None:
            wanted &= np.asarray(only, dtype=bool).reshape(-1)
        todo = np.nonzero(wanted)[0]
        sun_row = sun_vector(sun, dni_ground, turbidity, settings.sun_light)
        bounce = float(settings.ground_bounce and ground_albedo > 0)
        ground = np.array([ground_albedo] * 3 + [bounce, float(settings.curved), float(settings.solid_ground)])
        timings["pack"] = time.perf_counter() - t0
        traced = int(todo.size)
        if traced:
            t1 = time.perf_counter()
            n_labels = max(LABEL_NAMES) + 1
            radiance = np.zeros((traced, 3))
            tr = np.zeros(traced)
            di = np.zeros(traced)
            lab = np.zeros((traced, n_labels))
            render_pixels(
                packed.ext, packed.typ, packed.maj, packed.gi, packed.gf, packed.tp, n_labels,
                np.ascontiguousarray(sky_table, dtype=np.float64), sun_row, ground, camera,
                np.ascontiguousarray(centre[todo]), np.ascontiguousarray(du[todo]), np.ascontiguousarray(dv[todo]),
                todo.astype(np.int64), settings.spp, settings.max_bounces, settings.seed, radiance, tr, di, lab,
            )  # fmt: skip
            timings["trace"] = time.perf_counter() - t1
            out[todo] = radiance + tr[:, None] * out[todo]
            trans[todo] = tr
            dist[todo] = di
            opacity = 1.0 - tr
            label[todo] = np.where(opacity >= LABEL_OPACITY, np.argmax(lab, axis=1), 0).astype(np.uint8)
        effects = ["clouds", "single_scattering" if settings.max_bounces == 1 else "multiple_scattering"]
        if sun_row[3]:
            effects.append("cloud_sun_light")
        if ground[3]:
            effects.append("cloud_ground_bounce")
    disc_t = None
    if disc is not None:
        from skytool.classify.image import LUMA
        from skytool.render.envmap import disc_pixels
        from skytool.sky.sun_disc import DiscSamples

        t2 = time.perf_counter()
        through = np.ones(disc.directions.shape[0])
        if live:
            ray_transmittances(
                packed.ext, packed.typ, packed.maj, packed.gi, packed.gf, packed.tp.shape[0], camera,
                np.ascontiguousarray(disc.directions, dtype=np.float64), max(4, settings.spp),
                settings.seed + DISC_SEED, through,
            )  # fmt: skip
        dimmed = DiscSamples(disc.directions, disc.solid_angles, disc.radiance * through[:, None])
        rows, cols, radiance = disc_pixels(projection, dimmed)
        np.add.at(out, rows * w + cols, radiance.astype(np.float32))
        power = disc.radiance @ LUMA * disc.solid_angles
        disc_t = float(np.sum(power * through) / np.sum(power)) if np.sum(power) > 0 else 1.0
        timings["sun_disk"] = time.perf_counter() - t2
    return CloudRender(
        pixels=out.reshape(h, w, 3),
        transmittance=trans.reshape(h, w).astype(np.float32),
        distance=dist.reshape(h, w).astype(np.float32),
        label=label.reshape(h, w),
        traced_pixels=traced,
        timings=timings,
        effects=effects,
        disc_transmittance=disc_t,
    )


#: Offset of the random streams of the disc's transmittance from the pixels' (which use the seed).
DISC_SEED = 0x5D15C
