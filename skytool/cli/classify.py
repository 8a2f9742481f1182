"""``skytool classify``: per-pixel cloud classification of whole-sky images, and its training."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from skytool.classify.apply import classify_image
from skytool.classify.cloudmask import DEFAULT_METHOD, METHODS
from skytool.classify.features import FeatureConfig
from skytool.classify.fitting import collector, fit_new, fit_sun_stage_only, name_clusters
from skytool.classify.model import load_classifier
from skytool.classify.output import write_label_preview, write_labels
from skytool.classify.train import confusion_table, evaluate
from skytool.cli.image_input import (
    image_load_options,
    image_loader,
    image_options,
    image_sun_options,
    refuse_place_without_time,
)
from skytool.cli.options import (
    SEED,
    check_suffix,
    comma_list,
    emit_json,
    json_option,
    progress_bar,
    progress_option,
    refuse_overwrite,
)
from skytool.errors import ParameterError
from skytool.geometry.sun import SunPosition
from skytool.io.jsonout import write_json

method_option = click.option(
    "--method",
    type=click.Choice(METHODS),
    default=DEFAULT_METHOD,
    show_default=True,
    help="Cloud or sky: auto (threshold for 8-bit, kmeans for HDR), threshold (blue-red ratio, the sun's glare "
    "by the sky around it), nbr (the plain blue-red ratio baseline), adaptive (experimental: a per-image "
    "clear-sky surface), kmeans (the classifier decides cloud and type together). The type is the classifier's.",
)


class ClassifyGroup(click.Group):
    """``classify IMAGE ...`` is ``classify apply IMAGE ...``; a misspelt subcommand is an error."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            from difflib import get_close_matches
            from pathlib import Path

            near = get_close_matches(args[0], list(self.commands), n=1, cutoff=0.6)
            if near and not Path(args[0]).exists():
                raise click.UsageError(f"no subcommand {args[0]!r}: did you mean {near[0]!r}?", ctx=ctx)
            args = ["apply", *args]
        return super().parse_args(ctx, args)


@click.group("classify", cls=ClassifyGroup)
def classify() -> None:
    """Cloud classification: label every pixel of a sky image clear, cumulus, stratocumulus, cirrus
    or overcast (``classify IMAGE`` is ``classify apply IMAGE``).

    \b
    Classify: skytool classify sky.hdr -c classifier.npz -o labels.npz --preview labels.png
    Train:    skytool classify fit IMAGES... -o classifier.npz [--label-template '{dir}/{stem}_labels.png']
    Evaluate: skytool classify evaluate IMAGES... -c classifier.npz
    Data:     skytool classify synth -o DIR --split train --count 50
    """


