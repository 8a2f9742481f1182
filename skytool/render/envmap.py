"""Render a clear-sky environment map: sky dome, solar disc and ground, in any projection."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from skytool.errors import ParameterError
from skytool.geometry.frames import angles_from_direction, cos_angle_to, direction_from_angles
from skytool.geometry.projection import Projection
from skytool.geometry.sun import SunPosition
from skytool.io.checks import check_envmap
from skytool.io.exr import write_exr
from skytool.io.metadata import provenance
from skytool.io.preview import auto_exposure, tonemap, write_png
from skytool.render import irradiance
from skytool.sky import Sky, SkyModel
from skytool.sky.sun_disc import DiscSamples, disc_samples, rings_for_pixel

GROUNDS = ("black", "lambert")


@dataclass
class EnvmapResult:
    """The rendered image (H, W, 3) float32 and what went into it."""

    pixels: np.ndarray
    metadata: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)
    #: Extra single-channel outputs (H, W), written after R, G, B under their names.
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    #: What the command should warn of (a target error not reached), one line each.
    warnings: list[str] = field(default_factory=list)


def strata(samples: int) -> list[tuple[float, float]]:
    """Centres of ``samples`` strata of the unit pixel: an nx x ny grid with nx * ny = samples."""
    if samples < 1:
        raise ParameterError("samples", f"must be at least 1, got {samples}")
    ny = max(d for d in range(1, int(np.sqrt(samples)) + 1) if samples % d == 0)
    nx = samples // ny
    return [((i + 0.5) / nx, (j + 0.5) / ny) for j in range(ny) for i in range(nx)]


def horizontal_sky_irradiance(sky: Sky, sun_dir: np.ndarray, n_theta: int = 90, n_phi: int = 180) -> np.ndarray:
    """E = integral of L cos(theta) d(omega) over the upper hemisphere, per channel (midpoint rule)."""
    edges = np.linspace(0.0, np.pi / 2.0, n_theta + 1)
    theta = 0.5 * (edges[:-1] + edges[1:])[:, None]
    phi = ((np.arange(n_phi) + 0.5) / n_phi * 2.0 * np.pi)[None, :]
    weight = (np.cos(edges[:-1]) - np.cos(edges[1:]))[:, None] * np.cos(theta) * (2.0 * np.pi / n_phi)
    rad = model_radiance(sky, theta, phi, sun_dir)
    return np.tensordot(np.broadcast_to(weight, rad.shape[:2]), rad, axes=([0, 1], [0, 1]))


def model_radiance(
    sky: Sky, theta: np.ndarray, phi: np.ndarray, sun_dir: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """The sky's radiance (..., 3) at zenith angles and azimuths (broadcast) for the sun direction.

    Analytic models need only cos(theta) and cos(gamma), and keep theta-only arrays at their size; a
    model of whole directions (a neural sky) gets the unit vectors, and writes straight into ``out``
    (a C-contiguous float32 array of the result's shape) when it is given.
    """
    directional = getattr(sky, "radiance_directions", None)
    if directional is not None:
        dirs = direction_from_angles(theta, phi, dtype=np.float32)
        flat = dirs.reshape(-1, 3)
        if out is not None and out.dtype == np.float32 and out.flags.c_contiguous and out.size == flat.size:
            directional(flat, sun_dir, out=out.reshape(-1, 3))
            return out
        return np.asarray(directional(flat, sun_dir)).reshape(*dirs.shape[:-1], 3)
    analytic = cast(SkyModel, sky)
    return analytic.radiance(np.cos(theta), cos_angle_to(theta, phi, sun_dir))


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=max(1, min(8, os.cpu_count() or 1)), thread_name_prefix="skytool")
    return _POOL


_POOL: ThreadPoolExecutor | None = None
#: Pixels per block of work: small enough for the CPU caches, large enough to amortise numpy's overhead.
BLOCK_PIXELS = 1 << 15


def _in_blocks(n: int, per_block: int, job: Callable[[slice], None]) -> None:
    """Run ``job`` on consecutive slices of ``range(n)``, on the thread pool when there are several.

    numpy releases the GIL inside its loops, so the blocks run in parallel; each block writes its own
    part of the output, so the result does not depend on the number of threads.
    """
    slices = [slice(a, min(a + per_block, n)) for a in range(0, n, per_block)]
    if len(slices) <= 1:
        for sl in slices:
            job(sl)
        return
    for future in [_pool().submit(job, sl) for sl in slices]:
        future.result()


def _threaded(sky: Sky) -> bool:
    """Whether to split the work over skytool's thread pool (a neural sky threads inside onnxruntime)."""
    return getattr(sky, "radiance_directions", None) is None


def _sky_and_ground(
    sky: Sky,
    projection: Projection,
    sun_dir: np.ndarray,
    ground_rgb: np.ndarray,
    dx: float,
    dy: float,
    dtype: type = np.float64,
) -> np.ndarray:
    """Radiance (H, W, 3) at offset (dx, dy) of every pixel: the model above the horizon, ground below."""
    theta, phi, valid = projection.angles(dx, dy)
    h, w = projection.height, projection.width
    out: np.ndarray = np.empty((h, w, 3), dtype=dtype)
    above = theta <= np.pi / 2.0
    if valid is None and theta.shape == (h, 1):
        # Row-separable mapping (lat-long): evaluate the model on the sky rows only, with theta-only
        # terms worked on per row.
        rows = np.nonzero(above[:, 0])[0]
        below = np.nonzero(~above[:, 0])[0]
        if below.size and below[-1] - below[0] + 1 == below.size:
            out[below[0] : below[-1] + 1] = ground_rgb  # a slice: 10x faster than a boolean mask
        else:
            out[below] = ground_rgb

        contiguous = rows.size > 0 and rows[-1] - rows[0] + 1 == rows.size

        def row_block(sl: slice) -> None:
            if contiguous:
                target = out[rows[0] + sl.start : rows[0] + min(sl.stop, rows.size)]
                result = model_radiance(sky, theta[rows[sl]], phi, sun_dir, out=target)
                if result is not target:
                    target[...] = result
            else:
                out[rows[sl]] = model_radiance(sky, theta[rows[sl]], phi, sun_dir)

        per_block = max(1, BLOCK_PIXELS // w) if _threaded(sky) else rows.size
        _in_blocks(rows.size, per_block, row_block)
        return out
    theta, phi = np.broadcast_arrays(theta, phi)
    sky_px = above if valid is None else (above & valid)
    out[:] = ground_rgb
    t_sky, p_sky = theta[sky_px], phi[sky_px]
    values = np.empty((t_sky.size, 3))

    def pixel_block(sl: slice) -> None:
        values[sl] = model_radiance(sky, t_sky[sl], p_sky[sl], sun_dir)

    _in_blocks(t_sky.size, BLOCK_PIXELS if _threaded(sky) else max(1, t_sky.size), pixel_block)
    out[sky_px] = values
    if valid is not None:
        out[~valid] = 0.0
    return out


def disc_pixels(projection: Projection, disc: DiscSamples) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (rows, columns) that the disc's samples fall in, and the radiance each pixel gains.

    Each pixel gains the sum of its samples' L d(omega) divided by its own solid angle, so the image's
    sum of L d(omega) keeps the disc's irradiance exactly, whatever the resolution.
    """
    theta, phi = angles_from_direction(disc.directions)
    x, y, inside = projection.pixel_of(theta, phi)
    h, w = projection.height, projection.width
    iy = np.clip(np.floor(y[inside]).astype(np.int64), 0, h - 1)
    ix = np.clip(np.floor(x[inside]).astype(np.int64), 0, w - 1)
    power = disc.radiance[inside] * disc.solid_angles[inside, None]
    flat, where = np.unique(iy * w + ix, return_inverse=True)
    acc = np.zeros((flat.size, 3))
    np.add.at(acc, where.reshape(-1), power)
    rows, cols = flat // w, flat % w
    solid = np.broadcast_to(projection.solid_angles(), (h, w))[rows, cols]
    hit = solid > 0
    return rows[hit], cols[hit], acc[hit] / solid[hit, None]


def splat_disc(image: np.ndarray, projection: Projection, disc: DiscSamples) -> np.ndarray:
    """Add the disc to ``image`` (H, W, 3) in place; return the irradiance it added per channel."""
    rows, cols, radiance = disc_pixels(projection, disc)
    image[rows, cols] += radiance.astype(image.dtype)
    solid = np.broadcast_to(projection.solid_angles(), image.shape[:2])[rows, cols]
    return radiance.T @ solid


def _supersampled(sky: Sky, projection: Projection, sun_dir: Any, ground_rgb: np.ndarray, samples: int) -> np.ndarray:
    """The sky and ground at each pixel's centre (``samples`` 1), or the solid-angle weighted mean of
    ``samples`` stratified directions within each pixel."""
    offsets = strata(samples)
    if len(offsets) == 1:
        return _sky_and_ground(sky, projection, sun_dir, ground_rgb, *offsets[0], dtype=np.float32)
    image = np.zeros((projection.height, projection.width, 3))
    total = np.zeros((projection.height, projection.width, 1))
    for dx, dy in offsets:
        w = np.broadcast_to(projection.solid_angle_density(dx, dy), total.shape[:2])[..., None]
        image += w * _sky_and_ground(sky, projection, sun_dir, ground_rgb, dx, dy)
        total += w
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, image / total, 0.0)


def render_sky(
    sky: Sky,
    projection: Projection,
    sun: SunPosition,
    *,
    samples: int = 1,
    sun_disk: bool = True,
    ground: str = "black",
) -> EnvmapResult:
    """Render ``sky`` into ``projection``.

    Parameters
    ----------
    samples
        1: every pixel is the model at its centre direction. N > 1: the solid-angle weighted mean of N
        stratified directions within the pixel.
    sun_disk
        Add the solar disc (Hosek-Wilkie solar radiance with limb darkening), splatted so that the sum
        of L d(omega) over the image equals the direct normal irradiance of the visible disc.
    ground
        ``black``, or ``lambert``: a Lambertian ground of the sky's albedo lit by sky and sun.
    """
    if ground not in GROUNDS:
        raise ParameterError("ground", f"must be one of {', '.join(GROUNDS)}, got {ground!r}")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    sun_dir = sun.direction
    solar_scale = getattr(sky, "solar_scale", None)
    if solar_scale is None:
        sun_disk = False  # a sky fitted to captures has no known solar radiance
    disc = None
    if solar_scale is not None:  # drawn, or only measured for the recorded DNI and the ground
        disc = (
            disc_for(projection, sun, sky.turbidity, solar_scale, sun_radius(sky))
            if sun_disk
            else _measure_disc(sun, sky)
        )
    ground_rgb = np.zeros(3)
    e_sky = horizontal_sky_irradiance(sky, sun_dir)
    if ground == "lambert":
        e_sun = disc.horizontal_irradiance() if disc is not None else 0.0
        ground_rgb = sky.albedo / np.pi * (e_sky + e_sun)
    timings["setup"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    image = _supersampled(sky, projection, sun_dir, ground_rgb, samples)
    timings["sky"] = time.perf_counter() - t0

    disc_kept = np.zeros(3)
    if sun_disk and disc is not None:
        t0 = time.perf_counter()
        disc_kept = splat_disc(image, projection, disc)
        timings["sun_disk"] = time.perf_counter() - t0

    meta: dict[str, Any] = {
        "kind": "envmap",
        "units": sky.units,
        "model": sky.name,
        "model_params": sky.params(),
        "samples": samples,
        "sun_disk": bool(sun_disk),
        "ground": ground,
        "effects": ",".join(["sky"] + (["sun_disk"] if sun_disk else []) + ([f"ground_{ground}"])),
    }
    meta.update(sun.describe())
    meta.update(projection.describe())
    if disc is not None:
        meta["sun_dni_rgb"] = [float(v) for v in disc.irradiance]
        meta["sun_disk_irradiance_in_image_rgb"] = [float(v) for v in disc_kept]
    meta["sky_horizontal_irradiance_rgb"] = [float(v) for v in e_sky]
    if ground == "lambert":
        meta["ground_radiance_rgb"] = [float(v) for v in ground_rgb]
    meta.update(irradiance.record(sky, sun.elevation_deg, disc.irradiance if disc is not None else None, e_sky))
    return EnvmapResult(image.astype(np.float32, copy=False), meta, timings)


def _measure_disc(sun: SunPosition, sky: Sky) -> DiscSamples:
    """The disc finely enough for its irradiance (not for drawing it)."""
    return disc_samples(sun.direction, sky.turbidity, cast(float, sky.solar_scale), n_rings=16,
                        radius_rad=sun_radius(sky))  # fmt: skip


def sun_radius(sky: Sky) -> float | None:
    """The angular radius [rad] of the sky's drawn solar disc (``--sun-size``); None for the true sun."""
    return getattr(sky, "sun_radius_rad", None)


def disc_for(
    projection: Projection, sun: SunPosition, turbidity: float, solar_scale: float, radius_rad: float | None = None
) -> DiscSamples:
    """The solar disc sampled finely enough for the pixels of ``projection`` around the sun."""
    rings = rings_for_pixel(_pixel_solid_angle_at(projection, sun), radius_rad=radius_rad)
    return disc_samples(sun.direction, turbidity, solar_scale, n_rings=rings, radius_rad=radius_rad)


def _pixel_solid_angle_at(projection: Projection, sun: SunPosition) -> float:
    theta = np.radians(90.0 - max(sun.elevation_deg, 0.0))
    x, y, inside = projection.pixel_of(np.array([theta]), np.array([np.radians(sun.azimuth_deg)]))
    sa = np.broadcast_to(projection.solid_angles(), (projection.height, projection.width))
    if not inside[0]:
        return float(sa.max())
    iy = min(int(y[0]), projection.height - 1)
    ix = min(int(x[0]), projection.width - 1)
    return float(sa[iy, ix]) or float(sa.max())


def write_envmap(
    result: EnvmapResult,
    output: str,
    *,
    half: bool = False,
    clamp_half: bool = False,
    compression: str = "zip",
    preview: str | None = None,
    exposure: float | None = None,
) -> dict[str, Any]:
    """Write ``result`` as a self-describing EXR (and optionally a PNG preview); return its header."""
    check_envmap(result.pixels, result.metadata, f"render-envmap {output}")
    header = provenance("envmap", **{k: v for k, v in result.metadata.items() if k != "kind"})
    header["pixel_type"] = "half" if half else "float32"
    if preview is not None:
        exposure = auto_exposure(result.pixels) if exposure is None else float(exposure)
        header["preview_exposure_ev"] = exposure
    pixels, channels = result.pixels, None
    if result.extra:
        pixels = np.concatenate([result.pixels, *(v[..., None] for v in result.extra.values())], axis=2)
        channels = ["R", "G", "B", *result.extra]
        header["extra_channels"] = list(result.extra)
    # The preview is tone mapped first: a preview that cannot be made leaves no EXR behind.
    shown = tonemap(result.pixels, float(exposure)) if preview is not None and exposure is not None else None
    write_exr(output, pixels, header, channels=channels, half=half, clamp_half=clamp_half, compression=compression)
    if preview is not None and shown is not None:
        write_png(preview, shown)
    return header
