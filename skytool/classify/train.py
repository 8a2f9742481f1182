"""Training and evaluating classifiers over sets of images: gathering features, naming clusters by hand
(contact sheets and a TOML template), and the accuracy figures of a labelled set."""

from __future__ import annotations

import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from skytool.classify.apply import classify_image, image_label_map
from skytool.classify.cloudmask import DEFAULT_METHOD
from skytool.classify.features import FeatureConfig, image_features
from skytool.classify.filtering import coverage, dominant
from skytool.classify.model import CLASS_IDS, CLASS_NAMES, UNNAMED, Classifier, class_id, load_classifier
from skytool.clouds.types import CLEAR, LABEL_NAMES, MASKED
from skytool.errors import ArtefactError, ParameterError
from skytool.geometry.frames import cos_angle_to
from skytool.io.atomic import atomic_path
from skytool.io.preview import auto_exposure, tonemap, write_png
from skytool.photo.image import SkyImage, load_sky_image
from skytool.photo.work import labels_to_work

Loader = Callable[[str], SkyImage]
#: Training augmentation: the spread (log) of the random per-channel gains of a camera's colour balance,
#: and of the amplitudes of the smooth field over the sky (see :func:`augmented`).
AUGMENT_SIGMA = 0.3
AUGMENT_FIELD = 0.2


@dataclass
class Gathered:
    """Feature rows of many images, their labels (255: none), and what contact sheets need."""

    rows: np.ndarray
    labels: np.ndarray | None
    sources: np.ndarray  # (N,) image index of each row
    positions: np.ndarray  # (N,) flat working-grid index of each row
    images: list[str]
    work_rgb: list[np.ndarray] = field(default_factory=list)
    seconds: float = 0.0


