"""Cloud benchmark: what accuracy costs in time for the path tracer, and its speed against Mitsuba 3.

1. The benchmark scene (a procedural cumulus field, seed 0, the sun at 30 deg, Hosek T 3, 512x256
   lat-long) at increasing samples per pixel, against a high-sample reference: relative RMSE
   (DOMAIN.md, upper hemisphere) and time.
2. The same at ``--max-bounces`` 1, 2, 4, 8 and 32, against the reference (1024 bounces).
3. skytool against Mitsuba 3 (llvm variant, ``volpath``) on the same rays (the pixel centres of the
   benchmark scene), the same grid over a flat Earth (Mitsuba's grids are flat), a Henyey-Greenstein
   phase function of the same mean cosine, the sun as a directional light and a constant sky. Each
   renderer's error is measured against a common high-sample reference; error times the square root
   of time is constant for a Monte Carlo renderer, so the ratio of those constants squared is the ratio
   of times at equal error.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from skytool.bench import mitsuba_volume as peer
from skytool.clouds.procedural import make_clouds
from skytool.clouds.types import CUMULUS, TYPES, Optics, mean_cosine
from skytool.clouds.volume import CloudVolume
from skytool.geometry import LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.metrics import relative_rmse
from skytool.render.cloudy import render_cloudy
from skytool.render.volume import integrator
from skytool.render.volume.packing import pack
from skytool.render.volume.render import CloudSettings, pixel_rays
from skytool.sky import make_sky

SUN = (30.0, 120.0)


def _scene() -> tuple[Any, Any, CloudVolume]:
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=SUN[0])
    return sky, sun_from_angles(*SUN), make_clouds("cumulus", seed=0)


def _render(width: int, spp: int, max_bounces: int, seed: int) -> tuple[np.ndarray, float]:
    sky, sun, volume = _scene()
    t0 = time.perf_counter()
    # no solar disc: its 1e5 times brighter pixels would make the error that of the transmittance
    # in front of the sun alone
    result = render_cloudy(
        sky, LatLong(width), sun, [volume], CloudSettings(spp=spp, max_bounces=max_bounces, seed=seed), sun_disk=False
    )
    return result.pixels, time.perf_counter() - t0


def _err(image: np.ndarray, reference: np.ndarray) -> float:
    return float(relative_rmse(image, reference, LatLong(image.shape[1])))


def quality(width: int = 512, spps: tuple[int, ...] = (1, 2, 4, 8), reference_spp: int = 32) -> list[dict[str, Any]]:
    """Rows of (spp or max_bounces, relative RMSE, time) for the benchmark scene."""
    _render(32, 1, 4, 0)  # compile (or load) the kernels outside the timings
    reference, ref_s = _render(width, reference_spp, 1024, 1000)
    rows: list[dict[str, Any]] = []
    for spp in spps:
        image, seconds = _render(width, spp, 1024, 0)
        err = _err(image, reference)
        # the reference has noise of its own, about err(1 spp) / sqrt(reference spp): take it out
        rows.append({"knob": "spp", "value": spp, "rel_rmse": err, "seconds": seconds})
    noise_1 = rows[0]["rel_rmse"] * math.sqrt(rows[0]["value"])
    ref_noise = noise_1 / math.sqrt(reference_spp)
    for r in rows:
        r["rel_rmse_corrected"] = math.sqrt(max(r["rel_rmse"] ** 2 - ref_noise**2, 0.0))
    bounce_spp = 4
    for bounces in (1, 2, 4, 8, 32, 1024):
        image, seconds = _render(width, bounce_spp, bounces, 0)
        err = _err(image, reference)
        rows.append({"knob": f"max_bounces ({bounce_spp} spp)", "value": bounces, "rel_rmse": err, "seconds": seconds})
    rows.append({"knob": "reference", "value": reference_spp, "rel_rmse": ref_noise, "seconds": ref_s})
    return rows


def _flat_hg_copy(volume: CloudVolume) -> CloudVolume:
    """The volume over a flat Earth with one HG lobe of the cumulus' mean cosine (what Mitsuba has)."""
    g = mean_cosine(TYPES["cumulus"].optics())
    t = Optics("cumulus (HG)", CUMULUS, "hg", 0.9999996, g=g)
    return CloudVolume(
        volume.extinction, volume.type_index, volume.origin, volume.voxel, [t], curved=False, interpolation="nearest"
    )


