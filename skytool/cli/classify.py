"""``skytool classify``: per-pixel cloud types of whole-sky images.

``skytool classify IMAGE -c classifier.npz -o labels.npz`` applies a classifier; the subcommands
``fit``, ``evaluate`` and ``synth`` train one, score one on a labelled set, and render a labelled
synthetic set.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from skytool.cli.options import sun_options


class ClassifyGroup(click.Group):
    """``classify IMAGE ...`` is ``classify apply IMAGE ...``."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help"):
            args = ["apply", *args]
        return super().parse_args(ctx, args)


def projection_options(f: Any) -> Any:
    decorators = [
        click.option(
            "--projection",
            type=click.Choice(["latlong", "fisheye"]),
            help="The image's projection; default: its metadata, else lat-long if W = 2H, else fisheye.",
        ),
        click.option(
            "--fisheye-mapping", type=click.Choice(["equidistant", "equisolid"]), help="Fisheye lens mapping."
        ),
        click.option(
            "--fisheye-radius", type=click.FloatRange(min=1.0), help="Horizon circle radius [px] (default: detected)."
        ),
        click.option("--fisheye-cx", type=float, help="Circle centre x [px] (default: detected)."),
        click.option("--fisheye-cy", type=float, help="Circle centre y [px] (default: detected)."),
        click.option("--fisheye-rotation", type=float, help="Image angle of north, clockwise from up [deg]."),
        click.option(
            "--fisheye-flip/--no-fisheye-flip",
            default=None,
            help="East on the right (as on a map) instead of as seen looking up.",
        ),
        click.option(
            "--saturation",
            type=click.FloatRange(min=0.0, min_open=True),
            help="Pixel value at which the camera clips (default: 0.985 for 8-bit, else a plateau at the maximum).",
        ),
    ]
    for d in reversed(decorators):
        f = d(f)
    return f


def _loader(opts: dict[str, Any], sun: Any = None) -> Any:
    from skytool.photo.image import load_sky_image

    keys = (
        "projection",
        "fisheye_mapping",
        "fisheye_radius",
        "fisheye_cx",
        "fisheye_cy",
        "fisheye_rotation",
        "fisheye_flip",
    )
    proj: dict[str, Any] = {k: opts[k] for k in keys if opts.get(k) is not None}
    saturation = opts.get("saturation")

    def load(path: str) -> Any:
        return load_sky_image(path, sun=sun, saturation=saturation, **proj)

    return load


def _progress(enabled: bool, total: int, label: str) -> Any:
    if not enabled or total < 2:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=total, desc=label, unit="image", file=sys.stderr, leave=False)

    def step(i: int, n: int) -> None:
        bar.update(1)

    return step, bar


@click.group("classify", cls=ClassifyGroup)
def classify() -> None:
    """Per-pixel cloud types (clear, cumulus, stratocumulus, cirrus, overcast, masked) of whole-sky images.

    \b
    Apply:    skytool classify IMAGE -c classifier.npz -o labels.npz --preview labels.png
    Train:    skytool classify fit IMAGES... -o classifier.npz [--labels '{dir}/{stem}_labels.png']
    Score:    skytool classify evaluate IMAGES... -c classifier.npz
    Data:     skytool classify synth -o DIR --split train --count 50
    """


