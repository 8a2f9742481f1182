"""Export a fitted model to ONNX (opset 18, dynamic batch, one file) and verify it with onnxruntime."""

from __future__ import annotations

import io
import json
import os
from typing import Any

import numpy as np

from skytool.errors import SkytoolError
from skytool.geometry.frames import direction_from_angles, sun_direction
from skytool.io.atomic import atomic_path
from skytool.neural.encoding import ENCODINGS, encode_torch, sky_row
from skytool.neural.fit import build_torch, linear_layers
from skytool.neural.model import NeuralSkyModel, unpack_pixel_net
from skytool.neural.session import OnnxEvaluator

OPSET = 18
OUTPUT_NAME = "radiance"


def torch_module(model: NeuralSkyModel) -> Any:
    """The reference torch module: ``view`` (N, 3) and ``sky`` (1, 5) to radiance (N, 3), written
    plainly (the shared encoding, then the network as trained, then the output transform)."""
    import torch

    mlp = build_torch(model.encoding, tuple(model.hidden), model.activation, model.architecture, model.pixel_hidden)
    linears = linear_layers(mlp)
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


def _fast_features(view: Any, sky: Any, capture: bool) -> tuple[Any, Any, Any]:
    """The encoding rearranged for onnxruntime.

    Returns ``base`` (5, N) = [vx, vy, vz, sqrt(max(vz, 0)), asin(|v - s| / 2)], the basis (Fv, 5)
    that gives the encoding's view features as ``basis @ base`` (every feature but two is linear in the
    view, so its coefficients depend on the sun alone), and the sky-state features (1, Fs). The basis
    is folded into the first layer's weights once per call, so the per-pixel work is this short chain
    and one (H, 5) x (5, N) product. The clamp of cos gamma to [-1, 1] is left out: for unit vectors
    it moves cos gamma by a rounding error, not more.
    """
    import torch

    sun = sky[:, 0:3]
    sx, sy, sz = sun[:, 0:1], sun[:, 1:2], sun[:, 2:3]
    zero, one = torch.zeros_like(sx), torch.ones_like(sx)
    rows = [
        torch.cat([zero, zero, one, zero, zero], dim=1),  # cos theta
        torch.cat([zero, zero, zero, one, zero], dim=1),  # sqrt(max(cos theta, 0))
        torch.cat([sx, sy, sz, zero, zero], dim=1),  # cos gamma
        torch.cat([zero, zero, zero, zero, one * float(2.0 / np.pi)], dim=1),  # gamma / pi
        torch.cat([sx, sy, zero, zero, zero], dim=1),  # horizontal view . sun
    ]
    if capture:
        rows += [
            torch.cat([sy, -sx, zero, zero, zero], dim=1),  # horizontal cross term
            torch.cat([one, zero, zero, zero, zero], dim=1),  # vx
            torch.cat([zero, one, zero, zero, zero], dim=1),  # vy
        ]
    basis = torch.cat(rows, dim=0)
    # (3, N) as a product, not a Transpose: onnxruntime's layout optimiser pushes a Transpose through
    # the element-wise ops that follow, back into (N, 3) with (1, 3) broadcasts, 10x slower here.
    v = (torch.cat([torch.eye(3, dtype=view.dtype), sun], dim=0) @ view.transpose(0, 1))[0:3]
    d = v - sun.transpose(0, 1)
    d2 = d * d
    half = torch.sqrt(d2[0:1] + d2[1:2] + d2[2:3]) * 0.5
    base = torch.cat([v, torch.sqrt(torch.relu(v[2:3])), torch.asin(torch.clamp(half, max=1.0))], dim=0)
    elevation = torch.asin(torch.clamp(sz, -1.0, 1.0)) / float(np.pi / 2)
    atmosphere = [(sky[:, 3:4] - 5.5) / 4.5, 2.0 * sky[:, 4:5] - 1.0]
    state = elevation if capture else torch.cat([elevation, *atmosphere], dim=1)
    return base, basis, state


