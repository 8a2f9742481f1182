"""The neural sky model as data: ``model.npz`` (kind ``sky-model``) and a numpy forward pass.

The network maps the encoded inputs (see :mod:`skytool.neural.encoding`) through ``len(hidden)``
hidden layers to three outputs ``y``; radiance is ``max(exp(y * out_std + out_mean) - eps, 0)`` per channel, so
the network works in log radiance, where the sky's dynamic range is small and errors are relative.
Radiance below 0 (possible within eps of 0) is clamped to 0.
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
KIND = "sky-model"


def _activate(x: np.ndarray, name: str) -> np.ndarray:
    if name == "silu":
        return x / (1.0 + np.exp(-x))
    if name == "tanh":
        return np.tanh(x)
    return np.maximum(x, 0.0)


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

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ValueError(f"unknown encoding {self.encoding!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}")
        fan_in = n_features(self.encoding)
        for i, (w, b) in enumerate(self.weights):
            if w.ndim != 2 or w.shape[1] != fan_in or b.shape != (w.shape[0],):
                raise ValueError(f"layer {i}: weight {w.shape} and bias {b.shape} do not chain from {fan_in} inputs")
            fan_in = w.shape[0]
        if fan_in != 3:
            raise ValueError(f"the last layer has {fan_in} outputs, expected 3 (RGB)")

    @property
    def hidden(self) -> list[int]:
        return [int(w.shape[0]) for w, _ in self.weights[:-1]]

    @property
    def n_parameters(self) -> int:
        return int(sum(w.size + b.size for w, b in self.weights))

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
        for start in range(0, view.shape[0], batch):
            rows = slice(start, start + batch)
            h = encode_numpy(view[rows], sky if sky.shape[0] == 1 else sky[rows], self.encoding)
            for i, (w, b) in enumerate(mats):
                h = h @ w + b
                if i < len(mats) - 1:
                    h = _activate(h, self.activation)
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
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise ArtefactError(f"{path}: not a usable sky model ({exc})") from None
    if not all(np.all(np.isfinite(w)) and np.all(np.isfinite(b)) for w, b in model.weights):
        raise ArtefactError(f"{path}: the sky model holds NaN or Inf weights")
    return model
