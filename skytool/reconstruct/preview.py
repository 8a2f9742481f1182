"""The reconstruction's preview: the capture, its re-rendering and the labels on the work grid."""

from __future__ import annotations

import numpy as np

from skytool.classify.output import legend_strip, palette_lut
from skytool.io.preview import auto_exposure, tonemap, write_png
from skytool.reconstruct.pipeline import Reconstruction


def write_reconstruction_preview(path: str, result: Reconstruction) -> None:
    """The work grid's upper hemisphere: the image, the re-rendering, and the labels, stacked, with the
    label legend under them; scaled up by whole pixels to about 768 px wide."""
    work = result.work
    h = work.projection.height // 2
    render = result.render if result.render is not None else work.rgb
    ev = auto_exposure(work.rgb[:h], work.valid[:h])
    rows = [tonemap(work.rgb[:h], ev), tonemap(render[:h], ev), palette_lut()[work.labels[:h]]]
    img = np.concatenate(rows, axis=0)
    scale = max(1, 768 // work.projection.width)
    img = np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)
    write_png(path, np.ascontiguousarray(np.concatenate([img, legend_strip(img.shape[1])], axis=0)))