@classify.command("apply")
@click.argument("image", type=click.Path(dir_okay=False))
@click.option(
    "-c", "--classifier", "classifier_path", required=True, type=click.Path(dir_okay=False), help="classifier.npz."
)
@click.option("-o", "--output", help="Write the label map and summary as labels.npz.")
@click.option("--preview", help="Write a colour-coded PNG of the labels over the image.")
@click.option("--json", "json_path", help="Also write the JSON summary to this file.")
@click.option("--no-filter", is_flag=True, help="Keep the raw nearest-centre labels (no region filtering).")
@projection_options
@sun_options
def apply(
    image: str,
    classifier_path: str,
    output: str | None,
    preview: str | None,
    json_path: str | None,
    no_filter: bool,
    sun_elevation: float | None,
    sun_azimuth: float | None,
    time_: str | None,
    lat: float | None,
    lon: float | None,
    **opts: Any,
) -> None:
    """Classify the pixels of IMAGE (fisheye or lat-long EXR/HDR, or 8-bit JPEG/PNG).

    Prints a JSON summary: coverage per type, the dominant type, masked pixels by reason, the sun and
    the fitted clear sky. The sun comes from the options, the metadata, or the brightest spot.
    """
    from skytool.classify.apply import classify_image
    from skytool.classify.model import load_classifier
    from skytool.cli.options import optional_sun

    for target, ext, option in ((output, ".npz", "output"), (preview, ".png", "preview"), (json_path, ".json", "json")):
        if target is not None and not target.lower().endswith(ext):
            raise click.BadParameter(f"must be a {ext} file, got {target}", param_hint=f"'--{option}'")
    sun = optional_sun(sun_elevation, sun_azimuth, time_, lat, lon)
    clf = load_classifier(classifier_path)
    clf.header.setdefault("source", classifier_path)
    sky = _loader(opts, sun)(image)
    result = classify_image(sky, clf, filtering=not no_filter)
    summary = result.summary(sky)
    summary["classifier"] = classifier_path
    if output:
        write_labels(output, sky, result, summary)
        summary["output"] = output
    if preview:
        write_label_preview(preview, sky, result.labels)
        summary["preview"] = preview
    text = json.dumps(summary, indent=2)
    if json_path:
        from skytool.io.atomic import atomic_path

        with atomic_path(Path(json_path)) as tmp:
            tmp.write_text(text + "\n")
    click.echo(text)


def write_labels(path: str, sky: Any, result: Any, summary: dict[str, Any]) -> None:
    from skytool.clouds.types import LABEL_NAMES, MASKED
    from skytool.io.artefacts import write_npz

    write_npz(
        path,
        "labels",
        {"label": result.labels},
        units="class ids (uint8)",
        class_names={**{str(k): v for k, v in LABEL_NAMES.items()}, str(MASKED): "masked"},
        label_convention="label[row, col] for the image's pixel (col, row); 255 masked",
        source_image=sky.path,
        shape=list(result.labels.shape),
        **sky.projection.describe(),
        summary=summary,
    )


PALETTE = {
    0: (60, 120, 230),  # clear: blue
    1: (250, 250, 250),  # cumulus: white
    2: (250, 190, 60),  # stratocumulus: amber
    3: (80, 230, 230),  # cirrus: cyan
    4: (150, 150, 150),  # overcast: grey
    255: (0, 0, 0),  # masked: black
}


