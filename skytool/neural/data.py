"""Training samples for the neural sky model: from an analytic model, or from captured envmaps."""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from skytool.errors import ArtefactError, ParameterError
from skytool.geometry import LatLong
from skytool.geometry.frames import direction_from_angles
from skytool.geometry.sun import SunPosition, parse_time, sun_from_angles, sun_from_times
from skytool.io.exr import read_image
from skytool.neural.encoding import sky_row
from skytool.sky import make_sky


@dataclass
class SkySamples:
    """View directions (N, 3), sky-state inputs (N, 5), target radiance (N, 3), and the sky state
    (N,) each sample belongs to."""

    view: np.ndarray
    sky: np.ndarray
    target: np.ndarray
    state: np.ndarray
    states: list[dict[str, Any]]  # one dict per state: sun angles, turbidity, albedo, file...
    source: dict[str, Any]
    units: str
    input_ranges: dict[str, list[float]]
    masked: dict[str, int] = field(default_factory=dict)

    def subset(self, state_ids: np.ndarray) -> SkySamples:
        keep = np.isin(self.state, state_ids)
        return SkySamples(
            self.view[keep],
            self.sky[keep],
            self.target[keep],
            self.state[keep],
            self.states,
            self.source,
            self.units,
            self.input_ranges,
        )


def parse_range(text: str | float, name: str, low: float, high: float) -> tuple[float, float]:
    """``"3"`` or ``"1:10"`` as a (lo, hi) range inside [low, high]."""
    parts = str(text).split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ParameterError(name, f"must be a number or a range LO:HI, got {text!r}") from None
    if len(values) == 1:
        values = values * 2
    if len(values) != 2 or values[0] > values[1]:
        raise ParameterError(name, f"must be a number or a range LO:HI with LO <= HI, got {text!r}")
    lo, hi = values
    if not (low <= lo and hi <= high):
        raise ParameterError(name, f"must lie in [{low:g}, {high:g}], got {text!r}")
    return lo, hi


def _stratified(rng: np.random.Generator, n: int, dims: int) -> np.ndarray:
    """Latin-hypercube points in [0, 1)^dims: each axis is stratified into n strata."""
    u = (rng.permuted(np.tile(np.arange(n), (dims, 1)), axis=1).T + rng.random((n, dims))) / n
    return u


