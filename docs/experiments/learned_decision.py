"""Does a learned cloud/sky decision carry from one sky to another? (issue 21; docs/results.md)

The shipped 8-bit decision (``adaptive``) is a hand-set rule on a few cues: the colour's contrast to a
clear-sky surface, the darker cue in ln B and the brighter one in ln L. This experiment asks how much
better a decision fitted to labelled pixels could do, given the same cues and some local context, and
whether that gain survives on a sky the fit has not seen.

For each of the four CC0 captures it draws simulated 8-bit cameras (the bench's draws: camera k of a
capture is the bench's k-th), takes every sky pixel's cues (at every ``--stride``-th pixel), and fits a
gradient-boosted classifier (scikit-learn) two ways:

- **same sky**: on cameras ``0 .. --fit-cameras - 1`` of that capture, tested on its cameras
  ``--fit-cameras .. --fit-cameras + --test-cameras - 1``: other cameras, the same clouds;
- **other skies**: on the same cameras of the other three captures (leave one capture out), tested on
  the same test frames.

It prints the mean per-frame cloud-vs-sky accuracy on the test frames for each way and each feature
set, beside the shipped rule's on the same pixels. Needs ``../shared`` and the repository's labels.

Run: python docs/experiments/learned_decision.py [--fit-cameras 8] [--test-cameras 32] [--stride 2]
(about 10 minutes on the 2-core machine at the defaults)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage
from sklearn.ensemble import HistGradientBoostingClassifier

import skytool.classify.cloudmask as cm
from skytool.bench.classify_real import CAMERA_SEED_STEP, _shoot, labelled_captures
from skytool.classify.apply import classify_image, read_label_map
from skytool.classify.model import load_classifier
from skytool.clouds.types import CLEAR
from skytool.photo.image import angle_to_sun, load_sky_image, luminance

ROOT = Path(__file__).resolve().parents[2]
CAPTURES = ROOT.parent / "shared" / "datasets" / "hdr_skies"
LABELS = ROOT / "tests" / "data" / "labels" / "hdr_skies"
CUES = ("towards", "darker", "brighter", "rule")
CONTEXT = ("ln_b_over_r", "ln_l_std5", "towards7", "towards21", "darker7", "saturated")
WHERE = ("elevation", "to_sun", "to_rim")
FEATURE_SETS = {
    "cues": CUES,
    "cues + local context": CUES + CONTEXT,
    "+ direction and rim": CUES + CONTEXT + WHERE,
}

_seen: dict[str, np.ndarray] = {}
_cues, _contrasts = cm._luminance_cues, cm.cue_contrasts


def _keep_towards(*args: Any) -> tuple[np.ndarray, np.ndarray]:
    """The shipped cues, keeping ``towards`` (how far each pixel is towards cloud by its colour)."""
    _seen["towards"] = args[7]
    return _cues(*args)


def _keep_contrasts(*args: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """The shipped cues' contrasts (brighter in ln L, darker in ln B), kept."""
    out = _contrasts(*args)
    if out is not None:
        _seen["brighter"], _seen["darker"] = out
    return out


