"""The reconstruction's stages, in order, and their summary."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from skytool.clouds.types import CLEAR, LABEL_NAMES, MASKED
from skytool.clouds.volume import CloudVolume
from skytool.errors import ParameterError
from skytool.geometry.sun import SunPosition
from skytool.metrics import COARSE_SIGMA_DEG, horizontal_irradiance, relative_rmse, sigma_px_of, smooth_within
from skytool.photo.image import SkyImage
from skytool.reconstruct.layout import Layout, build_layout, make_volume
from skytool.reconstruct.quality import QUALITIES, SHAPE_DEFAULT, Quality
from skytool.reconstruct.solve import (
    CHECK_SMOOTH_PX,
    Renderer,
    chroma,
    clear_render,
    curve_at,
    describe_air,
    describe_cast,
    floor_curves,
    solve_densities,
)
from skytool.reconstruct.sun import clear_sun_ray, disc_core, disc_transmittance, fit_sun_colour, sun_visible
from skytool.reconstruct.target import WorkTarget, to_work_grid
from skytool.reconstruct.thicken import THICK_LOG_DENSITY, relabel_thick, thick_regions
from skytool.render.volume.render import sun_transmittance
from skytool.sky.colour import LUMA
from skytool.sky.hosek_wilkie2012 import SOLAR_RADIUS_RAD
from skytool.sky.skyfit import ClearSkyFit, FittedSky, fit_clear_sky


class Seeds:
    """Offsets of the path tracer's seed for each stage, so that no two renders of a reconstruction
    share a random stream: the response levels take seed + k, the refinements seed + REFINE + it, the
    sunlight's colour seed + SUN_COLOUR (and + 1 for its sky-lit render), the two final renders
    seed + FINAL and seed + FINAL + 1."""

    RESPONSE = 0
    REFINE = 100
    SUN_COLOUR = 300
    FINAL = 7919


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
    render: np.ndarray | None = None  # the final render on the work grid (the mean of the two)
    #: The primary rays' transmittance of the first final render (the preview's denoiser guide).
    render_transmittance: np.ndarray | None = None
    interrupted: bool = False
    #: Per-channel gains on the sunlight, of unit luminance: its colour as the clouds show it.
    sun_colour: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @property
    def sky(self) -> FittedSky:
        """The fitted clear sky, with the sunlight's colour that the clouds showed."""
        return FittedSky(self.fit, self.sun, self.sun_colour)


#: ``progress(done, total, status)``: renders done of all a reconstruction makes, and what the bar
#: shows beside it (the stage, and the error of the render just made, or the summary's final error).
ProgressFn = Callable[[int, int, str], None]
#: Renders after the solve: two for the sunlight's colour and the two final ones.
AFTER_SOLVE = 4


def total_renders(quality: Quality) -> int:
    """Every render a reconstruction at ``quality`` makes (the progress bar's total)."""
    return len(quality.levels) + quality.iterations + AFTER_SOLVE


@dataclass
class Setup:
    """What the optimisation works on: the sky fit, the work grid, the layout and the disc's core."""

    image: SkyImage
    quality: Quality
    sun: SunPosition
    fit: ClearSkyFit
    sky: FittedSky
    visible: bool
    work: WorkTarget
    layout: Layout
    spread: np.ndarray  # per volume cloud pixel, the fitted pixel whose density it takes
    measured: float | None  # the disc's transmittance, measured through cirrus
    core: tuple[np.ndarray, np.ndarray] | None  # the cirrus pixels around the disc and their densities
    timings: dict[str, float]

    @property
    def cloud(self) -> np.ndarray:
        return self.work.cloud

    @property
    def n_cloud(self) -> int:
        return int(np.count_nonzero(self.work.cloud))

    def volume_field(self, u_fitted: np.ndarray) -> np.ndarray:
        """The log-density of every volume pixel from those of the fitted pixels."""
        out = np.array(u_fitted[self.spread], dtype=np.float64)
        if self.core is not None:
            out[self.core[0]] = self.core[1]
        return out


