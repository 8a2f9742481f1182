"""Render timings of neural sky models beside analytic Hosek, in a process of their own.

``python -m skytool.bench.render_timing model1.npz model1.onnx ...`` prints JSON: per model, the time
to render a 2048x1024 envmap with onnxruntime (from the ``.onnx``) and with numpy (from the ``.npz``),
and skytool's numpy Hosek path timed next to each; and whole ``render-envmap`` commands at 512x256
with the ``.onnx`` and with Hosek, in turns. The neural benchmark runs it in a fresh process
because importing torch (which fitting needs) slows numpy's Hosek evaluation here by about a fifth;
``render-envmap`` never imports torch, so neither does this.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from skytool.bench.timing import median_time, render_command_ratio
from skytool.geometry import LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.neural.model import load_model
from skytool.neural.runtime import NeuralSky, OnnxEvaluator, read_onnx_header
from skytool.render.envmap import render_sky
from skytool.sky import make_sky

SUN = (30.0, 120.0)
TURBIDITY, ALBEDO = 3.0, 0.3


def hosek_time(width: int = 2048) -> float:
    hosek = make_sky("hosek", turbidity=TURBIDITY, albedo=ALBEDO, sun_elevation_deg=SUN[0])
    return median_time(lambda: render_sky(hosek, LatLong(width), sun_from_angles(*SUN), sun_disk=False))


def model_time(evaluate: Any, header: dict[str, Any], width: int = 2048) -> float:
    sky = NeuralSky(
        evaluate, header, turbidity=TURBIDITY, albedo=ALBEDO, sun_elevation_deg=SUN[0], sun_azimuth_deg=SUN[1]
    )
    return median_time(lambda: render_sky(sky, LatLong(width), sun_from_angles(*SUN), sun_disk=False))


def time_models(pairs: list[tuple[str, str]], width: int = 2048) -> list[dict[str, float]]:
    """For each (model.npz, model.onnx): onnxruntime, numpy and Hosek times [s], Hosek in between."""
    rows = []
    for npz, onnx_path in pairs:
        onnx_s = model_time(OnnxEvaluator(onnx_path), read_onnx_header(onnx_path), width)
        hosek_s = hosek_time(width)
        model = load_model(npz)
        numpy_s = model_time(model.forward, model.header, width)
        rows.append({"onnx_s": onnx_s, "hosek_s": hosek_s, "numpy_s": numpy_s, **render_command_ratio(onnx_path)})
    return rows


def main(argv: list[str]) -> None:
    files = argv[1:]
    if len(files) % 2:
        raise SystemExit("usage: python -m skytool.bench.render_timing A.npz A.onnx [B.npz B.onnx ...]")
    pairs = [(files[i], files[i + 1]) for i in range(0, len(files), 2)]
    print(json.dumps({"hosek_s": hosek_time(), "rows": time_models(pairs)}))


if __name__ == "__main__":
    main(sys.argv)
