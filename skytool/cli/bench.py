"""``skytool bench``: benchmarks that print ratios against baselines measured in the same run.

Each subcommand imports its benchmark when it runs: they load different stacks (torch, numba,
scikit-learn, Mitsuba), and one benchmark should not pay for the others'.
"""

from __future__ import annotations

import click

from skytool.cli.options import Finite
from skytool.errors import ParameterError
from skytool.reconstruct.quality import QUALITIES


@click.group("bench")
def bench() -> None:
    """Benchmarks (what accuracy costs in time)."""


@bench.command("envmap")
@click.option("--repeats", type=click.IntRange(min=1), default=5, show_default=True)
@click.option("--width", type=int, default=2048, show_default=True)
def bench_envmap(repeats: int, width: int) -> None:
    """Clear-sky envmap: evaluation, EXR write, CLI start-up; against naive numpy and Mitsuba 3."""
    from skytool.bench.envmap import run

    run(repeats=repeats, width=width)


@bench.command("archive")
@click.option("--images", type=click.IntRange(min=2), default=200, show_default=True)
@click.option("--keep", help="Make the frames and tables in this folder (default: a temporary one).")
def bench_archive(images: int, keep: str | None) -> None:
    """An archive in one classify command against one process per image, and 1 against 2 workers."""
    from skytool.bench.archive import run

    run(images=images, keep=keep)


@bench.command("units")
@click.option("--turbidity", type=Finite(min=1), default=3.0, show_default=True)
def bench_units(turbidity: float) -> None:
    """The models' absolute scale: Hosek against Preetham, and clear-sky GHI/DNI against pvlib."""
    from skytool.bench.units import run

    run(turbidity=turbidity)


@bench.command("sky")
@click.option(
    "--budget",
    type=Finite(min=1),
    default=60.0,
    show_default=True,
    help="Training time per architecture [s].",
)
@click.option("--plot", default="bench_neural.png", show_default=True, help="Where to write the PNG plot.")
def bench_sky(budget: float, plot: str) -> None:
    """Neural sky: architectures from 1x8 to 2x256, error against render time, beside analytic Hosek."""
    from skytool.bench.neural import run

    run(budget_s=budget, plot=plot)


@bench.command("clouds")
@click.option("--width", type=int, default=512, show_default=True, help="Lat-long width of the benchmark scene.")
@click.option("--plot", default="bench_clouds.png", show_default=True, help="Where to write the PNG plot.")
@click.option("--no-mitsuba", is_flag=True, help="Skip the comparison with Mitsuba 3.")
@click.option("--no-demo", is_flag=True, help="Skip the demo scene (two 512x256 renders and a 1024-spp reference).")
def bench_clouds(width: int, plot: str, no_mitsuba: bool, no_demo: bool) -> None:
    """Cloud path tracer: start-up; the demo scene's noise, mean and time; error against time for fixed
    spp, --target-error and --denoise over seeds; spp and max bounces; against Mitsuba 3."""
    from skytool.bench.clouds import run

    run(width=width, plot=plot, mitsuba=not no_mitsuba, demo=not no_demo)


@bench.command("classify")
@click.option("--data", "data_dir", help="Directory of a synthetic set (train_*.exr, test_*.exr).")
@click.option("--test-data", help="Directory of the test split, if elsewhere.")
@click.option("--fit-images", type=click.IntRange(min=1), default=50, show_default=True)
@click.option("--plot", default="bench_classify.png", show_default=True, help="Where to write the PNG plot.")
@click.option("--captures", help="Folder of real captures (../shared/datasets/hdr_skies) to measure on.")
@click.option("--labels", "labels_dir", help="Folder of their <stem>_labels.png (tests/data/labels/hdr_skies).")
@click.option(
    "--cameras", type=click.IntRange(min=0), default=3, show_default=True, help="Simulated cameras per capture."
)
@click.option("-c", "--classifier", "classifier_path", help="Classifier for the real captures (default: the fit).")
def bench_classify(
    data_dir: str | None,
    test_data: str | None,
    fit_images: int,
    plot: str,
    captures: str | None,
    labels_dir: str | None,
    cameras: int,
    classifier_path: str | None,
) -> None:
    """Classification: fit time on 50 images, 1024x1024 classify time, accuracy against time; and cloud
    or sky on real captures by every method, the blue-red baseline among them."""
    if data_dir is None and captures is None:
        raise click.UsageError("give --data (a synthetic set), --captures with --labels, or both")
    if (captures is None) != (labels_dir is None):
        raise click.UsageError("--captures and --labels go together")
    if captures is not None and data_dir is None and classifier_path is None:
        raise click.UsageError("--captures without --data needs -c/--classifier")
    from skytool.bench.classify import run

    run(
        data_dir, test_data, fit_images=fit_images, plot=plot, captures=captures, labels=labels_dir,
        cameras=cameras, classifier=classifier_path,
    )  # fmt: skip


@bench.command("reconstruct")
@click.option("--scenes", default="cumulus", show_default=True, help="Synthetic scenes: cumulus,stratocumulus,cirrus.")
@click.option("--presets", default="draft,default,high", show_default=True, help="--quality presets to compare.")
@click.option("--captures", help="Folder of the real captures (../shared/datasets/hdr_skies) to reconstruct too.")
@click.option("--workdir", default="out/bench_reconstruct", show_default=True, help="Where the inputs are cached.")
@click.option("--plot", default="bench_reconstruct.png", show_default=True, help="Where to write the PNG plot.")
@click.option(
    "--seeds",
    default="0",
    show_default=True,
    help="Path-tracer seeds of the reconstruction, comma-separated: each row is their mean, with each error's range.",
)
def bench_reconstruct(scenes: str, presets: str, captures: str | None, workdir: str, plot: str, seeds: str) -> None:
    """Cloud reconstruction: re-rendering error and irradiance against time per --quality preset."""
    from skytool.bench.reconstruct import SCENES, run

    names = tuple(s for s in scenes.split(",") if s)
    for s in names:
        if s not in SCENES:
            raise ParameterError("scenes", f"unknown scene {s!r}; known: {', '.join(SCENES)}")
    qs = tuple(q for q in presets.split(",") if q)
    for q in qs:
        if q not in QUALITIES:
            raise ParameterError("presets", f"unknown preset {q!r}; known: {', '.join(QUALITIES)}")
    try:
        seed_list = tuple(int(x) for x in seeds.split(",") if x.strip())
    except ValueError:
        raise ParameterError("seeds", f"expected comma-separated integers, got {seeds!r}") from None
    if not seed_list or len(set(seed_list)) != len(seed_list):
        raise ParameterError("seeds", f"expected one or more different integers, got {seeds!r}")
    run(scenes=names, presets=qs, captures=captures, plot=plot, workdir=workdir, seeds=seed_list)
