"""What a real sky camera does to a sky: an 8-bit fisheye JPEG from an HDR sky and its labels.

Used to test and measure ``classify`` on real-camera conditions with known labels: the real HDR
captures (labelled in ``tests/data/labels``) and skytool's own renders go in; out comes what an
all-sky camera of unknown make writes, with

* an equisolid or equidistant fisheye, its circle off-centre, rotated, and possibly mirrored;
* an unknown exposure (the sun and bright cloud clip) and white balance;
* vignetting, a veiling glare around the sun (bloom), a ghost of the sun across the centre, and a dim
  lens-flare glow around the circle;
* sensor noise, the sRGB response, 8 bits and JPEG compression;
* obstructions: buildings or trees along the horizon and the camera's own arm, labelled 255.

Every effect is drawn from a seeded generator, and the draw is returned with the image.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from skytool.geometry import Fisheye
from skytool.geometry.frames import cos_angle_to
from skytool.geometry.projection import Projection
from skytool.geometry.sun import SunPosition
from skytool.io.preview import srgb_encode

MASKED = 255


@dataclass(frozen=True)
class Camera:
    """One draw of a camera's effects."""

    width: int = 480
    height: int = 450
    radius: float = 217.0
    cx: float = 240.0
    cy: float = 225.0
    mapping: str = "equisolid"
    rotation_deg: float = 0.0
    flip: bool = False
    exposure: float = 1.0  # the median sky maps to this times 0.3 before clipping (and so every light)
    wb_red: float = 1.0
    wb_blue: float = 1.0
    vignetting: float = 0.2
    bloom: float = 0.02
    ghost: float = 0.3
    surround: float = 0.1
    noise: float = 0.004
    jpeg_quality: int = 85
    obstruction_deg: float = 8.0
    arm: bool = False

    @staticmethod
    def draw(rng: np.random.Generator, width: int = 480, height: int = 450) -> Camera:
        radius = float(rng.uniform(0.42, 0.48) * min(width, height))
        return Camera(
            width=width,
            height=height,
            radius=radius,
            cx=float(width / 2 + rng.uniform(-0.03, 0.03) * width),
            cy=float(height / 2 + rng.uniform(-0.03, 0.03) * height),
            mapping=str(rng.choice(["equisolid", "equidistant"])),
            rotation_deg=float(rng.uniform(0, 360)),
            flip=bool(rng.random() < 0.3),
            exposure=float(2.0 ** rng.normal(0.0, 0.7)),
            wb_red=float(np.exp(rng.normal(0.0, 0.12))),
            wb_blue=float(np.exp(rng.normal(0.0, 0.12))),
            vignetting=float(rng.uniform(0.0, 0.4)),
            bloom=float(rng.uniform(0.0, 0.05)),
            ghost=float(rng.uniform(0.0, 0.5)),
            surround=float(rng.uniform(0.0, 0.25)),
            noise=float(rng.uniform(0.001, 0.008)),
            jpeg_quality=int(rng.integers(60, 96)),
            obstruction_deg=float(rng.choice([0.0, rng.uniform(3, 15)])),
            arm=bool(rng.random() < 0.3),
        )

    def describe(self) -> dict[str, Any]:
        return asdict(self)


