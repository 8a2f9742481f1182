"""A clear-sky model fitted to an image: Hosek-Wilkie turbidity and an exposure scale.

The fit uses the pixels that are most likely clear (given ones, or the bluest part of the sky away from
the sun) and is robust: the scale is the median log ratio of observed to model radiance, and the
turbidity minimises the median absolute residual over a grid (where several fit within 2 %, the one
nearest the fallback turbidity: see :func:`pick_turbidity`). Per-channel gains then match the model's
colour to the clear pixels': cameras and their processing do not share Hosek-Wilkie's linear sRGB
(real captures here are up to 5x lower in red than the model's sky). When too few candidate pixels exist (an
overcast sky) it falls back to a turbidity of 3 and the median of the whole sky, and says so. Given
the pixels' ``solid_angles`` (the reconstruction does), the scale then gives the clear pixels that the
smooth correction kept their own horizontal irradiance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from skytool.geometry.frames import angles_from_direction, cos_angle_to
from skytool.geometry.sun import SunPosition, sun_from_angles
from skytool.sky import make_sky
from skytool.sky.colour import LUMA
from skytool.sky.sun_disc import disc_samples

TURBIDITY_GRID = (1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.5, 8.0, 10.0)
FALLBACK_TURBIDITY = 3.0
MIN_CLEAR_PIXELS = 200
MAX_FIT_PIXELS = 6000
ALBEDO = 0.2
#: Largest per-channel colour-balance correction, as a log gain (e^2.5 = 12x: captures processed with
#: strong tints, such as a red channel mostly removed, stay within it).
MAX_LOG_WHITE_BALANCE = 2.5
#: Largest coefficient of the smooth shape correction (a log gain of e^1.5 = 4.5x across the sky).
MAX_SHAPE = 1.5


@dataclass
class ClearSkyFit:
    """The fitted clear sky: model radiance times ``scale`` matches the clear pixels."""

    turbidity: float
    scale: float
    residual: float  # median |log(observed / fitted)| over the fit pixels and channels
    pixels: int  # pixels the fit used
    fallback: bool
    sun_elevation_deg: float
    note: str = ""
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)  # per-channel gains on top of the scale
    #: Log coefficients of a smooth correction over the sky (see :func:`shape_basis`).
    shape: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    #: The factor on the scale that gave the kept clear pixels their own horizontal irradiance (1 where
    #: the fit was not asked to: no ``solid_angles``).
    irradiance_gain: float = 1.0

    def describe(self) -> dict[str, Any]:
        return {
            "model": "hosek",
            "turbidity": self.turbidity,
            "scale": self.scale,
            "residual_log": self.residual,
            "pixels": self.pixels,
            "fallback": self.fallback,
            "sun_elevation_deg": self.sun_elevation_deg,
            "white_balance": list(self.white_balance),
            "shape_correction": list(self.shape),
            "irradiance_gain": self.irradiance_gain,
            "note": self.note,
        }


def _model_rgb(turbidity: float, sun: SunPosition, cos_angles: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The Hosek-Wilkie sky at ``turbidity`` in the directions of ``cos_angles`` (:func:`_cos_angles`;
    worked out once where several turbidities are tried at the same directions)."""
    elevation = min(max(sun.elevation_deg, 0.0), 90.0)
    sky = make_sky("hosek", turbidity=turbidity, albedo=ALBEDO, sun_elevation_deg=elevation)
    return np.maximum(np.asarray(sky.radiance(*cos_angles)), 1e-12)