def prepare(
    image: SkyImage,
    labels: np.ndarray,
    quality: Quality,
    seed: int,
    shape: str = SHAPE_DEFAULT,
    fit: ClearSkyFit | None = None,
) -> Setup:
    """The clear sky behind the clouds (``fit``, where it was fitted to these labels' clear pixels
    already), the work grid, the clixels' layout, and the disc's core."""
    if image.sun is None:
        raise ParameterError(
            "sun-elevation", f"{image.path}: no sun position in the metadata and none found in the image; give one"
        )
    sun = image.sun
    if labels.shape != image.shape:
        raise ParameterError("labels", f"labels are {labels.shape}, the image {image.shape}")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if fit is None:
        good = ~image.masked
        clear = good & (labels == CLEAR)
        # The clear sky's scale gives the clear pixels their own horizontal irradiance.
        fit = fit_clear_sky(image.pixels, clear, image.theta, image.phi, sun, valid=good & (labels != MASKED),
                            seed=seed, solid_angles=image.projection.solid_angles())  # fmt: skip
    timings["sky_fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sky = FittedSky(fit, sun)
    visible = sun_visible(image)
    work = to_work_grid(image, labels, quality.work_width, disc_visible=visible)
    layout = build_layout(work, quality, shape, sun)
    if visible:
        layout = clear_sun_ray(layout, sun)
    timings["lift"] = time.perf_counter() - t0
    spread = work.nearest_fitted()  # the volume's cloud pixels take the density of the nearest fitted one
    # A disc seen through cirrus: the masked core takes the density that its brightness measures.
    dni = sky.sun_irradiance()
    measured = disc_transmittance(image, float(dni @ LUMA)) if visible and dni is not None else None
    core = disc_core(work, layout, sun, measured)
    return Setup(image, quality, sun, fit, sky, visible, work, layout, spread, measured, core, timings)


class Optimiser:
    """The per-pixel density solve (see the package's docstring): responses at uniform densities,
    then refinements; it keeps the best field so far, and Ctrl-C stops it with that field."""

    def __init__(self, setup: Setup, renderer: Renderer, seed: int, progress: ProgressFn | None) -> None:
        self.setup, self.renderer, self.seed, self.progress = setup, renderer, seed, progress
        q = setup.quality
        self.levels = np.asarray(q.levels, dtype=np.float64)
        self.total = total_renders(q)
        self.done = 0
        self.history: list[dict[str, Any]] = []
        self._lum_map = np.zeros(setup.work.labels.shape)

    def smoothed_values(self, values: np.ndarray, sigma: float | None = None) -> np.ndarray:
        """Per-cloud-pixel ``values``, smoothed over the cloud neighbours (floored at 1e-9)."""
        cloud = self.setup.cloud
        self._lum_map[cloud] = values
        sigma = self.setup.quality.smooth_px if sigma is None else sigma
        return np.maximum(smooth_within(self._lum_map, cloud, sigma)[cloud], 1e-9)

    def smoothed(self, img: np.ndarray, sigma: float | None = None) -> np.ndarray:
        return self.smoothed_values((img @ LUMA)[self.setup.cloud], sigma)

    def _render(self, u: np.ndarray, seed: int) -> np.ndarray:
        s = self.setup
        return self.renderer.render(make_volume(s.layout, s.volume_field(u)), s.quality.spp, seed=seed)

    def _step(self, record: dict[str, Any], t_it: float) -> None:
        record["seconds"] = time.perf_counter() - t_it
        self.history.append(record)
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, self.total, f"{record['stage']}: rel. error {record['error']:.3f} (one render)")

    def responses(self) -> tuple[np.ndarray, np.ndarray]:
        """Every pixel's response (luminance and log blue/red) to the density of the whole field."""
        s = self.setup
        cloud, n = s.cloud, s.n_cloud
        curves = np.zeros((self.levels.size, n))
        curve_chroma = np.zeros((self.levels.size, n))
        for k, level in enumerate(self.levels):
            t_it = time.perf_counter()
            img = self._render(np.full(n, level), self.seed + Seeds.RESPONSE + k)
            curves[k] = self.smoothed(img)
            curve_chroma[k] = np.log(
                self.smoothed_values(img[..., 2][cloud]) / self.smoothed_values(img[..., 0][cloud])
            )
            err = relative_rmse(img, s.work.rgb, s.work.projection, mask=cloud)
            self._step({"stage": "response", "log_density": float(level), "error": err}, t_it)
        return floor_curves(curves), curve_chroma

    def run(self) -> tuple[np.ndarray, bool]:
        """The best log-densities of the fitted pixels, and whether Ctrl-C stopped the solve."""
        s = self.setup
        cloud, n = s.cloud, s.n_cloud
        best_u, best_err = np.zeros(n), math.inf
        try:
            curves, curve_chroma = self.responses()
            target = s.work.rgb[cloud] @ LUMA
            colour = (curve_chroma, chroma(s.work.rgb[cloud]), s.work.labels[cloud])
            u = solve_densities(self.levels, curves, target, np.ones(n), colour)
            t_check = self.smoothed(s.work.rgb, CHECK_SMOOTH_PX)
            log_ratio = np.zeros(n)
            for it in range(s.quality.iterations):
                t_it = time.perf_counter()
                img = self._render(u, self.seed + Seeds.REFINE + it)
                actual = self.smoothed(img)
                err = relative_rmse(img, s.work.rgb, s.work.projection, mask=cloud)
                log_err = float(np.mean(np.abs(np.log(self.smoothed(img, CHECK_SMOOTH_PX) / t_check))))
                if log_err < best_err:
                    best_u, best_err = u.copy(), log_err
                self._step({"stage": "refine", "iteration": it, "error": err, "log_error": log_err}, t_it)
                # The neighbours' densities now differ from the uniform fields of the response: each
                # pixel's curve is scaled by the mean (over the renders so far) log ratio of what it
                # showed at its chosen density to what the curves predicted, both smoothed alike, so
                # that the ratio is the neighbours' effect and not the target's own fine structure;
                # the mean averages the noise.
                predicted = self.smoothed_values(curve_at(self.levels, curves, u))
                log_ratio += np.log(np.clip(actual / predicted, 0.2, 5.0))
                u = solve_densities(self.levels, curves, target, np.exp(log_ratio / (it + 1)), colour)
            if not s.quality.iterations:
                best_u = u
        except KeyboardInterrupt:
            return best_u, True
        return best_u, False