def write_label_preview(path: str, sky: Any, labels: Any) -> None:
    """The tone-mapped image and its labels side by side (colours in PALETTE)."""
    import numpy as np

    from skytool.io.preview import auto_exposure, tonemap, write_png

    if not path.lower().endswith(".png"):
        raise click.BadParameter(f"must be a .png file, got {path}", param_hint="'--preview'")
    valid = labels != 255
    img = tonemap(sky.pixels, auto_exposure(sky.pixels, valid))
    colours = np.zeros((*labels.shape, 3), dtype=np.uint8)
    for k, rgb in PALETTE.items():
        colours[labels == k] = rgb
    blend = np.where(valid[..., None], (0.45 * img + 0.55 * colours).astype(np.uint8), img // 3)
    write_png(path, np.concatenate([img, blend], axis=1))


def _patch_sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise click.BadParameter(
            f"expected comma-separated sizes such as 3,9,27, got {text!r}", param_hint="'--patch-sizes'"
        ) from None
    if not sizes or min(sizes) < 1:
        raise click.BadParameter(f"expected positive patch sizes, got {text!r}", param_hint="'--patch-sizes'")
    return sizes


@classify.command("fit")
@click.argument("images", nargs=-1, type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, help="Output classifier.npz.")
@click.option(
    "--labels",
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
@click.option("--seed", type=int, default=0, show_default=True)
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
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@projection_options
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
    no_progress: bool,
    **opts: Any,
) -> None:
    """Fit representative feature vectors (k-means) to IMAGES and name each by the training labels.

    Without labels, writes a contact sheet per cluster and a TOML template next to the output; name
    each cluster's type there and finish with ``classify fit --cluster-labels TEMPLATE -o OUT``.
    """
    import time

    from skytool.classify.features import FeatureConfig
    from skytool.classify.model import fit_kmeans, save_classifier
    from skytool.classify.train import apply_cluster_labels, write_contact_sheets, write_template

    if not output.lower().endswith(".npz"):
        raise click.BadParameter(f"must be a .npz file, got {output}", param_hint="'--output'")
    if cluster_labels:
        if images:
            raise click.UsageError("--cluster-labels names the clusters of an existing fit; give no IMAGES")
        clf, source = apply_cluster_labels(cluster_labels)
        header = save_classifier(
            output, clf, training_images=clf.header.get("training_images", []), unlabelled_fit=source
        )
        click.echo(
            json.dumps({"output": output, "clusters": clf.k, "named_by": cluster_labels, "named": header["named"]})
        )
        return
    if not images:
        raise click.UsageError("give the training IMAGES (or --cluster-labels TEMPLATE)")
    import functools

    collect = functools.partial(
        _gather,
        list(images),
        labels_template=labels_template,
        rows_per_image=rows_per_image,
        seed=seed,
        augment=augment,
        no_progress=no_progress,
        opts=opts,
    )
    if base:
        _fit_sun_stage_only(base, output, collect, seed)
        return
    try:
        config = FeatureConfig(patch_sizes=_patch_sizes(patch_sizes), work_size=work_size)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="'--patch-sizes'") from None
    t0 = time.perf_counter()
    data = collect(config, rgb=True)
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clf = fit_kmeans(data.rows, data.labels, config, clusters=clusters, seed=seed, sun_stage=sun_stage)
    for w in caught:
        click.echo(f"warning: {w.message}", err=True)
    seconds = time.perf_counter() - t0
    extra = {"training_images": data.images, "fit_seconds": seconds, "feature_seconds": data.seconds}
    summary: dict[str, Any] = {"output": output, "images": len(images), "rows": int(data.rows.shape[0])}
    if data.labels is None:
        out = Path(output)
        sheet_dir = Path(sheets) if sheets else out.with_name(out.stem + "_clusters")
        paths = write_contact_sheets(sheet_dir, clf, data, seed=seed)
        save_classifier(output, clf, **extra)
        template = out.with_name(out.stem + "_labels.toml")
        write_template(template, output, clf, paths)
        summary.update(named=False, sheets=str(sheet_dir), template=str(template))
        click.echo(
            f"{output}: {clf.k} clusters, not named: name them in {template} (contact sheets in "
            f"{sheet_dir}/), then run skytool classify fit --cluster-labels {template} -o CLASSIFIER.npz",
            err=True,
        )
    else:
        save_classifier(output, clf, **extra)
        import numpy as np

        purity = clf.purity[~np.isnan(clf.purity)]
        summary.update(
            named=True,
            clusters=clf.k,
            classes_present=sorted({str(c) for c in clf.classes.tolist()}),
            mean_cluster_purity=float(purity.mean()) if purity.size else None,
            sun_stage=clf.header.get("sun_stage", {"fitted": False, "why": "--no-sun-stage"}),
        )
    summary["seconds"] = round(seconds, 2)
    click.echo(json.dumps(summary))


def _gather(
    images: list[str],
    config: Any,
    *,
    labels_template: str | None,
    rows_per_image: int,
    seed: int,
    augment: bool,
    no_progress: bool,
    opts: dict[str, Any],
    rgb: bool = False,
) -> Any:
    """The training rows of ``images``, with a progress bar unless ``no_progress``."""
    from skytool.classify.train import gather

    step, bar = _progress(not no_progress, len(images), "features")
    data = gather(
        images,
        config,
        labels=labels_template,
        rows_per_image=rows_per_image,
        seed=seed,
        keep_rgb=rgb,
        augment=augment,
        loader=_loader(opts),
        progress=step,
    )
    if bar is not None:
        bar.close()
    return data


