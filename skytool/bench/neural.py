"""Neural sky benchmark: what accuracy costs in time, over a sweep of architectures.

Each architecture is fitted to Hosek over the full range (turbidity 1-10, albedo 0-1, sun 0-90 deg)
for the same time budget, scored on fresh sun states and exported to ONNX. The renders of a 2048x1024
envmap with onnxruntime and with numpy are timed afterwards in a process without torch
(:mod:`skytool.bench.render_timing`), each beside skytool's analytic Hosek path.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from typing import Any

from skytool.neural.data import analytic_samples
from skytool.neural.evaluate import evaluate_states, summarise
from skytool.neural.export import export_bytes
from skytool.neural.fit import FitConfig, fit_model

#: (architecture, hidden widths, activation, per-pixel hidden units of a hyper network).
ARCHITECTURES: list[tuple[str, tuple[int, ...], str, int]] = [
    ("mlp", (8,), "silu", 0),
    ("mlp", (32,), "silu", 0),
    ("mlp", (256,), "tanh", 0),  # the thesis: one hidden layer
    ("mlp", (8, 8), "silu", 0),
    ("mlp", (16, 16), "silu", 0),
    ("mlp", (32, 32), "silu", 0),
    ("mlp", (64, 64), "silu", 0),
    ("mlp", (128, 128), "silu", 0),
    ("mlp", (256, 256), "silu", 0),
    ("hyper", (64, 64), "silu", 8),
    ("hyper", (64, 64), "silu", 16),  # the default
    ("hyper", (64, 64), "silu", 32),
]


def run(
    budget_s: float = 60.0,
    states: int = 600,
    views: int = 1024,
    test_states: int = 40,
    plot: str | None = "bench_neural.png",
) -> list[dict[str, Any]]:
    """Fit, score and export every architecture, then time the renders in a process without torch."""
    samples = analytic_samples("hosek", (1.0, 10.0), (0.0, 1.0), (0.0, 90.0), states, views, seed=0)
    test = analytic_samples("hosek", (1.0, 10.0), (0.0, 1.0), (0.0, 90.0), test_states, 4, seed=1)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="skytool-bench-") as tmp:
        files: list[str] = []
        for k, (arch, hidden, act, pixel) in enumerate(ARCHITECTURES):
            config = FitConfig(
                hidden=hidden,
                activation=act,
                architecture=arch,
                pixel_hidden=pixel or 16,
                epochs=5000,
                max_time_s=budget_s,
                progress=False,
                patience=40,
            )
            model, log = fit_model(samples, "analytic", config)
            model.header.update(input_ranges=samples.input_ranges, source=samples.source, units=samples.units)
            scores = summarise(evaluate_states(model.forward, test.states, test.source))
            npz, onnx_path = os.path.join(tmp, f"m{k}.npz"), os.path.join(tmp, f"m{k}.onnx")
            model.save(npz)
            data = export_bytes(model)
            with open(onnx_path, "wb") as fh:
                fh.write(data)
            files += [npz, onnx_path]
            rows.append(
                {
                    "model": model.describe(),
                    "parameters": model.n_parameters,
                    "per_pixel_macs": model.per_pixel_macs,
                    "bytes": len(data),
                    "rel_rmse": scores["rel_rmse_mean"],
                    "rel_rmse_max": scores["rel_rmse_max"],
                    "irradiance_error": scores["irradiance_error_mean"],
                    "epochs": log["epochs_run"],
                }
            )
            print(f"fitted {rows[-1]['model']}: rel. RMSE {rows[-1]['rel_rmse']:.2%}", flush=True)
        timing = json.loads(
            subprocess.run(
                [sys.executable, "-m", "skytool.bench.render_timing", *files],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
        )
    for row, times in zip(rows, timing["rows"], strict=True):
        row.update(times)
    rows.insert(
        0,
        {
            "model": "Hosek (analytic, numpy)",
            "parameters": 0,
            "per_pixel_macs": 0,
            "bytes": 0,
            "rel_rmse": 0.0,
            "rel_rmse_max": 0.0,
            "irradiance_error": 0.0,
            "onnx_s": float("nan"),
            "numpy_s": timing["hosek_s"],
            "hosek_s": timing["hosek_s"],
        },
    )
    _print(rows)
    if plot:
        _plot(rows, plot)
        print(f"plot: {plot}")
    return rows


def _print(rows: list[dict[str, Any]]) -> None:
    print(
        f"{'model':<24}{'params':>8}{'MAC/px':>8}{'bytes':>8}{'relRMSE':>9}{'worst':>8}{'irrad.':>8}"
        f"{'onnx [s]':>10}{'/hosek':>8}{'numpy [s]':>11}{'hosek [s]':>11}{'command/hosek':>15}"
    )
    print(f"{'Hosek numpy':<24}{0:>8}{0:>8}{0:>8}{0:>9.2%}{0:>8.2%}{0:>8.2%}{'':>10}{'':>8}{rows[0]['numpy_s']:>11.4f}")
    for r in rows[1:]:
        print(
            f"{r['model']:<24}{r['parameters']:>8}{r['per_pixel_macs']:>8}{r['bytes']:>8}{r['rel_rmse']:>9.2%}"
            f"{r['rel_rmse_max']:>8.2%}"
            f"{r['irradiance_error']:>8.2%}{r['onnx_s']:>10.4f}{r['onnx_s'] / r['hosek_s']:>8.2f}{r['numpy_s']:>11.4f}"
            f"{r['hosek_s']:>11.4f}{r['command_ratio']:>15.2f}"
        )
    print(
        "command/hosek: a whole render-envmap process at 512x256 (start-up, onnxruntime, the EXR) against the "
        "same with Hosek"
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