def gather(
    paths: Sequence[str],
    config: FeatureConfig,
    *,
    labels: str | None = None,
    require_labels: bool = True,
    rows_per_image: int = 20_000,
    seed: int = 0,
    keep_rgb: bool = False,
    augment: bool = False,
    loader: Loader = load_sky_image,
    progress: Callable[[int, int], None] | None = None,
) -> Gathered:
    """Features of up to ``rows_per_image`` random valid pixels of every image, and their labels.

    ``augment`` adds a copy of every image as a random camera shows it (see :func:`augmented`), so
    that the classifier does not learn one camera's colours, nor that a clear sky is exactly
    Hosek-Wilkie.
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    all_rows, all_labels, all_src, all_pos, rgbs = [], [], [], [], []
    have_labels: list[bool] = []
    for i, path in enumerate(paths):
        image = loader(path)
        truth = image_label_map(image, labels)
        have_labels.append(truth is not None)
        work_truth = labels_to_work(truth, image, config.work_size).ravel() if truth is not None else None
        original = image.pixels
        # With augmentation, each image counts twice: as it is and as another camera would show it.
        for copy in (False, True) if augment else (False,):
            image.pixels = augmented(image, rng) if copy else original
            feats = image_features(image, config)
            valid_flat = np.flatnonzero(feats.work.valid.ravel())
            if valid_flat.size > rows_per_image:
                valid_flat = np.sort(rng.choice(valid_flat, rows_per_image, replace=False))
            all_rows.append(feats.values.reshape(-1, feats.values.shape[2])[valid_flat])
            if work_truth is not None:
                all_labels.append(work_truth[valid_flat])
            else:
                all_labels.append(np.full(valid_flat.size, MASKED, dtype=np.uint8))
            all_src.append(np.full(valid_flat.size, i))
            all_pos.append(valid_flat)
            if keep_rgb and not copy:
                rgbs.append(feats.work.rgb)  # contact sheets show the image as it is
        image.pixels = original
        if progress is not None:
            progress(i + 1, len(paths))
    if any(have_labels) and not all(have_labels) and require_labels:
        missing = [p for p, h in zip(paths, have_labels, strict=True) if not h]
        raise ParameterError("labels", f"{missing[0]}: has no labels while other images do ({len(missing)} without)")
    rows = np.concatenate(all_rows) if all_rows else np.zeros((0, len(config.names)), dtype=np.float32)
    lab = np.concatenate(all_labels) if any(have_labels) else None
    return Gathered(
        rows,
        lab,
        np.concatenate(all_src) if all_src else np.zeros(0, dtype=np.int64),
        np.concatenate(all_pos) if all_pos else np.zeros(0, dtype=np.int64),
        [str(p) for p in paths],
        rgbs,
        time.perf_counter() - t0,
    )


def augmented(image: SkyImage, rng: np.random.Generator) -> np.ndarray:
    """``image``'s pixels as another camera and another clear sky might show them.

    A random exposure (1e-3 to 1e3), a colour balance (a log-normal gain per channel, sigma
    ``AUGMENT_SIGMA``) and a smooth multiplicative field over the sky: terms in cos(theta), in the
    cosine of the angle to the sun and in one horizontal direction, each with a log amplitude of sigma
    ``AUGMENT_FIELD``, shared by the channels and per channel. Real skies and lenses differ from any
    analytic model this smoothly (vignetting, aerosols, processing); clouds do not.
    """
    theta, phi = image.theta, image.phi
    ct = np.cos(theta)
    horizontal = np.sin(theta) * np.cos(phi - rng.uniform(0.0, 2.0 * np.pi))
    cg = cos_angle_to(theta, phi, image.sun.direction) if image.sun is not None else np.zeros_like(ct)
    basis = np.stack([ct, cg, horizontal], axis=-1).astype(np.float32)
    shared = rng.normal(0.0, AUGMENT_FIELD, 3)
    per_channel = rng.normal(0.0, AUGMENT_FIELD / 2.0, (3, 3))
    log_field = basis @ (shared[:, None] + per_channel).astype(np.float32)  # (H, W, 3)
    log_gain = rng.normal(0.0, AUGMENT_SIGMA, 3) + rng.uniform(-3.0, 3.0) * np.log(10.0)
    return (image.pixels * np.exp(log_field + log_gain.astype(np.float32))).astype(np.float32)


# -- naming clusters by hand ------------------------------------------------------------------------
def write_contact_sheets(
    directory: str | Path, clf: Classifier, data: Gathered, *, per_sheet: int = 36, tile: int = 32, seed: int = 0
) -> list[Path]:
    """One PNG per cluster: ``per_sheet`` patches of training images centred on that cluster's pixels."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    assign = clf.nearest(data.rows)
    size = clf.config.work_size
    exposures = [auto_exposure(rgb) for rgb in data.work_rgb]
    cols = int(np.ceil(np.sqrt(per_sheet)))
    paths = []
    half = tile // 2
    for k in range(clf.k):
        members = np.flatnonzero(assign == k)
        pick = rng.choice(members, min(per_sheet, members.size), replace=False) if members.size else members
        sheet = np.full((cols * (tile + 2), cols * (tile + 2), 3), 40, dtype=np.uint8)
        for n, row in enumerate(pick):
            src, pos = int(data.sources[row]), int(data.positions[row])
            y, x = divmod(pos, size)
            rgb = data.work_rgb[src]
            pad = np.pad(rgb, ((half, half), (half, half), (0, 0)))
            crop = tonemap(pad[y : y + tile, x : x + tile], exposures[src])
            crop[half, ::4] = (255, 0, 255)
            crop[::4, half] = (255, 0, 255)
            r, c = divmod(n, cols)
            sheet[r * (tile + 2) + 1 : r * (tile + 2) + 1 + tile, c * (tile + 2) + 1 : c * (tile + 2) + 1 + tile] = crop
        path = out / f"cluster_{k:03d}.png"
        write_png(path, sheet)
        paths.append(path)
    return paths


