"""``fit-sky`` as a library function: samples, optional cross-validation, the final fit, its metrics."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from skytool.errors import ParameterError, SkytoolError
from skytool.io.atomic import deferred_interrupts
from skytool.neural.data import SkySamples, analytic_samples, capture_samples, parse_range
from skytool.neural.evaluate import evaluate_states, summarise
from skytool.neural.fit import FitConfig, fit_model
from skytool.neural.model import NeuralSkyModel

Echo = Callable[[str], None]


def _quiet(_: str) -> None:
    return None


def cross_validate(
    samples: SkySamples, encoding: str, config: FitConfig, folds: int, echo: Echo = _quiet, eval_width: int = 128
) -> dict[str, Any]:
    """K-fold cross-validation over whole sky states (sun states or captures), never random pixels."""
    ids = np.unique(samples.state)
    if folds < 2 or folds > ids.size:
        raise ParameterError("cv", f"must be in [2, {ids.size}] (the number of distinct sky states), got {folds}")
    rng = np.random.default_rng(config.seed + 104729)
    order = rng.permutation(ids)
    groups = np.array_split(order, folds)
    rows = []
    for k, held in enumerate(groups):
        t0 = time.perf_counter()
        train = samples.subset(np.setdiff1d(ids, held))
        model, log = fit_model(train, encoding, config)
        states = [samples.states[i] for i in held]
        summary: dict[str, Any] = dict(summarise(evaluate_states(model.forward, states, samples.source, eval_width)))
        summary.update(fold=k, held_out=[int(i) for i in held], seconds=time.perf_counter() - t0)
        rows.append(summary)
        echo(
            f"fold {k + 1}/{folds}: {len(held)} held-out states, rel. RMSE mean {summary['rel_rmse_mean']:.2%} "
            f"(worst state {summary['rel_rmse_max']:.2%}), irradiance error {summary['irradiance_error_mean']:.2%}"
        )
        if log["interrupted"]:
            echo("cross-validation interrupted: reporting the folds so far; Ctrl-C again stops the final fit")
            break
    fold_rel = np.array([r["rel_rmse_mean"] for r in rows])
    fold_irr = np.array([r["irradiance_error_mean"] for r in rows])
    return {
        "folds": rows,
        "rel_rmse_median_over_folds": float(np.median(fold_rel)),
        "rel_rmse_worst_fold": float(fold_rel.max()),
        "irradiance_error_median_over_folds": float(np.median(fold_irr)),
        "irradiance_error_worst_fold": float(fold_irr.max()),
    }


#: A fitted model whose mean relative RMSE is above this (100 %) is no model of the sky: the fit fails.
ABSURD_REL_RMSE = 1.0


def check_fit(scores: dict[str, Any], log: dict[str, Any]) -> None:
    """Refuse a fit whose error is not finite or absurd (the training diverged, or learnt nothing)."""
    rel = scores.get("rel_rmse_mean")
    irr = scores.get("irradiance_error_mean")
    finite = all(isinstance(v, int | float) and math.isfinite(v) for v in (rel, irr))
    if not finite or float(rel) > ABSURD_REL_RMSE:  # type: ignore[arg-type]
        shown = f"{100 * float(rel):.0f} %" if finite else "not finite"  # type: ignore[arg-type]
        raise SkytoolError(
            f"fit-sky: the fitted model's relative error is {shown} ({log.get('stop_reason', '')}); "
            "nothing written (try a lower --lr, or more --epochs)"
        )


def fit_sky(
    samples: SkySamples,
    encoding: str,
    config: FitConfig,
    *,
    cv: int = 0,
    echo: Echo = _quiet,
    test_states: int = 30,
    keep: Callable[[NeuralSkyModel, dict[str, Any]], None] | None = None,
) -> tuple[NeuralSkyModel, dict[str, Any]]:
    """Fit the final model (after ``cv``-fold cross-validation when asked) and score it.

    Analytic sources are scored on fresh sun states drawn with another seed; captures on themselves
    (the fit error; the held-out error is what cross-validation reports). ``keep(model, report)``
    writes the result while Ctrl-C is held, so that an interrupted fit still leaves its best model.
    """
    report: dict[str, Any] = {}
    if cv:
        report["cv"] = cross_validate(samples, encoding, config, cv, echo)
    t0 = time.perf_counter()
    model, log = fit_model(samples, encoding, config)
    log["total_seconds"] = time.perf_counter() - t0
    # From here the model exists: a Ctrl-C waits until it is scored and (by ``keep``) written.
    with deferred_interrupts():
        report = _score(model, log, samples, config, report, echo, test_states)
        if keep is not None:
            keep(model, report)
    return model, report


def _score(
    model: NeuralSkyModel,
    log: dict[str, Any],
    samples: SkySamples,
    config: FitConfig,
    report: dict[str, Any],
    echo: Echo,
    test_states: int,
) -> dict[str, Any]:
    """The fitted model's error on fresh sun states (analytic) or on the captures, into its header."""
    echo(f"fit: {log['stop_reason']}; {log['epochs_run']} epochs in {log['train_seconds']:.1f} s")
    if samples.source.get("type") == "analytic":
        src = samples.source
        rng_ranges = samples.input_ranges
        t_lo, t_hi = rng_ranges["turbidity"]
        a_lo, a_hi = rng_ranges["albedo"]
        e_lo, e_hi = rng_ranges["sun_elevation_deg"]
        test = analytic_samples(
            src["model"], (t_lo, t_hi), (a_lo, a_hi), (e_lo, e_hi), max(2, test_states), 4, src["seed"] + 1
        )
        scores: dict[str, Any] = dict(summarise(evaluate_states(model.forward, test.states, src)))
        scores["scored_on"] = f"{scores['n_states']} fresh sun states (seed {src['seed'] + 1})"
    else:
        rows = evaluate_states(model.forward, samples.states, samples.source)
        scores = dict(summarise(rows))
        scores["scored_on"] = "the captures themselves (fit error), outside the cone left out around each sun"
        scores["left_out"] = left_out(samples.states)
        for row, state_score in zip(scores["left_out"], rows, strict=True):
            row.update(state_score)
            echo(
                f"{row['files']}: sun at {row['sun_elevation_deg']:.1f}/{row['sun_azimuth_deg']:.1f} deg "
                f"({row['sun_source']}); left out {row['sun_excluded_pixels']} pixels within "
                f"{row['sun_excluded_deg']:.1f} deg of it; exposure {row['exposure']}; rel. RMSE {row['rel_rmse']:.2%}"
            )
    report["metrics"] = scores
    report["training"] = log
    check_fit(scores, log)
    model.header.update(
        source=samples.source,
        units=samples.units,
        input_ranges=samples.input_ranges,
        training=log,
        metrics=scores,
        sample_counts={"samples": int(samples.view.shape[0]), "states": len(samples.states)},
        fit_config={k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(config).items() if k != "progress"},
        masked_pixels=samples.masked,
        states=samples.states if samples.source.get("type") == "captures" else None,
    )
    if "cv" in report:
        model.header["cv"] = {k: v for k, v in report["cv"].items() if k != "folds"}
        model.header["cv_folds"] = report["cv"]["folds"]
    return report