def fast_module(model: NeuralSkyModel) -> Any:
    """The module that is exported: the same function, arranged for onnxruntime.

    * Feature-major layout: every per-pixel quantity is a row (1, N) or a block (K, N), and the layers
      are ``W @ H``. onnxruntime broadcasts over short inner dimensions slowly (a (N, 1) by scalar
      multiply took 35 times as long as the same on (N,)), and long contiguous rows avoid that.
    * Whatever depends on the sky state alone is computed once per call: for an MLP, the sky-state
      features and the first bias become one (H, 1) column; for a hyper network, the state network
      gives the per-pixel network's weights.
    * The view features that are linear in the view are folded into the first layer (see
      :func:`_fast_features`), and the output standardisation into the last.
    """
    if model.architecture == "hyper":
        return _fast_hyper_module(model)
    import torch

    activation: Any = {"silu": torch.nn.functional.silu, "tanh": torch.tanh, "relu": torch.relu}[model.activation]
    n_view = ENCODINGS[model.encoding][0]
    capture = model.encoding == "capture"
    w0, b0 = (np.asarray(a, dtype=np.float64) for a in model.weights[0])
    w_view = w0[:, :n_view]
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

    class FastSkyNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("w_view", _f32(w_view))
            self.register_buffer("w_sky", _f32(w_sky))
            self.register_buffer("b_first", _f32(b0[:, None]))
            for i, (w, b) in enumerate(hidden):
                self.register_buffer(f"w_hidden{i}", _f32(w))
                self.register_buffer(f"b_hidden{i}", _f32(b[:, None]))
            self.register_buffer("w_last", _f32(w_last))
            self.register_buffer("b_last", _f32(b_last[:, None]))
            self.register_buffer("eps", _f32(np.asarray(model.eps)[:, None]))

        def forward(self, view: Any, sky: Any) -> Any:
            base, basis, state = _fast_features(view, sky, capture)
            w_sky_: Any = self.w_sky
            w_view_: Any = self.w_view
            h = (w_view_ @ basis) @ base + (w_sky_ @ state.transpose(0, 1) + self.b_first)
            if len(model.weights) > 1:
                for i in range(len(hidden)):
                    w_h: Any = getattr(self, f"w_hidden{i}")
                    h = w_h @ activation(h) + getattr(self, f"b_hidden{i}")
                w_last_: Any = self.w_last
                h = w_last_ @ activation(h) + self.b_last
            return torch.relu(torch.exp(h) - self.eps).transpose(0, 1)  # type: ignore[operator]

    return FastSkyNet().eval()


def _f32(a: np.ndarray) -> Any:
    import torch

    return torch.tensor(np.asarray(a), dtype=torch.float32)


def _fast_hyper_module(model: NeuralSkyModel) -> Any:
    """:func:`fast_module` for a hyper network: the state network runs once on the (1, Fs) state row,
    and each pixel costs W1 @ F + b1, the activation, and W2 @ h + b2, on (K, N) blocks."""
    import torch

    activation: Any = {"silu": torch.nn.functional.silu, "tanh": torch.tanh, "relu": torch.relu}[model.activation]
    n_view = ENCODINGS[model.encoding][0]
    capture = model.encoding == "capture"
    n_pix = model.pixel_hidden
    layers = [(np.asarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64)) for w, b in model.weights]

    class FastHyperSkyNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            for i, (w, b) in enumerate(layers):
                self.register_buffer(f"w{i}", _f32(w.T))
                self.register_buffer(f"b{i}", _f32(b[None, :]))
            self.register_buffer("std", _f32(model.out_std[:, None]))
            self.register_buffer("mean", _f32(model.out_mean[:, None]))
            self.register_buffer("eps", _f32(np.asarray(model.eps)[:, None]))

        def forward(self, view: Any, sky: Any) -> Any:
            base, basis, state = _fast_features(view, sky, capture)
            p = state
            for i in range(len(layers)):
                p = p @ getattr(self, f"w{i}") + getattr(self, f"b{i}")
                if i < len(layers) - 1:
                    p = activation(p)
            w1, b1, w2, b2 = unpack_pixel_net(p, n_view, n_pix)
            std: Any = self.std
            w1 = w1[0] @ basis
            w2 = w2[0] * std
            b2 = b2.transpose(0, 1) * std + self.mean
            h = activation(w1 @ base + b1.transpose(0, 1))
            return torch.relu(torch.exp(w2 @ h + b2) - self.eps).transpose(0, 1)  # type: ignore[operator]

    return FastHyperSkyNet().eval()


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
    # The exporter annotates every node with its FX node, name scopes and Python stack trace: 45 KB of
    # text in a 110 KB file. They are debugging aids, not the model; the file keeps the graph only.
    for node in proto.graph.node:
        del node.metadata_props[:]
        node.doc_string = ""
    del proto.graph.value_info[:]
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


def export_onnx(model: NeuralSkyModel, path: str | os.PathLike[str], tolerance: float = 1e-4) -> dict[str, Any]:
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