def write_template(path: str | Path, classifier_path: str, clf: Classifier, sheets: list[Path]) -> None:
    """A TOML file with one empty entry per cluster, for a person to fill with cloud types."""
    total = max(int(clf.counts.sum()), 1)
    lines = [
        "# skytool classify: name the cloud type of every cluster, then run",
        f"#   skytool classify fit --cluster-labels {Path(path).name} -o classifier.npz",
        f"# Types: {', '.join(CLASS_NAMES)} (stratus is overcast). Each sheet shows patches of the",
        "# training images centred (magenta cross) on pixels of that cluster.",
        f'classifier = "{Path(classifier_path).resolve()}"',
        "",
        "[clusters]",
    ]
    for k in range(clf.k):
        sheet = sheets[k].name if k < len(sheets) else ""
        lines.append(f'"{k}" = ""  # {100.0 * clf.counts[k] / total:.1f} % of the training pixels; {sheet}')
    with atomic_path(Path(path)) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def apply_cluster_labels(toml_path: str, clf: Classifier | None = None) -> tuple[Classifier, str]:
    """Name the clusters of the classifier the template refers to (or ``clf``) from ``toml_path``."""
    p = Path(toml_path)
    if not p.is_file():
        raise ParameterError("cluster_labels", f"{p}: no such file")
    try:
        doc = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError("cluster_labels", f"{p}: not valid TOML ({exc})") from None
    source = str(doc.get("classifier", ""))
    if clf is None:
        if not source:
            raise ParameterError("cluster_labels", f'{p}: names no classifier (classifier = "...npz")')
        src = Path(source) if Path(source).is_absolute() else p.parent / source
        clf = load_classifier(str(src))
    table = doc.get("clusters")
    if not isinstance(table, dict):
        raise ParameterError("cluster_labels", f"{p}: has no [clusters] table")
    classes = clf.classes.copy()
    for key, value in table.items():
        try:
            k = int(key)
        except ValueError:
            raise ParameterError("cluster_labels", f"{p}: cluster key {key!r} is not a number") from None
        if not 0 <= k < clf.k:
            raise ParameterError("cluster_labels", f"{p}: cluster {k} does not exist (0-{clf.k - 1})")
        if not isinstance(value, str) or not value.strip():
            continue
        try:
            classes[k] = class_id(value)
        except ValueError as exc:
            raise ParameterError("cluster_labels", f"{p}: cluster {k}: {exc}") from None
    missing = np.flatnonzero(classes == UNNAMED)
    if missing.size:
        raise ParameterError(
            "cluster_labels", f"{p}: clusters {', '.join(str(int(m)) for m in missing[:8])} are not named yet"
        )
    clf.classes = classes
    clf.header = {**clf.header, "named_by": str(p), "named": True}
    return clf, source


# -- evaluation ----------------------------------------------------------------------------------
@dataclass
class Evaluation:
    confusion: np.ndarray  # (5, 5) pixels: rows truth, columns prediction
    images: list[dict[str, Any]]
    masked_fraction: float
    seconds_per_image: float
    #: Cloud or sky right, over every labelled sky pixel: a pixel skytool masks counts as wrong.
    cloud_sky_accuracy: float = float("nan")
    method: str = "auto"

    @property
    def pixel_accuracy(self) -> float:
        total = self.confusion.sum()
        return float(np.trace(self.confusion) / total) if total else float("nan")

    @property
    def whole_sky_accuracy(self) -> float:
        if not self.images:
            return float("nan")
        return float(np.mean([r["dominant_truth"] == r["dominant"] for r in self.images]))

    def f1(self) -> dict[str, float]:
        out = {}
        for i, name in enumerate(CLASS_NAMES):
            tp = self.confusion[i, i]
            fp = self.confusion[:, i].sum() - tp
            fn = self.confusion[i, :].sum() - tp
            denom = 2 * tp + fp + fn
            out[name] = float(2 * tp / denom) if denom else float("nan")
        return out

    def describe(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "cloud_sky_accuracy": self.cloud_sky_accuracy,
            "pixel_accuracy": self.pixel_accuracy,
            "whole_sky_accuracy": self.whole_sky_accuracy,
            "f1": self.f1(),
            "confusion": {
                "classes": list(CLASS_NAMES),
                "rows": "truth",
                "columns": "prediction",
                "pixels": self.confusion.tolist(),
            },
            "masked_fraction": self.masked_fraction,
            "seconds_per_image": self.seconds_per_image,
            "images": self.images,
        }