@classify.command("apply")
@click.argument("images", nargs=-1, required=True)
@click.option(
    "-c", "--classifier", "classifier_path", required=True, type=click.Path(dir_okay=False), help="classifier.npz."
)
@click.option("-o", "--output", help="Write the label map and summary as labels.npz.")
@click.option("--preview", help="Write a colour-coded PNG of the labels over the image, with the legend.")
@json_option("the summary")
@click.option("--no-filter", is_flag=True, help="Keep the raw nearest-centre labels (no region filtering).")
@method_option
@image_options
@image_sun_options
@click.option(
    "--table",
    help="Many images (files, globs or folders): the table of results, one row per image (.csv or .parquet).",
)
@click.option("--labels-dir", help="Many images: where each image's labels.npz goes (default: beside the table).")
@click.option("--no-labels", is_flag=True, help="Many images: write the table only, no labels files.")
@click.option(
    "--time-from",
    default="auto",
    show_default=True,
    help="Many images: each image's time from auto (metadata, then EXIF), metadata, exif, none, or the "
    "file name, name:PATTERN (strptime, e.g. name:%Y%m%d_%H%M%S). With --lat/--lon it places the sun.",
)
@click.option("--timezone", help="Many images: the zone of times that carry none (UTC, +02:00, Africa/Cairo).")
@click.option("--camera", help="Many images: the table's camera column (default: each image's folder name).")
@click.option("--workers", type=click.IntRange(min=1), help="Many images: local Dask workers (default: one per core).")
@click.option("--scheduler", help="Many images: a Dask scheduler's address (tcp://host:8786) to run on instead.")
@click.option("--chunk", type=click.IntRange(min=1), help="Many images: images per Dask task (default: automatic).")
@click.option("--retry-failed", is_flag=True, help="Many images: classify again the images that failed before.")
@progress_option
def apply(
    images: tuple[str, ...],
    classifier_path: str,
    output: str | None,
    preview: str | None,
    json_path: str | None,
    no_filter: bool,
    method: str,
    sun: SunPosition | None,
    table: str | None,
    labels_dir: str | None,
    no_labels: bool,
    time_from: str,
    timezone: str | None,
    camera: str | None,
    workers: int | None,
    scheduler: str | None,
    chunk: int | None,
    retry_failed: bool,
    progress: bool,
    **opts: Any,
) -> None:
    """Classify the pixels of IMAGES (fisheye or lat-long EXR/HDR, or 8-bit JPEG/PNG).

    One image: prints a JSON summary (coverage per type, the dominant type, masked pixels by reason,
    the sun and the fitted clear sky). The sun comes from the options, the metadata, or the brightest
    spot. Many images (several files, globs or folders, with --table): one row per image in the
    table, on a local Dask cluster or --scheduler; a re-run skips the images already done.
    """
    batch_options = {"--labels-dir": labels_dir, "--no-labels": no_labels or None, "--workers": workers,
                     "--scheduler": scheduler, "--chunk": chunk, "--camera": camera, "--timezone": timezone,
                     "--retry-failed": retry_failed or None}  # fmt: skip
    single = len(images) == 1 and not Path(images[0]).is_dir() and table is None
    if single:
        given = [k for k, v in batch_options.items() if v is not None]
        if given:
            raise click.UsageError(f"{given[0]} is for many images: give --table too")
        _apply_one(images[0], classifier_path, output, preview, json_path, no_filter, method, sun, opts)
        return
    if table is None:
        raise click.UsageError("many images need --table OUT.csv (or .parquet) for their results")
    for name, value in (("-o", output), ("--preview", preview)):
        if value is not None:
            raise click.UsageError(f"{name} is for one image; many images write --table and --labels-dir")
    if sun is not None:
        raise click.UsageError(
            "many images take their suns from their own metadata or times (--time-from, --lat, --lon)"
        )
    from skytool.archive.classify import classify_archive

    summary = classify_archive(
        list(images), classifier_path, table, method=method, filtering=not no_filter,
        image_options=image_load_options(opts), lat=opts.get("lat"), lon=opts.get("lon"), time_from=time_from,
        timezone=timezone, camera=camera, labels_dir=None if no_labels else (labels_dir or ""),
        workers=workers, scheduler=scheduler, chunk=chunk, progress=progress, retry_failed=retry_failed,
    )  # fmt: skip
    emit_json(summary, json_path)
    if summary["failed"]:
        failed = f"{summary['failed']} of {summary['images']} images failed"
        click.echo(f"{failed}: see the status and error columns of {table}", err=True)
        raise click.exceptions.Exit(1)


def _apply_one(
    image: str,
    classifier_path: str,
    output: str | None,
    preview: str | None,
    json_path: str | None,
    no_filter: bool,
    method: str,
    sun: SunPosition | None,
    opts: dict[str, Any],
) -> None:
    """The single-image command, as it always was."""
    refuse_place_without_time(opts)
    if Path(image).is_dir():
        raise click.BadParameter(f"{image} is a folder: give --table for many images", param_hint="'IMAGES'")
    check_suffix(output, ".npz", "output")
    check_suffix(preview, ".png", "preview")
    check_suffix(json_path, ".json", "json")
    refuse_overwrite({"output": output, "preview": preview, "json": json_path},
                     {"IMAGE": image, "classifier": classifier_path})  # fmt: skip
    clf = load_classifier(classifier_path)
    clf.header.setdefault("source", classifier_path)
    sky = image_loader(opts, sun)(image)
    result = classify_image(sky, clf, filtering=not no_filter, method=method)
    summary = result.summary(sky)
    summary["method_option"] = method
    summary["classifier"] = classifier_path
    if output:
        write_labels(output, sky, result, summary)
        summary["output"] = output
    if preview:
        write_label_preview(preview, sky, result.labels)
        summary["preview"] = preview
    emit_json(summary, json_path)


