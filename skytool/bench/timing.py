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


def process_time(args: list[str], repeats: int = 3) -> float:
    """Median wall time [s] of a whole ``skytool ARGS`` process (start-up included)."""
    return statistics.median(_process_times(args, repeats))


def _process_times(args: list[str], repeats: int) -> list[float]:
    cmd = [sys.executable, "-m", "skytool", *args]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return times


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
                times += _process_times([*common, *extra], 1)
    n, h = statistics.median(neural), statistics.median(hosek)
    return {"neural_command_s": n, "hosek_command_s": h, "command_ratio": n / h}
