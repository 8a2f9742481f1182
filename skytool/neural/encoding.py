"""Input encodings of the neural sky model.

A model takes two inputs: ``view`` (N, 3), unit view directions in the ENU frame, and ``sky`` (1, 5) or
(N, 5), the sky state ``[sun_x, sun_y, sun_z, turbidity, albedo]`` (the unit sun direction, then the
atmosphere, which models fitted to captures ignore). An envmap is one sky state, so its ``sky`` input
is one row, and features that depend on it alone are computed once, not per pixel.

Features (view-dependent first, then those of the sky state alone):

* ``analytic``: cos theta, sqrt(max(cos theta, 0)), cos gamma, gamma/pi (gamma from 2 asin(|v - s|/2),
  which stays accurate in float32 near the sun, where acos(v . s) does not), the horizontal part of
  view . sun; then the sun's elevation / 90 deg, (turbidity - 5.5)/4.5 and 2 albedo - 1. An analytic
  sky is symmetric about the solar meridian, so no absolute azimuth is needed.
* ``capture``: the first five of those, the signed horizontal cross term (east/west of the sun) and the
  view's absolute horizontal direction (vx, vy), for what is fixed to the site; then the sun's elevation.

The encoding is written once for numpy (training, the numpy evaluator) and once for torch (what the
ONNX graph contains); the tests check that they agree.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: (view-dependent features, sky-state features) per encoding.
ENCODINGS = {"analytic": (5, 3), "capture": (8, 1)}
SKY_INPUTS = ("sun_x", "sun_y", "sun_z", "turbidity", "albedo")


def n_features(encoding: str) -> int:
    try:
        return sum(ENCODINGS[encoding])
    except KeyError:
        raise ValueError(f"unknown encoding {encoding!r}; known: {', '.join(ENCODINGS)}") from None


def encode_numpy(view: np.ndarray, sky: np.ndarray, encoding: str) -> np.ndarray:
    """Features (N, F) float32 of views (N, 3) under sky states (1, 5) or (N, 5)."""
    v = np.asarray(view, dtype=np.float32)
    s = np.asarray(sky, dtype=np.float32)
    n_features(encoding)
    vx, vy, vz = v[:, 0], v[:, 1], v[:, 2]
    sx, sy, sz, t, a = (s[:, i] for i in range(5))
    hdot = vx * sx + vy * sy
    cg = np.clip(hdot + vz * sz, -1.0, 1.0)
    feats = [vz, np.sqrt(np.maximum(vz, 0.0)), cg, _gamma_numpy(v, s[:, :3]) / np.float32(np.pi), hdot]
    elevation = np.arcsin(np.clip(sz, -1.0, 1.0)) / np.float32(np.pi / 2)
    if encoding == "analytic":
        feats += [elevation, (t - 5.5) / 4.5, 2.0 * a - 1.0]
    else:
        feats += [vx * sy - vy * sx, vx, vy, elevation]
    n = v.shape[0]
    return np.stack([np.broadcast_to(f, (n,)) for f in feats], axis=1).astype(np.float32)


def _gamma_numpy(view: np.ndarray, sun: np.ndarray) -> np.ndarray:
    """The view-sun angle as 2 asin(|v - s| / 2): unlike acos(v . s), accurate in float32 near the sun."""
    half = np.sqrt(np.sum((view - sun) ** 2, axis=1)) * np.float32(0.5)
    return np.float32(2.0) * np.arcsin(np.minimum(half, np.float32(1.0)))


def gamma_torch(view: Any, sun: Any) -> Any:
    """:func:`_gamma_numpy` with torch operations, (N, 1)."""
    import torch

    half = torch.sqrt(torch.sum((view - sun) ** 2, dim=1, keepdim=True)) * 0.5
    return 2.0 * torch.asin(torch.clamp(half, max=1.0))


def encode_torch(view: Any, sky: Any, encoding: str) -> tuple[Any, Any]:
    """The same features as :func:`encode_numpy`, split into (view features (N, Fv), sky features (B, Fs)).

    The products of the view with the sun are one matrix product (N, 3) x (3, k), which onnxruntime
    runs far faster than a chain of per-column operations.
    """
    import torch

    sun = sky[:, 0:3]  # (1, 3) for an envmap
    zero = torch.zeros_like(sun[:, 0:1])
    columns = [sun, torch.cat([sun[:, 0:2], zero], dim=1)]  # cos gamma, horizontal dot
    if encoding == "capture":
        columns.append(torch.cat([sun[:, 1:2], -sun[:, 0:1], zero], dim=1))  # horizontal cross
    products = view @ torch.cat(columns, dim=0).transpose(0, 1)
    vz = view[:, 2:3]
    cg = torch.clamp(products[:, 0:1], -1.0, 1.0)
    feats = [vz, torch.sqrt(torch.clamp(vz, min=0.0)), cg, gamma_torch(view, sun) / float(np.pi), products[:, 1:2]]
    elevation = torch.asin(torch.clamp(sun[:, 2:3], -1.0, 1.0)) / float(np.pi / 2)
    if encoding == "analytic":
        state = [elevation, (sky[:, 3:4] - 5.5) / 4.5, 2.0 * sky[:, 4:5] - 1.0]
    else:
        feats += [products[:, 2:3], view[:, 0:2]]
        state = [elevation]
    return torch.cat(feats, dim=1), torch.cat(state, dim=1)


def sky_row(sun: np.ndarray, turbidity: float = 0.0, albedo: float = 0.0) -> np.ndarray:
    """The ``sky`` input (1, 5) float32 of one sky state."""
    out = np.zeros((1, 5), dtype=np.float32)
    out[0, :3] = np.asarray(sun, dtype=np.float32)
    out[0, 3], out[0, 4] = turbidity, albedo
    return out
