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
import os
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from skytool.bench import mitsuba_volume as peer
from skytool.bench.timing import process_time, run_process
from skytool.clouds.procedural import make_clouds
from skytool.clouds.types import CUMULUS, TYPES, Optics, mean_cosine
from skytool.clouds.volume import CloudVolume
from skytool.geometry import LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.io.exr import read_image
from skytool.metrics import relative_rmse, upper_weights
from skytool.photo.image import angle_to_sun
from skytool.render.cloudy import render_cloudy
from skytool.render.volume import integrator
from skytool.render.volume.packing import pack
from skytool.render.volume.render import CloudSettings, pixel_rays
from skytool.sky import make_sky
from skytool.sky.colour import LUMA

SUN = (30.0, 120.0)


def _scene() -> tuple[Any, Any, CloudVolume]:
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=SUN[0])
    return sky, sun_from_angles(*SUN), make_clouds("cumulus", seed=0)


def _render(width: int, spp: int, max_bounces: int, seed: int) -> tuple[np.ndarray, float]:
    image, seconds, _ = _render_settings(width, seed, spp=spp, max_bounces=max_bounces)
    return image, seconds


def _render_settings(width: int, seed: int, **knobs: Any) -> tuple[np.ndarray, float, dict[str, Any]]:
    """The benchmark scene with the CloudSettings ``knobs``: pixels, seconds and metadata. No solar disc:
    its 1e5 times brighter pixels would make the error that of the transmittance in front of the sun."""
    sky, sun, volume = _scene()
    t0 = time.perf_counter()
    result = render_cloudy(sky, LatLong(width), sun, [volume], CloudSettings(seed=seed, **knobs), sun_disk=False)
    return result.pixels, time.perf_counter() - t0, result.metadata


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


DEMO_SCENE = Path(__file__).resolve().parents[2] / "data_samples" / "cloudy_scene.toml"
#: Pixels this close to the sun [deg], and 1.5 pixels of the coarsest image more, are left out of the
#: demo scene's noise and mean: the disc's are 1e5 times the sky, and its transmittance alone would be
#: the figure.
DISC_ZONE_DEG = 3.0


def _upper_mean_and_weights(image: np.ndarray, sun: Any, zone_deg: float) -> tuple[np.ndarray, float]:
    """Solid-angle weights of the upper hemisphere outside the disc zone, and the luminance mean there."""
    proj = LatLong(image.shape[1])
    w, _ = upper_weights(proj)
    theta, phi, _ = proj.angles()
    w = w * (np.degrees(angle_to_sun(np.broadcast_to(theta, w.shape), phi, sun)) > zone_deg)
    lum = image[..., :3].astype(np.float64) @ LUMA.astype(np.float64)
    return w, float(np.sum(w * lum) / np.sum(w))


def _demo_sun() -> tuple[float, float]:
    scene = tomllib.loads(DEMO_SCENE.read_text())
    return float(scene["sun"]["elevation"]), float(scene["sun"]["azimuth"])


