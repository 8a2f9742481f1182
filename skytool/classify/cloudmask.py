"""Cloud or sky: the per-pixel decision that comes before the cloud type.

``nbr``
    The normalised blue-red ratio (B - R) / (B + R) of every pixel in linear RGB against one global
    threshold (0.30): the simplest method in the literature, and the baseline the bench measures
    every other method against. The sun and its glare read as cloud (they are white).
``threshold``
    The same decision, except in the sun's glare and bloom (the glare mask, and white clipped regions
    wholly within ``BLOOM_MAX_DEG`` of the sun or holding it): each such region takes the majority decision of the
    sky in a ring around it, so that a clipped sun in a clear sky is sky.
``adaptive``
    ``b = ln(B/R)`` against a clear-sky surface that each image sets for itself: smooth in the zenith
    angle and the angle to the sun (so it takes in the aureole, the glare and the whiter horizon), fitted
    by trimmed least squares to all but the least blue pixels. Cloud is less blue than the surface at its
    direction by ``CLOUD_CONTRAST`` or more (twice that in the haze band, ``HAZE_BAND_DEG`` above the
    horizon). A white balance or a colour cast shifts the surface and the
    cloud together, so the decision follows it where one global threshold cannot. In an 8-bit frame,
    cloud is also what is ``DARK_CONTRAST`` darker in its blue channel (ln B) than a clear-sky surface of
    the same terms, fitted to the pixels the colour calls clear: grey cloud lit by the blue sky is nearly
    as blue as the sky, and it loses most of the light where the sky has most, in the blue; such cloud
    is typed as water (thick). The two cues add: a pixel part of the way to
    cloud by each, the two parts making one, is cloud (a thin grey veil); brightness in ln L adds too,
    at less weight (``BRIGHT_CONTRAST``: a sunlit rim nearly as blue as the sky). A surface
    that is nowhere blue (and nearly one colour) was fitted to an overcast sky, and then the baseline's
    global threshold decides. Clipped white regions near the sun or holding it are its bloom (as in
    ``threshold``).
``kmeans``
    The thesis' one-stage classifier: the nearest representative feature vector decides cloud or sky
    and the type together.
``auto`` (the default)
    ``adaptive`` for an 8-bit frame. For HDR, ``kmeans`` where the fitted Hosek-Wilkie clear sky
    explains the sky that it calls clear (the spread of ln(B/R) observed over fitted at most
    ``AUTO_MAX_HOSEK_RESIDUAL``, or under ``AUTO_MIN_CLEAR_SHARE`` of the sky clear), else ``adaptive``:
    the classifier's features are ratios to that fitted sky, and they mislead it where the sky is not
    one (a real capture's haze, colour processing or aureole). On HDR the classifier keeps its held-out
    goals on skytool's renders (all 50 stay ``kmeans``), and the four CC0 captures go to ``adaptive``
    (``skytool bench classify --captures``; figures in docs/results.md).

Every method but ``kmeans`` decides each input pixel at the input's resolution and is invariant to the
exposure (a ratio of channels); the k-means classifier then names the type of the cloud pixels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

from skytool.classify.rim import edge_rings, rim_from_inside, union
from skytool.classify.sunzone import bloom, flare_ghost
from skytool.errors import ParameterError
from skytool.photo.box import masked_mean3
from skytool.photo.channels import channel_max, channel_min
from skytool.photo.guided import guided_mean
from skytool.photo.image import SkyImage, angle_to_sun, luminance
from skytool.photo.work import WorkImage, grid_index, to_work

METHODS = ("auto", "threshold", "nbr", "adaptive", "kmeans")
DEFAULT_METHOD = "auto"
#: The baseline's threshold on (B - R) / (B + R) in linear RGB, and the same on ln(B/R).
NBR_THRESHOLD = 0.30
LBR_THRESHOLD = float(2.0 * np.arctanh(NBR_THRESHOLD))
#: ln(B/R) reads no bluer than this (B/R = 20). Kloofendal's clear sky, the bluest of the CC0 captures
#: and their camera frames, reaches 2.8-3.0 (its 95th-99th percentiles); in evening road's the red channel
#: is zero (the capture's colour conversion clipped it), and ln(B/R) there measured the floor, 4-8, not
#: the sky. The clear-sky surface fitted to those numbers ran 4-5 above every cloud and curved through
#: the cloudlets near the horizon. Measured on the 36 frames of ``bench classify --captures`` (the frames
#: it is reported on): evening road 79.3 -> 91.7 % cloud-vs-sky, the other three unchanged (ceilings of
#: 2.5, 3.5, 4 and 5: 92.4, 93.4, 92.7, 89.9 % over the 36, against 93.4 % at 3; 2.5 cuts Kloofendal's sky).
LBR_CEILING = 3.0
#: Pixels this far below the clear-sky surface (in robust sigmas, at least ``MIN_SIGMA``) are out of
#: its fit.
TRIM_SIGMAS = 2.5
MIN_SIGMA = 0.03
#: Cloud is less blue (ln B/R) than the clear-sky surface at its direction by at least this much: the
#: median of the contrasts chosen by eye when the four CC0 captures were labelled (0.18-0.30).
CLOUD_CONTRAST = 0.2
#: Within this elevation [deg] of the horizon (an air mass over 14: the haze band), cloud is less blue
#: than the surface by this many times ``CLOUD_CONTRAST``. Measured on the 4 CC0 captures and their 32
#: camera frames (``bench classify --captures``; none else has real labels, so it is tuned on the frames it
#: is reported on): mean cloud-vs-sky 89.53 -> 89.83 %, frames at 95 % 7 -> 10 of 36, rustig koppie's
#: cloud 4.1 -> 2.3 % (its labels: 2.0 %; their labeller used the same rule on that capture alone),
#: evening road 82.8 -> 82.6 %. Bands of 3 and 6 deg gave 89.77 and 89.84 %, 9 frames at 95 % each.
HAZE_BAND_DEG = 4.0
HAZE_CONTRAST_FACTOR = 2.0
#: ... or darker in the blue channel (ln B) than a clear-sky surface by at least this much (a third
#: darker): evening road's missed cloud bases were only 3 % darker in ln L than the clear sky, and
#: greener. Chosen on cameras 0-3 of the four CC0 captures among ln L at 0.25 / 0.3 (before) / 0.4 and
#: ln B at 0.3-0.6, measured on cameras 4-7 and 8-39, none of the choice (docs/results.md). The two cues
#: add, and the sun's halo keeps what this cue finds.
DARK_CONTRAST = 0.4
#: ... but a patch that only the darker cue finds, smaller than this share of the sky and touching no
#: other cloud, is sky: a clear sky's brightness has structure that a smooth surface does not follow,
#: and there the cue finds specks. Chosen on cameras 0-3 among 0.0005 / 0.001 / 0.002 (94.40 % each,
#: 94.29 % without), measured on cameras 4-7 and 8-39 (docs/results.md).
DARK_SPECK_SHARE = 0.001
#: ... and brighter: a pixel part of the way to cloud by its colour and brighter than the luminance
#: surface counts its brightness (ln L over the surface) as a share of this towards cloud (a factor of
#: e is a whole cue; the darker cue's 0.4 is a third darker). The sky is often brighter than a smooth
#: surface (haze, the aureole), so brightness counts for less than darkness. Chosen on cameras 0-3 of
#: the four CC0 captures among 0.15 / 0.3 / 0.6 / 1.0 / 1.5 (93.96 % without; 91.44 / 93.49 / 94.07 /
#: 94.15 / 94.13 %), measured on cameras 4-7 (none of the choice): Kloofendal 95.17 -> 95.59 %,
#: wasteland 90.60 -> 91.03, evening road 93.07 -> 93.04, rustig koppie 97.18 -> 97.07 (docs/results.md).
#: Not in the sun's halo, where glare brightens and whitens the sky (the bloom's rule decides there).
BRIGHT_CONTRAST = 1.0
#: An image shows cloud and sky when at least this fraction of its sky lies below the threshold.
MIN_SHARE = 0.002
#: The fit of the clear-sky surface starts from the pixels above this quantile of ln(B/R).
START_QUANTILE = 0.3
#: A fitted surface that is nowhere bluer than this (ln B/R at its 95th percentile; a grey overcast
#: sits near 0 give or take a white balance's 0.2, a clear sky's zenith at 0.6 or more) was fitted to
#: cloud.
OVERCAST_LBR = 0.35
#: ... unless its colour runs over more than this (ln B/R, 5th to 95th percentile over the sky): a grey
#: overcast is nearly one colour, a clear sky with the sun low runs from red near the sun to blue
#: opposite it (measured on renders: a clear sunrise at 0.7 deg spans 1.7-1.8, overcast 0.2-0.4).
OVERCAST_MAX_RANGE = 1.0


#: ``auto`` on HDR: the fitted clear sky explains the image when the spread (median absolute deviation)
#: of ln(B/R) observed over fitted, on the pixels the classifier calls clear, is at most this; measured:
#: under 0.035 on the 50 held-out renders with at least a fifth of the sky clear, 0.16-1.4 on the four
#: CC0 captures.
AUTO_MAX_HOSEK_RESIDUAL = 0.08
#: ... and a sky less than this share clear stays with the classifier (too little clear sky to judge
#: the fit by, and an overcast sky has no clear-sky reference of its own).
AUTO_MIN_CLEAR_SHARE = 0.2


def check_method(method: str) -> str:
    if method not in METHODS:
        raise ParameterError("method", f"must be one of {', '.join(METHODS)}, got {method!r}")
    return method


def resolve_method(method: str, image: SkyImage) -> str:
    """``auto``: ``adaptive`` for an 8-bit frame, ``kmeans`` for HDR (see the module docstring)."""
    check_method(method)
    if method != "auto":
        return method
    return "adaptive" if image.low_dynamic_range else "kmeans"


def log_blue_red(rgb: np.ndarray) -> np.ndarray:
    """ln(B/R) of (..., 3) linear RGB, with a floor for black pixels (which read as neutral), at most
    ``LBR_CEILING`` (and at least its negative)."""
    r = np.asarray(rgb[..., 0], dtype=np.float32)
    b = np.asarray(rgb[..., 2], dtype=np.float32)
    lit = rgb[..., 1][rgb[..., 1] > 0]
    typical = float(np.median(lit[:: max(1, lit.size // 20000)])) if lit.size else 1.0
    eps = np.float32(max(typical, 1e-30) * 1e-3)
    out = np.log((b + eps) / (r + eps))
    return np.clip(out, np.float32(-LBR_CEILING), np.float32(LBR_CEILING), out=out)


def basis(theta: np.ndarray, gamma: np.ndarray | None) -> np.ndarray:
    """(..., K) smooth functions of the zenith angle (and of the angle to the sun, where known)."""
    ct = np.cos(theta).astype(np.float32)
    cols = [np.ones_like(ct), ct, ct * ct, 1.0 / (ct + np.float32(0.05))]
    if gamma is not None:
        g = gamma.astype(np.float32)
        cols += [np.exp(-g / np.float32(0.15)), np.exp(-g / np.float32(0.5)), np.cos(g)]
    return np.stack(cols, axis=-1)


@dataclass
class Decision:
    """The threshold field on the working grid, and what the summary reports of it."""

    threshold: np.ndarray  # (S, S) float32, ln(B/R); cloud below it
    clear_level: np.ndarray  # (S, S) float32, the clear-sky surface
    cloud_level: float
    populations: str  # "both", "sky" or "cloud"
    notes: list[str] = field(default_factory=list)
    #: (H, W) bool: the input pixels that are cloud by the luminance cue alone (darker than clear sky).
    dark: np.ndarray | None = None
    #: (H, W) bool: the input pixels brighter than the clear-sky luminance surface (8-bit frames).
    brighter: np.ndarray | None = None

    def describe(self) -> dict[str, Any]:
        return {
            "populations": self.populations,
            "cloud_level_ln_b_over_r": round(self.cloud_level, 4),
            "clear_level_ln_b_over_r": [round(float(v), 4) for v in np.quantile(self.clear_level, [0.05, 0.5, 0.95])],
            "notes": list(self.notes),
        }


def least_squares(a_t: np.ndarray, b: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """argmin |a x - b| over the ``rows`` (N,) bool of a tall float64 ``a`` given transposed, (K, N),
    through the K x K normal equations: for the smooth surfaces here (K <= 7, condition numbers of
    order 100) as exact as an SVD of ``a[rows]``, and a few times faster (singular values below 1e-12
    of the largest of the normal matrix are cut); the rows are weighted 0 or 1, not gathered."""
    weighted = a_t * rows
    return np.linalg.lstsq(weighted @ a_t.T, weighted @ b, rcond=1e-12)[0]


def fit_clear_surface(b: np.ndarray, design: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Trimmed least squares of ``b`` (N,) on ``design`` (N, K), from the rows ``start``: each round
    drops the rows far below the surface (cloud). Returns the coefficients, the robust sigma of the
    kept rows and the kept rows."""
    keep = start.copy()
    coef = np.zeros(design.shape[1], dtype=np.float64)
    sigma = MIN_SIGMA
    design_t, b64 = np.ascontiguousarray(design.T, dtype=np.float64), b.astype(np.float64)
    for _ in range(8):
        if np.count_nonzero(keep) < design.shape[1] * 4:
            break
        coef = least_squares(design_t, b64, keep)
        resid = b - (design @ coef).astype(np.float32)
        sigma = max(1.4826 * float(np.median(np.abs(resid[keep]))), MIN_SIGMA)
        new = resid > -TRIM_SIGMAS * sigma
        if np.array_equal(new, keep):
            break
        keep = new
    return coef, sigma, keep


