"""``skytool bench classify``: what classification accuracy costs in time.

* fitting a classifier on 50 labelled images (features, LDA and k-means);
* classifying one 1024x1024 fisheye image (a held-out synthetic sky, resampled up);
* a sweep over patch sizes and cluster counts: held-out per-pixel and whole-sky accuracy against the
  time to classify one image (thesis Fig. 7.5, with time added), as a table and a PNG plot.
"""

from __future__ import annotations

import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from skytool.classify.apply import classify_image
from skytool.classify.features import FeatureConfig
from skytool.classify.model import fit_kmeans
from skytool.classify.train import confusion_table, evaluate, gather
from skytool.errors import ParameterError
from skytool.geometry import Fisheye
from skytool.io.exr import write_exr
from skytool.photo.image import load_sky_image

PATCH_SETS: tuple[tuple[int, ...], ...] = ((3,), (3, 9), (3, 9, 27), (3, 9, 27, 81))
CLUSTERS = (32, 96)


def _images(directory: str, split: str) -> list[str]:
    paths = sorted(str(p) for p in Path(directory).glob(f"{split}_*.exr"))
    if not paths:
        raise ParameterError(
            split, f"{directory}: holds no {split}_*.exr images (make them with skytool classify synth)"
        )
    return paths


def upsampled_image(path: str, size: int, out: str) -> str:
    """A ``size`` x ``size`` fisheye copy of a synthetic fisheye or lat-long image, for timing."""

    image = load_sky_image(path, detect_sun=False)
    fish = Fisheye(size, size)
    theta, phi, inside = fish.angles()
    x, y, ok = image.projection.pixel_of(theta, phi)
    h, w = image.shape
    ix = np.clip(np.asarray(x).astype(int), 0, w - 1)
    iy = np.clip(np.asarray(y).astype(int), 0, h - 1)
    pixels = np.where((inside & ok)[..., None], image.pixels[iy, ix], 0.0).astype(np.float32)
    meta = {k: v for k, v in image.metadata.items() if k.startswith("sun_")}
    meta.update(fish.describe())
    meta["kind"] = "envmap"
    write_exr(out, pixels, meta)
    return out


def run(
    train_dir: str | None,
    test_dir: str | None = None,
    *,
    fit_images: int = 50,
    plot: str | None = "bench_classify.png",
    patch_sets: tuple[tuple[int, ...], ...] = PATCH_SETS,
    clusters: tuple[int, ...] = CLUSTERS,
    captures: str | None = None,
    labels: str | None = None,
    cameras: int = 3,
    classifier: str | None = None,
) -> dict[str, Any]:
    """On a synthetic set (``train_dir``): the fit time on ``fit_images`` images, the time of one
    1024x1024 image, the held-out accuracy of the default fit, and the sweep of patch sizes and
    clusters (accuracy against time). On real ``captures`` with ``labels``: every method's cloud-vs-sky
    accuracy (:mod:`skytool.bench.classify_real`), with ``classifier`` or the default fit."""
    result: dict[str, Any] = {}
    default = None
    if train_dir is not None:
        train = _images(train_dir, "train")
        test = _images(test_dir or train_dir, "test")
        default = _fit_default(train[:fit_images], result)
        _time_one_big_image(test[0], default, result)
        ev = evaluate(test, default)
        result["default"] = ev.describe()
        print(
            f"\nheld-out test set ({len(test)} images, other seeds and sun elevations): "
            f"pixel accuracy {100 * ev.pixel_accuracy:.1f} %, whole-sky {100 * ev.whole_sky_accuracy:.1f} %"
        )
        print("F1: " + ", ".join(f"{k} {v:.3f}" for k, v in ev.f1().items()))
        print(confusion_table(ev))
    if captures is not None and labels is not None:
        from skytool.bench.classify_real import run_real
        from skytool.classify.model import load_classifier

        clf = load_classifier(classifier) if classifier is not None else default
        if clf is None:
            raise ParameterError("classifier", "the real captures need a classifier (-c) or a synthetic set to fit")
        result["real"] = run_real(captures, labels, clf, cameras=cameras)
    if train_dir is not None:
        result["sweep"] = _sweep(train, test, patch_sets, clusters)
        if plot:
            _plot(result["sweep"], plot)
            print(f"plot: {plot}")
    return result


def _fit_quietly(data: Any, config: FeatureConfig, **kwargs: Any) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fit_kmeans(data.rows, data.labels, config, **kwargs)