def sunlight_colour(setup: Setup, renderer: Renderer, volumes: list[CloudVolume], seed: int) -> np.ndarray:
    """The sunlight's colour gains, from the clouds (the clear-sky fit's colour gains fit the sky)."""
    cloud, work, spp = setup.cloud, setup.work, setup.quality.spp
    full = renderer.render(volumes, spp, seed=seed + Seeds.SUN_COLOUR)[cloud]
    sky_lit = renderer.render(volumes, spp, seed=seed + Seeds.SUN_COLOUR + 1, sunlight=False)[cloud]
    solid = np.broadcast_to(work.projection.solid_angles(), cloud.shape)[cloud]
    return fit_sun_colour(full, sky_lit, work.rgb[cloud], solid)


def air_in_image(image: SkyImage) -> bool:
    """Whether the image holds the air in front of its clouds: every photograph does; a cloudy skytool
    render does where its effects say ``aerial_perspective`` (``render-envmap --no-aerial`` leaves it
    out, and the synthetic bench's scenes and training skies are rendered without it)."""
    meta = image.metadata
    effects = str(meta.get("effects", "")).split(",")
    if meta.get("kind") == "envmap" and "clouds" in effects:
        return "aerial_perspective" in effects
    return True


def reconstruct(
    image: SkyImage,
    labels: np.ndarray,
    quality: Quality,
    *,
    seed: int = 0,
    progress: ProgressFn | None = None,
    final_renders: bool = True,
    shape: str = SHAPE_DEFAULT,
    aerial: bool | None = None,
    retype: bool = True,
) -> Reconstruction:
    """Reconstruct the clouds of ``image`` (a loaded sky image with its sun) from ``labels`` (its size),
    rendering the air in front of the clouds where ``aerial`` (None: as :func:`air_in_image` says).
    With ``retype``, stratocumulus that the solve finds too dense for its layer is made cumulus and
    solved again (:mod:`skytool.reconstruct.thicken`)."""
    t_start = time.perf_counter()
    air, air_source = (air_in_image(image), "image") if aerial is None else (bool(aerial), "option")
    setup = prepare(image, labels, quality, seed, shape)
    n_cloud, layout = setup.n_cloud, setup.layout
    best_u, interrupted, history = np.zeros(n_cloud), False, []
    renderer: Renderer | None = None
    colour = (1.0, 1.0, 1.0)
    total = total_renders(quality)
    retyped: dict[str, Any] | None = None
    if layout.occupied_voxels and n_cloud:
        renderer = Renderer(setup.work, setup.sky, setup.sun, aerial=air)
        optimiser = Optimiser(setup, renderer, seed, progress)
        best_u, interrupted = optimiser.run()
        history = optimiser.history
        thick = thick_regions(setup.work, best_u) if retype and not interrupted else None
        if thick is not None and thick.any():
            t0 = time.perf_counter()
            new_labels = relabel_thick(image, labels, setup.work, thick)
            # Only cloud types changed: the clear pixels, the sky fit, the work grid's cloud pixels and
            # so the renderer (its clear render, sky table and traced pixels) are the first solve's.
            again = prepare(image, new_labels, quality, seed, shape, fit=setup.fit)
            second = Optimiser(again, renderer, seed, progress)
            total += second.total - AFTER_SOLVE
            second.done, second.total = len(history), total
            u, stopped = second.run()
            history = history + [{**h, "solve": "retyped"} for h in second.history]
            retyped = {
                "work_pixels": int(np.count_nonzero(thick)),
                "image_pixels": int(np.count_nonzero(new_labels != labels)),
                "threshold_log_density": THICK_LOG_DENSITY,
                "seconds": round(time.perf_counter() - t0, 3),
                "kept": not stopped,
            }
            if stopped:  # Ctrl-C in the second solve keeps the first one's finished volume
                interrupted = True
            else:
                setup, best_u, layout = again, u, again.layout
    volumes = make_volume(layout, setup.volume_field(best_u) if n_cloud else np.zeros(setup.spread.size))
    done = len(history)

    def tell(count: int, status: str) -> None:
        nonlocal done
        done += count
        if progress is not None:
            progress(done, total, status)

    if renderer is not None and not interrupted and renderer.dni is not None and n_cloud:
        try:
            tell(0, "sunlight colour")
            gain = sunlight_colour(setup, renderer, volumes, seed)
            colour = (float(gain[0]), float(gain[1]), float(gain[2]))
            renderer.dni = FittedSky(setup.fit, setup.sun, colour).sun_irradiance()
        except KeyboardInterrupt:  # after the solve: the volume is kept, with a white sun
            interrupted = True
    tell(2, "final renders")
    setup.timings["optimise"] = time.perf_counter() - t_start - sum(setup.timings.values())
    summary = _summary(setup, history, interrupted, colour)
    summary["aerial_perspective"] = {"on": air, "source": air_source}
    if renderer is not None:
        summary["sky_fit"]["colour_behind_clouds"] = describe_cast(setup.work, renderer.fitted, renderer.cast)
        summary["sky_fit"]["air_in_front_of_clouds"] = describe_air(setup.work, renderer.air_gain)
    summary["retyped_as_cumulus"] = retyped if retype else "off (--no-retype)"
    # What the volume implies for the direct sunlight: its transmittance over the solar disc.
    summary["sun"]["volume_transmittance"] = sun_transmittance(volumes, setup.sun, SOLAR_RADIUS_RAD, seed=seed)
    result = Reconstruction(volumes, setup.work, setup.fit, setup.sun, layout, best_u, history, summary,
                            interrupted=interrupted, sun_colour=colour)  # fmt: skip
    if renderer is not None and final_renders and not interrupted:
        t0 = time.perf_counter()
        try:
            a, trans = renderer.render_with_transmittance(volumes, quality.final_spp, seed=seed + Seeds.FINAL)
            b = renderer.render(volumes, quality.final_spp, seed=seed + Seeds.FINAL + 1)
        except KeyboardInterrupt:  # the volume is done: it is kept, without its final error
            result.interrupted = summary["interrupted"] = True
            summary["error"] = {"note": "interrupted during the final renders; not measured"}
        else:
            setup.timings["final_render"] = time.perf_counter() - t0
            result.render = 0.5 * (a + b)
            summary["error"] = _final_error(setup, a, b, result.render)
            result.render_transmittance = trans
            e = summary["error"]
            tell(2, f"final: rel. error {e['rel_rmse_cloud']:.3f}, {e['rel_rmse_cloud_coarse']:.3f} at "
                    f"{e['coarse_sigma_deg']:g} deg")  # fmt: skip
    elif renderer is None:
        tell(total - done, "no clouds")
        clear = clear_render(setup.work, setup.sky, setup.sun)
        summary["error"] = {"rel_rmse_cloud": 0.0, "irradiance_rel": float(_irradiance_error(clear, setup.work))}
    summary["seconds"] = time.perf_counter() - t_start
    return result


