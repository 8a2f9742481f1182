"""One environment map per sun position: the frame loop of ``render-envmap``.

A :class:`RenderRequest` holds what is rendered (projection, clouds, samples, outputs); a
``sky_for(sun)`` function gives the sky model at each sun, so that the loop does not care whether it is
analytic or neural. Frames whose sun is below the horizon are skipped in a series and refused alone.
With ``exposure="series"`` every preview gets the automatic exposure of the frame with the highest
sun, so that a day's previews play as a time-lapse with the light changing, not the exposure.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from skytool.errors import ParameterError, SkytoolError
from skytool.geometry.projection import Projection
from skytool.geometry.sun import SunPosition
from skytool.io.atomic import check_output_folder
from skytool.io.preview import auto_exposure
from skytool.render.envmap import EnvmapResult, render_sky, write_envmap
from skytool.sky import Sky
from skytool.sky.colour import RADIANCE_UNITS, UNIT_LABELS, UNIT_SCALES

if TYPE_CHECKING:  # the cloud code (numba: 1.7 s to load) is imported only where clouds are rendered
    from skytool.clouds.volume import CloudVolume
    from skytool.render.volume.render import CloudSettings


@dataclass
class RenderRequest:
    """Everything but the sky model that a series of envmaps needs."""

    projection: Projection
    output: str  # a run of # numbers the frames
    preview: str | None = None
    exposure: float | str | None = None  # EV, None (automatic per frame) or "series"
    spp: int = 1  # clear-sky directions per pixel, and cloud paths per pixel
    sun_disk: bool = True
    ground: str = "black"
    volumes: list[CloudVolume] = field(default_factory=list)
    volume_names: list[str] = field(default_factory=list)
    clouds: CloudSettings | None = None
    channels: tuple[str, ...] = ()
    half: bool = False
    clamp_half: bool = False
    compression: str = "zip"
    from_time: bool = False  # the suns come from --time (a range is a series)
    #: ``progress(frame output, done, total)`` as a frame's cloud pixels are traced.
    progress: Callable[[str, int, int], None] | None = None
    units: str = "radiometric"  # or "photometric" (cd m-2): see skytool.sky.colour.UNIT_LABELS
    #: ``frame_key(frame)``: the identity of a frame's settings, recorded in its EXR (``--resume``).
    frame_key: Callable[[Frame], str] | None = None


@dataclass
class Frame:
    index: int
    sun: SunPosition
    output: str
    preview: str | None
    metadata: dict[str, Any] = field(default_factory=dict)  # the written frame's, once it is rendered


#: The columns of the irradiance table of a series (``irradiance_table``), in order.
TABLE_COLUMNS = (
    "time", "file", "sun_elevation_deg", "sun_azimuth_deg", "sun_zenith_deg", "ghi_w_m2", "dni_w_m2", "dhi_w_m2",
    "global_horizontal_illuminance_lx", "direct_normal_illuminance_lx", "diffuse_horizontal_illuminance_lx",
    "sun_transmittance",
)  # fmt: skip


def table_path(pattern: str) -> str:
    """The default irradiance table of a series of frames: the output pattern without its # run and
    its .exr, plus ``_irradiance.csv`` (``day/sky_##.exr`` -> ``day/sky_irradiance.csv``)."""
    stem = pattern[:-4] if pattern.lower().endswith(".exr") else pattern
    start = stem.find("#")
    if start >= 0:
        end = start
        while end < len(stem) and stem[end] == "#":
            end += 1
        stem = (stem[:start].rstrip("_-. ") + stem[end:].lstrip("_-. ")) or "frames"
    return f"{stem}_irradiance.csv"


def write_irradiance_table(path: str, frames: Sequence[Frame], night: Sequence[SunPosition] = ()) -> None:
    """One CSV row per time, in time order: the written frames with their file, sun position and
    recorded irradiance, and the skipped ones (``night``: sun below the horizon) with no file and zero
    irradiance. Times are ISO 8601 with their UTC offset: pandas reads the table with
    ``index_col="time", parse_dates=True``, and pvlib takes that index as it is."""
    from skytool.io.csvout import write_csv

    dark = dict.fromkeys(TABLE_COLUMNS[5:-1], 0.0)
    entries = [(f.sun, f.output, f.metadata) for f in frames] + [(sun, "", dark) for sun in night]
    entries.sort(key=lambda e: (e[0].time is None, e[0].time.timestamp() if e[0].time is not None else 0.0))
    rows = []
    for sun, output, meta in entries:
        row: list[Any] = [sun.time.isoformat() if sun.time is not None else "", output]
        row += [f"{sun.elevation_deg:.6f}", f"{sun.azimuth_deg:.6f}", f"{90.0 - sun.elevation_deg:.6f}"]
        for key in TABLE_COLUMNS[5:]:
            value = meta.get(key)
            row.append("" if value is None else f"{float(value):.6g}")
        rows.append(row)
    write_csv(path, TABLE_COLUMNS, rows)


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


def plan_frames(request: RenderRequest, suns: Sequence[SunPosition]) -> list[Frame]:
    """The frames to render, their paths checked before any work: a series skips suns below the horizon."""
    frames = []
    for index, sun in enumerate(suns):
        out = frame_path(request.output, index, len(suns), "output")
        prev = frame_path(request.preview, index, len(suns), "preview") if request.preview else None
        if sun.elevation_deg < 0.0 and request.from_time and len(suns) > 1:
            continue
        for target in (out, prev):
            if target:
                check_output_folder(target)
        frames.append(Frame(index, sun, out, prev))
    if not frames:
        raise SkytoolError(f"{request.output}: no frame to render, the sun is below the horizon at every time")
    return frames


def render_frame(request: RenderRequest, sky: Sky, sun: SunPosition, name: str = "") -> EnvmapResult:
    """One envmap: the clear sky, with the clouds path-traced over it where there are any, in the
    request's units."""
    return in_units(_render_frame(request, sky, sun, name), request.units)


def in_units(result: EnvmapResult, units: str) -> EnvmapResult:
    """The result's pixels in ``units`` (radiometric or photometric); a sky in relative units (fitted
    to captures) keeps them. The recorded irradiances stay W m-2 and lx whatever the pixels' unit."""
    if units not in UNIT_SCALES:
        raise ParameterError("units", f"must be one of {', '.join(UNIT_SCALES)}, got {units!r}")
    physical = result.metadata.get("units") == RADIANCE_UNITS
    if units != "radiometric":
        if not physical:
            raise ParameterError(
                "units", f"{units} needs a sky in physical units; this one is {result.metadata.get('units')}"
            )
        result.pixels *= np.float32(UNIT_SCALES[units])
        for name in [n for n in result.extra if n.startswith("unbiased.")]:  # radiance, as the pixels
            result.extra[name] = result.extra[name] * np.float32(UNIT_SCALES[units])
        result.metadata["units"] = UNIT_LABELS[units]
    if physical:
        result.metadata["rgb_metadata_units"] = RADIANCE_UNITS.split(" (")[0] + " (tristimulus, per channel)"
    return result


def _render_frame(request: RenderRequest, sky: Sky, sun: SunPosition, name: str = "") -> EnvmapResult:
    if request.volumes or request.channels:
        # Here, not above: a clear sky loads none of the cloud code.
        from skytool.render.cloudy import render_cloudy
        from skytool.render.volume.render import CloudSettings

        return render_cloudy(
            sky,
            request.projection,
            sun,
            request.volumes,
            request.clouds if request.clouds is not None else CloudSettings(),
            names=request.volume_names,
            samples=request.spp,
            sun_disk=request.sun_disk,
            ground=request.ground,
            channels=request.channels,
            progress=(lambda done, total: request.progress(name, done, total)) if request.progress else None,
        )
    return render_sky(
        sky, request.projection, sun, samples=request.spp, sun_disk=request.sun_disk, ground=request.ground
    )


def render_frames(
    request: RenderRequest,
    suns: Sequence[SunPosition],
    sky_for: Callable[[SunPosition], Sky],
    on_frame: Callable[[Frame, EnvmapResult | None], None] | None = None,
    on_skip: Callable[[SunPosition, str], None] | None = None,
    done: Callable[[Frame], dict[str, Any] | None] | None = None,
) -> list[Frame]:
    """Render and write one envmap per sun; return the frames (each with its metadata).

    ``done(frame)`` (``--resume``) returns the metadata of a frame already rendered with the same
    settings, which is then kept, not rendered again (``on_frame`` gets None for its result)."""
    frames = series_frames(request, suns, on_skip)
    kept = {f.index: meta for f in frames if done is not None and (meta := done(f)) is not None}
    rendered: dict[int, EnvmapResult] = {}
    exposure: Any = request.exposure
    if exposure == "series":
        key = key_frame(request, frames)
        if key.index in kept and "preview_exposure_ev" in kept[key.index]:
            exposure = float(kept[key.index]["preview_exposure_ev"])
        else:
            kept.pop(key.index, None)
            rendered[key.index] = render_frame(request, sky_for(key.sun), key.sun, key.output)
            exposure = auto_exposure(rendered[key.index].pixels)
    for frame in frames:
        if frame.index in kept:
            frame.metadata = kept[frame.index]
            if on_frame is not None:
                on_frame(frame, None)
            continue
        result = rendered.pop(frame.index, None) or render_frame(request, sky_for(frame.sun), frame.sun, frame.output)
        write_frame(request, frame, result, exposure)
        if on_frame is not None:
            on_frame(frame, result)
    return frames


def series_frames(
    request: RenderRequest, suns: Sequence[SunPosition], on_skip: Callable[[SunPosition, str], None] | None = None
) -> list[Frame]:
    """The frames of a series, checked (a lone sun below the horizon is an error), the night ones
    reported to ``on_skip``."""
    if request.from_time and len(suns) == 1 and suns[0].elevation_deg < 0.0:
        raise ParameterError(
            "time",
            f"the sun is below the horizon ({suns[0].elevation_deg:.2f} deg) at {suns[0].time}; it must be above",
        )
    frames = plan_frames(request, suns)
    if on_skip is not None:
        kept = {f.index for f in frames}
        for index, sun in enumerate(suns):
            if index not in kept:
                on_skip(sun, frame_path(request.output, index, len(suns), "output"))
    return frames


def key_frame(request: RenderRequest, frames: Sequence[Frame]) -> Frame:
    """The frame whose automatic exposure all previews of ``--exposure series`` share: the highest sun."""
    if request.preview is None:
        raise ParameterError("exposure", "series sets the previews' exposure: give --preview too")
    return max(frames, key=lambda f: f.sun.elevation_deg)


def write_frame(request: RenderRequest, frame: Frame, result: EnvmapResult, exposure: Any) -> None:
    """Write one rendered frame (and its preview) with its key, and keep its metadata on ``frame``."""
    if request.frame_key is not None:
        result.metadata["frame_key"] = request.frame_key(frame)
    header = write_envmap(
        result,
        frame.output,
        half=request.half,
        clamp_half=request.clamp_half,
        compression=request.compression,
        preview=frame.preview,
        exposure=None if exposure in (None, "series") else float(exposure),
    )
    frame.metadata = header


def existing_frame(frame: Frame, key: str) -> dict[str, Any] | None:
    """The metadata of ``frame``'s EXR (and preview) when they exist and were made with ``key``."""
    from pathlib import Path

    from skytool.io.exr import read_metadata

    if not Path(frame.output).is_file() or (frame.preview and not Path(frame.preview).is_file()):
        return None
    try:
        meta = read_metadata(frame.output)
    except SkytoolError:
        return None
    return meta if meta.get("kind") == "envmap" and meta.get("frame_key") == key else None