def demo_scene(
    width: int = 512,
    spp: int | None = None,
    denoise: bool | None = None,
    reference_width: int = 128,
    reference_spp: int = 1024,
) -> dict[str, Any]:
    """The demo's cloudy scene (``data_samples/cloudy_scene.toml``) as ``make demo`` renders it: two
    whole commands with independent seeds at ``width``, their wall time, the noise of one render (the
    relative RMSE between the two over the upper hemisphere, over sqrt 2, as the reconstruction
    estimates its error), and the mean luminance against a ``reference_spp`` render at
    ``reference_width`` (the pixels within DISC_ZONE_DEG of the sun left out of both)."""
    with tempfile.TemporaryDirectory(prefix="skytool-bench-") as tmp:
        base = ["render-envmap", "--scene", str(DEMO_SCENE), "--width", str(width), "--no-progress"]
        if spp is not None:
            base += ["--spp", str(spp)]
        if denoise is not None:
            base += ["--denoise" if denoise else "--no-denoise"]
        paths = [os.path.join(tmp, f"s{k}.exr") for k in (0, 1)]
        seconds = [process_time([*base, "--seed", str(k + 1), "-o", path], 1) for k, path in enumerate(paths)]
        a, b = (read_image(path) for path in paths)
        ref_path = os.path.join(tmp, "ref.exr")
        ref_args = ["--width", str(reference_width), "--spp", str(reference_spp), "--no-denoise", "--seed", "99"]
        ref_s = process_time(
            ["render-envmap", "--scene", str(DEMO_SCENE), *ref_args, "--no-progress", "-o", ref_path], 1
        )
        ref = read_image(ref_path).pixels
    zone = DISC_ZONE_DEG + 1.5 * 360.0 / min(width, reference_width)
    sun = sun_from_angles(*_demo_sun())
    w, mean_a = _upper_mean_and_weights(a.pixels, sun, zone)
    _, mean_b = _upper_mean_and_weights(b.pixels, sun, zone)
    _, mean_ref = _upper_mean_and_weights(ref, sun, zone)
    diff = (a.pixels[..., :3] - b.pixels[..., :3]).astype(np.float64)
    noise = float(np.sqrt(np.sum(w[..., None] * diff**2) / (3 * np.sum(w))) / (0.5 * (mean_a + mean_b)) / math.sqrt(2))
    return {
        "width": width,
        "spp": a.metadata.get("cloud_spp", spp),
        "denoised": bool(a.metadata.get("cloud_denoised", False)),
        "seconds": seconds,
        "noise": noise,
        "mean_ratio": 0.5 * (mean_a + mean_b) / mean_ref,
        "reference": {"width": reference_width, "spp": reference_spp, "seconds": ref_s},
        "sun_zone_deg": zone,
    }


def curves(
    width: int = 128,
    seeds: tuple[int, ...] = (1, 2, 3),
    spps: tuple[int, ...] = (4, 16, 64),
    targets: tuple[float, ...] = (0.3, 0.15, 0.075),
    reference_spp: int = 256,
) -> dict[str, Any]:
    """Error against time on the benchmark scene at ``width`` for three ways of spending samples: a
    fixed spp, ``--target-error`` (adaptive), and a fixed spp with ``--denoise``; over ``seeds``. The
    error is against two independent ``reference_spp`` renders, their noise taken out (the
    reference-noise-free relative RMSE of :func:`skytool.metrics.relative_rmse`)."""
    _render(32, 1, 4, 0)
    _render_settings(32, 0, spp=1, denoise=True)  # load the denoiser outside the timings (seconds, once)
    ref_a, ref_s, _ = _render_settings(width, 1001, spp=reference_spp)
    ref_b, _, _ = _render_settings(width, 1002, spp=reference_spp)
    proj = LatLong(width)
    ways: list[tuple[str, Any, dict[str, Any]]] = [
        *[("fixed spp", n, {"spp": n}) for n in spps],
        *[("adaptive", e, {"target_error": e, "max_spp": 1024}) for e in targets],
        *[("denoised", n, {"spp": n, "denoise": True}) for n in spps],
    ]
    rows: list[dict[str, Any]] = []
    for way, value, knobs in ways:
        errs, secs, spp_mean = [], [], []
        for seed in seeds:
            image, seconds, meta = _render_settings(width, seed, **knobs)
            errs.append(relative_rmse(image, ref_a, proj, pred_b=image, ref_b=ref_b))
            secs.append(seconds)
            spp_mean.append(float(meta.get("cloud_spp_mean", knobs.get("spp", 0))))
        rows.append(
            {
                "way": way,
                "value": value,
                "spp_mean": float(np.mean(spp_mean)),
                "rel_rmse": float(np.mean(errs)),
                "rel_rmse_sd": float(np.std(errs, ddof=1)) if len(errs) > 1 else 0.0,
                "seconds": float(np.mean(secs)),
                "seconds_sd": float(np.std(secs, ddof=1)) if len(secs) > 1 else 0.0,
            }
        )
    return {"width": width, "seeds": list(seeds), "reference_spp": reference_spp, "reference_s": ref_s, "rows": rows}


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

    # In a shuffled order, as render_clouds traces: numba splits the rays among its threads by count, and
    # the cloudy ones lie together in image order. Each ray's random stream follows its index, not its place.
    order = np.random.default_rng(0x5EED).permutation(n)

    def ours(spp: int, seed: int) -> np.ndarray:
        traced = integrator.Traced.zeros(n, 5)
        light = integrator.Light(np.full((8, 32, 3), sky_value), row, np.zeros(6))
        rays = integrator.Rays(np.zeros(3), np.ascontiguousarray(dirs[order]), zero, zero, order.astype(np.int64))
        integrator.render_pixels(packed.medium, light, rays, spp, 100000, seed, traced)
        out = np.empty(n)
        out[order] = traced.radiance[:, 1] + traced.trans * sky_value
        return out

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
    # At each error skytool reached: Mitsuba's time for that error, on the line through its own points
    # in log error / log time (a Monte Carlo renderer's slope is -2; the fit does not assume it).
    mi = [r for r in rows if r["renderer"] != "skytool"]
    slope, icept = np.polyfit(np.log([r["rel_rmse"] for r in mi]), np.log([r["seconds"] for r in mi]), 1)
    levels = [
        {
            "rel_rmse": r["rel_rmse"],
            "skytool_s": r["seconds"],
            "mitsuba_s": float(np.exp(icept + slope * math.log(r["rel_rmse"]))),
        }
        for r in rows
        if r["renderer"] == "skytool"
    ]
    for level in levels:
        level["speedup"] = level["mitsuba_s"] / level["skytool_s"]
    same_spp = [
        a["seconds"] / b["seconds"]
        for a in rows
        for b in rows
        if a["renderer"] == "skytool" and b["renderer"] != "skytool" and a["spp"] == b["spp"]
    ]
    return {
        "rows": rows,
        "time_ratio_at_equal_error": (c_ours / c_mi) ** 2,
        "levels": levels,
        "mitsuba_slope": float(slope),
        "time_ratio_at_equal_spp": float(np.median(same_spp)),
        "mean_ratio_skytool_over_mitsuba": float(np.mean(ref_ours) / np.mean(ref_theirs)),
        "rays": n,
        "variant": variant,
    }