@classify.command("fit")
@click.argument("images", nargs=-1, type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, help="Output classifier.npz.")
@click.option(
    "--label-template",
    "labels_template",
    help="Label maps per image, as a path template with {stem}, {name}, {dir} "
    "(EXR/PNG of class ids or labels.npz). Default: each EXR's label channel.",
)
@click.option("--clusters", type=click.IntRange(min=1), default=96, show_default=True, help="k-means clusters.")
@click.option("--patch-sizes", default="3,9,27,81", show_default=True, help="Patch sizes [working-grid px].")
@click.option("--work-size", type=click.IntRange(min=32), default=256, show_default=True, help="Working grid [px].")
@click.option(
    "--rows-per-image", type=click.IntRange(min=100), default=20000, show_default=True, help="Pixels sampled per image."
)
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option(
    "--augment/--no-augment",
    default=True,
    show_default=True,
    help="Give each training image a random camera: exposure, colour balance, a smooth field over the sky.",
)
@click.option(
    "--sun-stage/--no-sun-stage",
    default=True,
    show_default=True,
    help="With labels: fit a second stage that decides ice or water for cloud within 30 deg of the sun.",
)
@click.option(
    "--base",
    type=click.Path(dir_okay=False, exists=True),
    help="Keep this classifier's features, clusters and names, and fit only its sun stage on the labelled IMAGES.",
)
@click.option(
    "--cluster-labels", type=click.Path(dir_okay=False), help="A filled-in TOML template: names the clusters."
)
@click.option("--sheets", help="Directory for the contact sheets of unlabelled training (default: next to -o).")
@progress_option
@image_options
def fit(
    images: tuple[str, ...],
    output: str,
    labels_template: str | None,
    clusters: int,
    patch_sizes: str,
    work_size: int,
    rows_per_image: int,
    seed: int,
    augment: bool,
    sun_stage: bool,
    base: str | None,
    cluster_labels: str | None,
    sheets: str | None,
    progress: bool,
    **opts: Any,
) -> None:
    """Fit representative feature vectors (k-means) to IMAGES and name each by the training labels.

    Without labels, writes a contact sheet per cluster and a TOML template next to the output; name
    each cluster's type there and finish with ``classify fit --cluster-labels TEMPLATE -o OUT``.
    """
    check_suffix(output, ".npz", "output")
    refuse_overwrite({"output": output}, {"IMAGES": list(images), "base": base, "cluster_labels": cluster_labels})
    if cluster_labels:
        if images:
            raise click.UsageError("--cluster-labels names the clusters of an existing fit; give no IMAGES")
        emit_json(name_clusters(cluster_labels, output), None, indent=None)
        return
    if not images:
        raise click.UsageError("give the training IMAGES (or --cluster-labels TEMPLATE)")
    sizes = comma_list(patch_sizes, "patch_sizes", int, "3,9,27")
    if not sizes or min(sizes) < 1:
        raise ParameterError("patch_sizes", f"expected positive patch sizes, got {patch_sizes!r}")
    with progress_bar(progress, len(images), "features", "image") as bar:
        collect = collector(
            list(images),
            labels_template=labels_template,
            rows_per_image=rows_per_image,
            seed=seed,
            augment=augment,
            loader=image_loader(opts),
            progress=(lambda i, n: bar.update(1)) if bar is not None else None,
        )
        if base:
            summary = fit_sun_stage_only(base, output, collect, seed)
        else:
            try:
                config = FeatureConfig(patch_sizes=sizes, work_size=work_size)
            except ValueError as exc:
                raise ParameterError("patch_sizes", str(exc)) from None
            warn = lambda text: click.echo(text, err=True)  # noqa: E731
            summary = fit_new(
                collect, output, config, clusters=clusters, seed=seed, sun_stage=sun_stage, sheets=sheets, warn=warn
            )
    emit_json(summary, None, indent=None)