def decide(
    b: np.ndarray, valid: np.ndarray, theta: np.ndarray, gamma: np.ndarray | None, clipped: np.ndarray
) -> Decision:
    """The ``adaptive`` threshold field for the working-grid colour ``b`` (see the module docstring)."""
    notes: list[str] = []
    usable = valid & ~clipped
    if np.count_nonzero(usable) < 64:
        usable = valid
    design = basis(theta, gamma)
    rows = design[usable]
    values = b[usable]
    # Start from all but the least blue 30 %, so that cloud over most of the sky still leaves the fit
    # the clear sky that shows; the trimmed fit then drops what lies well below the surface.
    start = values >= np.quantile(values, START_QUANTILE)
    coef, _, _ = fit_clear_surface(values, rows, start)
    clear = (design @ coef).astype(np.float32)
    # No further than the fit saw: where no usable pixel lies (a clipped region around the sun), the
    # sun's terms would extrapolate the surface far off.
    clear = np.clip(clear, clear[usable].min(), clear[usable].max())
    low, bluest = (float(v) for v in np.quantile(clear[usable], [0.05, 0.95]))
    notes.append(f"surface ln(B/R) {low:.3f} to {bluest:.3f}")
    if bluest < OVERCAST_LBR and bluest - low <= OVERCAST_MAX_RANGE:
        # Nowhere blue, even where the surface is bluest: it was fitted to cloud (an overcast sky), and
        # says nothing about the sky. The baseline's absolute rule decides.
        notes.append(f"no blue sky: the surface peaks at ln(B/R) {bluest:.3f} < {OVERCAST_LBR}; global threshold")
        return Decision(np.full_like(clear, np.float32(LBR_THRESHOLD)), clear, bluest, "cloud", notes)
    # The haze of the last few degrees above the horizon whitens the clear sky faster than the smooth
    # surface can follow (and the trimmed fit drops those pixels): there cloud must be twice as far off.
    near_horizon = (0.5 * np.pi - theta) < np.float32(np.radians(HAZE_BAND_DEG))
    contrast = np.where(near_horizon, np.float32(HAZE_CONTRAST_FACTOR * CLOUD_CONTRAST), np.float32(CLOUD_CONTRAST))
    threshold = clear - contrast
    below = values < threshold[usable]
    cloud_level = float(np.median(values[below])) if np.count_nonzero(below) >= 32 else bluest - CLOUD_CONTRAST
    populations = "both" if float(np.mean(below)) >= MIN_SHARE else "sky"
    return Decision(threshold.astype(np.float32), clear, cloud_level, populations, notes)


