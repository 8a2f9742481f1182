"""Cloud volumes for other renderers: Mitsuba 3's binary ``.vol`` grid and a minimal scene file.

The ``.vol`` grid (Mitsuba's ``gridvolume``): the bytes ``VOL``, version 3, the encoding (1: float32),
the resolution x, y, z, the channel count, the bounding box (x, y, z min, then max) as float32, then the
values with x varying fastest, all little-endian. skytool writes the extinction coefficient [m-1] in
the observer's ENU frame (+x east, +y north, +z up) with metres as units, so a medium with
``scale = 1`` has skytool's extinction. Mitsuba's grids are flat boxes: over a curved Earth the cloud
base drops by d^2 / 2R at a distance d (8 m at 10 km, 79 m at 32 km), which the export ignores.

Each grid is cropped to the voxels that hold cloud (and one more all round, for trilinear
interpolation): the same medium, in a smaller file. Mitsuba 3 reads only float32 grids, so there is no
half-precision export. With a sun, the scene is complete: Mitsuba's ``sunsky`` (the same Hosek-Wilkie
model in the same Z-up frame, scaled to skytool's units), a Lambertian ground of the sky's albedo, and
a camera at skytool's camera height looking at the zenith.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skytool.clouds.types import Optics, mean_cosine
from skytool.clouds.volume import CloudVolume
from skytool.errors import ArtefactError
from skytool.geometry.sun import SunPosition
from skytool.io.atomic import atomic_path

VOL_ENCODING_FLOAT32 = 1
#: Bytes of a .vol file's header, before the values.
VOL_HEADER_BYTES = 48
#: Mitsuba 3.9's ``sunsky`` radiance over skytool's Hosek-Wilkie RGB radiance [W m-2 sr-1]: one
#: constant for every direction, sun, turbidity and albedo (tests/test_peer_mitsuba.py measures it).
MITSUBA_SUNSKY_SCALE = 0.00936766
#: The ground disc's radius [m] in the exported scene, and the camera's height [m] above it.
GROUND_RADIUS_M, CAMERA_HEIGHT_M = 200_000.0, 1.0


def cropped(volume: CloudVolume) -> CloudVolume:
    """``volume`` cut down to the box of its voxels that hold cloud, one voxel more all round (inside
    the grid): the same medium, since everything cut away is empty. An empty volume keeps one voxel."""
    occupied = volume.extinction > 0
    sl: tuple[slice, ...] = (slice(0, 1),) * 3
    if occupied.any():
        sl = tuple(
            slice(max(int(np.min(idx)) - 1, 0), min(int(np.max(idx)) + 2, n))
            for idx, n in zip(np.nonzero(occupied), volume.extinction.shape, strict=True)
        )
    z0, y0, x0 = (s.start for s in sl)
    dx, dy, dz = volume.voxel
    ox, oy, oh = volume.origin
    return CloudVolume(
        np.ascontiguousarray(volume.extinction[sl]),
        np.ascontiguousarray(volume.type_index[sl]),
        (ox + x0 * dx, oy + y0 * dy, oh + z0 * dz),
        volume.voxel,
        volume.types,
        curved=volume.curved,
        interpolation=volume.interpolation,
        header=volume.header,
    )


def write_mitsuba_vol(volume: CloudVolume, path: str | os.PathLike[str]) -> Path:
    """Write the extinction grid of ``volume`` as a Mitsuba 3 ``.vol`` file (atomically)."""
    target = Path(path)
    if target.suffix.lower() != ".vol":
        raise ValueError(f"{target}: a Mitsuba grid file must end in .vol")
    ext = np.ascontiguousarray(volume.extinction, dtype="<f4")  # (nz, ny, nx): x varies fastest
    nz, ny, nx = ext.shape
    lo, hi = volume.bounds()
    header = b"VOL" + bytes([3]) + struct.pack("<iiiii", VOL_ENCODING_FLOAT32, nx, ny, nz, 1)
    header += struct.pack("<6f", *(float(v) for v in (*lo, *hi)))
    with atomic_path(target) as tmp, open(tmp, "wb") as fh:
        fh.write(header)
        fh.write(ext.tobytes(order="C"))
    return target


def read_mitsuba_vol(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read a float32 ``.vol`` file: ``(values (nz, ny, nx, channels), bbox (6,))``."""
    p = Path(path)
    data = p.read_bytes()
    if len(data) < VOL_HEADER_BYTES or data[:3] != b"VOL" or data[3] != 3:
        raise ArtefactError(f"{p}: not a Mitsuba .vol grid (version 3)")
    encoding, nx, ny, nz, channels = struct.unpack("<iiiii", data[4:24])
    if encoding != VOL_ENCODING_FLOAT32:
        raise ArtefactError(f"{p}: .vol encoding {encoding} is not float32")
    bbox = np.array(struct.unpack("<6f", data[24:VOL_HEADER_BYTES]))
    count = nx * ny * nz * channels
    if len(data) != VOL_HEADER_BYTES + 4 * count:
        raise ArtefactError(f"{p}: truncated .vol grid ({len(data)} bytes for {nx}x{ny}x{nz}x{channels})")
    values = np.frombuffer(data, dtype="<f4", offset=VOL_HEADER_BYTES, count=count).reshape(nz, ny, nx, channels)
    return values, bbox


