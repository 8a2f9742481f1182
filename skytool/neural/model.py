"""The neural sky model as data: ``model.npz`` (kind ``sky-model``) and a numpy forward pass.

Two architectures map the encoded inputs (see :mod:`skytool.neural.encoding`) to three outputs ``y``:

* ``mlp``: one MLP on all features, ``len(hidden)`` hidden layers, then 3 outputs.
* ``hyper``: an MLP on the sky-state features alone (``hidden`` layers) gives the weights of a small
  per-pixel network on the view features (one hidden layer of ``pixel_hidden`` units, then 3
  outputs). An envmap is one sky state, so the state network runs once per image and each pixel costs
  only the small network: accuracy of a wide MLP at the per-pixel cost of a narrow one.

Radiance is ``max(exp(y * out_std + out_mean) - eps, 0)`` per channel, so the network works in log
radiance, where the sky's dynamic range is small and errors are relative. Radiance below 0 (possible
within eps of 0) is clamped to 0.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skytool.errors import ArtefactError
from skytool.io.artefacts import read_npz, write_npz
from skytool.neural.encoding import ENCODINGS, encode_numpy, n_features

ACTIVATIONS = ("silu", "tanh", "relu")
ARCHITECTURES = ("mlp", "hyper")
KIND = "sky-model"


def pixel_net_size(n_view: int, pixel_hidden: int) -> int:
    """Outputs of the hyper network: W1 (H, n_view), b1 (H), W2 (3, H), b2 (3), in that order."""
    return pixel_hidden * (n_view + 1) + 3 * pixel_hidden + 3


def unpack_pixel_net(p: Any, n_view: int, pixel_hidden: int) -> tuple[Any, Any, Any, Any]:
    """Split hyper outputs (B, P) (numpy or torch) into W1 (B, H, n_view), b1 (B, H), W2 (B, 3, H), b2 (B, 3)."""
    h = pixel_hidden
    a, b, c = h * n_view, h * (n_view + 1), h * (n_view + 4)
    batch = p.shape[0]
    return p[:, :a].reshape(batch, h, n_view), p[:, a:b], p[:, b:c].reshape(batch, 3, h), p[:, c:]


def _activate(x: np.ndarray, name: str) -> np.ndarray:
    if name == "silu":
        return x / (1.0 + np.exp(-x))
    if name == "tanh":
        return np.tanh(x)
    return np.maximum(x, 0.0)


def _mlp_numpy(h: np.ndarray, mats: list[tuple[np.ndarray, np.ndarray]], activation: str) -> np.ndarray:
    """Layers ``h @ w + b`` with the activation between them (not after the last)."""
    for i, (w, b) in enumerate(mats):
        h = h @ w + b
        if i < len(mats) - 1:
            h = _activate(h, activation)
    return h


@dataclass
class NeuralSkyModel:
    """Weights, encoding and output transform of one fitted network, with its header."""

    encoding: str
    activation: str
    weights: list[tuple[np.ndarray, np.ndarray]]  # (out, in) matrices and (out,) biases
    out_mean: np.ndarray
    out_std: np.ndarray
    eps: np.ndarray
    header: dict[str, Any] = field(default_factory=dict)
    architecture: str = "mlp"
    pixel_hidden: int = 0

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ValueError(f"unknown encoding {self.encoding!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}")
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"unknown architecture {self.architecture!r}")
        n_view, n_sky = ENCODINGS[self.encoding]
        if self.architecture == "hyper":
            if self.pixel_hidden < 1:
                raise ValueError(f"a hyper network needs pixel_hidden >= 1, got {self.pixel_hidden}")
            fan_in, fan_out = n_sky, pixel_net_size(n_view, self.pixel_hidden)
        else:
            fan_in, fan_out = n_features(self.encoding), 3
        for i, (w, b) in enumerate(self.weights):
            if w.ndim != 2 or w.shape[1] != fan_in or b.shape != (w.shape[0],):
                raise ValueError(f"layer {i}: weight {w.shape} and bias {b.shape} do not chain from {fan_in} inputs")
            fan_in = w.shape[0]
        if fan_in != fan_out:
            raise ValueError(f"the last layer has {fan_in} outputs, expected {fan_out}")

    @property
    def hidden(self) -> list[int]:
        return [int(w.shape[0]) for w, _ in self.weights[:-1]]

    @property
    def n_parameters(self) -> int:
        return int(sum(w.size + b.size for w, b in self.weights))

    @property
    def per_pixel_macs(self) -> int:
        """Multiply-adds per pixel after the encoding: the cost that scales with the image."""
        n_view = ENCODINGS[self.encoding][0]
        if self.architecture == "hyper":
            return self.pixel_hidden * (n_view + 3)
        return int(sum(w.size for w, _ in self.weights))

    def describe(self) -> str:
        """A short name such as ``2x64 silu`` or ``hyper 2x64 -> 16 silu``."""
        layers = f"{len(self.hidden)}x{self.hidden[0]}" if self.hidden else "linear"
        if self.architecture == "hyper":
            return f"hyper {layers} -> {self.pixel_hidden} {self.activation}"
        return f"{layers} {self.activation}"

    @property
    def input_ranges(self) -> dict[str, list[float]]:
        return dict(self.header.get("input_ranges", {}))

    def forward(self, view: np.ndarray, sky: np.ndarray, batch: int = 65536) -> np.ndarray:
        """Radiance (N, 3) float32 of views (N, 3) under sky states (1, 5) or (N, 5), with numpy."""
        view = np.asarray(view, dtype=np.float32)
        sky = np.asarray(sky, dtype=np.float32)
        out = np.empty((view.shape[0], 3), dtype=np.float32)
        mats = [(w.astype(np.float32).T.copy(), b.astype(np.float32)) for w, b in self.weights]
        mean, std, eps = (v.astype(np.float32) for v in (self.out_mean, self.out_std, self.eps))
        n_view = ENCODINGS[self.encoding][0]
        for start in range(0, view.shape[0], batch):
            rows = slice(start, start + batch)
            f = encode_numpy(view[rows], sky if sky.shape[0] == 1 else sky[rows], self.encoding)
            if self.architecture == "hyper":
                one_state = sky.shape[0] == 1
                p = _mlp_numpy(f[:1, n_view:] if one_state else f[:, n_view:], mats, self.activation)
                w1, b1, w2, b2 = unpack_pixel_net(p, n_view, self.pixel_hidden)
                fv = f[:, :n_view]
                if one_state:
                    h = _activate(fv @ w1[0].T + b1[0], self.activation) @ w2[0].T + b2[0]
                else:
                    hid = _activate(np.einsum("bhk,bk->bh", w1, fv) + b1, self.activation)
                    h = np.einsum("bch,bh->bc", w2, hid) + b2
            else:
                h = _mlp_numpy(f, mats, self.activation)
            out[start : start + batch] = np.maximum(np.exp(h * std + mean) - eps, 0.0)
        return out

    def save(self, path: str | os.PathLike[str], **header_fields: Any) -> dict[str, Any]:
        arrays: dict[str, np.ndarray] = {"out_mean": self.out_mean, "out_std": self.out_std, "eps": self.eps}
        for i, (w, b) in enumerate(self.weights):
            arrays[f"w{i}"] = w
            arrays[f"b{i}"] = b
        fields = {k: v for k, v in self.header.items() if k not in _PROVENANCE_KEYS}
        fields.update(header_fields)
        fields.update(
            encoding=self.encoding,
            activation=self.activation,
            architecture=self.architecture,
            pixel_hidden=self.pixel_hidden,
            hidden=self.hidden,
            n_layers=len(self.weights),
            n_parameters=self.n_parameters,
            output_transform="radiance = max(exp(y * out_std + out_mean) - eps, 0)",
        )
        self.header = write_npz(path, KIND, arrays, **fields)
        return self.header


_PROVENANCE_KEYS = ("kind", "schema_version", "skytool_version", "command", "created_utc", "conventions")


def load_model(path: str | os.PathLike[str]) -> NeuralSkyModel:
    """Read a ``model.npz``; a foreign, truncated or inconsistent file is refused with one line."""
    header, arrays = read_npz(path, KIND)
    try:
        n_layers = int(header["n_layers"])
        weights = [(arrays[f"w{i}"].astype(np.float64), arrays[f"b{i}"].astype(np.float64)) for i in range(n_layers)]
        model = NeuralSkyModel(
            encoding=str(header["encoding"]),
            activation=str(header["activation"]),
            weights=weights,
            out_mean=arrays["out_mean"].astype(np.float64),
            out_std=arrays["out_std"].astype(np.float64),
            eps=arrays["eps"].astype(np.float64),
            header=header,
            architecture=str(header.get("architecture", "mlp")),
            pixel_hidden=int(header.get("pixel_hidden", 0)),
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise ArtefactError(f"{path}: not a usable sky model ({exc})") from None
    if not all(np.all(np.isfinite(w)) and np.all(np.isfinite(b)) for w, b in model.weights):
        raise ArtefactError(f"{path}: the sky model holds NaN or Inf weights")
    for name in ("out_mean", "out_std", "eps"):
        value = getattr(model, name)
        if not np.all(np.isfinite(value)):
            raise ArtefactError(f"{path}: the sky model's output normalisation {name} holds NaN or Inf")
    if not (np.all(model.out_std > 0) and np.all(model.eps > 0)):
        raise ArtefactError(f"{path}: the sky model's output normalisation must be positive (out_std, eps)")
    return model
