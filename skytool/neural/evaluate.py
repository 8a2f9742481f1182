"""Held-out evaluation of a neural sky model: envmaps of whole sky states against the truth."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from skytool.geometry import LatLong
from skytool.geometry.frames import cos_angle_to, direction_from_angles
from skytool.geometry.sun import sun_from_angles
from skytool.io.exr import read_image
from skytool.metrics import irradiance_error, relative_rmse
from skytool.neural.encoding import sky_row
from skytool.render.envmap import render_sky
from skytool.sky import make_sky

Evaluator = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (view (N, 3), sky (1, 5)) -> (N, 3)


def network_envmap(evaluate: Evaluator, state: dict[str, Any], width: int) -> np.ndarray:
    """The network's lat-long envmap (upper hemisphere; 0 below) for one sky state."""
    proj = LatLong(width)
    theta, phi, _ = proj.angles()
    h = proj.height // 2
    t, p = np.broadcast_arrays(theta[:h], phi)
    view = direction_from_angles(t, p).reshape(-1, 3)
    sun = sun_from_angles(state["sun_elevation_deg"], state["sun_azimuth_deg"]).direction
    rad = evaluate(view, sky_row(sun, state.get("turbidity", 0.0), state.get("albedo", 0.0)))
    out = np.zeros((proj.height, width, 3))
    out[:h] = rad.reshape(h, width, 3)
    return out


def analytic_envmap(model: str, state: dict[str, Any], width: int) -> np.ndarray:
    sky = make_sky(
        model, turbidity=state["turbidity"], albedo=state["albedo"], sun_elevation_deg=state["sun_elevation_deg"]
    )
    sun = sun_from_angles(state["sun_elevation_deg"], state["sun_azimuth_deg"])
    return render_sky(sky, LatLong(width), sun, sun_disk=False).pixels.astype(np.float64)


def capture_envmap(state: dict[str, Any]) -> np.ndarray:
    """The mean of a state's captures, each over its solved exposure (NaN/Inf/negative pixels set to 0)."""
    gains = state.get("exposures") or [1.0] * len(state["files"])
    images = []
    for f, gain in zip(state["files"], gains, strict=True):
        px = read_image(f, allow_nonfinite=True).pixels[..., :3].astype(np.float64)
        images.append(np.where(np.isfinite(px) & (px >= 0), px, 0.0) / gain)
    return np.mean(images, axis=0)


def sun_mask(state: dict[str, Any], width: int) -> np.ndarray | None:
    """(H, W) bool: the pixels outside the cone around the sun that the fit left out (None: no cone)."""
    radius = float(state.get("sun_excluded_deg") or 0.0)
    if radius <= 0.0:
        return None
    proj = LatLong(width)
    theta, phi, _ = proj.angles()
    sun = sun_from_angles(state["sun_elevation_deg"], state["sun_azimuth_deg"]).direction
    cos_gamma = np.broadcast_to(cos_angle_to(theta, phi, sun), (proj.height, width))
    return cos_gamma < np.cos(np.radians(radius))


def score(pred: np.ndarray, ref: np.ndarray, mask: np.ndarray | None = None) -> dict[str, float]:
    proj = LatLong(ref.shape[1])
    return {
        "rel_rmse": relative_rmse(pred, ref, proj, mask=mask),
        "irradiance_error": float(np.max(irradiance_error(pred, ref, proj, mask=mask))),
    }


def evaluate_states(
    evaluate: Evaluator, states: list[dict[str, Any]], source: dict[str, Any], width: int = 128
) -> list[dict[str, float]]:
    """Scores of the network on whole sky states: analytic truth rendered at ``width``, or the captures."""
    rows = []
    for state in states:
        if source.get("type") == "captures":
            ref = capture_envmap(state)
            pred = network_envmap(evaluate, state, ref.shape[1])
            rows.append(score(pred, ref, sun_mask(state, ref.shape[1])))
            continue
        else:
            ref = analytic_envmap(source["model"], state, width)
            pred = network_envmap(evaluate, state, width)
        rows.append(score(pred, ref))
    return rows


def summarise(rows: list[dict[str, float]]) -> dict[str, float]:
    rel = np.array([r["rel_rmse"] for r in rows])
    irr = np.array([r["irradiance_error"] for r in rows])
    return {
        "rel_rmse_mean": float(rel.mean()),
        "rel_rmse_median": float(np.median(rel)),
        "rel_rmse_max": float(rel.max()),
        "irradiance_error_mean": float(irr.mean()),
        "irradiance_error_max": float(irr.max()),
        "n_states": len(rows),
    }
