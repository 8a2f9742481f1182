"""Representative feature vectors: k-means over many images' features, each cluster named a cloud type.

A classifier (``classifier.npz``, kind ``classifier``) holds the standardisation of the features, the
cluster centres (the representative feature vectors) and the class of every centre. Applying it gives
each valid pixel the class of its nearest centre, then filters the map: small isolated regions take
the class around them, and within cloud regions each pixel takes the majority cloud type of its
neighbourhood.

Within ``SUN_ZONE_DEG`` of the sun a second, linear stage decides whether a cloud pixel is ice
(cirrus) or water (see :class:`SunStage`): there cirrus' forward-scattering glow is as bright and white
as sunlit water cloud, and the nearest representative calls it cumulus.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skytool.classify.features import FeatureConfig
from skytool.clouds.types import CIRRUS, CLEAR, CUMULUS, LABEL_NAMES, MASKED, STRATOCUMULUS, STRATUS
from skytool.errors import ArtefactError
from skytool.io.artefacts import read_npz, write_npz

CLASS_IDS = tuple(sorted(LABEL_NAMES))  # 0..4
CLASS_NAMES = tuple(LABEL_NAMES[i] for i in CLASS_IDS)
WATER_TYPES = (CUMULUS, STRATOCUMULUS, STRATUS)
UNNAMED = -1
#: The sun stage decides ice or water for cloud pixels within this angle of the sun; it is fitted when the
#: training labels hold at least this many such pixels of each.
SUN_ZONE_DEG = 30.0
SUN_STAGE_MIN_ROWS = 200
#: ... and it overrides the nearest centre only where its probability of ice (or of water) reaches this.
SUN_STAGE_CONFIDENCE = 0.95


def class_id(name: str) -> int:
    key = name.strip().lower()
    if key == "stratus":
        key = "overcast"
    for i, n in LABEL_NAMES.items():
        if n == key:
            return i
    raise ValueError(f"unknown cloud class {name!r}; expected one of {', '.join(CLASS_NAMES)}")


@dataclass
class SunStage:
    """Ice or water for cloud pixels near the sun: a logistic regression on the standardised features.

    Near the sun the nearest representative mistakes cirrus' forward-scattering glow (bright, white)
    for sunlit water cloud. The texture tells them apart there (cirrus is smooth at every patch size)
    but it is one direction among many in the discriminants of all classes. This stage is fitted on
    the training cloud pixels within ``zone_deg`` of the sun alone, so it weighs what separates the
    two there. It only chooses between ice and water: clear stays clear, and far from the sun nothing
    changes. Where it is less sure than ``confidence`` either way, the nearest centre's type stands.
    """

    zone_deg: float
    weights: np.ndarray  # (F,) on the standardised features
    bias: float
    confidence: float = SUN_STAGE_CONFIDENCE

    def logit(self, z: np.ndarray) -> np.ndarray:
        """(N,) log odds of ice, for (N, F) standardised feature rows."""
        return np.asarray(z, dtype=np.float32) @ self.weights.astype(np.float32) + np.float32(self.bias)

    def decide(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) bool each: surely ice, surely water (neither where the stage is not sure)."""
        odds = self.logit(z)
        edge = np.float32(np.log(self.confidence / (1.0 - self.confidence)))
        return odds >= edge, odds <= -edge


