"""Cloud volumes as data: ``clouds.npz`` (kind ``clouds``, schema 2).

A ``clouds.npz`` holds one or more volumes ("parts") whose boxes do not overlap, for instance one per
cloud layer: arrays ``extinction_k`` and ``type_index_k``, and per part in the header's ``parts`` its
origin, voxel size, shape, types, Earth model and interpolation. Renderers take all the parts together.

A volume is a grid of extinction coefficients [m-1] in a local frame around the observer: voxel
(k, j, i) covers x in [x0 + i dx, x0 + (i+1) dx] (east), y in [y0 + j dy, ...] (north) and height
h in [h0 + k dz, ...] above the ground. With ``curved`` (the default) heights are above the curved
Earth of radius 6371 km: a point p of the observer's ENU frame (origin on the ground) is at height
``|p + R z| - R`` and at horizontal grid coordinates (p_x, p_y). A ray at a low elevation therefore meets
a layer at the distance that spherical geometry gives. Without ``curved``, h = p_z (a flat box, as
Mitsuba's grids are).

Each voxel also has a type index into ``types``: per type, its optics (phase function and parameters,
single-scattering albedo) and its label id (:mod:`skytool.clouds.types`). Extinction is looked up
with trilinear interpolation between voxel centres (or ``nearest``); the type with nearest lookup.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skytool.clouds.types import Optics, as_optics
from skytool.errors import ArtefactError
from skytool.io.artefacts import read_npz, write_npz

KIND = "clouds"
EARTH_RADIUS_M = 6371.0e3


def distance_to_height(elevation_rad: np.ndarray, height_m: float | np.ndarray, camera_m: float) -> np.ndarray:
    """Distance [m] along a ray of ``elevation_rad`` from ``camera_m`` up to ``height_m`` above the curved
    Earth: the root of |c + t d| = R + h, t = -r0 sin(e) + sqrt(r0^2 sin^2(e) + (R + h)^2 - r0^2)."""
    r0 = EARTH_RADIUS_M + camera_m
    rh = EARTH_RADIUS_M + np.asarray(height_m, dtype=np.float64)
    s = np.sin(np.asarray(elevation_rad, dtype=np.float64))
    return -r0 * s + np.sqrt((r0 * s) ** 2 + rh**2 - r0**2)


INTERPOLATIONS = ("trilinear", "nearest")
#: Extinction at most [m-1]: 50 times the densest cloud, and a bound on the path tracer's events per metre.
MAX_EXTINCTION = 10.0
#: How far from the observer, and how high, a cloud grid may reach [m] (clouds seen from one place).
MAX_REACH_M, MAX_HEIGHT_M = 1.0e6, 1.0e5
#: The smallest voxel edge [m]: a cloud grid finer than a centimetre is no cloud (and its sizes underflow).
MIN_VOXEL_M = 0.01
UNITS = "extinction [m-1]; lengths [m]; ENU frame around the observer; heights above the ground"


@dataclass
class CloudVolume:
    extinction: np.ndarray  # (nz, ny, nx) float32 [m-1]
    type_index: np.ndarray  # (nz, ny, nx) uint8, into types
    origin: tuple[float, float, float]  # x0, y0, h0 [m]
    voxel: tuple[float, float, float]  # dx, dy, dz [m]
    types: list[Optics]  # dicts of Optics fields are taken too, and checked
    curved: bool = True
    interpolation: str = "trilinear"
    header: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.extinction = np.ascontiguousarray(self.extinction, dtype=np.float32)
        self.type_index = np.ascontiguousarray(self.type_index, dtype=np.uint8)
        if self.extinction.ndim != 3:
            raise ValueError(f"extinction must be a 3D grid (nz, ny, nx), got shape {self.extinction.shape}")
        if self.type_index.shape != self.extinction.shape:
            raise ValueError(f"type_index {self.type_index.shape} does not match extinction {self.extinction.shape}")
        if not np.all(np.isfinite(self.extinction)) or np.any(self.extinction < 0):
            raise ValueError("extinction must be finite and non-negative")
        if self.extinction.size and float(self.extinction.max()) > MAX_EXTINCTION:
            raise ValueError(
                f"extinction {float(self.extinction.max()):.3g} m-1 is above {MAX_EXTINCTION:g} m-1 "
                "(50 times the densest cloud, about 0.2 m-1)"
            )
        if len(self.origin) != 3 or len(self.voxel) != 3:
            raise ValueError(f"origin and voxel must be three numbers each, got {self.origin} and {self.voxel}")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in (*self.origin, *self.voxel)):
            raise ValueError(f"origin and voxel must be numbers, got {self.origin} and {self.voxel}")
        if not all(math.isfinite(float(v)) for v in (*self.origin, *self.voxel)):
            raise ValueError(f"origin and voxel sizes must be finite, got {self.origin} and {self.voxel}")
        if min(self.voxel) < MIN_VOXEL_M:
            raise ValueError(f"voxel sizes must be at least {MIN_VOXEL_M:g} m, got {self.voxel}")
        lo, hi = self.bounds()
        if max(abs(lo[0]), abs(lo[1]), abs(hi[0]), abs(hi[1])) > MAX_REACH_M or lo[2] < -1000.0 or hi[2] > MAX_HEIGHT_M:
            raise ValueError(
                f"the grid reaches {lo.tolist()} to {hi.tolist()} m: clouds lie within {MAX_REACH_M / 1000:g} km of "
                f"the observer and below {MAX_HEIGHT_M / 1000:g} km"
            )
        if not self.types:
            raise ValueError("a cloud volume needs at least one cloud type")
        self.types = [as_optics(t) for t in self.types]
        if self.type_index.size and int(self.type_index.max()) >= len(self.types):
            raise ValueError(f"type_index refers to type {int(self.type_index.max())} of {len(self.types)}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}")
        self.origin = tuple(float(v) for v in self.origin)  # type: ignore[assignment]
        self.voxel = tuple(float(v) for v in self.voxel)  # type: ignore[assignment]

    @property
    def shape(self) -> tuple[int, int, int]:
        nz, ny, nx = self.extinction.shape
        return nz, ny, nx

    @property
    def height_range(self) -> tuple[float, float]:
        return self.origin[2], self.origin[2] + self.shape[0] * self.voxel[2]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) corners in grid coordinates (x, y, h) [m]."""
        lo = np.array(self.origin)
        nz, ny, nx = self.shape
        return lo, lo + np.array([nx, ny, nz]) * np.array(self.voxel)

    def is_empty(self) -> bool:
        return not bool(np.any(self.extinction > 0))

    def save(self, path: str | os.PathLike[str], **header_fields: Any) -> dict[str, Any]:
        return save_volumes(path, [self], **header_fields)

    def describe(self) -> dict[str, Any]:
        """The header fields of this volume as one part of a ``clouds.npz``."""
        return {
            "origin_m": list(self.origin),
            "voxel_m": list(self.voxel),
            "shape_zyx": list(self.shape),
            "types": [t.to_dict() for t in self.types],
            "curved": self.curved,
            "interpolation": self.interpolation,
        }


