"""``skytool render-envmap``: environment maps from the analytic or neural sky models, with clouds."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Any

import click

from skytool.archive.render import frame_keyer, make_sky_source, render_distributed
from skytool.cli.options import (
    FINITE,
    SEED,
    Finite,
    check_suffix,
    comma_list,
    refuse_overwrite,
    resolve_suns,
    sun_options,
)
from skytool.clouds.volume import load_volumes
from skytool.errors import ParameterError
from skytool.geometry import Fisheye, LatLong
from skytool.io.limits import MAX_WIDTH, check_limit, check_render_size
from skytool.io.preview import check_exposure
from skytool.render.frames import RenderRequest, existing_frame, render_frames, table_path, write_irradiance_table
from skytool.render.scene import merge_scene
from skytool.sky import model_kind

COMPRESSIONS = ("zip", "zips", "piz", "rle", "none", "dwaa", "dwab", "b44")
CHANNELS = ("label", "transmittance", "distance")
#: Samples per pixel when --spp is not given: one direction per pixel for a clear sky, 16 paths with clouds.
DEFAULT_SPP, DEFAULT_CLOUD_SPP = 1, 16


def _exposure(text: str | None) -> float | str | None:
    if text is None or text == "auto":
        return None
    if text == "series":
        return "series"
    try:
        value = float(text)
    except ValueError:
        raise ParameterError("exposure", f"expected EV (a number), auto or series, got {text!r}") from None
    return check_exposure(value)


@click.command("render-envmap")
@click.option(
    "--model",
    default="hosek",
    show_default=True,
    help="Sky model: hosek, preetham, or a neural model file (model.onnx or model.npz).",
)
@click.option("--turbidity", type=FINITE, default=3.0, show_default=True, help="Atmospheric turbidity.")
@click.option("--albedo", type=FINITE, default=0.3, show_default=True, help="Ground albedo [0, 1].")
@sun_options
@click.option("--width", type=int, default=1024, show_default=True, help="Width [px]; lat-long height is width/2.")
@click.option("--projection", type=click.Choice(["latlong", "fisheye"]), default="latlong", show_default=True)
@click.option(
    "--fisheye-mapping", type=click.Choice(["equidistant", "equisolid"]), default="equidistant", show_default=True
)
@click.option("--fisheye-rotation", type=FINITE, default=0.0, help="Image angle of north, clockwise from up [deg].")
@click.option(
    "--rotation",
    type=FINITE,
    default=0.0,
    help="Lat-long maps: the azimuth at the left edge [deg clockwise from north]; 0 puts north there.",
)
@click.option(
    "--fisheye-flip/--no-fisheye-flip",
    default=False,
    help="East on the right (map view) instead of the left (sky view).",
)
@click.option("--sun-disk/--no-sun-disk", default=True, show_default=True, help="Draw the solar disc.")
@click.option(
    "--units",
    type=click.Choice(["radiometric", "photometric"]),
    default="radiometric",
    show_default=True,
    help="Pixels in W m-2 sr-1 (tristimulus radiance), or in cd m-2 (683 x; Y is luminance).",
)
@click.option("--sky-scale", type=FINITE, default=1.0, show_default=True, help="Multiply the sky dome's radiance.")
@click.option(
    "--sun-scale", type=FINITE, default=1.0, show_default=True, help="Multiply the sun (disc, and its light)."
)
@click.option(
    "--sun-size",
    type=FINITE,
    default=None,
    help="Draw the solar disc this wide [deg, angular diameter; the sun is 0.51] with the same irradiance.",
)
@click.option(
    "--table",
    "table",
    default=None,
    help="CSV of the frames' time, sun and irradiance (GHI, DNI, DHI, lx). Default for a --time series: "
    "the output pattern without its # run, plus _irradiance.csv.",
)
@click.option("--ground", type=click.Choice(["black", "lambert"]), default="black", show_default=True)
@click.option(
    "--spp",
    type=click.IntRange(min=1),
    default=None,
    help="Samples per pixel: directions of the clear sky, paths through the clouds. Default 1; 16 with clouds.",
)
@click.option("--samples", type=click.IntRange(min=1), default=None, hidden=True)
@click.option("-o", "--output", required=True, help="Output .exr (a # run numbers the frames of a time range).")
@click.option("--preview", help="Also write a tone-mapped sRGB .png (a # run numbers frames).")
@click.option(
    "--exposure",
    default=None,
    help="Preview exposure: EV, auto (each frame its own, the default) or series (one for all frames).",
)
@click.option("--half", is_flag=True, help="Store half floats (error if a value exceeds 65504).")
@click.option("--clamp-half", is_flag=True, help="With --half, clamp values to +-65504 instead of failing.")
@click.option("--compression", type=click.Choice(COMPRESSIONS), default="zip", show_default=True)
@click.option(
    "--allow-extrapolation", is_flag=True, help="Evaluate a neural model outside its trained ranges (with a warning)."
)
@click.option(
    "--allow-large",
    is_flag=True,
    help="Lift the limits on --width (16384), --spp (4096) and frames (10,000); memory is still checked.",
)
@click.option("--allow-outside-paths", is_flag=True, help="Let a scene file name files outside its own folder.")
@click.option("--scene", type=click.Path(dir_okay=False), help="A scene file (TOML); options given here override it.")
@click.option("--clouds", multiple=True, type=click.Path(dir_okay=False), help="A clouds.npz volume (repeatable).")
@click.option(
    "--max-bounces", type=click.IntRange(min=1), default=1024, show_default=True, help="Scattering events per path."
)
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the cloud path tracer.")
@click.option(
    "--target-error",
    type=Finite(min=0, min_open=True),
    default=None,
    help="Clouds: render in passes, samples where the noise is, until the estimated relative error of the "
    "image is at most this (e.g. 0.05), or --max-spp / --max-time is reached (said, and recorded).",
)
@click.option(
    "--max-spp",
    type=click.IntRange(min=2),
    default=1024,
    show_default=True,
    help="With --target-error: the most samples per pixel.",
)
@click.option(
    "--max-time", type=Finite(min=0, min_open=True), default=None, help="With --target-error: stop after [s]."
)
@click.option(
    "--denoise/--no-denoise",
    default=False,
    show_default=True,
    help="Clouds: denoise the traced pixels with Intel Open Image Denoise; the unbiased image is kept as the "
    "EXR channels unbiased.R/G/B, and the irradiance change recorded.",
)
@click.option("--sun-light/--no-sun-light", default=True, show_default=True, help="Light the clouds with the sun.")
@click.option("--curved/--flat-earth", "curved", default=True, show_default=True, help="Clouds over a curved Earth.")
@click.option(
    "--aerial/--no-aerial",
    default=True,
    show_default=True,
    help="Clouds: the air in front of them dims their light and adds its own haze (far clouds fade into the sky).",
)
@click.option(
    "--forward-peak",
    type=click.Choice(["delta", "exact"]),
    default="delta",
    show_default=True,
    help="Water clouds' diffraction peak: as unscattered light (delta scaling), or traced as it is.",
)
@click.option("--channels", default="", help="Extra EXR channels: label,transmittance,distance.")
@click.option(
    "--progress/--no-progress",
    default=True,
    show_default=True,
    help="A progress bar with an ETA on stderr while clouds are traced (once a frame has taken 2 s).",
)
@click.option(
    "--resume",
    is_flag=True,
    help="Keep the frames whose EXR (and preview) exist and were rendered with the same settings; render the rest.",
)
@click.option("--workers", type=click.IntRange(min=1), help="Render the frames on this many local Dask workers.")
@click.option("--scheduler", help="Render the frames on the Dask cluster at this address (tcp://host:8786).")
@click.option("--chunk", type=click.IntRange(min=1), help="With --workers/--scheduler: frames per task (default 1).")
@click.option("-v", "--verbose", is_flag=True, help="Print the time spent per stage on stderr.")
@click.pass_context
def render_envmap(ctx: click.Context, **params: Any) -> None:
    """Render an environment map (clear, or with cloud volumes) to a self-describing float32 EXR.

    \b
    Examples:
      skytool render-envmap --sun-elevation 30 --sun-azimuth 120 -o sky.exr --preview sky.png
      skytool render-envmap --time 2024-06-21T04:00+02:00/2024-06-21T20:00+02:00/PT1H \\
          --lat 30.04 --lon 31.24 -o day/sky_##.exr --preview day/sky_##.png --exposure series
      skytool render-envmap --clouds cumulus.npz --sun-elevation 30 --spp 64 -o cloudy.exr
      skytool render-envmap --scene scene.toml -o cloudy.exr
    """
    p = _merged(ctx, params)
    suns = resolve_suns(p["sun_elevation"], p["sun_azimuth"], p["time_"], p["lat"], p["lon"], p["allow_large"])
    request = _request(p, from_time=p["time_"] is not None)
    spec = {
        k: p[k] for k in ("model", "turbidity", "albedo", "allow_extrapolation", "sky_scale", "sun_scale", "sun_size")
    }
    model_kind(p["model"])  # a misspelt model is refused before any work
    sky_for = make_sky_source(spec)
    request.frame_key = frame_keyer(p)
    keyed = request.frame_key
    done = (lambda frame: existing_frame(frame, keyed(frame))) if p["resume"] else None

    def written(frame: Any, result: Any) -> None:
        click.echo(frame.output)
        for line in result.warnings if result is not None else ():
            click.echo(f"Warning: {frame.output}: {line}", err=True)
        if p["verbose"] and result is not None:
            stages = ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in result.timings.items())
            sun = frame.sun
            click.echo(f"{frame.output}: sun {sun.elevation_deg:.2f}/{sun.azimuth_deg:.2f} deg; {stages}", err=True)

    night: list[Any] = []

    def skipped(sun: Any, output: str) -> None:
        night.append(sun)
        click.echo(f"skip {output}: sun below the horizon ({sun.elevation_deg:.2f} deg) at {sun.time}", err=True)

    table = p["table"]
    if table is None and p["time_"] is not None and len(suns) > 1:
        table = table_path(p["output"])
    if table is not None:
        check_suffix(table, ".csv", "table")
        refuse_overwrite({"table": table}, {"clouds": list(p["clouds"]), "model": p["model"]})
    if p["workers"] is not None or p["scheduler"] is not None:
        frames = render_distributed(request, suns, spec, workers=p["workers"], scheduler=p["scheduler"],
                                    chunk=p["chunk"], done=done, on_frame=written, on_skip=skipped,
                                    progress=p["progress"])  # fmt: skip
    else:
        frames = render_frames(request, suns, sky_for, on_frame=written, on_skip=skipped, done=done)
    if table is not None:
        write_irradiance_table(table, frames, night)
        click.echo(table)


class TraceProgress:
    """A tqdm bar per frame over its traced pixels, on stderr; it appears only once the trace has taken
    two seconds, so that short renders stay quiet."""

    def __init__(self) -> None:
        self.bar: Any = None
        self.name = ""

    def __call__(self, name: str, done: int, total: int) -> None:
        from tqdm import tqdm

        if self.bar is None or name != self.name:
            self.close()
            self.name = name
            self.bar = tqdm(total=total, desc=f"trace {Path(name).name}", unit="px", unit_scale=True,
                            delay=2.0, file=sys.stderr, leave=False)  # fmt: skip
        self.bar.update(done - self.bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _merged(ctx: click.Context, params: dict[str, Any]) -> dict[str, Any]:
    """The options, with a scene file's values under those not given on the command line."""
    if params["samples"] is not None:
        if params["spp"] is not None:
            raise click.UsageError("--samples is the old name of --spp: give --spp only")
        warnings.warn("--samples is now --spp (samples per pixel, clear sky and clouds alike)", stacklevel=1)
        params["spp"] = params["samples"]
    if not params["scene"]:
        return params
    source = click.core.ParameterSource.COMMANDLINE
    given = {k for k in params if ctx.get_parameter_source(k) == source}
    if "samples" in given:
        given.add("spp")
    merged = merge_scene(params, given, params["scene"], allow_outside=params["allow_outside_paths"])
    # The command line's budget overrides the scene's, of either kind: a fixed --spp or --target-error.
    if "target_error" in given and "spp" not in given:
        merged["spp"] = None
    if "spp" in given and "target_error" not in given:
        merged["target_error"] = None
        for bound in ("max_spp", "max_time"):  # the scene's bounds of its target go with it
            if bound not in given:
                merged[bound] = params[bound]
    return merged


