"""``skytool render-envmap``: environment maps from the analytic or neural sky models, with clouds."""

from __future__ import annotations

from pathlib import Path

import click

from skytool.cli.options import frame_path, resolve_suns, sun_options

COMPRESSIONS = ("zip", "zips", "piz", "rle", "none", "dwaa", "dwab", "b44")


@click.command("render-envmap")
@click.option(
    "--model",
    default="hosek",
    show_default=True,
    help="Sky model: hosek, preetham, or a neural model file (model.onnx or model.npz).",
)
@click.option("--turbidity", type=float, default=3.0, show_default=True, help="Atmospheric turbidity.")
@click.option("--albedo", type=float, default=0.3, show_default=True, help="Ground albedo [0, 1].")
@sun_options
@click.option("--width", type=int, default=1024, show_default=True, help="Width [px]; lat-long height is width/2.")
@click.option("--projection", type=click.Choice(["latlong", "fisheye"]), default="latlong", show_default=True)
@click.option(
    "--fisheye-mapping", type=click.Choice(["equidistant", "equisolid"]), default="equidistant", show_default=True
)
@click.option("--fisheye-rotation", type=float, default=0.0, help="Image angle of north, clockwise from up [deg].")
@click.option("--fisheye-flip", is_flag=True, help="East on the right (map view) instead of the left (sky view).")
@click.option("--sun-disk/--no-sun-disk", default=True, show_default=True, help="Draw the solar disc.")
@click.option("--ground", type=click.Choice(["black", "lambert"]), default="black", show_default=True)
@click.option("--samples", type=click.IntRange(min=1), default=1, show_default=True, help="Directions per pixel.")
@click.option("-o", "--output", required=True, help="Output .exr (a # run numbers the frames of a time range).")
@click.option("--preview", help="Also write a tone-mapped sRGB .png (a # run numbers frames).")
@click.option("--exposure", type=float, default=None, help="Preview exposure [EV]; automatic by default.")
@click.option("--half", is_flag=True, help="Store half floats (error if a value exceeds 65504).")
@click.option("--clamp-half", is_flag=True, help="With --half, clamp values to +-65504 instead of failing.")
@click.option("--compression", type=click.Choice(COMPRESSIONS), default="zip", show_default=True)
@click.option(
    "--allow-extrapolation", is_flag=True, help="Evaluate a neural model outside its trained ranges (with a warning)."
)
@click.option("--scene", type=click.Path(dir_okay=False), help="A scene file (TOML); options given here override it.")
@click.option("--clouds", multiple=True, type=click.Path(dir_okay=False), help="A clouds.npz volume (repeatable).")
@click.option("--spp", type=click.IntRange(min=1), default=16, show_default=True, help="Cloud samples per pixel.")
@click.option(
    "--max-bounces", type=click.IntRange(min=1), default=1024, show_default=True, help="Scattering events per path."
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the cloud path tracer.")
@click.option("--sun-light/--no-sun-light", default=True, show_default=True, help="Light the clouds with the sun.")
@click.option("--curved/--flat-earth", "curved", default=True, show_default=True, help="Clouds over a curved Earth.")
@click.option(
    "--forward-peak",
    type=click.Choice(["delta", "exact"]),
    default="delta",
    show_default=True,
    help="Water clouds' diffraction peak: as unscattered light (delta scaling), or traced as it is.",
)
@click.option("--channels", default="", help="Extra EXR channels: label,transmittance,distance.")
@click.option("-v", "--verbose", is_flag=True, help="Print the time spent per stage on stderr.")
@click.pass_context
def render_envmap(
    ctx: click.Context,
    model: str,
    turbidity: float,
    albedo: float,
    sun_elevation: float | None,
    sun_azimuth: float | None,
    time_: str | None,
    lat: float | None,
    lon: float | None,
    width: int,
    projection: str,
    fisheye_mapping: str,
    fisheye_rotation: float,
    fisheye_flip: bool,
    sun_disk: bool,
    ground: str,
    samples: int,
    output: str,
    preview: str | None,
    exposure: float | None,
    half: bool,
    clamp_half: bool,
    compression: str,
    allow_extrapolation: bool,
    scene: str | None,
    clouds: tuple[str, ...],
    spp: int,
    max_bounces: int,
    seed: int,
    sun_light: bool,
    curved: bool,
    forward_peak: str,
    channels: str,
    verbose: bool,
) -> None:
    """Render an environment map (clear, or with cloud volumes) to a self-describing float32 EXR.

    \b
    Examples:
      skytool render-envmap --sun-elevation 30 --sun-azimuth 120 -o sky.exr --preview sky.png
      skytool render-envmap --time 2024-06-21T04:00+02:00/2024-06-21T20:00+02:00/PT1H \\
          --lat 30.04 --lon 31.24 -o day/sky_##.exr
      skytool render-envmap --clouds cumulus.npz --sun-elevation 30 --spp 64 -o cloudy.exr
      skytool render-envmap --scene scene.toml -o cloudy.exr
    """
    from skytool.errors import ParameterError, SkytoolError
    from skytool.geometry import Fisheye, LatLong
    from skytool.render.envmap import render_sky, write_envmap
    from skytool.sky import Sky, make_sky

    if scene:
        from skytool.render.scene import load_scene

        given = {k for k in ctx.params if ctx.get_parameter_source(k) == click.core.ParameterSource.COMMANDLINE}
        values = load_scene(scene)
        # a sun given on the command line replaces the scene's, whichever way either gives it
        if given & {"time_", "lat", "lon"}:
            for key in ("sun_elevation", "sun_azimuth"):
                values.pop(key, None)
        if given & {"sun_elevation", "sun_azimuth"}:
            for key in ("time_", "lat", "lon"):
                values.pop(key, None)
        for key, value in values.items():
            if key not in given:
                ctx.params[key] = value
        p = ctx.params
        model, turbidity, albedo = p["model"], p["turbidity"], p["albedo"]
        sun_elevation, sun_azimuth, time_, lat, lon = (
            p[k] for k in ("sun_elevation", "sun_azimuth", "time_", "lat", "lon")
        )
        width, projection, fisheye_mapping = p["width"], p["projection"], p["fisheye_mapping"]
        fisheye_rotation, fisheye_flip, sun_disk, ground = (
            p[k] for k in ("fisheye_rotation", "fisheye_flip", "sun_disk", "ground")
        )
        samples, clouds, spp, max_bounces, seed = (p[k] for k in ("samples", "clouds", "spp", "max_bounces", "seed"))
        sun_light, curved, channels, forward_peak = p["sun_light"], p["curved"], p["channels"], p["forward_peak"]
        _check_choice("forward_peak", forward_peak, ("delta", "exact"))
        _check_choice("projection", projection, ("latlong", "fisheye"))
        _check_choice("fisheye_mapping", fisheye_mapping, ("equidistant", "equisolid"))
        _check_choice("ground", ground, ("black", "lambert"))
    if clamp_half and not half:
        raise click.UsageError("--clamp-half is used with --half")
    extra = tuple(c.strip() for c in channels.split(",") if c.strip())
    for c in extra:
        _check_choice("channels", c, ("label", "transmittance", "distance"))
    volumes: list = []
    names: list[str] = []
    if clouds:
        from skytool.clouds.volume import load_volumes
        from skytool.render.volume.render import CloudSettings

        per_file = [load_volumes(f) for f in clouds]
        volumes = [v for parts in per_file for v in parts]
        names = [f if len(parts) == 1 else f"{f} (part {k})" for f, parts in zip(clouds, per_file, strict=True)
                 for k in range(len(parts))]  # fmt: skip
        cloud_settings = CloudSettings(
            spp=spp, max_bounces=max_bounces, seed=seed, sun_light=sun_light, curved=curved, forward_peak=forward_peak
        )
        for f, parts in zip(clouds, per_file, strict=True):
            if all(v.is_empty() for v in parts):
                click.echo(f"{f}: the cloud volume is empty; nothing to trace", err=True)
    proj = (
        LatLong(width)
        if projection == "latlong"
        else Fisheye(width, width, mapping=fisheye_mapping, rotation_deg=fisheye_rotation, flip_east_west=fisheye_flip)
    )
    suns = resolve_suns(sun_elevation, sun_azimuth, time_, lat, lon)
    neural = None
    if model.lower().endswith((".onnx", ".npz")):
        from skytool.neural.runtime import NeuralSource

        neural = NeuralSource(model)
    several = len(suns) > 1
    written = 0
    for index, sun in enumerate(suns):
        out = frame_path(output, index, len(suns), "output")
        prev = frame_path(preview, index, len(suns), "preview") if preview else None
        if sun.elevation_deg < 0.0 and time_ is not None:
            if several:
                click.echo(f"skip {out}: sun below the horizon ({sun.elevation_deg:.2f} deg) at {sun.time}", err=True)
                continue
            raise ParameterError(
                "time",
                f"the sun is below the horizon ({sun.elevation_deg:.2f} deg) at {sun.time}; {model} needs it above",
            )
        if neural is not None:
            sky: Sky = neural.sky(
                turbidity=turbidity,
                albedo=albedo,
                sun_elevation_deg=sun.elevation_deg,
                sun_azimuth_deg=sun.azimuth_deg,
                allow_extrapolation=allow_extrapolation,
            )
        else:
            sky = make_sky(model, turbidity=turbidity, albedo=albedo, sun_elevation_deg=sun.elevation_deg)
        for target in (out, prev):
            if target:
                Path(target).parent.mkdir(parents=True, exist_ok=True)
        if volumes or extra:
            from skytool.render.cloudy import render_cloudy
            from skytool.render.volume.render import CloudSettings

            result = render_cloudy(
                sky,
                proj,
                sun,
                volumes,
                cloud_settings if volumes else CloudSettings(),
                names=names,
                samples=samples,
                sun_disk=sun_disk,
                ground=ground,
                channels=extra,
            )
        else:
            result = render_sky(sky, proj, sun, samples=samples, sun_disk=sun_disk, ground=ground)
        write_envmap(
            result, out, half=half, clamp_half=clamp_half, compression=compression, preview=prev, exposure=exposure
        )
        written += 1
        click.echo(out)
        if verbose:
            stages = ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in result.timings.items())
            click.echo(f"{out}: sun {sun.elevation_deg:.2f}/{sun.azimuth_deg:.2f} deg; {stages}", err=True)
    if written == 0:
        raise SkytoolError(f"{output}: no frame written, the sun is below the horizon at every time of {time_}")


def _check_choice(param: str, value: str, choices: tuple[str, ...]) -> None:
    from skytool.errors import ParameterError

    if value not in choices:
        raise ParameterError(param, f"must be one of {', '.join(choices)}, got {value!r}")