def _summary(
    setup: Setup, history: list[dict[str, Any]], interrupted: bool, colour: tuple[float, float, float]
) -> dict[str, Any]:
    image, work, layout, sun, cloud = setup.image, setup.work, setup.layout, setup.sun, setup.cloud
    n_cloud = setup.n_cloud
    return {
        "image": image.path,
        "image_size": [image.shape[1], image.shape[0]],
        "projection": image.projection.describe()["projection"],
        "sun": {
            **sun.describe(),
            "source": image.sun_source,
            "visible": setup.visible,
            "disc_transmittance": setup.measured,
            "disc_core": "cirrus of the measured transmittance" if setup.core is not None else None,
        },
        "sky_fit": {**setup.fit.describe(), "sun_colour": list(colour)},
        "quality": setup.quality.name,
        "work_grid": {"projection": "latlong", "width": work.projection.width, "cloud_pixels": n_cloud},
        "cloud_pixels_by_type": {
            LABEL_NAMES[lab]: int(np.count_nonzero(work.labels[cloud] == lab)) for lab in layout.labels if n_cloud
        },
        "layers_m": {k: list(v) for k, v in layout.layers_m.items()},
        "shape_prior": layout.shape,
        "dropped_pixels": layout.dropped_pixels,
        "filled_pixels": int(setup.spread.size - n_cloud),
        "parts": [part.describe() for part in layout.parts],
        "occupied_voxels": layout.occupied_voxels,
        "iterations": len(history),
        "interrupted": interrupted,
        "history": history,
        "timings": setup.timings,
    }