def _request(p: dict[str, Any], from_time: bool) -> Any:
    """The render request that the (merged) options describe; outputs checked before any work."""
    if p["clamp_half"] and not p["half"]:
        raise click.UsageError("--clamp-half is used with --half")
    check_suffix(p["output"], ".exr", "output")
    check_suffix(p["preview"], ".png", "preview")
    inputs = {"clouds": list(p["clouds"]), "scene": p["scene"], "model": p["model"]}
    refuse_overwrite({"output": p["output"], "preview": p["preview"]}, inputs)
    channels = p["channels"]
    extra = comma_list(channels, "channels") if isinstance(channels, str) else tuple(channels)
    for c in extra:
        if c not in CHANNELS:
            raise ParameterError("channels", f"must be among {', '.join(CHANNELS)}, got {c!r}")
    width = p["width"]
    check_limit("width", width, MAX_WIDTH, "a width of", p["allow_large"])
    if p["rotation"] and p["projection"] != "latlong":
        raise click.UsageError("--rotation turns a lat-long map; a fisheye takes --fisheye-rotation")
    projection = (
        LatLong(width, rotation_deg=p["rotation"])
        if p["projection"] == "latlong"
        else Fisheye(
            width,
            width,
            mapping=p["fisheye_mapping"],
            rotation_deg=p["fisheye_rotation"],
            flip_east_west=p["fisheye_flip"],
        )
    )
    volumes, names, settings = _clouds(p)
    traced = any(not v.is_empty() for v in volumes)
    spp = p["spp"] if p["spp"] is not None else (DEFAULT_CLOUD_SPP if traced else DEFAULT_SPP)
    check_render_size(projection.width, projection.height, spp, p["allow_large"])
    if settings is not None:
        settings.spp = spp
    return RenderRequest(
        projection=projection,
        output=p["output"],
        preview=p["preview"],
        exposure=_exposure(p["exposure"]),
        spp=spp,
        sun_disk=p["sun_disk"],
        ground=p["ground"],
        volumes=volumes,
        volume_names=names,
        clouds=settings,
        channels=extra,
        half=p["half"],
        clamp_half=p["clamp_half"],
        compression=p["compression"],
        from_time=from_time,
        progress=TraceProgress() if p["progress"] and volumes else None,
        units=p["units"],
    )


