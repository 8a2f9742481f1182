"""Evaluating a neural sky model inside ``render-envmap``: onnxruntime (or numpy) in CPU-sized batches."""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from skytool.errors import ArtefactError, ParameterError
from skytool.io.metadata import check_header
from skytool.neural.encoding import sky_row
from skytool.neural.session import OnnxEvaluator
from skytool.sky.colour import KM


def read_onnx_header(path: str, session: OnnxEvaluator | None = None) -> dict[str, Any]:
    """skytool's header, as ``export-onnx`` stored it in the model's metadata_props, read through
    onnxruntime (``session``, or one opened here); a foreign kind or a schema this skytool does not
    read is refused."""
    props = (session or OnnxEvaluator(path)).metadata()
    if "skytool" not in props:
        raise ArtefactError(f"{path}: an ONNX model without skytool metadata; export it with skytool export-onnx")
    try:
        header = json.loads(props["skytool"])
    except json.JSONDecodeError:
        raise ArtefactError(f"{path}: malformed skytool metadata") from None
    if not isinstance(header, dict):
        raise ArtefactError(f"{path}: malformed skytool metadata")
    check_header(header, path, "sky-model")
    return dict(header)


class NeuralSky:
    """A neural sky model for one sun state, as the envmap renderer uses it.

    Parameters
    ----------
    evaluate
        Maps views (N, 3) and a sky state (1, 5) to radiance (N, 3).
    header
        The model's header: source, units and the trained input ranges.
    """

    name = "neural"

    def __init__(
        self,
        evaluate: Any,
        header: dict[str, Any],
        *,
        turbidity: float,
        albedo: float,
        sun_elevation_deg: float,
        sun_azimuth_deg: float,
        allow_extrapolation: bool = False,
        path: str = "",
    ) -> None:
        self.evaluate = evaluate
        self.header = header
        self.path = path
        source = header.get("source", {})
        self.captured = source.get("type") == "captures"
        self.units = str(header.get("units", "unknown"))
        self.turbidity = float(turbidity)
        self.albedo = float(albedo)
        # A model of an analytic sky has its disc: in the common quantity, or for a Preetham model fitted
        # before the units were unified (its pixels in kcd m-2), converted to those.
        legacy_kcd = self.units.startswith("kcd")
        self.solar_scale = None if self.captured else (KM / 1000.0 if legacy_kcd else 1.0)
        values = {"sun_elevation_deg": sun_elevation_deg, "sun_azimuth_deg": sun_azimuth_deg}
        if not self.captured:
            values.update(turbidity=turbidity, albedo=albedo)
        check_ranges(header.get("input_ranges", {}), values, allow_extrapolation, path)

    def params(self) -> dict[str, Any]:
        out: dict[str, Any] = {"model": "neural", "file": self.path, "source": self.header.get("source", {})}
        out["hidden"] = self.header.get("hidden")
        if not self.captured:
            out.update(turbidity=self.turbidity, albedo=self.albedo)
        return out

    def radiance_directions(self, view: np.ndarray, sun_dir: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Radiance (N, 3) of view directions (N, 3) for the sun direction (3,), into ``out`` if given."""
        sky = sky_row(sun_dir, self.turbidity, self.albedo)
        if out is not None and isinstance(self.evaluate, OnnxEvaluator):
            return self.evaluate(view, sky, out=out)
        result = np.asarray(self.evaluate(view, sky))
        if out is not None:
            out[...] = result
            return out
        return result


_OPTION = {"sun_elevation_deg": "sun_elevation", "sun_azimuth_deg": "sun_azimuth"}


def check_ranges(ranges: dict[str, list[float]], values: dict[str, float], allow: bool, path: str) -> None:
    """Refuse (or, with ``allow``, warn about) inputs outside the ranges the model was trained on."""
    for key, value in values.items():
        if key not in ranges:
            continue
        lo, hi = ranges[key]
        if lo - 1e-9 <= value <= hi + 1e-9:
            continue
        message = f"{value:g} is outside the trained range [{lo:g}, {hi:g}] of {Path(path).name or 'the model'}"
        if not allow:
            raise ParameterError(_OPTION.get(key, key), message + "; pass --allow-extrapolation to evaluate anyway")
        warnings.warn(f"extrapolating: {key} {message}", stacklevel=2)


class NeuralSource:
    """A neural sky model file opened once (onnxruntime session), giving a :class:`NeuralSky` per sun."""

    def __init__(self, path: str) -> None:
        p = Path(path)
        if not p.is_file():
            raise ArtefactError(f"{p}: no such file")
        self.path = str(p)
        if p.suffix.lower() == ".onnx":
            self.evaluate: Any = OnnxEvaluator(str(p))
            self.header = read_onnx_header(str(p), self.evaluate)
        elif p.suffix.lower() == ".npz":
            # the torch model and its export load only for a .npz (an .onnx needs onnxruntime alone)
            from skytool.neural.export import export_bytes
            from skytool.neural.model import load_model

            model = load_model(p)
            self.header = model.header
            self.evaluate = OnnxEvaluator(export_bytes(model))
        else:
            raise ArtefactError(f"{p}: a neural sky model is a .onnx or .npz file")

    def sky(
        self,
        *,
        turbidity: float,
        albedo: float,
        sun_elevation_deg: float,
        sun_azimuth_deg: float,
        allow_extrapolation: bool = False,
    ) -> NeuralSky:
        return NeuralSky(
            self.evaluate,
            self.header,
            turbidity=turbidity,
            albedo=albedo,
            sun_elevation_deg=sun_elevation_deg,
            sun_azimuth_deg=sun_azimuth_deg,
            allow_extrapolation=allow_extrapolation,
            path=self.path,
        )


def neural_sky_source(
    model: str, turbidity: float, albedo: float, allow_extrapolation: bool = False
) -> Callable[[Any], Any]:
    """``sun -> sky``: the neural model file ``model`` (.onnx or .npz) at each sun position, with the
    given turbidity and albedo (refused outside its trained ranges unless ``allow_extrapolation``)."""
    if not Path(model).is_file():
        raise ParameterError("model", f"{model}: no such file")
    neural = NeuralSource(model)

    def sky(sun: Any) -> Any:
        return neural.sky(
            turbidity=turbidity,
            albedo=albedo,
            sun_elevation_deg=sun.elevation_deg,
            sun_azimuth_deg=sun.azimuth_deg,
            allow_extrapolation=allow_extrapolation,
        )

    return sky
