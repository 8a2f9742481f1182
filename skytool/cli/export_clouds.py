"""``skytool export-clouds``: a clouds.npz for other renderers (Mitsuba 3's .vol grid and a scene)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import click

from skytool.cli.options import FINITE, check_suffix, emit_json, optional_sun, refuse_overwrite, sun_options
from skytool.clouds.export import VOL_HEADER_BYTES, Lighting, cropped, dominant_type, export_mitsuba
from skytool.clouds.types import mean_cosine
from skytool.clouds.volume import load_volumes
from skytool.errors import ParameterError
from skytool.geometry.sun import SunPosition, sun_from_angles

if TYPE_CHECKING:
    from skytool.clouds.volume import CloudVolume


@click.command("export-clouds")
@click.argument("clouds", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, help="Output Mitsuba 3 grid (.vol): extinction [m-1], ENU, metres.")
@click.option(
    "--scene",
    help="Also write a Mitsuba 3 scene (.xml) next to it: the medium in a box and, with a sun, the sun and sky, "
    "the ground and a camera.",
)
@sun_options
@click.option("--turbidity", type=FINITE, help="The scene's sky (default: the reconstruction's fitted sky, else 3).")
@click.option("--albedo", type=FINITE, default=0.3, show_default=True, help="The ground's albedo (and the sky's).")
@click.option("--width", type=click.IntRange(min=1), default=512, show_default=True, help="The camera's film [px].")
@click.option("--no-crop", is_flag=True, help="Write the whole grid (default: cut to the voxels that hold cloud).")
def export_clouds(
    clouds: str,
    output: str,
    scene: str | None,
    sun_elevation: float | None,
    sun_azimuth: float | None,
    time_: str | None,
    lat: float | None,
    lon: float | None,
    turbidity: float | None,
    albedo: float,
    width: int,
    no_crop: bool,
) -> None:
    """Write the extinction grid of CLOUDS (a clouds.npz) in Mitsuba 3's binary .vol format.

    A clouds.npz of several parts (reconstruct-clouds writes one per cloud layer) gives one grid per
    part, OUTPUT's name with _0, _1... added, and a scene holding them all. The grids are cut to the
    voxels that hold cloud (the same medium; --no-crop keeps the whole box). With a sun (the options,
    or the capture's sun that reconstruct-clouds recorded), the scene is one to render as it is:
    Mitsuba's sunsky in skytool's units, a Lambertian ground and a camera looking up.

    \b
    Example:
      skytool export-clouds cumulus.npz -o cumulus.vol --scene cumulus.xml --sun-elevation 30
    """
    check_suffix(output, ".vol", "output")
    check_suffix(scene, ".xml", "scene")
    refuse_overwrite({"output": output, "scene": scene}, {"CLOUDS": clouds})
    if not 0.0 <= albedo <= 1.0:
        raise ParameterError("albedo", f"must be in [0, 1], got {albedo:g}")
    if turbidity is not None and not 1.0 <= turbidity <= 10.0:
        raise ParameterError("turbidity", f"must be in [1, 10] (Mitsuba's sunsky), got {turbidity:g}")
    volumes = load_volumes(clouds)
    sun = optional_sun(sun_elevation, sun_azimuth, time_, lat, lon)
    recorded = volumes[0].header.get("reconstruction", {}) if volumes else {}
    sun_source = "options" if sun is not None else None
    if sun is None and "sun_elevation_deg" in recorded.get("sun", {}):
        sun = sun_from_angles(float(recorded["sun"]["sun_elevation_deg"]), float(recorded["sun"]["sun_azimuth_deg"]))
        sun_source = "reconstruction"
    if turbidity is None:
        turbidity = float(recorded.get("sky_fit", {}).get("turbidity", 3.0))
    lighting = _lighting(sun, turbidity, albedo, width) if scene is not None else None
    written_parts = volumes if no_crop else [cropped(v) for v in volumes]
    try:
        written = export_mitsuba(written_parts, output, scene, lighting, crop=False)
    except ValueError as exc:
        raise ParameterError("scene", str(exc)) from None

    def part(volume: CloudVolume, whole: CloudVolume) -> dict[str, object]:
        t = dominant_type(volume)
        nz, ny, nx = volume.extinction.shape
        return {
            "resolution_xyz": [nx, ny, nz],
            "bounds_m": [list(map(float, b)) for b in volume.bounds()],
            "phase_hg_g": mean_cosine(t),
            "albedo": float(t.single_scattering_albedo),
            "bytes": VOL_HEADER_BYTES + 4 * volume.extinction.size,
            "bytes_uncropped": VOL_HEADER_BYTES + 4 * whole.extinction.size,
        }

    parts = [part(v, w) for v, w in zip(written_parts, volumes, strict=True)]
    report: dict[str, Any] = {"written": [str(p) for p in written]}
    report.update(parts[0] if len(parts) == 1 else {"parts": parts})
    report["bytes_total"] = sum(int(p["bytes"]) for p in parts)  # type: ignore[call-overload]
    report["cropped"] = not no_crop
    if scene is not None:
        report["scene_lighting"] = (
            {**sun.describe(), "source": sun_source, "turbidity": turbidity, "ground_albedo": albedo}
            if sun is not None
            else "none: give --sun-elevation (or --time --lat --lon) for a scene with the sun, sky, ground and camera"
        )
    report["curved_earth_ignored"] = any(v.curved for v in volumes)
    # Mitsuba's sunsky has no air in front of the clouds (render-envmap's aerial perspective).
    report["aerial_perspective_ignored"] = True
    emit_json(report, None, indent=None)


def _lighting(sun: SunPosition | None, turbidity: float, albedo: float, width: int) -> Lighting | None:
    if sun is None:
        return None
    if sun.elevation_deg <= 0:
        raise ParameterError(
            "sun_elevation", f"must be above the horizon for a sunlit scene, got {sun.elevation_deg:g}"
        )
    return Lighting(sun, turbidity, albedo, width)
