"""``skytool make-clouds``: procedural cloud volumes (clouds.npz), seeded and reproducible."""

from __future__ import annotations

import click

from skytool.cli.options import SEED, Finite, check_suffix, emit_json
from skytool.clouds.procedural import make_clouds as build
from skytool.errors import ParameterError


@click.command("make-clouds")
@click.option(
    "--type",
    "kind",
    type=click.Choice(["cumulus", "stratocumulus", "cirrus", "stratus", "overcast"]),
    default="cumulus",
    show_default=True,
    help="Cloud type (overcast is stratus).",
)
@click.option("--coverage", type=Finite(0.0, 1.0), help="Fraction of the area under cloud [0, 1].")
@click.option("--base", type=Finite(0.0, 30000.0), help="Cloud base height above the ground [m], up to 30 km.")
@click.option("--thickness", type=Finite(1.0, 30000.0), help="Layer thickness [m], 1 m to 30 km.")
@click.option("--extinction", type=Finite(0.0, 10.0), help="Peak extinction coefficient [m-1], up to 10.")
@click.option(
    "--extent", type=Finite(100.0, 500000.0), help="Half width of the field around the observer [m], up to 500 km."
)
@click.option("--voxel", type=Finite(1.0, 100000.0), help="Horizontal voxel size [m].")
@click.option("--seed", type=SEED, default=0, show_default=True)
@click.option("-o", "--output", required=True, help="Output clouds.npz.")
@click.option("--allow-large", is_flag=True, help="Lift the limit of 200 million voxels; memory is still checked.")
def make_clouds(
    kind: str,
    coverage: float | None,
    base: float | None,
    thickness: float | None,
    extinction: float | None,
    extent: float | None,
    voxel: float | None,
    seed: int,
    output: str,
    allow_large: bool,
) -> None:
    """Write a procedural cloud field with physically plausible heights and optics.

    \b
    Defaults per type (base, thickness, extinction): cumulus 1200 m, 1200 m, 0.08 m-1;
    stratocumulus 1500 m, 400 m, 0.062 m-1; cirrus 9000 m, 1500 m, 4e-4 m-1;
    stratus 500 m, 500 m, 0.04 m-1.

    \b
    Example:
      skytool make-clouds --type cumulus --coverage 0.4 --seed 7 -o cumulus.npz
    """
    check_suffix(output, ".npz", "output")
    try:
        volume = build(
            kind,
            coverage=coverage,
            base=base,
            thickness=thickness,
            extinction=extinction,
            extent=extent,
            voxel=voxel,
            seed=seed,
            allow_large=allow_large,
        )
    except ParameterError:
        raise
    except ValueError as exc:
        name = str(exc).split(" ")[0]
        known = {"coverage", "thickness", "extent", "voxel", "base", "extinction"}
        raise ParameterError(name if name in known else "type", str(exc)) from None
    volume.save(output)
    e = volume.extinction
    column = e.max(axis=0) > 0
    tau = e.sum(axis=0) * volume.voxel[2]
    summary = {
        "output": output,
        "type": volume.header["generator"]["type"],
        "shape_zyx": list(volume.shape),
        "voxel_m": list(volume.voxel),
        "height_range_m": list(volume.height_range),
        "coverage": float(column.mean()),
        "median_vertical_optical_depth": float(sorted(tau[column].ravel())[column.sum() // 2]) if column.any() else 0.0,
    }
    if not column.any():
        click.echo(f"{output}: coverage 0, the volume is empty", err=True)
    emit_json(summary, None)
