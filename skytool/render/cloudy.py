"""Environment maps with clouds: the clear-sky render, then the clouds traced over it where needed.

Only what the scene calls for is built: without cloud volumes (or with empty ones) nothing is traced
and the result is the clear-sky render, bit for bit; only pixels whose rays can meet a volume are
traced; the sun lights the clouds only when it is above the horizon, switched on and of known
radiance; ``max_bounces = 1`` is single scattering.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from skytool.clouds.types import LABEL_NAMES, MASKED
from skytool.clouds.volume import CloudVolume
from skytool.geometry import LatLong
from skytool.geometry.projection import Projection
from skytool.geometry.sun import SunPosition
from skytool.metrics import horizontal_irradiance
from skytool.render import irradiance
from skytool.render.envmap import EnvmapResult, disc_for, render_sky, sun_radius
from skytool.render.volume.render import SKY_TABLE_WIDTH, pixel_rays, render_clouds
from skytool.sky import Sky
from skytool.sky.sun_disc import disc_samples

CHANNELS = ("label", "transmittance", "distance")


def sky_table(sky: Sky, sun: SunPosition, width: int) -> np.ndarray:
    """The sky's radiance over the upper hemisphere as a lat-long table (width/4, width, 3), no disc:
    the light that paths escaping the clouds pick up (the sun is a light of its own)."""
    table = render_sky(sky, LatLong(width), sun, sun_disk=False, ground="black").pixels
    return np.ascontiguousarray(table[: table.shape[0] // 2], dtype=np.float64)


def render_cloudy(
    sky: Sky,
    projection: Projection,
    sun: SunPosition,
    volumes: list[CloudVolume],
    settings: Any,
    *,
    names: list[str] | None = None,
    samples: int = 1,
    sun_disk: bool = True,
    ground: str = "black",
    channels: tuple[str, ...] = (),
    progress: Any = None,
) -> EnvmapResult:
    """Render ``sky`` with ``volumes`` (a :class:`skytool.render.volume.render.CloudSettings` in ``settings``).

    The solar disc is dimmed by the clouds along its own directions, not by the mean transmittance of
    the pixels that hold it (:func:`skytool.render.volume.render.render_clouds`)."""
    live = [v for v in volumes if not v.is_empty()]
    solar_scale = getattr(sky, "solar_scale", None)
    disc = None
    if live and solar_scale is not None and sun.elevation_deg > 0.0:
        # Traced through the clouds, drawn only with the disc on: its transmittance dims the DNI.
        radius = sun_radius(sky)
        disc = disc_for(projection, sun, sky.turbidity, solar_scale, radius) if sun_disk else None
        if disc is None:
            disc = disc_samples(sun.direction, sky.turbidity, solar_scale, n_rings=16, radius_rad=radius)
    result = render_sky(sky, projection, sun, samples=samples, sun_disk=sun_disk and disc is None, ground=ground)
    result.metadata["clouds"] = [
        {"file": n, "empty": v.is_empty(), "height_range_m": list(v.height_range)}
        for n, v in zip(names or [""] * len(volumes), volumes, strict=True)
    ]
    h, w = projection.height, projection.width
    if not live:  # nothing to trace: the clear render, untouched
        if channels:
            result.extra.update(_clear_channels(projection, channels))
        return result

    t0 = time.perf_counter()
    table = sky_table(sky, sun, SKY_TABLE_WIDTH)
    dni = None
    if solar_scale is not None and sun.elevation_deg > 0.0:
        dni = disc_samples(sun.direction, sky.turbidity, solar_scale, n_rings=16).irradiance
    result.timings["sky_table"] = time.perf_counter() - t0
    live_names = [
        n for n, v in zip(names or [str(i) for i in range(len(volumes))], volumes, strict=True) if not v.is_empty()
    ]
    albedo = sky.albedo if ground == "lambert" else 0.0
    adaptive = None
    denoised: dict[str, Any] = {}
    if settings.target_error is None and not settings.denoise:
        clouds = render_clouds(
            result.pixels, projection, live, table, sun, dni, sky.turbidity, albedo, settings, live_names,
            disc=disc, progress=progress, splat_disc=sun_disk,
        )  # fmt: skip
    else:
        clouds, adaptive, denoised = _passes(result.pixels, projection, live, table, sun, dni, sky.turbidity,
                                             albedo, settings, live_names, disc, sun_disk, progress)  # fmt: skip
    _shadow(result, clouds, projection, sky, sun, disc, sun_disk, ground)
    result.pixels = clouds.pixels.astype(np.float32)
    result.timings.update({f"clouds_{k}": v for k, v in clouds.timings.items()})
    effects = result.metadata["effects"].split(",")
    if disc is not None:
        if sun_disk:
            effects.insert(1, "sun_disk")
        result.metadata.update(
            sun_disk=bool(sun_disk),
            sun_dni_rgb=[float(v) for v in disc.irradiance],
            sun_disk_transmittance=clouds.disc_transmittance,
        )
    effects += clouds.effects
    if denoised:
        unbiased = denoised.pop("unbiased")
        result.metadata.update(denoised)
        for c, name in enumerate("RGB"):
            result.extra[f"unbiased.{name}"] = np.ascontiguousarray(unbiased[..., c], dtype=np.float32)
        effects.append("denoised")
    if adaptive is not None:
        result.metadata.update(adaptive.describe(settings.target_error, settings.max_spp))
        result.warnings = [] if adaptive.target_met else [
            f"the target error {settings.target_error:g} was not reached: estimated {adaptive.estimated_error:.3g} "
            f"({adaptive.stop_reason})"
        ]  # fmt: skip
    result.metadata.update(
        effects=",".join(effects),
        cloud_spp="adaptive" if adaptive is not None else settings.spp,
        cloud_max_bounces=settings.max_bounces,
        cloud_seed=settings.seed,
        cloud_curved_earth=settings.curved,
        cloud_aerial_perspective=settings.aerial,
        cloud_forward_peak=settings.forward_peak,
        cloud_traced_pixels=clouds.traced_pixels,
        cloud_labels={str(k): v for k, v in {**LABEL_NAMES, MASKED: "masked"}.items()},
    )
    for name in channels:
        if name == "label":
            result.extra["label"] = clouds.label.astype(np.float32)
        elif name == "transmittance":
            result.extra["transmittance"] = clouds.transmittance
        else:
            result.extra["distance"] = clouds.distance
    assert result.pixels.shape == (h, w, 3)
    return result


def _passes(
    clear: np.ndarray, projection: Projection, live: list[CloudVolume], table: np.ndarray, sun: SunPosition,
    dni: Any, turbidity: float, albedo: float, settings: Any, names: list[str], disc: Any, sun_disk: bool,
    progress: Any,
) -> tuple[Any, Any, dict[str, Any]]:  # fmt: skip
    """The clouds without the disc, in one pass (``spp``) or to ``settings.target_error``
    (:mod:`skytool.render.volume.adaptive`), denoised if asked (:mod:`skytool.render.volume.denoise`),
    then the disc dimmed along its rays over the result; labels and channels of the first pass. With
    the denoiser, the unbiased image (disc included) is returned as ``extra`` channels ``unbiased.R/G/B``."""
    from dataclasses import replace

    h, w = projection.height, projection.width
    adaptive = None
    if settings.target_error is None:
        first = render_clouds(clear, projection, live, table, sun, dni, turbidity, albedo, settings, names,
                              progress=progress)  # fmt: skip
        pixels = first.pixels
    else:
        from skytool.render.volume.adaptive import render_to_target

        def trace(only: Any, st: Any) -> Any:
            return render_clouds(clear, projection, live, table, sun, dni, turbidity, albedo, st, names, only=only)

        adaptive = render_to_target(trace, clear, projection, settings, settings.target_error, settings.max_spp,
                                    settings.max_time)  # fmt: skip
        first, pixels = adaptive.first, adaptive.pixels.reshape(h, w, 3)
    timings = dict(first.timings)
    info: dict[str, Any] = {}

    def with_disc(image: np.ndarray) -> Any:
        return render_clouds(image, projection, live, table, sun, dni, turbidity, albedo, settings, names,
                             only=np.zeros((h, w), dtype=bool), disc=disc, splat_disc=sun_disk)  # fmt: skip

    if settings.denoise:
        from skytool.render.volume.denoise import denoise_clouds

        t0 = time.perf_counter()
        traced = first.traced_mask if first.traced_mask is not None else np.ones((h, w), dtype=bool)
        clean, info = denoise_clouds(pixels, first.transmittance, traced, projection, clear)
        timings["denoise"] = time.perf_counter() - t0
        info["unbiased"] = with_disc(pixels).pixels
        pixels = clean
    if adaptive is not None:
        timings["adaptive"] = adaptive.seconds
    final = with_disc(pixels)
    clouds = replace(first, pixels=final.pixels, disc_transmittance=final.disc_transmittance, timings=timings)
    return clouds, adaptive, info


def _shadow(
    result: EnvmapResult,
    clouds: Any,
    projection: Projection,
    sky: Sky,
    sun: SunPosition,
    disc: Any,
    sun_disk: bool,
    ground: str,
) -> None:
    """The irradiance of the sky as rendered, clouds included, into the metadata, and the Lambertian
    ground lit by it: the clouds' change of the diffuse light is the image's (the clear render's model
    integral plus the traced difference), and the direct light passes the clouds' transmittance."""
    clear_h = horizontal_irradiance(result.pixels, projection)
    cloudy_h = horizontal_irradiance(clouds.pixels, projection)
    trans = 1.0 if clouds.disc_transmittance is None else float(clouds.disc_transmittance)
    drawn = disc.horizontal_irradiance() * trans if (disc is not None and sun_disk) else np.zeros(3)
    e_sky = np.asarray(result.metadata["sky_horizontal_irradiance_rgb"], dtype=np.float64)
    diffuse = np.maximum(e_sky + (cloudy_h - drawn - clear_h), 0.0)
    dni = disc.irradiance if disc is not None else None
    if dni is None and result.metadata.get("sun_dni_rgb") is not None:
        dni = np.asarray(result.metadata["sun_dni_rgb"], dtype=np.float64)
    result.metadata.update(irradiance.record(sky, sun.elevation_deg, dni, diffuse, trans))
    result.metadata["sky_horizontal_irradiance_rgb"] = [float(v) for v in diffuse]
    result.metadata["clear_sky_horizontal_irradiance_rgb"] = [float(v) for v in e_sky]
    if ground == "lambert":
        direct_h = disc.horizontal_irradiance() * trans if disc is not None else np.zeros(3)
        ground_rgb = sky.albedo / np.pi * (diffuse + direct_h)
        below = irradiance.below_horizon(projection)
        clouds.pixels[below] = ground_rgb.astype(clouds.pixels.dtype)
        result.metadata["ground_radiance_rgb"] = [float(v) for v in ground_rgb]


def _clear_channels(projection: Projection, channels: tuple[str, ...]) -> dict[str, np.ndarray]:
    _, _, _, above = pixel_rays(projection)
    above = above.reshape(projection.height, projection.width)
    out = {}
    for name in channels:
        if name == "label":
            out["label"] = np.where(above, 0.0, float(MASKED)).astype(np.float32)
        elif name == "transmittance":
            out["transmittance"] = np.ones(above.shape, dtype=np.float32)
        else:
            out["distance"] = np.zeros(above.shape, dtype=np.float32)
    return out
