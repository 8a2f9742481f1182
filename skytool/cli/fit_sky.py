"""``skytool fit-sky``: fit the neural sky model to an analytic model or to captured envmaps."""

from __future__ import annotations

from typing import Any

import click

from skytool.cli.options import (
    FINITE,
    SEED,
    Finite,
    check_suffix,
    comma_list,
    emit_json,
    json_option,
    progress_option,
    refuse_overwrite,
)
from skytool.errors import ParameterError
from skytool.io.jsonout import write_json
from skytool.io.limits import MAX_TRAINING_ROWS, check_limit
from skytool.neural.fit import FitConfig
from skytool.neural.pipeline import fit_sky as run_fit
from skytool.neural.pipeline import training_samples

QUICK_STATES, QUICK_VIEWS, QUICK_EPOCHS, QUICK_SECONDS, QUICK_HIDDEN = 200, 512, 1000, 30.0, "32,32"


def _hidden(text: str) -> tuple[int, ...]:
    widths = comma_list(text, "hidden", int, "64,64")
    if not widths or min(widths) < 1:
        raise ParameterError("hidden", f"expected one or more positive widths, got {text!r}")
    return widths


@click.command("fit-sky")
@click.option(
    "--source",
    type=click.Choice(["hosek", "preetham", "envmaps"]),
    default="hosek",
    show_default=True,
    help="An analytic model, or lat-long captures (FILES).",
)
@click.argument("files", nargs=-1, type=click.Path(dir_okay=False))
@click.option("--turbidity", default="1:10", show_default=True, help="Value or range LO:HI (analytic sources).")
@click.option("--albedo", default="0:1", show_default=True, help="Value or range LO:HI (analytic sources).")
@click.option("--sun-elevation", default="0:90", show_default=True, help="Value or range LO:HI [deg] (analytic).")
@click.option("--manifest", type=click.Path(dir_okay=False), help="CSV/JSON: file and sun angles or time (captures).")
@click.option("--lat", type=FINITE, help="Latitude for manifest times without one.")
@click.option("--lon", type=FINITE, help="Longitude for manifest times without one.")
@click.option("--states", type=click.IntRange(min=2), default=1000, show_default=True, help="Sun states (analytic).")
@click.option(
    "--views",
    type=click.IntRange(min=16),
    default=1024,
    show_default=True,
    help="View directions per sun state, or pixels per capture.",
)
@click.option(
    "--architecture",
    type=click.Choice(["hyper", "mlp"]),
    default="hyper",
    show_default=True,
    help="hyper: a state network gives the weights of a small per-pixel network; mlp: one MLP on all inputs.",
)
@click.option(
    "--hidden",
    default="64,64",
    show_default=True,
    help="Hidden layer widths (of the state network for hyper), e.g. 256 with --architecture mlp (the thesis).",
)
@click.option(
    "--pixel-hidden",
    type=click.IntRange(min=1),
    default=16,
    show_default=True,
    help="Hidden units of the per-pixel network (hyper): the per-pixel cost.",
)
@click.option("--activation", type=click.Choice(["silu", "tanh", "relu"]), default="silu", show_default=True)
@click.option(
    "--epochs",
    type=click.IntRange(min=1),
    default=150,
    show_default=True,
    help="Training epochs (a fit limited by epochs, not time, gives the same model on a busy machine).",
)
@click.option("--batch", type=click.IntRange(min=16), default=8192, show_default=True)
@click.option("--lr", type=Finite(min=0, min_open=True), default=3e-3, show_default=True)
@click.option(
    "--patience",
    type=click.IntRange(min=1),
    default=40,
    show_default=True,
    help="Early stopping: epochs without a better validation loss.",
)
@click.option(
    "--bright-weight",
    type=Finite(min=0),
    default=1.0,
    show_default=True,
    help="Extra loss weight on the bright sky near the sun.",
)
@click.option(
    "--max-time",
    type=Finite(min=1),
    default=None,
    help="Stop training after this many seconds [s] (default: no limit). A fit stopped so says so.",
)
@click.option(
    "--exposure",
    type=click.Choice(["auto", "solve", "fixed"]),
    default="auto",
    show_default=True,
    help="Captures' exposure: solve it per capture (a clear-sky fit), keep it (fixed), or auto: solve "
    "unless the file is in skytool's physical units.",
)
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("--quick", is_flag=True, help="A fast preset for tests and demos (under a minute).")
@click.option("--cv", type=click.IntRange(min=0), default=0, help="K-fold cross-validation over sky states first.")
@json_option("the metrics (and the CV folds)")
@click.option("-o", "--output", required=True, help="Output model.npz.")
@click.option("--allow-large", is_flag=True, help="Lift the limit of 50 million training rows (--states x --views).")
@progress_option
def fit_sky(
    source: str,
    files: tuple[str, ...],
    turbidity: str,
    albedo: str,
    sun_elevation: str,
    manifest: str | None,
    lat: float | None,
    lon: float | None,
    states: int,
    views: int,
    architecture: str,
    hidden: str,
    pixel_hidden: int,
    activation: str,
    epochs: int,
    batch: int,
    lr: float,
    patience: int,
    bright_weight: float,
    max_time: float | None,
    exposure: str,
    seed: int,
    quick: bool,
    cv: int,
    json_path: str | None,
    output: str,
    allow_large: bool,
    progress: bool,
) -> None:
    """Fit the neural sky model (a small network) and write a self-describing model.npz.

    \b
    Examples:
      skytool fit-sky --source hosek --turbidity 1:10 --albedo 0:1 --sun-elevation 0:90 -o model.npz
      skytool fit-sky --architecture mlp --hidden 256 --activation tanh -o thesis.npz
      skytool fit-sky --source envmaps day/*.exr --cv 9 -o day_model.npz
    """
    check_suffix(output, ".npz", "output")
    check_suffix(json_path, ".json", "json")
    refuse_overwrite({"output": output, "json": json_path}, {"FILES": list(files), "manifest": manifest})
    if quick:
        states, views, epochs = QUICK_STATES, QUICK_VIEWS, QUICK_EPOCHS
        max_time, hidden = QUICK_SECONDS, QUICK_HIDDEN
    config = FitConfig(
        hidden=_hidden(hidden),
        architecture=architecture,
        pixel_hidden=pixel_hidden,
        activation=activation,
        epochs=epochs,
        batch=batch,
        lr=lr,
        patience=patience,
        seed=seed,
        bright_weight=bright_weight,
        max_time_s=max_time,
        progress=progress,
    )
    if source != "envmaps":
        check_limit("states", states * views, MAX_TRAINING_ROWS, "--states x --views, training rows:", allow_large)
    if (source == "envmaps") != bool(files):
        raise click.UsageError(
            "--source envmaps needs the capture FILES" if not files else f"FILES are for --source envmaps, not {source}"
        )
    samples, encoding = training_samples(
        source, list(files), turbidity, albedo, sun_elevation, manifest, lat, lon, states, views, seed, exposure
    )

    def keep(model: Any, result: dict[str, Any]) -> None:
        model.save(output)
        if json_path:
            write_json(json_path, result)

    model, result = run_fit(samples, encoding, config, cv=cv, echo=lambda m: click.echo(m, err=True), keep=keep)
    training = result["training"]
    summary = {"output": output, "parameters": model.n_parameters, **result["metrics"],
               "stop_reason": training["stop_reason"], "stopped_early": training["stopped_early"]}  # fmt: skip
    if "cv" in result:
        summary["cv"] = {k: v for k, v in result["cv"].items() if k != "folds"}
    emit_json(summary, None)
    if training["stopped_early"] and not training.get("interrupted"):
        click.echo(
            f"stopped early by --max-time after {training['epochs_run']} of {config.epochs} epochs: the model "
            "(best epoch kept) may not have converged",
            err=True,
        )
    if training.get("interrupted"):
        click.echo(f"interrupted: kept the best model (epoch {training['best_epoch']}) in {output}", err=True)
        raise click.exceptions.Exit(130)
