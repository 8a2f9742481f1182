"""``skytool export-clouds``: a clouds.npz for other renderers (Mitsuba 3's .vol grid and a scene)."""

from __future__ import annotations

import json

import click


@click.command("export-clouds")
@click.argument("clouds", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, help="Output Mitsuba 3 grid (.vol): extinction [m-1], ENU, metres.")
@click.option("--scene", help="Also write a minimal Mitsuba 3 scene (.xml) next to it, with the medium in a box.")
def export_clouds(clouds: str, output: str, scene: str | None) -> None:
    """Write the extinction grid of CLOUDS (a clouds.npz) in Mitsuba 3's binary .vol format.

    \b
    Example:
      skytool export-clouds cumulus.npz -o cumulus.vol --scene cumulus.xml
    """
    from skytool.clouds.export import dominant_type, export_mitsuba
    from skytool.clouds.types import mean_cosine
    from skytool.clouds.volume import load_volume
    from skytool.errors import ParameterError

    if not output.lower().endswith(".vol"):
        raise ParameterError("output", f"must be a .vol file, got {output}")
    if scene is not None and not scene.lower().endswith(".xml"):
        raise ParameterError("scene", f"must be an .xml file, got {scene}")
    volume = load_volume(clouds)
    try:
        written = export_mitsuba(volume, output, scene)
    except ValueError as exc:
        raise ParameterError("scene", str(exc)) from None
    t = dominant_type(volume)
    nz, ny, nx = volume.extinction.shape
    click.echo(
        json.dumps(
            {
                "written": [str(p) for p in written],
                "resolution_xyz": [nx, ny, nz],
                "bounds_m": [list(map(float, b)) for b in volume.bounds()],
                "phase_hg_g": mean_cosine(t),
                "albedo": float(t["single_scattering_albedo"]),
                "curved_earth_ignored": bool(volume.curved),
            }
        )
    )
