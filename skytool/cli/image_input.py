"""Options of the commands that read a sky image (``classify``, ``reconstruct-clouds``): how to read it
(projection, fisheye circle, clipping level) and its sun where the metadata lacks one.

A module of its own, so that only these commands load the photo layer (and scipy.ndimage with it).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import click

from skytool.cli.options import FINITE, F, Finite, apply_decorators, optional_sun, time_and_place
from skytool.geometry.sun import SunPosition
from skytool.photo.image import load_sky_image

SUN_KEYS = ("sun_elevation", "sun_azimuth", "time_", "lat", "lon")


def image_sun_options(f: F) -> F:
    """The sun of an input image, where its metadata lacks one and it is not to be found in the image.
    The command receives it as one parameter, ``sun`` (a SunPosition, or None: the image's own)."""

    @functools.wraps(f)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        values = [kwargs.pop(k) for k in SUN_KEYS]
        if values[2] is None and values[0] is None and values[1] is None:
            # No sun of its own: --lat/--lon stay for a command that places each image's sun by its time.
            kwargs["lat"], kwargs["lon"] = values[3], values[4]
            kwargs["sun"] = None
        else:
            kwargs["sun"] = optional_sun(*values)
        return f(*args, **kwargs)

    return apply_decorators(
        wrapper,
        [
            click.option(
                "--sun-elevation", type=FINITE, help="The image's sun elevation [deg]; default: metadata, else found."
            ),
            click.option("--sun-azimuth", type=FINITE, help="The image's sun azimuth, clockwise from north [deg]."),
            *time_and_place(
                "When the image was taken, with timezone (one time, not a range); with --lat and --lon.",
                " of the camera",
            ),
        ],
    )


#: The options of :func:`image_options` that describe the image's projection.
PROJECTION_KEYS = (
    "projection",
    "fisheye_mapping",
    "fisheye_radius",
    "fisheye_cx",
    "fisheye_cy",
    "fisheye_rotation",
    "fisheye_flip",
)


def image_options(f: F) -> F:
    """How to read an input sky image: its projection, the fisheye circle, and where the camera clips."""
    return apply_decorators(
        f,
        [
            click.option(
                "--projection",
                type=click.Choice(["latlong", "fisheye"]),
                help="The image's projection; default: its metadata, else lat-long if W = 2H, else fisheye.",
            ),
            click.option(
                "--fisheye-mapping", type=click.Choice(["equidistant", "equisolid"]), help="Fisheye lens mapping."
            ),
            click.option(
                "--fisheye-radius",
                type=Finite(min=1.0),
                help="Horizon circle radius [px] (default: detected).",
            ),
            click.option("--fisheye-cx", type=FINITE, help="Circle centre x [px] (default: detected)."),
            click.option("--fisheye-cy", type=FINITE, help="Circle centre y [px] (default: detected)."),
            click.option("--fisheye-rotation", type=FINITE, help="Image angle of north, clockwise from up [deg]."),
            click.option(
                "--fisheye-flip/--no-fisheye-flip",
                default=None,
                help="East on the right (as on a map) instead of as seen looking up.",
            ),
            click.option(
                "--saturation",
                type=Finite(min=0.0, min_open=True),
                help="Pixel value at which the camera clips (default: 0.985 for 8-bit, else a plateau at the maximum).",
            ),
            click.option(
                "--obstruction",
                type=click.Path(dir_okay=False),
                help="What blocks the camera's view: a mask image of the frame's size (white = obstructed), or a "
                "horizon table (.csv: azimuth_deg, elevation_deg). Those pixels are masked. By default an 8-bit "
                "frame's silhouettes far darker than the sky on the horizon are masked; 'auto' searches an HDR "
                "image too; 'none': nothing is masked.",
            ),
        ],
    )


def refuse_place_without_time(opts: dict[str, Any]) -> None:
    """--lat/--lon place one image's sun only with --time; given alone they would do nothing."""
    if opts.get("lat") is not None or opts.get("lon") is not None:
        raise click.UsageError("--lat/--lon place the image's sun with --time; give --time too")


def image_load_options(opts: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments of :func:`skytool.photo.image.load_sky_image` that ``opts`` give."""
    out: dict[str, Any] = {k: opts[k] for k in PROJECTION_KEYS if opts.get(k) is not None}
    for key in ("saturation", "obstruction"):
        if opts.get(key) is not None:
            out[key] = opts[key]
    return out


def image_loader(opts: dict[str, Any], sun: SunPosition | None = None) -> Callable[[str], Any]:
    """A function that loads a sky image as the :func:`image_options` in ``opts`` say."""
    options = image_load_options(opts)

    def load(path: str) -> Any:
        return load_sky_image(path, sun=sun, **options)

    return load