def startup() -> dict[str, float]:
    """CPU-s of whole processes: a 32x16 1-spp cloud render (an upper bound of what a cloud render spends
    before tracing starts: its trace, disc and EXR take milliseconds), the same without clouds, and
    ``skytool --help``."""
    scene = str(DEMO_SCENE)
    with tempfile.TemporaryDirectory(prefix="skytool-bench-") as tmp:
        out = os.path.join(tmp, "o.exr")
        runs = {
            "cloud_command_cpu_s": [
                "render-envmap",
                "--scene",
                scene,
                "--width",
                "32",
                "--spp",
                "1",
                "--no-progress",
                "--no-denoise",
                "-o",
                out,
            ],
            "clear_command_cpu_s": ["render-envmap", "--width", "32", "--sun-elevation", "35", "-o", out],
            "help_cpu_s": ["--help"],
        }
        figures = {}
        for name, args in runs.items():
            times = []
            for _ in range(3):
                if os.path.exists(out):
                    os.remove(out)
                times.append(run_process(args)[1])
            figures[name] = float(np.median(times))
    return figures


def run(
    width: int = 512, plot: str | None = "bench_clouds.png", mitsuba: bool = True, demo: bool = True
) -> dict[str, Any]:
    result: dict[str, Any] = {"startup": startup()}
    st = result["startup"]
    print(
        f"start-up, CPU-s of a whole process: a 32x16 1-spp cloud render {st['cloud_command_cpu_s']:.2f}, the same "
        f"clear {st['clear_command_cpu_s']:.2f}, skytool --help {st['help_cpu_s']:.2f}\n"
    )
    if demo:
        d = demo_scene()
        result["demo_scene"] = d
        print(
            f"demo scene {d['width']}x{d['width'] // 2}, {d['spp']} spp, denoised {d['denoised']}: whole command "
            f"{max(d['seconds']):.1f} s (the slower of two seeds); noise of one render {d['noise']:.2%} (two seeds); "
            f"mean / {d['reference']['spp']}-spp reference at {d['reference']['width']} px: {d['mean_ratio']:.4f} "
            f"(sun's {d['sun_zone_deg']:.1f} deg left out)\n"
        )
    c = curves()
    result["curves"] = c
    print(
        f"error against time at {c['width']} px over seeds {c['seeds']} "
        f"(mean +- sd; reference {c['reference_spp']} spp x2):"
    )
    print(f"{'way':<12}{'value':>8}{'mean spp':>10}{'rel. RMSE':>18}{'time [s]':>16}")
    for r in c["rows"]:
        print(
            f"{r['way']:<12}{r['value']:>8g}{r['spp_mean']:>10.1f}{r['rel_rmse']:>10.4f} +- {r['rel_rmse_sd']:.4f}"
            f"{r['seconds']:>9.2f} +- {r['seconds_sd']:.2f}"
        )
    rows = quality(width)
    print(f"\n{'knob':<24}{'value':>7}{'rel. RMSE':>11}{'(ref. noise out)':>18}{'time [s]':>10}")
    for r in rows:
        corr = f"{r['rel_rmse_corrected']:.4f}" if "rel_rmse_corrected" in r else ""
        print(f"{r['knob']:<24}{r['value']:>7}{r['rel_rmse']:>11.4f}{corr:>18}{r['seconds']:>10.2f}")
    result["quality"] = rows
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
            for level in peer["levels"]:
                print(
                    f"  at rel. RMSE {level['rel_rmse']:.3f}: skytool {level['skytool_s']:.2f} s, Mitsuba "
                    f"{level['mitsuba_s']:.2f} s (its log-log line, slope {peer['mitsuba_slope']:.2f}): "
                    f"{level['speedup']:.1f}x"
                )
            print(f"skytool's time at equal spp / Mitsuba's: {peer['time_ratio_at_equal_spp']:.3f}")
            print(
                f"mean radiance, skytool / Mitsuba (reference renders): {peer['mean_ratio_skytool_over_mitsuba']:.4f}"
            )
    if plot:
        _plot(rows, c, result.get("mitsuba"), plot)
        print(f"plot: {plot}")
    return result


