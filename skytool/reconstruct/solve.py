"""The per-pixel solve: the renderer on the work grid, response curves and the density solve."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_dilation, distance_transform_edt, gaussian_filter

from skytool.clouds.types import CLEAR
from skytool.clouds.volume import CloudVolume
from skytool.geometry.sun import SunPosition
from skytool.reconstruct.quality import CAMERA_HEIGHT_M
from skytool.reconstruct.target import WorkTarget
from skytool.render.cloudy import sky_table
from skytool.render.envmap import render_sky
from skytool.render.volume.render import SKY_TABLE_WIDTH, CloudSettings, render_clouds
from skytool.sky.colour import LUMA
from skytool.sky.skyfit import FittedSky


def traced_pixels(work: WorkTarget) -> np.ndarray:
    """The work pixels a render traces: the cloud pixels and a ring of clear ones around them (the
    volume's blur reaches there)."""
    return np.asarray(binary_dilation(work.cloud, iterations=2) & work.valid)


class Renderer:
    """Path-traces a volume from the camera onto the work grid, lit by the fitted sky and sun, with the
    air in front of the clouds (``aerial``, :mod:`skytool.render.volume.aerial`) or without."""

    def __init__(self, work: WorkTarget, sky: FittedSky, sun: SunPosition, aerial: bool = True) -> None:
        self.work, self.sky, self.sun, self.aerial = work, sky, sun, aerial
        self.fitted, self.cast = backdrop(work, sky, sun)
        self.clear = self.fitted * self.cast
        # The air in front of a cloud shines as the capture's clear sky nearby (never brighter than the
        # fit); without the air (``aerial`` off) there is nothing to give it to.
        self.air_gain = air_gain(work, self.fitted) if aerial else None
        # (float32, as the renderer takes it: no copy at each of the solve's renders)
        self.air = None if self.air_gain is None else (self.clear * self.air_gain[..., None]).astype(np.float32)
        self.table = sky_table(sky, sun, SKY_TABLE_WIDTH)
        self.dni = sky.sun_irradiance()
        self.only = traced_pixels(work)

    def render(self, volumes: list[CloudVolume], spp: int, seed: int, sunlight: bool = True) -> np.ndarray:
        """The work grid with the clouds; without ``sunlight``, lit by the sky alone."""
        return self.render_with_transmittance(volumes, spp, seed, sunlight)[0]

    def render_with_transmittance(
        self, volumes: list[CloudVolume], spp: int, seed: int, sunlight: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`render`, and the primary rays' transmittance (H, W) (1 where nothing is traced)."""
        if all(v.is_empty() for v in volumes):
            return np.array(self.clear, dtype=np.float64), np.ones(self.clear.shape[:2], dtype=np.float32)
        settings = CloudSettings(spp=spp, seed=seed, camera_height=CAMERA_HEIGHT_M, aerial=self.aerial)
        out = render_clouds(
            self.clear, self.work.projection, volumes, self.table, self.sun, self.dni if sunlight else None,
            self.sky.turbidity, 0.0, settings, only=self.only, air=self.air,
        )  # fmt: skip
        return out.pixels.astype(np.float64), out.transmittance


def _bracket(levels: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each log-density ``u``, the level below it and its weight towards the next (clipped)."""
    k = np.clip(np.searchsorted(levels, u) - 1, 0, levels.size - 2)
    return k, np.clip((u - levels[k]) / (levels[k + 1] - levels[k]), 0.0, 1.0)


def curve_at(levels: np.ndarray, curves: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Each pixel's response curve (levels, N), interpolated in log luminance, at its log-density ``u``."""
    k, w = _bracket(levels, u)
    cols = np.arange(u.size)
    lo, hi = np.log(curves[k, cols]), np.log(curves[k + 1, cols])
    return np.exp(lo + w * (hi - lo))


#: A response is kept at least this share of its brightest level (see :func:`floor_curves`).
CURVE_FLOOR = 1e-3


def floor_curves(curves: np.ndarray) -> np.ndarray:
    """Each pixel's response (levels, N), kept at least ``CURVE_FLOOR`` of its own maximum, so that
    it can be interpolated in log luminance.

    A slab many times denser than the type's typical cloud renders black (no path escapes within the
    renderer's bounces), and its log is -inf. The curves used to be replaced by a least-squares
    quadratic in log luminance, through ``log(1e-12)`` at those levels: the zeros decided the fit, and
    the curve came out 5-15 times too bright at the levels that the targets need. The responses are
    already smoothed over each pixel's cloud neighbours, so they are interpolated as they are."""
    return np.maximum(curves, CURVE_FLOOR * curves.max(axis=0, keepdims=True) + 1e-12)


#: Gaussian sigma [work px] of the smoothing behind the error that picks the best volume so far.
CHECK_SMOOTH_PX = 3.0
#: Candidate log-densities of the per-pixel solve, and the pull towards the type's typical density.
SOLVE_STEPS = 81
SOLVE_PRIOR = 0.005
#: Weight of the colour term of the solve, per unit of log(blue / red), against log luminance, and
#: the colour distance beyond which it no longer grows (a pixel with a channel at 0 has a log ratio of
#: +-20; the branches of a cloud differ by about 0.8).
CHROMA_WEIGHT = 1.0
CHROMA_CAP = 1.0
#: The colour cast (log blue/red) between a type's rendered and captured clouds up to which the colour
#: term keeps its full weight; beyond it the weight falls as this over the cast (:func:`solve_densities`).
CHROMA_TRUST = 0.05


def chroma(rgb: np.ndarray) -> np.ndarray:
    """log(blue / red) of ``rgb`` (..., 3): the sky's blue against the clouds' white."""
    return np.log(np.maximum(rgb[..., 2], 1e-9) / np.maximum(rgb[..., 0], 1e-9))


def _interp_levels(levels: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """``values`` (levels, N), linearly interpolated at each log-density of ``grid``: (grid, N)."""
    k, w = _bracket(levels, grid)
    return values[k] + w[:, None] * (values[k + 1] - values[k])


def solve_densities(
    levels: np.ndarray,
    curves: np.ndarray,
    target: np.ndarray,
    correction: np.ndarray,
    colour: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Per pixel, the log-density whose (corrected) response comes closest to the target luminance in
    log terms, with a weak pull towards 0 (the typical density) where the response is flat.

    ``colour`` = (chroma curves (levels, N), target chroma (N,), group of each pixel (N,)) adds the
    colour's distance. A cloud's luminance does not tell thin from thick: a thin one lets the sky
    through and a thick one shades its base, and both can match the target. Its colour does: a thin
    cloud is blue with the sky behind it, a thick one white (synthetic cumulus: log(B/R) 0.68 where the
    original passes more than half the sky, -0.08 where it is opaque; the luminance matched at both
    ends of the curve). The renderer's cloud colour need not be the camera's, so each group's (type's)
    median offset between the target and the luminance-only solution's colour is taken out first:
    the colour picks between densities, it does not recolour the clouds. The colour of the sky behind
    a thin cloud is the capture's (:func:`clear_render`), or a sky whiter than the fit's reads as
    thick cloud.

    A large cast says that the renderer's clouds are not the camera's in colour, and then the colour
    tells thin from thick less well: Kloofendal's cumulus is 0.17 bluer than the renderer's, and its
    thin cloud overhead is whiter than the renderer's thin cloud at the same luminance (ln B/R 1.71
    against about 1.9), so the colour read it as thick cloud, 11 % too bright. Each group's colour
    weight is CHROMA_WEIGHT times min(1, CHROMA_TRUST / |cast|). The synthetic scenes' casts are at
    most 0.047, so their solve keeps the full weight; Kloofendal's cumulus takes 0.29."""
    grid = np.linspace(levels[0], levels[-1], SOLVE_STEPS)
    log_t = np.log(np.maximum(target, 1e-9))
    scaled = curves * correction
    cost = np.abs(_interp_levels(levels, np.log(scaled), grid) - log_t)  # log of curve_at at each step
    cost += (SOLVE_PRIOR * grid * grid)[:, None]
    if colour is not None and target.size:
        curve_chroma, target_chroma, groups = colour
        at = _interp_levels(levels, curve_chroma, grid)
        offset = target_chroma - at[np.argmin(cost, axis=0), np.arange(target.size)]
        weight = np.empty(target.size)
        for g in np.unique(groups):
            mine = groups == g
            cast = float(np.median(offset[mine]))
            offset[mine] = cast
            weight[mine] = CHROMA_WEIGHT * min(1.0, CHROMA_TRUST / max(abs(cast), 1e-12))
        cost += weight * np.minimum(np.abs(at - (target_chroma - offset)), CHROMA_CAP)
    return grid[np.argmin(cost, axis=0)]


#: Gaussian sigma [deg] over which the capture's clear pixels give their colour to the sky behind the
#: clouds (:func:`sky_cast`), the ring of clear pixels [work px] left out beside each cloud, and the
#: largest colour change a pixel may ask for, per channel in log terms.
SKY_CAST_SIGMA_DEG = 5.0
SKY_CAST_RING_PX = 2
SKY_CAST_LIMIT = 1.0


def sky_cast(work: WorkTarget, fitted: np.ndarray) -> np.ndarray:
    """Per-pixel gains (H, W, 3) that give the fitted clear sky ``fitted`` the colour the capture's own
    clear sky shows nearby, and keep each pixel's luminance.

    The sky fit's colour is one gain per channel over the whole dome, and a real sky's colour varies
    more than the model's: Kloofendal's clear sky is 0.3-0.5 whiter (ln B/R) than the fit within 40
    deg of the sun and 0.3 bluer opposite it. A thin cloud shows the sky behind it, so the renderer
    showed it in the fit's colour, and the colour term of the solve then read the capture's whiter
    thin clouds as thick ones (30 % too bright). The log ratio of the capture's clear pixels to the fit,
    less its luminance, is spread over the sky by :func:`_from_clear_sky` with a Gaussian of
    ``SKY_CAST_SIGMA_DEG``. Without clear pixels the fit is kept. Only the colour changes: the
    luminance, and so the irradiance, is the fit's."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.log(np.maximum(work.rgb, 1e-9) / np.maximum(fitted, 1e-9))
    ratio = np.clip(np.nan_to_num(ratio - _log_luminance_ratio(work, fitted)[..., None]), -SKY_CAST_LIMIT,
                    SKY_CAST_LIMIT)  # fmt: skip
    sigma = SKY_CAST_SIGMA_DEG / (360.0 / work.projection.width)
    field = _from_clear_sky(work, ratio, (sigma, sigma))
    if field is None:
        return np.ones(fitted.shape)
    gain = np.exp(field)
    luminance = fitted @ LUMA
    return gain * (luminance / np.maximum((fitted * gain) @ LUMA, 1e-30))[..., None]


def _log_luminance_ratio(work: WorkTarget, fitted: np.ndarray) -> np.ndarray:
    """ln(capture / fit) of each pixel's luminance (H, W); NaN where the capture holds one."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(np.log(np.maximum(work.rgb @ LUMA, 1e-9) / np.maximum(fitted @ LUMA, 1e-9)))


def _from_clear_sky(work: WorkTarget, values: np.ndarray, sigma_px: tuple[float, float]) -> np.ndarray | None:
    """``values`` (H, W) or (H, W, 3) of the capture's clear pixels not within ``SKY_CAST_RING_PX`` of
    a cloud (those hold the cloud's light), given to every pixel from the nearest of them (inside a
    large cloud too) and smoothed over the sky by a Gaussian of ``sigma_px`` (zenith, azimuth; wrapping
    in azimuth); None where the capture has no such pixel."""
    clear = work.valid & (work.labels == CLEAR) & ~binary_dilation(work.cloud, iterations=SKY_CAST_RING_PX)
    if not clear.any():
        return None
    _, (iy, ix) = distance_transform_edt(~clear, return_indices=True)
    sky = work.theta < np.pi / 2
    stacked = values if values.ndim == 3 else values[..., None]
    den = gaussian_filter(sky.astype(np.float64), sigma_px, mode=("nearest", "wrap"))
    num = gaussian_filter(np.where(sky[..., None], stacked[iy, ix], 0.0), (*sigma_px, 0.0),
                          mode=("nearest", "wrap", "nearest"))  # fmt: skip
    out = num / np.maximum(den, 1e-12)[..., None]
    return out if values.ndim == 3 else out[..., 0]


#: Gaussian sigmas [deg] in zenith and in azimuth over which the capture's clear sky gives its
#: luminance to the air in front of the clouds (:func:`air_gain`), and the largest gain.
AIR_SIGMA_ZENITH_DEG = 1.5
AIR_SIGMA_AZIMUTH_DEG = 5.0
AIR_MAX_GAIN = 1.0


def air_gain(work: WorkTarget, fitted: np.ndarray) -> np.ndarray:
    """Per-pixel luminance gains (H, W) that take the fitted clear sky ``fitted`` to the capture's
    clear sky nearby, at most ``AIR_MAX_GAIN``: the air light in front of a cloud is that sky's share
    of it (:mod:`skytool.render.volume.aerial`).

    The air light in front of a distant cloud is nearly the whole clear sky of its direction, and the
    sky fit is a smooth model of the dome. Near a low sun it is not the capture's sky: wasteland's
    clear sky in the last 5 deg above the horizon, by the sun at 7.7 deg, is 0.5-1.0 (ln) dimmer than
    the fit, and 4 deg higher it agrees within 0.1. The clouds there rendered as bright as the fit's
    horizon, twice the capture's. So the capture's clear pixels give their luminance ratio to the fit,
    as :func:`sky_cast` gives their colour, over a narrow zenith (the horizon band changes within a
    few degrees) and a wider azimuth. A clear pixel brighter than the fit is not taken as brighter
    air: beside a cloud it holds the cloud's light scattered by the haze, not the air in front of the
    cloud (Kloofendal, whose clear sky beside its clouds is about 8 % brighter than the fit, read 15.2 %
    at 4 deg with such gains and 14.3 % without them). The clear sky itself, and the sky seen
    through a cloud, stay the fit's luminance."""
    luma = np.clip(np.nan_to_num(_log_luminance_ratio(work, fitted)), -SKY_CAST_LIMIT, SKY_CAST_LIMIT)
    px = 360.0 / work.projection.width
    field = _from_clear_sky(work, luma, (AIR_SIGMA_ZENITH_DEG / px, AIR_SIGMA_AZIMUTH_DEG / px))
    if field is None:
        return np.ones(fitted.shape[:2])
    return np.asarray(np.minimum(np.exp(field), AIR_MAX_GAIN))


def backdrop(work: WorkTarget, sky: FittedSky, sun: SunPosition) -> tuple[np.ndarray, np.ndarray]:
    """The fitted clear sky on the work grid (without the disc), and its :func:`sky_cast` gains."""
    fitted = np.asarray(render_sky(sky, work.projection, sun, sun_disk=False).pixels, dtype=np.float64)
    return fitted, sky_cast(work, fitted)


def clear_render(work: WorkTarget, sky: FittedSky, sun: SunPosition) -> np.ndarray:
    """The sky behind the clouds on the work grid: the fitted clear sky in the colour of the capture's
    clear sky nearby (:func:`sky_cast`)."""
    fitted, gain = backdrop(work, sky, sun)
    return fitted * gain


def describe_cast(work: WorkTarget, fitted: np.ndarray, gain: np.ndarray) -> dict[str, object]:
    """The summary's account of :func:`sky_cast`: how far it moved the sky's colour behind the clouds
    (``work`` has cloud pixels: a reconstruction without them renders nothing)."""
    shift = (chroma(fitted * gain) - chroma(fitted))[work.cloud]
    return {
        "source": "the capture's clear pixels nearby (not those beside a cloud), smoothed",
        "sigma_deg": SKY_CAST_SIGMA_DEG,
        "ring_px": SKY_CAST_RING_PX,
        "ln_blue_red_shift_behind_clouds": [round(float(v), 4) for v in np.percentile(shift, [5, 50, 95])],
        "definition": "the fitted clear sky behind the clouds takes the colour of the capture's clear sky "
        "nearby, at its own luminance; shift: 5th, 50th and 95th percentile over the cloud pixels",
    }


def describe_air(work: WorkTarget, gain: np.ndarray | None) -> dict[str, object]:
    """The summary's account of :func:`air_gain`: how far it moved the air light in front of the clouds
    (``gain`` None: the renders have no air in front of the clouds)."""
    if gain is None:
        return {"source": "none: the renders have no air in front of the clouds (aerial_perspective off)"}
    return {
        "source": "the capture's clear pixels nearby (not those beside a cloud), smoothed; never above the fit",
        "sigma_deg": {"zenith": AIR_SIGMA_ZENITH_DEG, "azimuth": AIR_SIGMA_AZIMUTH_DEG},
        "max_gain": AIR_MAX_GAIN,
        "luminance_gain_on_cloud_pixels": [round(float(v), 4) for v in np.percentile(gain[work.cloud], [5, 50, 95])],
        "definition": "the air in front of a cloud holds its share of the fitted clear sky times this gain "
        "(the capture's clear sky nearby over the fit, in luminance, at most max_gain); 5th, 50th and "
        "95th percentile over the cloud pixels",
    }
