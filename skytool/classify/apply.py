"""Classify one whole-sky image, and read the label maps that training and evaluation compare with."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from skytool.classify.cloudmask import (
    AUTO_MAX_HOSEK_RESIDUAL,
    AUTO_MIN_CLEAR_SHARE,
    DECIDED_MASKS,
    DEFAULT_METHOD,
    Decision,
    cloud_mask,
    fill_nearest,
    grid_majority,
    resolve_method,
)
from skytool.classify.features import ImageFeatures, image_features
from skytool.classify.filtering import aureole_rule, clear_match_rule, coverage, dominant, filter_labels, sky_rules
from skytool.classify.model import UNNAMED, Classifier
from skytool.clouds.types import CIRRUS, CLEAR, LABEL_NAMES, MASKED
from skytool.errors import ArtefactError, ParameterError, SkytoolError
from skytool.io.artefacts import HEADER_KEY
from skytool.io.metadata import check_header
from skytool.photo.image import SkyImage, angle_to_sun
from skytool.photo.threads import one_blas_thread
from skytool.photo.work import WorkImage, grid_index, to_works
from skytool.sky.colour import LUMA
from skytool.sky.skyfit import model_radiance

VALID_IDS = (*sorted(LABEL_NAMES), MASKED)


@dataclass
class ClassifyResult:
    """Labels of every input pixel (0-4, 255 masked), and what the summary reports."""

    labels: np.ndarray  # (H, W) uint8
    work_labels: np.ndarray  # (S, S) uint8
    fractions: dict[str, float]
    dominant: str
    features: ImageFeatures
    timings: dict[str, float] = field(default_factory=dict)
    method: str = "kmeans"
    decision: Decision | None = None
    method_note: str = ""

    def summary(self, image: SkyImage) -> dict[str, Any]:
        counts = image.mask_counts()
        masked_total = int(np.count_nonzero(self.labels == MASKED))
        h, w = image.shape
        return {
            "image": image.path,
            "size": [w, h],
            "projection": image.projection.describe()["projection"],
            "projection_source": image.projection_source,
            "low_dynamic_range": bool(image.low_dynamic_range),
            "sun": None if image.sun is None else {**image.sun.describe(), "source": image.sun_source},
            "coverage": {k: round(v, 6) for k, v in self.fractions.items()},
            "cloud_fraction": round(1.0 - self.fractions["clear"], 6),
            "dominant": self.dominant,
            "masked_pixels": {**counts, "total": masked_total},
            "obstruction": image.obstruction_source,
            "method": self.method,
            **({"method_choice": self.method_note} if self.method_note else {}),
            **({"cloud_sky_decision": self.decision.describe()} if self.decision is not None else {}),
            "sky_fit": self.features.sky_fit.describe(),
            "seconds": round(sum(self.timings.values()), 4),
        }


@one_blas_thread
def classify_image(
    image: SkyImage, clf: Classifier, *, filtering: bool = True, method: str = DEFAULT_METHOD
) -> ClassifyResult:
    """Label every pixel of ``image``: cloud or sky by ``method`` (:mod:`skytool.classify.cloudmask`;
    ``kmeans`` lets the classifier decide that too), and the type of cloud by ``clf``
    (:mod:`skytool.classify.model`)."""
    chosen = resolve_method(method, image)
    if not clf.named:
        raise ArtefactError(
            f"{clf.header.get('source', 'the classifier')}: {int(np.sum(clf.classes == UNNAMED))} clusters are not "
            "named yet; name them in the TOML template and run classify fit --cluster-labels"
        )
    sky = (image.theta < np.pi / 2) & ~image.masked
    if not sky.any():
        reasons = ", ".join(f"{k} {v}" for k, v in image.mask_counts().items() if v) or "none"
        raise SkytoolError(f"{image.path}: no pixel of the sky is usable (masked: {reasons}); nothing to classify")
    if chosen != "kmeans":
        return _classify_two_stage(image, clf, filtering, chosen)
    feats = image_features(image, clf.config)
    result = _classify_kmeans(image, clf, filtering, feats)
    if method != "auto":
        return result
    share, residual = hosek_mismatch(result, image)
    if share < AUTO_MIN_CLEAR_SHARE or residual <= AUTO_MAX_HOSEK_RESIDUAL:
        result.method_note = _auto_note(share, residual, "kmeans")
        return result
    # The fitted Hosek sky does not explain the clear sky of this image (a real capture's haze, colour
    # processing or aureole): its features mislead the classifier, and the image-based reference decides.
    out = _classify_two_stage(image, clf, filtering, "adaptive", feats)
    out.method_note = _auto_note(share, residual, "adaptive")
    # The summary's seconds count the classifier's pass too (the features are shared and counted once).
    out.timings["auto_kmeans"] = sum(v for k, v in result.timings.items() if k not in feats.timings)
    return out


def hosek_mismatch(result: ClassifyResult, image: SkyImage) -> tuple[float, float]:
    """The share of the working grid that ``result`` calls clear, and how far the fitted clear sky's
    colour is from those pixels: the robust spread (median absolute deviation) of ln(B/R) observed over
    fitted: 0 for a Hosek-Wilkie sky (skytool's held-out renders with a fifth or more of the sky clear:
    at most 0.034), 0.16-1.4 on the four CC0 captures. Infinite where no clear sky could be fitted
    (no sun, or too few clear pixels) though a fifth of the sky is clear."""
    work, fit = result.features.work, result.features.sky_fit
    clear = work.valid & (result.work_labels == CLEAR)
    share = float(np.count_nonzero(clear)) / float(max(int(np.count_nonzero(work.valid)), 1))
    if image.sun is None or fit.fallback or np.count_nonzero(clear) < 64:
        return share, float("inf") if share >= AUTO_MIN_CLEAR_SHARE else 0.0
    ref = model_radiance(fit, image.sun, work.theta[clear], work.phi[clear])
    obs = np.maximum(work.rgb[clear], 1e-30).astype(np.float64)
    ref = np.maximum(ref, 1e-30)
    d = np.log(obs[:, 2] / obs[:, 0]) - np.log(ref[:, 2] / ref[:, 0])
    return share, float(np.median(np.abs(d - np.median(d))))


def _auto_note(share: float, residual: float, chosen: str) -> str:
    if share < AUTO_MIN_CLEAR_SHARE:
        why = f"clear share {share:.2f} < {AUTO_MIN_CLEAR_SHARE}"
    elif not np.isfinite(residual):
        why = "no Hosek sky could be fitted to its clear pixels"
    else:
        sign = "<=" if residual <= AUTO_MAX_HOSEK_RESIDUAL else ">"
        why = f"fitted Hosek sky vs the clear pixels: ln(B/R) spread {residual:.3f} {sign} {AUTO_MAX_HOSEK_RESIDUAL}"
    return f"auto (HDR): {chosen}; {why}"


def _classify_kmeans(image: SkyImage, clf: Classifier, filtering: bool, feats: ImageFeatures) -> ClassifyResult:
    """The one-stage classifier: the nearest representative decides cloud or sky and the type."""
    timings = dict(feats.timings)
    t0 = time.perf_counter()
    work = feats.work
    s = clf.config.work_size
    raw = _work_predictions(feats, s, clf.predict)
    timings["nearest"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if filtering:
        filtered = _aureole(filter_labels(raw, work.valid), image, work)
        if "q" in feats.names and "cq" in feats.names:  # (a classifier's features may leave them out)
            q, cq = (feats.values[..., feats.names.index(n)] for n in ("q", "cq"))
            filtered = clear_match_rule(filtered, q, cq, work.valid)
        work_labels = sky_rules(filtered, work.theta, work.valid)
    else:
        work_labels = raw
    flat = work_labels.ravel()
    back = work.back_index
    labels = np.where(back >= 0, flat[np.maximum(back, 0)], MASKED).astype(np.uint8)
    fractions = coverage(labels, image.projection.solid_angles())
    timings["filter_and_map"] = time.perf_counter() - t0
    return ClassifyResult(labels, work_labels, fractions, dominant(fractions), feats, timings)


def _classify_two_stage(
    image: SkyImage, clf: Classifier, filtering: bool, method: str, feats: ImageFeatures | None = None
) -> ClassifyResult:
    """Cloud or sky per input pixel by ``method``, then the cloud type by the classifier."""
    s = clf.config.work_size
    decided: WorkImage | None = None
    plain: WorkImage | None = None
    resample = time.perf_counter()
    if method not in ("nbr", "threshold"):  # (they decide on the input's pixels alone)
        # The grid with the sun's masks kept (the decision labels them) and, for the features, without.
        decided, *rest = to_works(image, s, (DECIDED_MASKS, ()) if feats is None else (DECIDED_MASKS,))
        plain = rest[0] if rest else None
    resample = time.perf_counter() - resample
    cloud, decision, timings = cloud_mask(image, s, method, work=decided)
    if feats is None:
        feats = image_features(image, clf.config, work=plain)
    timings.update(feats.timings)
    if decided is not None:
        timings["resample"] = resample + timings.get("resample", 0.0)
    t0 = time.perf_counter()
    work = feats.work
    types = _work_predictions(feats, s, clf.predict_cloud_type)
    if decision is not None and decision.dark is not None and decision.dark.any():
        # Cloud darker than the clear sky (the darker cue) is thick: water, not a thin ice veil (which adds
        # light to the sky behind it). Wasteland's grey block by the low sun read as cirrus, and its
        # reconstruction as a thin layer at 9 km could not make it dark.
        dark_work = grid_majority(work.back_index, decision.dark, s) & work.valid
        if dark_work.any():
            types[dark_work] = clf.predict_water_type(feats.values[dark_work]).astype(np.uint8)
    timings["nearest"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # The working-grid picture of cloud and sky: the majority of the input pixels' decisions.
    work_cloud = grid_majority(work.back_index, cloud, s) & work.valid
    raw = np.where(work.valid, np.where(work_cloud, types, CLEAR), MASKED).astype(np.uint8)
    index = grid_index(image, s)[0]
    if filtering:
        filtered = filter_labels(raw, work.valid, min_region=1)
        smooth = _aureole(filtered, image, work)
        # The aureole's pixels are sky at the input's resolution too.
        cloud = cloud & ~((smooth == CLEAR) & (filtered == CIRRUS)).ravel()[index]
        work_labels = sky_rules(smooth, work.theta, work.valid)
    else:
        work_labels = raw
    # Every cloud pixel of the input takes the type of the nearest working pixel that has one.
    typed = work.valid & (work_labels != CLEAR) & (work_labels != MASKED)
    source = work_labels
    if not typed.any():
        typed, source = work.valid & (types != MASKED), types
    nearest_type = fill_nearest(source, typed).ravel()
    sky = (image.theta < np.pi / 2) & ~image.masked_except(DECIDED_MASKS)
    labels = np.full(image.shape, MASKED, dtype=np.uint8)
    labels[sky & ~cloud] = CLEAR
    pick = sky & cloud
    labels[pick] = nearest_type[index[pick]]
    fractions = coverage(labels, image.projection.solid_angles())
    timings["filter_and_map"] = time.perf_counter() - t0
    return ClassifyResult(labels, work_labels, fractions, dominant(fractions), feats, timings, method, decision)


def _aureole(labels: np.ndarray, image: SkyImage, work: WorkImage) -> np.ndarray:
    if image.sun is None or image.low_dynamic_range:
        return labels
    gamma = angle_to_sun(work.theta, work.phi, image.sun)
    return aureole_rule(labels, work.rgb @ LUMA, gamma, work.valid)


def _work_predictions(feats: ImageFeatures, size: int, predict: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """(S, S) uint8: ``predict`` of every valid working pixel's features, ``MASKED`` elsewhere."""
    out = np.full((size, size), MASKED, dtype=np.uint8)
    rows = feats.rows()
    if rows.shape[0]:
        out[feats.work.valid] = predict(rows).astype(np.uint8)
    return out


