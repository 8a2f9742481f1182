"""``skytool bench reconstruct``: what cloud reconstruction accuracy costs in time.

* **Synthetic round trips.** A procedural cloud field (cumulus, stratocumulus or cirrus) is rendered
  at 512x256, classified with the shipped classifier, reconstructed at each ``--quality`` preset, and
  re-rendered. Errors are measured on one evaluation grid (lat-long, 128 wide) against the original
  volume rendered the same way, both as the noise-free estimate from two independent renders each:
  the relative RMSE on cloud pixels and the horizontal irradiance of the whole envmap (sun included),
  at the original sun and relit at another one.
  The RMSE is also given at a coarser scale (``skytool.metrics.COARSE_SIGMA_DEG``): both images
  smoothed within the cloud pixels, which keeps the shapes and their shading and leaves out each
  pixel's own detail.
* **Real captures** (``--captures``): the partly cloudy and the thin-cloud Poly Haven skies,
  reconstructed at the default preset, with the error of the re-rendering against the capture.

It prints a table and writes a PNG plot of error against reconstruction time. The reconstruction
depends on the path tracer's seed (its renders are noisy, and each pixel's density is solved from
them): with ``--seeds``, each row is the mean over several seeds, with each error's range under it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from skytool.classify.apply import classify_image
from skytool.classify.model import load_classifier
from skytool.clouds.procedural import make_clouds
from skytool.errors import ParameterError
from skytool.geometry import LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.metrics import COARSE_SIGMA_DEG, horizontal_irradiance, relative_rmse, sigma_px_of
from skytool.photo.image import angle_to_sun, load_sky_image
from skytool.reconstruct.pipeline import reconstruct
from skytool.reconstruct.quality import QUALITIES, SHAPE_DEFAULT, SHAPES
from skytool.render.cloudy import render_cloudy
from skytool.render.envmap import write_envmap
from skytool.render.volume.render import CloudSettings, sun_transmittance
from skytool.sky import make_sky
from skytool.sky.colour import LUMA
from skytool.sky.hosek_wilkie2012 import SOLAR_RADIUS_RAD

SCENES = {
    # name: (type, coverage, seed, sun elevation, sun azimuth)
    "cumulus": ("cumulus", 0.35, 3, 40.0, 120.0),
    "stratocumulus": ("stratocumulus", 0.6, 5, 30.0, 200.0),
    "cirrus": ("cirrus", 0.5, 7, 35.0, 90.0),
}
RELIT_SUN = (15.0, 250.0)
EVAL_WIDTH = 128
EVAL_SPP = 64
#: Pixels within this angle of the sun (the disc, on a 128-px grid) are left out of the RMSE.
SUN_EXCLUDE_DEG = 3.0
INPUT_WIDTH = 512
INPUT_SPP = 64
TURBIDITY = 3.0
#: The synthetic scenes have no air in front of their clouds: the classifier's training skies have none
#: (:mod:`skytool.datasets.synth`), and the reconstruction reads the switch from the input's effects.
AERIAL = False
#: The solves before today's, run beside it at the default preset: (shape prior, retyping of dense
#: stratocumulus): the solve before the shape prior, and the one before the retyping.
OTHER_SOLVES = (*((s, True) for s in SHAPES if s != SHAPE_DEFAULT), (SHAPE_DEFAULT, False))
CAPTURES = ("kloofendal_48d_partly_cloudy_puresky_1k.hdr", "wasteland_clouds_puresky_1k.hdr")


def _classifier() -> Any:
    path = Path(__file__).resolve().parents[2] / "data_samples" / "classifier.npz"
    return load_classifier(str(path)) if path.is_file() else None


def _renders(sky: Any, volumes: list[Any], sun: Any, seed: int, width: int, spp: int) -> list[Any]:
    proj = LatLong(width)
    return [
        render_cloudy(
            sky, proj, sun, volumes, CloudSettings(spp=spp, seed=seed + k, aerial=AERIAL), channels=("transmittance",)
        )
        for k in (0, 1)
    ]


def evaluate_pair(
    original: list[Any],
    rec: list[Any],
    sky_orig: Any,
    sky_rec: Any,
    sun: Any,
    width: int = EVAL_WIDTH,
    spp: int = EVAL_SPP,
    cache: dict[Any, list[Any]] | None = None,
) -> dict[str, Any]:
    """Noise-free relative RMSE on cloud pixels and irradiance error of ``rec`` against ``original``
    (whose two renders are kept in ``cache``, keyed by the sun, for the next preset)."""
    proj = LatLong(width)
    key = (id(original[0]) if original else None, sun.elevation_deg, sun.azimuth_deg, width, spp)
    if cache is not None and key in cache:
        oa, ob = cache[key]
    else:
        oa, ob = _renders(sky_orig, original, sun, 100, width, spp)
        if cache is not None:
            cache[key] = [oa, ob]
    ra, rb = _renders(sky_rec, rec, sun, 200, width, spp)
    theta, phi, _ = proj.angles()
    theta, phi = np.broadcast_to(theta, oa.pixels.shape[:2]), np.broadcast_to(phi, oa.pixels.shape[:2])
    # The solar disc is not a cloud pixel: 1e5 times brighter than a cloud, one pixel of it would be
    # the whole RMSE. It counts in the irradiance, where whether a cloud covers it matters most.
    disc = np.degrees(angle_to_sun(theta, phi, sun)) < SUN_EXCLUDE_DEG
    cloud = (oa.extra["transmittance"] < 0.95) | (ra.extra["transmittance"] < 0.95)
    cloud &= (theta < np.pi / 2) & ~disc
    e_o = 0.5 * (horizontal_irradiance(oa.pixels, proj) + horizontal_irradiance(ob.pixels, proj)) @ LUMA
    e_r = 0.5 * (horizontal_irradiance(ra.pixels, proj) + horizontal_irradiance(rb.pixels, proj)) @ LUMA
    pair = {"mask": cloud, "pred_b": rb.pixels, "ref_b": ob.pixels}
    return {
        "rel_rmse_cloud": relative_rmse(ra.pixels, oa.pixels, proj, **pair),
        # The same at a coarser scale: the shapes and their shading, without each pixel's own detail.
        "rel_rmse_cloud_coarse": relative_rmse(
            ra.pixels, oa.pixels, proj, **pair, sigma_px=sigma_px_of(COARSE_SIGMA_DEG, width)
        ),
        "coarse_sigma_deg": COARSE_SIGMA_DEG,
        "irradiance_rel": float(e_r / e_o - 1.0),
        "cloud_pixels": int(cloud.sum()),
        # Each volume's transmittance over the solar disc: the direct sunlight's share that reaches the
        # ground (the pixel at the sun averages 2.8 deg of sky, 30 times the disc's solid angle).
        "sun_transmittance": [
            sun_transmittance(original, sun, SOLAR_RADIUS_RAD),
            sun_transmittance(rec, sun, SOLAR_RADIUS_RAD),
        ],
    }


#: The original volumes of the scenes and their evaluation renders, shared by the presets of one run.
_ORIGINALS: dict[str, Any] = {}
_EVAL_CACHE: dict[Any, list[Any]] = {}


def round_trip(
    scene: str,
    preset: str,
    workdir: Path,
    classifier: Any = None,
    seed: int = 0,
    shape: str = SHAPE_DEFAULT,
    retype: bool = True,
) -> dict[str, Any]:
    """Render, classify, reconstruct (with the path tracer's ``seed``) and compare one synthetic scene at
    one preset (with the renderer's true labels when ``classifier`` is None)."""
    kind, coverage, scene_seed, elevation, azimuth = SCENES[scene]
    if scene not in _ORIGINALS:
        _ORIGINALS[scene] = make_clouds(kind, coverage=coverage, seed=scene_seed)
    volume = _ORIGINALS[scene]
    sun = sun_from_angles(elevation, azimuth)
    sky = make_sky("hosek", turbidity=TURBIDITY, albedo=0.2, sun_elevation_deg=elevation)
    path = workdir / f"{scene}.exr"
    if not path.is_file():
        settings = CloudSettings(spp=INPUT_SPP, seed=scene_seed, aerial=AERIAL)
        result = render_cloudy(sky, LatLong(INPUT_WIDTH), sun, [volume], settings, channels=("label",))
        write_envmap(result, str(path))
    image = load_sky_image(str(path))
    if classifier is not None:
        labels = classify_image(image, classifier).labels
        label_source = "classifier"
    else:
        labels = image.extra["label"].astype(np.uint8)
        label_source = "truth"
    t0 = time.perf_counter()
    rec = reconstruct(image, labels, QUALITIES[preset], seed=seed, final_renders=False, shape=shape, retype=retype)
    seconds = time.perf_counter() - t0
    row: dict[str, Any] = {"scene": scene, "quality": preset, "labels": label_source, "shape": shape, "seed": seed,
                           "retype": retype, "seconds": seconds}  # fmt: skip
    fitted = rec.sky
    row["original_sun"] = evaluate_pair([volume], rec.volumes, sky, fitted, sun, cache=_EVAL_CACHE)
    relit = sun_from_angles(*RELIT_SUN)
    sky_relit = make_sky("hosek", turbidity=TURBIDITY, albedo=0.2, sun_elevation_deg=relit.elevation_deg)
    sky_rec = make_sky("hosek", turbidity=rec.fit.turbidity, albedo=0.2, sun_elevation_deg=relit.elevation_deg)
    row["relit"] = evaluate_pair([volume], rec.volumes, sky_relit, sky_rec, relit, cache=_EVAL_CACHE)
    return row


def capture(
    path: Path,
    classifier: Any,
    preset: str = "default",
    seed: int = 0,
    shape: str = SHAPE_DEFAULT,
    retype: bool = True,
) -> dict[str, Any]:
    """Reconstruct a real capture from the shipped classifier's labels; the error against the capture."""
    image = load_sky_image(str(path))
    labels = classify_image(image, classifier).labels
    t0 = time.perf_counter()
    rec = reconstruct(image, labels, QUALITIES[preset], seed=seed, shape=shape, retype=retype)
    return {
        "capture": path.name,
        "quality": preset,
        "shape": shape,
        "retype": retype,
        "seed": seed,
        "seconds": time.perf_counter() - t0,
        "sun_elevation_deg": rec.sun.elevation_deg,
        "sun_source": image.sun_source,
        "cloud_pixels": rec.summary["work_grid"]["cloud_pixels"],
        **rec.summary["error"],
    }


def _solve_name(shape: str, retype: bool) -> str:
    """A row's solve, after its scene's name: nothing for today's."""
    return ("" if shape == SHAPE_DEFAULT else f" ({shape})") + ("" if retype else " (no retype)")


def combine_seeds(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The rows of one scene (or capture) and preset at several seeds, as one: every number is the seeds'
    mean, ``seeds`` lists them, and ``range`` holds each number's (min, max) over them."""

    def merge(values: list[Any], pick: Callable[[list[float]], Any]) -> Any:
        first = values[0]
        if isinstance(first, dict):
            return {k: merge([v[k] for v in values], pick) for k in first if k != "seed"}
        if isinstance(first, list):
            return [merge([v[i] for v in values], pick) for i in range(len(first))]
        if isinstance(first, (int, float)) and not isinstance(first, bool):
            return pick([float(v) for v in values])
        return first

    out = merge(rows, lambda v: float(np.mean(v)))
    out["seeds"] = [r["seed"] for r in rows]
    out["range"] = merge(rows, lambda v: (min(v), max(v)))
    return out


def _pair(values: list[float]) -> str:
    return f"{values[0]:.2f}->{values[1]:.2f}"


def _spread(row: dict[str, Any], keys: Sequence[tuple[str, ...]], labels: list[str], signed: set[str]) -> str:
    """One line: each error's range over the seeds of ``row``, in percent."""
    parts = []
    for key, label in zip(keys, labels, strict=True):
        span = row["range"]
        for k in key:
            span = span[k]
        lo, hi = span
        fmt = "{:+.1f}" if label in signed else "{:.1f}"
        parts.append(f"{label} {fmt.format(100 * lo)} to {fmt.format(100 * hi)} %")
    return f"    over seeds {','.join(str(s) for s in row['seeds'])}: " + ", ".join(parts)


def run(
    scenes: tuple[str, ...] = ("cumulus",),
    presets: tuple[str, ...] = ("draft", "default", "high"),
    captures: str | None = None,
    plot: str | None = "bench_reconstruct.png",
    workdir: str = "out/bench_reconstruct",
    seeds: tuple[int, ...] = (0,),
) -> list[dict[str, Any]]:
    """The table (and plot) of every scene at every preset; with several ``seeds``, each row is the
    mean of the reconstructions with those seeds of the path tracer (the input and the original's
    renders stay the same), and a line under it gives each error's range."""
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    classifier = _classifier()
    rows = []
    coarse = f"at {COARSE_SIGMA_DEG:g}d"
    print(
        f"{'scene':<20} {'quality':<8} {'time [s]':>9} {'rel RMSE':>9} {coarse:>8} {'irrad.':>8} "
        f"{'relit RMSE':>11} {coarse:>8} {'relit irr.':>10} {'T sun':>11} {'T relit':>11}"
    )
    # With the classifier's labels, as a user would run it; at the default preset also with the true
    # labels, which separates the classification's share of the error from the reconstruction's.
    # Today's solve beside the one before the shape priors (``hull``) and the one before the retyping of
    # dense stratocumulus (``no retype``), at the default preset.
    runs = [(s, p, classifier, SHAPE_DEFAULT, True) for s in scenes for p in presets]
    if "default" in presets and classifier is not None:
        runs += [(s, "default", None, SHAPE_DEFAULT, True) for s in scenes]
        runs += [(s, "default", classifier, shape, retype) for s in scenes for shape, retype in OTHER_SOLVES]
    metrics = ("rel_rmse_cloud", "rel_rmse_cloud_coarse", "irradiance_rel")
    errors = [(sun, m) for sun in ("original_sun", "relit") for m in metrics]
    names = ["RMSE", coarse, "irradiance", "relit RMSE", f"relit {coarse}", "relit irradiance"]
    for scene, preset, clf, shape, retype in runs:
        r = combine_seeds([round_trip(scene, preset, work, clf, seed, shape, retype) for seed in seeds])
        rows.append(r)
        o, rl = r["original_sun"], r["relit"]
        name = scene + ("" if clf is not None else " (true)") + _solve_name(shape, retype)
        print(
            f"{name:<20} {preset:<8} {r['seconds']:9.1f} {100 * o['rel_rmse_cloud']:8.1f}% "
            f"{100 * o['rel_rmse_cloud_coarse']:7.1f}% {100 * o['irradiance_rel']:+7.1f}% "
            f"{100 * rl['rel_rmse_cloud']:10.1f}% {100 * rl['rel_rmse_cloud_coarse']:7.1f}% "
            f"{100 * rl['irradiance_rel']:+9.1f}% "
            f"{_pair(o['sun_transmittance']):>11} {_pair(rl['sun_transmittance']):>11}",
            flush=True,
        )
        if len(seeds) > 1:
            print(_spread(r, errors, names, {"irradiance", "relit irradiance"}), flush=True)
    print("  T sun, T relit: the transmittance over the solar disc of the original volume -> the reconstruction")
    base = rows[0]["seconds"] if rows else 1.0
    for r in rows:
        what = f"{r['scene']} {r['quality']} ({r['labels']} labels{_solve_name(r['shape'], r['retype'])})"
        print(f"  {what}: time x{r['seconds'] / base:.2f} of the first row")
    if captures and classifier is not None:
        present = [name for name in CAPTURES if (Path(captures) / name).is_file()]
        if not present:
            raise ParameterError("captures", f"{captures}: holds none of {', '.join(CAPTURES)}")
        print(f"\n{'capture':<46} {'time [s]':>9} {'rel RMSE':>9} {coarse:>8} {'irrad.':>8}")
        for name, (shape, retype) in ((n, v) for n in present for v in ((SHAPE_DEFAULT, True), *OTHER_SOLVES)):
            c = combine_seeds([capture(Path(captures) / name, classifier, seed=seed, shape=shape, retype=retype)
                               for seed in seeds])  # fmt: skip
            rows.append(c)
            label = name + _solve_name(shape, retype)
            print(
                f"{label:<46} {c['seconds']:9.1f} {100 * c['rel_rmse_cloud']:8.1f}% "
                f"{100 * c['rel_rmse_cloud_coarse']:7.1f}% {100 * c['irradiance_rel']:+7.1f}%"
            )
            if len(seeds) > 1:
                keys = [("rel_rmse_cloud",), ("rel_rmse_cloud_coarse",), ("irradiance_rel",)]
                print(_spread(c, keys, names[:3], {"irradiance"}), flush=True)
    if plot:
        _plot([r for r in rows if "scene" in r], plot)
        print(f"plot: {plot}")
    return rows


def _plot(rows: list[dict[str, Any]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for i, scene in enumerate(dict.fromkeys(r["scene"] for r in rows)):
        mine = [r for r in rows if r["scene"] == scene and r["labels"] == "classifier"]
        pts = [r for r in mine if r["shape"] == SHAPE_DEFAULT and r.get("retype", True)]
        for j, r in enumerate(r for r in mine if r not in pts):  # the solves before today's
            for k, sun in enumerate(("original_sun", "relit")):
                axes[0].plot(r["seconds"], 100 * r[sun]["rel_rmse_cloud"], "x+"[j % 2], c=f"C{i}", ms=8,
                             label=f"{scene},{_solve_name(r['shape'], r.get('retype', True))}"
                             + (", relit" if k else ""))  # fmt: skip
                axes[1].plot(r["seconds"], 100 * abs(r[sun]["irradiance_rel"]), "x", c=f"C{i}", ms=8)
        t = [r["seconds"] for r in pts]
        c = f"C{i}"  # one colour per scene
        axes[0].plot(t, [100 * r["original_sun"]["rel_rmse_cloud"] for r in pts], "o-", c=c, label=f"{scene}")
        if pts and len(pts[0]["seeds"]) > 1:  # the range over the seeds
            for sun in ("original_sun", "relit"):
                lo = [100 * r["range"][sun]["rel_rmse_cloud"][0] for r in pts]
                hi = [100 * r["range"][sun]["rel_rmse_cloud"][1] for r in pts]
                axes[0].vlines(t, lo, hi, colors=c, alpha=0.5)
                spans = [r["range"][sun]["irradiance_rel"] for r in pts]
                lo = [0.0 if a < 0 < b else 100 * min(abs(a), abs(b)) for a, b in spans]
                axes[1].vlines(t, lo, [100 * max(abs(a), abs(b)) for a, b in spans], colors=c, alpha=0.5)
        axes[0].plot(t, [100 * r["relit"]["rel_rmse_cloud"] for r in pts], "s--", c=c, label=f"{scene}, relit")
        coarse = [100 * r["original_sun"]["rel_rmse_cloud_coarse"] for r in pts]
        axes[0].plot(t, coarse, "^:", c=c, label=f"{scene}, at {COARSE_SIGMA_DEG:g} deg")
        axes[1].plot(t, [100 * abs(r["original_sun"]["irradiance_rel"]) for r in pts], "o-", c=c, label=f"{scene}")
        axes[1].plot(t, [100 * abs(r["relit"]["irradiance_rel"]) for r in pts], "s--", c=c, label=f"{scene}, relit")
        for r, x in zip(pts, t, strict=True):
            axes[0].annotate(r["quality"], (x, 100 * r["original_sun"]["rel_rmse_cloud"]), fontsize=8)
    axes[0].set(xlabel="reconstruction time [s]", ylabel="relative RMSE on cloud pixels [%]", xscale="log")
    axes[1].set(xlabel="reconstruction time [s]", ylabel="|irradiance error| [%]", xscale="log")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("skytool reconstruct-clouds: error against time per --quality preset")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
