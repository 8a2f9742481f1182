"""Timing helpers shared by the benchmarks."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any


def median_time(fn: Callable[[], Any], repeats: int = 3) -> float:
    """Median wall time [s] of ``repeats`` calls of ``fn``, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run_process(args: list[str]) -> tuple[float, float]:
    """One whole ``skytool ARGS`` process (start-up included): its wall time and its CPU time [s]."""
    before, t0 = os.times(), time.perf_counter()
    subprocess.run([sys.executable, "-m", "skytool", *args], check=True, capture_output=True)
    wall, after = time.perf_counter() - t0, os.times()
    cpu = after.children_user - before.children_user + after.children_system - before.children_system
    return wall, cpu


def process_time(args: list[str], repeats: int = 3) -> float:
    """Median wall time [s] of a whole ``skytool ARGS`` process (start-up included)."""
    return statistics.median(run_process(args)[0] for _ in range(repeats))


def render_command_ratio(model: str, width: int = 512, repeats: int = 9) -> dict[str, float]:
    """Whole ``render-envmap`` processes with the neural ``model`` and with Hosek, run in turns (so
    that the machine's load falls on both alike): the median of each [s] and their ratio."""
    neural: list[float] = []
    hosek: list[float] = []
    with tempfile.TemporaryDirectory(prefix="skytool-bench-") as tmp:
        out = os.path.join(tmp, "o.exr")
        common = ["render-envmap", "--sun-elevation", "30", "--sun-azimuth", "120", "--width", str(width), "-o", out]
        for _ in range(repeats):
            for times, extra in ((neural, ["--model", model]), (hosek, [])):
                if os.path.exists(out):
                    os.remove(out)
                times.append(run_process([*common, *extra])[0])
    n, h = statistics.median(neural), statistics.median(hosek)
    return {"neural_command_s": n, "hosek_command_s": h, "command_ratio": n / h}
