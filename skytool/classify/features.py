"""Patch features of a whole-sky image on the working grid, at several patch sizes.

Every patch statistic is a masked box filter (``scipy.ndimage.uniform_filter``, a running sum), so its
cost does not grow with the patch size: ``mean = box(x m) / box(m)`` and ``var = box(x^2 m) / box(m) -
mean^2`` (clamped at 0, so constant patches give 0 without dividing by a zero variance).

Per pixel:
    ``q``      log of the observed luminance over the fitted clear sky's;
    ``cq``     log of the observed R/B over the fitted clear sky's R/B;
    ``nbr``    normalised blue-red difference (B - R) / (B + R);
    ``sat``    saturation (max - min) / max.
Per patch size s (pixels of the working grid):
    ``q_mean``, ``cq_mean``, ``nbr_mean``, ``sat_mean``: the means of the above;
    ``logl_std``: the spread of log luminance; ``nbr_std``: the spread of the colour;
    ``grad``: the mean gradient magnitude of log luminance (texture energy).
Geometry: ``cos_gamma`` (the angle to the sun) and ``cos_theta``.

The features are invariant to the image's exposure: luminance enters only through ratios to the
fitted clear sky and through log differences.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from skytool.geometry.frames import cos_angle_to
from skytool.photo.channels import channel_max, channel_min
from skytool.photo.image import SkyImage, angle_to_sun
from skytool.photo.work import WorkImage, to_work
from skytool.sky.colour import LUMA
from skytool.sky.skyfit import ClearSkyFit, clear_candidates, fit_clear_sky, model_radiance

PIXEL_FEATURES = ("q", "cq", "nbr", "sat")
PATCH_FEATURES = ("q_mean", "cq_mean", "nbr_mean", "sat_mean", "logl_std", "nbr_std", "grad")
GEOMETRY_FEATURES = ("cos_gamma", "cos_theta")
SCENE_FEATURES = (
    "scene_blue_cq",
    "scene_clear_fraction",
    "scene_cloud_q",
    "scene_cloud_q_spread",
    "scene_cloud_cq",
    "scene_cloud_sat",
    "scene_cloud_logl_std",
    "scene_cloud_grad",
)
#: Selected by measurement (README): the clear fraction and the bluest pixels' colour tie the cloud type
#: to the coverage, and classifiers with them generalise worse to held-out skies.
DEFAULT_SCENE_FEATURES = SCENE_FEATURES[2:]
#: A pixel matches the fitted clear sky (for ``scene_clear_fraction``) within these log ratios.
CLEAR_MATCH_Q, CLEAR_MATCH_CQ = 0.3, 0.15
#: The whole-sky cloud statistics need at least this fraction of the sky not to match the clear sky.
SCENE_MIN_CLOUD = 0.02
DEFAULT_PATCH_SIZES = (3, 9, 27, 81)
DEFAULT_WORK_SIZE = 256
_EPS = 1e-6


@dataclass(frozen=True)
class FeatureConfig:
    """Which features, at which patch sizes, on which working grid."""

    patch_sizes: tuple[int, ...] = DEFAULT_PATCH_SIZES
    work_size: int = DEFAULT_WORK_SIZE
    pixel: tuple[str, ...] = PIXEL_FEATURES
    patch: tuple[str, ...] = PATCH_FEATURES
    geometry: tuple[str, ...] = GEOMETRY_FEATURES
    scene: tuple[str, ...] = DEFAULT_SCENE_FEATURES

    def __post_init__(self) -> None:
        if not self.patch_sizes or any(int(s) < 1 for s in self.patch_sizes):
            raise ValueError(f"patch sizes must be positive integers, got {self.patch_sizes}")
        if self.work_size < 32:
            raise ValueError(f"the working grid must be at least 32 px, got {self.work_size}")
        for group, chosen, known in (
            ("pixel", self.pixel, PIXEL_FEATURES),
            ("patch", self.patch, PATCH_FEATURES),
            ("geometry", self.geometry, GEOMETRY_FEATURES),
            ("scene", self.scene, SCENE_FEATURES),
        ):
            for name in chosen:
                if name not in known:
                    raise ValueError(f"unknown {group} feature {name!r}; known: {', '.join(known)}")

    @property
    def names(self) -> list[str]:
        out = list(self.pixel)
        for s in self.patch_sizes:
            out += [f"{n}_{s}" for n in self.patch]
        return out + list(self.geometry) + list(self.scene)

    def describe(self) -> dict[str, Any]:
        return {
            "patch_sizes": list(self.patch_sizes),
            "work_size": self.work_size,
            "pixel": list(self.pixel),
            "patch": list(self.patch),
            "geometry": list(self.geometry),
            "scene": list(self.scene),
        }

    @classmethod
    def from_header(cls, d: dict[str, Any]) -> FeatureConfig:
        return cls(
            patch_sizes=tuple(int(s) for s in d["patch_sizes"]),
            work_size=int(d["work_size"]),
            pixel=tuple(d["pixel"]),
            patch=tuple(d["patch"]),
            geometry=tuple(d["geometry"]),
            scene=tuple(d.get("scene", ())),
        )


@dataclass
class ImageFeatures:
    """The features of one image on the working grid."""

    work: WorkImage
    values: np.ndarray  # (S, S, F) float32; 0 where not valid
    names: list[str]
    sky_fit: ClearSkyFit
    timings: dict[str, float] = field(default_factory=dict)

    def rows(self) -> np.ndarray:
        """(N, F) feature rows of the valid working pixels, in raster order."""
        return self.values[self.work.valid]


def image_features(image: SkyImage, config: FeatureConfig, work: WorkImage | None = None) -> ImageFeatures:
    """Resample ``image`` to the working grid (unless the caller gives it as ``work``), fit its clear
    sky and compute ``config``'s features."""
    import time

    timings: dict[str, float] = {}
    if work is None:
        t0 = time.perf_counter()
        work = to_work(image, config.work_size)
        timings["resample"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    valid = work.valid
    rgb = work.rgb
    gamma = angle_to_sun(work.theta, work.phi, image.sun) if image.sun is not None else None
    candidates = clear_candidates(rgb, valid, gamma)
    fit = fit_clear_sky(rgb, candidates, work.theta, work.phi, image.sun, valid=valid)
    timings["sky_fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    values = compute_features(rgb, valid, work.theta, work.phi, image, fit, config, candidates)
    timings["features"] = time.perf_counter() - t0
    return ImageFeatures(work, values, config.names, fit, timings)


def compute_features(
    rgb: np.ndarray,
    valid: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    image: SkyImage,
    fit: ClearSkyFit,
    config: FeatureConfig,
    candidates: np.ndarray | None = None,
) -> np.ndarray:
    """The (S, S, F) feature stack (see the module docstring)."""
    m = valid.astype(np.float32)
    lum = rgb @ LUMA
    floor = max(float(np.median(lum[valid])) if valid.any() else 1.0, 1e-30) * 1e-4
    log_raw = np.log(np.maximum(lum, floor))
    logl = log_raw.copy()
    # Centred on the sky's median, so that E[x^2] - E[x]^2 keeps its float32 precision at any exposure.
    logl -= np.float32(np.median(logl[valid])) if valid.any() else np.float32(0.0)
    r, b = rgb[..., 0], rgb[..., 2]
    nbr = (b - r) / np.maximum(b + r, floor)
    hi = channel_max(rgb)
    sat = (hi - channel_min(rgb)) / np.maximum(hi, floor)
    if image.sun is not None:
        ref = model_radiance(fit, image.sun, theta, phi).astype(np.float32)
    else:
        ref = np.broadcast_to(np.float32(fit.scale), rgb.shape).astype(np.float32)
    ref_lum = np.maximum(ref @ LUMA, floor)
    q = log_raw - np.log(ref_lum)
    cq = np.log(np.maximum(r, floor) / np.maximum(b, floor)) - np.log(
        np.maximum(ref[..., 0], floor) / np.maximum(ref[..., 2], floor)
    )
    # Gradients of log luminance: fill the invalid pixels with their neighbourhood mean first so that
    # the mask's edge does not read as texture.
    filled = _fill(logl, m)
    grad = np.hypot(ndimage.sobel(filled, axis=0), ndimage.sobel(filled, axis=1)).astype(np.float32) / 8.0
    pixel = {"q": q, "cq": cq, "nbr": nbr, "sat": sat}
    stack = np.stack(
        [m, q * m, cq * m, nbr * m, sat * m, logl * m, logl * logl * m, nbr * nbr * m, grad * m], axis=2
    ).astype(np.float32)
    out: list[np.ndarray] = [pixel[n] for n in config.pixel]
    for s in config.patch_sizes:
        box = ndimage.uniform_filter(stack, size=(int(s), int(s), 1), mode="constant") if s > 1 else stack
        w = np.maximum(box[..., 0], _EPS)
        mean = {
            "q_mean": box[..., 1] / w,
            "cq_mean": box[..., 2] / w,
            "nbr_mean": box[..., 3] / w,
            "sat_mean": box[..., 4] / w,
        }
        ml = box[..., 5] / w
        mn = mean["nbr_mean"]
        patch = {
            **mean,
            "logl_std": np.sqrt(np.maximum(box[..., 6] / w - ml * ml, 0.0)),
            "nbr_std": np.sqrt(np.maximum(box[..., 7] / w - mn * mn, 0.0)),
            "grad": box[..., 8] / w,
        }
        out += [patch[n] for n in config.patch]
    if config.geometry:
        geometry = {"cos_theta": np.cos(theta)}
        if image.sun is not None:
            geometry["cos_gamma"] = np.clip(cos_angle_to(theta, phi, image.sun.direction), -1.0, 1.0)
        else:
            geometry["cos_gamma"] = np.zeros_like(theta)
        out += [geometry[n] for n in config.geometry]
    if config.scene:
        scene = _scene(valid, q, cq, sat, logl, grad, candidates)
        out += [np.full(valid.shape, scene[n], dtype=np.float32) for n in config.scene]
    values = np.stack([np.asarray(a, dtype=np.float32) for a in out], axis=2)
    values[~valid] = 0.0
    values[~np.isfinite(values)] = 0.0
    return values


def _scene(
    valid: np.ndarray,
    q: np.ndarray,
    cq: np.ndarray,
    sat: np.ndarray,
    logl: np.ndarray,
    grad: np.ndarray,
    candidates: np.ndarray | None,
) -> dict[str, float]:
    """Whole-sky context: does any clear sky show (the colour of the bluest pixels against the fitted
    clear sky), how much of the sky matches the clear sky, and how dark, how varied and how textured the
    rest (the cloud) is against it."""
    if not valid.any():
        return dict.fromkeys(SCENE_FEATURES, 0.0)
    blue = candidates if candidates is not None and candidates.any() else valid
    match = valid & (np.abs(q) < CLEAR_MATCH_Q) & (np.abs(cq) < CLEAR_MATCH_CQ)
    cloud = valid & ~match
    # A few stray pixels (the sun's edge, a speck) are no cloud to describe: then the whole sky is.
    if np.count_nonzero(cloud) < max(16, SCENE_MIN_CLOUD * np.count_nonzero(valid)):
        cloud = valid
    return {
        "scene_blue_cq": float(np.median(cq[blue])),
        "scene_clear_fraction": float(np.count_nonzero(match) / np.count_nonzero(valid)),
        "scene_cloud_q": float(np.median(q[cloud])),
        "scene_cloud_q_spread": float(np.subtract(*np.quantile(q[cloud], [0.9, 0.1]))),
        "scene_cloud_cq": float(np.median(cq[cloud])),
        "scene_cloud_sat": float(np.median(sat[cloud])),
        "scene_cloud_logl_std": float(np.std(logl[cloud])),
        "scene_cloud_grad": float(np.mean(grad[cloud])),
    }


def _fill(values: np.ndarray, m: np.ndarray, size: int = 5) -> np.ndarray:
    num = ndimage.uniform_filter(values * m, size, mode="constant")
    den = ndimage.uniform_filter(m, size, mode="constant")
    local = np.where(den > _EPS, num / np.maximum(den, _EPS), float(values[m > 0].mean()) if m.any() else 0.0)
    return np.where(m > 0, values, local).astype(np.float32)