def _plot(rows: list[dict[str, Any]], c: dict[str, Any], peer: dict[str, Any] | None, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    for way, style in (("fixed spp", "o-"), ("adaptive", "s-"), ("denoised", "^-")):
        pts = [r for r in c["rows"] if r["way"] == way]
        ax.errorbar(
            [r["seconds"] for r in pts],
            [r["rel_rmse"] for r in pts],
            xerr=[r["seconds_sd"] for r in pts],
            yerr=[r["rel_rmse_sd"] for r in pts],
            fmt=style,
            capsize=3,
            label=way,
        )
        for r in pts:
            ax.annotate(f"{r['value']:g}", (r["seconds"], r["rel_rmse"]), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("render time [s]")
    ax.set_ylabel("relative RMSE (reference noise out)")
    ax.set_title(f"{c['width']} px, mean +- sd over {len(c['seeds'])} seeds")
    ax.legend(fontsize=7)
    ax = axes[1]
    spp = [r for r in rows if r["knob"] == "spp"]
    ax.loglog([r["seconds"] for r in spp], [r["rel_rmse_corrected"] for r in spp], "o-", label="skytool")
    for r in spp:
        ax.annotate(str(r["value"]), (r["seconds"], r["rel_rmse_corrected"]), fontsize=7)
    if peer:
        for name in sorted({r["renderer"] for r in peer["rows"]}):
            pts = [r for r in peer["rows"] if r["renderer"] == name]
            ax.loglog([r["seconds"] for r in pts], [r["rel_rmse"] for r in pts], "s--", label=f"{name} (flat, HG)")
    ax.set_xlabel("render time [s]")
    ax.set_ylabel("relative RMSE")
    ax.set_title("samples per pixel; against Mitsuba 3")
    ax.legend(fontsize=7)
    bounces = [r for r in rows if r["knob"].startswith("max_bounces")]
    axes[2].semilogx([r["value"] for r in bounces], [r["rel_rmse"] for r in bounces], "o-")
    axes[2].set_xlabel("max bounces")
    axes[2].set_ylabel("relative RMSE against the reference")
    axes[2].set_title("bounces (4 spp)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
