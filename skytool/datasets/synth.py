"""A labelled synthetic set of whole-sky images, rendered with skytool's own clouds and sky.

Every image is a render-envmap EXR with a ``label`` channel (0 clear, 1 cumulus, 2 stratocumulus,
3 cirrus, 4 overcast, 255 masked). The scenes cover every cloud type alone, mixed layers (a low layer
under cirrus), clear skies, sun elevations from 5 to 80 deg, several turbidities and both fisheye and
lat-long projections.

Training and test sets are disjoint twice over: by seed (each split draws its scenes from its own
stream) and by sun elevation (the training set takes the sun from the 5-deg bands 5-10, 15-20, ...,
75-80 deg and the test set from 10-15, 20-25, ..., 70-75 deg).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from skytool.clouds.procedural import make_clouds
from skytool.clouds.types import cloud_type
from skytool.errors import ArtefactError
from skytool.geometry import Fisheye, LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.io.atomic import atomic_path
from skytool.io.exr import read_image
from skytool.render.cloudy import render_cloudy
from skytool.render.envmap import write_envmap
from skytool.render.volume.render import CloudSettings
from skytool.sky import make_sky

SPLITS = ("train", "test")
SCENARIOS: dict[str, tuple[float, tuple[str, ...]]] = {
    # name: (relative frequency, cloud layers)
    "clear": (1.0, ()),
    "cumulus": (2.0, ("cumulus",)),
    "stratocumulus": (2.0, ("stratocumulus",)),
    "cirrus": (2.0, ("cirrus",)),
    "overcast": (1.0, ("stratus",)),
    "cumulus+cirrus": (1.0, ("cumulus", "cirrus")),
    "stratocumulus+cirrus": (1.0, ("stratocumulus", "cirrus")),
}
COVERAGE = {"cumulus": (0.15, 0.55), "stratocumulus": (0.55, 0.9), "cirrus": (0.3, 0.8), "stratus": (1.0, 1.0)}
TURBIDITIES = (2.0, 3.0, 4.5, 6.0, 8.0)
SPLIT_SEEDS = {"train": 1_000, "test": 9_000}


@dataclass(frozen=True)
class SynthScene:
    """One synthetic sky: what is rendered, and with which seeds."""

    index: int
    split: str
    scenario: str
    layers: tuple[tuple[str, float, float, int], ...]  # (type, coverage, base scale, seed)
    sun_elevation_deg: float
    sun_azimuth_deg: float
    turbidity: float
    albedo: float
    projection: str

    def describe(self) -> dict[str, Any]:
        out = asdict(self)
        out["layers"] = [{"type": t, "coverage": c, "base_scale": b, "seed": s} for t, c, b, s in self.layers]
        return out


def sun_band(split: str, rng: np.random.Generator) -> float:
    """A sun elevation [deg] from the split's own 5-deg bands (train 5-10, 15-20...; test 10-15...)."""
    if split == "train":
        k = int(rng.integers(0, 8))
        low = 5.0 + 10.0 * k
    else:
        k = int(rng.integers(0, 7))
        low = 10.0 + 10.0 * k
    return float(low + 5.0 * rng.random())


