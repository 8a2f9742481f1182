"""Analytic clear-sky models, the solar disc and the ground, behind one dispatcher."""

from __future__ import annotations

from pathlib import PurePath
from typing import Any, Protocol

import numpy as np

from skytool.errors import ParameterError
from skytool.sky.hosek_wilkie2012 import HosekWilkie2012
from skytool.sky.preetham1999 import Preetham1999


class _SkyState(Protocol):
    """What every sky model for one sun state records and offers the renderer."""

    @property
    def name(self) -> str: ...

    @property
    def units(self) -> str: ...

    @property
    def turbidity(self) -> float: ...

    @property
    def albedo(self) -> float: ...

    @property
    def solar_scale(self) -> float | None:
        """Model units per Hosek radiometric unit, for the solar disc (None: no disc)."""
        ...

    def params(self) -> dict[str, Any]:
        """The model's name and parameters, as recorded in the artefacts."""
        ...


class SkyModel(_SkyState, Protocol):
    """A clear-sky model for one sun state: linear sRGB radiance of view directions above the horizon."""

    def radiance(self, cos_theta: np.ndarray | float, cos_gamma: np.ndarray | float) -> np.ndarray:
        """(..., 3) radiance for view zenith cosines and view-sun cosines (broadcast)."""
        ...


class DirectionalSky(_SkyState, Protocol):
    """A sky model of whole view directions (the neural sky): radiance (N, 3) of unit vectors (N, 3)."""

    def radiance_directions(self, view: np.ndarray, sun_dir: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Radiance (N, 3) of views (N, 3); written into ``out`` (N, 3) float32 when it is given."""
        ...


Sky = SkyModel | DirectionalSky


def _hosek(turbidity: float, albedo: float, sun_elevation_deg: float) -> SkyModel:
    return HosekWilkie2012(turbidity, albedo, sun_elevation_deg)


def _preetham(turbidity: float, albedo: float, sun_elevation_deg: float) -> SkyModel:
    return Preetham1999(turbidity, sun_elevation_deg, albedo=albedo)


SKY_MODELS = {"hosek": _hosek, "preetham": _preetham}


def make_sky(model: str, *, turbidity: float, albedo: float, sun_elevation_deg: float) -> SkyModel:
    """The analytic sky ``model`` (one of :data:`SKY_MODELS`) for one sun state."""
    try:
        factory = SKY_MODELS[model]
    except KeyError:
        raise ParameterError("model", f"must be one of {', '.join(SKY_MODELS)}, got {model!r}") from None
    return factory(turbidity, albedo, sun_elevation_deg)


#: The suffixes of neural sky model files that ``--model`` takes beside the analytic model names.
MODEL_SUFFIXES = (".onnx", ".npz")


def model_kind(model: str) -> str:
    """``analytic`` for a name of :data:`SKY_MODELS`, ``neural`` for a .onnx or .npz file name; anything
    else (a photo, a misspelt name or suffix) is refused with what ``--model`` takes."""
    if model in SKY_MODELS:
        return "analytic"
    suffix = PurePath(model).suffix.lower()
    if suffix in MODEL_SUFFIXES:
        return "neural"
    what = f"a {suffix} file is not a sky model" if suffix else "not a model name"
    raise ParameterError(
        "model", f"{model}: {what}; give {', '.join(SKY_MODELS)}, or a neural model file (.onnx or .npz)"
    )


def analytic_sky_source(model: str, turbidity: float, albedo: float) -> Any:
    """``sun -> sky``: the analytic ``model`` with the given turbidity and albedo at each sun position."""
    return lambda sun: make_sky(model, turbidity=turbidity, albedo=albedo, sun_elevation_deg=sun.elevation_deg)


class _Scaled:
    """A sky whose dome radiance is times ``sky_scale`` and whose sun is times ``sun_scale`` (the
    peers' sky and sun intensity options); everything else is the wrapped model's."""

    def __init__(self, sky: Any, sky_scale: float, sun_scale: float, sun_size_deg: float | None = None) -> None:
        self._sky = sky
        self.sky_scale = float(sky_scale)
        self.sun_scale = float(sun_scale)
        self.sun_size_deg = sun_size_deg
        self.sun_radius_rad = None if sun_size_deg is None else float(np.radians(sun_size_deg) / 2.0)
        base = getattr(sky, "solar_scale", None)
        self.solar_scale = None if base is None else base * self.sun_scale

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sky, name)

    def params(self) -> dict[str, Any]:
        out = {**self._sky.params(), "sky_scale": self.sky_scale, "sun_scale": self.sun_scale}
        if self.sun_size_deg is not None:
            out["sun_size_deg"] = self.sun_size_deg
        return out


class _ScaledAnalytic(_Scaled):
    def radiance(self, cos_theta: np.ndarray | float, cos_gamma: np.ndarray | float) -> np.ndarray:
        return np.asarray(self._sky.radiance(cos_theta, cos_gamma)) * self.sky_scale


class _ScaledDirectional(_Scaled):
    def radiance_directions(self, view: np.ndarray, sun_dir: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        result = self._sky.radiance_directions(view, sun_dir, out=out)
        result *= np.float32(self.sky_scale) if result.dtype == np.float32 else self.sky_scale
        return result


#: The widest ``--sun-size`` [deg of angular diameter]: a disc this big still fits the pixel-splatting
#: and the sun's light on clouds as a direction.
MAX_SUN_SIZE_DEG = 20.0


def check_scales(sky_scale: float, sun_scale: float, sun_size_deg: float | None = None) -> None:
    for name, value in (("sky_scale", sky_scale), ("sun_scale", sun_scale)):
        if not (np.isfinite(value) and value >= 0.0):
            raise ParameterError(name, f"must be a finite number >= 0, got {value}")
    if sun_size_deg is not None and not (np.isfinite(sun_size_deg) and 0.0 < sun_size_deg <= MAX_SUN_SIZE_DEG):
        raise ParameterError(
            "sun_size", f"must be an angular diameter in (0, {MAX_SUN_SIZE_DEG:g}] deg, got {sun_size_deg}"
        )


def scaled_sky(sky: Any, sky_scale: float = 1.0, sun_scale: float = 1.0, sun_size_deg: float | None = None) -> Any:
    """``sky`` with its dome times ``sky_scale``, its solar disc (and the sunlight on clouds and ground)
    times ``sun_scale``, and its disc drawn ``sun_size_deg`` across with the same irradiance; the model
    itself when nothing changes."""
    check_scales(sky_scale, sun_scale, sun_size_deg)
    if sky_scale == 1.0 and sun_scale == 1.0 and sun_size_deg is None:
        return sky
    kind = _ScaledDirectional if getattr(sky, "radiance_directions", None) is not None else _ScaledAnalytic
    return kind(sky, sky_scale, sun_scale, sun_size_deg)