def _fit_default(use: list[str], result: dict[str, Any]) -> Any:
    """Fitting on ``use``, default settings, from the files."""
    config = FeatureConfig()
    t0 = time.perf_counter()
    data = gather(use, config, augment=True)
    default = _fit_quietly(data, config)
    fit_s = time.perf_counter() - t0
    result["fit"] = {"images": len(use), "seconds": fit_s, "feature_seconds": data.seconds}
    print(
        f"fit on {len(use)} images (default settings, with augmented copies): {fit_s:.1f} s "
        f"({data.seconds:.1f} s of it features)"
    )
    return default


def _time_one_big_image(path: str, clf: Any, result: dict[str, Any]) -> None:
    """Classifying one test image resampled up to 1024x1024, reading and masking included."""
    with tempfile.TemporaryDirectory() as tmp:
        big = upsampled_image(path, 1024, str(Path(tmp) / "big.exr"))
        times = []
        for _ in range(4):
            t0 = time.perf_counter()
            classify_image(load_sky_image(big), clf)
            times.append(time.perf_counter() - t0)
        t_big = float(np.median(times[1:]))
        t0 = time.perf_counter()
        load_sky_image(big)
        t_read = time.perf_counter() - t0
    result["classify_1024"] = {"seconds": t_big, "read_and_mask_seconds": t_read}
    print(f"classify one 1024x1024 fisheye: {t_big:.3f} s (median of 3, reading and masking {t_read:.3f} s of it)")


def _sweep(
    train: list[str], test: list[str], patch_sets: tuple[tuple[int, ...], ...], clusters: tuple[int, ...]
) -> list[dict[str, Any]]:
    """Held-out accuracy against the time per image, each classifier fitted on all training images."""
    rows = []
    print(f"\n{'patch sizes':<14}{'clusters':>9}{'pixel acc.':>11}{'whole-sky':>10}{'s / image':>10}{'fit [s]':>9}")
    for sizes in patch_sets:
        cfg = FeatureConfig(patch_sizes=sizes)
        d = gather(train, cfg, augment=True)
        for k in clusters:
            t0 = time.perf_counter()
            clf = _fit_quietly(d, cfg, clusters=k)
            fit_k = time.perf_counter() - t0 + d.seconds
            e = evaluate(test, clf)
            rows.append(
                {
                    "patch_sizes": list(sizes),
                    "clusters": clf.k,
                    "pixel_accuracy": e.pixel_accuracy,
                    "whole_sky_accuracy": e.whole_sky_accuracy,
                    "seconds_per_image": e.seconds_per_image,
                    "fit_seconds": fit_k,
                }
            )
            label = ",".join(str(s) for s in sizes)
            print(
                f"{label:<14}{clf.k:>9}{100 * e.pixel_accuracy:>10.1f}%{100 * e.whole_sky_accuracy:>9.1f}%"
                f"{e.seconds_per_image:>10.3f}{fit_k:>9.1f}"
            )
    return rows


def _plot(rows: list[dict[str, Any]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    sets = sorted({tuple(r["patch_sizes"]) for r in rows}, key=lambda t: (len(t), t))
    names = [",".join(str(v) for v in t) for t in sets]
    for k in sorted({r["clusters"] for r in rows}):
        pts = sorted((r for r in rows if r["clusters"] == k), key=lambda r: sets.index(tuple(r["patch_sizes"])))
        x = [sets.index(tuple(r["patch_sizes"])) for r in pts]
        axes[0].plot(x, [100 * r["pixel_accuracy"] for r in pts], "o-", label=f"{k} clusters")
        axes[1].plot(
            [r["seconds_per_image"] for r in pts], [100 * r["pixel_accuracy"] for r in pts], "o", label=f"{k} clusters"
        )
        for r in pts:
            axes[1].annotate(
                ",".join(str(v) for v in r["patch_sizes"]),
                (r["seconds_per_image"], 100 * r["pixel_accuracy"]),
                fontsize=7,
            )
    axes[0].set_xticks(range(len(sets)), names)
    axes[0].set_xlabel("patch sizes [working-grid px]")
    axes[0].set_ylabel("held-out per-pixel accuracy [%]")
    axes[0].set_title("accuracy by patch sizes and cluster count")
    axes[1].set_xlabel("time to classify one image [s]")
    axes[1].set_ylabel("held-out per-pixel accuracy [%]")
    axes[1].set_title("accuracy against time (labels: patch sizes)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