@classify.command("evaluate")
@click.argument("images", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-c", "--classifier", "classifier_path", required=True, type=click.Path(dir_okay=False))
@click.option(
    "--label-template",
    "labels_template",
    help="Label map path template ({stem}, {name}, {dir}); default: each EXR's label channel.",
)
@json_option("the full report (per image too)")
@method_option
@progress_option
@image_options
def evaluate_cmd(
    images: tuple[str, ...],
    classifier_path: str,
    labels_template: str | None,
    json_path: str | None,
    method: str,
    progress: bool,
    **opts: Any,
) -> None:
    """Per-pixel accuracy, confusion matrix, per-class F1 and whole-sky accuracy on labelled IMAGES."""
    check_suffix(json_path, ".json", "json")
    refuse_overwrite({"json": json_path}, {"IMAGES": list(images), "classifier": classifier_path})
    clf = load_classifier(classifier_path)
    with progress_bar(progress, len(images), "classify", "image") as bar:
        step = (lambda i, n: bar.update(1)) if bar is not None else None
        ev = evaluate(
            list(images), clf, labels=labels_template, loader=image_loader(opts), progress=step, method=method
        )
    report = ev.describe()
    report["classifier"] = classifier_path
    if json_path:
        write_json(json_path, report, indent=1)
    click.echo(
        f"images: {len(images)}; method {method}; cloud-vs-sky {100 * ev.cloud_sky_accuracy:.1f} % "
        f"(masked counts as wrong); pixel accuracy {100 * ev.pixel_accuracy:.1f} %; "
        f"whole-sky accuracy {100 * ev.whole_sky_accuracy:.1f} %; "
        f"masked {100 * ev.masked_fraction:.1f} % of the sky; {ev.seconds_per_image:.3f} s per image"
    )
    f1 = ev.f1()
    click.echo("F1: " + ", ".join(f"{k} {v:.3f}" if v == v else f"{k} - (absent)" for k, v in f1.items()))
    click.echo(confusion_table(ev))


@classify.command("synth")
@click.option("-o", "--output", "directory", required=True, help="Directory for the images (and a manifest).")
@click.option("--split", type=click.Choice(["train", "test"]), default="train", show_default=True)
@click.option("--count", type=click.IntRange(min=1), default=50, show_default=True)
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option(
    "--width", type=click.IntRange(min=32), default=192, show_default=True, help="Fisheye size; lat-long is 2x as wide."
)
@click.option("--spp", type=click.IntRange(min=1), default=24, show_default=True, help="Cloud samples per pixel.")
@click.option(
    "--projection",
    type=click.Choice(["both", "fisheye", "latlong"]),
    default="both",
    show_default=True,
)
@click.option("--previews", is_flag=True, help="Write a PNG next to every EXR.")
@click.option("--resume", is_flag=True, help="Keep the images already rendered (an interrupted or extended set).")
@progress_option
def synth(
    directory: str,
    split: str,
    count: int,
    seed: int,
    width: int,
    spp: int,
    projection: str,
    previews: bool,
    resume: bool,
    progress: bool,
) -> None:
    """Render a labelled synthetic set: every cloud type, mixed layers and clear skies; sun 5-80 deg.

    The train and test splits differ in seed and in sun elevation (alternating 5-deg bands), so a
    test set is always held out from a training set.
    """
    # Here, not above: rendering the set loads the cloud tracer (numba), which classifying does not need.
    from skytool.datasets.synth import make_set

    projections = ("fisheye", "latlong") if projection == "both" else (projection,)
    with progress_bar(progress, count, "render", "image") as bar:
        paths = make_set(
            directory,
            split,
            count,
            seed=seed,
            width=width,
            spp=spp,
            projections=projections,
            previews=previews,
            resume=resume,
            progress=(lambda i, n, name: bar.update(1)) if bar is not None else None,
        )
    emit_json({"directory": directory, "split": split, "images": len(paths)}, None, indent=None)
