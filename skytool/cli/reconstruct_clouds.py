"""``skytool reconstruct-clouds``: a 3D cloud volume from one whole-sky HDR image and its labels."""

from __future__ import annotations

from typing import Any

import click

from skytool.classify.apply import read_label_map
from skytool.cli.image_input import image_loader, image_options, image_sun_options, refuse_place_without_time
from skytool.cli.options import (
    SEED,
    check_suffix,
    emit_json,
    json_option,
    progress_bar,
    progress_option,
    refuse_overwrite,
)
from skytool.clouds.volume import save_volumes
from skytool.geometry.sun import SunPosition
from skytool.io.atomic import deferred_interrupts
from skytool.reconstruct.pipeline import notes, reconstruct, total_renders
from skytool.reconstruct.preview import write_reconstruction_preview
from skytool.reconstruct.quality import QUALITIES, SHAPE_DEFAULT, SHAPES


@click.command("reconstruct-clouds")
@click.argument("images", nargs=-1, required=True)
@click.option("--labels", "labels_path", help="Cloud labels of IMAGE (labels.npz from classify).")
@click.option("-o", "--output", help="Write the volume as clouds.npz (render-envmap --clouds).")
@click.option("--table", help="Many images (files, globs or folders): the table of results (.csv or .parquet).")
@click.option("--labels-dir", help="Many images: the folder of their labels (classify IMAGES --table writes one).")
@click.option("--out-dir", help="Many images: where each STEM_clouds.npz goes (default: beside the table).")
@click.option("--workers", type=click.IntRange(min=1), help="Many images: local Dask workers (default: one per core).")
@click.option("--scheduler", help="Many images: a Dask scheduler's address to run on instead.")
@click.option("--retry-failed", is_flag=True, help="Many images: reconstruct again the images that failed before.")
@click.option(
    "--quality",
    type=click.Choice(list(QUALITIES)),
    default="default",
    show_default=True,
    help="Work grid, volume resolution, iterations and samples (see skytool bench reconstruct).",
)
@click.option(
    "--shape",
    type=click.Choice(SHAPES),
    default=SHAPE_DEFAULT,
    show_default=True,
    help="Shape prior: heaps (cumulus as flat-based domes half as deep as wide; towers far off, away from the "
    "sun) or hull (all the view allows).",
)
@click.option(
    "--aerial/--no-aerial",
    default=None,
    help="Render the air in front of the clouds (its haze and extinction) while fitting. Default: on for "
    "photographs, and for skytool renders as their effects say.",
)
@click.option(
    "--retype/--no-retype",
    default=True,
    show_default=True,
    help="Stratocumulus regions that the solve finds too dense for a 400-m layer become cumulus (deep heaps), "
    "solved again.",
)
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the path tracer.")
@click.option("--preview", help="Write a PNG: the image, the re-rendering and the labels on the work grid.")
@json_option("the summary")
@progress_option
@image_options
@image_sun_options
def reconstruct_clouds(
    images: tuple[str, ...],
    labels_path: str | None,
    output: str | None,
    table: str | None,
    labels_dir: str | None,
    out_dir: str | None,
    workers: int | None,
    scheduler: str | None,
    retry_failed: bool,
    quality: str,
    shape: str,
    aerial: bool | None,
    retype: bool,
    seed: int,
    preview: str | None,
    json_path: str | None,
    progress: bool,
    sun: SunPosition | None,
    **opts: Any,
) -> None:
    """Reconstruct the clouds of IMAGE as a volume whose rendering matches it, to relight elsewhere.

    The sun comes from the options, the image's metadata, or the brightest spot (reported). A clear
    sky (Hosek-Wilkie turbidity and exposure) is fitted to the clear pixels; each cloud pixel is lifted
    to its type's cloud base over the curved Earth; the densities are optimised until skytool's path
    tracer renders the image's cloud pixels. Ctrl-C keeps the best volume so far.

    \b
      skytool classify sky.hdr -c classifier.npz -o labels.npz
      skytool reconstruct-clouds sky.hdr --labels labels.npz -o clouds.npz --preview rec.png
      skytool render-envmap --clouds clouds.npz --sun-elevation 15 --sun-azimuth 250 -o relit.exr

    Many images: reconstruct-clouds FOLDER --labels-dir LABELS --table clouds.csv (on Dask; resumable).
    """
    from pathlib import Path

    if len(images) > 1 or Path(images[0]).is_dir() or table is not None:
        _many(images, table, labels_dir, out_dir, output, labels_path, preview, quality, shape, seed, workers,
              scheduler, retry_failed, progress, json_path, sun, opts, aerial, retype)  # fmt: skip
        return
    image = images[0]
    for name, value in (("--labels-dir", labels_dir), ("--out-dir", out_dir), ("--workers", workers),
                        ("--scheduler", scheduler), ("--retry-failed", retry_failed or None)):  # fmt: skip
        if value is not None:
            raise click.UsageError(f"{name} is for many images: give --table too")
    if labels_path is None or output is None:
        raise click.UsageError("one image needs --labels LABELS.npz and -o CLOUDS.npz")
    check_suffix(output, ".npz", "output")
    check_suffix(preview, ".png", "preview")
    check_suffix(json_path, ".json", "json")
    refuse_overwrite({"output": output, "preview": preview, "json": json_path}, {"IMAGE": image, "labels": labels_path})
    refuse_place_without_time(opts)
    sky = image_loader(opts, sun)(image)
    labels = read_label_map(labels_path, sky)
    preset = QUALITIES[quality]
    with progress_bar(progress, total_renders(preset), "reconstruct", "render") as bar:

        def step(i: int, n: int, status: str) -> None:
            if bar.total != n:  # a second solve (the retyping) adds its renders
                bar.total = n
            bar.set_postfix_str(status)
            bar.update(i - bar.n)

        result = reconstruct(sky, labels, preset, seed=seed, shape=shape, aerial=aerial, retype=retype,
                             progress=step if bar is not None else None)  # fmt: skip
    summary = result.summary
    summary["labels"] = str(labels_path)
    with deferred_interrupts():  # a second Ctrl-C waits until the best volume is written
        save_volumes(output, result.volumes, reconstruction=summary, source_image=str(image))
        if preview:
            write_reconstruction_preview(preview, result)
        emit_json(summary, json_path)
    for note in notes(result, image, labels_path, output):
        click.echo(note, err=True)
    if result.interrupted:
        click.echo(f"interrupted: wrote the best volume after {len(result.history)} renders to {output}", err=True)
        raise click.exceptions.Exit(130)