def _fit_sun_stage_only(base: str, output: str, collect: Any, seed: int) -> None:
    """``classify fit --base``: the base classifier with a sun stage fitted on the labels of the rows
    that ``collect(config)`` gathers."""
    import time

    from skytool.classify.model import fit_sun_stage, load_classifier, save_classifier

    t0 = time.perf_counter()
    clf = load_classifier(base)
    if not clf.named:
        raise click.BadParameter(f"{base}: its clusters are not named yet", param_hint="'--base'")
    data = collect(clf.config)
    if data.labels is None:
        raise click.UsageError("--base fits the sun stage on labelled IMAGES, and these have no labels")
    stage, record = fit_sun_stage(data.rows, data.labels, clf.config, clf.mean, clf.scale, seed=seed)
    if stage is None:
        raise click.UsageError(f"no sun stage can be fitted on these IMAGES: {record['why']}")
    clf.sun_stage = stage
    clf.header = {**clf.header, "sun_stage": record}
    seconds = time.perf_counter() - t0
    save_classifier(output, clf, sun_stage_base=base, sun_stage_images=data.images, sun_stage_fit_seconds=seconds)
    click.echo(json.dumps({"output": output, "base": base, "images": len(data.images), "sun_stage": record}))


@classify.command("evaluate")
@click.argument("images", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-c", "--classifier", "classifier_path", required=True, type=click.Path(dir_okay=False))
@click.option(
    "--labels", "labels_template", help="Label map path template ({stem}, {name}, {dir}); default: label channels."
)
@click.option("--json", "json_path", help="Write the full report (per image too) as JSON.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
@projection_options
def evaluate_cmd(
    images: tuple[str, ...],
    classifier_path: str,
    labels_template: str | None,
    json_path: str | None,
    no_progress: bool,
    **opts: Any,
) -> None:
    """Per-pixel accuracy, confusion matrix, per-class F1 and whole-sky accuracy on labelled IMAGES."""
    from skytool.classify.model import load_classifier
    from skytool.classify.train import confusion_table, evaluate

    clf = load_classifier(classifier_path)
    step, bar = _progress(not no_progress, len(images), "classify")
    ev = evaluate(list(images), clf, labels=labels_template, loader=_loader(opts), progress=step)
    if bar is not None:
        bar.close()
    report = ev.describe()
    report["classifier"] = classifier_path
    if json_path:
        from skytool.io.atomic import atomic_path

        with atomic_path(Path(json_path)) as tmp:
            tmp.write_text(json.dumps(report, indent=1) + "\n")
    click.echo(
        f"images: {len(images)}; pixel accuracy {100 * ev.pixel_accuracy:.1f} %; "
        f"whole-sky accuracy {100 * ev.whole_sky_accuracy:.1f} %; "
        f"masked {100 * ev.masked_fraction:.1f} % of the sky; {ev.seconds_per_image:.3f} s per image"
    )
    click.echo("F1: " + ", ".join(f"{k} {v:.3f}" for k, v in ev.f1().items()))
    click.echo(confusion_table(ev))


@classify.command("synth")
@click.option("-o", "--output", "directory", required=True, help="Directory for the images (and a manifest).")
@click.option("--split", type=click.Choice(["train", "test"]), default="train", show_default=True)
@click.option("--count", type=click.IntRange(min=1), default=50, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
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
@click.option("--no-progress", is_flag=True, help="No progress bar.")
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
    no_progress: bool,
) -> None:
    """Render a labelled synthetic set: every cloud type, mixed layers and clear skies; sun 5-80 deg.

    The train and test splits differ in seed and in sun elevation (alternating 5-deg bands), so a
    test set is always held out from a training set.
    """
    from skytool.datasets.synth import make_set

    projections = ("fisheye", "latlong") if projection == "both" else (projection,)
    step, bar = _progress(not no_progress, count, "render")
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
        progress=(lambda i, n, name: step(i, n)) if step else None,
    )
    if bar is not None:
        bar.close()
    click.echo(json.dumps({"directory": directory, "split": split, "images": len(paths)}))
