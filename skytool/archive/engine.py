"""Tasks over chunks of inputs on ``dask.distributed``: a local cluster of one worker per core by
default, or the scheduler at ``--scheduler``.

Each task is one chunk of inputs and returns one row per input; a task's own errors are rows (the
task function catches them per input), so a failed task means a worker died, and Dask runs it again
elsewhere (``retries``). Rows are keyed by their input, so a retried chunk neither adds nor loses a
row. Progress is counted as chunks finish, in inputs, with the rate and an ETA.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from skytool.errors import SkytoolError

#: Attempts of a task beyond the first, when its worker dies under it.
RETRIES = 3


@dataclass
class EngineReport:
    workers: int
    chunks: int
    seconds: float
    scheduler: str
    cluster_start_seconds: float
    task_seconds: list[float] = field(default_factory=list)  # wall time of each task, on its worker


def chunked(items: Sequence[Any], size: int) -> list[list[Any]]:
    return [list(items[i : i + size]) for i in range(0, len(items), size)]


def chunk_size(n: int, workers: int, requested: int | None) -> int:
    """Inputs per task: as asked, else enough tasks for about 8 per worker (work spreads evenly and a
    lost worker costs little) but at most 16 inputs per task."""
    if requested is not None:
        return max(1, requested)
    return max(1, min(16, -(-n // max(1, 8 * workers))))


_MALLOC_TUNED = False


def tune_malloc() -> None:
    """Undo, in a worker process, what Dask's nanny does to glibc's allocator.

    The nanny sets ``MALLOC_TRIM_THRESHOLD_=65536`` to give memory back to the system. Setting any
    malloc parameter switches off glibc's dynamic mmap threshold, so every numpy temporary over 128 KiB
    is mmap'd and page-faulted afresh: classify took 0.48 s per 480 x 450 frame in a worker against
    0.24 s in a plain process. The mmap threshold is fixed at 64 MiB and the trim threshold at 256 MiB,
    once per process; elsewhere than glibc nothing is done."""
    global _MALLOC_TUNED
    if _MALLOC_TUNED:
        return
    _MALLOC_TUNED = True
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if not name or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(name)
        m_trim_threshold, m_mmap_threshold = -1, -3
        libc.mallopt(m_mmap_threshold, 64 << 20)
        libc.mallopt(m_trim_threshold, 256 << 20)
    except (OSError, AttributeError):
        pass


def _timed(
    task: Callable[[list[Any], Any], list[dict[str, Any]]], chunk: list[Any], settings: Any
) -> tuple[float, list[dict[str, Any]]]:
    tune_malloc()
    t0 = time.perf_counter()
    rows = task(chunk, settings)
    return time.perf_counter() - t0, rows


def run_tasks(
    task: Callable[[list[Any], Any], list[dict[str, Any]]],
    items: Sequence[Any],
    settings: Any,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    chunk: int | None = None,
    progress: bool = True,
    label: str = "images",
) -> tuple[list[dict[str, Any]], EngineReport]:
    """``task(chunk, settings)`` over chunks of ``items`` on a Dask cluster; all rows, and a report."""
    from dask.distributed import Client, LocalCluster, as_completed

    t0 = time.perf_counter()
    cluster = None
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=30)
        except OSError as exc:
            raise SkytoolError(f"--scheduler {scheduler}: cannot reach the scheduler ({exc})") from None
    started = time.perf_counter() - t0
    try:
        n_workers = len(client.scheduler_info()["workers"])
        size = chunk_size(len(items), n_workers, chunk)
        chunks = chunked(items, size)
        futures = client.map(_timed, [task] * len(chunks), chunks, [settings] * len(chunks),
                             retries=RETRIES, pure=False)  # fmt: skip
        bar = _bar(len(items), label) if progress else None
        rows: list[dict[str, Any]] = []
        task_seconds = []
        try:
            for future in as_completed(futures):
                seconds, chunk_rows = future.result()
                task_seconds.append(seconds)
                rows += chunk_rows
                if bar is not None:
                    bar.update(len(chunk_rows))
        finally:
            if bar is not None:
                bar.close()
        report = EngineReport(n_workers, len(chunks), time.perf_counter() - t0, scheduler or "local", started,
                              task_seconds)  # fmt: skip
        return rows, report
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _bar(total: int, label: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit=label[:-1] if label.endswith("s") else label, file=sys.stderr,
                leave=False, smoothing=0.1)  # fmt: skip
