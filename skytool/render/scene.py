"""Scene files (TOML) for ``render-envmap --scene``: sky, sun, clouds, ground and quality settings.

Example::

    [sky]
    model = "hosek"          # hosek, preetham, or a neural model file (.onnx / .npz)
    turbidity = 3.0
    albedo = 0.3

    [sun]
    elevation = 30.0         # or: time = "2024-06-21T12:00+02:00", lat = 30.04, lon = 31.24
    azimuth = 120.0
    disk = true              # draw the solar disc
    light = true             # light the clouds with the sun (next-event estimation)

    [clouds]
    files = ["cumulus.npz", "cirrus.npz"]   # relative to this file
    curved = true            # heights above the curved Earth
    aerial = true            # the air in front of the clouds: far clouds fade into the sky's haze
    spp = 16                 # samples per pixel (the quality knob; also render.spp)
    max_bounces = 32         # 1: single scattering
    seed = 0
    forward_peak = "delta"   # or exact: the water-cloud diffraction peak traced as it is
    denoise = false          # Intel Open Image Denoise on the traced pixels (the unbiased image kept)
    # target_error = 0.05    # instead of spp: passes until this relative error (max_spp, max_time bound it)

    [ground]
    type = "lambert"         # or black; a Lambertian ground also bounces light up into the clouds

    [render]
    width = 1024
    projection = "latlong"   # or fisheye (then fisheye_mapping, fisheye_rotation, fisheye_flip)
    spp = 1                  # samples per pixel (also clouds.spp)
    channels = ["label", "transmittance", "distance"]

Every key is optional; an unknown table or key, or a value of the wrong type, is an error that names
it. Options given on the command line override the scene's values.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from skytool.errors import ParameterError

CHANNELS = ("label", "transmittance", "distance")

#: table -> key -> (accepted types, the render-envmap option it sets)
SCHEMA: dict[str, dict[str, tuple[tuple[type, ...], str]]] = {
    "sky": {"model": ((str,), "model"), "turbidity": ((int, float), "turbidity"), "albedo": ((int, float), "albedo")},
    "sun": {
        "elevation": ((int, float), "sun_elevation"),
        "azimuth": ((int, float), "sun_azimuth"),
        "time": ((str,), "time_"),
        "lat": ((int, float), "lat"),
        "lon": ((int, float), "lon"),
        "disk": ((bool,), "sun_disk"),
        "light": ((bool,), "sun_light"),
    },
    "clouds": {
        "files": ((list,), "clouds"),
        "curved": ((bool,), "curved"),
        "aerial": ((bool,), "aerial"),
        "spp": ((int,), "spp"),  # samples per pixel (render.spp is the same setting)
        "max_bounces": ((int,), "max_bounces"),
        "seed": ((int,), "seed"),
        "forward_peak": ((str,), "forward_peak"),
        "denoise": ((bool,), "denoise"),
        "target_error": ((int, float), "target_error"),
        "max_spp": ((int,), "max_spp"),
        "max_time": ((int, float), "max_time"),
    },
    "ground": {"type": ((str,), "ground")},
    "render": {
        "width": ((int,), "width"),
        "projection": ((str,), "projection"),
        "fisheye_mapping": ((str,), "fisheye_mapping"),
        "fisheye_rotation": ((int, float), "fisheye_rotation"),
        "fisheye_flip": ((bool,), "fisheye_flip"),
        "spp": ((int,), "spp"),
        "samples": ((int,), "spp"),  # the name of earlier releases
        "channels": ((list,), "channels"),
    },
}

#: Options whose scene values must be above 0.
POSITIVE = frozenset({"target_error", "max_spp", "max_time", "spp", "width"})


def _inside(p: Path, name: str, allow_outside: bool) -> str:
    """``name`` resolved against the scene's folder, which it must stay inside unless ``allow_outside``."""
    folder = p.resolve().parent
    target = (folder / name).resolve()
    if not allow_outside and not target.is_relative_to(folder):
        raise ParameterError(
            "scene", f"{p}: {name} lies outside the scene's folder {folder}; give --allow-outside-paths to allow it"
        )
    return str(target)


def load_scene(path: str, allow_outside: bool = False) -> dict[str, Any]:
    """The scene as render-envmap parameter values; the files it names resolved against its folder,
    which they must stay inside unless ``allow_outside``, and each named once."""
    p = Path(path)
    if not p.is_file():
        raise ParameterError("scene", f"{p}: no such file")
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError("scene", f"{p}: not valid TOML ({exc})") from None
    values: dict[str, Any] = {}
    for table, entries in data.items():
        if table not in SCHEMA:
            raise ParameterError("scene", f"{p}: unknown table [{table}]; known: {', '.join(SCHEMA)}")
        if not isinstance(entries, dict):
            raise ParameterError("scene", f"{p}: [{table}] must be a table")
        for key, value in entries.items():
            if key not in SCHEMA[table]:
                known = ", ".join(SCHEMA[table])
                raise ParameterError("scene", f"{p}: unknown key {table}.{key}; known in [{table}]: {known}")
            types, option = SCHEMA[table][key]
            if (isinstance(value, bool) and bool not in types) or not isinstance(value, types):
                names = " or ".join(t.__name__ for t in types)
                raise ParameterError("scene", f"{p}: {table}.{key} must be {names}, got {value!r}")
            if option in POSITIVE and isinstance(value, int | float) and not value > 0:
                raise ParameterError("scene", f"{p}: {table}.{key} must be above 0, got {value!r}")
            values[option] = value
    if "clouds" in values:
        files = values["clouds"]
        if not all(isinstance(f, str) for f in files):
            raise ParameterError("scene", f"{p}: clouds.files must be a list of file names")
        values["clouds"] = tuple(_inside(p, f, allow_outside) for f in files)
        twice = sorted({f for f in values["clouds"] if values["clouds"].count(f) > 1})
        if twice:
            raise ParameterError("scene", f"{p}: clouds.files names {Path(twice[0]).name} more than once")
    if "channels" in values:
        bad = [c for c in values["channels"] if c not in CHANNELS]
        if bad:
            raise ParameterError("scene", f"{p}: render.channels has unknown {bad}; known: {', '.join(CHANNELS)}")
        values["channels"] = ",".join(values["channels"])
    model = values.get("model")
    if isinstance(model, str) and model.lower().endswith((".onnx", ".npz")):
        values["model"] = _inside(p, model, allow_outside)
    return values


#: The values a scene may set, with their allowed choices where they are a choice.
CHOICES = {
    "forward_peak": ("delta", "exact"),
    "projection": ("latlong", "fisheye"),
    "fisheye_mapping": ("equidistant", "equisolid"),
    "ground": ("black", "lambert"),
}


def merge_scene(params: dict[str, Any], given: set[str], path: str, allow_outside: bool = False) -> dict[str, Any]:
    """``params`` (render-envmap's option values) with the scene file's values under those not ``given``
    on the command line. A sun given on the command line replaces the scene's, whichever way either
    gives it (angles, or a time and place)."""
    values = load_scene(path, allow_outside)
    if given & {"time_", "lat", "lon"}:
        for key in ("sun_elevation", "sun_azimuth"):
            values.pop(key, None)
    if given & {"sun_elevation", "sun_azimuth"}:
        for key in ("time_", "lat", "lon"):
            values.pop(key, None)
    merged = dict(params)
    merged.update({k: v for k, v in values.items() if k not in given})
    for key, choices in CHOICES.items():
        if merged.get(key) not in choices:
            raise ParameterError(key, f"must be one of {', '.join(choices)}, got {merged.get(key)!r}")
    return merged
