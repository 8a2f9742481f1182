"""One archive run, whatever the per-image work: what is already done, the tasks for the rest, the table.

An item is one input image, the file its result goes to (or None), and its key: a hash of the input
files' identity (real path, size, modification time) and of the settings. A result file records its
row (``archive_row``, with the key) in its header, and is written under a temporary name and renamed,
so that it is whole or absent. A run keeps the rows of the earlier table whose key is the same (and,
where results are files, whose file still holds that key), keeps failed rows unless told to retry
them, runs the rest on Dask, and writes the whole table, sorted, again.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass
class Item:
    path: str
    output: str | None  # the result file (None: the table row is the only result)
    key: str = ""


def digest(value: Any) -> str:
    """A short hash of a JSON-able value (the keys of inputs, settings and frames)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:16]


def file_identity(path: str) -> list[Any]:
    """A file as a key sees it: its real path, size and modification time (-1, -1 when it is missing)."""
    try:
        st = os.stat(path)
        return [os.path.realpath(path), st.st_size, st.st_mtime_ns]
    except OSError:
        return [os.path.realpath(path), -1, -1]


def identity_key(paths: Sequence[str], settings_key: str) -> str:
    """A hash of files (real path, size, modification time) and of the settings."""
    return digest([settings_key, *(file_identity(p) for p in paths)])


def camera_of(path: str, camera: str | None) -> str:
    """The table's camera of an image: as given, else the name of its folder."""
    return camera if camera is not None else Path(path).resolve().parent.name


def error_text(exc: BaseException) -> str:
    """An input's error as one line for its row: skytool's own message, or the exception's type and text."""
    from skytool.errors import SkytoolError

    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if isinstance(exc, SkytoolError) else f"{type(exc).__name__}: {text}"


def stored_row(item: Item) -> dict[str, Any] | None:
    """The row that ``item``'s result file holds, if the file is a readable artefact of the same key."""
    if item.output is None or not Path(item.output).is_file():
        return None
    from skytool.io.artefacts import read_header

    try:
        header = read_header(item.output)
    except Exception:  # unreadable: done again and overwritten
        return None
    row = header.get("archive_row")
    return row if isinstance(row, dict) and row.get("input_key") == item.key else None


def run_archive(
    items: list[Item],
    task: Callable[[list[Any], Any], list[dict[str, Any]]],
    settings: Any,
    table: str,
    columns: Sequence[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    chunk: int | None = None,
    progress: bool = True,
    retry_failed: bool = False,
    label: str = "images",
) -> dict[str, Any]:
    """Run ``task`` over the items not done yet, and write the table of all of them; the run's summary."""
    from skytool.archive.engine import run_tasks
    from skytool.archive.table import read_rows, sort_rows, write_table

    earlier = {r.get("input_key"): r for r in read_rows(table)}
    done, pending = [], []
    for item in items:
        row = earlier.get(item.key)
        if row is not None and str(row.get("status")) == "0" and item.output is not None:
            row = stored_row(item)  # its result file must still be there, and of the same key
        elif row is not None and str(row.get("status")) != "0" and retry_failed:
            row = None
        if row is None:
            row = stored_row(item)
        if row is not None:
            done.append({**row, "file": item.path})
        else:
            pending.append(item)
    t0 = time.perf_counter()
    new_rows: list[dict[str, Any]] = []
    engine: dict[str, Any] = {}
    if pending:
        new_rows, report = run_tasks(task, pending, settings, workers=workers, scheduler=scheduler, chunk=chunk,
                                     progress=progress, label=label)  # fmt: skip
        work_seconds = sum(float(r["seconds"]) for r in new_rows if r.get("seconds") not in ("", None))
        engine = {
            "workers": report.workers,
            "tasks": report.chunks,
            "scheduler": report.scheduler,
            "cluster_start_seconds": round(report.cluster_start_seconds, 3),
            "task_seconds_total": round(sum(report.task_seconds), 3),
            "image_seconds_total": round(work_seconds, 3),
        }
    rows = sort_rows(done + new_rows)
    write_table(table, rows, columns)
    return {
        "table": table,
        "images": len(rows),
        "done": len(new_rows),
        "reused": len(done),
        "failed": sum(1 for r in rows if str(r.get("status")) != "0"),
        "seconds": round(time.perf_counter() - t0, 3),
        **({"engine": engine} if engine else {}),
    }


def result_paths(files: list[str], folder: Path, suffix: str) -> list[str]:
    """Each image's result file in ``folder``: ``STEM{suffix}``, or ``PARENT_STEM{suffix}`` for stems
    that two folders share."""
    from skytool.errors import ParameterError

    stems = [Path(f).stem for f in files]
    out = []
    for f, stem in zip(files, stems, strict=True):
        name = stem if stems.count(stem) == 1 else f"{Path(f).resolve().parent.name}_{stem}"
        out.append(str(folder / f"{name}{suffix}"))
    if len(set(out)) != len(out):
        raise ParameterError("IMAGES", f"two images would share a result file in {folder}; give them distinct names")
    return out