def _cos_angles(sun: SunPosition, theta: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos(theta) as the model takes it (held off the horizon) and cos(gamma) to the sun."""
    return np.cos(np.minimum(theta, np.pi / 2 - 1e-3)), cos_angle_to(theta, phi, sun.direction)


def shape_basis(theta: np.ndarray, phi: np.ndarray, sun: SunPosition) -> np.ndarray:
    """(..., 4) smooth functions over the sky: cos(theta), cos(gamma) and the two horizontal directions."""
    st = np.sin(theta)
    cos_gamma = cos_angle_to(theta, phi, sun.direction)
    return np.stack([np.cos(theta), cos_gamma, st * np.sin(phi), st * np.cos(phi)], axis=-1)


def model_radiance(fit: ClearSkyFit, sun: SunPosition, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """The fitted clear sky (..., 3) at the given directions, in the image's units and colour balance."""
    base = (fit.scale * np.asarray(fit.white_balance)) * _model_rgb(fit.turbidity, sun, _cos_angles(sun, theta, phi))
    if any(fit.shape):
        base = base * np.exp(shape_basis(theta, phi, sun) @ np.asarray(fit.shape))[..., None]
    return base


def clear_candidates(
    rgb: np.ndarray, valid: np.ndarray, gamma: np.ndarray | None, fraction: float = 0.35
) -> np.ndarray:
    """The bluest ``fraction`` of the valid pixels that are at least 12 deg from the sun."""
    r, b = rgb[..., 0], rgb[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        blue = (b - r) / np.maximum(b + r, 1e-30)
    ok = valid & (b > 0)
    if gamma is not None:
        ok &= gamma > np.radians(12.0)
    if not ok.any():
        return ok
    cut = np.quantile(blue[ok], 1.0 - fraction)
    return ok & (blue >= cut) & (blue > 0.05)


#: Turbidities whose residual lies within this share of the best one's (plus TURBIDITY_TOLERANCE_ABS)
#: fit the clear pixels equally well; among them the one nearest FALLBACK_TURBIDITY is taken.
TURBIDITY_TOLERANCE, TURBIDITY_TOLERANCE_ABS = 0.02, 0.002


def pick_turbidity(tried: list[tuple[float, float, float]]) -> tuple[float, float, float]:
    """The (turbidity, log scale, residual) to keep of those ``tried``: the best residual, unless others
    are as good within the tolerance, when the one nearest the fallback turbidity (in log) is kept.

    The clear sky alone can leave the turbidity undetermined. Wasteland's clear pixels (sun 7.7 deg)
    give median residuals of 0.232-0.243 from turbidity 1.5 to 8, with a second minimum at 8; which
    turbidity won then depended on the random 6000 pixels the fit draws (seeds 0-5: 2.5, 8, 2.5, 2.5,
    1.5, 2), and with the sun that low the direct sunlight differs fourfold between them. A Hosek-Wilkie
    sky's own curve is sharp (0.02 to 0.05 at the neighbouring turbidities), so its turbidity stays."""
    low = min(r for _, _, r in tried)
    tolerance = TURBIDITY_TOLERANCE * low + TURBIDITY_TOLERANCE_ABS
    near = [row for row in tried if row[2] <= low + tolerance]
    return min(near, key=lambda row: (abs(np.log(row[0] / FALLBACK_TURBIDITY)), row[2]))


def fit_clear_sky(
    rgb: np.ndarray,
    clear: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    sun: SunPosition | None,
    *,
    valid: np.ndarray | None = None,
    seed: int = 0,
    solid_angles: np.ndarray | None = None,
) -> ClearSkyFit:
    """Fit turbidity and scale to the ``clear`` pixels of ``rgb`` (see the module docstring)."""
    elevation = float(sun.elevation_deg) if sun is not None else 45.0
    idx = np.flatnonzero(clear.ravel() & (rgb.reshape(-1, 3).min(axis=1) > 0))
    if sun is None or idx.size < MIN_CLEAR_PIXELS:
        pool = valid if valid is not None else clear
        lum = rgb.reshape(-1, 3)[pool.ravel()] @ LUMA
        level = float(np.median(lum)) if lum.size else 1.0
        if sun is not None:
            ref = _model_rgb(
                FALLBACK_TURBIDITY, sun, _cos_angles(sun, theta.ravel()[pool.ravel()], phi.ravel()[pool.ravel()])
            )
            ref_lum = float(np.median(ref @ LUMA)) if ref.size else 1.0
        else:
            ref_lum = 1.0
        why = "no sun position" if sun is None else f"only {idx.size} clear pixels"
        return ClearSkyFit(
            FALLBACK_TURBIDITY,
            level / max(ref_lum, 1e-30) if level > 0 else 1.0,
            float("nan"),
            int(idx.size),
            True,
            elevation,
            f"fallback ({why}): turbidity {FALLBACK_TURBIDITY:g} scaled to the median sky",
        )
    if idx.size > MAX_FIT_PIXELS:
        idx = np.random.default_rng(seed).choice(idx, MAX_FIT_PIXELS, replace=False)
    obs = np.log(rgb.reshape(-1, 3)[idx].astype(np.float64))
    th, ph = theta.ravel()[idx], phi.ravel()[idx]
    at = _cos_angles(sun, th, ph)
    tried = []
    for t in TURBIDITY_GRID:
        ratio = obs - np.log(_model_rgb(t, sun, at))
        log_scale = float(np.median(ratio))
        tried.append((t, log_scale, float(np.median(np.abs(ratio - log_scale)))))
    best = pick_turbidity(tried)
    # The camera's colour balance: per-channel gains that make the fitted sky's colour the clear pixels'.
    model = _model_rgb(best[0], sun, at)
    ratio = obs - np.log(model) - best[1]
    wb = np.exp(np.clip(np.median(ratio, axis=0), -MAX_LOG_WHITE_BALANCE, MAX_LOG_WHITE_BALANCE))
    wb = wb / float(np.exp(np.mean(np.log(wb))))
    # Real clear skies differ from any analytic model smoothly (aerosol layers, lens fall-off,
    # processing): a robust least-squares fit of a smooth log correction, with the outliers (cloud among
    # the candidates) trimmed twice.
    resid = (ratio - np.log(wb)).mean(axis=1)
    basis = shape_basis(th, ph, sun)
    centre = basis.mean(axis=0)
    keep = np.ones(resid.size, dtype=bool)
    coef = np.zeros(basis.shape[1])
    for _ in range(3):
        a = basis[keep] - centre
        coef, *_ = np.linalg.lstsq(a, resid[keep] - np.median(resid[keep]), rcond=None)
        err = resid - (basis - centre) @ coef
        mad = float(np.median(np.abs(err - np.median(err)))) or 1e-6
        keep = np.abs(err - np.median(err)) < 2.5 * 1.4826 * mad
    coef = np.clip(coef, -MAX_SHAPE, MAX_SHAPE)
    log_scale = best[1] + float(np.median(resid - basis @ coef))
    log_gain = 0.0
    if solid_angles is not None:
        # cos(theta) d(omega) at the fit's pixels, over those the smooth correction kept: cloud among the
        # clear pixels (a veil of cirrus called clear) is brighter than the sky, and a plain sum would
        # follow it.
        omega = np.broadcast_to(solid_angles, theta.shape)[np.unravel_index(idx, theta.shape)]
        weights = omega * np.cos(th) * (th < np.pi / 2) * keep
        log_gain = _irradiance_log_gain(
            weights, np.exp(obs) @ LUMA, (model * wb) @ LUMA * np.exp(basis @ coef + log_scale)
        )
    return ClearSkyFit(
        best[0],
        float(np.exp(log_scale + log_gain)),
        best[2],
        int(idx.size),
        False,
        elevation,
        white_balance=(float(wb[0]), float(wb[1]), float(wb[2])),
        shape=tuple(float(c) for c in coef),
        irradiance_gain=float(np.exp(log_gain)),
    )


def _irradiance_log_gain(weights: np.ndarray, observed: np.ndarray, fitted: np.ndarray) -> float:
    """The log gain on the fitted luminances that gives the clear pixels' horizontal irradiance (each
    pixel's L cos(theta) d(omega), ``weights`` = cos(theta) d(omega)) its observed value; 0 where either
    sum is not positive. The median log ratio that sets the scale passes through the typical pixel; a fit
    a little too bright on the sun's side, where the sky is brightest, then adds light that the
    irradiance counts several times over."""
    num, den = float(weights @ observed), float(weights @ fitted)
    return float(np.log(num / den)) if num > 0 and den > 0 else 0.0


class FittedSky:
    """A :class:`ClearSkyFit` as a sky model of whole directions, for the renderers: the clear sky behind
    the clouds in the image's units and colour balance, and Hosek-Wilkie's sun times the fitted scale."""

    name = "fitted-hosek"
    units = "the image's units (Hosek-Wilkie linear sRGB times the fitted scale and colour gains)"

    def __init__(
        self, fit: ClearSkyFit, sun: SunPosition, sun_colour: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ) -> None:
        """``sun_colour``: per-channel gains on the sunlight alone, of unit luminance (its colour as the
        clouds show it; the clear pixels cannot tell it, so ``reconstruct-clouds`` measures it)."""
        self.fit = fit
        self.sun = sun
        self.sun_colour = sun_colour
        self.turbidity = float(fit.turbidity)
        self.albedo = ALBEDO
        self.solar_scale = float(fit.scale)

    def params(self) -> dict[str, Any]:
        return {"model": self.name, **self.fit.describe(), "sun_colour": list(self.sun_colour)}

    def radiance_directions(self, view: np.ndarray, sun_dir: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The fitted sky towards ``view`` (N, 3) with the sun towards ``sun_dir``: the fit's own sun, or
        another one (the fitted turbidity, scale and colour gains under a moved sun)."""
        theta, phi = angles_from_direction(np.asarray(view, dtype=np.float64))
        rgb = model_radiance(self.fit, self._sun_towards(sun_dir), np.minimum(theta, np.pi / 2), phi)
        if out is not None:
            out[...] = rgb
            return out
        return rgb.astype(np.float32)

    def _sun_towards(self, sun_dir: np.ndarray) -> SunPosition:
        d = np.asarray(sun_dir, dtype=np.float64).reshape(3)
        if np.allclose(d, self.sun.direction, atol=1e-9):
            return self.sun
        theta, phi = angles_from_direction(d)
        return sun_from_angles(90.0 - float(np.degrees(theta)), float(np.degrees(phi)))

    def sun_irradiance(self) -> np.ndarray | None:
        """The direct normal irradiance (3,) of the sun in the image's units, None below the horizon."""
        if self.sun.elevation_deg <= 0.0:
            return None
        e = disc_samples(self.sun.direction, self.turbidity, self.solar_scale, n_rings=16).irradiance
        return np.asarray(e, dtype=np.float64) * np.asarray(self.fit.white_balance) * np.asarray(self.sun_colour)
