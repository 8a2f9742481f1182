"""The reconstruction's stages, in order, and their summary."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from skytool.clouds.types import CLEAR, LABEL_NAMES, MASKED
from skytool.clouds.volume import CloudVolume
from skytool.errors import ParameterError
from skytool.geometry.sun import SunPosition
from skytool.metrics import COARSE_SIGMA_DEG, horizontal_irradiance, relative_rmse, sigma_px_of, smooth_within
from skytool.photo.image import SkyImage
from skytool.reconstruct.layout import Layout, build_layout, make_volume
from skytool.reconstruct.quality import Quality
from skytool.reconstruct.solve import (
    CHECK_SMOOTH_PX,
    Renderer,
    chroma,
    clear_render,
    curve_at,
    floor_curves,
    solve_densities,
)
from skytool.reconstruct.sun import clear_sun_ray, disc_core, disc_transmittance, fit_sun_colour, sun_visible
from skytool.reconstruct.target import WorkTarget, to_work_grid
from skytool.sky.colour import LUMA
from skytool.sky.skyfit import ClearSkyFit, FittedSky, fit_clear_sky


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
                predicted = smoothed_values(curve_at(levels, curves, u))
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
            "irradiance_rel": float(_irradiance_error(clear_render(work, sky, sun), work)),
        }
    summary["seconds"] = time.perf_counter() - t_start
    return result


def _irradiance_error(render: np.ndarray, work: WorkTarget) -> float:
    e_r = horizontal_irradiance(render, work.projection, work.valid) @ LUMA
    e_t = horizontal_irradiance(work.rgb, work.projection, work.valid) @ LUMA
    return float(e_r / e_t - 1.0) if e_t > 0 else float("nan")