def _final_error(setup: Setup, a: np.ndarray, b: np.ndarray, mean: np.ndarray) -> dict[str, Any]:
    """The re-rendering error of two independent final renders ``a`` and ``b`` (noise-free estimate)."""
    work, cloud, proj = setup.work, setup.cloud, setup.work.projection
    coarse_px = sigma_px_of(COARSE_SIGMA_DEG, proj.width)
    return {
        "rel_rmse_cloud": relative_rmse(a, work.rgb, proj, mask=cloud, pred_b=b),
        "rel_rmse_cloud_one_render": relative_rmse(a, work.rgb, proj, mask=cloud),
        "rel_rmse_cloud_coarse": relative_rmse(a, work.rgb, proj, mask=cloud, pred_b=b, sigma_px=coarse_px),
        "coarse_sigma_deg": COARSE_SIGMA_DEG,
        "final_spp": setup.quality.final_spp,
        "irradiance_rel": float(_irradiance_error(mean, work)),
        "definition": "relative RMSE (skytool.metrics, solid-angle weighted) over the cloud pixels of "
        "the work grid, noise-free estimate from two independent renders (coarse: of both smoothed by a "
        "Gaussian of coarse_sigma_deg within those pixels); irradiance: horizontal, over "
        "the valid work pixels (sun glare and saturated pixels excluded), luminance",
    }


def _irradiance_error(render: np.ndarray, work: WorkTarget) -> float:
    e_r = horizontal_irradiance(render, work.projection, work.valid) @ LUMA
    e_t = horizontal_irradiance(work.rgb, work.projection, work.valid) @ LUMA
    return float(e_r / e_t - 1.0) if e_t > 0 else float("nan")


def notes(result: Reconstruction, image: str, labels_path: str, output: str) -> list[str]:
    """What a user should know of a reconstruction beside its summary, one line each."""
    out = []
    summary, layout = result.summary, result.layout
    if summary["sun"].get("source") == "detected":
        s = result.sun
        seen = "disc visible" if summary["sun"]["visible"] else "behind cloud"
        out.append(
            f"sun detected in {image}: elevation {s.elevation_deg:.2f} deg, azimuth {s.azimuth_deg:.2f} deg ({seen})"
        )
    if result.fit.fallback:
        out.append(f"sky fit: {result.fit.note}")
    if layout.occupied_voxels == 0:
        out.append(f"{image}: no cloud pixels in {labels_path}; wrote an empty volume to {output}")
    if layout.dropped_pixels:
        reach = QUALITIES[summary["quality"]].max_extent_m / 1000 if summary["quality"] in QUALITIES else None
        where = f"the volume's {reach:g} km reach" if reach else "the volume's reach"
        out.append(f"{layout.dropped_pixels} cloud pixels near the horizon lie beyond {where} and were left out")
    return out
