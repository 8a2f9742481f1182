"""Input encodings of the neural sky model.

Every model takes the same raw input row ``[vx, vy, vz, sx, sy, sz, turbidity, albedo]``: the unit view
direction and the unit sun direction in the ENU frame, then the atmosphere (ignored by models fitted to
captures). The encoding turns a row into features; it is written once for numpy and once for torch
(the torch form is what the ONNX graph contains), and the tests check that they agree.

* ``analytic``: cos theta, sqrt(max(cos theta, 0)), cos gamma, gamma/pi, the horizontal part of
  view . sun, the sun's elevation / 90 deg, (turbidity - 5.5)/4.5 and 2 albedo - 1. An analytic sky is
  symmetric about the solar meridian, so no absolute azimuth is needed.
* ``capture``: the first six of those, the signed horizontal cross term (east/west of the sun), and
  the view's absolute horizontal direction (vx, vy), for what is fixed to the site (terrain, haze).
"""

from __future__ import annotations

from typing import Any

import numpy as np

ENCODINGS = {"analytic": 8, "capture": 9}
RAW_INPUTS = ("view_x", "view_y", "view_z", "sun_x", "sun_y", "sun_z", "turbidity", "albedo")


def n_features(encoding: str) -> int:
    try:
        return ENCODINGS[encoding]
    except KeyError:
        raise ValueError(f"unknown encoding {encoding!r}; known: {', '.join(ENCODINGS)}") from None


def encode_numpy(raw: np.ndarray, encoding: str) -> np.ndarray:
    """Features (N, F) float32 of raw input rows (N, 8)."""
    x = np.asarray(raw, dtype=np.float32)
    vx, vy, vz, sx, sy, sz, t, a = (x[:, i] for i in range(8))
    cg = np.clip(vx * sx + vy * sy + vz * sz, -1.0, 1.0)
    common = [
        vz,
        np.sqrt(np.maximum(vz, 0.0)),
        cg,
        np.arccos(cg) / np.float32(np.pi),
        vx * sx + vy * sy,
        np.arcsin(np.clip(sz, -1.0, 1.0)) / np.float32(np.pi / 2),
    ]
    if encoding == "analytic":
        feats = [*common, (t - 5.5) / 4.5, 2.0 * a - 1.0]
    elif encoding == "capture":
        feats = [*common, vx * sy - vy * sx, vx, vy]
    else:
        n_features(encoding)
        raise AssertionError
    return np.stack(feats, axis=1).astype(np.float32)


def encode_torch(raw: Any, encoding: str) -> Any:
    """The same features as :func:`encode_numpy`, with torch operations (exported to ONNX)."""
    import torch

    vx, vy, vz, sx, sy, sz, t, a = (raw[:, i] for i in range(8))
    cg = torch.clamp(vx * sx + vy * sy + vz * sz, -1.0, 1.0)
    common = [
        vz,
        torch.sqrt(torch.clamp(vz, min=0.0)),
        cg,
        torch.acos(cg) / float(np.pi),
        vx * sx + vy * sy,
        torch.asin(torch.clamp(sz, -1.0, 1.0)) / float(np.pi / 2),
    ]
    if encoding == "analytic":
        feats = [*common, (t - 5.5) / 4.5, 2.0 * a - 1.0]
    else:
        feats = [*common, vx * sy - vy * sx, vx, vy]
    return torch.stack(feats, dim=1)


def raw_inputs(view: np.ndarray, sun: np.ndarray, turbidity: float = 0.0, albedo: float = 0.0) -> np.ndarray:
    """Raw input rows (N, 8) float32 for view directions (N, 3) and one sun direction (3,)."""
    v = np.asarray(view, dtype=np.float32).reshape(-1, 3)
    out = np.empty((v.shape[0], 8), dtype=np.float32)
    out[:, :3] = v
    out[:, 3:6] = np.asarray(sun, dtype=np.float32)
    out[:, 6] = turbidity
    out[:, 7] = albedo
    return out