def frame_features(path: Path, truth: np.ndarray, clf: Any, stride: int) -> dict[str, np.ndarray] | None:
    """Every ``stride``-th sky pixel's features, truth and the shipped rule's decision."""
    _seen.clear()
    image = load_sky_image(str(path))
    labels = classify_image(image, clf).labels
    if "darker" not in _seen:  # (overcast, or too little clear sky: no cues)
        return None
    sky = truth != 255
    towards = np.where(sky, _seen["towards"], 0).astype(np.float32)
    darker = np.where(sky, _seen["darker"], 0).astype(np.float32)
    ln_l = np.log(np.maximum(luminance(image.pixels), 1e-4))
    mean5, sq5 = ndimage.uniform_filter(ln_l, 5), ndimage.uniform_filter(ln_l * ln_l, 5)
    to_sun = (
        np.degrees(angle_to_sun(image.theta, image.phi, image.sun))
        if image.sun is not None
        else np.full(image.shape, 180.0)
    )
    columns = {
        "towards": towards,
        "darker": darker,
        "brighter": _seen["brighter"],
        "rule": (labels != CLEAR) & (labels != 255),
        "ln_b_over_r": cm.log_blue_red(image.pixels),
        "ln_l_std5": np.sqrt(np.maximum(sq5 - mean5 * mean5, 0.0)),
        "towards7": ndimage.uniform_filter(towards, 7),
        "towards21": ndimage.uniform_filter(towards, 21),
        "darker7": ndimage.uniform_filter(darker, 7),
        "saturated": image.masks.get("saturated", np.zeros(image.shape, dtype=bool)),
        "elevation": 90.0 - np.degrees(image.theta),
        "to_sun": to_sun,
        "to_rim": ndimage.distance_transform_edt(sky),
        "truth": truth != CLEAR,
    }
    pick = np.flatnonzero(sky.ravel())[::stride]
    return {k: np.asarray(v, dtype=np.float32).ravel()[pick] for k, v in columns.items()}


def frame_mean(pred: np.ndarray, truth: np.ndarray, frame: np.ndarray) -> float:
    return 100.0 * float(np.mean([np.mean(pred[frame == f] == truth[frame == f]) for f in np.unique(frame)]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit-cameras", type=int, default=8)
    ap.add_argument("--test-cameras", type=int, default=32)
    ap.add_argument("--stride", type=int, default=2, help="take every N-th sky pixel of a frame")
    args = ap.parse_args()
    cm._luminance_cues, cm.cue_contrasts = _keep_towards, _keep_contrasts
    clf = load_classifier(str(ROOT / "data_samples" / "classifier.npz"))
    rows: dict[str, list[dict[str, np.ndarray]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for stem, capture, label_file in labelled_captures(str(CAPTURES), str(LABELS)):
            image = load_sky_image(str(capture))
            truth = read_label_map(label_file, image)
            for k in range(args.fit_cameras + args.test_cameras):
                path = Path(tmp) / f"{stem}_cam{k}.png"
                frame_truth = _shoot(image, truth, CAMERA_SEED_STEP * k + len(stem), path)
                feats = frame_features(path, frame_truth, clf, args.stride)
                if feats is not None:
                    feats["camera"] = np.full(feats["truth"].size, k, dtype=np.float32)
                    rows.setdefault(stem, []).append(feats)
                path.unlink()
    data = {stem: {k: np.concatenate([f[k] for f in fs]) for k in fs[0]} for stem, fs in rows.items()}
    stems = sorted(data)

    def part(stem: str, feats: tuple[str, ...], fit: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(features, truth, camera) of one capture's fit cameras or test cameras."""
        d = data[stem]
        rows_of = (d["camera"] < args.fit_cameras) == fit
        return np.stack([d[f][rows_of] for f in feats], 1), d["truth"][rows_of] > 0.5, d["camera"][rows_of]

    print("mean per-frame cloud-vs-sky accuracy on the test cameras; columns: " + ", ".join(stems))
    rule = [frame_mean(x[:, 0] > 0.5, y, cam) for x, y, cam in (part(s, ("rule",), False) for s in stems)]
    print(f"{'the shipped rule':40} " + " / ".join(f"{v:.2f}" for v in rule))
    for name, feats in FEATURE_SETS.items():
        for way in ("same sky", "other skies"):
            scores = []
            for stem in stems:
                fits = [part(s, feats, True) for s in stems if (s == stem) == (way == "same sky")]
                model = HistGradientBoostingClassifier(max_iter=200, max_leaf_nodes=31, random_state=0)
                model.fit(np.concatenate([f[0] for f in fits]), np.concatenate([f[1] for f in fits]))
                x, y, cam = part(stem, feats, False)
                scores.append(frame_mean(model.predict(x), y, cam))
            print(f"{name + ', ' + way:40} " + " / ".join(f"{v:.2f}" for v in scores), flush=True)


if __name__ == "__main__":
    main()