# -- label maps ------------------------------------------------------------------------------------
def label_template(template: str, image_path: str) -> str:
    """``template`` with ``{stem}``, ``{name}`` and ``{dir}`` of ``image_path`` filled in."""
    p = Path(image_path)
    return template.format(stem=p.stem, name=p.name, dir=str(p.parent))


def read_label_map(path: str | os.PathLike[str], image: SkyImage, option: str = "labels") -> np.ndarray:
    """A per-pixel label map for ``image``: the ``label`` channel of an EXR (a synthetic render), a
    one-channel EXR/PNG of ids, or an NPZ (a ``labels`` artefact, or a plain array ``label``)."""
    p = Path(path)
    if not p.is_file():
        raise ParameterError(option, f"{p}: no such label file")
    ext = p.suffix.lower()
    if ext == ".npz":
        import json

        # A labels artefact, or a plain NPZ of someone else's making: one read either way.
        try:
            with np.load(p, allow_pickle=False) as data:
                header = json.loads(str(data[HEADER_KEY])) if HEADER_KEY in data.files else {}
                arrays = {k: data[k] for k in data.files if k != HEADER_KEY}
        except (OSError, ValueError) as exc:
            raise ArtefactError(f"{p}: not a readable .npz ({exc})") from None
        if not isinstance(header, dict):
            raise ArtefactError(f"{p}: malformed skytool header")
        if header.get("kind") not in (None, "labels"):
            raise ArtefactError(f"{p}: is a skytool {header.get('kind')}, expected labels")
        if header.get("kind") == "labels":
            check_header(header, str(p), "labels")
        key = "label" if "label" in arrays else "labels" if "labels" in arrays else None
        if key is None:
            raise ArtefactError(f"{p}: holds no 'label' array")
        labels = np.asarray(arrays[key])
        proj = header.get("projection")
        mine = image.projection.describe()["projection"]
        if proj is not None and proj != mine:
            raise ArtefactError(f"{p}: labels of a {proj} image, but {image.path} is {mine}")
    elif ext in (".exr", ".png", ".tif", ".tiff"):
        labels = _label_image(p)
    else:
        raise ParameterError(option, f"{p}: unsupported label file {ext or '(none)'}; expected .exr, .png or .npz")
    h, w = image.shape
    if labels.shape != (h, w):
        raise ArtefactError(
            f"{p}: labels are {labels.shape[1] if labels.ndim > 1 else '?'}x{labels.shape[0]}, "
            f"but {image.path} is {w}x{h}; expected labels of the same size and projection"
        )
    return _checked_ids(labels, p)