#: The pixels nearest an 8-bit frame's lens circle (or an obstruction) whose colour its edge spoils,
#: decided from the inside: chosen among 1, 3, 5, 8 and 12 on the 32 camera frames of the CC0 captures
#: (89.99, 90.10, 90.17, 90.22 and 90.01 % cloud-vs-sky, with the circle's edge alone), the narrower of
#: the two best.
EDGE_PX = 5
#: An 8-bit frame's ln(B/R) is smoothed in windows of this radius by a guided filter whose guide is
#: ln L (skytool.photo.guided), in place of the 3x3 mean: JPEG keeps the colour at half resolution
#: in 8x8 blocks, the luminance at full, and the filter gives the colour back the luminance's edges
#: (a cloud's rim, a cloudlet). ``GUIDE_EPS`` is the variance of ln L below which a window counts as
#: flat: 0.01 in ln L (1 %). Chosen on cameras 0-3 of the four CC0 captures in ``bench classify
#: --captures`` (radius 2-4 by eps 3e-5 to 1e-2: the best, at radius 3, from 3e-5 to 1e-4, 93.64 ->
#: 93.96 %), measured on cameras 4-7 (none of the choice): evening road 92.28 -> 93.07 %, Kloofendal
#: 94.85 -> 95.17, rustig koppie 97.09 -> 97.18, wasteland 90.48 -> 90.60 (docs/results.md). The
#: frame without its JPEG gains more (evening road's cameras 92.2 -> 94.0 % with the 3x3 mean).
GUIDE_RADIUS_PX = 3
GUIDE_EPS = 1e-4
#: ... and the guide's floor (linear luminance), under an 8-bit frame's first code (3e-4).
GUIDE_FLOOR = 1e-4
#: The masks that the cloud/sky decision overrules: it labels clipped pixels and the sun's glare.
DECIDED_MASKS = ("saturated", "glare")


