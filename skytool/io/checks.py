"""The one check every output passes before it is written: finite, and non-negative where the
quantity is radiance, irradiance or extinction. A value that fails is a bug upstream; the check turns
it into one line that names the stage, and nothing is written."""

from __future__ import annotations

from typing import Any

import numpy as np

from skytool.errors import SkytoolError


def check_values(values: Any, what: str, stage: str, *, non_negative: bool = True) -> None:
    """Refuse ``values`` (an array or a number) holding NaN or Inf, or (with ``non_negative``) a
    negative value: a one-line SkytoolError naming ``stage`` and ``what``."""
    a = np.asarray(values)
    if not np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float64)
    if a.size == 0:
        return
    # The extremes alone, in the array's own precision: NaN or Inf anywhere makes one of them so.
    lo, hi = float(np.min(a)), float(np.max(a))
    if not (np.isfinite(lo) and np.isfinite(hi)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise SkytoolError(f"{stage}: {bad} of the {what} values are NaN or Inf; nothing was written")
    if non_negative and lo < 0.0:
        n = int(np.count_nonzero(a < 0))
        raise SkytoolError(f"{stage}: {n} of the {what} values are negative (down to {lo:.4g}); nothing was written")


#: The metadata fields of an envmap that are radiances or irradiances, and so non-negative.
NON_NEGATIVE_FIELDS = (
    "sun_dni_rgb",
    "sun_disk_irradiance_in_image_rgb",
    "sky_horizontal_irradiance_rgb",
    "ground_radiance_rgb",
)


def check_envmap(pixels: np.ndarray, metadata: dict[str, Any], stage: str) -> None:
    """An envmap's radiance channels, and its recorded irradiances, before it is written."""
    check_values(pixels[..., :3], "radiance", stage)
    for key in NON_NEGATIVE_FIELDS:
        if key in metadata:
            check_values(metadata[key], key, stage)