def _label_image(p: Path) -> np.ndarray:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(p))
    if inp is None:
        raise ArtefactError(f"{p}: not a readable label image ({' '.join(oiio.geterror().split())})")
    try:
        spec = inp.spec()
        names = list(spec.channelnames)
        fmt = oiio.UINT8 if spec.format.basetype == oiio.UINT8 else oiio.FLOAT
        data = inp.read_image(0, 0, 0, spec.nchannels, fmt)
    finally:
        inp.close()
    if data is None:
        raise ArtefactError(f"{p}: truncated label image")
    arr = np.asarray(data)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if "label" in names:
        arr = arr[..., names.index("label")]
    elif arr.shape[2] == 1:
        arr = arr[..., 0]
    else:
        raise ArtefactError(f"{p}: has channels {names} and no 'label' channel; expected one channel of class ids")
    return arr


def _checked_ids(labels: np.ndarray, p: Path) -> np.ndarray:
    values = np.asarray(labels, dtype=np.float64)
    if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
        raise ArtefactError(f"{p}: label values must be whole class ids {list(VALID_IDS)}")
    ids = values.astype(np.int64)
    bad = ~np.isin(ids, VALID_IDS)
    if bad.any():
        raise ArtefactError(
            f"{p}: label values {sorted(set(ids[bad].tolist()))[:5]} are not class ids {list(VALID_IDS)}"
        )
    return ids.astype(np.uint8)


def image_label_map(image: SkyImage, template: str | None) -> np.ndarray | None:
    """The labels that go with ``image``: from ``template`` if given, else its own ``label`` channel."""
    if template:
        return read_label_map(label_template(template, image.path), image)
    if "label" in image.extra:
        return _checked_ids(image.extra["label"], Path(image.path))
    return None
