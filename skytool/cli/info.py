"""``skytool info``: an artefact's metadata as JSON, for pipelines."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click
import numpy as np

from skytool.errors import ArtefactError
from skytool.io.artefacts import read_shapes
from skytool.io.exr import read_image
from skytool.io.jsonout import dumps


def describe_file(path: str, stats: bool = False) -> dict[str, Any]:
    """Metadata of an EXR/HDR image or an NPZ artefact as a JSON-ready dict."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext == ".npz":
        header, shapes = read_shapes(p)
        return {"path": str(p), "format": "npz", "skytool": header, "arrays": shapes}
    if ext == ".onnx":
        # Here, not above: the neural stack loads only for an ONNX file.
        from skytool.neural.runtime import read_onnx_header

        return {"path": str(p), "format": "onnx", "bytes": p.stat().st_size, "skytool": read_onnx_header(str(p))}
    if ext in (".exr", ".hdr", ".png", ".jpg", ".jpeg", ".tif", ".tiff"):
        img = read_image(p, allow_nonfinite=True)
        out = {
            "path": str(p),
            "format": img.file_format,
            "width": img.width,
            "height": img.height,
            "channels": img.channels,
            "low_dynamic_range": img.low_dynamic_range,
            "skytool": img.metadata,
        }
        if stats:
            px = img.pixels.astype(np.float64)  # float32 sums overflow on a bright HDR
            finite = np.isfinite(px)
            safe = np.where(finite, px, np.nan)
            out["stats"] = {
                "nonfinite_values": int(np.count_nonzero(~finite)),
                "negative_values": int(np.count_nonzero(np.where(finite, px, 0) < 0)),
                "min": [float(v) for v in np.nanmin(safe, axis=(0, 1))],
                "max": [float(v) for v in np.nanmax(safe, axis=(0, 1))],
                "mean": [float(v) for v in np.nanmean(safe, axis=(0, 1))],
            }
        return out
    raise ArtefactError(f"{p}: unknown artefact type {ext or '(none)'}; expected .exr, .hdr, .npz or .onnx")


@click.command("info")
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--stats", is_flag=True, help="Also report pixel statistics (min, max, mean, NaN/Inf count).")
def info(file: str, stats: bool) -> None:
    """Print FILE's metadata (an EXR, HDR, NPZ or ONNX artefact) as JSON."""
    click.echo(dumps(describe_file(file, stats), indent=2, sort_keys=True))
