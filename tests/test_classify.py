"""Cloud classification: features, masks, fitting, applying, evaluating, and the CLI."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, invoke

from skytool.classify.apply import classify_image, read_label_map
from skytool.classify.features import FeatureConfig, compute_features, image_features
from skytool.classify.filtering import cirrus_fringes, clear_match_rule, filter_labels, heaps_rule
from skytool.classify.model import CLASS_IDS, Classifier, fit_kmeans, load_classifier, save_classifier
from skytool.clouds.types import CIRRUS, CLEAR, CUMULUS, MASKED, STRATOCUMULUS, STRATUS
from skytool.datasets.synth import SynthScene, plan, render_scene
from skytool.errors import ArtefactError
from skytool.geometry import Fisheye, LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.io.exr import write_exr
from skytool.photo.image import detect_fisheye_circle, load_sky_image
from skytool.photo.work import to_work
from skytool.render.envmap import render_sky, write_envmap
from skytool.sky import make_sky
from skytool.sky.skyfit import fit_clear_sky

SAMPLES = REPO / "data_samples"
CLASSIFIER = SAMPLES / "classifier.npz"
SAMPLE_IMAGES = sorted(SAMPLES.glob("sky_*.exr"))


def clear_sky(
    path: Path,
    elevation: float = 40.0,
    azimuth: float = 135.0,
    width: int = 128,
    projection: str = "fisheye",
    turbidity: float = 3.0,
    disk: bool = True,
) -> Path:
    proj = Fisheye(width, width) if projection == "fisheye" else LatLong(width)
    sky = make_sky("hosek", turbidity=turbidity, albedo=0.2, sun_elevation_deg=elevation)
    result = render_sky(sky, proj, sun_from_angles(elevation, azimuth), sun_disk=disk)
    write_envmap(result, str(path))
    return path


def cloudy(
    path: Path,
    layers: tuple[tuple[str, float, float, int], ...],
    elevation: float = 35.0,
    width: int = 96,
    projection: str = "fisheye",
    spp: int = 4,
) -> Path:
    scene = SynthScene(0, "test", "custom", layers, elevation, 200.0, 3.0, 0.2, projection)
    render_scene(scene, path, width=width, spp=spp)
    return path


@pytest.fixture(scope="module")
def classifier() -> Classifier:
    if not CLASSIFIER.is_file():
        pytest.skip("data_samples/classifier.npz is not built")
    return load_classifier(str(CLASSIFIER))


# -- features ------------------------------------------------------------------------------------
def test_patch_features_equal_brute_force_statistics(tmp_path):
    """Box-filter patch means and spreads equal the statistics of the patch, computed directly."""
    path = clear_sky(tmp_path / "c.exr", width=96)
    image = load_sky_image(str(path))
    config = FeatureConfig(patch_sizes=(5,), work_size=96, geometry=(), scene=())
    rng = np.random.default_rng(0)
    work = to_work(image, 96)
    rgb = work.rgb * rng.uniform(0.5, 2.0, work.rgb.shape[:2])[..., None].astype(np.float32)
    fit = fit_clear_sky(rgb, work.valid, work.theta, work.phi, image.sun)
    values = compute_features(rgb, work.valid, work.theta, work.phi, image, fit, config)
    names = config.names
    lum = rgb @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    logl = np.log(np.maximum(lum, 1e-30))
    for y, x in [(48, 48), (30, 60), (20, 47)]:
        m = work.valid[y - 2 : y + 3, x - 2 : x + 3]
        patch = logl[y - 2 : y + 3, x - 2 : x + 3][m]
        assert values[y, x, names.index("logl_std_5")] == pytest.approx(patch.std(), rel=2e-3, abs=1e-4)
        b, r = rgb[..., 2][y - 2 : y + 3, x - 2 : x + 3][m], rgb[..., 0][y - 2 : y + 3, x - 2 : x + 3][m]
        assert values[y, x, names.index("nbr_mean_5")] == pytest.approx(np.mean((b - r) / (b + r)), rel=1e-4, abs=1e-5)


def test_constant_patches_have_zero_spread_and_finite_features(tmp_path):
    pixels = np.full((64, 64, 3), [0.3, 0.5, 0.9], dtype=np.float32)
    path = tmp_path / "const.exr"
    write_exr(path, pixels, {"projection": "fisheye", "sun_elevation_deg": 50.0, "sun_azimuth_deg": 90.0})
    image = load_sky_image(str(path))
    feats = image_features(image, FeatureConfig(patch_sizes=(3, 9), work_size=64))
    rows = feats.rows()
    assert np.all(np.isfinite(rows))
    for name in ("logl_std_3", "logl_std_9", "nbr_std_9", "grad_3"):
        assert np.abs(rows[:, feats.names.index(name)]).max() < 1e-3


@pytest.mark.slow
def test_features_do_not_depend_on_exposure(tmp_path):
    path = cloudy(tmp_path / "cu.exr", (("cumulus", 0.4, 1.0, 5),), width=64, spp=2)
    image = load_sky_image(str(path))
    bright = tmp_path / "bright.exr"
    write_exr(bright, image.pixels * 137.0, image.metadata)
    a = image_features(image, FeatureConfig()).rows()
    b = image_features(load_sky_image(str(bright)), FeatureConfig()).rows()
    np.testing.assert_allclose(a, b, rtol=1e-3, atol=2e-3)


def test_clear_sky_fit_recovers_turbidity_and_scale(tmp_path):
    path = clear_sky(tmp_path / "c.exr", elevation=30.0, turbidity=5.0, width=128, disk=False)
    image = load_sky_image(str(path))
    scaled = tmp_path / "scaled.exr"
    write_exr(scaled, image.pixels * 0.01, image.metadata)
    feats = image_features(load_sky_image(str(scaled)), FeatureConfig())
    assert feats.sky_fit.turbidity == 5.0
    assert feats.sky_fit.scale == pytest.approx(0.01, rel=0.02)
    assert not feats.sky_fit.fallback


# -- masks and inputs --------------------------------------------------------------------------------
def test_nonfinite_and_negative_pixels_are_masked_and_counted(tmp_path, classifier):
    path = clear_sky(tmp_path / "c.exr", width=128)
    image = load_sky_image(str(path))
    px = image.pixels.copy()
    px[60, 60] = np.nan
    px[61, 70, 1] = np.inf
    px[70, 40:45] = -1.0
    bad = tmp_path / "bad.exr"
    write_exr(bad, px, image.metadata)
    sky = load_sky_image(str(bad))
    counts = sky.mask_counts()
    assert counts["nonfinite"] == 2 and counts["negative"] == 5
    result = classify_image(sky, classifier)
    assert result.labels[60, 60] == MASKED and result.labels[70, 42] == MASKED
    assert np.all(np.isfinite(result.features.values))
    summary = result.summary(sky)
    assert summary["masked_pixels"]["nonfinite"] == 2 and summary["masked_pixels"]["negative"] == 5


def test_saturated_plateau_and_ldr_clipping_are_masked(tmp_path):
    path = clear_sky(tmp_path / "c.exr", width=128, disk=False)
    image = load_sky_image(str(path))
    px = image.pixels.copy()
    top = float(px.max()) * 3.0
    px[20:30, 50:60] = top  # a clipped patch: 100 pixels at the maximum
    clipped = tmp_path / "clipped.exr"
    write_exr(clipped, px, image.metadata)
    sky = load_sky_image(str(clipped))
    assert sky.masks["saturated"][20:30, 50:60].all()
    assert sky.mask_counts()["saturated"] == 100
    # An 8-bit PNG: decoded from sRGB, flagged LDR, its 255s masked.
    import OpenImageIO as oiio

    ldr = np.clip(px / top, 0, 1)
    ldr8 = np.ascontiguousarray(
        (np.where(ldr <= 0.0031308, 12.92 * ldr, 1.055 * ldr ** (1 / 2.4) - 0.055) * 255).round().astype(np.uint8)
    )
    png = tmp_path / "cam.png"
    out = oiio.ImageOutput.create(str(png))
    assert out.open(str(png), oiio.ImageSpec(128, 128, 3, oiio.UINT8)) and out.write_image(ldr8) and out.close()
    cam = load_sky_image(str(png), sun=sun_from_angles(40.0, 135.0))
    assert cam.low_dynamic_range
    assert cam.masks["saturated"][22:28, 52:58].all()
    assert cam.projection_source in ("detected", "shape")


def test_sun_in_frame_is_masked_as_glare_and_not_called_cloud(tmp_path, classifier):
    path = clear_sky(tmp_path / "sun.exr", elevation=45.0, azimuth=90.0, width=192, disk=True)
    sky = load_sky_image(str(path))
    result = classify_image(sky, classifier)
    x, y, _ = sky.projection.pixel_of(np.radians(45.0), np.radians(90.0))
    assert result.labels[int(y), int(x)] == MASKED
    assert sky.mask_counts()["glare"] > 0
    assert 1.0 - result.fractions["clear"] <= 0.01


def test_fisheye_circle_is_detected(tmp_path):
    path = clear_sky(tmp_path / "c.exr", width=100, disk=False)
    px = load_sky_image(str(path)).pixels
    frame = np.zeros((140, 180, 3), dtype=np.float32)
    frame[25:125, 47:147] = px  # circle centre (97, 75), radius 50
    cx, cy, r = detect_fisheye_circle(frame @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32))
    assert cx == pytest.approx(97.0, abs=1.0) and cy == pytest.approx(75.0, abs=1.0)
    assert r == pytest.approx(50.0, abs=1.0)
    foreign = tmp_path / "foreign.exr"
    write_exr(foreign, frame, {})
    sky = load_sky_image(str(foreign), sun=sun_from_angles(40.0, 135.0))
    assert sky.projection_source == "detected"
    assert sky.projection.horizon_radius == pytest.approx(50.0, abs=1.0)


def test_monochrome_image_is_a_clear_error(tmp_path, runner, classifier):
    grey = np.repeat(np.random.default_rng(0).uniform(0.1, 1.0, (64, 64, 1)), 3, axis=2).astype(np.float32)
    path = tmp_path / "mono.exr"
    write_exr(path, grey, {})
    result = invoke(runner, ["classify", str(path), "-c", str(CLASSIFIER)])
    assert result.exit_code == 1
    assert "mono.exr" in result.output and "monochrome" in result.output
    assert "Traceback" not in result.output


# -- fitting -----------------------------------------------------------------------------------------
def test_more_clusters_than_distinct_feature_vectors():
    config = FeatureConfig(patch_sizes=(3,), geometry=(), scene=())
    rows = np.repeat(np.eye(len(config.names), dtype=np.float32)[:3], 50, axis=0)
    labels = np.repeat(np.array([0, 1, 3], dtype=np.uint8), 50)
    with pytest.warns(UserWarning, match="only 3 distinct"):
        clf = fit_kmeans(rows, labels, config, clusters=40)
    assert clf.k == 3
    assert sorted(clf.classes.tolist()) == [0, 1, 3]
    assert np.all(clf.classes[clf.nearest(rows)] == labels)


def test_single_class_training_labels_warn_and_give_that_class():
    config = FeatureConfig(patch_sizes=(3,), geometry=(), scene=())
    rows = np.random.default_rng(1).normal(size=(500, len(config.names))).astype(np.float32)
    labels = np.full(500, CUMULUS, dtype=np.uint8)
    with pytest.warns(UserWarning, match="one class only"):
        clf = fit_kmeans(rows, labels, config, clusters=8)
    assert set(clf.classes.tolist()) == {CUMULUS}
    assert clf.header["space"] == "standardised"


def test_classifier_round_trip_and_refusals(tmp_path):
    config = FeatureConfig(patch_sizes=(3,), geometry=(), scene=())
    rng = np.random.default_rng(2)
    rows = rng.normal(size=(600, len(config.names))).astype(np.float32)
    labels = (rows[:, 0] > 0).astype(np.uint8) * CIRRUS
    clf = fit_kmeans(rows, labels, config, clusters=10)
    path = tmp_path / "clf.npz"
    save_classifier(str(path), clf)
    back = load_classifier(str(path))
    np.testing.assert_array_equal(back.nearest(rows), clf.nearest(rows))
    assert back.header["space"] == "linear discriminants"
    from skytool.io.artefacts import write_npz

    write_npz(tmp_path / "other.npz", "clouds", {"x": np.zeros(2)})
    with pytest.raises(ArtefactError, match="is a skytool clouds, expected a classifier"):
        load_classifier(str(tmp_path / "other.npz"))
    arrays = {
        k: getattr(clf, k) for k in ("mean", "scale", "transform", "offset", "centres", "classes", "purity", "counts")
    }
    arrays["transform"] = arrays["transform"][:-1]  # one feature short
    write_npz(tmp_path / "broken.npz", "classifier", arrays, features=config.describe())
    with pytest.raises(ArtefactError, match="do not match"):
        load_classifier(str(tmp_path / "broken.npz"))


def _near_sun_rows(n: int = 20000, seed: int = 3) -> tuple[FeatureConfig, np.ndarray, np.ndarray, np.ndarray]:
    """Rows where one feature tells cirrus from cumulus far from the sun, and another within 30 deg."""
    config = FeatureConfig(patch_sizes=(3,), scene=())
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(n, len(config.names))).astype(np.float32)
    cos_gamma = config.names.index("cos_gamma")
    rows[:, cos_gamma] = rng.uniform(-1.0, 1.0, n)
    near = rows[:, cos_gamma] > np.cos(np.radians(30.0))
    rows[near, 2] += np.sign(rows[near, 2])  # a margin, so that the stage can be sure
    ice = np.where(near, rows[:, 2] > 0, rows[:, 1] > 0)
    labels = np.where(rows[:, 0] < -0.5, CLEAR, np.where(ice, CIRRUS, CUMULUS)).astype(np.uint8)
    return config, rows, labels, near


def test_sun_stage_decides_ice_or_water_near_the_sun_only(tmp_path):
    config, rows, labels, _ = _near_sun_rows()
    plain = fit_kmeans(rows, labels, config, clusters=16, sun_stage=False)
    staged = fit_kmeans(rows, labels, config, clusters=16)
    assert plain.sun_stage is None and staged.sun_stage is not None
    assert staged.header["sun_stage"]["fitted"] and staged.header["sun_stage"]["zone_deg"] == 30.0
    _, test_rows, truth, test_near = _near_sun_rows(seed=4)
    before, after = plain.predict(test_rows), staged.predict(test_rows)
    # Cloud near the sun, found as cloud: the k-means model learnt the far-from-sun rule, a guess there.
    pick = test_near & (truth != CLEAR) & (before != CLEAR)
    assert np.mean(before[pick] == truth[pick]) < 0.7
    assert np.mean(after[pick] == truth[pick]) > 0.95
    # Where the stage is less sure than its confidence, the nearest centre's type stands.
    assert staged.sun_stage.confidence == 0.95
    surer = dataclasses.replace(staged, sun_stage=dataclasses.replace(staged.sun_stage, confidence=0.9999))
    changed, changed_surer = after != before, surer.predict(test_rows) != before
    assert np.all(changed[changed_surer]) and 0 < changed_surer.sum() < changed.sum()
    # Far from the sun, and wherever the nearest centre says clear, nothing changes; no cloud becomes clear.
    np.testing.assert_array_equal(after[~test_near], before[~test_near])
    np.testing.assert_array_equal(after == CLEAR, before == CLEAR)
    # The stage travels in the file, and the read-back classifier predicts the same.
    path = tmp_path / "clf.npz"
    save_classifier(str(path), staged)
    back = load_classifier(str(path))
    assert back.sun_stage is not None and back.sun_stage.zone_deg == 30.0
    np.testing.assert_array_equal(back.predict(test_rows), after)
    save_classifier(str(tmp_path / "again.npz"), back)  # a read-back file saved again says it once
    from skytool.io.artefacts import read_header

    assert read_header(tmp_path / "again.npz")["units"].count("sun stage") == 1


def test_sun_stage_needs_the_sun_angle_and_enough_pixels_and_a_sound_file(tmp_path):
    config, rows, labels, _ = _near_sun_rows(n=3000)
    few = fit_kmeans(rows, labels, config, clusters=8)
    assert few.sun_stage is None and "fewer than" in few.header["sun_stage"]["why"]
    no_angle = FeatureConfig(patch_sizes=(3,), geometry=("cos_theta",), scene=())
    keep = [config.names.index(n) for n in no_angle.names]
    blind = fit_kmeans(rows[:, keep], labels, no_angle, clusters=8)
    assert blind.sun_stage is None and "cos_gamma" in blind.header["sun_stage"]["why"]
    config, rows, labels, _ = _near_sun_rows()
    clf = fit_kmeans(rows, labels, config, clusters=8)
    from skytool.io.artefacts import write_npz

    arrays = {
        k: getattr(clf, k) for k in ("mean", "scale", "transform", "offset", "centres", "classes", "purity", "counts")
    }
    assert clf.sun_stage is not None
    weights = clf.sun_stage.weights
    whole = {
        "sun_stage_weights": weights,
        "sun_stage_bias": 0.0,
        "sun_stage_zone_deg": 30.0,
        "sun_stage_confidence": 0.95,
    }
    for stage, match in (
        ({"sun_stage_weights": weights}, "incomplete sun stage"),
        ({**whole, "sun_stage_weights": weights[:-1]}, "sun stage does not match"),
        ({**whole, "sun_stage_bias": np.nan}, "sun stage does not match"),
        ({**whole, "sun_stage_confidence": 1.0}, "sun stage does not match"),
    ):
        write_npz(tmp_path / "bad.npz", "classifier", {**arrays, **stage}, features=config.describe())
        with pytest.raises(ArtefactError, match=match):
            load_classifier(str(tmp_path / "bad.npz"))


def test_filtering_removes_specks_and_takes_the_cloud_majority():
    raw = np.zeros((60, 60), dtype=np.uint8)
    raw[10:40, 10:40] = CUMULUS
    raw[20, 20] = CIRRUS  # a speck of another type inside the cumulus
    raw[50, 50] = CUMULUS  # an isolated cloud pixel in clear sky
    raw[25:28, 30:33] = STRATUS  # a small block of another cloud type
    valid = np.ones_like(raw, dtype=bool)
    out = filter_labels(raw, valid)
    assert out[20, 20] == CUMULUS and out[50, 50] == CLEAR and np.all(out[25:28, 30:33] == CUMULUS)
    assert np.all(out[:5] == CLEAR)
    # The cloud/clear boundary stays where it was.
    np.testing.assert_array_equal(out[10:40, 10:40] != CLEAR, np.ones((30, 30), dtype=bool))


def _grid(size: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """Zenith angle and validity of an equidistant fisheye grid of ``size`` px."""
    y, x = np.mgrid[0:size, 0:size] + 0.5
    r = np.hypot(x - size / 2, y - size / 2) / (size / 2)
    return r * np.pi / 2, r < 1.0


def _patches(theta: np.ndarray, valid: np.ndarray, cover: float, kind: int) -> np.ndarray:
    """A map with square patches of ``kind`` on a regular lattice, covering about ``cover`` of the
    upper sky."""
    labels = np.where(valid, CLEAR, MASKED).astype(np.uint8)
    size = theta.shape[0]
    pitch = 16
    side = round(pitch * float(np.sqrt(cover)))
    for y0 in range(0, size, pitch):
        for x0 in range(0, size, pitch):
            labels[y0 : y0 + side, x0 : x0 + side] = kind
    return np.where(valid, labels, MASKED).astype(np.uint8)


@pytest.mark.parametrize(("cover", "heaps"), [(0.1, True), (0.2, True), (0.5, False), (0.8, False)])
def test_few_detached_stratocumulus_pieces_are_heaps(cover, heaps):
    """Stratocumulus is a layer: at 2 oktas of water cloud or less its pieces are cumulus; above, the
    layer stays. Cirrus and clear are never touched, and cirrus does not count as water cloud."""
    theta, valid = _grid()
    sc = _patches(theta, valid, cover, STRATOCUMULUS)
    upper = valid & (theta < np.radians(70.0))
    measured = np.count_nonzero(upper & (sc == STRATOCUMULUS)) / np.count_nonzero(upper)
    assert abs(measured - cover) < 0.08
    out = heaps_rule(sc, theta, valid)
    assert np.all((out == CUMULUS) == ((sc == STRATOCUMULUS) & heaps))
    assert np.all(out[sc == CLEAR] == CLEAR) and np.all(out[~valid] == MASKED)
    # A cirrus sheet over the same sky adds no water: the decision is the same.
    with_ice = np.where((sc == CLEAR) & (theta < np.radians(30.0)), CIRRUS, sc).astype(np.uint8)
    out_ice = heaps_rule(with_ice, theta, valid)
    assert np.all((out_ice == CUMULUS) == ((sc == STRATOCUMULUS) & heaps))
    assert np.all(out_ice[with_ice == CIRRUS] == CIRRUS)


def test_cirrus_rims_on_water_cloud_are_its_edges_and_a_cirrus_sheet_stays():
    _, valid = _grid(160)
    labels = np.where(valid, CLEAR, MASKED).astype(np.uint8)
    y, x = np.mgrid[0:160, 0:160]
    d = np.hypot(x - 50, y - 60)
    labels[d < 14] = CUMULUS
    labels[(d >= 14) & (d < 17)] = CIRRUS  # a thin ring around the cumulus: its edge
    sheet = (x > 100) & (x < 150) & (y > 40) & (y < 120)
    labels[sheet] = CIRRUS  # a wide cirrus sheet
    labels[(x > 95) & (x <= 100) & (y > 70) & (y < 80)] = CUMULUS  # a cumulus touching the sheet
    out = cirrus_fringes(labels, valid)
    assert np.all(out[(d >= 14) & (d < 17)] == CUMULUS)
    assert np.all(out[sheet] == CIRRUS)
    assert np.array_equal(out[labels != CIRRUS], labels[labels != CIRRUS])
    # No water cloud at all: nothing moves.
    only_ice = np.where(labels == CUMULUS, CLEAR, labels).astype(np.uint8)
    assert np.array_equal(cirrus_fringes(only_ice, valid), only_ice)


def test_cloud_labels_on_pixels_that_match_the_clear_sky_are_clear():
    """A gap next to a cloud, called cloud by the wide patch features, has the clear sky's own ratios
    to the fitted clear sky: it is clear. Cloud that differs from the clear sky by more than three
    robust sigmas stays; a sky mostly covered sets no tolerance and nothing moves."""
    rng = np.random.default_rng(0)
    _, valid = _grid(128)
    q = rng.normal(0.0, 0.01, valid.shape).astype(np.float32)
    cq = rng.normal(0.0, 0.005, valid.shape).astype(np.float32)
    labels = np.where(valid, CLEAR, MASKED).astype(np.uint8)
    labels[40:70, 40:70] = STRATOCUMULUS
    q[45:65, 45:65] += 0.8  # the cloud itself: brighter and whiter than the clear sky
    cq[45:65, 45:65] += 0.2
    out = clear_match_rule(labels, q, cq, valid)
    assert np.all(out[45:65, 45:65] == STRATOCUMULUS)
    gap = np.zeros(valid.shape, dtype=bool)
    gap[40:70, 40:70] = True
    gap[45:65, 45:65] = False
    assert np.mean(out[gap] == CLEAR) > 0.98
    assert np.array_equal(out[labels == CLEAR], labels[labels == CLEAR])
    covered = np.where(valid, STRATOCUMULUS, MASKED).astype(np.uint8)
    covered[:10, 60:70] = CLEAR
    assert np.array_equal(clear_match_rule(covered, q, cq, valid), covered)


# -- the shipped classifier on hard cases and real captures -----------------------------------------
@pytest.mark.parametrize("elevation", [5.0, 30.0, 80.0])
@pytest.mark.parametrize("projection", ["fisheye", "latlong"])
def test_all_clear_sky_has_at_most_one_percent_cloud(tmp_path, classifier, elevation, projection):
    path = clear_sky(
        tmp_path / "c.exr", elevation=elevation, width=192 if projection == "fisheye" else 384, projection=projection
    )
    result = classify_image(load_sky_image(str(path)), classifier)
    assert 1.0 - result.fractions["clear"] <= 0.01
    assert result.dominant == "clear"


def test_fully_overcast_sky(tmp_path, classifier):
    path = cloudy(tmp_path / "ov.exr", (("stratus", 1.0, 1.0, 11),), width=128, spp=8)
    result = classify_image(load_sky_image(str(path)), classifier)
    assert result.dominant == "overcast"
    assert result.fractions["overcast"] > 0.8


def test_held_out_samples_classify_accurately(classifier):
    """The two sample images are from the test split: other seeds and sun elevations than training."""
    assert len(SAMPLE_IMAGES) == 2
    from skytool.classify.train import evaluate

    ev = evaluate([str(p) for p in SAMPLE_IMAGES], classifier)
    assert ev.pixel_accuracy >= 0.85
    assert ev.whole_sky_accuracy == 1.0


def test_other_projection_and_size_than_training(tmp_path, classifier):
    """The classifier works on the working grid, so a lat-long and a fisheye of the same sky agree."""
    layers = (("cumulus", 0.35, 1.0, 21),)
    fish = classify_image(load_sky_image(str(cloudy(tmp_path / "f.exr", layers, width=160, spp=4))), classifier)
    ll = classify_image(
        load_sky_image(str(cloudy(tmp_path / "l.exr", layers, width=96, projection="latlong", spp=4))), classifier
    )
    assert fish.dominant == ll.dominant == "cumulus"
    assert abs(fish.fractions["cumulus"] - ll.fractions["cumulus"]) < 0.1


def test_labels_of_another_size_are_refused(tmp_path):
    path = clear_sky(tmp_path / "c.exr", width=64)
    image = load_sky_image(str(path))
    np.savez(tmp_path / "lab.npz", label=np.zeros((32, 32), dtype=np.uint8))
    with pytest.raises(ArtefactError, match="same size"):
        read_label_map(tmp_path / "lab.npz", image)
    np.savez(tmp_path / "bad.npz", label=np.full((64, 64), 7, dtype=np.uint8))
    with pytest.raises(ArtefactError, match="not class ids"):
        read_label_map(tmp_path / "bad.npz", image)


def test_real_captures_classify_with_plausible_coverage(shared, classifier):
    folder = shared / "datasets" / "hdr_skies"
    fractions = {}
    for path in sorted(folder.glob("*.hdr")):
        sky = load_sky_image(str(path))
        result = classify_image(sky, classifier)
        assert result.labels.shape == sky.shape
        fractions[path.name.split("_puresky")[0]] = 1.0 - result.fractions["clear"]
    # The partly cloudy capture has more cloud than the nearly clear one.
    assert fractions["kloofendal_48d_partly_cloudy"] > fractions["rustig_koppie"]
    assert fractions["rustig_koppie"] < 0.3


# -- the CLI -------------------------------------------------------------------------------------------
def test_cli_apply_writes_labels_preview_and_json(tmp_path, runner, classifier):
    image = SAMPLE_IMAGES[0]
    out, prev = tmp_path / "labels.npz", tmp_path / "labels.png"
    result = invoke(runner, ["classify", str(image), "-c", str(CLASSIFIER), "-o", str(out), "--preview", str(prev)])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["dominant"] in ("clear", "cumulus", "stratocumulus", "cirrus", "overcast")
    assert sum(summary["coverage"].values()) == pytest.approx(1.0, abs=1e-5)
    from skytool.io.artefacts import read_npz

    header, arrays = read_npz(out, "labels")
    assert arrays["label"].dtype == np.uint8 and header["source_image"] == str(image)
    assert set(np.unique(arrays["label"]).tolist()) <= {*CLASS_IDS, MASKED}
    assert prev.stat().st_size > 0
    # Outside the fisheye circle and below the horizon everything is masked.
    sky = load_sky_image(str(image))
    beyond = sky.masks["outside"] | sky.masks["below_horizon"]
    assert beyond.any() and np.all(arrays["label"][beyond] == MASKED)
    assert summary["masked_pixels"]["outside"] + summary["masked_pixels"]["below_horizon"] == int(beyond.sum())


def test_cli_fit_without_labels_then_named_by_toml(tmp_path, runner):
    paths = []
    for i, layers in enumerate([(), (("cumulus", 0.4, 1.0, 31),)]):
        p = tmp_path / f"img{i}.exr"
        if layers:
            cloudy(p, layers, width=64, spp=2)
        else:
            clear_sky(p, width=64)
        # Strip the label channel: these are captures without labels.
        img = load_sky_image(str(p))
        write_exr(p, img.pixels, img.metadata)
        paths.append(str(p))
    out = tmp_path / "unnamed.npz"
    result = invoke(runner, ["classify", "fit", *paths, "-o", str(out), "--clusters", "4", "--no-progress"])
    assert result.exit_code == 0, result.output
    template = tmp_path / "unnamed_labels.toml"
    assert template.is_file() and len(list((tmp_path / "unnamed_clusters").glob("cluster_*.png"))) == 4
    refused = invoke(runner, ["classify", paths[0], "-c", str(out)])
    assert refused.exit_code == 1 and "not named" in refused.output
    text = template.read_text()
    for k in range(4):
        text = text.replace(f'"{k}" = ""', f'"{k}" = "{"clear" if k % 2 else "cumulus"}"')
    template.write_text(text)
    named = tmp_path / "named.npz"
    result = invoke(runner, ["classify", "fit", "--cluster-labels", str(template), "-o", str(named)])
    assert result.exit_code == 0, result.output
    assert load_classifier(str(named)).named
    applied = invoke(runner, ["classify", paths[1], "-c", str(named)])
    assert applied.exit_code == 0, applied.output


def test_cli_fit_and_evaluate_on_label_channels(tmp_path, runner):
    scenes = plan("train", 3, projections=("fisheye",))
    paths = []
    for s in scenes:
        p = tmp_path / f"{s.scenario}.exr"
        render_scene(s, p, width=64, spp=2)
        paths.append(str(p))
    out = tmp_path / "clf.npz"
    result = invoke(runner, ["classify", "fit", *paths, "-o", str(out), "--clusters", "12", "--no-progress"])
    assert result.exit_code == 0, result.output
    report = tmp_path / "report.json"
    result = invoke(runner, ["classify", "evaluate", *paths, "-c", str(out), "--json", str(report), "--no-progress"])
    assert result.exit_code == 0, result.output
    data = json.loads(report.read_text())
    conf = np.array(data["confusion"]["pixels"])
    assert conf.shape == (5, 5)
    assert data["pixel_accuracy"] == pytest.approx(np.trace(conf) / conf.sum())
    assert "whole-sky accuracy" in result.output
    # The printed figures are the report's (the pixel accuracy was printed as its format string).
    printed = re.search(r"pixel accuracy ([0-9.]+) %", result.output)
    assert printed is not None, result.output
    assert float(printed.group(1)) == pytest.approx(100 * data["pixel_accuracy"], abs=0.05)


def test_cli_fit_base_adds_a_sun_stage_and_keeps_the_clusters(tmp_path, runner):
    paths = []
    for i, layers in enumerate([(("cirrus", 0.6, 1.0, 41),), (("cumulus", 0.5, 1.0, 42),)]):
        paths.append(str(cloudy(tmp_path / f"sky{i}.exr", layers, width=64, spp=2)))
    base = tmp_path / "base.npz"
    args = ["classify", "fit", *paths, "--clusters", "8", "--no-progress"]
    result = invoke(runner, [*args, "-o", str(base), "--no-sun-stage"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["sun_stage"]["fitted"] is False and load_classifier(str(base)).sun_stage is None
    staged = tmp_path / "staged.npz"
    result = invoke(runner, [*args, "-o", str(staged), "--base", str(base)])
    assert result.exit_code == 0, result.output
    before, after = load_classifier(str(base)), load_classifier(str(staged))
    assert after.sun_stage is not None and after.header["sun_stage_base"] == str(base)
    np.testing.assert_array_equal(after.centres, before.centres)
    np.testing.assert_array_equal(after.classes, before.classes)
    # Images without labels cannot fit a stage: a usage error that says so, and nothing written.
    bare = tmp_path / "bare.exr"
    img = load_sky_image(paths[0])
    write_exr(bare, img.pixels, img.metadata)
    refused = invoke(runner, ["classify", "fit", str(bare), "-o", str(tmp_path / "x.npz"), "--base", str(base)])
    assert refused.exit_code == 2 and "no labels" in refused.output and not (tmp_path / "x.npz").exists()


def test_cli_usage_errors_exit_2(tmp_path, runner, classifier):
    image = SAMPLE_IMAGES[0]
    result = invoke(runner, ["classify", str(image), "-c", str(CLASSIFIER), "-o", str(tmp_path / "x.exr")])
    assert result.exit_code == 2 and "--output" in result.output
    result = invoke(runner, ["classify", "fit", str(image), "-o", str(tmp_path / "c.npz"), "--patch-sizes", "3,x"])
    assert result.exit_code == 2 and "--patch-sizes" in result.output
    result = invoke(runner, ["classify", "fit", "-o", str(tmp_path / "c.npz")])
    assert result.exit_code == 2


def test_synthetic_splits_are_disjoint_by_seed_and_sun():
    train, test = plan("train", 60), plan("test", 30)
    seeds = lambda scenes: {layer[3] for s in scenes for layer in s.layers}  # noqa: E731
    assert not seeds(train) & seeds(test)
    bands = lambda scenes: {int((s.sun_elevation_deg - 5.0) // 5.0) for s in scenes}  # noqa: E731
    assert not bands(train) & bands(test)
    for scenes in (train, test):
        assert min(s.sun_elevation_deg for s in scenes) >= 5.0 and max(s.sun_elevation_deg for s in scenes) <= 80.0
        assert {s.scenario for s in scenes} >= {"clear", "cumulus", "stratocumulus", "cirrus", "overcast"}
        assert {s.projection for s in scenes} == {"fisheye", "latlong"}


def test_cli_fit_with_png_label_maps(tmp_path, runner):
    """Captures without label channels, labelled by one-channel PNG maps found by a path template."""
    import OpenImageIO as oiio

    paths = []
    for i, layers in enumerate([(("cirrus", 0.6, 1.0, 41),), (("cumulus", 0.4, 1.0, 42),)]):
        p = tmp_path / f"cap{i}.exr"
        cloudy(p, layers, width=64, spp=2)
        img = load_sky_image(str(p))
        labels = np.ascontiguousarray(img.extra["label"].astype(np.uint8))
        write_exr(p, img.pixels, img.metadata)  # the capture itself carries no labels
        png = tmp_path / f"cap{i}_labels.png"
        out = oiio.ImageOutput.create(str(png))
        spec = oiio.ImageSpec(64, 64, 1, oiio.UINT8)
        assert out.open(str(png), spec) and out.write_image(labels[..., None]) and out.close()  # (H, W, 1)
        assert np.array_equal(read_label_map(png, load_sky_image(str(p))), labels)
        paths.append(str(p))
    out = tmp_path / "clf.npz"
    template = str(tmp_path / "{stem}_labels.png")
    result = invoke(
        runner,
        ["classify", "fit", *paths, "-o", str(out), "--label-template", template, "--clusters", "8", "--no-progress"],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["named"] and {"0", "1", "3"} <= set(summary["classes_present"])
    missing = invoke(
        runner,
        ["classify", "fit", *paths, "-o", str(out), "--label-template", str(tmp_path / "{stem}.png"), "--no-progress"],
    )
    assert missing.exit_code == 2 and "no such label file" in missing.output


@pytest.mark.parametrize(("elevation", "azimuth"), [(48.0, 214.0), (8.0, 80.0), (75.0, 300.0)])
def test_sun_is_detected_in_a_capture_without_metadata(tmp_path, elevation, azimuth):
    path = clear_sky(tmp_path / "c.exr", elevation=elevation, azimuth=azimuth, width=512, projection="latlong")
    bare = tmp_path / "bare.exr"
    write_exr(bare, load_sky_image(str(path)).pixels, {})  # a foreign capture: no skytool metadata
    sky = load_sky_image(str(bare))
    assert sky.projection_source == "shape" and sky.sun_source == "detected"
    assert sky.sun.elevation_deg == pytest.approx(elevation, abs=0.5)
    assert (sky.sun.azimuth_deg - azimuth + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1.0)
