"""The irradiance a frame records: GHI, DNI, DHI [W m-2] and illuminances [lx], for the sky as rendered.

The pixels are tristimulus radiance (:data:`skytool.sky.colour.RADIANCE_UNITS`), so the Y irradiances
are exact integrals of the render: the diffuse one over the sky (the model's own integral for a clear
sky, the image's for a cloudy one), the direct one over the solar disc, dimmed by the clouds along the
disc's rays. Broadband values come from them as :mod:`skytool.sky.broadband` documents.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from skytool.geometry.projection import Projection
from skytool.sky.broadband import irradiance_summary
from skytool.sky.colour import LUMA, RADIANCE_UNITS

#: How the recorded irradiances were obtained, in every frame's metadata.
METHOD = (
    "Y irradiance integrated over the rendered sky (diffuse) and the solar disc (direct, times the clouds' "
    "transmittance); lx = 683 Y; W m-2 = Y times a SPECTRL2 clear-atmosphere broadband/Y ratio"
)


def absolute(sky: Any) -> bool:
    """Whether the sky's pixels are in skytool's physical quantity (captures are relative)."""
    return str(getattr(sky, "units", "")) == RADIANCE_UNITS


def below_horizon(projection: Projection) -> np.ndarray:
    """(H, W) bool: pixels whose centre looks below the horizon (the ground)."""
    theta, _, valid = projection.angles()
    out = np.broadcast_to(theta > np.pi / 2.0, (projection.height, projection.width))
    return out & valid if valid is not None else np.array(out)


def record(
    sky: Any,
    sun_elevation_deg: float,
    dni_rgb: np.ndarray | None,
    dhi_rgb: np.ndarray,
    sun_transmittance: float = 1.0,
) -> dict[str, Any]:
    """The frame's irradiance fields: the tristimulus ones always, the W m-2 and lx ones for a sky in
    physical units (a sky fitted to captures is relative: it says so instead)."""
    dni = np.zeros(3) if dni_rgb is None else np.asarray(dni_rgb, dtype=np.float64) * sun_transmittance
    out: dict[str, Any] = {
        "sun_transmittance": float(sun_transmittance),
        "dni_rgb": [float(v) for v in dni],
        "dhi_rgb": [float(v) for v in dhi_rgb],
    }
    if not absolute(sky):
        out["irradiance_note"] = f"not in physical units ({getattr(sky, 'units', 'unknown')}): no W m-2 or lx"
        return out
    summary = irradiance_summary(float(dni @ LUMA), float(np.asarray(dhi_rgb) @ LUMA), sun_elevation_deg, sky.turbidity)
    out.update(summary)
    out["irradiance_method"] = METHOD
    return out