@dataclass
class Classifier:
    """Standardised k-means centres and the class of each (``UNNAMED`` until named)."""

    config: FeatureConfig
    mean: np.ndarray  # (F,)
    scale: np.ndarray  # (F,)
    transform: np.ndarray  # (F, D): standardised features -> the space the centres live in
    offset: np.ndarray  # (D,)
    centres: np.ndarray  # (K, D)
    classes: np.ndarray  # (K,) int: class id or UNNAMED
    purity: np.ndarray  # (K,) fraction of a cluster's labelled training pixels of its class (nan: none)
    counts: np.ndarray  # (K,) training pixels per cluster
    header: dict[str, Any] = field(default_factory=dict)
    sun_stage: SunStage | None = None

    @property
    def named(self) -> bool:
        return bool(np.all(self.classes != UNNAMED))

    @property
    def k(self) -> int:
        return int(self.centres.shape[0])

    def project(self, rows: np.ndarray) -> np.ndarray:
        """(N, F) raw features -> (N, D) in the centres' space."""
        w = (self.transform / self.scale[:, None]).astype(np.float32)
        b = (self.offset - (self.mean / self.scale) @ self.transform).astype(np.float32)
        return np.asarray(rows, dtype=np.float32) @ w + b

    def nearest(self, rows: np.ndarray, block: int = 65536, among: np.ndarray | None = None) -> np.ndarray:
        """Index of the nearest centre of every (N, F) row of raw features (only of the centres
        ``among``, when given)."""
        pick = np.arange(self.k) if among is None else np.asarray(among)
        c = self.centres[pick].astype(np.float32)
        c2 = np.einsum("kf,kf->k", c, c)
        out = np.empty(rows.shape[0], dtype=np.int64)
        for s in range(0, rows.shape[0], block):
            z = self.project(rows[s : s + block])
            out[s : s + block] = pick[np.argmin(c2[None, :] - 2.0 * (z @ c.T), axis=1)]
        return out

    def predict(self, rows: np.ndarray) -> np.ndarray:
        """The class id of every (N, F) row of raw features: its nearest centre's, then the sun stage's."""
        classes = self.classes[self.nearest(rows)]
        stage = self.sun_stage
        if stage is None:
            return classes
        near = near_sun(rows, self.config, stage.zone_deg)
        if near is None:
            return classes
        return self._sun_stage(rows, classes, np.flatnonzero(near & (classes != CLEAR)), stage)

    def predict_cloud_type(self, rows: np.ndarray) -> np.ndarray:
        """The cloud type of every (N, F) row, for pixels already decided to be cloud: the nearest
        cloud centre's type, then the sun stage's (ice or water)."""
        cloud_centres = np.flatnonzero(self.classes != CLEAR)
        if cloud_centres.size == 0:
            raise ArtefactError(f"{self.header.get('source', 'the classifier')}: names no cluster a cloud type")
        classes = self.classes[self.nearest(rows, among=cloud_centres)]
        stage = self.sun_stage
        near = near_sun(rows, self.config, stage.zone_deg) if stage is not None else None
        if stage is None or near is None:
            return classes
        return self._sun_stage(rows, classes, np.flatnonzero(near), stage)

    def predict_water_type(self, rows: np.ndarray) -> np.ndarray:
        """The type of the nearest water-cloud centre of every (N, F) row (for cloud known to be water);
        the nearest cloud centre's where the classifier names no water type."""
        water_centres = np.flatnonzero(np.isin(self.classes, WATER_TYPES))
        if water_centres.size == 0:
            return self.predict_cloud_type(rows)
        return self.classes[self.nearest(rows, among=water_centres)]

    def _sun_stage(self, rows: np.ndarray, classes: np.ndarray, idx: np.ndarray, stage: SunStage) -> np.ndarray:
        """``classes`` with the cloud rows ``idx`` (near the sun) decided ice or water by ``stage``."""
        if idx.size == 0:
            return classes
        ice, water = stage.decide((rows[idx] - self.mean) / self.scale)
        classes[idx[ice]] = CIRRUS
        # Water by the stage but cirrus by the nearest centre: the nearest water centre's type.
        water_centres = np.flatnonzero(np.isin(self.classes, WATER_TYPES))
        flip = idx[water & (classes[idx] == CIRRUS)]
        if flip.size and water_centres.size:
            classes[flip] = self.classes[self.nearest(rows[flip], among=water_centres)]
        return classes


def near_sun(rows: np.ndarray, config: FeatureConfig, zone_deg: float) -> np.ndarray | None:
    """(N,) bool: the rows within ``zone_deg`` of the sun (None: the features hold no angle to it)."""
    if "cos_gamma" not in config.names:
        return None
    return np.asarray(rows[:, config.names.index("cos_gamma")] > np.cos(np.radians(zone_deg)))