def dominant_type(volume: CloudVolume) -> Optics:
    """The optics of the type that holds most of the volume's extinction."""
    if len(volume.types) == 1:
        return volume.types[0]
    weight = np.bincount(volume.type_index.ravel(), weights=volume.extinction.ravel(), minlength=len(volume.types))
    return volume.types[int(np.argmax(weight))]


def _medium_xml(volume: CloudVolume, vol_file: str, ident: str) -> str:
    t = dominant_type(volume)
    g = mean_cosine(t)
    lo, hi = volume.bounds()
    centre, half, size = (lo + hi) / 2.0, (hi - lo) / 2.0, hi - lo
    interp = "trilinear" if volume.interpolation == "trilinear" else "nearest"

    def v3(a: np.ndarray) -> str:
        return ", ".join(f"{float(x):.6g}" for x in a)

    return f"""    <!-- {t.name}: extinction [m-1] in {Path(vol_file).name};
         phase: Henyey-Greenstein with g = {g:.6f} (the mean cosine of skytool's phase function). -->
    <medium type="heterogeneous" id="{ident}">
        <volume name="sigma_t" type="gridvolume">
            <string name="filename" value="{Path(vol_file).name}"/>
            <string name="filter_type" value="{interp}"/>
            <transform name="to_world">
                <scale value="{v3(size)}"/>
                <translate value="{v3(lo)}"/>
            </transform>
        </volume>
        <float name="scale" value="1"/>
        <rgb name="albedo" value="{float(t.single_scattering_albedo):.7f}"/>
        <phase type="hg">
            <float name="g" value="{g:.6f}"/>
        </phase>
    </medium>
    <shape type="cube">
        <transform name="to_world">
            <scale value="{v3(half)}"/>
            <translate value="{v3(centre)}"/>
        </transform>
        <bsdf type="null"/>
        <ref name="interior" id="{ident}"/>
    </shape>
"""


@dataclass(frozen=True)
class Lighting:
    """The sun and sky of an exported scene (Mitsuba's ``sunsky``), and the ground's albedo."""

    sun: SunPosition
    turbidity: float = 3.0
    albedo: float = 0.3
    width: int = 512  # the camera's film, square

    def xml(self) -> str:
        d = ", ".join(f"{float(v):.9g}" for v in self.sun.direction)
        scale = 1.0 / MITSUBA_SUNSKY_SCALE
        w, h = self.width, CAMERA_HEIGHT_M
        el, az = self.sun.elevation_deg, self.sun.azimuth_deg
        return f"""    <!-- Sun {el:.4g} deg up, {az:.4g} deg from north (clockwise):
         Mitsuba's sunsky, scaled by {scale:.6g} to skytool's units [W m-2 sr-1]; the sky's scale is measured
         (tests/test_peer_mitsuba.py), the sun's is taken to be the same. -->
    <emitter type="sunsky">
        <vector name="sun_direction" value="{d}"/>
        <float name="turbidity" value="{self.turbidity:.6g}"/>
        <float name="albedo" value="{self.albedo:.6g}"/>
        <float name="sky_scale" value="{scale:.9g}"/>
        <float name="sun_scale" value="{scale:.9g}"/>
    </emitter>
    <!-- The ground: a Lambertian disc of the sky's albedo, {GROUND_RADIUS_M / 1000:g} km across (flat). -->
    <shape type="disk">
        <transform name="to_world">
            <scale value="{GROUND_RADIUS_M:g}"/>
        </transform>
        <bsdf type="diffuse">
            <rgb name="reflectance" value="{self.albedo:.6g}"/>
        </bsdf>
    </shape>
    <!-- A camera {h:g} m up looking at the zenith, north at the top of the frame. -->
    <sensor type="perspective">
        <float name="fov" value="120"/>
        <transform name="to_world">
            <lookat origin="0, 0, {h:g}" target="0, 0, {h + 1:g}" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="64"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="{w}"/>
            <integer name="height" value="{w}"/>
        </film>
    </sensor>
    <integrator type="volpath">
        <integer name="max_depth" value="-1"/>
    </integrator>
"""


