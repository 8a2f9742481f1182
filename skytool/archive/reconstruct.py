"""``skytool reconstruct-clouds`` over an archive: one volume per image, from the labels that
``classify`` wrote for it, one row per image in the table (see :mod:`skytool.archive.run`)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from skytool.archive.run import Item, camera_of, digest, error_text, identity_key, result_paths, run_archive
from skytool.errors import ParameterError
from skytool.reconstruct.quality import SHAPE_DEFAULT, SHAPES

COLUMNS = (
    "time", "camera", "file", "status", "error", "labels", "output", "quality", "shape", "seed", "rel_rmse_cloud",
    "rel_rmse_cloud_coarse", "irradiance_rel", "sun_elevation_deg", "sun_azimuth_deg", "sun_source",
    "disc_transmittance", "iterations", "seconds", "input_key",
)  # fmt: skip


@dataclass
class Settings:
    quality: str
    seed: int
    labels_dir: str
    image_options: dict[str, Any] = field(default_factory=dict)
    camera: str | None = None
    shape: str = SHAPE_DEFAULT
    aerial: bool | None = None  # the air in front of the clouds (None: as each image says)
    retype: bool = True  # dense stratocumulus becomes cumulus, solved again

    def key(self) -> str:
        return digest({k: v for k, v in vars(self).items() if k not in ("camera", "labels_dir")})


def labels_for(path: str, labels_dir: str) -> str:
    """The labels file ``classify`` wrote for ``path`` in ``labels_dir`` (``STEM_labels.npz``, or with the
    parent folder's name before the stem)."""
    folder = Path(labels_dir)
    plain = folder / f"{Path(path).stem}_labels.npz"
    if plain.is_file():
        return str(plain)
    return str(folder / f"{Path(path).resolve().parent.name}_{Path(path).stem}_labels.npz")


def reconstruct_chunk(items: list[Item], settings: Settings) -> list[dict[str, Any]]:
    """The task: reconstruct the clouds of ``items``, one row each, errors as rows."""
    from skytool.classify.apply import read_label_map
    from skytool.clouds.volume import save_volumes
    from skytool.photo.image import load_sky_image
    from skytool.reconstruct.pipeline import reconstruct
    from skytool.reconstruct.quality import QUALITIES

    rows = []
    for item in items:
        labels = labels_for(item.path, settings.labels_dir)
        base: dict[str, Any] = dict.fromkeys(COLUMNS, "")
        base.update(file=item.path, labels=labels, input_key=item.key, quality=settings.quality, shape=settings.shape,
                    seed=settings.seed,
                    camera=camera_of(item.path, settings.camera))  # fmt: skip
        t0 = time.perf_counter()
        try:
            sky = load_sky_image(item.path, **settings.image_options)
            labels_map = read_label_map(labels, sky)
            result = reconstruct(sky, labels_map, QUALITIES[settings.quality], seed=settings.seed, shape=settings.shape,
                                 aerial=settings.aerial, retype=settings.retype)  # fmt: skip
            summary = result.summary
            error = summary.get("error", {})
            sun = summary.get("sun", {})
            row = {**base, "status": 0, "output": item.output,
                   "time": str(sky.metadata.get("time", "")),
                   "rel_rmse_cloud": error.get("rel_rmse_cloud", ""),
                   "rel_rmse_cloud_coarse": error.get("rel_rmse_cloud_coarse", ""),
                   "irradiance_rel": error.get("irradiance_rel", ""),
                   "sun_elevation_deg": sun.get("sun_elevation_deg", ""),
                   "sun_azimuth_deg": sun.get("sun_azimuth_deg", ""),
                   "sun_source": sun.get("source", ""), "disc_transmittance": sun.get("disc_transmittance") or "",
                   "iterations": summary.get("iterations", ""),
                   "seconds": round(time.perf_counter() - t0, 3)}  # fmt: skip
            assert item.output is not None
            save_volumes(item.output, result.volumes, reconstruction={**summary, "labels": labels},
                         source_image=item.path, archive_row=row)  # fmt: skip
            rows.append(row)
        except Exception as exc:  # a bad image must not stop the batch
            rows.append({**base, "status": 1, "error": error_text(exc)})
    return rows


def reconstruct_archive(
    inputs: list[str],
    labels_dir: str,
    table: str,
    *,
    quality: str,
    shape: str = SHAPE_DEFAULT,
    seed: int = 0,
    out_dir: str | None = None,
    image_options: dict[str, Any] | None = None,
    camera: str | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    chunk: int | None = None,
    progress: bool = True,
    retry_failed: bool = False,
    aerial: bool | None = None,
    retype: bool = True,
) -> dict[str, Any]:
    """Reconstruct every image of ``inputs`` (its labels in ``labels_dir``) into ``out_dir``."""
    from skytool.archive.inputs import expand_inputs
    from skytool.archive.table import check_table_path
    from skytool.reconstruct.quality import QUALITIES

    check_table_path(table)
    if quality not in QUALITIES:
        raise ParameterError("quality", f"must be one of {', '.join(QUALITIES)}, got {quality!r}")
    if shape not in SHAPES:
        raise ParameterError("shape", f"must be one of {', '.join(SHAPES)}, got {shape!r}")
    if not Path(labels_dir).is_dir():
        raise ParameterError("labels_dir", f"{labels_dir}: no such folder (classify IMAGES --table writes one)")
    files = expand_inputs(inputs)
    folder = Path(out_dir) if out_dir else Path(table).with_name(f"{Path(table).stem}_clouds")
    folder.mkdir(parents=True, exist_ok=True)
    targets = result_paths(files, folder, "_clouds.npz")
    settings = Settings(quality, seed, labels_dir, dict(image_options or {}), camera, shape, aerial, retype)
    skey = settings.key()
    items = [
        Item(f, t, identity_key([f, labels_for(f, labels_dir)], skey)) for f, t in zip(files, targets, strict=True)
    ]
    summary = run_archive(items, reconstruct_chunk, settings, table, COLUMNS, workers=workers, scheduler=scheduler,
                          chunk=chunk or 1, progress=progress, retry_failed=retry_failed)  # fmt: skip
    summary["reconstructed"] = summary.pop("done")
    summary["out_dir"] = str(folder)
    return summary
