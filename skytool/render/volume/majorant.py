"""Coarse majorant grids: per observer-frame (ENU) cell, the largest extinction a lookup can return."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from skytool.render.volume.tracking import R_EARTH


@njit(cache=True)
def _height(r: float, z: float, curved: int) -> float:
    if curved == 0:
        return z
    q = r * r + z * z + 2.0 * R_EARTH * z
    if q <= -R_EARTH * R_EARTH:
        return -R_EARTH
    return q / (math.sqrt(q + R_EARTH * R_EARTH) + R_EARTH)


@njit(cache=True)
def build_majorant(
    ext: np.ndarray,
    origin: np.ndarray,
    voxel: np.ndarray,
    lo: np.ndarray,
    cell: np.ndarray,
    dims: np.ndarray,
    curved: int,
    trilinear: int,
) -> np.ndarray:
    """Majorants (mnz, mny, mnx) float32 of the ENU cells lo + (i, j, k) * cell.

    A cell's majorant is the maximum over every voxel that a lookup at a point of the cell can touch:
    the horizontal index range of its x and y extent, and the height range from its lowest point
    (nearest the observer's vertical, at its bottom) to its highest (farthest, at its top); heights over
    the curved Earth grow with the horizontal distance and with z. Trilinear lookups reach one voxel
    further.
    """
    nz, ny, nx = ext.shape
    mnx, mny, mnz = dims[0], dims[1], dims[2]
    out = np.zeros((mnz, mny, mnx), dtype=np.float32)
    shift = 0.5 if trilinear else 0.0
    for cy in range(mny):
        y0 = lo[1] + cy * cell[1]
        y1 = y0 + cell[1]
        j0 = max(0, math.floor((y0 - origin[1]) / voxel[1] - shift))
        j1 = min(ny - 1, math.floor((y1 - origin[1]) / voxel[1] - shift) + trilinear)
        for cx in range(mnx):
            x0 = lo[0] + cx * cell[0]
            x1 = x0 + cell[0]
            i0 = max(0, math.floor((x0 - origin[0]) / voxel[0] - shift))
            i1 = min(nx - 1, math.floor((x1 - origin[0]) / voxel[0] - shift) + trilinear)
            if j0 > j1 or i0 > i1:
                continue
            r_min = math.hypot(min(max(0.0, x0), x1), min(max(0.0, y0), y1))
            r_max = math.sqrt(max(x0 * x0, x1 * x1) + max(y0 * y0, y1 * y1))
            for cz in range(mnz):
                z0 = lo[2] + cz * cell[2]
                z1 = z0 + cell[2]
                h_lo = _height(r_min, z0, curved)
                h_hi = _height(r_max, z1, curved)
                k0 = max(0, math.floor((h_lo - origin[2]) / voxel[2] - shift))
                k1 = min(nz - 1, math.floor((h_hi - origin[2]) / voxel[2] - shift) + trilinear)
                m = 0.0
                for k in range(k0, k1 + 1):
                    for j in range(j0, j1 + 1):
                        for i in range(i0, i1 + 1):
                            v = ext[k, j, i]
                            if v > m:
                                m = v
                out[cz, cy, cx] = m
    return out
