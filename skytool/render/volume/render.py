"""Rendering clouds into an envmap: what is traced, what is evaluated analytically, and the composite.

The clear sky (the analytic or neural model, the solar disc, the ground) is rendered as without
clouds. Then only the pixels whose rays can meet a cloud volume's bounding box (a cone test over the
pixel's footprint) are path-traced, with the sky model tabulated as the light of escaping paths and the
sun as a directional light of the irradiance that reaches each scattering point's height. Each traced
pixel becomes ``L_scattered + T * L_clear``: the scattered light plus the clear sky behind the clouds,
seen through their transmittance. Pixels below the horizon keep the clear-sky ground.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from skytool.clouds.types import LABEL_NAMES, MASKED
from skytool.clouds.volume import CloudVolume
from skytool.errors import ParameterError
from skytool.geometry.frames import direction_from_angles
from skytool.geometry.projection import Projection
from skytool.geometry.sun import SunPosition
from skytool.io.limits import MAX_SPP
from skytool.render.envmap import disc_pixels
from skytool.render.volume.aerial import aerial_terms
from skytool.render.volume.columns import SUN_ON
from skytool.render.volume.integrator import Light, Rays, Traced, ray_transmittances, render_pixels
from skytool.render.volume.packing import ground_row, pack, sun_vector
from skytool.sky.colour import LUMA
from skytool.sky.sun_disc import DiscSamples

#: A pixel is labelled with a cloud type when the clouds hide at least this fraction of the sky behind.
LABEL_OPACITY = 0.05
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
    allow_large: bool = False  # more than MAX_SPP samples per pixel
    #: Render in passes until the estimated relative error of the image is at most this (None: ``spp``).
    target_error: float | None = None
    max_spp: int = 1024  # with target_error: the most samples per pixel any tile gets
    max_time: float | None = None  # with target_error: stop after this many seconds [s] (None: no limit)
    denoise: bool = False  # denoise the traced pixels with Intel Open Image Denoise (the unbiased image kept)
    #: The air between the camera and the clouds: its extinction and air light (:mod:`.aerial`).
    aerial: bool = True

    def __post_init__(self) -> None:
        if self.spp < 1:
            raise ParameterError("spp", f"must be at least 1, got {self.spp}")
        if self.max_bounces < 1:
            raise ParameterError("max_bounces", f"must be at least 1, got {self.max_bounces}")
        if not 0 <= self.seed <= 2**62:
            raise ParameterError("seed", f"must be a whole number from 0 to 2**62, got {self.seed}")
        if self.target_error is not None and not (math.isfinite(self.target_error) and self.target_error > 0):
            raise ParameterError("target_error", f"must be a relative error > 0, such as 0.05, got {self.target_error}")
        if self.max_spp < 2:
            raise ParameterError("max_spp", f"must be at least 2 (two independent streams), got {self.max_spp}")
        if self.max_spp > MAX_SPP and not self.allow_large:
            raise ParameterError("max_spp", f"{self.max_spp} is above {MAX_SPP}; give --allow-large for more")
        if self.spp > MAX_SPP and not self.allow_large:
            raise ParameterError("spp", f"{self.spp} samples per pixel is above {MAX_SPP}; give --allow-large for more")
        if self.forward_peak not in ("delta", "exact"):
            raise ParameterError("forward_peak", f"must be delta or exact, got {self.forward_peak!r}")
        if not math.isfinite(self.camera_height) or self.camera_height < 0:
            raise ParameterError("camera_height", f"must be finite and >= 0, got {self.camera_height}")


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
    #: (H, W) bool: the pixels that were path-traced (the others are the clear render's).
    traced_mask: np.ndarray | None = None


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
    progress: Callable[[int, int], None] | None = None,
    splat_disc: bool = True,
    air: np.ndarray | None = None,
) -> CloudRender:
    """Composite the clouds over the clear render ``clear`` (H, W, 3).

    ``only`` (H, W) bool restricts the tracing to those pixels (the others keep ``clear``).
    ``air`` (H, W, 3), with ``settings.aerial``, is the clear sky whose share the air in front of a
    cloud holds (:mod:`.aerial`), where it is not ``clear`` (the reconstruction's is the capture's).
    ``progress(done, total)`` is called as the traced pixels are done, in chunks (the image is the same).

    ``disc`` (:class:`skytool.sky.sun_disc.DiscSamples`, or None) is the solar disc, not in ``clear``:
    each of its samples is dimmed by the transmittance along its own direction and splatted into its
    pixel. A pixel's own transmittance is the mean over the whole pixel, and a pixel is many times the
    disc: at 128 px across, a cirrus pixel passing 0.67 held a disc behind 0.45."""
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
    traced_mask = np.zeros(h * w, dtype=bool)
    if live:
        packed = pack(live, settings.curved, names, settings.forward_peak)
        wanted = above & rays_meet_boxes(centre, du, dv, camera, packed.boxes)
        if only is not None:
            wanted &= np.asarray(only, dtype=bool).reshape(-1)
        # In a shuffled order: numba splits the pixels among threads by count, in order, and cloudy
        # pixels cluster in image order, so one thread got most of the work. Each pixel's random
        # stream comes from its own index, so the image is the same in any order and thread count.
        todo = np.nonzero(wanted)[0]
        todo = todo[np.random.default_rng(0x5EED).permutation(todo.size)]
        sun_row = sun_vector(sun, dni_ground, turbidity, settings.sun_light)
        bounce = settings.ground_bounce and ground_albedo > 0
        ground = ground_row(ground_albedo, bounce, settings.curved, settings.solid_ground)
        timings["pack"] = time.perf_counter() - t0
        traced = int(todo.size)
        traced_mask[todo] = True
        if traced:
            t1 = time.perf_counter()
            n_labels = max(LABEL_NAMES) + 1
            traced_out = Traced.zeros(traced, n_labels)
            light = Light(np.ascontiguousarray(sky_table, dtype=np.float64), sun_row, ground)
            rays = Rays(camera, np.ascontiguousarray(centre[todo]), np.ascontiguousarray(du[todo]),
                        np.ascontiguousarray(dv[todo]), todo.astype(np.int64))  # fmt: skip
            _trace(packed.medium, light, rays, settings, traced_out, progress)
            radiance, tr, di, lab = traced_out
            timings["trace"] = time.perf_counter() - t1
            if settings.aerial:
                t_air, held = aerial_terms(centre[todo], di, sun_row, settings.camera_height)
                behind = out[todo]
                lit = behind if air is None else np.asarray(air, dtype=np.float32).reshape(-1, 3)[todo]
                out[todo] = t_air * radiance + (1.0 - tr)[:, None] * held * lit + tr[:, None] * behind
            else:
                out[todo] = radiance + tr[:, None] * out[todo]
            trans[todo] = tr
            dist[todo] = di
            opacity = 1.0 - tr
            label[todo] = np.where(opacity >= LABEL_OPACITY, np.argmax(lab, axis=1), 0).astype(np.uint8)
        effects = ["clouds", "single_scattering" if settings.max_bounces == 1 else "multiple_scattering"]
        if sun_row[SUN_ON]:
            effects.append("cloud_sun_light")
        if bounce:
            effects.append("cloud_ground_bounce")
        if settings.aerial:
            effects.append("aerial_perspective")
    disc_t = None
    if disc is not None:
        t2 = time.perf_counter()
        disc_t = _dimmed_disc(out, projection, disc, packed.medium if live else None, camera, settings, splat_disc)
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
        traced_mask=traced_mask.reshape(h, w),
    )


#: Chunks of a traced image at most when progress is reported, and pixels per chunk at least.
PROGRESS_CHUNKS, PROGRESS_CHUNK_PIXELS = 100, 1024


def _trace(medium: Any, light: Light, rays: Rays, settings: CloudSettings, out: Traced, progress: Any) -> None:
    """All the pixels of ``rays`` in one kernel call, or (with ``progress``) in chunks, reporting after
    each. Each pixel's stream is its own, so chunks give the same image as one call."""
    n = rays.ids.shape[0]
    args = (settings.spp, settings.max_bounces, settings.seed)
    if progress is None or n < 2 * PROGRESS_CHUNK_PIXELS:
        render_pixels(medium, light, rays, *args, out)
        if progress is not None:
            progress(n, n)
        return
    chunks = min(PROGRESS_CHUNKS, n // PROGRESS_CHUNK_PIXELS)
    edges = np.linspace(0, n, chunks + 1).astype(np.int64)
    for a, b in itertools.pairwise(edges):
        part = Rays(rays.camera, rays.centre[a:b], rays.du[a:b], rays.dv[a:b], rays.ids[a:b])
        render_pixels(medium, light, part, *args, Traced(*(v[a:b] for v in out)))
        progress(int(b), n)


#: Offset of the random streams of the disc's transmittance from the pixels' (which use the seed).
DISC_SEED = 0x5D15C


def disc_directions(sun: SunPosition, radius_rad: float, rings: int = 3) -> np.ndarray:
    """Directions (N, 3) over the solar disc of angular ``radius_rad`` round ``sun``: its centre and
    ``rings`` rings of 6, 12, 18... at equal steps of radius (about equal areas each)."""
    axis = np.asarray(sun.direction, dtype=np.float64)
    helper = np.array([0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    out = [axis]
    for r in range(1, rings + 1):
        a = radius_rad * r / (rings + 0.5)
        for k in range(6 * r):
            phi = 2.0 * math.pi * k / (6 * r)
            out.append(math.cos(a) * axis + math.sin(a) * (math.cos(phi) * u + math.sin(phi) * v))
    dirs = np.array(out)
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def sun_transmittance(
    volumes: list[CloudVolume],
    sun: SunPosition,
    radius_rad: float,
    *,
    curved: bool = True,
    camera_height: float = 1.0,
    estimates: int = 256,
    seed: int = 0,
) -> float:
    """The mean transmittance of ``volumes`` over the solar disc seen from the camera: the share of the
    direct sunlight that reaches the ground (1 with no cloud; 0 for a sun below the horizon). Ratio
    tracking where the majorant is the medium is delta tracking (each estimate 0 or 1): 37 directions x
    256 estimates give it to about +-0.005."""
    if sun.elevation_deg <= 0:
        return 0.0
    live = [v for v in volumes if not v.is_empty()]
    if not live:
        return 1.0
    packed = pack(live, curved)
    dirs = np.ascontiguousarray(disc_directions(sun, radius_rad))
    out = np.empty(dirs.shape[0])
    ray_transmittances(packed.medium, np.array([0.0, 0.0, camera_height]), dirs, estimates, seed + DISC_SEED, out)
    return float(out.mean())


def _dimmed_disc(
    out: np.ndarray,
    projection: Projection,
    disc: Any,
    medium: Any,
    camera: np.ndarray,
    settings: CloudSettings,
    splat: bool = True,
) -> float:
    """Splat the solar disc into ``out`` (H*W, 3), each sample dimmed by the clouds along its own ray
    (none where ``medium`` is None); return the share of the disc's luminous power that passes. With
    ``splat`` False the disc is not drawn (``--no-sun-disk``): only its transmittance is measured."""
    through = np.ones(disc.directions.shape[0])
    if medium is not None:
        ray_transmittances(medium, camera, np.ascontiguousarray(disc.directions, dtype=np.float64),
                           max(4, settings.spp), settings.seed + DISC_SEED, through)  # fmt: skip
    if splat:
        dimmed = DiscSamples(disc.directions, disc.solid_angles, disc.radiance * through[:, None])
        rows, cols, radiance = disc_pixels(projection, dimmed)
        np.add.at(out, rows * projection.width + cols, radiance.astype(np.float32))
    power = disc.radiance @ LUMA * disc.solid_angles
    return float(np.sum(power * through) / np.sum(power)) if np.sum(power) > 0 else 1.0