def mitsuba_scene_xml(
    volumes: CloudVolume | list[CloudVolume], vol_files: str | list[str], lighting: Lighting | None = None
) -> str:
    """A Mitsuba 3 scene (Z up, metres) holding each volume as a heterogeneous medium in a box; with
    ``lighting``, the sun and sky, the ground and a camera too (a scene to render as it is).

    Mitsuba has no HG + Draine blend: water clouds get one Henyey-Greenstein lobe of the blend's mean
    cosine. A volume of several types gets the optics of the one that holds most of the extinction.
    """
    parts = [volumes] if isinstance(volumes, CloudVolume) else list(volumes)
    files = [vol_files] if isinstance(vol_files, str) else list(vol_files)
    if len(parts) != len(files):
        raise ValueError(f"{len(parts)} volumes and {len(files)} grid files")
    ids = ["clouds"] if len(parts) == 1 else [f"clouds_{k}" for k in range(len(parts))]
    media = "".join(_medium_xml(v, f, i) for v, f, i in zip(parts, files, ids, strict=True))
    rest = lighting.xml() if lighting is not None else ""
    return f"""<?xml version="1.0" encoding="utf-8"?>
<!-- skytool clouds: ENU frame, Z up, metres. Mitsuba's grids are flat boxes; skytool's heights follow
     the curved Earth. -->
<scene version="3.0.0">
{media}{rest}</scene>
"""


def part_paths(vol_path: str | os.PathLike[str], count: int) -> list[Path]:
    """The grid file of each of ``count`` parts: ``vol_path`` itself for one, ``stem_k.vol`` for several."""
    p = Path(vol_path)
    return [p] if count == 1 else [p.with_name(f"{p.stem}_{k}{p.suffix}") for k in range(count)]


def export_mitsuba(
    volumes: CloudVolume | list[CloudVolume],
    vol_path: str | os.PathLike[str],
    scene_path: str | None = None,
    lighting: Lighting | None = None,
    crop: bool = True,
) -> list[Path]:
    """Write the ``.vol`` grid of each volume (:func:`cropped` unless ``crop`` is False) and, if asked,
    the scene file next to them; return the files written. Several volumes (the parts of one
    ``clouds.npz``) go to ``stem_0.vol``, ``stem_1.vol``..."""
    parts = [volumes] if isinstance(volumes, CloudVolume) else list(volumes)
    if crop:
        parts = [cropped(v) for v in parts]
    if Path(vol_path).suffix.lower() != ".vol":
        raise ValueError(f"{vol_path}: a Mitsuba grid file must end in .vol")
    paths = part_paths(vol_path, len(parts))
    if scene_path is not None:
        target = Path(scene_path)
        if target.suffix.lower() != ".xml":
            raise ValueError(f"{target}: a Mitsuba scene file must end in .xml")
        if target.parent.resolve() != Path(vol_path).parent.resolve():
            raise ValueError(f"{target}: put the scene next to {vol_path}, which it names by file name")
    written = [write_mitsuba_vol(v, p) for v, p in zip(parts, paths, strict=True)]
    if scene_path is not None:
        with atomic_path(target) as tmp:
            tmp.write_text(mitsuba_scene_xml(parts, [str(p) for p in paths], lighting))
        written.append(target)
    return written