def left_out(states: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per capture state: where its sun is, how it was known, and what was left out around it."""
    rows = []
    for st in states:
        gains = st.get("exposures") or []
        rows.append({
            "files": ", ".join(Path(f).name for f in st["files"]),
            "sun_elevation_deg": st["sun_elevation_deg"],
            "sun_azimuth_deg": st["sun_azimuth_deg"],
            "sun_source": st.get("sun_source", "given"),
            "sun_excluded_deg": st.get("sun_excluded_deg", 0.0),
            "sun_excluded_pixels": st.get("sun_excluded_pixels", 0),
            "exposure": ", ".join(f"{g:.4g}" for g in gains) or "as captured",
        })  # fmt: skip
    return rows


def training_samples(
    source: str,
    files: list[str],
    turbidity: str,
    albedo: str,
    sun_elevation: str,
    manifest: str | None,
    lat: float | None,
    lon: float | None,
    states: int,
    views: int,
    seed: int,
    exposure: str = "auto",
) -> tuple[Any, str]:
    """The training samples of ``fit-sky`` and their encoding: captured envmaps (``files``, their suns
    from metadata or ``manifest``), or an analytic model over the ranges ``LO:HI`` of its sky state."""
    if source == "envmaps":
        samples = capture_samples(files, manifest, lat, lon, n_views=max(views, 4096), seed=seed, exposure=exposure)
        return samples, "capture"
    t_low = 1.0 if source == "hosek" else 2.0
    ranges = (
        parse_range(turbidity, "turbidity", t_low, 10.0),
        parse_range(albedo, "albedo", 0.0, 1.0),
        parse_range(sun_elevation, "sun_elevation", 0.0, 90.0),
    )
    return analytic_samples(source, *ranges, states, views, seed), "analytic"