def cloud_mask(
    image: SkyImage, work_size: int, method: str, work: WorkImage | None = None
) -> tuple[np.ndarray, Decision | None, dict[str, float]]:
    """(H, W) bool: cloud, for every input pixel of the sky (masked ones are False), by ``method``
    (``work``: the image on the working grid with the sun's masks kept, where the caller has it)."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    sky = (image.theta < np.pi / 2) & ~image.masked_except(DECIDED_MASKS)
    saturated = image.masks.get("saturated", np.zeros(image.shape, dtype=bool)) & sky
    if method in ("nbr", "threshold"):
        r, b = image.pixels[..., 0], image.pixels[..., 2]
        nbr = (b - r) / np.maximum(b + r, np.float32(1e-30))
        out = sky & (nbr < NBR_THRESHOLD)
        if method == "threshold":
            sun_zone = (saturated | image.masks.get("glare", np.zeros(image.shape, dtype=bool))) & sky
            if sun_zone.any():
                out = bloom(out, sun_zone, sky, image)
        timings["cloud_mask"] = time.perf_counter() - t0
        return out, None, timings
    # White: every channel clipped (a clipped blue sky keeps its red, and its colour decides).
    clipped_in = saturated.copy()
    if clipped_in.any():
        level = float(channel_max(image.pixels[clipped_in]).min())
        clipped_in &= channel_min(image.pixels) >= np.float32(0.97 * level)
    # A light 3x3 mean (within the sky) against sensor noise, less the rings next to an 8-bit frame's
    # lens circle and obstructions, whose edges spoil the colour (see skytool.classify.rim). An 8-bit
    # frame's colour is smoothed by a guided filter instead (GUIDE_RADIUS_PX).
    circle = ~image.masks["outside"] & ~image.masks.get("obstructed", np.zeros(image.shape, dtype=bool))
    rings = edge_rings(circle, EDGE_PX) if image.low_dynamic_range and not circle.all() else []
    edge = union(rings, sky.shape)
    # An 8-bit frame's ln L: the guided filter's guide (floored at GUIDE_FLOOR) and the luminance cues.
    ln_l = _ln(luminance(image.pixels)) if image.low_dynamic_range else None
    if ln_l is not None:
        guide = np.maximum(ln_l, np.log(np.float32(GUIDE_FLOOR)))
        b_in = guided_mean(log_blue_red(image.pixels), guide, sky & ~edge, GUIDE_RADIUS_PX, GUIDE_EPS)
    else:
        b_in = masked_mean3(log_blue_red(image.pixels), sky & ~edge)
    if work is None:
        work = to_work(image, work_size, use=DECIDED_MASKS)
    valid = work.valid
    clip_work = grid_majority(work.back_index, clipped_in, work_size)
    if clipped_in.any():
        # A working grid finer than the input has pixels that no input pixel lands on: those are white
        # where the resampled colour is.
        clip_work |= channel_min(work.rgb) >= np.float32(0.97 * level)
    b_work = masked_mean3(log_blue_red(work.rgb), valid, outside=0.0)
    gamma = angle_to_sun(work.theta, work.phi, image.sun) if image.sun is not None else None
    dec = decide(b_work, valid, work.theta, gamma, clip_work & valid)
    # The smooth surfaces at every input pixel: from its nearest valid working pixel, filled out to the
    # rim (one distance transform for the threshold, the clear sky and the luminance).
    to_input = nearest_valid(valid).ravel()[grid_index(image, work_size)[0]]
    thr = dec.threshold.ravel()[to_input]
    cloud = sky & (b_in < thr)
    if dec.populations != "cloud" and ln_l is not None:
        # 8-bit frames only, for now: on the HDR captures the cues (ln L) find cloud too (evening road
        # 92.2 -> 94.8 %), but the reconstruction cannot yet fit the dark cloud they add beside wasteland's
        # low sun (at 4 deg 14.4 -> 18-34 %; docs/results.md). Not where a channel clipped. ``towards``:
        # how far each pixel is towards cloud by its colour (0 at the clear-sky surface, 1 at the threshold).
        clear_in = dec.clear_level.ravel()[to_input]
        towards = np.maximum((clear_in - b_in) / np.maximum(clear_in - thr, np.float32(1e-6)), np.float32(0.0))
        dark, bright = _luminance_cues(image, work, cloud, sky, gamma, dec, to_input, towards, ln_l)
        dec.dark = _without_lone_specks(dark & ~saturated & ~cloud, cloud | bright, sky)
        cloud |= dec.dark | (bright & ~saturated)
    if clipped_in.any():
        # White clipped pixels carry no colour: cloud, unless they are the sun's bloom.
        cloud = bloom(cloud | clipped_in, clipped_in, sky, image, halo=True)
        if dec.dark is not None:
            # The bloom's halo is glare, brighter than the sky beneath it, never darker: what the
            # luminance cue calls cloud there stays cloud (wasteland's grey cloud beside its low sun).
            cloud |= dec.dark & ~clipped_in
    # The lens's flare ghost of the sun: a glow that reads as cloud by its colour.
    cloud = flare_ghost(cloud, image, dec.brighter)
    cloud = rim_from_inside(cloud, sky, rings, edge)
    timings["cloud_mask"] = time.perf_counter() - t0
    return cloud, dec, timings


def _luminance_cues(
    image: SkyImage,
    work: Any,
    cloud: np.ndarray,
    sky: np.ndarray,
    gamma: np.ndarray | None,
    dec: Decision,
    to_input: np.ndarray,
    towards: np.ndarray,
    ln_l: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Two (H, W) bool masks, the darker cue's cloud and the brighter cue's, from clear-sky surfaces of ln B
    and ln L (the colour surface's smooth terms, fitted by trimmed least squares to the working pixels
    that the colour calls clear; ratios to the image's own sky, so the exposure does not enter).

    ``ln_l`` (H, W): the input's ln L. ``towards`` (H, W): how far each pixel lies towards cloud by its
    colour (0 at the clear-sky surface, 1 at the colour's threshold). Darker: cloud where its ln B's
    share of ``DARK_CONTRAST`` below the surface and its colour's share make 1 (grey cloud lit by the
    sky, nearly as blue as it; a thin grey veil). Brighter: a pixel part of the way by colour and
    brighter in ln L is cloud where the two shares (of ``BRIGHT_CONTRAST``) make 1 (a sunlit rim or
    veil); not where ``cloud`` is already."""
    contrasts = cue_contrasts(image, work, cloud, sky, gamma, to_input, ln_l)
    if contrasts is None:
        none = np.zeros(image.shape, dtype=bool)
        return none, none.copy()
    brighter, darker_in_blue = contrasts
    dec.brighter = sky & (brighter > 0.0)
    darker = darker_in_blue / np.float32(DARK_CONTRAST)
    dark = sky & ((darker >= 1.0) | ((darker > 0.0) & (darker + towards >= 1.0)))
    brightness = brighter / np.float32(BRIGHT_CONTRAST)
    bright = dec.brighter & (towards > 0.0) & (towards + brightness >= 1.0) & ~cloud
    dec.notes.append(
        f"darker than the clear sky by {DARK_CONTRAST} in ln B: {int(np.count_nonzero(dark & ~cloud))} more cloud "
        f"pixels; less blue and brighter: {int(np.count_nonzero(bright))}"
    )
    return dark, bright


