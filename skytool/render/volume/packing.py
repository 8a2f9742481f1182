"""Packing cloud volumes, the sun and the ground into the flat rows that the volume kernels read.

The rows' columns are named in :mod:`skytool.render.volume.columns`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skytool.clouds.types import PHASES
from skytool.clouds.volume import EARTH_RADIUS_M, CloudVolume
from skytool.errors import ParameterError
from skytool.geometry.sun import SunPosition
from skytool.render.volume.columns import GF_COLUMNS, GI_COLUMNS, GROUND_COLUMNS, SUN_COLUMNS, TP_COLUMNS
from skytool.render.volume.integrator import Medium
from skytool.render.volume.majorant import build_majorant
from skytool.render.volume.tracking import R_EARTH

#: Coarse majorant cells span this many voxels per axis.
MAJORANT_CELL = 4
#: Tentative collisions per majorant cell at least (see :func:`pack`).
MIN_TENTATIVE_PER_CELL = 4.0
#: Scale heights [m] of molecules (Rayleigh) and aerosols, for the sunlight at cloud height.
H_RAYLEIGH, H_AEROSOL = 8000.0, 1200.0
#: Effective wavelengths [um] of linear sRGB R, G, B.
RGB_WAVELENGTHS_UM = (0.612, 0.549, 0.465)


@dataclass
class PackedClouds:
    """Cloud volumes packed into the flat arrays of the kernels (:mod:`skytool.render.volume.columns`)."""

    ext: np.ndarray
    typ: np.ndarray
    maj: np.ndarray
    gi: np.ndarray
    gf: np.ndarray
    tp: np.ndarray
    boxes: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    type_names: list[str] = field(default_factory=list)

    @property
    def medium(self) -> Medium:
        """The arrays as the kernels take them."""
        return Medium(self.ext, self.typ, self.maj, self.gi, self.gf, self.tp)


def _flat_box(volume: CloudVolume, curved: bool) -> tuple[np.ndarray, np.ndarray]:
    """The observer-frame (ENU) box that holds every point where the volume's lookup can be non-zero."""
    lo, hi = volume.bounds()
    if volume.interpolation == "trilinear":
        half = 0.5 * np.array(volume.voxel)  # trilinear support reaches half a voxel beyond the centres
        lo, hi = lo - half, hi + half
    if not curved:
        return lo, hi
    xs, ys = np.array([lo[0], hi[0]]), np.array([lo[1], hi[1]])
    r_max = float(np.sqrt(np.max(xs**2) + np.max(ys**2)))
    r_min = float(np.hypot(np.clip(0.0, lo[0], hi[0]), np.clip(0.0, lo[1], hi[1])))
    r = EARTH_RADIUS_M
    z_lo = math.sqrt(max((r + lo[2]) ** 2 - r_max**2, 0.0)) - r if (r + lo[2]) > r_max else -r
    z_hi = math.sqrt((r + hi[2]) ** 2 - r_min**2) - r
    return np.array([lo[0], lo[1], z_lo]), np.array([hi[0], hi[1], z_hi])


def _type_rows(v: CloudVolume, forward_peak: str) -> tuple[list[list[float]], np.ndarray]:
    """Kernel rows of the volume's types, and the factor on each type's extinction.

    With ``forward_peak="delta"`` the narrow Henyey-Greenstein lobe of the water-cloud blend (g about
    0.995: half its power within 0.24 deg of straight on, narrower than the solar disc and than a
    pixel of any envmap here) is treated as unscattered light, the similarity (delta-scaling)
    transform: extinction times (1 - f ssa), albedo ssa (1 - f) / (1 - f ssa), and the Draine lobe
    alone as the phase function, f = 1 - w_draine being the lobe's share. Next-event estimation of the
    sun through a 0.24 deg lobe is otherwise all fireflies, and paths take twice as many events.
    """
    rows, scale = [], np.ones(len(v.types))
    for k, t in enumerate(v.types):
        phase = PHASES[t.phase]
        ssa = float(t.single_scattering_albedo)
        if phase == PHASES["hg"]:
            rows.append([phase, ssa, t.g, 0.0, 0.0, 0.0, t.label])
            continue
        w = float(t.w_draine)
        if forward_peak == "delta":
            f = 1.0 - w
            scale[k] = 1.0 - f * ssa
            ssa, w = ssa * (1.0 - f) / (1.0 - f * ssa), 1.0
        rows.append([phase, ssa, t.g_hg, t.g_draine, t.alpha, w, t.label])
    return rows, scale