def cloud_sky_counts(pred: np.ndarray, truth: np.ndarray) -> tuple[int, int, int]:
    """Of the labelled pixels of ``truth``: how many ``pred`` calls cloud or sky rightly (a masked
    prediction is wrong), how many it masks, and how many there are."""
    labelled = truth != MASKED
    said_cloud = (pred != CLEAR) & (pred != MASKED)
    right = int(np.count_nonzero(labelled & (pred != MASKED) & ((truth != CLEAR) == said_cloud)))
    return right, int(np.count_nonzero(labelled & (pred == MASKED))), int(np.count_nonzero(labelled))


def evaluate(
    paths: Sequence[str],
    clf: Classifier,
    *,
    labels: str | None = None,
    loader: Loader = load_sky_image,
    progress: Callable[[int, int], None] | None = None,
    method: str = DEFAULT_METHOD,
) -> Evaluation:
    """Classify every labelled image with ``method`` and compare with its labels: the classes on the
    pixels valid in both, and cloud or sky on every labelled pixel (masked counts as wrong)."""
    n = max(CLASS_IDS) + 1
    confusion = np.zeros((n, n), dtype=np.int64)
    records = []
    masked = 0
    sky = 0
    seconds = 0.0
    cloud_sky_right = 0
    for i, path in enumerate(paths):
        image = loader(path)
        truth = image_label_map(image, labels)
        if truth is None:
            raise ParameterError(
                "labels", f"{path}: has no labels to evaluate against (no label channel; give --labels)"
            )
        t0 = time.perf_counter()
        result = classify_image(image, clf, method=method)
        seconds += time.perf_counter() - t0
        right, masked_here, labelled = cloud_sky_counts(result.labels, truth)
        cloud_sky_right += right
        masked += masked_here
        sky += labelled
        both = (truth != MASKED) & (result.labels != MASKED)
        np.add.at(confusion, (truth[both].astype(np.int64), result.labels[both].astype(np.int64)), 1)
        truth_frac = coverage(truth, image.projection.solid_angles())
        records.append(
            {
                "image": str(path),
                "pixel_accuracy": float(np.mean(truth[both] == result.labels[both])) if both.any() else float("nan"),
                "dominant": result.dominant,
                "dominant_truth": dominant(truth_frac),
                "cloud_fraction": 1.0 - result.fractions[LABEL_NAMES[0]],
                "cloud_fraction_truth": 1.0 - truth_frac[LABEL_NAMES[0]],
            }
        )
        if progress is not None:
            progress(i + 1, len(paths))
    if not records:
        raise ArtefactError("no images to evaluate")
    return Evaluation(
        confusion, records, masked / max(sky, 1), seconds / len(records), cloud_sky_right / max(sky, 1), method
    )


def confusion_table(ev: Evaluation) -> str:
    """The confusion matrix as a Markdown table (rows truth, columns prediction, row-normalised %)."""
    head = "| truth \\ predicted | " + " | ".join(CLASS_NAMES) + " | pixels |"
    lines = [head, "|" + "---|" * (len(CLASS_NAMES) + 2)]
    for i, name in enumerate(CLASS_NAMES):
        row = ev.confusion[i]
        total = row.sum()
        cells = [f"{100.0 * v / total:.1f}" if total else "-" for v in row]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {total} |")
    return "\n".join(lines)