def shoot(
    pixels: np.ndarray,
    labels: np.ndarray,
    projection: Projection,
    sun: SunPosition | None,
    camera: Camera,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """The camera's (H, W, 3) uint8 sRGB frame of the sky ``pixels`` (linear RGB in ``projection``),
    and its (H, W) labels (``MASKED`` outside the circle and where obstructed)."""
    rng = np.random.default_rng(seed)
    fe = Fisheye(
        camera.width,
        camera.height,
        mapping=camera.mapping,
        cx=camera.cx,
        cy=camera.cy,
        radius=camera.radius,
        rotation_deg=camera.rotation_deg,
        flip_east_west=camera.flip,
    )
    theta, phi, inside = fe.angles()
    inside = np.asarray(inside) & (theta < np.pi / 2)
    x, y, ok = projection.pixel_of(theta, phi)
    coords = np.stack([np.asarray(y) - 0.5, np.asarray(x) - 0.5])
    src = np.ascontiguousarray(np.nan_to_num(pixels[..., :3], nan=0.0, posinf=0.0, neginf=0.0), dtype=np.float32)
    rgb = np.stack([ndimage.map_coordinates(src[..., c], coords, order=1, mode="nearest") for c in range(3)], -1)
    h, w = labels.shape
    ix = np.clip(np.asarray(x).astype(np.int64), 0, w - 1)
    iy = np.clip(np.asarray(y).astype(np.int64), 0, h - 1)
    out_labels = np.where(inside & np.asarray(ok), labels[iy, ix], MASKED).astype(np.uint8)
    sky = inside & (out_labels != MASKED)
    median = float(np.median(rgb[sky].mean(axis=1))) if sky.any() else 1.0
    rgb *= np.float32(0.3 * camera.exposure / max(median, 1e-30))
    yy, xx = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float32) + 0.5
    rr = np.hypot(xx - camera.cx, yy - camera.cy) / np.float32(camera.radius)
    if sun is not None and sun.elevation_deg > -1.0:
        cosg = cos_angle_to(theta, phi, sun.direction)
        gamma = np.degrees(np.arccos(np.clip(cosg, -1.0, 1.0))).astype(np.float32)
        # Veiling glare: a fraction of the sun's energy spread over a few degrees to tens of degrees.
        glare = camera.bloom * (1.0 / (1.0 + (gamma / 2.0) ** 2) + 0.2 / (1.0 + (gamma / 12.0) ** 2))
        rgb += (glare * 20.0)[..., None] * np.float32(0.3 * camera.exposure)
        # A ghost of the sun, mirrored through the centre.
        sx, sy, _ = fe.pixel_of(np.array(np.radians(90.0 - sun.elevation_deg)), np.array(np.radians(sun.azimuth_deg)))
        gx, gy = 2 * camera.cx - float(sx), 2 * camera.cy - float(sy)
        d = np.hypot(xx - gx, yy - gy)
        ghost = camera.ghost * np.exp(-((d / (0.06 * camera.radius)) ** 2))
        rgb += ghost[..., None] * np.array([0.3, 0.6, 0.25], dtype=np.float32) * np.float32(camera.exposure)
    rgb *= (1.0 - camera.vignetting * np.minimum(rr, 1.0) ** 2)[..., None]
    rgb = np.where(inside[..., None], rgb, 0.0)
    # The lens-flare glow around the circle: light scattered in the lens barrel. Like the ghost and the
    # veiling glare, it is the scene's light, so the exposure scales it.
    out = (rr >= 1.0) & (rr < 1.2)
    glow = camera.surround * 0.3 * camera.exposure * (1.2 - rr[out]) / 0.2
    rgb[out] += glow[:, None] * np.array([1.0, 0.95, 0.9], np.float32)
    rgb[..., 0] *= camera.wb_red
    rgb[..., 2] *= camera.wb_blue
    rgb += rng.normal(0.0, camera.noise, rgb.shape).astype(np.float32) * np.sqrt(np.maximum(rgb, 0.01))
    obstructed = _obstruction(theta, phi, inside, camera, rng, rr, xx, yy)
    dark = np.array([0.03, 0.035, 0.025], dtype=np.float32) * np.float32(camera.exposure)
    rgb[obstructed] = dark + rng.normal(0.0, 0.01, (int(obstructed.sum()), 3)).astype(np.float32) * dark
    out_labels[obstructed] = MASKED
    srgb = srgb_encode(rgb)
    return _jpeg(srgb, camera.jpeg_quality), out_labels


def _obstruction(
    theta: np.ndarray,
    phi: np.ndarray,
    inside: np.ndarray,
    camera: Camera,
    rng: np.random.Generator,
    rr: np.ndarray,
    xx: np.ndarray,
    yy: np.ndarray,
) -> np.ndarray:
    out = np.zeros(theta.shape, dtype=bool)
    if camera.obstruction_deg > 0:
        # A skyline: blocks of random width and height along the horizon.
        az = np.linspace(0.0, 360.0, 73)
        heights = np.where(rng.random(73) < 0.5, rng.uniform(0.2, 1.0, 73) * camera.obstruction_deg, 0.0)
        skyline = np.interp(np.degrees(phi) % 360.0, az, heights, period=360.0)
        out |= inside & (90.0 - np.degrees(theta) < skyline)
    if camera.arm:
        angle = rng.uniform(0.0, 2.0 * np.pi)
        ux, uy = np.cos(angle), np.sin(angle)
        px, py = xx - camera.cx, yy - camera.cy
        along = px * ux + py * uy
        across = np.abs(-px * uy + py * ux)
        out |= inside & (along > 0.55 * camera.radius) & (across < 0.03 * camera.radius)
    return out


def _jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """``img`` after a JPEG round trip at ``quality``."""
    import OpenImageIO as oiio

    fd, path = tempfile.mkstemp(suffix=".jpg")
    os.close(fd)
    try:
        spec = oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.UINT8)
        spec.attribute("Compression", f"jpeg:{int(quality)}")
        out = oiio.ImageOutput.create(path)
        ok = out is not None and out.open(path, spec) and out.write_image(np.ascontiguousarray(img))
        if out is not None:
            out.close()
        if not ok:
            raise OSError(f"JPEG round trip failed: {oiio.geterror()}")
        inp = oiio.ImageInput.open(path)
        if inp is None:
            raise OSError(f"JPEG round trip failed: {oiio.geterror()}")
        data = inp.read_image(0, 0, 0, 3, oiio.UINT8)
        inp.close()
        return np.asarray(data, dtype=np.uint8).reshape(img.shape)
    finally:
        os.unlink(path)