def pack(
    volumes: list[CloudVolume], curved: bool, names: list[str] | None = None, forward_peak: str = "exact"
) -> PackedClouds:
    """Pack the volumes and build their majorant grids; their boxes must not overlap.

    ``forward_peak`` is ``exact`` or ``delta`` (see :func:`_type_rows`)."""
    assert abs(R_EARTH - EARTH_RADIUS_M) < 1e-6
    ext_parts: list[np.ndarray] = []
    typ_parts: list[np.ndarray] = []
    maj_parts: list[np.ndarray] = []
    gi_rows: list[list[Any]] = []
    gf_rows: list[list[Any]] = []
    tp_rows: list[list[float]] = []
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    type_names: list[str] = []
    offset = maj_offset = type_offset = 0
    for v in volumes:
        nz, ny, nx = v.shape
        lo, hi = _flat_box(v, curved)
        rows, scale = _type_rows(v, forward_peak)
        extinction = v.extinction
        if np.any(scale != 1.0):
            extinction = (v.extinction * scale.astype(np.float32)[v.type_index]).astype(np.float32)
        cell = np.array(v.voxel) * MAJORANT_CELL
        cell[2] = max(cell[2], (hi[2] - lo[2]) / 4096.0)
        dims = np.maximum(1, np.ceil((hi - lo) / cell).astype(np.int64))
        maj = build_majorant(
            extinction,
            np.array(v.origin),
            np.array(v.voxel),
            lo,
            cell,
            dims,
            int(curved),
            int(v.interpolation == "trilinear"),
        )
        # A floor on non-zero majorants, so that a ray draws a few tentative collisions per cell: ratio
        # tracking multiplies by (1 - sigma / majorant) at each, and with a majorant as thin as the
        # medium one draw takes nearly all of the transmittance, which makes it as noisy as a hit-or-miss.
        floor = MIN_TENTATIVE_PER_CELL / float(np.linalg.norm(cell))
        maj = np.where(maj > 0, np.maximum(maj, floor), 0.0).astype(np.float32)
        gi_rows.append(
            [offset, nx, ny, nz, int(curved), int(v.interpolation == "trilinear"), type_offset, maj_offset, *dims]
        )
        # Rays are tracked in the box itself, not in the majorant cells' whole-cell cover of it, so that
        # boxes that meet (the parts of a nested grid) meet exactly.
        top = np.minimum(lo + dims * cell, hi)
        gf_rows.append([*v.origin, *v.voxel, *lo, *cell, *lo, *top])
        boxes.append((lo, top))
        ext_parts.append(extinction.reshape(-1))
        typ_parts.append(v.type_index.reshape(-1))
        maj_parts.append(maj.reshape(-1))
        offset += v.extinction.size
        maj_offset += maj.size
        tp_rows.extend(rows)
        type_names.extend(t.name for t in v.types)
        type_offset += len(v.types)
    for a in range(len(boxes)):
        for b in range(a + 1, len(boxes)):
            (alo, ahi), (blo, bhi) = boxes[a], boxes[b]
            # Boxes that meet (the parts of a nested grid) do not overlap, whatever the rounding.
            tol = 1e-6 * max(1.0, float(np.max(np.abs([alo, ahi, blo, bhi]))))
            if np.all(alo < bhi - tol) and np.all(blo < ahi - tol):
                which = f"{names[a]} and {names[b]}" if names else f"volumes {a} and {b}"
                raise ParameterError("clouds", f"{which} overlap; cloud volumes must occupy separate layers or areas")
    assert all(len(r) == GI_COLUMNS for r in gi_rows) and all(len(r) == GF_COLUMNS for r in gf_rows)
    assert all(len(r) == TP_COLUMNS for r in tp_rows)
    return PackedClouds(
        ext=np.ascontiguousarray(np.concatenate(ext_parts), dtype=np.float32),
        typ=np.ascontiguousarray(np.concatenate(typ_parts), dtype=np.uint8),
        maj=np.ascontiguousarray(np.concatenate(maj_parts), dtype=np.float32),
        gi=np.array(gi_rows, dtype=np.int64),
        gf=np.array(gf_rows, dtype=np.float64),
        tp=np.array(tp_rows, dtype=np.float64),
        boxes=boxes,
        type_names=type_names,
    )


def air_mass(elevation_deg: float) -> float:
    """Relative optical air mass (Kasten & Young 1989)."""
    e = max(elevation_deg, 0.0)
    return 1.0 / (math.sin(math.radians(e)) + 0.50572 * (e + 6.07995) ** -1.6364)


def sun_vector(sun: SunPosition, dni_ground: np.ndarray | None, turbidity: float, enabled: bool) -> np.ndarray:
    """The kernel's sun row: direction, on/off, ground DNI and the optical depths that set how much
    brighter (and less reddened) the sunlight is at a height h: the Rayleigh optical depth
    0.008735 lambda^-4.08 and the aerosol one beta lambda^-1.3 with beta = 0.04608 T - 0.04586
    (Preetham et al. 1999), with scale heights of 8 km and 1.2 km."""
    lam = np.array(RGB_WAVELENGTHS_UM)
    tau_r = 0.008735 * lam**-4.08
    beta = max(0.04608 * turbidity - 0.04586, 0.0)
    tau_a = beta * lam**-1.3
    on = enabled and dni_ground is not None and sun.elevation_deg > 0.0
    e0 = np.zeros(3) if dni_ground is None else np.asarray(dni_ground, dtype=np.float64)
    row = np.array([*sun.direction, float(on), *e0, air_mass(sun.elevation_deg), *tau_r, *tau_a, H_RAYLEIGH, H_AEROSOL])
    assert row.size == SUN_COLUMNS
    return row


def ground_row(albedo: float, bounce: bool, curved: bool, solid: bool = True) -> np.ndarray:
    """The kernel's ground row (:mod:`.columns`): a grey Lambertian albedo, whether paths bounce off
    the ground, whether it is the curved Earth, and whether there is a ground at all."""
    row = np.array([albedo, albedo, albedo, float(bounce), float(curved), float(solid)])
    assert row.size == GROUND_COLUMNS
    return row