def view_directions(rng: np.random.Generator, sun_dir: np.ndarray, n: int) -> np.ndarray:
    """n view directions above the horizon: half uniform in solid angle, a quarter concentrated near
    the sun (within 30 deg, denser towards it) and a quarter near the horizon (denser towards it)."""
    n_uniform = n // 2
    n_sun = n // 4
    n_horizon = n - n_uniform - n_sun
    u = _stratified(rng, n_uniform, 2)
    uniform = direction_from_angles(np.arccos(u[:, 0]), 2 * np.pi * u[:, 1])
    u = _stratified(rng, n_horizon, 2)
    horizon = direction_from_angles(np.arccos(0.15 * u[:, 0] ** 1.5), 2 * np.pi * u[:, 1])
    u = _stratified(rng, n_sun, 2)
    gamma = np.radians(30.0) * u[:, 0] ** 2
    psi = 2 * np.pi * u[:, 1]
    s = np.asarray(sun_dir, dtype=np.float64)
    helper = np.array([0.0, 0.0, 1.0]) if abs(s[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(helper, s)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(s, e1)
    near = (
        np.cos(gamma)[:, None] * s
        + (np.sin(gamma) * np.cos(psi))[:, None] * e1
        + (np.sin(gamma) * np.sin(psi))[:, None] * e2
    )
    near[:, 2] = np.abs(near[:, 2])  # mirror the part of the cone below the horizon
    return np.concatenate([uniform, near, horizon])


def capture_pixel_weights(view: np.ndarray, sun_dir: np.ndarray) -> np.ndarray:
    """Sampling weights of a capture's pixels (views (N, 3)): solid angle, with the same emphasis as the
    analytic design, about 4x denser within 30 deg of the sun and 3x denser within 10 deg of the horizon."""
    theta = np.arccos(np.clip(view[:, 2], -1.0, 1.0))
    near_sun = view @ np.asarray(sun_dir, dtype=np.float64) > np.cos(np.radians(30.0))
    near_horizon = view[:, 2] < np.sin(np.radians(10.0))
    return np.sin(theta) * (1.0 + 3.0 * near_sun + 2.0 * near_horizon)


def analytic_samples(
    model: str,
    turbidity: tuple[float, float],
    albedo: tuple[float, float],
    elevation: tuple[float, float],
    n_states: int,
    n_views: int,
    seed: int,
) -> SkySamples:
    """Samples of an analytic model over ranges of turbidity, albedo and sun elevation [deg].

    Sun states are a Latin hypercube, denser at low sun (the elevation axis is warped by u^1.5), where
    the sky changes fastest; the azimuth is random (the analytic encoding is azimuth-free).
    """
    if n_states < 2:
        raise ParameterError("states", f"must be at least 2, got {n_states}")
    rng = np.random.default_rng(seed)
    u = _stratified(rng, n_states, 4)
    t = turbidity[0] + (turbidity[1] - turbidity[0]) * u[:, 0]
    a = albedo[0] + (albedo[1] - albedo[0]) * u[:, 1]
    e = elevation[0] + (elevation[1] - elevation[0]) * u[:, 2] ** 1.5
    az = 360.0 * u[:, 3]
    views, skies, targets, ids, states = [], [], [], [], []
    units = ""
    for i in range(n_states):
        sky = make_sky(model, turbidity=float(t[i]), albedo=float(a[i]), sun_elevation_deg=float(e[i]))
        units = sky.units
        sun = sun_from_angles(float(e[i]), float(az[i]))
        view = view_directions(rng, sun.direction, n_views)
        targets.append(sky.radiance(view[:, 2], view @ sun.direction).astype(np.float32))
        views.append(view.astype(np.float32))
        skies.append(np.repeat(sky_row(sun.direction, float(t[i]), float(a[i])), n_views, axis=0))
        ids.append(np.full(n_views, i, dtype=np.int32))
        states.append(
            {
                "turbidity": float(t[i]),
                "albedo": float(a[i]),
                "sun_elevation_deg": float(e[i]),
                "sun_azimuth_deg": float(az[i]),
            }
        )
    ranges = {"turbidity": list(turbidity), "albedo": list(albedo), "sun_elevation_deg": list(elevation)}
    source = {"type": "analytic", "model": model, "n_states": n_states, "n_views": n_views, "seed": seed}
    return SkySamples(
        np.concatenate(views),
        np.concatenate(skies),
        np.concatenate(targets),
        np.concatenate(ids),
        states,
        source,
        units,
        ranges,
    )


# -- captures ---------------------------------------------------------------------------------------


def read_manifest(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """A CSV or JSON manifest: rows of file and either sun_elevation/sun_azimuth or time (+lat, lon)."""
    p = Path(path)
    if not p.is_file():
        raise ArtefactError(f"{p}: no such manifest")
    try:
        if p.suffix.lower() == ".json":
            rows = json.loads(p.read_text())
            if isinstance(rows, dict):
                rows = rows.get("captures", [])
        else:
            with open(p, newline="") as fh:
                rows = list(csv.DictReader(fh))
    except (json.JSONDecodeError, csv.Error, UnicodeDecodeError) as exc:
        raise ArtefactError(f"{p}: not a readable manifest ({exc})") from None
    out: dict[str, dict[str, str]] = {}
    for row in rows:
        if not isinstance(row, dict) or "file" not in row:
            raise ArtefactError(f"{p}: every manifest row needs a 'file' column")
        out[Path(str(row["file"])).name] = {k: str(v) for k, v in row.items() if v not in (None, "")}
    return out


def _capture_sun(
    path: Path, meta: dict[str, Any], manifest: dict[str, dict[str, str]] | None, lat: float | None, lon: float | None
) -> SunPosition | None:
    """The sun of a capture from its manifest row or its skytool metadata; None when neither has it."""
    row = (manifest or {}).get(path.name)
    if row is not None:
        if "sun_elevation" in row or "sun_elevation_deg" in row:
            e = float(row.get("sun_elevation", row.get("sun_elevation_deg", "nan")))
            a = float(row.get("sun_azimuth", row.get("sun_azimuth_deg", "180")))
            return sun_from_angles(e, a)
        if "time" in row:
            la = float(row.get("lat", lat if lat is not None else "nan"))
            lo = float(row.get("lon", lon if lon is not None else "nan"))
            if not (np.isfinite(la) and np.isfinite(lo)):
                raise ParameterError("manifest", f"{path.name}: a time needs lat and lon (columns or --lat/--lon)")
            return sun_from_times([parse_time(row["time"])], la, lo)[0]
        raise ParameterError("manifest", f"{path.name}: the row gives neither sun angles nor a time")
    if "sun_elevation_deg" in meta and "sun_azimuth_deg" in meta:
        return sun_from_angles(float(meta["sun_elevation_deg"]), float(meta["sun_azimuth_deg"]))
    return None


def _read_capture(path: Path, shape: tuple[int, ...] | None) -> Any:
    """A lat-long RGB capture of the same size as the others (``shape``, None for the first)."""
    img = read_image(path, allow_nonfinite=True)
    if img.metadata.get("projection", "latlong") != "latlong" or img.width != 2 * img.height:
        raise ArtefactError(f"{path}: captures must be lat-long images with width = 2 x height")
    if float(img.metadata.get("latlong_rotation_deg", 0.0)):
        raise ArtefactError(f"{path}: a rotated lat-long map (--rotation); captures must have north at the left edge")
    if img.pixels.shape[2] < 3:
        raise ArtefactError(f"{path}: expected RGB, got {img.pixels.shape[2]} channel(s)")
    if shape is not None and shape != img.pixels.shape[:2]:
        raise ArtefactError(f"{path}: size {img.width}x{img.height} differs from the other captures")
    return img


def _upper(img: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A capture's sky half: RGB (H/2, W, 3), its good pixels (finite, not negative), theta and phi."""
    proj = LatLong(img.width)
    rgb = np.asarray(img.pixels[: img.height // 2, :, :3], dtype=np.float64)
    theta, phi, _ = proj.angles()
    theta, phi = np.broadcast_arrays(theta[: img.height // 2], phi)
    good = np.all(np.isfinite(rgb) & (rgb >= 0), axis=2)
    return np.where(good[..., None], rgb, 0.0), good, theta, phi


def _sample_capture(
    path: Path,
    upper: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    sun: Any,
    n_views: int,
    rng: np.random.Generator,
    max_masked_fraction: float,
    keep: np.ndarray,
    exposure: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """``n_views`` sky pixels of a capture, drawn by :func:`capture_pixel_weights` among the good ones
    outside the sun's cone (``keep``): their directions (float32), their radiance over ``exposure``
    (float32), and the number of NaN, Inf or negative ones."""
    rgb, good, theta, phi = upper
    px = rgb.reshape(-1, 3)
    bad = ~good.reshape(-1)
    if bad.mean() > max_masked_fraction:
        raise ArtefactError(f"{path}: {bad.mean():.0%} of the sky pixels are NaN, Inf or negative")
    all_views = direction_from_angles(theta, phi).reshape(-1, 3)
    usable = ~bad & keep.reshape(-1)
    weight = capture_pixel_weights(all_views, sun.direction) * usable
    pick = rng.choice(px.shape[0], size=min(n_views, int(usable.sum())), replace=False, p=weight / weight.sum())
    return all_views[pick].astype(np.float32), (px[pick] / exposure).astype(np.float32), int(bad.sum())


#: The quantity of a model fitted to captures whose exposures were solved (not in skytool's units).
SOLVED_UNITS = (
    "tristimulus radiance on Hosek-Wilkie's scale, about W m-2 sr-1: each capture divided by the exposure "
    "of a clear-sky fit (relative, not calibrated)"
)
EXPOSURES = ("auto", "solve", "fixed")


def capture_samples(
    files: list[str],
    manifest: str | None,
    lat: float | None,
    lon: float | None,
    n_views: int,
    seed: int,
    max_masked_fraction: float = 0.5,
    exposure: str = "auto",
) -> SkySamples:
    """Samples of lat-long captures: pixel-centre directions above the horizon and their radiance.

    NaN, Inf and negative pixels are masked (left out) and counted; a capture with more than half of
    its sky masked is refused. Captures with the same sun position are one sky state. The sun comes
    from a manifest row, the file's skytool metadata, or else is found in the image; its disc and
    circumsolar glow are left out (:mod:`skytool.neural.capture_sun`). ``exposure``: ``solve`` divides
    each capture by the exposure of a clear-sky fit, ``fixed`` takes the pixels as they are, and
    ``auto`` solves unless the file says it is in skytool's physical units.
    """
    from skytool.neural.capture_sun import find_sun, solve_exposure, sun_exclusion
    from skytool.sky.colour import RADIANCE_UNITS

    if exposure not in EXPOSURES:
        raise ParameterError("exposure", f"must be one of {', '.join(EXPOSURES)}, got {exposure!r}")
    if len(files) < 2:
        raise ParameterError(
            "source",
            f"got {len(files)} capture; interpolating between times of day needs two or more captures "
            "with different sun positions",
        )
    rows = read_manifest(manifest) if manifest else None
    rng = np.random.default_rng(seed)
    views: list[np.ndarray] = []
    skies: list[np.ndarray] = []
    targets: list[np.ndarray] = []
    ids: list[np.ndarray] = []
    states: list[dict[str, Any]] = []
    masked: dict[str, int] = {}
    positions: list[tuple[float, float]] = []
    shape: tuple[int, ...] | None = None
    unit_labels: set[str] = set()
    solved = False
    for path_text in files:
        path = Path(path_text)
        img = _read_capture(path, shape)
        shape = img.pixels.shape[:2]
        upper = _upper(img)
        sun = _capture_sun(path, img.metadata, rows, lat, lon)
        sun_source = "given"
        if sun is None:
            sun, sun_source = find_sun(*upper), "found in the image"
        if sun is None:
            raise ParameterError(
                "manifest",
                f"{path}: no sun position: no skytool metadata, no manifest row, and no sun stands out in "
                "the image; give a manifest row (file,sun_elevation,sun_azimuth or file,time,lat,lon)",
            )
        cut = sun_exclusion(*upper, sun)
        keep = cut.keep
        physical = img.metadata.get("units") == RADIANCE_UNITS
        gain, fit_info = 1.0, dict[str, Any]()
        if exposure == "solve" or (exposure == "auto" and not physical):
            gain, fit_info = solve_exposure(*upper, sun, cut)
            solved = True
        unit_labels.add(str(img.metadata.get("units") or "as captured (relative radiance)"))
        key = (round(sun.elevation_deg, 6), round(sun.azimuth_deg % 360.0, 6))
        state = positions.index(key) if key in positions else len(positions)
        if state == len(positions):
            positions.append(key)
            time_text = sun.time.isoformat() if sun.time else None
            states.append({"sun_elevation_deg": sun.elevation_deg, "sun_azimuth_deg": sun.azimuth_deg,
                           "files": [], "exposures": [], "time": time_text, "sun_source": sun_source,
                           "sun_excluded_deg": 0.0, "sun_excluded_pixels": 0})  # fmt: skip
        st = states[state]
        st["files"].append(str(path))
        st["exposures"].append(gain)
        st["sun_excluded_deg"] = max(st["sun_excluded_deg"], cut.radius_deg)
        st["sun_excluded_pixels"] += cut.pixels
        if fit_info:
            st.setdefault("exposure_fits", []).append(fit_info["exposure_fit"])
        view, target, masked[str(path)] = _sample_capture(
            path, upper, sun, n_views, rng, max_masked_fraction, keep, gain
        )
        views.append(view)
        skies.append(np.repeat(sky_row(sun.direction), view.shape[0], axis=0))
        targets.append(target)
        ids.append(np.full(view.shape[0], state, dtype=np.int32))
    if len(states) < 2:
        raise ParameterError(
            "source", "all captures have the same sun position; interpolation needs two or more distinct ones"
        )
    elevations = [float(s["sun_elevation_deg"]) for s in states]
    azimuths = [float(s["sun_azimuth_deg"]) for s in states]
    ranges = {
        "sun_elevation_deg": [min(elevations), max(elevations)],
        "sun_azimuth_deg": [min(azimuths), max(azimuths)],
    }
    source = {
        "type": "captures",
        "files": [str(f) for f in files],
        "n_states": len(states),
        "n_views": n_views,
        "seed": seed,
        "manifest": manifest,
        "exposure": exposure,
    }
    if solved:
        units = SOLVED_UNITS
    elif len(unit_labels) == 1:
        units = unit_labels.pop()
    else:
        raise ArtefactError(
            f"the captures are in different units ({'; '.join(sorted(unit_labels))}); use --exposure solve"
        )
    return SkySamples(
        np.concatenate(views),
        np.concatenate(skies),
        np.concatenate(targets),
        np.concatenate(ids),
        states,
        source,
        units,
        ranges,
        masked,
    )