def _clouds(p: dict[str, Any]) -> tuple[list[Any], list[str], Any]:
    """The cloud volumes of ``--clouds`` (each file's parts), their names, and the tracer's settings."""
    if not p["clouds"]:
        given = [n for n, v in (("--denoise", p["denoise"]), ("--target-error", p["target_error"]),
                                ("--no-aerial", not p["aerial"])) if v]  # fmt: skip
        if given:
            raise click.UsageError(f"{given[0]} works on clouds: give --clouds (or a scene with clouds)")
        return [], [], None
    # Here, not above: the cloud tracer (numba, 1.7 s to load) loads only when there are clouds.
    from skytool.render.volume.render import CloudSettings

    resolved = [str(Path(f).resolve()) for f in p["clouds"]]
    twice = [f for k, f in enumerate(p["clouds"]) if resolved.index(resolved[k]) != k]
    if twice:
        raise ParameterError("clouds", f"{twice[0]} is given more than once")
    per_file = [load_volumes(f) for f in p["clouds"]]
    volumes = [v for parts in per_file for v in parts]
    names = [
        f if len(parts) == 1 else f"{f} (part {k})"
        for f, parts in zip(p["clouds"], per_file, strict=True)
        for k in range(len(parts))
    ]
    for f, parts in zip(p["clouds"], per_file, strict=True):
        if all(v.is_empty() for v in parts):
            click.echo(f"{Path(f)}: the cloud volume is empty; nothing to trace", err=True)
    if p["target_error"] is None and (p["max_time"] is not None or p["max_spp"] != 1024):
        raise click.UsageError("--max-spp and --max-time bound --target-error; give --target-error too")
    if p["target_error"] is not None and p["spp"] is not None:
        raise click.UsageError("--spp is a fixed budget and --target-error an adaptive one: give one of them")
    settings = CloudSettings(
        denoise=p["denoise"],
        target_error=p["target_error"],
        max_spp=p["max_spp"],
        max_time=p["max_time"],
        spp=DEFAULT_CLOUD_SPP,
        max_bounces=p["max_bounces"],
        seed=p["seed"],
        sun_light=p["sun_light"],
        curved=p["curved"],
        aerial=p["aerial"],
        forward_peak=p["forward_peak"],
        allow_large=p["allow_large"],
    )
    return volumes, names, settings
