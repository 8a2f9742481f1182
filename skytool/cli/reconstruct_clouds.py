"""``skytool reconstruct-clouds``: a 3D cloud volume from one whole-sky HDR image and its labels."""

from __future__ import annotations

from typing import Any

import click

from skytool.classify.apply import read_label_map
from skytool.cli.image_input import image_loader, image_options, image_sun_options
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
from skytool.reconstruct.pipeline import notes, reconstruct
from skytool.reconstruct.preview import write_reconstruction_preview
from skytool.reconstruct.quality import QUALITIES


@click.command("reconstruct-clouds")
@click.argument("image", type=click.Path(dir_okay=False))
@click.option("--labels", "labels_path", required=True, help="Cloud labels of IMAGE (labels.npz from classify).")
@click.option("-o", "--output", required=True, help="Write the volume as clouds.npz (render-envmap --clouds).")
@click.option(
    "--quality",
    type=click.Choice(list(QUALITIES)),
    default="default",
    show_default=True,
    help="Work grid, volume resolution, iterations and samples (see skytool bench reconstruct).",
)
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the path tracer.")
@click.option("--preview", help="Write a PNG: the image, the re-rendering and the labels on the work grid.")
@json_option("the summary")
@progress_option
@image_options
@image_sun_options
def reconstruct_clouds(
    image: str,
    labels_path: str,
    output: str,
    quality: str,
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
    """
    check_suffix(output, ".npz", "output")
    check_suffix(preview, ".png", "preview")
    check_suffix(json_path, ".json", "json")
    refuse_overwrite({"output": output, "preview": preview, "json": json_path}, {"IMAGE": image, "labels": labels_path})
    sky = image_loader(opts, sun)(image)
    labels = read_label_map(labels_path, sky)
    preset = QUALITIES[quality]
    with progress_bar(progress, len(preset.levels) + preset.iterations, "reconstruct", "render") as bar:

        def step(i: int, n: int, err: float) -> None:
            bar.set_postfix_str(f"rel. error {err:.3f}")
            bar.update(i - bar.n)

        result = reconstruct(sky, labels, preset, seed=seed, progress=step if bar is not None else None)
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
