"""The three ways ``classify fit`` makes a classifier: a new fit (named by labels, or left for naming
by contact sheets and a TOML template), naming an unlabelled fit from its filled-in template, and a
sun stage fitted on labelled images over a kept classifier."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from skytool.classify.features import FeatureConfig
from skytool.classify.model import fit_kmeans, fit_sun_stage, load_classifier, save_classifier
from skytool.classify.train import apply_cluster_labels, gather, write_contact_sheets, write_template
from skytool.errors import ParameterError

#: gather(config, rgb=False) -> the training rows of the images.
Collect = Callable[..., Any]


def collector(
    images: list[str],
    *,
    labels_template: str | None,
    rows_per_image: int,
    seed: int,
    augment: bool,
    loader: Callable[[str], Any],
    progress: Callable[[int, int], None] | None = None,
) -> Collect:
    """The function that gathers the training rows of ``images`` for a feature configuration."""

    def collect(config: FeatureConfig, rgb: bool = False) -> Any:
        return gather(
            images,
            config,
            labels=labels_template,
            rows_per_image=rows_per_image,
            seed=seed,
            keep_rgb=rgb,
            augment=augment,
            loader=loader,
            progress=progress,
        )

    return collect


def name_clusters(template: str, output: str) -> dict[str, Any]:
    """Name the clusters of an unlabelled fit from its filled-in TOML ``template``; write ``output``."""
    clf, source = apply_cluster_labels(template)
    header = save_classifier(output, clf, training_images=clf.header.get("training_images", []), unlabelled_fit=source)
    return {"output": output, "clusters": clf.k, "named_by": template, "named": header["named"]}


def fit_new(
    collect: Collect,
    output: str,
    config: FeatureConfig,
    *,
    clusters: int,
    seed: int,
    sun_stage: bool,
    sheets: str | None,
    warn: Callable[[str], None],
) -> dict[str, Any]:
    """Fit k-means representative vectors; named by the labels, or left with contact sheets and a
    template to name them by where the images have none."""
    t0 = time.perf_counter()
    data = collect(config, rgb=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clf = fit_kmeans(data.rows, data.labels, config, clusters=clusters, seed=seed, sun_stage=sun_stage)
    for w in caught:
        warn(f"warning: {w.message}")
    seconds = time.perf_counter() - t0
    extra = {"training_images": data.images, "fit_seconds": seconds, "feature_seconds": data.seconds}
    summary: dict[str, Any] = {"output": output, "images": len(data.images), "rows": int(data.rows.shape[0])}
    if data.labels is None:
        out = Path(output)
        sheet_dir = Path(sheets) if sheets else out.with_name(out.stem + "_clusters")
        paths = write_contact_sheets(sheet_dir, clf, data, seed=seed)
        save_classifier(output, clf, **extra)
        template = out.with_name(out.stem + "_labels.toml")
        write_template(template, output, clf, paths)
        summary.update(named=False, sheets=str(sheet_dir), template=str(template))
        warn(
            f"{output}: {clf.k} clusters, not named: name them in {template} (contact sheets in "
            f"{sheet_dir}/), then run skytool classify fit --cluster-labels {template} -o CLASSIFIER.npz"
        )
    else:
        save_classifier(output, clf, **extra)
        purity = clf.purity[~np.isnan(clf.purity)]
        summary.update(
            named=True,
            clusters=clf.k,
            classes_present=sorted({str(c) for c in clf.classes.tolist()}),
            mean_cluster_purity=float(purity.mean()) if purity.size else None,
            sun_stage=clf.header.get("sun_stage", {"fitted": False, "why": "--no-sun-stage"}),
        )
    summary["seconds"] = round(seconds, 2)
    return summary


def fit_sun_stage_only(base: str, output: str, collect: Collect, seed: int) -> dict[str, Any]:
    """The ``base`` classifier with a sun stage fitted on the labels of the rows ``collect`` gathers."""
    t0 = time.perf_counter()
    clf = load_classifier(base)
    if not clf.named:
        raise ParameterError("base", f"{base}: its clusters are not named yet")
    data = collect(clf.config)
    if data.labels is None:
        raise ParameterError("base", "fits the sun stage on labelled IMAGES, and these have no labels")
    stage, record = fit_sun_stage(data.rows, data.labels, clf.config, clf.mean, clf.scale, seed=seed)
    if stage is None:
        raise ParameterError("base", f"no sun stage can be fitted on these IMAGES: {record['why']}")
    clf.sun_stage = stage
    clf.header = {**clf.header, "sun_stage": record}
    seconds = time.perf_counter() - t0
    save_classifier(output, clf, sun_stage_base=base, sun_stage_images=data.images, sun_stage_fit_seconds=seconds)
    return {"output": output, "base": base, "images": len(data.images), "sun_stage": record}
