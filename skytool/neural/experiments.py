"""Experiments behind the tests and ``make bench``: the captured-day interpolation check."""

from __future__ import annotations

import datetime as dt
import os
import tempfile
from typing import Any

import numpy as np

from skytool.geometry import LatLong
from skytool.geometry.sun import SunPosition, sun_from_times
from skytool.metrics import relative_rmse
from skytool.neural.data import capture_samples
from skytool.neural.evaluate import network_envmap
from skytool.neural.fit import FitConfig, fit_model
from skytool.render.envmap import render_sky, write_envmap
from skytool.sky import make_sky


def _hosek_map(sun: SunPosition, width: int, turbidity: float, albedo: float) -> np.ndarray:
    sky = make_sky("hosek", turbidity=turbidity, albedo=albedo, sun_elevation_deg=sun.elevation_deg)
    return render_sky(sky, LatLong(width), sun, sun_disk=False).pixels.astype(np.float64)


def captured_interpolation(
    start: dt.datetime,
    step: dt.timedelta,
    n_captures: int,
    lat: float,
    lon: float,
    config: FitConfig,
    *,
    width: int = 128,
    n_views: int = 4096,
    turbidity: float = 3.0,
    albedo: float = 0.3,
    folder: str | None = None,
) -> dict[str, Any]:
    """Fit to Hosek skies (no solar disc) captured at ``n_captures`` times, then score the network and a
    linear-in-time blend of the two nearest captures at the times half-way between captures."""
    times = [start + i * step for i in range(n_captures)]
    suns = sun_from_times(times, lat, lon)
    if min(s.elevation_deg for s in suns) < 0:
        raise ValueError("every capture time must have the sun above the horizon")
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        files = []
        captures = []
        for i, sun in enumerate(suns):
            sky = make_sky("hosek", turbidity=turbidity, albedo=albedo, sun_elevation_deg=sun.elevation_deg)
            result = render_sky(sky, LatLong(width), sun, sun_disk=False)
            path = os.path.join(tmp, f"capture_{i:02d}.exr")
            write_envmap(result, path)
            files.append(path)
            captures.append(result.pixels.astype(np.float64))
        samples = capture_samples(files, None, None, None, n_views, config.seed)
        model, log = fit_model(samples, "capture", config)
    mids = [t + step / 2 for t in times[:-1]]
    mid_suns = sun_from_times(mids, lat, lon)
    proj = LatLong(width)
    rows = []
    for k, sun in enumerate(mid_suns):
        truth = _hosek_map(sun, width, turbidity, albedo)
        state = {"sun_elevation_deg": sun.elevation_deg, "sun_azimuth_deg": sun.azimuth_deg}
        pred = network_envmap(model.forward, state, width)
        blend = 0.5 * (captures[k] + captures[k + 1])  # half-way in time: equal weights
        rows.append(
            {
                "time": sun.time.isoformat() if sun.time else "",
                "sun_elevation_deg": sun.elevation_deg,
                "network_rel_rmse": relative_rmse(pred, truth, proj),
                "blend_rel_rmse": relative_rmse(blend, truth, proj),
            }
        )
    net = np.array([r["network_rel_rmse"] for r in rows])
    blend = np.array([r["blend_rel_rmse"] for r in rows])
    return {
        "rows": rows,
        "network_rel_rmse_mean": float(net.mean()),
        "network_rel_rmse_max": float(net.max()),
        "blend_rel_rmse_mean": float(blend.mean()),
        "blend_rel_rmse_max": float(blend.max()),
        "training": log,
        "parameters": model.n_parameters,
    }
