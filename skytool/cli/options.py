"""Options shared by several commands, and their checks."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from skytool.errors import ParameterError

F = Callable[..., Any]


def sun_options(f: F) -> F:
    """``--sun-elevation/--sun-azimuth`` or ``--time`` with ``--lat/--lon``."""
    decorators = [
        click.option("--sun-elevation", type=float, help="Sun elevation above the horizon [deg]."),
        click.option(
            "--sun-azimuth",
            type=float,
            default=None,
            help="Sun azimuth, clockwise from north [deg]. Default 180 (south).",
        ),
        click.option(
            "--time",
            "time_",
            metavar="ISO8601",
            help="Time with timezone (2024-06-21T12:00+02:00), or a range START/END/STEP "
            "(…/PT1H) rendering one frame per step.",
        ),
        click.option("--lat", type=float, help="Latitude [deg north], with --time."),
        click.option("--lon", type=float, help="Longitude [deg east], with --time."),
    ]
    for d in reversed(decorators):
        f = d(f)
    return f


def resolve_suns(
    sun_elevation: float | None,
    sun_azimuth: float | None,
    time_: str | None,
    lat: float | None,
    lon: float | None,
) -> list[Any]:
    """The sun position(s) the options ask for, as :class:`~skytool.geometry.sun.SunPosition`."""
    from skytool.geometry.sun import parse_times, sun_from_angles, sun_from_times

    if time_ is not None:
        if sun_elevation is not None or sun_azimuth is not None:
            raise click.UsageError("give either --sun-elevation/--sun-azimuth or --time/--lat/--lon, not both")
        if lat is None or lon is None:
            raise click.UsageError("--time needs --lat and --lon")
        return sun_from_times(parse_times(time_), lat, lon)
    if lat is not None or lon is not None:
        raise click.UsageError("--lat/--lon are used with --time")
    if sun_elevation is None:
        raise click.UsageError("give the sun: --sun-elevation [--sun-azimuth], or --time with --lat and --lon")
    return [sun_from_angles(sun_elevation, 180.0 if sun_azimuth is None else sun_azimuth)]


def optional_sun(
    sun_elevation: float | None,
    sun_azimuth: float | None,
    time_: str | None,
    lat: float | None,
    lon: float | None,
) -> Any:
    """The one sun position the options give, or None when they give none (the image's is used)."""
    if sun_elevation is None and time_ is None:
        if sun_azimuth is not None:
            raise click.UsageError("--sun-azimuth needs --sun-elevation")
        return None
    suns = resolve_suns(sun_elevation, sun_azimuth, time_, lat, lon)
    if len(suns) != 1:
        raise click.BadParameter("give one time, not a range", param_hint="'--time'")
    return suns[0]


def frame_path(pattern: str, index: int, count: int, option: str) -> str:
    """Fill the run of ``#`` in ``pattern`` with the zero-padded frame index."""
    if count == 1 and "#" not in pattern:
        return pattern
    start = pattern.find("#")
    if start < 0:
        raise ParameterError(option, f"{pattern!r} renders {count} frames: put a run of # in it, e.g. sky_###.exr")
    end = start
    while end < len(pattern) and pattern[end] == "#":
        end += 1
    if "#" in pattern[end:]:
        raise ParameterError(option, f"{pattern!r}: use one run of # for the frame number")
    return f"{pattern[:start]}{index:0{end - start}d}{pattern[end:]}"
