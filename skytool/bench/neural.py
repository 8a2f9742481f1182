"""Neural sky benchmark: what accuracy costs in time, over a sweep of architectures.

Each architecture is fitted to Hosek over the full range (turbidity 1-10, albedo 0-1, sun 0-90 deg)
for the same time budget, scored on fresh sun states, exported to ONNX and timed rendering a 2048x1024
envmap with onnxruntime and with numpy, beside skytool's analytic Hosek path in the same run.
"""

from __future__ import annotations

from typing import Any

from skytool.bench.timing import median_time
from skytool.geometry import LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.neural.data import analytic_samples
from skytool.neural.evaluate import evaluate_states, summarise
from skytool.neural.export import export_bytes
from skytool.neural.fit import FitConfig, fit_model
from skytool.neural.runtime import NeuralSky, OnnxEvaluator
from skytool.render.envmap import render_sky
from skytool.sky import make_sky

ARCHITECTURES: list[tuple[tuple[int, ...], str]] = [
    ((8,), "silu"),
    ((32,), "silu"),
    ((256,), "tanh"),  # the thesis: one hidden layer
    ((8, 8), "silu"),
    ((16, 16), "silu"),
    ((32, 32), "silu"),
    ((64, 64), "silu"),
    ((128, 128), "silu"),
    ((256, 256), "silu"),
]


def _render_time(evaluate: Any, header: dict[str, Any], width: int = 2048) -> float:
    sun = sun_from_angles(30.0, 120.0)
    sky = NeuralSky(evaluate, header, turbidity=3.0, albedo=0.3, sun_elevation_deg=30.0, sun_azimuth_deg=120.0)
    return median_time(lambda: render_sky(sky, LatLong(width), sun, sun_disk=False))


def run(
    budget_s: float = 60.0,
    states: int = 600,
    views: int = 1024,
    test_states: int = 40,
    plot: str | None = "bench_neural.png",
) -> list[dict[str, Any]]:
    samples = analytic_samples("hosek", (1.0, 10.0), (0.0, 1.0), (0.0, 90.0), states, views, seed=0)
    test = analytic_samples("hosek", (1.0, 10.0), (0.0, 1.0), (0.0, 90.0), test_states, 4, seed=1)
    hosek = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=30.0)
    hosek_s = median_time(lambda: render_sky(hosek, LatLong(2048), sun_from_angles(30.0, 120.0), sun_disk=False))
    rows: list[dict[str, Any]] = [
        {
            "model": "Hosek (analytic, numpy)",
            "parameters": 0,
            "bytes": 0,
            "rel_rmse": 0.0,
            "irradiance_error": 0.0,
            "onnx_s": float("nan"),
            "numpy_s": hosek_s,
        }
    ]
    for hidden, act in ARCHITECTURES:
        config = FitConfig(hidden=hidden, activation=act, epochs=5000, max_time_s=budget_s, progress=False, patience=40)
        model, log = fit_model(samples, "analytic", config)
        model.header.update(input_ranges=samples.input_ranges, source=samples.source, units=samples.units)
        scores = summarise(evaluate_states(model.forward, test.states, test.source))
        data = export_bytes(model)
        onnx_s = _render_time(OnnxEvaluator(data), model.header)
        # Hosek again beside each row: this machine's speed drifts over minutes, ratios must not.
        hosek_now = median_time(lambda: render_sky(hosek, LatLong(2048), sun_from_angles(30.0, 120.0), sun_disk=False))
        numpy_s = _render_time(model.forward, model.header)
        rows.append(
            {
                "model": f"{len(hidden)}x{hidden[0]} {act}",
                "parameters": model.n_parameters,
                "bytes": len(data),
                "rel_rmse": scores["rel_rmse_mean"],
                "rel_rmse_max": scores["rel_rmse_max"],
                "irradiance_error": scores["irradiance_error_mean"],
                "onnx_s": onnx_s,
                "hosek_s": hosek_now,
                "numpy_s": numpy_s,
                "epochs": log["epochs_run"],
            }
        )
        _print(rows[-1:], header=len(rows) == 2, baseline=hosek_s)
    if plot:
        _plot(rows, plot)
        print(f"plot: {plot}")
    return rows


def _print(rows: list[dict[str, Any]], header: bool, baseline: float) -> None:
    if header:
        print(
            f"{'model':<16}{'params':>8}{'bytes':>8}{'relRMSE':>9}{'worst':>8}{'irrad.':>8}"
            f"{'onnx [s]':>10}{'/hosek':>8}{'numpy [s]':>11}{'hosek [s]':>11}"
        )
        print(f"{'Hosek numpy':<16}{0:>8}{0:>8}{0:>9.2%}{0:>8.2%}{0:>8.2%}{'':>10}{'':>8}{baseline:>11.4f}")
    for r in rows:
        print(
            f"{r['model']:<16}{r['parameters']:>8}{r['bytes']:>8}{r['rel_rmse']:>9.2%}{r['rel_rmse_max']:>8.2%}"
            f"{r['irradiance_error']:>8.2%}{r['onnx_s']:>10.4f}{r['onnx_s'] / r['hosek_s']:>8.2f}{r['numpy_s']:>11.4f}"
            f"{r['hosek_s']:>11.4f}"
        )


def _plot(rows: list[dict[str, Any]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    nets = rows[1:]
    ax.scatter([r["onnx_s"] * 1e3 for r in nets], [r["rel_rmse"] * 100 for r in nets], label="onnxruntime")
    ax.scatter([r["numpy_s"] * 1e3 for r in nets], [r["rel_rmse"] * 100 for r in nets], marker="x", label="numpy")
    for r in nets:
        ax.annotate(
            r["model"], (r["onnx_s"] * 1e3, r["rel_rmse"] * 100), fontsize=7, xytext=(3, 3), textcoords="offset points"
        )
    ax.axvline(rows[0]["numpy_s"] * 1e3, color="grey", ls="--", label="analytic Hosek (numpy)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("time to render a 2048x1024 envmap [ms]")
    ax.set_ylabel("held-out relative RMSE [%]")
    ax.set_title("Neural sky: accuracy against time")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
