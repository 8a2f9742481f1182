"""Evaluating a neural sky model inside ``render-envmap``: onnxruntime (or numpy) in CPU-sized batches."""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from skytool.errors import ArtefactError, ParameterError
from skytool.neural.encoding import sky_row
from skytool.neural.model import NeuralSkyModel, load_model
from skytool.sky.colour import KM

#: Rows per onnxruntime call: about twice as fast on 2 cores as one call over a whole envmap.
BATCH_ROWS = 65536


class OnnxEvaluator:
    """An onnxruntime session over an exported model: inputs ``view`` (N, 3) and ``sky`` (1, 5), output
    ``radiance`` (N, 3).

    Large inputs run as blocks of :data:`BATCH_ROWS` rows, one single-threaded ``run`` per block on a
    pool of ``threads`` (onnxruntime releases the GIL and a session may run concurrently). On 2 cores
    this took 0.75 of the time of onnxruntime's own intra-op threads over the same blocks: the graph is
    a chain of light element-wise kernels, and splitting each of them over threads costs more than it
    gains. Each block writes its own rows, so the result does not depend on the thread count.
    """

    def __init__(self, model_bytes_or_path: bytes | str, threads: int | None = None) -> None:
        import onnxruntime as ort

        self.threads = max(1, threads or os.cpu_count() or 1)
        self._pool: ThreadPoolExecutor | None = None
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        opts.add_session_config_entry("session.set_denormal_as_zero", "1")  # denormals stall x86 cores
        try:
            self.session = ort.InferenceSession(model_bytes_or_path, opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            where = model_bytes_or_path if isinstance(model_bytes_or_path, str) else "model"
            raise ArtefactError(f"{where}: not a loadable ONNX model ({' '.join(str(exc).split())[:200]})") from None
        names = [i.name for i in self.session.get_inputs()]
        if names != ["view", "sky"]:
            raise ArtefactError(
                f"{model_bytes_or_path if isinstance(model_bytes_or_path, str) else 'model'}: "
                f"expected inputs view and sky, found {', '.join(names)}"
            )

    def __call__(self, view: np.ndarray, sky: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Radiance (N, 3) float32; ``out``, a float32 (N, 3) array, receives it without a copy."""
        view = np.ascontiguousarray(view, dtype=np.float32)
        sky = np.ascontiguousarray(sky, dtype=np.float32)
        if out is None:
            out = np.empty((view.shape[0], 3), dtype=np.float32)
        elif out.shape != (view.shape[0], 3) or out.dtype != np.float32:
            raise ValueError(f"out must be float32 ({view.shape[0]}, 3), got {out.dtype} {out.shape}")
        if sky.shape[0] == 1:
            n = view.shape[0]
            rows = max(1024, min(BATCH_ROWS, -(-n // self.threads)))
            blocks = [slice(a, min(a + rows, n)) for a in range(0, n, rows)]

            def run(block: slice) -> None:
                out[block] = self.session.run(None, {"view": view[block], "sky": sky})[0]

            if len(blocks) <= 1 or self.threads == 1:
                for block in blocks:
                    run(block)
            else:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="skytool-onnx")
                for future in [self._pool.submit(run, b) for b in blocks]:
                    future.result()
        else:  # one sky state per row: evaluate each state's rows together
            states, inverse = np.unique(sky, axis=0, return_inverse=True)
            for k, state in enumerate(states):
                rows = np.nonzero(inverse.reshape(-1) == k)[0]
                out[rows] = self(view[rows], state[None, :])
        return out


def read_onnx_header(path: str) -> dict[str, Any]:
    """skytool's header, as ``export-onnx`` stored it in the model's metadata_props."""
    import json

    import onnx

    try:
        proto = onnx.load(path, load_external_data=False)
    except Exception as exc:
        raise ArtefactError(f"{path}: not a readable ONNX file ({' '.join(str(exc).split())[:160]})") from None
    props = {p.key: p.value for p in proto.metadata_props}
    if "skytool" not in props:
        raise ArtefactError(f"{path}: an ONNX model without skytool metadata; export it with skytool export-onnx")
    try:
        header = json.loads(props["skytool"])
    except json.JSONDecodeError:
        raise ArtefactError(f"{path}: malformed skytool metadata") from None
    if header.get("kind") != "sky-model":
        raise ArtefactError(f"{path}: is a skytool {header.get('kind')}, expected a sky-model")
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
        analytic_model = source.get("model")
        self.solar_scale = None if self.captured else (KM / 1000.0 if analytic_model == "preetham" else 1.0)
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
            self.header = read_onnx_header(str(p))
            self.evaluate: Any = OnnxEvaluator(str(p))
        elif p.suffix.lower() == ".npz":
            model = load_model(p)
            self.header = model.header
            self.evaluate = OnnxEvaluator(onnx_bytes(model))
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


def onnx_bytes(model: NeuralSkyModel) -> bytes:
    """The model exported to ONNX in memory (torch is imported only here)."""
    from skytool.neural.export import export_bytes

    return export_bytes(model)