def standardise(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = rows.mean(axis=0)
    scale = rows.std(axis=0)
    # A constant feature has no spread: a unit scale keeps it finite (and it does not separate clusters).
    scale = np.where(scale > 1e-9, scale, 1.0)
    return mean.astype(np.float64), scale.astype(np.float64)


def fit_kmeans(
    rows: np.ndarray,
    labels: np.ndarray | None,
    config: FeatureConfig,
    *,
    clusters: int = 96,
    seed: int = 0,
    discriminant: bool = True,
    sun_stage: bool = True,
) -> Classifier:
    """k-means over ``rows`` (N, F); name each cluster by the majority of its labelled rows.

    ``labels`` (N,) holds class ids, or 255 for rows without a label; None: no labels at all (every
    cluster stays unnamed, for a person to name). With labels of two or more classes and
    ``discriminant``, the standardised features are first projected onto their linear discriminants
    (scikit-learn's LDA), so that distances weigh the features that separate the classes. More clusters
    than distinct rows are reduced to the number of distinct rows, with a warning. With ``sun_stage``
    and enough labelled cloud pixels of ice and of water near the sun, :class:`SunStage` is fitted too.
    """
    if rows.ndim != 2 or rows.shape[0] == 0:
        raise ValueError("no feature rows to cluster (no valid sky pixels in the training images)")
    mean, scale = standardise(rows)
    z = ((rows - mean) / scale).astype(np.float32)
    transform, offset = _discriminants(z, labels if discriminant else None)
    x = (z @ transform + offset).astype(np.float32)
    notes: list[str] = []
    km, assign, seconds = _cluster(x, clusters, seed, notes)
    k = int(km.n_clusters)
    centres = km.cluster_centers_.astype(np.float32)
    counts = np.bincount(assign, minlength=k)
    classes, purity = _name_clusters(assign, labels, centres, notes)
    header = {
        "clusters": k,
        "clusters_asked": int(clusters),
        "seed": seed,
        "training_rows": int(rows.shape[0]),
        "kmeans": type(km).__name__,
        "kmeans_seconds": seconds,
        "inertia_per_row": float(km.inertia_) / x.shape[0] if hasattr(km, "inertia_") else None,
        "notes": notes,
    }
    header["space"] = "linear discriminants" if transform.shape[1] != z.shape[1] or offset.any() else "standardised"
    stage = None
    if sun_stage and labels is not None:
        stage, why = fit_sun_stage(rows, labels, config, mean, scale, seed=seed)
        header["sun_stage"] = why
    return Classifier(config, mean, scale, transform, offset, centres, classes, purity, counts, header, stage)


def _discriminants(z: np.ndarray, labels: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The projection (F, D) and offset (D,) onto the linear discriminants of the labelled rows of the
    standardised ``z``; the identity without labels, or with fewer than two classes."""
    transform = np.eye(z.shape[1])
    offset = np.zeros(z.shape[1])
    if labels is None:
        return transform, offset
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

    known = labels != MASKED
    classes_present = np.unique(labels[known])
    if classes_present.size < 2:
        return transform, offset
    lda = LinearDiscriminantAnalysis(solver="svd")
    lda.fit(z[known], labels[known])
    dims = min(classes_present.size - 1, z.shape[1])
    transform = np.asarray(lda.scalings_[:, :dims], dtype=np.float64)
    return transform, -np.asarray(lda.xbar_, dtype=np.float64) @ transform


def _cluster(x: np.ndarray, clusters: int, seed: int, notes: list[str]) -> tuple[Any, np.ndarray, float]:
    """k-means over ``x`` (MiniBatchKMeans above 20,000 rows): the fitted model, each row's cluster and
    the seconds taken. More clusters than distinct rows are reduced to those, with a note and a warning."""
    from sklearn.cluster import KMeans, MiniBatchKMeans

    distinct = np.unique(x, axis=0).shape[0] if x.shape[0] <= 200_000 else _distinct_at_least(x, clusters)
    k = int(clusters)
    if distinct < k:
        notes.append(f"{k} clusters asked but only {distinct} distinct feature vectors; using {distinct}")
        warnings.warn(notes[-1], stacklevel=3)
        k = int(distinct)
    t0 = time.perf_counter()
    if x.shape[0] > 20_000:
        km: Any = MiniBatchKMeans(
            n_clusters=k, batch_size=8192, n_init=3, max_iter=60, random_state=seed, reassignment_ratio=0.005
        )
    else:
        km = KMeans(n_clusters=k, n_init=3, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # sklearn's convergence chatter on duplicate points
        assign = km.fit_predict(x)
    return km, assign, time.perf_counter() - t0


def _name_clusters(
    assign: np.ndarray, labels: np.ndarray | None, centres: np.ndarray, notes: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Each cluster's class (the majority of its labelled rows) and purity; UNNAMED without labels.
    Clusters that no labelled row fell into take the class of the nearest named centre."""
    k = centres.shape[0]
    classes = np.full(k, UNNAMED, dtype=np.int64)
    purity = np.full(k, np.nan)
    if labels is None:
        return classes, purity
    known = labels != MASKED
    table = np.zeros((k, max(CLASS_IDS) + 1))
    np.add.at(table, (assign[known], labels[known].astype(np.int64)), 1.0)
    has = table.sum(axis=1) > 0
    classes[has] = np.argmax(table[has], axis=1)
    purity[has] = table[has].max(axis=1) / table[has].sum(axis=1)
    present = sorted({int(v) for v in np.unique(labels[known])})
    if len(present) == 1:
        notes.append(
            f"the training labels hold one class only ({LABEL_NAMES[present[0]]}); every pixel will be called that"
        )
        warnings.warn(notes[-1], stacklevel=3)
    if not has.all() and has.any():
        named = np.flatnonzero(has)
        d = ((centres[~has, None, :] - centres[None, named, :]) ** 2).sum(axis=2)
        classes[~has] = classes[named[np.argmin(d, axis=1)]]
    return classes, purity


def fit_sun_stage(
    rows: np.ndarray,
    labels: np.ndarray,
    config: FeatureConfig,
    mean: np.ndarray,
    scale: np.ndarray,
    *,
    zone_deg: float = SUN_ZONE_DEG,
    seed: int = 0,
) -> tuple[SunStage | None, dict[str, Any]]:
    """Fit the :class:`SunStage` on training ``rows`` (raw features) and their ``labels``, on the
    features standardised by the classifier's ``mean`` and ``scale``; return it and the record that
    the classifier's header keeps. Only the rows it fits on are standardised.

    None (and the reason) without the angle to the sun among the features, or with fewer than
    ``SUN_STAGE_MIN_ROWS`` labelled cloud pixels of ice or of water within ``zone_deg`` of the sun.
    """
    near = near_sun(rows, config, zone_deg)
    if near is None:
        return None, {"fitted": False, "why": "the features hold no angle to the sun (cos_gamma)"}
    cloud = near & np.isin(labels, (*WATER_TYPES, CIRRUS))
    ice = labels[cloud] == CIRRUS
    n_ice, n_water = int(ice.sum()), int((~ice).sum())
    record: dict[str, Any] = {"zone_deg": zone_deg, "rows_ice": n_ice, "rows_water": n_water}
    if min(n_ice, n_water) < SUN_STAGE_MIN_ROWS:
        return None, {**record, "fitted": False, "why": f"fewer than {SUN_STAGE_MIN_ROWS} labelled pixels of each"}
    from sklearn.linear_model import LogisticRegression

    t0 = time.perf_counter()
    z = (rows[cloud] - mean) / scale
    model = LogisticRegression(max_iter=2000, random_state=seed)
    model.fit(z, ice.astype(np.int64))
    stage = SunStage(float(zone_deg), np.asarray(model.coef_[0], dtype=np.float64), float(model.intercept_[0]))
    record.update(
        fitted=True,
        model="logistic regression (scikit-learn), standardised features",
        confidence=stage.confidence,
        training_accuracy=float(np.mean((stage.logit(z) > 0.0) == ice)),
        seconds=time.perf_counter() - t0,
    )
    return stage, record


def _distinct_at_least(x: np.ndarray, k: int) -> int:
    """The distinct rows of a big array, as far as telling whether there are at least ``k``: counted on
    a sample of 200,000 rows when that already holds k or more, else (the sample may miss some) on all."""
    rng = np.random.default_rng(0)
    sample = x[rng.choice(x.shape[0], 200_000, replace=False)]
    found = int(np.unique(sample, axis=0).shape[0])
    return found if found >= k else int(np.unique(x, axis=0).shape[0])


def save_classifier(path: str, clf: Classifier, **extra: Any) -> dict[str, Any]:
    own = {"kind", "schema_version", "skytool_version", "command", "created_utc", "conventions"}
    kept = {k: v for k, v in clf.header.items() if k not in own}
    units = "raw features in their own units; centres in the space (standardised features) @ transform + offset"
    if clf.sun_stage is not None:
        units += "; sun stage: weights on the standardised features, zone in degrees from the sun"
    header = {
        "features": clf.config.describe(),
        "feature_names": clf.config.names,
        "class_names": {str(i): LABEL_NAMES[i] for i in CLASS_IDS},
        **kept,
        **extra,
        "units": units,
        "named": clf.named,
    }
    arrays = {
        "mean": clf.mean,
        "scale": clf.scale,
        "transform": clf.transform,
        "offset": clf.offset,
        "centres": clf.centres,
        "classes": clf.classes,
        "purity": clf.purity,
        "counts": clf.counts,
    }
    if clf.sun_stage is not None:
        arrays["sun_stage_weights"] = clf.sun_stage.weights
        arrays["sun_stage_bias"] = np.asarray(clf.sun_stage.bias, dtype=np.float64)
        arrays["sun_stage_zone_deg"] = np.asarray(clf.sun_stage.zone_deg, dtype=np.float64)
        arrays["sun_stage_confidence"] = np.asarray(clf.sun_stage.confidence, dtype=np.float64)
    return write_npz(path, "classifier", arrays, **header)


def load_classifier(path: str) -> Classifier:
    header, arrays = read_npz(path, "classifier")
    try:
        config = FeatureConfig.from_header(header["features"])
        mean, scale, centres = arrays["mean"], arrays["scale"], arrays["centres"]
        transform, offset = arrays["transform"], arrays["offset"]
        classes, purity, counts = arrays["classes"], arrays["purity"], arrays["counts"]
    except (KeyError, TypeError, ValueError) as exc:
        raise ArtefactError(f"{path}: incomplete classifier ({exc})") from None
    f = len(config.names)
    k = centres.shape[0] if centres.ndim == 2 else -1
    d = transform.shape[1] if transform.ndim == 2 else -1
    if (
        centres.ndim != 2
        or transform.shape != (f, d)
        or offset.shape != (d,)
        or centres.shape[1] != d
        or mean.shape != (f,)
        or scale.shape != (f,)
        or classes.shape != (k,)
        or not np.all(scale > 0)
    ):
        raise ArtefactError(f"{path}: classifier arrays do not match its {f} features")
    for name, values in (("mean", mean), ("scale", scale), ("transform", transform), ("offset", offset),
                         ("centres", centres)):  # fmt: skip
        if not np.all(np.isfinite(values)):
            raise ArtefactError(f"{path}: the classifier's {name} holds NaN or Inf")
    bad = ~np.isin(classes, (*CLASS_IDS, UNNAMED))
    if bad.any():
        raise ArtefactError(f"{path}: cluster classes {sorted(set(classes[bad].tolist()))} are not cloud classes")
    stage = _load_sun_stage(path, arrays, f)
    return Classifier(
        config, mean, scale, transform, offset, centres, classes.astype(np.int64), purity, counts, header, stage
    )


def _load_sun_stage(path: str, arrays: dict[str, np.ndarray], f: int) -> SunStage | None:
    """The optional sun stage of a classifier file (older files have none)."""
    keys = ("sun_stage_weights", "sun_stage_bias", "sun_stage_zone_deg", "sun_stage_confidence")
    present = [k in arrays for k in keys]
    if not any(present):
        return None
    if not all(present):
        raise ArtefactError(f"{path}: incomplete sun stage (needs {', '.join(keys)})")
    weights = np.asarray(arrays["sun_stage_weights"], dtype=np.float64)
    bias, zone = np.asarray(arrays["sun_stage_bias"]), np.asarray(arrays["sun_stage_zone_deg"])
    confidence = np.asarray(arrays["sun_stage_confidence"])
    if (
        weights.shape != (f,)
        or bias.shape != ()
        or zone.shape != ()
        or confidence.shape != ()
        or not np.all(np.isfinite(weights))
        or not np.isfinite(bias)
        or not 0.0 < float(zone) <= 180.0
        or not 0.5 <= float(confidence) < 1.0
    ):
        raise ArtefactError(
            f"{path}: sun stage does not match its {f} features (or its zone is not 0-180 deg, "
            "or its confidence not 0.5-1)"
        )
    return SunStage(float(zone), weights, float(bias), float(confidence))
