"""Export a fitted model to ONNX (opset 18, dynamic batch, one file) and verify it with onnxruntime."""

from __future__ import annotations

import io
import json
import os
from typing import Any

import numpy as np

from skytool.errors import SkytoolError
from skytool.io.atomic import atomic_path
from skytool.neural.encoding import ENCODINGS, encode_torch, sky_row
from skytool.neural.fit import build_torch
from skytool.neural.model import NeuralSkyModel

OPSET = 18
OUTPUT_NAME = "radiance"


def torch_module(model: NeuralSkyModel) -> Any:
    """The reference torch module: ``view`` (N, 3) and ``sky`` (1, 5) to radiance (N, 3), written
    plainly (the shared encoding, then the network as trained, then the output transform)."""
    import torch

    mlp = build_torch(model.encoding, tuple(model.hidden), model.activation)
    linears = [m for m in mlp if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for layer, (w, b) in zip(linears, model.weights, strict=True):
            layer.weight.copy_(torch.from_numpy(np.asarray(w, dtype=np.float32)))
            layer.bias.copy_(torch.from_numpy(np.asarray(b, dtype=np.float32)))

    class ReferenceSkyNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.mlp = mlp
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

    * Feature-major layout: every per-pixel quantity is a row (1, N) or a block (K, N), and the layers
      are ``W @ H``. onnxruntime broadcasts over short inner dimensions slowly (a (N, 1) by scalar
      multiply took 35 times as long as the same on (N,)), and long contiguous rows avoid that.
    * The view's components and its products with the sun are one matrix product (k, 3) x (3, N).
    * The sky-state features and the first bias become one (H, 1) column, computed once per call.
    * Constant scales are folded into weights: 2/pi of gamma = 2 asin(|v - s| / 2) into the first
      layer, the output standardisation into the last.
    """
    import torch

    activation: Any = {"silu": torch.nn.functional.silu, "tanh": torch.tanh, "relu": torch.relu}[model.activation]
    n_view = ENCODINGS[model.encoding][0]
    capture = model.encoding == "capture"
    w0, b0 = (np.asarray(a, dtype=np.float64) for a in model.weights[0])
    w_view = w0[:, :n_view].copy()
    w_view[:, 3] *= 2.0 / np.pi
    w_last, b_last = (np.asarray(a, dtype=np.float64) for a in model.weights[-1])
    if len(model.weights) == 1:  # no hidden layer: the first layer is the last
        w_view = w_view * model.out_std[:, None]
        w_sky = w0[:, n_view:] * model.out_std[:, None]
        b0 = b0 * model.out_std + model.out_mean
    else:
        w_sky = w0[:, n_view:]
        w_last = w_last * model.out_std[:, None]
        b_last = b_last * model.out_std + model.out_mean
    hidden = [(np.asarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64)) for w, b in model.weights[1:-1]]

    def f32(a: np.ndarray) -> Any:
        return torch.tensor(np.asarray(a), dtype=torch.float32)

    class FastSkyNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("axes", f32(np.eye(3)))
            self.register_buffer("w_view", f32(w_view))
            self.register_buffer("w_sky", f32(w_sky))
            self.register_buffer("b_first", f32(b0[:, None]))
            for i, (w, b) in enumerate(hidden):
                self.register_buffer(f"w_hidden{i}", f32(w))
                self.register_buffer(f"b_hidden{i}", f32(b[:, None]))
            self.register_buffer("w_last", f32(w_last))
            self.register_buffer("b_last", f32(b_last[:, None]))
            self.register_buffer("eps", f32(np.asarray(model.eps)[:, None]))

        def forward(self, view: Any, sky: Any) -> Any:
            sun = sky[:, 0:3]
            zero = torch.zeros_like(sun[:, 0:1])
            rows = [self.axes, sun, torch.cat([sun[:, 0:2], zero], dim=1)]
            if capture:
                rows.append(torch.cat([sun[:, 1:2], -sun[:, 0:1], zero], dim=1))
            p = torch.cat(rows, dim=0) @ view.transpose(0, 1)  # vx, vy, vz, cos gamma, hdot[, hcross]
            d = p[0:3] - sun.transpose(0, 1)
            half = torch.sqrt(torch.sum(d * d, dim=0, keepdim=True)) * 0.5
            vz = p[2:3]
            feats = [
                vz,
                torch.sqrt(torch.relu(vz)),
                torch.clamp(p[3:4], -1.0, 1.0),
                torch.asin(torch.clamp(half, max=1.0)),
                p[4:5],
            ]
            elevation = torch.asin(torch.clamp(sun[:, 2:3], -1.0, 1.0)) / float(np.pi / 2)
            if capture:
                feats += [p[5:6], p[0:2]]
                state = elevation
            else:
                state = torch.cat([elevation, (sky[:, 3:4] - 5.5) / 4.5, 2.0 * sky[:, 4:5] - 1.0], dim=1)
            w_sky_: Any = self.w_sky
            w_view_: Any = self.w_view
            h = w_view_ @ torch.cat(feats, dim=0) + (w_sky_ @ state.transpose(0, 1) + self.b_first)
            if len(model.weights) > 1:
                for i in range(len(hidden)):
                    w_h: Any = getattr(self, f"w_hidden{i}")
                    h = w_h @ activation(h) + getattr(self, f"b_hidden{i}")
                w_last_: Any = self.w_last
                h = w_last_ @ activation(h) + self.b_last
            return torch.relu(torch.exp(h) - self.eps).transpose(0, 1)  # type: ignore[operator]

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
