"""Options shared by several commands, their types and checks: one name and one meaning per idea.

- the sun: ``--sun-elevation/--sun-azimuth`` or ``--time`` with ``--lat/--lon`` (:func:`sun_options`);
- an input image's projection and sun: :mod:`skytool.cli.image_input` (it loads the photo layer);
- ``--progress/--no-progress`` on every long command (:func:`progress_option`, :func:`progress_bar`);
- ``--json FILE`` for a machine-readable summary (:func:`json_option`, :func:`emit_json`);
- output suffixes (:func:`check_suffix`) and comma lists (:func:`comma_list`).
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import click

from skytool.errors import ParameterError
from skytool.geometry.sun import MAX_FRAMES, SunPosition, parse_times, sun_from_angles, sun_from_times
from skytool.io.atomic import check_output_folder
from skytool.io.jsonout import dumps, write_json

F = Callable[..., Any]


class Finite(click.FloatRange):
    """A float option that must be finite (click's own ranges let NaN through), optionally in a range."""

    name = "float"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        try:
            rv = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return super().convert(rv, param, ctx)

    def _describe_range(self) -> str:
        # click describes a range with neither end as "x<=None" in the help.
        if self.min is None and self.max is None:
            return ""
        return super()._describe_range()


#: A finite float option, of any value.
FINITE = Finite()
#: Seeds: whole numbers that the path tracer's 64-bit streams take (with room for the stages' offsets).
MAX_SEED = 2**62
SEED = click.IntRange(0, MAX_SEED)


def apply_decorators(f: F, decorators: list[Callable[[F], F]]) -> F:
    for d in reversed(decorators):
        f = d(f)
    return f


def time_and_place(time_help: str, place: str) -> list[Callable[[F], F]]:
    """``--time`` (with its help) and ``--lat/--lon`` (of ``place``)."""
    return [
        click.option("--time", "time_", metavar="ISO8601", help=time_help),
        click.option("--lat", type=FINITE, help=f"Latitude{place} [deg north], with --time."),
        click.option("--lon", type=FINITE, help=f"Longitude{place} [deg east], with --time."),
    ]


def sun_options(f: F) -> F:
    """The sun of a rendered sky: ``--sun-elevation/--sun-azimuth`` or ``--time`` with ``--lat/--lon``."""
    return apply_decorators(
        f,
        [
            click.option("--sun-elevation", type=FINITE, help="Sun elevation above the horizon [deg]."),
            click.option("--sun-azimuth", type=FINITE, help="Sun azimuth, clockwise from north [deg]. Default 180."),
            *time_and_place(
                "Time with timezone (2024-06-21T12:00+02:00), or a range START/END/STEP (…/PT1H) rendering one "
                "frame per step.",
                "",
            ),
        ],
    )


def resolve_suns(
    sun_elevation: float | None,
    sun_azimuth: float | None,
    time_: str | None,
    lat: float | None,
    lon: float | None,
    allow_large: bool = False,
) -> list[SunPosition]:
    """The sun position(s) the options ask for (a --time range of at most MAX_FRAMES frames unless
    ``allow_large``)."""
    if time_ is not None:
        if sun_elevation is not None or sun_azimuth is not None:
            raise click.UsageError("give either --sun-elevation/--sun-azimuth or --time/--lat/--lon, not both")
        if lat is None or lon is None:
            raise click.UsageError("--time needs --lat and --lon")
        return sun_from_times(parse_times(time_, max_frames=10**9 if allow_large else MAX_FRAMES), lat, lon)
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
) -> SunPosition | None:
    """The one sun position the options give, or None when they give none (the image's is used)."""
    if sun_elevation is None and time_ is None:
        if sun_azimuth is not None:
            raise click.UsageError("--sun-azimuth needs --sun-elevation")
        return None
    suns = resolve_suns(sun_elevation, sun_azimuth, time_, lat, lon)
    if len(suns) != 1:
        raise click.BadParameter("give one time, not a range", param_hint="'--time'")
    return suns[0]


def progress_option(f: F) -> F:
    """``--progress/--no-progress``: a progress bar on stderr for long work."""
    return click.option("--progress/--no-progress", default=True, show_default=True, help="A progress bar on stderr.")(
        f
    )


@contextmanager
def progress_bar(enabled: bool, total: int, label: str, unit: str) -> Iterator[Any]:
    """A tqdm bar on stderr (None when disabled or there is only one step); closed on the way out."""
    if not enabled or total < 2:
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(total=total, desc=label, unit=unit, file=sys.stderr, leave=False)
    try:
        yield bar
    finally:
        bar.close()


def json_option(what: str) -> Callable[[F], F]:
    """``--json FILE``: also write ``what`` there, as strict JSON."""
    return click.option(
        "--json", "json_path", type=click.Path(dir_okay=False), help=f"Also write {what} to this file (JSON)."
    )


def emit_json(summary: Any, json_path: str | None, indent: int | None = 2) -> None:
    """Print ``summary`` as strict JSON on stdout, and write it to ``json_path`` if given."""
    if json_path:
        write_json(json_path, summary, indent=indent)
    click.echo(dumps(summary, indent=indent))


def check_suffix(path: str | None, suffixes: str | tuple[str, ...], option: str) -> None:
    """Refuse ``path`` (an output) unless it ends in one of ``suffixes`` and its folder exists."""
    if path is None:
        return
    allowed = (suffixes,) if isinstance(suffixes, str) else suffixes
    if Path(path).suffix.lower() not in allowed:
        raise ParameterError(option, f"must be a {' or '.join(allowed)} file, got {Path(path).name}")
    if "#" not in path:
        check_output_folder(path, option)


def comma_list(text: str, option: str, convert: Callable[[str], Any] = str, example: str = "a,b") -> tuple[Any, ...]:
    """The non-empty items of a comma-separated option value, each converted; a usage error otherwise."""
    try:
        items = tuple(convert(v.strip()) for v in text.split(",") if v.strip())
    except ValueError:
        raise ParameterError(option, f"expected a comma-separated list such as {example}, got {text!r}") from None
    return items


def _same_file(a: str, b: str) -> bool:
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)  # hard links: the same inode under two names
    except OSError:
        return False


def refuse_overwrite(outputs: dict[str, Any], inputs: dict[str, Any]) -> None:
    """Refuse an output that is one of the command's inputs (its resolved path or its inode), or the
    same file as another output: before any work, so that nothing is read half and lost.

    ``outputs`` and ``inputs`` map option names to a path, a list of paths, or None."""

    def paths(table: dict[str, Any]) -> list[tuple[str, str]]:
        out = []
        for option, value in table.items():
            values = value if isinstance(value, list | tuple) else [value]
            out += [(option, str(v)) for v in values if v]
        return out

    outs, ins = paths(outputs), paths(inputs)
    for k, (option, path) in enumerate(outs):
        for in_option, in_path in ins:
            if _same_file(path, in_path):
                raise ParameterError(option, f"{path} is also the input {_flag(in_option)}; it would be overwritten")
        for other, other_path in outs[k + 1 :]:
            if _same_file(path, other_path):
                raise ParameterError(option, f"{path} is also the output {_flag(other)}")


def _flag(option: str) -> str:
    return option if option.isupper() else "--" + option.replace("_", "-")
