"""Tone-mapped sRGB previews (8-bit PNG) of linear HDR images."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from skytool.errors import ParameterError, SkytoolError
from skytool.io.atomic import atomic_path
from skytool.io.atomic import named as _named

_LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)


def auto_exposure(pixels: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Exposure [EV] that maps the log-average luminance of the valid pixels to middle grey (0.18).

    The brightest 0.1% (the solar disc) is left out, so that the sun does not darken the sky.
    """
    lum = np.tensordot(np.asarray(pixels[..., :3], dtype=np.float32), _LUMA, axes=([-1], [0]))
    valid = np.isfinite(lum) & (lum > 0)
    if mask is not None:
        valid &= mask
    values = lum[valid]
    if values.size == 0:
        return 0.0
    cap = np.quantile(values, 0.999)
    values = values[values <= cap]
    log_avg = float(np.exp(np.mean(np.log(values))))
    return float(np.log2(0.18 / log_avg))


#: Preview exposures beyond this many EV either way are refused (2**64 spans any HDR image here).
MAX_EV = 64.0


def check_exposure(exposure_ev: float, option: str = "exposure") -> float:
    """A finite exposure within +-MAX_EV, or a ParameterError naming ``option``."""
    ev = float(exposure_ev)
    if not (math.isfinite(ev) and abs(ev) <= MAX_EV):
        raise ParameterError(option, f"must be a finite exposure within +-{MAX_EV:g} EV, got {ev!r}")
    return ev


def tonemap(pixels: np.ndarray, exposure_ev: float) -> np.ndarray:
    """Exposure, a luminance-preserving Reinhard curve, and the sRGB transfer function, to uint8."""
    exposure_ev = check_exposure(exposure_ev)
    rgb = np.nan_to_num(np.asarray(pixels[..., :3], dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    rgb = np.maximum(rgb, 0.0) * np.float32(2.0**exposure_ev)
    lum = np.tensordot(rgb, _LUMA, axes=([-1], [0]))[..., None]
    rgb = rgb / (1.0 + lum)
    return srgb_encode(rgb)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear values (clipped to 0-1) through the sRGB transfer function, to contiguous uint8."""
    rgb = np.clip(linear, 0.0, 1.0)
    srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(rgb, 1 / 2.4) - 0.055)
    return np.ascontiguousarray(np.round(srgb * 255.0).astype(np.uint8))


def write_preview(
    path: str | os.PathLike[str],
    pixels: np.ndarray,
    exposure: float | None = None,
    mask: np.ndarray | None = None,
) -> float:
    """Write a tone-mapped PNG preview atomically; return the exposure [EV] used (auto if None)."""
    target = Path(path)
    if target.suffix.lower() != ".png":
        raise ParameterError("preview", f"must be a .png file, got {target.name}")
    ev = auto_exposure(pixels, mask) if exposure is None else float(exposure)
    write_png(target, tonemap(pixels, ev))
    return ev


def write_png(path: str | os.PathLike[str], img: np.ndarray) -> None:
    """Write an 8-bit sRGB image (H, W, C) as a PNG, atomically."""
    import OpenImageIO as oiio

    target = Path(path)
    data = np.ascontiguousarray(img, dtype=np.uint8)
    if data.ndim == 2:
        data = data[:, :, None]  # OpenImageIO reads a 2D array as (W, H): keep the channel axis
    height, width, channels = data.shape
    spec = oiio.ImageSpec(width, height, channels, oiio.UINT8)
    spec.attribute("oiio:ColorSpace", "sRGB")
    with atomic_path(target) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise SkytoolError(f"{target}: cannot create a PNG writer ({_named(oiio.geterror(), tmp, target)})")
        ok = out.open(str(tmp), spec) and out.write_image(data)
        ok = out.close() and ok
        if not ok:
            raise SkytoolError(
                f"{target}: writing the PNG failed ({_named(out.geterror() or oiio.geterror(), tmp, target)})"
            )


def legend(width: int, entries: list[tuple[str, tuple[int, int, int]]], height: int = 18) -> np.ndarray:
    """A (height, width, 3) uint8 strip: for each (name, colour) a swatch and the name beside it, in
    white on dark grey, with equal room each (OpenImageIO's own font); the swatches alone where the
    strip is too narrow for the names."""
    import OpenImageIO as oiio

    strip = np.full((height, width, 3), 40, dtype=np.uint8)
    room = width // max(len(entries), 1)
    pad = max(1, height // 6)
    size = max(6, height - 2 * pad)
    for k, (_, colour) in enumerate(entries):
        x0 = k * room
        strip[pad : height - pad, x0 + pad : x0 + pad + size] = colour
    if room < size + 6 * len(max((e[0] for e in entries), key=len, default="")):
        return strip
    buf = oiio.ImageBuf(np.ascontiguousarray(strip))
    for k, (name, _) in enumerate(entries):
        oiio.ImageBufAlgo.render_text(buf, k * room + 2 * pad + size, height - pad - 1, name, size, "", (1.0, 1.0, 1.0))
    drawn = buf.get_pixels(oiio.UINT8)
    return np.ascontiguousarray(drawn[..., :3]) if drawn is not None else strip


def captioned(img: np.ndarray, text: str, height: int = 18) -> np.ndarray:
    """``img`` (H, W, 3) uint8 with a caption bar of ``text`` above it (white on dark grey, OpenImageIO's
    own font; cut to the bar's width)."""
    import OpenImageIO as oiio

    width = img.shape[1]
    bar = np.full((height, width, 3), 40, dtype=np.uint8)
    pad = max(1, height // 6)
    size = max(6, height - 2 * pad)
    chars = max(0, (width - 2 * pad) // max(1, int(0.55 * size)))
    if chars:
        buf = oiio.ImageBuf(np.ascontiguousarray(bar))
        shown = text if len(text) <= chars else text[: max(0, chars - 3)] + "..."
        oiio.ImageBufAlgo.render_text(buf, pad, height - pad - 1, shown, size, "", (1.0, 1.0, 1.0))
        drawn = buf.get_pixels(oiio.UINT8)
        if drawn is not None:
            bar = np.ascontiguousarray(drawn[..., :3])
    return np.concatenate([bar, np.asarray(img, dtype=np.uint8)], axis=0)
