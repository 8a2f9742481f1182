"""``skytool classify`` over an archive: one task per chunk of images, one row per image.

Each worker loads the classifier once (it is cached by path and modification time in the worker's
process) and classifies its images as the single-image command does. An image's labels file records
the key of its input (path, size, modification time) and of the settings; a run that finds a valid
labels file with the same key takes its row from it instead of classifying again, and a partial
file cannot exist (files are written to a temporary name and renamed). With ``--no-labels`` the
previous table's rows play that part. A bad image becomes a row with its one-line error.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from skytool.archive.run import (
    Item,
    camera_of,
    digest,
    error_text,
    file_identity,
    identity_key,
    result_paths,
    run_archive,
)
from skytool.clouds.types import LABEL_NAMES
from skytool.errors import ParameterError

TYPES = tuple(LABEL_NAMES.values())
#: The table's columns, in order (``TYPES`` are the cloud fraction of each type over the unmasked sky).
COLUMNS = (
    "time", "camera", "file", "status", "error", "cloud_fraction", *TYPES, "dominant", "masked_fraction",
    "sun_elevation_deg", "sun_azimuth_deg", "sun_source", "sky_fit_turbidity", "sky_fit_residual_log",
    "sky_fit_fallback", "method", "seconds", "labels", "input_key",
)  # fmt: skip


@dataclass
class Settings:
    """What decides an image's result, shared by every task."""

    classifier: str
    method: str
    filtering: bool = True
    image_options: dict[str, Any] = field(default_factory=dict)
    lat: float | None = None
    lon: float | None = None
    time_from: str = "auto"
    time_pattern: str | None = None
    timezone: str | None = None
    camera: str | None = None

    def key(self) -> str:
        fields = {k: v for k, v in vars(self).items() if k != "camera"}
        fields["classifier"] = file_identity(self.classifier)
        return digest(fields)


_CLASSIFIERS: dict[tuple[str, int], Any] = {}


def _classifier(path: str) -> Any:
    """The classifier, loaded once per worker process (and again only if its file changes)."""
    from skytool.classify.model import load_classifier

    key = (os.path.realpath(path), os.stat(path).st_mtime_ns)
    if key not in _CLASSIFIERS:
        _CLASSIFIERS.clear()
        clf = load_classifier(path)
        clf.header.setdefault("source", path)
        _CLASSIFIERS[key] = clf
    return _CLASSIFIERS[key]


def row_from_summary(path: str, summary: dict[str, Any], settings: Settings, when: Any, labels: str | None,
                     key: str) -> dict[str, Any]:  # fmt: skip
    """One table row of a classified image, from its summary."""
    counts = summary["masked_pixels"]
    w, h = summary["size"]
    sky_total = w * h - counts.get("outside", 0) - counts.get("below_horizon", 0)
    masked_sky = counts["total"] - counts.get("outside", 0) - counts.get("below_horizon", 0)
    sun = summary.get("sun") or {}
    fit = summary.get("sky_fit") or {}
    row: dict[str, Any] = {
        "time": when.isoformat() if when is not None else "",
        "camera": camera_of(path, settings.camera),
        "file": path,
        "status": 0,
        "error": "",
        "cloud_fraction": summary["cloud_fraction"],
        **{t: summary["coverage"].get(t, 0.0) for t in TYPES},
        "dominant": summary["dominant"],
        "masked_fraction": round(masked_sky / sky_total, 6) if sky_total > 0 else 1.0,
        "sun_elevation_deg": sun.get("sun_elevation_deg", ""),
        "sun_azimuth_deg": sun.get("sun_azimuth_deg", ""),
        "sun_source": sun.get("source", "none"),
        "sky_fit_turbidity": fit.get("turbidity", ""),
        "sky_fit_residual_log": fit.get("residual_log", ""),
        "sky_fit_fallback": fit.get("fallback", ""),
        "method": summary.get("method", ""),
        "seconds": summary.get("seconds", ""),
        "labels": labels or "",
        "input_key": key,
    }
    return row


def failed_row(path: str, settings: Settings, when: Any, error: str, key: str) -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(COLUMNS, "")
    row.update(time=when.isoformat() if when is not None else "", camera=camera_of(path, settings.camera), file=path,
               status=1, error=error, input_key=key)  # fmt: skip
    return row


