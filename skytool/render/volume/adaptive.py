"""Clouds rendered to a target error: passes of two independent halves, samples where the variance is.

Every traced pixel is rendered in two independent streams, A and B, with the same samples each. The
mean image is (A + B) / 2, and (A - B)^2 / 4 is an unbiased estimate of its variance per pixel; summed
over the image (solid-angle weighted, as :func:`skytool.metrics.relative_rmse` weighs), it gives the
estimated relative RMSE of the image against the noise-free one. After a first pass over every
traced pixel (16 samples per stream: fewer let rare bright paths go unseen and the estimate fall low),
tiles of 16 x 16 pixels get more samples in proportion to sqrt(variance x samples), the
allocation that minimises the total variance for the samples spent, until the estimate is at most
the target, a tile would pass ``max_spp``, or ``max_time`` is up. The result says which.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from skytool.geometry.projection import Projection
from skytool.metrics import upper_weights

TILE = 16
#: Samples per pixel and stream of the first pass, and the most a pass multiplies a tile's samples by.
FIRST_SPP, MAX_GROWTH = 16, 4.0


@dataclass
class Adaptive:
    pixels: np.ndarray  # (H*W, 3) the mean image (untraced pixels: the clear sky)
    spp: np.ndarray  # (H*W,) samples per pixel (both streams), 0 where nothing is traced
    estimated_error: float
    target_met: bool
    stop_reason: str
    passes: int
    first: Any  # the CloudRender of the first A pass (labels, transmittance, distance, effects)
    seconds: float

    def describe(self, target: float, max_spp: int) -> dict[str, Any]:
        traced = self.spp[self.spp > 0]
        return {
            "cloud_target_error": target,
            "cloud_estimated_error": self.estimated_error,
            "cloud_target_met": self.target_met,
            "cloud_stop_reason": self.stop_reason,
            "cloud_passes": self.passes,
            "cloud_max_spp": max_spp,
            "cloud_spp_mean": float(traced.mean()) if traced.size else 0.0,
            "cloud_spp_min": int(traced.min()) if traced.size else 0,
            "cloud_spp_max": int(traced.max()) if traced.size else 0,
        }


def estimated_error(mean: np.ndarray, variance: np.ndarray, weights: np.ndarray) -> float:
    """Relative RMSE of ``mean`` (N, 3) with per-pixel ``variance`` (N, 3), solid-angle ``weights`` (N,)."""
    w = weights[:, None] * np.ones(3)
    total = float(w.sum())
    level = float(np.sum(w * mean)) / total if total > 0 else 0.0
    return math.sqrt(max(float(np.sum(w * variance)) / total, 0.0)) / level if level > 0 else float("inf")


def render_to_target(
    trace: Any, clear: np.ndarray, projection: Projection, settings: Any, target: float, max_spp: int,
    max_time: float | None = None,
) -> Adaptive:  # fmt: skip
    """``trace(only, settings)`` renders the pixels of ``only`` (H, W bool; None: every traced pixel)
    at ``settings`` (spp per call, seed) and returns a CloudRender; see the module doc."""
    t0 = time.perf_counter()
    h, w = projection.height, projection.width
    n = h * w
    weights = np.broadcast_to(upper_weights(projection)[0], (h, w)).reshape(-1)
    first_spp = max(1, min(FIRST_SPP, max_spp // 2))
    sums = [np.zeros((n, 3)), np.zeros((n, 3))]
    spp = np.zeros(n, dtype=np.int64)  # per stream
    passes = 0
    first = None

    def run(only: np.ndarray | None, k: int) -> np.ndarray:
        nonlocal passes, first
        traced = np.zeros(n, dtype=bool)
        for stream in (0, 1):
            out = trace(only, replace(settings, spp=k, seed=settings.seed + 7919 * (2 * passes + stream)))
            px = out.pixels.reshape(-1, 3).astype(np.float64)
            done = out.traced_mask.reshape(-1)
            sums[stream][done] += k * px[done]
            traced |= done
            if first is None:
                first = out
        spp[traced] += k
        passes += 1
        return traced

    active = run(None, first_spp)
    base = clear.reshape(-1, 3).astype(np.float64)
    tiles = _tile_index(h, w)
    n_tiles = int(tiles.max()) + 1
    stop = "target met"
    while True:
        with np.errstate(invalid="ignore", divide="ignore"):
            a = np.where(spp[:, None] > 0, sums[0] / np.maximum(spp, 1)[:, None], base)
            b = np.where(spp[:, None] > 0, sums[1] / np.maximum(spp, 1)[:, None], base)
        mean = 0.5 * (a + b)
        var = np.where(active[:, None], 0.25 * (a - b) ** 2, 0.0)
        err = estimated_error(mean, var, weights)
        if err <= target:
            break
        if max_time is not None and time.perf_counter() - t0 > max_time:
            stop = f"time limit {max_time:g} s"
            break
        # Per tile: the variance it adds to the image, and its samples (both streams).
        v_tile = np.bincount(tiles, weights=(weights[:, None] * var).sum(axis=1), minlength=n_tiles)
        n_tile = np.bincount(tiles, weights=active * spp, minlength=n_tiles) / np.maximum(
            np.bincount(tiles, weights=active.astype(float), minlength=n_tiles), 1
        )
        # The weighted sum of variance that the target allows (relative_rmse's weights, all channels).
        w3 = 3.0 * float(weights.sum())
        goal = (target * float(np.sum(weights[:, None] * mean)) / w3) ** 2 * w3
        score = np.sqrt(np.maximum(v_tile * n_tile, 0.0))
        lam = score.sum() / max(goal, 1e-300)
        want = np.minimum(np.minimum(np.ceil(lam * score), n_tile * MAX_GROWTH), max_spp / 2)
        extra = np.where(n_tile > 0, want - n_tile, 0.0)
        if not np.any(extra >= 1.0):
            stop = f"max spp {max_spp}"
            break
        limited = False
        if max_time is not None:
            # A pass must end within the time left: its samples at the cost per sample so far.
            elapsed = time.perf_counter() - t0
            per_sample = elapsed / max(float(np.sum(spp)) * 2.0, 1.0)
            pixels_per_tile = np.bincount(tiles, weights=active.astype(float), minlength=n_tiles)
            cost = per_sample * 2.0 * float(np.sum(np.maximum(extra, 0.0) * pixels_per_tile))
            room = max_time - elapsed
            if cost > room:
                limited = True
                extra = np.floor(extra * max(room, 0.0) / cost)
                if not np.any(extra >= 1.0):
                    stop = f"time limit {max_time:g} s"
                    break
        # Tiles grouped by their extra samples rounded up to a power of two: one call per group.
        rounding = np.floor if limited else np.ceil  # within the time left, never over it
        levels = np.where(extra >= 1.0, 2.0 ** rounding(np.log2(np.maximum(extra, 1.0))), 0.0)
        levels = np.minimum(levels, np.maximum(max_spp / 2 - n_tile, 0.0))
        for level in sorted({int(v) for v in levels if v >= 1}):
            pick = np.isin(tiles, np.nonzero(levels.astype(int) == level)[0]) & active
            if pick.any():
                run(pick.reshape(h, w), level)
    return Adaptive(
        pixels=mean.astype(np.float32),
        spp=2 * spp,
        estimated_error=float(err),
        target_met=err <= target,
        stop_reason=stop,
        passes=passes,
        first=first,
        seconds=time.perf_counter() - t0,
    )


def _tile_index(h: int, w: int) -> np.ndarray:
    rows = np.arange(h)[:, None] // TILE
    cols = np.arange(w)[None, :] // TILE
    return (rows * (-(-w // TILE)) + cols).reshape(-1)
