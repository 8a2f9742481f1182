"""Export a fitted model to ONNX (opset 18, dynamic batch, one file) and verify it with onnxruntime."""

from __future__ import annotations

import io
import json
import os
from typing import Any

import numpy as np

from skytool.errors import SkytoolError
from skytool.io.atomic import atomic_path
from skytool.neural.encoding import encode_torch
from skytool.neural.fit import build_torch
from skytool.neural.model import NeuralSkyModel

OPSET = 18
INPUT_NAME, OUTPUT_NAME = "inputs", "radiance"


def torch_module(model: NeuralSkyModel) -> Any:
    """A torch module mapping raw input rows (N, 8) to radiance (N, 3): encoding, MLP, output transform."""
    import torch

    mlp = build_torch(model.encoding, tuple(model.hidden), model.activation)
    linears = [m for m in mlp if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for layer, (w, b) in zip(linears, model.weights, strict=True):
            layer.weight.copy_(torch.from_numpy(np.asarray(w, dtype=np.float32)))
            layer.bias.copy_(torch.from_numpy(np.asarray(b, dtype=np.float32)))

    class SkyNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.mlp = mlp
            self.register_buffer("mean", torch.tensor(model.out_mean, dtype=torch.float32))
            self.register_buffer("std", torch.tensor(model.out_std, dtype=torch.float32))
            self.register_buffer("eps", torch.tensor(model.eps, dtype=torch.float32))

        def forward(self, raw: Any) -> Any:
            y = self.mlp(encode_torch(raw, model.encoding))
            return torch.exp(y * self.std + self.mean) - self.eps

    return SkyNet().eval()


def _export_proto(model: NeuralSkyModel) -> Any:
    import logging
    import warnings

    import onnx
    import torch

    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", category=FutureWarning, module="torch")
    warnings.filterwarnings("ignore", category=FutureWarning, module="copyreg")

    module = torch_module(model)
    example = torch.zeros((4, 8), dtype=torch.float32)
    example[:, 2] = 1.0
    example[:, 5] = 1.0
    batch = torch.export.Dim("batch", min=1)
    program = torch.onnx.export(
        module,
        (example,),
        input_names=[INPUT_NAME],
        output_names=[OUTPUT_NAME],
        opset_version=OPSET,
        dynamic_shapes={"raw": {0: batch}},
        external_data=False,
        dynamo=True,
        verbose=False,
    )
    proto = program.model_proto
    header = {k: v for k, v in model.header.items()}
    header.setdefault("kind", "sky-model")
    meta = {"skytool": json.dumps(header, sort_keys=True, default=str), "skytool_inputs": json.dumps(
        ["view_x", "view_y", "view_z", "sun_x", "sun_y", "sun_z", "turbidity", "albedo"])}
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


def edge_inputs(model: NeuralSkyModel, n_random: int = 4096, seed: int = 0) -> np.ndarray:
    """Random rows within the trained ranges plus edge cases: sun and view at the zenith and the
    horizon, view straight at the sun and at the antisolar point, the range ends."""
    from skytool.geometry.frames import direction_from_angles, sun_direction
    from skytool.neural.encoding import raw_inputs

    rng = np.random.default_rng(seed)
    ranges = model.header.get("input_ranges", {})
    e_lo, e_hi = ranges.get("sun_elevation_deg", [0.0, 90.0])
    t_lo, t_hi = ranges.get("turbidity", [3.0, 3.0])
    a_lo, a_hi = ranges.get("albedo", [0.3, 0.3])
    rows = []
    for _ in range(n_random // 64):
        e, az = rng.uniform(e_lo, e_hi), rng.uniform(0, 360)
        view = direction_from_angles(np.arccos(rng.uniform(0, 1, 64)), rng.uniform(0, 2 * np.pi, 64))
        rows.append(raw_inputs(view, sun_direction(e, az), rng.uniform(t_lo, t_hi), rng.uniform(a_lo, a_hi)))
    for e in (e_lo, e_hi):
        s = sun_direction(e, 90.0)
        anti = -s.copy()
        anti[2] = abs(anti[2])
        views = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0], s, anti, [0, -1.0, 1e-7]])
        views /= np.linalg.norm(views, axis=1, keepdims=True)
        for t in (t_lo, t_hi):
            for a in (a_lo, a_hi):
                rows.append(raw_inputs(views, s, t, a))
    return np.concatenate(rows)


def verify(proto_bytes: bytes, model: NeuralSkyModel) -> dict[str, float]:
    """onnxruntime against the torch module on random and edge inputs: the largest relative difference."""
    import torch

    from skytool.neural.runtime import OnnxEvaluator

    raw = edge_inputs(model)
    with torch.no_grad():
        ref = torch_module(model)(torch.from_numpy(raw)).numpy().astype(np.float64)
    got = OnnxEvaluator(proto_bytes)(raw).astype(np.float64)
    if not np.all(np.isfinite(got)):
        raise SkytoolError("the exported model returns NaN or Inf on edge inputs")
    scale = np.maximum(np.abs(ref), 1e-6 * np.max(np.abs(ref)))
    rel = np.abs(got - ref) / scale
    return {"max_rel_diff": float(rel.max()), "n_inputs": int(raw.shape[0])}


def export_onnx(model: NeuralSkyModel, path: str | os.PathLike[str], tolerance: float = 1e-5) -> dict[str, Any]:
    """Write ``path`` atomically after verifying the export; return the verification figures."""
    data = export_bytes(model)
    report = verify(data, model)
    report["bytes"] = len(data)
    if report["max_rel_diff"] > tolerance:
        raise SkytoolError(
            f"{path}: onnxruntime differs from torch by {report['max_rel_diff']:.3g} (tolerance {tolerance:g}); not written"
        )
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
    return report
