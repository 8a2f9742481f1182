"""What ``classify`` writes: the labels artefact, and the colour-coded preview with its legend."""

from __future__ import annotations

from typing import Any

import numpy as np

from skytool.clouds.types import LABEL_NAMES, MASKED
from skytool.io.artefacts import write_npz
from skytool.io.preview import auto_exposure, legend, tonemap, write_png

#: The colour of each label on every preview (and in the README's legend).
PALETTE = {
    0: (60, 120, 230),  # clear: blue
    1: (250, 250, 250),  # cumulus: white
    2: (250, 190, 60),  # stratocumulus: amber
    3: (80, 230, 230),  # cirrus: cyan
    4: (150, 150, 150),  # overcast: grey
    255: (0, 0, 0),  # masked: black
}


def palette_lut() -> np.ndarray:
    """PALETTE as a (256, 3) uint8 lookup table (black for unused ids)."""
    lut = np.zeros((256, 3), dtype=np.uint8)
    for k, rgb in PALETTE.items():
        lut[k] = rgb
    return lut


#: The legend's entries, in id order, as every label preview shows them.
LEGEND = [(name, PALETTE[k]) for k, name in {**LABEL_NAMES, MASKED: "masked"}.items()]


def legend_strip(width: int, height: int = 18) -> np.ndarray:
    """A (height, width, 3) strip with each label's colour and name (clear, cumulus, stratocumulus,
    cirrus, overcast, masked): drawn under every label preview."""
    return legend(width, LEGEND, height)


def write_labels(path: str, sky: Any, result: Any, summary: dict[str, Any], **extra: Any) -> None:
    """The labels artefact (``kind = labels``) of a classified image (``extra``: more header fields,
    such as an archive run's row and input key)."""
    write_npz(
        path,
        "labels",
        {"label": result.labels},
        units="class ids (uint8)",
        class_names={**{str(k): v for k, v in LABEL_NAMES.items()}, str(MASKED): "masked"},
        label_convention="label[row, col] for the image's pixel (col, row); 255 masked",
        source_image=sky.path,
        shape=list(result.labels.shape),
        **sky.projection.describe(),
        summary=summary,
        **extra,
    )


def write_label_preview(path: str, sky: Any, labels: np.ndarray) -> None:
    """The tone-mapped image and its labels side by side (colours in PALETTE), with the legend strip."""
    valid = labels != MASKED
    img = tonemap(sky.pixels, auto_exposure(sky.pixels, valid))
    colours = palette_lut()[labels]
    blend = np.where(valid[..., None], (0.45 * img + 0.55 * colours).astype(np.uint8), img // 3)
    both = np.concatenate([img, blend], axis=1)
    write_png(path, np.concatenate([both, legend_strip(both.shape[1])], axis=0))
