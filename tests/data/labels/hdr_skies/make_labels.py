"""Cloud/sky labels of the four CC0 captures in ../shared/datasets/hdr_skies (developer-labelled).

How the labels were made (December 2026): on the full-dynamic-range capture, the log blue/red ratio of
every pixel is compared with a smooth clear-sky surface fitted to the bluest pixels (a trimmed
least-squares fit over the zenith angle and the angle to the sun), and a pixel is cloud where it is
less blue than that surface by ``tau``. The options below were chosen per image by a developer looking
at the overlay beside the tone-mapped capture (``--view`` writes it), with these hand corrections:
the sun's glare within ``sun_deg`` is clear sky, the haze band within ``horizon_deg`` of the horizon
needs twice the contrast, and where ``dark`` is set, pixels darker than the clear sky's luminance
surface by that log ratio are cloud (a grey cloud that is as blue as the sky around it).

The cloud type of each image is named by eye (``TYPES``); ``types_trusted`` is False where the
image holds several types that were not separated (its cloud-vs-sky labels are still used).

Run: python tests/data/labels/hdr_skies/make_labels.py [--view DIR]   (needs ../shared)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy import ndimage

HERE = Path(__file__).resolve().parent
SHARED = HERE.parents[3].parent / "shared" / "datasets" / "hdr_skies"

#: stem -> (tau, smoothing px, sun_deg, horizon_deg, dark)
OPTIONS = {
    "kloofendal_48d_partly_cloudy": (0.18, 3, 0.0, 0.0, 0.0),
    "rustig_koppie": (0.20, 3, 25.0, 4.0, 0.0),
    "wasteland_clouds": (0.20, 3, 20.0, 0.0, 0.25),
    "evening_road_01": (0.30, 3, 0.0, 0.0, 0.0),
}
#: stem -> (cloud type id, types trusted): 1 cumulus, 2 stratocumulus, 3 cirrus, 4 overcast.
TYPES = {
    "kloofendal_48d_partly_cloudy": (1, True),  # fair-weather cumulus
    "rustig_koppie": (1, True),  # a few small cumulus
    "wasteland_clouds": (2, False),  # a grey layer, small cumulus and wisps, not separated
    "evening_road_01": (2, True),  # altocumulus: a broken layer of cloudlets
}
BELOW = 255


def label(stem: str) -> tuple[np.ndarray, np.ndarray]:
    sys.path.insert(0, str(HERE.parents[3]))
    from skytool.photo.image import angle_to_sun, load_sky_image

    tau, smooth, sun_deg, horizon_deg, dark = OPTIONS[stem]
    im = load_sky_image(str(SHARED / f"{stem}_puresky_1k.hdr"))
    assert im.sun is not None, stem
    h = im.shape[0] // 2
    rgb = im.pixels[:h].astype(np.float64)
    th, ph = im.theta[:h], im.phi[:h]
    gam = angle_to_sun(th, ph, im.sun)
    eps = 1e-4 * float(np.median(rgb))
    lbr = ndimage.uniform_filter(np.log((rgb[..., 2] + eps) / (rgb[..., 0] + eps)), smooth)
    ct = np.cos(th)
    basis = np.stack(
        [np.ones_like(ct), ct, ct**2, np.exp(-gam / 0.15), np.exp(-gam / 0.5), np.cos(gam), 1 / (ct + 0.05)], -1
    ).reshape(-1, 7)
    y = lbr.ravel()
    keep = y > np.quantile(y, 0.3)
    for _ in range(8):
        a, *_ = np.linalg.lstsq(basis[keep], y[keep], rcond=None)
        r = y - basis @ a
        s = 1.4826 * np.median(np.abs(r[keep]))
        keep = r > -2.5 * max(s, 0.02)
    r = r.reshape(lbr.shape)
    elev = 90.0 - np.degrees(th)
    cloud = r < -np.where(elev < horizon_deg, 2 * tau, tau)
    cloud &= ~(np.degrees(gam) < sun_deg)
    if dark > 0:
        ll = np.log(rgb.mean(-1) + eps).ravel()
        k2 = ~cloud.ravel()
        for _ in range(5):
            a2, *_ = np.linalg.lstsq(basis[k2], ll[k2], rcond=None)
            rl = ll - basis @ a2
            k2 &= rl > -0.3
        grey = (rl.reshape(lbr.shape) < -dark) & (np.degrees(gam) > sun_deg)
        cloud |= ndimage.binary_opening(grey, iterations=2)
    cloud = ndimage.binary_opening(cloud, iterations=1) | (ndimage.binary_closing(cloud, iterations=1) & cloud)
    kind, _ = TYPES[stem]
    out = np.full(im.shape, BELOW, dtype=np.uint8)
    out[:h] = np.where(cloud, kind, 0)
    return out, im.pixels


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--view", help="write overlays (capture, contour, fill) here")
    args = ap.parse_args()
    sys.path.insert(0, str(HERE.parents[3]))
    from skytool.io.preview import write_png

    for stem in OPTIONS:
        labels, pixels = label(stem)
        path = HERE / f"{stem}_labels.png"
        write_png(path, labels)
        h = labels.shape[0] // 2
        print(f"{path.name}: cloud {np.mean(labels[:h] > 0):.4f} of the sky pixels")
        if args.view:
            from skytool.io.preview import auto_exposure, tonemap, write_png

            img = tonemap(pixels[:h], auto_exposure(pixels[:h]))
            cloud = (labels[:h] > 0) & (labels[:h] != BELOW)
            edge = cloud ^ ndimage.binary_erosion(cloud)
            ov = img.copy()
            ov[edge] = [255, 0, 0]
            write_png(f"{args.view}/{stem}_labels_view.png", np.ascontiguousarray(np.concatenate([img, ov], 0)))


if __name__ == "__main__":
    main()
