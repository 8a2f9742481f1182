"""Export a fitted model to ONNX (opset 18, dynamic batch, one file) and verify it with onnxruntime."""

from __future__ import annotations

import io
import json
import os
from typing import Any

import numpy as np

from skytool.errors import SkytoolError
from skytool.io.atomic import atomic_path
from skytool.neural.encoding import ENCODINGS, encode_torch, gamma_torch, sky_row
from skytool.neural.model import NeuralSkyModel

OPSET = 18
OUTPUT_NAME = "radiance"


def _linear(w: np.ndarray, b: np.ndarray | None) -> Any:
    import torch

    layer = torch.nn.Linear(w.shape[1], w.shape[0], bias=b is not None)
    with torch.no_grad():
        layer.weight.copy_(torch.from_numpy(np.asarray(w, dtype=np.float32)))
        if b is not None:
            layer.bias.copy_(torch.from_numpy(np.asarray(b, dtype=np.float32)))
    return layer


_ACTIVATIONS = {"silu": "SiLU", "tanh": "Tanh", "relu": "ReLU"}


def torch_module(model: NeuralSkyModel) -> Any:
    """The reference torch module: ``view`` (N, 3) and ``sky`` (1, 5) to radiance (N, 3), written
    plainly (the shared encoding, then the layers as trained, then the output transform)."""
    import torch

    act = getattr(torch.nn, _ACTIVATIONS[model.activation])
    layers: list[Any] = []
    for i, (w, b) in enumerate(model.weights):
        layers += ([act()] if i else []) + [_linear(w, b)]

    class ReferenceSkyNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.mlp = torch.nn.Sequential(*layers)
            self.register_buffer("mean", torch.tensor(model.out_mean, dtype=torch.float32))
            self.register_buffer("std", torch.tensor(model.out_std, dtype=torch.float32))
            self.register_buffer("eps", torch.tensor(model.eps, dtype=torch.float32))

        def forward(self, view: Any, sky: Any) -> Any:
            f_view, f_sky = encode_torch(view, sky, model.encoding)
            f = torch.cat([f_view, f_sky.expand(f_view.shape[0], -1)], dim=1)
            return torch.relu(torch.exp(self.mlp(f) * self.std + self.mean) - self.eps)  # type: ignore[operator]

    return ReferenceSkyNet().eval()


def fast_module(model: NeuralSkyModel) -> Any:
    """The module that is exported: the same function, arranged for onnxruntime.

    The sky-state features and the first layer's bias become one (1, H) row, added inside the first
    Gemm; the feature scale 1/pi of gamma is folded into the first layer's weights, and the output
    standardisation into the last layer's, so no per-pixel operation is spent on constants.
    """
    import torch

    act = getattr(torch.nn, _ACTIVATIONS[model.activation])
    n_view = ENCODINGS[model.encoding][0]
    w0, b0 = (np.asarray(a, dtype=np.float64) for a in model.weights[0])
    w_view = w0[:, :n_view].copy()
    w_view[:, 3] /= np.pi  # gamma / pi
    w_sky = w0[:, n_view:]
    w_last, b_last = (np.asarray(a, dtype=np.float64) for a in model.weights[-1])
    w_last = w_last * model.out_std[:, None]
    b_last = b_last * model.out_std + model.out_mean
    rest: list[Any] = []
    for w, b in model.weights[1:-1]:
        rest += [act(), _linear(w, b)]
    if len(model.weights) > 1:
        rest.append(act())
    single = len(model.weights) == 1

    class FastSkyNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("w_view_t", torch.tensor(w_view.T, dtype=torch.float32))
            self.register_buffer("w_sky_t", torch.tensor(w_sky.T, dtype=torch.float32))
            self.register_buffer("b0", torch.tensor(b0[None, :], dtype=torch.float32))
            self.rest = torch.nn.Sequential(*rest)
            self.register_buffer("w_last_t", torch.tensor(w_last.T, dtype=torch.float32))
            self.register_buffer("b_last", torch.tensor(b_last[None, :], dtype=torch.float32))
            self.register_buffer("eps", torch.tensor(model.eps, dtype=torch.float32))
            self.register_buffer("mean", torch.tensor(model.out_mean, dtype=torch.float32))
            self.register_buffer("std", torch.tensor(model.out_std, dtype=torch.float32))

        def forward(self, view: Any, sky: Any) -> Any:
            sun = sky[:, 0:3]
            zero = torch.zeros_like(sun[:, 0:1])
            columns = [sun, torch.cat([sun[:, 0:2], zero], dim=1)]
            if model.encoding == "capture":
                columns.append(torch.cat([sun[:, 1:2], -sun[:, 0:1], zero], dim=1))
            products = view @ torch.cat(columns, dim=0).transpose(0, 1)
            vz = view[:, 2:3]
            cg = torch.clamp(products[:, 0:1], -1.0, 1.0)
            feats = [vz, torch.sqrt(torch.relu(vz)), cg, gamma_torch(view, sun), products[:, 1:2]]
            elevation = torch.asin(torch.clamp(sun[:, 2:3], -1.0, 1.0)) / float(np.pi / 2)
            if model.encoding == "analytic":
                state = torch.cat([elevation, (sky[:, 3:4] - 5.5) / 4.5, 2.0 * sky[:, 4:5] - 1.0], dim=1)
            else:
                feats += [products[:, 2:3], view[:, 0:2]]
                state = elevation
            w_sky_t: Any = self.w_sky_t
            w_view_t: Any = self.w_view_t
            bias = state @ w_sky_t + self.b0  # (1, H): once per call
            h = torch.addmm(bias, torch.cat(feats, dim=1), w_view_t)
            if single:
                return torch.relu(torch.exp(h * self.std + self.mean) - self.eps)  # type: ignore[operator]
            w_last_t: Any = self.w_last_t
            b_last: Any = self.b_last
            return torch.relu(torch.exp(torch.addmm(b_last, self.rest(h), w_last_t)) - self.eps)  # type: ignore[operator]

    return FastSkyNet().eval()


