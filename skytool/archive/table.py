"""The table of a batch: CSV (read with ``pandas.read_csv(path, index_col="time", parse_dates=True)``)
or Parquet, written whole to a temporary file and renamed, one row per input in a stable order."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from skytool.errors import ArtefactError, ParameterError
from skytool.io.atomic import atomic_path, check_output_folder
from skytool.io.csvout import write_csv

FORMATS = (".csv", ".parquet")


def check_table_path(path: str) -> str:
    """The table's suffix, once its name and folder are checked (before any work)."""
    check_output_folder(path, "table")
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise ParameterError("table", f"{path}: must end in .csv or .parquet")
    if suffix == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ParameterError(
                "table", f"{path}: Parquet needs pyarrow (pip install pyarrow), or give a .csv"
            ) from None
    return suffix


def sort_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """By time (rows without one last), then file: the same order whatever order the tasks ended in."""
    import datetime as dt

    def key(r: dict[str, Any]) -> tuple[bool, float, str]:
        text = str(r.get("time") or "")
        stamp = dt.datetime.fromisoformat(text).timestamp() if text else 0.0
        return (not text, stamp, str(r["file"]))

    return sorted(rows, key=key)


def write_table(path: str, rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> None:
    suffix = check_table_path(path)
    if suffix == ".csv":
        write_csv(path, columns, ([_cell(row.get(k, "")) for k in columns] for row in rows))
        return
    import pandas as pd

    frame = pd.DataFrame([{k: row.get(k, "") for k in columns} for row in rows], columns=list(columns))
    for name in frame.columns:
        if frame[name].map(lambda v: isinstance(v, str)).all():
            continue
        frame[name] = pd.to_numeric(frame[name].replace("", float("nan")), errors="coerce")
    with atomic_path(path) as tmp:
        frame.to_parquet(tmp, index=False)


def _cell(value: Any) -> Any:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, bool):
        return int(value)
    return value


def read_rows(path: str) -> list[dict[str, Any]]:
    """The rows of an earlier table (for a re-run with --no-labels); none if there is no table."""
    p = Path(path)
    if not p.is_file():
        return []
    try:
        if p.suffix.lower() == ".csv":
            with open(p, newline="") as fh:
                return list(csv.DictReader(fh))
        import pandas as pd

        return [
            {k: ("" if v is None or v != v else v) for k, v in r.items()} for r in pd.read_parquet(p).to_dict("records")
        ]
    except Exception as exc:
        raise ArtefactError(f"{p}: not a readable table ({exc}); move it away to start afresh") from None