def classify_chunk(items: list[Item], settings: Settings) -> list[dict[str, Any]]:
    """The task: classify ``items`` (skipping those already done), one row each, errors as rows."""
    from skytool.archive.inputs import image_time, timezone_of
    from skytool.classify.apply import classify_image
    from skytool.classify.output import write_labels
    from skytool.geometry.sun import sun_from_times
    from skytool.photo.image import load_sky_image

    zone = timezone_of(settings.timezone)
    rows = []
    for item in items:
        key = item.key
        when = None
        t0 = time.perf_counter()
        try:
            from skytool.io.exr import read_metadata

            meta = read_metadata(item.path) if settings.time_from in ("auto", "metadata") else {}
            when = image_time(item.path, meta, settings.time_from, settings.time_pattern, zone)
            sun = None
            if when is not None and settings.lat is not None and settings.lon is not None:
                sun = sun_from_times([when], settings.lat, settings.lon)[0]
            sky = load_sky_image(item.path, sun=sun, **settings.image_options)
            if sun is not None:
                sky.sun_source = "time"
            result = classify_image(sky, _classifier(settings.classifier), filtering=settings.filtering,
                                    method=settings.method)  # fmt: skip
            summary = result.summary(sky)
            summary["method_option"] = settings.method
            summary["seconds"] = round(time.perf_counter() - t0, 4)
            row = row_from_summary(item.path, summary, settings, when, item.output, key)
            if item.output is not None:
                write_labels(item.output, sky, result, {**summary, "classifier": settings.classifier},
                             archive_row=row)  # fmt: skip
            rows.append(row)
        except Exception as exc:  # a bad image must not stop the batch
            rows.append(failed_row(item.path, settings, when, error_text(exc), key))
    return rows


def classify_archive(
    inputs: list[str],
    classifier: str,
    table: str,
    *,
    method: str,
    filtering: bool = True,
    image_options: dict[str, Any] | None = None,
    lat: float | None = None,
    lon: float | None = None,
    time_from: str = "auto",
    timezone: str | None = None,
    camera: str | None = None,
    labels_dir: str | None = "",
    workers: int | None = None,
    scheduler: str | None = None,
    chunk: int | None = None,
    progress: bool = True,
    retry_failed: bool = False,
) -> dict[str, Any]:
    """Classify every image of ``inputs`` into the table (see the module doc); return the run's summary.

    ``labels_dir``: None for no labels files, "" for a folder beside the table (``TABLE_labels``).
    Images already done (:func:`skytool.archive.run.run_archive`) are not classified again; nor are
    those that failed, unless ``retry_failed``. No cluster starts when all are done.
    """
    from skytool.archive.inputs import expand_inputs, parse_time_from, timezone_of
    from skytool.archive.table import check_table_path
    from skytool.classify.model import load_classifier

    check_table_path(table)
    if not Path(classifier).is_file():
        raise ParameterError("classifier", f"{classifier}: no such file")
    load_classifier(classifier)  # a wrong file is refused here, once, not in every task
    source, pattern = parse_time_from(time_from)
    timezone_of(timezone)  # checked before any work
    if (lat is None) != (lon is None):
        raise ParameterError("lat", "give --lat and --lon together")
    files = expand_inputs(inputs)
    settings = Settings(classifier, method, filtering, dict(image_options or {}), lat, lon, source, pattern,
                        timezone, camera)  # fmt: skip
    targets: list[str | None] = [None] * len(files)
    if labels_dir is not None:
        folder = Path(labels_dir) if labels_dir else Path(table).with_name(f"{Path(table).stem}_labels")
        folder.mkdir(parents=True, exist_ok=True)
        targets = list(result_paths(files, folder, "_labels.npz"))
    skey = settings.key()
    items = [Item(f, t, identity_key([f], skey)) for f, t in zip(files, targets, strict=True)]
    summary = run_archive(items, classify_chunk, settings, table, COLUMNS, workers=workers, scheduler=scheduler,
                          chunk=chunk, progress=progress, retry_failed=retry_failed)  # fmt: skip
    summary["classified"] = summary.pop("done")
    summary["labels_dir"] = str(Path(targets[0]).parent) if targets and targets[0] is not None else None
    return summary