def versus_mitsuba(
    width: int = 512, stride: int = 4, spps: tuple[int, ...] = (1, 4, 16), reference_spp: int = 32
) -> dict[str, Any]:
    """Time at equal error of skytool and Mitsuba 3 llvm volpath on the benchmark scene's rays: the
    pixel centres of every ``stride``-th row and column (Mitsuba needs minutes per sample per pixel
    for all of them)."""
    variant = peer.set_variant()
    _, sun, volume = _scene()
    flat = _flat_hg_copy(volume)
    centre, _, _, above = pixel_rays(LatLong(width))
    grid = np.zeros((width // 2, width), dtype=bool)
    grid[::stride, ::stride] = True
    dirs = np.ascontiguousarray(centre[above & grid.reshape(-1)])
    e_sun, sky_value = 3.0, 0.2
    packed = pack([flat], curved=False)
    row = np.array([*sun.direction, 1.0, e_sun, e_sun, e_sun, 1.0, 0, 0, 0, 0, 0, 0, 8000.0, 1200.0])
    zero = np.zeros_like(dirs)
    n = dirs.shape[0]

    def ours(spp: int, seed: int) -> np.ndarray:
        traced = integrator.Traced.zeros(n, 5)
        light = integrator.Light(np.full((8, 32, 3), sky_value), row, np.zeros(6))
        rays = integrator.Rays(np.zeros(3), dirs, zero, zero, np.arange(n, dtype=np.int64))
        integrator.render_pixels(packed.medium, light, rays, spp, 100000, seed, traced)
        return traced.radiance[:, 1] + traced.trans * sky_value

    mscene = peer.scene(flat, sun.direction, e_sun, sky_value)

    def theirs(spp: int, seed: int) -> np.ndarray:
        chunks = []
        step = max(1, 2_000_000 // spp)  # rays per Mitsuba launch, to bound its memory
        for a in range(0, n, step):
            chunks.append(peer.radiance(mscene, np.zeros(3), dirs[a : a + step], spp, seed))
        return np.concatenate(chunks)

    ours(1, 0)
    theirs(1, 0)  # compile both outside the timings
    ref_ours, ref_theirs = ours(reference_spp, 999), theirs(reference_spp, 999)
    reference = 0.5 * (ref_ours + ref_theirs)
    rows: list[dict[str, Any]] = []
    for name, fn in (("skytool", ours), (f"Mitsuba {variant} volpath", theirs)):
        for spp in spps:
            t0 = time.perf_counter()
            img = fn(spp, 1)
            seconds = time.perf_counter() - t0
            err = float(np.sqrt(np.mean((img - reference) ** 2)) / np.mean(reference))
            rows.append(
                {"renderer": name, "spp": spp, "rel_rmse": err, "seconds": seconds, "c": err * math.sqrt(seconds)}
            )
    c_ours = float(np.median([r["c"] for r in rows if r["renderer"] == "skytool"]))  # error * sqrt(time)
    c_mi = float(np.median([r["c"] for r in rows if r["renderer"] != "skytool"]))
    same_spp = [
        a["seconds"] / b["seconds"]
        for a in rows
        for b in rows
        if a["renderer"] == "skytool" and b["renderer"] != "skytool" and a["spp"] == b["spp"]
    ]
    return {
        "rows": rows,
        "time_ratio_at_equal_error": (c_ours / c_mi) ** 2,
        "time_ratio_at_equal_spp": float(np.median(same_spp)),
        "mean_ratio_skytool_over_mitsuba": float(np.mean(ref_ours) / np.mean(ref_theirs)),
        "rays": n,
        "variant": variant,
    }


def run(width: int = 512, plot: str | None = "bench_clouds.png", mitsuba: bool = True) -> dict[str, Any]:
    rows = quality(width)
    print(f"{'knob':<24}{'value':>7}{'rel. RMSE':>11}{'(ref. noise out)':>18}{'time [s]':>10}")
    for r in rows:
        corr = f"{r['rel_rmse_corrected']:.4f}" if "rel_rmse_corrected" in r else ""
        print(f"{r['knob']:<24}{r['value']:>7}{r['rel_rmse']:>11.4f}{corr:>18}{r['seconds']:>10.2f}")
    result: dict[str, Any] = {"quality": rows}
    if mitsuba:
        try:
            peer = versus_mitsuba(width)
        except ImportError as exc:
            print(f"Mitsuba comparison skipped: {exc}")
        else:
            result["mitsuba"] = peer
            print(f"\nsame {peer['rays']} rays, flat Earth, HG phase, directional sun and constant sky:")
            print(f"{'renderer':<32}{'spp':>5}{'rel. RMSE':>11}{'time [s]':>10}")
            for r in peer["rows"]:
                print(f"{r['renderer']:<32}{r['spp']:>5}{r['rel_rmse']:>11.4f}{r['seconds']:>10.2f}")
            print(f"skytool's time at equal error / Mitsuba's: {peer['time_ratio_at_equal_error']:.3f}")
            print(f"skytool's time at equal spp / Mitsuba's: {peer['time_ratio_at_equal_spp']:.3f}")
            print(
                f"mean radiance, skytool / Mitsuba (reference renders): {peer['mean_ratio_skytool_over_mitsuba']:.4f}"
            )
    if plot:
        _plot(rows, result.get("mitsuba"), plot)
        print(f"plot: {plot}")
    return result


def _plot(rows: list[dict[str, Any]], peer: dict[str, Any] | None, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    spp = [r for r in rows if r["knob"] == "spp"]
    axes[0].loglog([r["seconds"] for r in spp], [r["rel_rmse_corrected"] for r in spp], "o-", label="skytool, spp 1-16")
    for r in spp:
        axes[0].annotate(str(r["value"]), (r["seconds"], r["rel_rmse_corrected"]), fontsize=7)
    if peer:
        for name in sorted({r["renderer"] for r in peer["rows"]}):
            pts = [r for r in peer["rows"] if r["renderer"] == name]
            axes[0].loglog([r["seconds"] for r in pts], [r["rel_rmse"] for r in pts], "s--", label=f"{name} (flat, HG)")
    axes[0].set_xlabel("render time [s]")
    axes[0].set_ylabel("relative RMSE")
    axes[0].set_title("samples per pixel")
    axes[0].legend(fontsize=7)
    bounces = [r for r in rows if r["knob"].startswith("max_bounces")]
    axes[1].semilogx([r["value"] for r in bounces], [r["rel_rmse"] for r in bounces], "o-")
    axes[1].set_xlabel("max bounces")
    axes[1].set_ylabel("relative RMSE against the reference")
    axes[1].set_title("bounces (4 spp)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