def _export_proto(model: NeuralSkyModel) -> Any:
    import logging
    import warnings

    import onnx
    import torch

    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", category=FutureWarning, module="torch")
    warnings.filterwarnings("ignore", category=FutureWarning, module="copyreg")

    module = fast_module(model)
    view = torch.zeros((4, 3), dtype=torch.float32)
    view[:, 2] = 1.0
    sky = torch.tensor([[0.0, 0.6, 0.8, 3.0, 0.3]], dtype=torch.float32)
    batch = torch.export.Dim("batch", min=1)
    program = torch.onnx.export(
        module,
        (view, sky),
        input_names=["view", "sky"],
        output_names=[OUTPUT_NAME],
        opset_version=OPSET,
        dynamic_shapes={"view": {0: batch}, "sky": None},
        external_data=False,
        dynamo=True,
        verbose=False,
    )
    if program is None:
        raise SkytoolError("torch.onnx.export returned no program")
    proto = program.model_proto
    header = {k: v for k, v in model.header.items()}
    header.setdefault("kind", "sky-model")
    meta = {
        "skytool": json.dumps(header, sort_keys=True, default=str),
        "skytool_inputs": "view: (N, 3) unit view directions, ENU; sky: (1, 5) sun_x, sun_y, sun_z, turbidity, albedo",
    }
    for key, value in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto)
    return proto


def export_bytes(model: NeuralSkyModel) -> bytes:
    proto = _export_proto(model)
    buf = io.BytesIO()
    buf.write(proto.SerializeToString())
    return buf.getvalue()


def edge_inputs(model: NeuralSkyModel, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(view, sky) pairs: random views under random sky states within the trained ranges, plus edge
    cases: sun at both ends of its range, views at the zenith and the horizon, straight at the sun and
    at the antisolar point, turbidity and albedo at the ends of their ranges."""
    from skytool.geometry.frames import direction_from_angles, sun_direction

    rng = np.random.default_rng(seed)
    ranges = model.header.get("input_ranges", {})
    e_lo, e_hi = ranges.get("sun_elevation_deg", [0.0, 90.0])
    t_lo, t_hi = ranges.get("turbidity", [3.0, 3.0])
    a_lo, a_hi = ranges.get("albedo", [0.3, 0.3])
    pairs = []
    for _ in range(32):
        e, az = rng.uniform(e_lo, e_hi), rng.uniform(0, 360)
        view = direction_from_angles(np.arccos(rng.uniform(0, 1, 128)), rng.uniform(0, 2 * np.pi, 128))
        pairs.append((view, sky_row(sun_direction(e, az), rng.uniform(t_lo, t_hi), rng.uniform(a_lo, a_hi))))
    for e in (e_lo, e_hi):
        s = sun_direction(e, 90.0)
        anti = -s.copy()
        anti[2] = abs(anti[2])
        views = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0], s, anti, [0, -1.0, 1e-7]])
        views /= np.linalg.norm(views, axis=1, keepdims=True)
        for t in (t_lo, t_hi):
            for a in (a_lo, a_hi):
                pairs.append((views, sky_row(s, t, a)))
    return pairs


def verify(proto_bytes: bytes, model: NeuralSkyModel) -> dict[str, float]:
    """onnxruntime (float32) against the torch model on random and edge inputs.

    ``max_rel_diff`` is the largest relative difference from the torch reference module evaluated in
    float64, i.e. from the model's exact function; the reference is written plainly from the shared
    encoding, not in the exported arrangement, so the check covers the folded layers too.
    ``max_rel_diff_torch_float32`` compares with the exported torch module run in float32: two float32
    implementations, each with its own rounding, so it is reported but not required. Differences are
    relative to max(|L|, eps), eps being the offset of the model's log transform.
    """
    import torch

    from skytool.neural.runtime import OnnxEvaluator

    exported, reference = fast_module(model), torch_module(model).double()
    session = OnnxEvaluator(proto_bytes)
    worst = {"max_rel_diff": 0.0, "max_rel_diff_torch_float32": 0.0}
    count = 0
    for view, sky in edge_inputs(model):
        got = session(view, sky).astype(np.float64)
        if not np.all(np.isfinite(got)):
            raise SkytoolError("the exported model returns NaN or Inf on edge inputs")
        with torch.no_grad():
            exact = reference(torch.from_numpy(view).double(), torch.from_numpy(sky).double()).numpy()
            f32 = exported(torch.from_numpy(view.astype(np.float32)), torch.from_numpy(sky)).numpy().astype(np.float64)
        for key, ref in (("max_rel_diff", exact), ("max_rel_diff_torch_float32", f32)):
            scale = np.maximum(np.abs(ref), model.eps)  # below eps the log-radiance model has no resolution
            worst[key] = max(worst[key], float(np.max(np.abs(got - ref) / scale)))
        count += view.shape[0]
    return {**worst, "n_inputs": count}


def export_onnx(model: NeuralSkyModel, path: str | os.PathLike[str], tolerance: float = 1e-5) -> dict[str, Any]:
    """Write ``path`` atomically after verifying the export; return the verification figures."""
    data = export_bytes(model)
    report = verify(data, model)
    report["bytes"] = len(data)
    if report["max_rel_diff"] > tolerance:
        raise SkytoolError(
            f"{path}: onnxruntime differs from the torch model by {report['max_rel_diff']:.3g} "
            f"(tolerance {tolerance:g}); not written"
        )
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
    return report
