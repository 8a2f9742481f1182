"""The reconstruction's preview: the capture, its re-rendering and the labels on the work grid, side by
side with captions."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from skytool.classify.output import legend_strip, palette_lut
from skytool.io.preview import auto_exposure, captioned, tonemap, write_png
from skytool.reconstruct.pipeline import Reconstruction
from skytool.reconstruct.solve import clear_render, traced_pixels


def denoised_render(result: Reconstruction) -> np.ndarray | None:
    """The final render denoised over the traced pixels, as ``render-envmap --denoise`` does (None
    without a final render)."""
    if result.render is None or result.render_transmittance is None:
        return None
    from skytool.render.volume.denoise import denoise_clouds

    work = result.work
    traced = traced_pixels(work)
    clean, _ = denoise_clouds(result.render, result.render_transmittance, traced, work.projection,
                              clear_render(work, result.sky, result.sun))  # fmt: skip
    return clean


def write_reconstruction_preview(path: str, result: Reconstruction) -> None:
    """The work grid's upper hemisphere side by side: the capture, its re-rendering (the mean of the
    two final renders, denoised, at the capture's exposure; the caption's errors are the unbiased
    render's) and the labels, each with a caption, and the label legend under them; scaled up by whole
    pixels to about 512 px a panel."""
    work = result.work
    h = work.projection.height // 2
    render = denoised_render(result)
    denoised = render is not None
    render = render if render is not None else work.rgb
    ev = auto_exposure(work.rgb[:h], work.valid[:h])
    err = result.summary.get("error", {})
    if result.render is None:
        how = "no re-rendering (nothing traced)"
    elif "rel_rmse_cloud" in err and "rel_rmse_cloud_coarse" in err:
        how = (
            f"re-rendering{' (denoised)' if denoised else ''}: "
            f"cloud error {100 * err['rel_rmse_cloud']:.0f} % per pixel, "
            f"{100 * err['rel_rmse_cloud_coarse']:.0f} % at {err.get('coarse_sigma_deg', 4):g} deg"
        )
    else:
        how = "re-rendering"
    scale = max(1, 512 // work.projection.width)

    def up(img: np.ndarray) -> np.ndarray:
        return np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)

    name = Path(str(result.summary.get("image", "capture"))).name
    panels = [
        captioned(up(tonemap(work.rgb[:h], ev)), f"capture: {name}"),
        captioned(up(tonemap(render[:h], ev)), how),
        captioned(up(palette_lut()[work.labels[:h]]), "labels"),
    ]
    gap = np.full((panels[0].shape[0], 4, 3), 255, dtype=np.uint8)
    img = np.concatenate([panels[0], gap, panels[1], gap, panels[2]], axis=1)
    write_png(path, np.ascontiguousarray(np.concatenate([img, legend_strip(img.shape[1])], axis=0)))