def save_volumes(path: str | os.PathLike[str], volumes: list[CloudVolume], **header_fields: Any) -> dict[str, Any]:
    """Write ``volumes`` (boxes that do not overlap) as one ``clouds.npz``, atomically; return the header."""
    if not volumes:
        raise ValueError("a clouds.npz needs at least one volume")
    fields = {k: v for k, v in volumes[0].header.items() if k not in _PROVENANCE_KEYS and k != "parts"}
    fields.update(header_fields)
    fields.update(parts=[v.describe() for v in volumes], earth_radius_m=EARTH_RADIUS_M, units=UNITS)
    arrays: dict[str, np.ndarray] = {}
    for k, v in enumerate(volumes):
        arrays[f"extinction_{k}"] = v.extinction
        arrays[f"type_index_{k}"] = v.type_index
    header = write_npz(path, KIND, arrays, **fields)
    for v in volumes:
        v.header = header
    return header


_PROVENANCE_KEYS = ("kind", "schema_version", "skytool_version", "command", "created_utc", "conventions")


def load_volumes(path: str | os.PathLike[str]) -> list[CloudVolume]:
    """Read every part of a ``clouds.npz``; a foreign, truncated or inconsistent file is refused with one line."""
    header, arrays = read_npz(path, KIND)
    try:
        parts = header["parts"]
        if not isinstance(parts, list) or not parts:
            raise ValueError("no volume parts recorded")
        volumes = [
            CloudVolume(
                extinction=arrays[f"extinction_{k}"],
                type_index=arrays[f"type_index_{k}"],
                origin=tuple(part["origin_m"]),
                voxel=tuple(part["voxel_m"]),
                types=list(part["types"]),
                curved=bool(part.get("curved", True)),
                interpolation=str(part.get("interpolation", "trilinear")),
                header=header,
            )
            for k, part in enumerate(parts)
        ]
        for k, (part, v) in enumerate(zip(parts, volumes, strict=True)):
            if list(part["shape_zyx"]) != list(v.shape):
                raise ValueError(f"part {k} is {list(v.shape)}, its header says {part['shape_zyx']}")
    except (KeyError, ValueError, TypeError) as exc:
        raise ArtefactError(f"{path}: not a usable cloud volume ({exc})") from None
    return volumes


def load_volume(path: str | os.PathLike[str]) -> CloudVolume:
    """Read a ``clouds.npz`` of one volume (see :func:`load_volumes` for files of several)."""
    volumes = load_volumes(path)
    if len(volumes) != 1:
        raise ArtefactError(f"{path}: holds {len(volumes)} cloud volumes, expected one")
    return volumes[0]
