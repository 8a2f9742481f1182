"""The named columns of the flat rows that the volume kernels read (packed by :mod:`.packing`).

numba compiles module-level integers as constants, so a named column costs nothing over a number.
"""

from __future__ import annotations

# -- gi: one int64 row per grid ---------------------------------------------------------------------------
GI_OFFSET = 0  # first voxel of the grid in the flat ext / typ arrays
GI_NX = 1
GI_NY = 2
GI_NZ = 3
GI_CURVED = 4  # 1: heights above the curved Earth, 0: above the plane z = 0
GI_TRILINEAR = 5  # 1: trilinear lookup, 0: nearest voxel
GI_TYPE_OFFSET = 6  # first row of the grid's types in tp
GI_MAJ_OFFSET = 7  # first cell of the grid's majorant in the flat maj array
GI_MNX = 8  # majorant cells along x, y, z
GI_MNY = 9
GI_MNZ = 10
GI_COLUMNS = 11

# -- gf: one float64 row per grid -------------------------------------------------------------------------
GF_X0 = 0  # the voxel grid's origin [m] (x, y, height)
GF_Y0 = 1
GF_H0 = 2
GF_DX = 3  # voxel size [m]
GF_DY = 4
GF_DZ = 5
GF_MX0 = 6  # the majorant grid's origin [m], axis-aligned in the observer's ENU frame
GF_MY0 = 7
GF_MZ0 = 8
GF_MDX = 9  # majorant cell size [m]
GF_MDY = 10
GF_MDZ = 11
GF_BOX_LO = 12  # three columns: the low corner of the box that rays are tracked in
GF_BOX_HI = 15  # three columns: its high corner
GF_COLUMNS = 18

# -- tp: one float64 row per cloud type -------------------------------------------------------------------
TP_PHASE = 0  # 0: Henyey-Greenstein, 1: HG + Draine blend
TP_SSA = 1  # single-scattering albedo
TP_G = 2  # the HG lobe's mean cosine
TP_G_DRAINE = 3
TP_ALPHA = 4  # Draine's alpha
TP_W_DRAINE = 5  # the Draine lobe's weight in the blend
TP_LABEL = 6  # the type's label id
TP_COLUMNS = 7

# -- sun: one float64 row ----------------------------------------------------------------------------------
SUN_DX = 0  # unit direction towards the sun (ENU)
SUN_DY = 1
SUN_DZ = 2
SUN_ON = 3  # 1: sunlight on
SUN_E0 = 4  # three columns: direct normal irradiance at the ground, per channel
SUN_AIR_MASS = 7
SUN_TAU_R = 8  # three columns: Rayleigh optical depth per channel
SUN_TAU_A = 11  # three columns: aerosol optical depth per channel
SUN_H_RAYLEIGH = 14  # scale heights [m]
SUN_H_AEROSOL = 15
SUN_COLUMNS = 16

# -- ground: one float64 row ------------------------------------------------------------------------------
GROUND_ALBEDO = 0  # three columns: Lambertian albedo per channel
GROUND_BOUNCE = 3  # 1: paths bounce off the ground
GROUND_CURVED = 4  # 1: the ground is the curved Earth
GROUND_SOLID = 5  # 0: no ground at all (downward paths escape to the sky table; a furnace test)
GROUND_COLUMNS = 6
