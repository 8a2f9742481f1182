"""Clear-sky envmap benchmark: skytool's Hosek path against baselines measured in the same run.

* the full pipeline for a 2048x1024 Hosek envmap (evaluation, solar disc, EXR write);
* a naive baseline: the same model evaluated per pixel on the full (H, W) grid, ground rows included;
* Mitsuba 3's ``sunsky`` (llvm_ad_rgb) evaluating the same directions, when it is installed;
* ``skytool --help`` and a whole ``skytool render-envmap`` process;
* what accuracy costs: ``--samples`` against error and time.
"""

from __future__ import annotations

import functools
import os
import tempfile
from collections.abc import Callable
from typing import Any

import numpy as np

from skytool.bench.mitsuba_volume import llvm_variant_works
from skytool.bench.timing import median_time, process_time
from skytool.geometry import LatLong
from skytool.geometry.frames import direction_from_angles
from skytool.geometry.sun import sun_from_angles
from skytool.metrics import relative_rmse
from skytool.render.envmap import render_sky, write_envmap
from skytool.sky import make_sky

SUN_ELEVATION, SUN_AZIMUTH, TURBIDITY, ALBEDO = 30.0, 120.0, 3.0, 0.3


def _naive(width: int) -> np.ndarray:
    sky = make_sky("hosek", turbidity=TURBIDITY, albedo=ALBEDO, sun_elevation_deg=SUN_ELEVATION)
    proj = LatLong(width)
    theta, phi, _ = proj.angles()
    t, p = np.broadcast_arrays(theta, phi)
    d = direction_from_angles(t, p)
    sun = sun_from_angles(SUN_ELEVATION, SUN_AZIMUTH).direction
    return sky.radiance(d[..., 2], d @ sun)


def _mitsuba_eval(width: int) -> Callable[[], Any] | None:
    try:
        import drjit as dr
        import mitsuba as mi

        if not llvm_variant_works():  # timing the scalar variant would not compare like with like
            return None
        mi.set_variant("llvm_ad_rgb")
    except Exception:
        return None
    proj = LatLong(width)
    theta, phi, _ = proj.angles()
    t, p = np.broadcast_arrays(theta, phi)
    d = direction_from_angles(t, p).reshape(-1, 3).astype(np.float32)
    sun = [float(v) for v in sun_from_angles(SUN_ELEVATION, SUN_AZIMUTH).direction]
    emitter = mi.load_dict(
        {
            "type": "sunsky",
            "sun_direction": mi.ScalarVector3f(*sun),
            "turbidity": TURBIDITY,
            "albedo": ALBEDO,
            "sun_scale": 0.0,
        }
    )
    wi = mi.Vector3f(-d[:, 0], -d[:, 1], -d[:, 2])

    def run() -> np.ndarray:
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = wi
        return np.array(emitter.eval(si))

    return run


def samples_sweep(width: int = 256, reference_samples: int = 256) -> list[dict[str, float]]:
    """Error of ``--samples`` N against a high-sample pixel average, with the time it takes."""
    sky = make_sky("hosek", turbidity=TURBIDITY, albedo=ALBEDO, sun_elevation_deg=SUN_ELEVATION)
    proj = LatLong(width)
    sun = sun_from_angles(SUN_ELEVATION, SUN_AZIMUTH)
    ref = render_sky(sky, proj, sun, samples=reference_samples, sun_disk=False).pixels.astype(np.float64)
    rows = []
    for n in (1, 4, 16, 64):
        t = median_time(functools.partial(render_sky, sky, proj, sun, samples=n, sun_disk=False), 3)
        img = render_sky(sky, proj, sun, samples=n, sun_disk=False).pixels.astype(np.float64)
        rows.append({"samples": n, "time_s": t, "rel_rmse": relative_rmse(img, ref, proj)})
    return rows


def run(repeats: int = 5, width: int = 2048) -> dict[str, Any]:
    """Run the benchmark and print its table; return the figures."""
    sky = make_sky("hosek", turbidity=TURBIDITY, albedo=ALBEDO, sun_elevation_deg=SUN_ELEVATION)
    proj = LatLong(width)
    sun = sun_from_angles(SUN_ELEVATION, SUN_AZIMUTH)
    figures: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "bench.exr")
        result = render_sky(sky, proj, sun)
        figures["evaluate_s"] = median_time(lambda: render_sky(sky, proj, sun, sun_disk=False), repeats)
        figures["render_s"] = median_time(lambda: render_sky(sky, proj, sun), repeats)
        figures["write_exr_s"] = median_time(lambda: write_envmap(result, out), repeats)
        figures["render_and_write_s"] = median_time(lambda: write_envmap(render_sky(sky, proj, sun), out), repeats)
        figures["naive_evaluate_s"] = median_time(lambda: _naive(width), max(3, repeats // 2))
        mitsuba = _mitsuba_eval(width)
        figures["mitsuba_evaluate_s"] = median_time(mitsuba, repeats) if mitsuba else None
        figures["cli_help_s"] = process_time(["--help"], repeats)
        figures["cli_render_s"] = process_time(
            ["render-envmap", "--width", str(width), "--sun-elevation", "30", "--sun-azimuth", "120", "-o", out],
            max(3, repeats // 2),
        )
    figures["samples_sweep"] = samples_sweep()
    _print(figures, width)
    return figures


def _print(f: dict[str, Any], width: int) -> None:
    base = f["naive_evaluate_s"]
    print(f"Clear-sky envmap benchmark: Hosek {width}x{width // 2}, T={TURBIDITY}, albedo={ALBEDO}, sun 30/120 deg")
    print(f"{'step':<44}{'median [s]':>12}{'vs naive':>10}")
    rows = [
        ("naive numpy evaluation (baseline)", base),
        ("skytool evaluation (sky only)", f["evaluate_s"]),
        ("skytool render (sky + solar disc)", f["render_s"]),
        ("EXR write (float32, zip)", f["write_exr_s"]),
        ("render + EXR write (goal < 0.5 s)", f["render_and_write_s"]),
        ("whole CLI process render-envmap", f["cli_render_s"]),
        ("skytool --help process (goal < 0.3 s)", f["cli_help_s"]),
    ]
    for name, value in rows:
        print(f"{name:<44}{value:>12.4f}{value / base:>10.2f}")
    if f["mitsuba_evaluate_s"] is not None:
        m = f["mitsuba_evaluate_s"]
        print(f"{'Mitsuba 3 sunsky eval (llvm_ad_rgb)':<44}{m:>12.4f}{m / base:>10.2f}")
        print(f"skytool evaluation / Mitsuba evaluation = {f['evaluate_s'] / m:.2f}")
    else:
        print("Mitsuba 3's vectorised (llvm) variant is not usable here: no timing beside it "
              "(make peer-setup installs libllvm19; pip install mitsuba if it is missing)")  # fmt: skip
    print()
    print("What accuracy costs (256x128, error against a 256-sample pixel average, upper hemisphere):")
    print(f"{'samples':>8}{'time [s]':>12}{'rel. RMSE':>12}")
    for row in f["samples_sweep"]:
        print(f"{row['samples']:>8}{row['time_s']:>12.4f}{row['rel_rmse']:>12.2e}")
