"""``skytool preview``: a tone-mapped sRGB PNG of an HDR image (an envmap, a capture, a frame)."""

from __future__ import annotations

import click

from skytool.cli.options import Finite, check_suffix, refuse_overwrite
from skytool.io.exr import read_image
from skytool.io.preview import MAX_EV, auto_exposure, write_preview


@click.command("preview")
@click.argument("image", type=click.Path(dir_okay=False, exists=True))
@click.option("-o", "--output", required=True, help="Output .png.")
@click.option(
    "--exposure", type=Finite(-MAX_EV, MAX_EV), help="Exposure [EV]; default: automatic, as render-envmap's previews."
)
def preview(image: str, output: str, exposure: float | None) -> None:
    """Write a tone-mapped PNG of IMAGE (EXR, HDR, or an 8-bit image), and print the exposure used.

    Previews of one exposure play as a time-lapse: give every frame the same --exposure (render-envmap
    --exposure series does this for a series it renders).

    \b
    Example:
      skytool preview sky.exr -o sky.png --exposure -3
    """
    import numpy as np

    check_suffix(output, ".png", "output")
    refuse_overwrite({"output": output}, {"IMAGE": image})
    raw = read_image(image, allow_nonfinite=True).pixels[..., :3]
    pixels = np.maximum(np.nan_to_num(raw, nan=0.0, posinf=0.0, neginf=0.0), 0.0)  # NaN/Inf/negative: black
    ev = auto_exposure(pixels) if exposure is None else float(exposure)
    write_preview(output, pixels, ev)
    click.echo(f"{output}: exposure {ev:.3f} EV")
