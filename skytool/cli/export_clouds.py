"""``skytool export-clouds``: a clouds.npz for other renderers (Mitsuba 3's .vol grid and a scene)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import click

from skytool.cli.options import check_suffix, emit_json, refuse_overwrite
from skytool.clouds.export import dominant_type, export_mitsuba
from skytool.clouds.types import mean_cosine
from skytool.clouds.volume import load_volumes
from skytool.errors import ParameterError

if TYPE_CHECKING:
    from skytool.clouds.volume import CloudVolume


@click.command("export-clouds")
@click.argument("clouds", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, help="Output Mitsuba 3 grid (.vol): extinction [m-1], ENU, metres.")
@click.option("--scene", help="Also write a minimal Mitsuba 3 scene (.xml) next to it, with the medium in a box.")
def export_clouds(clouds: str, output: str, scene: str | None) -> None:
    """Write the extinction grid of CLOUDS (a clouds.npz) in Mitsuba 3's binary .vol format.

    A clouds.npz of several parts (reconstruct-clouds writes one per cloud layer) gives one grid per
    part, OUTPUT's name with _0, _1... added, and a scene holding them all.

    \b
    Example:
      skytool export-clouds cumulus.npz -o cumulus.vol --scene cumulus.xml
    """
    check_suffix(output, ".vol", "output")
    check_suffix(scene, ".xml", "scene")
    refuse_overwrite({"output": output, "scene": scene}, {"CLOUDS": clouds})
    volumes = load_volumes(clouds)
    try:
        written = export_mitsuba(volumes, output, scene)
    except ValueError as exc:
        raise ParameterError("scene", str(exc)) from None

    def part(volume: CloudVolume) -> dict[str, object]:
        t = dominant_type(volume)
        nz, ny, nx = volume.extinction.shape
        return {
            "resolution_xyz": [nx, ny, nz],
            "bounds_m": [list(map(float, b)) for b in volume.bounds()],
            "phase_hg_g": mean_cosine(t),
            "albedo": float(t.single_scattering_albedo),
        }

    parts = [part(v) for v in volumes]
    report: dict[str, object] = {"written": [str(p) for p in written]}
    report.update(parts[0] if len(parts) == 1 else {"parts": parts})
    report["curved_earth_ignored"] = any(v.curved for v in volumes)
    emit_json(report, None, indent=None)