def cue_contrasts(
    image: SkyImage,
    work: Any,
    cloud: np.ndarray,
    sky: np.ndarray,
    gamma: np.ndarray | None,
    to_input: np.ndarray,
    ln_l: np.ndarray,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(H, W) float32 twice: how much brighter each input pixel is in ln L (``ln_l``, 3x3 mean) than a
    clear-sky surface of ln L, and how much darker in ln B than one of ln B. The surfaces take the
    colour surface's smooth terms, fitted by trimmed least squares to the working pixels that input
    pixels land on and that ``cloud`` leaves clear. None where fewer than 256 are clear."""
    # (A grid finer than the input has pixels that no input pixel lands on.)
    clear = work.valid & grid_majority(work.back_index, sky & ~cloud, work.valid.shape[0])
    if np.count_nonzero(clear) < 256:
        return None
    design = basis(work.theta, gamma)
    rows = design[clear]
    rows_t = np.ascontiguousarray(rows.T, dtype=np.float64)

    def surface_of(channel: np.ndarray) -> np.ndarray:
        """The clear-sky surface of ``channel`` (ln, on the working grid) at every input pixel."""
        fitted = (design @ _trimmed_fit(channel[clear], rows_t, rows)).astype(np.float32)
        return np.clip(fitted, fitted[clear].min(), fitted[clear].max()).ravel()[to_input]

    brighter = masked_mean3(ln_l, sky) - surface_of(_ln(luminance(work.rgb)))
    # Darkness in blue, where the clear sky is brightest: grey cloud lit by the sky loses more of its blue
    # than of its luminance (evening road's pale cloud bases: 3 % darker in ln L than the sky, greener).
    darker = surface_of(_ln(work.rgb[..., 2])) - masked_mean3(_ln(image.pixels[..., 2]), sky)
    return brighter, darker


def _without_lone_specks(dark: np.ndarray, other: np.ndarray, sky: np.ndarray) -> np.ndarray:
    """``dark`` less its 8-connected patches under ``DARK_SPECK_SHARE`` of the ``sky`` that touch no
    ``other`` cloud pixel."""
    square = np.ones((3, 3), dtype=bool)
    patches, n = ndimage.label(dark, structure=square)
    small = np.bincount(patches.ravel(), minlength=n + 1) < DARK_SPECK_SHARE * np.count_nonzero(sky)
    small[0] = False
    if not small.any():  # (no dilation to pay for)
        return dark
    small[np.unique(patches[ndimage.binary_dilation(other, structure=square) & dark])] = False
    return dark & ~small[patches]


def _ln(values: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(values, np.float32(1e-30)))


def _trimmed_fit(values: np.ndarray, rows_t: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Least squares of ``values`` (N,) on ``rows`` (N, K; ``rows_t``: float64, transposed), each round
    dropping the rows over ``TRIM_SIGMAS`` robust sigmas off the median residual, either side."""
    keep = np.ones(values.size, dtype=bool)
    values64 = values.astype(np.float64)
    coef = np.zeros(rows.shape[1])
    for _ in range(5):
        coef = least_squares(rows_t, values64, keep)
        resid = values - (rows @ coef).astype(np.float32)
        centre = float(np.median(resid[keep]))
        sigma = max(1.4826 * float(np.median(np.abs(resid[keep] - centre))), MIN_SIGMA)
        new = np.abs(resid - centre) < TRIM_SIGMAS * sigma
        if np.array_equal(new, keep) or np.count_nonzero(new) < rows.shape[1] * 4:
            break
        keep = new
    return coef


def grid_majority(back: np.ndarray, flags: np.ndarray, size: int) -> np.ndarray:
    """(S, S) bool: more than half of the input pixels that land on each working pixel (``back``, -1 for
    none) are ``flags``."""
    hit = back >= 0
    total = np.bincount(back[hit], minlength=size * size)
    flagged = np.bincount(back[hit & np.asarray(flags, dtype=bool)], minlength=size * size)
    return (2 * flagged > np.maximum(total, 1)).reshape(size, size)


def nearest_valid(valid: np.ndarray) -> np.ndarray:
    """(S, S) int: the flat index of every working pixel's nearest ``valid`` one (itself where valid)."""
    if valid.all() or not valid.any():
        return np.arange(valid.size).reshape(valid.shape)
    _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
    return iy * valid.shape[1] + ix


def fill_nearest(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``values`` with every invalid pixel set to its nearest valid one's."""
    return values.ravel()[nearest_valid(valid)]