def plan(
    split: str, count: int, *, seed: int = 0, projections: tuple[str, ...] = ("fisheye", "latlong")
) -> list[SynthScene]:
    """The scenes of a split: scenario, layers, sun, turbidity and projection of every image."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    rng = np.random.default_rng([SPLIT_SEEDS[split], seed])
    names = list(SCENARIOS)
    weights = np.array([SCENARIOS[n][0] for n in names])
    # Cycle through the scenarios in proportion so that even a small set holds every type.
    order = np.repeat(np.arange(len(names)), weights.astype(int))
    scenes = []
    for i in range(count):
        name = names[int(order[i % order.size])]
        layers = []
        for j, kind in enumerate(SCENARIOS[name][1]):
            low, high = COVERAGE[kind]
            if kind == "cirrus" and len(SCENARIOS[name][1]) > 1:
                low, high = 0.3, 0.6
            cov = float(low + (high - low) * rng.random())
            base_scale = float(0.8 + 0.4 * rng.random())
            layers.append((kind, cov, base_scale, int(SPLIT_SEEDS[split] * 10 + seed * 1000 + i * 10 + j)))
        scenes.append(
            SynthScene(
                index=i,
                split=split,
                scenario=name,
                layers=tuple(layers),
                sun_elevation_deg=sun_band(split, rng),
                sun_azimuth_deg=float(360.0 * rng.random()),
                turbidity=float(rng.choice(TURBIDITIES)),
                albedo=float(0.1 + 0.2 * rng.random()),
                projection=str(projections[int(rng.integers(0, len(projections)))]),
            )
        )
    return scenes


def render_scene(
    scene: SynthScene, output: str | Path, *, width: int = 192, spp: int = 24, preview: str | None = None
) -> dict[str, Any]:
    """Render ``scene`` to ``output`` (an EXR with RGB and a label channel); return its header."""
    volumes = []
    for kind, coverage, base_scale, layer_seed in scene.layers:
        base = cloud_type(kind).base * base_scale
        volumes.append(make_clouds(kind, coverage=coverage, base=base, seed=layer_seed))
    sun = sun_from_angles(scene.sun_elevation_deg, scene.sun_azimuth_deg)
    sky = make_sky("hosek", turbidity=scene.turbidity, albedo=scene.albedo, sun_elevation_deg=sun.elevation_deg)
    projection = Fisheye(width, width) if scene.projection == "fisheye" else LatLong(2 * width)
    # Without the air in front of the clouds: the shipped classifier was fitted to such renders.
    settings = CloudSettings(spp=spp, seed=scene.index + SPLIT_SEEDS[scene.split], aerial=False)
    result = render_cloudy(
        sky, projection, sun, volumes, settings, names=[k for k, *_ in scene.layers], channels=("label",)
    )
    result.metadata["synthetic_scene"] = scene.describe()
    return write_envmap(result, str(output), preview=preview)


def make_set(
    directory: str | Path,
    split: str,
    count: int,
    *,
    seed: int = 0,
    width: int = 192,
    spp: int = 24,
    projections: tuple[str, ...] = ("fisheye", "latlong"),
    previews: bool = False,
    resume: bool = False,
    progress: Callable[[int, int, str], None] | None = None,
) -> list[Path]:
    """Render ``count`` scenes of ``split`` into ``directory``; write ``<split>_manifest.json``.

    The plan is sequential, so a larger ``count`` extends a smaller one; with ``resume`` the images
    already there (of the same scene) are kept, so an interrupted or extended set renders only the rest.
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    scenes = plan(split, count, seed=seed, projections=projections)
    paths = []
    records = []
    for scene in scenes:
        path = out / f"{split}_{scene.index:03d}_{scene.scenario.replace('+', '_')}.exr"
        t0 = time.perf_counter()
        seconds: float | None = None
        if not (resume and _complete(path, scene)):
            render_scene(scene, path, width=width, spp=spp, preview=str(path.with_suffix(".png")) if previews else None)
            seconds = round(time.perf_counter() - t0, 2)
        records.append({"file": path.name, "seconds": seconds, **scene.describe()})
        paths.append(path)
        if progress is not None:
            progress(len(paths), len(scenes), path.name)
    manifest = out / f"{split}_manifest.json"

    with atomic_path(manifest) as tmp:
        tmp.write_text(
            json.dumps(
                {
                    "split": split,
                    "seed": seed,
                    "width": width,
                    "spp": spp,
                    "aerial_perspective": False,
                    "images": records,
                },
                indent=1,
            )
        )
    return paths


def _complete(path: Path, scene: SynthScene) -> bool:
    """Whether ``path`` is a finished render of ``scene``."""
    if not path.is_file():
        return False

    try:
        meta = read_image(path, allow_nonfinite=True).metadata
    except ArtefactError:
        return False
    recorded = meta.get("synthetic_scene")
    return isinstance(recorded, dict) and recorded == json.loads(json.dumps(scene.describe()))
