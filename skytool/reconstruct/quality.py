"""The ``--quality`` presets of the reconstruction, and the constants its stages share."""

from __future__ import annotations

from dataclasses import dataclass

from skytool.clouds.types import CIRRUS, CUMULUS, STRATOCUMULUS, STRATUS

CLOUD_LABELS = (CUMULUS, STRATOCUMULUS, CIRRUS, STRATUS)
#: A work pixel counts as cloud when at least this share of its good input pixels is cloud.
CLOUD_SHARE = 0.5
CAMERA_HEIGHT_M = 1.0
SLANT_FLOOR = 0.05
#: The clixels' shape priors (``--shape``, :mod:`skytool.reconstruct.layout`): ``heaps`` makes each
#: cumulus a flat-based dome as deep as half its width; ``hull`` keeps every voxel that the view and the
#: layer allow (the only shape before 2026-12-21).
SHAPES = ("heaps", "hull")
SHAPE_DEFAULT = "heaps"


@dataclass(frozen=True)
class Quality:
    """A ``--quality`` preset: resolution of the work grid and of the volume, iterations and samples."""

    name: str
    work_width: int  # lat-long width of the work grid [px]
    columns: int  # voxels across the volume's horizontal extent
    layers: int  # voxels at most over the volume's height
    iterations: int
    spp: int  # samples per pixel of each render in the loop
    final_spp: int  # samples per pixel of each of the two final renders
    max_extent_m: float = 50000.0  # horizontal half-extent at most
    smooth_px: float = 1.5  # Gaussian sigma of the smoothing of rendered luminance [work px]
    #: Log-densities of the response renders: 1/90x to 7.4x the type's typical extinction.
    levels: tuple[float, ...] = (-4.5, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0)


QUALITIES = {
    # For round trips in tests and CI smoke runs: seconds, not a reconstruction to judge.
    "tiny": Quality("tiny", 64, 96, 12, 1, 4, 8),
    "draft": Quality("draft", 128, 240, 24, 2, 8, 24),
    "default": Quality("default", 256, 480, 40, 3, 12, 32),
    "high": Quality("high", 384, 640, 64, 4, 32, 128),
}
