"""The sun's position: given as angles, or from a time and place through pvlib (NREL SPA)."""

from __future__ import annotations

import datetime as dt
import re
from dataclasses import dataclass

import numpy as np

from skytool.errors import ParameterError, check_range
from skytool.geometry.frames import sun_direction


@dataclass(frozen=True)
class SunPosition:
    """Sun elevation and azimuth [deg]; ``time``/``lat``/``lon`` when computed from a time and place."""

    elevation_deg: float
    azimuth_deg: float
    time: dt.datetime | None = None
    lat: float | None = None
    lon: float | None = None

    @property
    def direction(self) -> np.ndarray:
        return sun_direction(self.elevation_deg, self.azimuth_deg)

    @property
    def zenith_rad(self) -> float:
        return float(np.radians(90.0 - self.elevation_deg))

    def describe(self) -> dict[str, object]:
        out: dict[str, object] = {
            "sun_elevation_deg": float(self.elevation_deg),
            "sun_azimuth_deg": float(self.azimuth_deg),
        }
        if self.time is not None:
            out.update(time=self.time.isoformat(), lat=self.lat, lon=self.lon)
        return out


def sun_from_angles(elevation_deg: float, azimuth_deg: float) -> SunPosition:
    """A sun at ``elevation_deg`` in [-90, 90] and ``azimuth_deg`` (any value, taken modulo 360)."""
    elevation = check_range("sun_elevation", elevation_deg, -90.0, 90.0)
    azimuth = float(azimuth_deg)
    if not np.isfinite(azimuth):
        raise ParameterError("sun_azimuth", f"must be a finite angle in degrees, got {azimuth_deg}")
    return SunPosition(elevation, azimuth % 360.0)


def sun_from_times(times: list[dt.datetime], lat: float, lon: float, altitude_m: float = 0.0) -> list[SunPosition]:
    """Apparent (refracted) sun elevation and azimuth at timezone-aware ``times`` from pvlib's SPA."""
    check_range("lat", lat, -90.0, 90.0)
    check_range("lon", lon, -180.0, 180.0)
    for t in times:
        if t.tzinfo is None or t.utcoffset() is None:
            raise ParameterError("time", f"must carry a timezone (for example 2024-06-21T12:00+02:00), got {t}")
    import pandas as pd
    import pvlib

    index = pd.DatetimeIndex([pd.Timestamp(t).tz_convert("UTC") for t in times])
    pos = pvlib.solarposition.get_solarposition(index, lat, lon, altitude=altitude_m)
    return [
        SunPosition(float(e), float(a) % 360.0, t, float(lat), float(lon))
        for t, e, a in zip(times, pos["apparent_elevation"], pos["azimuth"], strict=True)
    ]


_DURATION = re.compile(
    r"^P(?:(?P<weeks>\d+(?:\.\d+)?)W)?(?:(?P<days>\d+(?:\.\d+)?)D)?"
    r"(?:T(?:(?P<hours>\d+(?:\.\d+)?)H)?(?:(?P<minutes>\d+(?:\.\d+)?)M)?(?:(?P<seconds>\d+(?:\.\d+)?)S)?)?$"
)


def parse_duration(text: str) -> dt.timedelta:
    """An ISO 8601 duration without years or months (``PT1H``, ``PT15M``, ``P1DT6H``)."""
    m = _DURATION.match(text.strip().upper())
    if not m or text.strip().upper() in ("P", "PT"):
        raise ParameterError("time", f"step {text!r} is not an ISO 8601 duration such as PT1H or PT30M")
    parts = {k: float(v) for k, v in m.groupdict().items() if v is not None}
    try:
        step = dt.timedelta(**parts)
    except OverflowError:
        raise ParameterError("time", f"step {text!r} is too long to be a duration") from None
    if step <= dt.timedelta(0):
        raise ParameterError("time", f"step {text!r} must be positive")
    return step


def parse_time(text: str) -> dt.datetime:
    """A timezone-aware ISO 8601 time (``2024-06-21T12:00+02:00`` or ``...Z``)."""
    try:
        t = dt.datetime.fromisoformat(text.strip())
    except ValueError:
        raise ParameterError("time", f"{text!r} is not an ISO 8601 time such as 2024-06-21T12:00+02:00") from None
    if t.tzinfo is None:
        raise ParameterError("time", f"{text!r} has no timezone; add one, for example +02:00 or Z")
    return t


#: Frames of a --time range at most without --allow-large: over a year, hourly.
MAX_FRAMES = 10_000


def parse_times(text: str, max_frames: int = MAX_FRAMES) -> list[dt.datetime]:
    """One time, or a range ``START/END/STEP`` (ISO 8601 times and duration), END included."""
    parts = text.split("/")
    if len(parts) == 1:
        return [parse_time(parts[0])]
    if len(parts) != 3:
        raise ParameterError(
            "time", f"{text!r}: expected TIME or START/END/STEP, e.g. 2024-06-21T05:00Z/2024-06-21T19:00Z/PT1H"
        )
    start, end, step = parse_time(parts[0]), parse_time(parts[1]), parse_duration(parts[2])
    if end < start:
        raise ParameterError("time", f"range {text!r} ends before it starts")
    count = int((end - start) / step) + 1
    if count > max_frames:
        raise ParameterError(
            "time", f"range {text!r} has {count} frames; at most {max_frames} (give --allow-large for more)"
        )
    return [start + i * step for i in range(count)]