def _many(
    images: tuple[str, ...],
    table: str | None,
    labels_dir: str | None,
    out_dir: str | None,
    output: str | None,
    labels_path: str | None,
    preview: str | None,
    quality: str,
    shape: str,
    seed: int,
    workers: int | None,
    scheduler: str | None,
    retry_failed: bool,
    progress: bool,
    json_path: str | None,
    sun: SunPosition | None,
    opts: dict[str, Any],
    aerial: bool | None = None,
    retype: bool = True,
) -> None:
    """Many images, on Dask: one volume each, one table row each."""
    from skytool.archive.reconstruct import reconstruct_archive
    from skytool.cli.image_input import image_load_options

    if table is None or labels_dir is None:
        raise click.UsageError("many images need --table OUT.csv and --labels-dir (their labels from classify)")
    for name, value in (("-o", output), ("--labels", labels_path), ("--preview", preview)):
        if value is not None:
            raise click.UsageError(f"{name} is for one image; many images write --out-dir and --table")
    if sun is not None:
        raise click.UsageError("many images take their suns from their own metadata or the images")
    refuse_place_without_time(opts)
    summary = reconstruct_archive(list(images), labels_dir, table, quality=quality, shape=shape, seed=seed,
                                  out_dir=out_dir, image_options=image_load_options(opts), workers=workers,
                                  scheduler=scheduler, progress=progress, retry_failed=retry_failed,
                                  aerial=aerial, retype=retype)  # fmt: skip
    emit_json(summary, json_path)
    if summary["failed"]:
        click.echo(
            f"{summary['failed']} of {summary['images']} images failed: see the error column of {table}", err=True
        )
        raise click.exceptions.Exit(1)
