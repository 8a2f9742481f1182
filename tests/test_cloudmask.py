"""Cloud or sky on real-camera frames: the methods, the lens circle, the camera simulator, the labels."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import REPO, invoke

from skytool.classify.apply import classify_image, read_label_map
from skytool.classify.cloudmask import (
    LBR_CEILING,
    LBR_THRESHOLD,
    NBR_THRESHOLD,
    cloud_mask,
    log_blue_red,
    resolve_method,
)
from skytool.classify.model import load_classifier
from skytool.clouds.types import CIRRUS, CLEAR, CUMULUS, LABEL_NAMES, MASKED
from skytool.datasets.camera import Camera, shoot
from skytool.errors import SkytoolError
from skytool.geometry import Fisheye, LatLong
from skytool.geometry.frames import cos_angle_to
from skytool.geometry.sun import sun_from_angles
from skytool.io.preview import write_png
from skytool.photo.image import detect_fisheye_circle, load_sky_image

CLASSIFIER = REPO / "data_samples" / "classifier.npz"
KLOOFENDAL = REPO / "data_samples" / "kloofendal_48d_partly_cloudy_puresky_1k.hdr"
LABELS = REPO / "tests" / "data" / "labels" / "hdr_skies"
SUN = sun_from_angles(40.0, 120.0)


@pytest.fixture(scope="module")
def classifier():
    return load_classifier(str(CLASSIFIER))


def _latlong_sky(
    cloud_rows: slice | None = None, grey: bool = False, sun_disc: bool = False
) -> tuple[np.ndarray, np.ndarray, LatLong]:
    """A 256x128 lat-long blue sky (bluer overhead), optionally with a white band of cloud or the sun."""
    proj = LatLong(256)
    theta, _, _ = proj.angles()
    theta = np.broadcast_to(theta, (128, 256))
    blue = np.stack([0.05 + 0.1 * (theta / (np.pi / 2)), 0.12 + 0.1 * (theta / (np.pi / 2)), 0.35 + 0 * theta], -1)
    pix = np.full((128, 256, 3), 0.4, dtype=np.float32) if grey else blue.astype(np.float32)
    labels = np.where(theta < np.pi / 2, 4 if grey else CLEAR, MASKED).astype(np.uint8)
    if sun_disc:
        from skytool.geometry.frames import cos_angle_to

        _, phi, _ = proj.angles()
        near = cos_angle_to(theta, np.broadcast_to(phi, theta.shape), SUN.direction) > np.cos(np.radians(3.0))
        pix[near] = 500.0
    if cloud_rows is not None:
        pix[cloud_rows] = 0.6
        labels[cloud_rows] = 1
    return pix, labels, proj


def _degrees_to(theta, phi, direction) -> np.ndarray:
    """The angle [deg] of every direction (theta, phi) to the unit vector ``direction``."""
    return np.degrees(np.arccos(np.clip(cos_angle_to(theta, phi, direction), -1, 1)))


def _frame(tmp_path, name: str, pix, labels, proj, camera: Camera, sun=SUN):
    img, lab = shoot(pix, labels, proj, sun, camera, seed=1)
    path = tmp_path / f"{name}.png"
    write_png(path, img)
    return path, lab


def _adaptive_frame(tmp_path, name: str, pix, labels, proj, camera: Camera, classifier):
    """The frame ``camera`` takes of ``pix`` (``_frame``), read back, and its ``adaptive`` result:
    (image, result, the frame's labels)."""
    path, truth = _frame(tmp_path, name, pix, labels, proj, camera)
    image = load_sky_image(str(path))
    return image, classify_image(image, classifier, method="adaptive"), truth


def _cloud_sky_accuracy(pred: np.ndarray, truth: np.ndarray) -> float:
    m = truth != MASKED
    said = (pred != CLEAR) & (pred != MASKED)
    return float(np.mean((pred[m] != MASKED) & ((truth[m] != CLEAR) == said[m])))


# -- the methods -----------------------------------------------------------------------------------
def test_nbr_is_the_literal_blue_red_ratio_threshold(tmp_path):
    rng = np.random.default_rng(3)
    pix = rng.uniform(0.01, 1.0, (64, 128, 3)).astype(np.float32)
    from skytool.io.exr import write_exr

    path = tmp_path / "noise.exr"
    write_exr(path, pix, {"projection": "latlong"})
    image = load_sky_image(str(path), detect_sun=False)
    cloud, _, _ = cloud_mask(image, 64, "nbr")
    ratio = (pix[..., 2].astype(np.float64) - pix[..., 0]) / (pix[..., 2].astype(np.float64) + pix[..., 0])
    sky = image.theta < np.pi / 2
    assert np.array_equal(cloud[sky], ratio[sky] < NBR_THRESHOLD)
    assert pytest.approx(np.log((1 + NBR_THRESHOLD) / (1 - NBR_THRESHOLD))) == LBR_THRESHOLD


def test_auto_is_adaptive_for_8_bit_and_kmeans_for_hdr(tmp_path):
    pix, labels, proj = _latlong_sky()
    path, _ = _frame(tmp_path, "clear", pix, labels, proj, Camera())
    assert resolve_method("auto", load_sky_image(str(path))) == "adaptive"
    assert resolve_method("auto", load_sky_image(str(KLOOFENDAL))) == "kmeans"
    assert resolve_method("nbr", load_sky_image(str(KLOOFENDAL))) == "nbr"


@pytest.mark.parametrize("method", ["threshold", "nbr", "adaptive"])
def test_all_sky_frame_is_sky_and_all_cloud_frame_is_cloud(tmp_path, classifier, method):
    pix, labels, proj = _latlong_sky()
    clear_path, clear_truth = _frame(tmp_path, "clear", pix, labels, proj, Camera(obstruction_deg=0.0))
    result = classify_image(load_sky_image(str(clear_path)), classifier, method=method)
    assert _cloud_sky_accuracy(result.labels, clear_truth) >= 0.97
    grey, glabels, gproj = _latlong_sky(grey=True)
    grey_path, grey_truth = _frame(tmp_path, "grey", grey, glabels, gproj, Camera(obstruction_deg=0.0), sun=None)
    result = classify_image(load_sky_image(str(grey_path)), classifier, method=method)
    assert _cloud_sky_accuracy(result.labels, grey_truth) >= 0.97


@pytest.mark.parametrize("method", ["threshold", "nbr", "adaptive"])
def test_a_band_of_cloud_is_found_through_a_real_camera(tmp_path, classifier, method):
    pix, labels, proj = _latlong_sky(cloud_rows=slice(20, 40))
    camera = Camera(wb_red=1.1, wb_blue=0.9, vignetting=0.3, jpeg_quality=70, obstruction_deg=0.0)
    path, truth = _frame(tmp_path, "band", pix, labels, proj, camera)
    result = classify_image(load_sky_image(str(path)), classifier, method=method)
    assert _cloud_sky_accuracy(result.labels, truth) >= 0.95


def test_saturated_frame_is_a_clear_error_and_clipped_cloud_is_cloud_not_masked(tmp_path, classifier):
    path = tmp_path / "white.png"
    img = np.zeros((200, 200, 3), dtype=np.uint8)
    yy, xx = np.mgrid[0:200, 0:200]
    circle = np.hypot(xx - 100, yy - 100) < 90
    img[circle] = 255
    write_png(path, img)
    with pytest.raises(SkytoolError, match=r"saturated.*lower exposure"):
        load_sky_image(str(path))
    # Half the sky blue, half clipped white: the white half is cloud, and nothing is masked.
    img[circle & (xx < 100)] = (70, 120, 230)
    write_png(path, img)
    image = load_sky_image(str(path), sun=SUN)
    result = classify_image(image, classifier)
    white = circle & (xx > 110) & (result.labels != MASKED)
    assert image.masks["saturated"][white].all()
    assert np.mean(result.labels[white] != CLEAR) > 0.99
    assert np.mean(result.labels[circle & (xx < 90)] == CLEAR) > 0.99


def test_black_frame_is_a_one_line_error_naming_the_file(tmp_path):
    path = tmp_path / "black.png"
    write_png(path, np.zeros((120, 120, 3), dtype=np.uint8))
    with pytest.raises(SkytoolError, match="black"):
        load_sky_image(str(path))


def test_clipped_sun_in_a_clear_sky_is_sky_by_threshold_and_cloud_by_the_baseline(tmp_path, classifier):
    pix, labels, proj = _latlong_sky(sun_disc=True)
    camera = Camera(exposure=1.0, bloom=0.02, ghost=0.0, obstruction_deg=0.0)
    path, truth = _frame(tmp_path, "sun", pix, labels, proj, camera)
    image = load_sky_image(str(path), sun=SUN)
    x, y, _ = image.projection.pixel_of(np.radians(50.0), np.radians(120.0))
    assert image.masks["saturated"][int(y), int(x)], "the camera clips the sun"
    by_threshold = classify_image(image, classifier, method="threshold")
    by_nbr = classify_image(image, classifier, method="nbr")
    assert by_threshold.labels[int(y), int(x)] == CLEAR
    assert by_nbr.labels[int(y), int(x)] != CLEAR
    assert _cloud_sky_accuracy(by_threshold.labels, truth) > _cloud_sky_accuracy(by_nbr.labels, truth)


@pytest.mark.parametrize("change", [{"rotation_deg": 90.0}, {"flip": True}])
def test_a_rotated_or_mirrored_camera_sees_the_same_cloud_fraction(tmp_path, classifier, change):
    pix, labels, proj = _latlong_sky(cloud_rows=slice(10, 30))
    base = Camera(obstruction_deg=0.0, ghost=0.0)
    fractions = []
    for i, cam in enumerate([base, Camera(**{**base.describe(), **change})]):
        path, _ = _frame(tmp_path, f"cam{i}", pix, labels, proj, cam)
        fractions.append(classify_image(load_sky_image(str(path)), classifier).fractions["clear"])
    assert fractions[0] == pytest.approx(fractions[1], abs=0.01)


# -- the lens circle -----------------------------------------------------------------------------------
@pytest.mark.parametrize(("surround", "exposure"), [(0.0, 1.0), (0.25, 1.0), (0.645, 0.31), (0.5, 0.5)])
def test_circle_is_found_inside_a_lens_flare_glow(tmp_path, surround, exposure):
    """A glow round the circle that fades to black along each ray. Exposed dark with a strong glow
    (the simulator's largest drawn glow, 0.2-0.25, before its glow was scaled by the exposure: so here
    0.2 / 0.31 and 0.25 / 0.5), the glow is nearly as bright as the vignetted sky at the rim, and its
    dim far end had been taken for the lens edge (rustig koppie through the bench's 15th camera: 37.6 px
    too large, the glow read as cloud; here 35-36 px)."""
    pix, labels, proj = _latlong_sky()
    camera = Camera(
        radius=200.0, cx=236.0, cy=228.0, surround=surround, obstruction_deg=0.0, vignetting=0.23, exposure=exposure
    )
    img, _ = shoot(pix, labels, proj, SUN, camera)
    lum = (img.astype(np.float32) / 255.0) ** 2.2 @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    cx, cy, r = detect_fisheye_circle(lum)
    assert r == pytest.approx(200.0, rel=0.02)
    assert np.hypot(cx - 236.0, cy - 228.0) < 3.0


@pytest.mark.parametrize("case", ["skyline", "arm", "dark band", "top edge"])
def test_circle_edge_is_the_lens_not_a_skyline_or_a_dark_band_inside_it(tmp_path, case):
    """A skyline or the camera's arm ends rays short of the lens edge, a dark band near the horizon makes
    a fall of its own inside the circle, and a glow cut off by the frame's border makes one outside it:
    the circle is still the lens's (before: 4 px small on average and up to 11 px on 32 simulated
    cameras over the four CC0 captures)."""
    pix, labels, proj = _latlong_sky()
    if case == "dark band":
        theta, _, _ = proj.angles()
        band = (np.broadcast_to(theta, labels.shape) > np.radians(80.0)) & (labels != MASKED)
        pix[band] *= 0.5
    cy = 209.0 if case == "top edge" else 228.0
    camera = Camera(
        radius=205.0, cx=236.0, cy=cy, vignetting=0.35, surround=0.25,
        obstruction_deg=14.0 if case == "skyline" else 0.0, arm=case == "arm",
    )  # fmt: skip
    img, _ = shoot(pix, labels, proj, SUN, camera, seed=3)
    lum = (img.astype(np.float32) / 255.0) ** 2.2 @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    cx, cy_found, r = detect_fisheye_circle(lum)
    assert r == pytest.approx(205.0, abs=1.5)
    assert np.hypot(cx - 236.0, cy_found - cy) < 1.5


@pytest.mark.parametrize("exposure", [1.0, 3.0])
def test_a_clipped_sun_is_found_in_an_8_bit_frame_exposed_bright(tmp_path, exposure):
    """In 8 bits a well-exposed sky's median sits at a third or more of the clipped top, so the sun
    never stands three times above it: it is found as the round clipped blob its glare lights most
    (before: no sun in 8 of 32 simulated camera frames; the bright horizon band clips too)."""
    pix, labels, proj = _latlong_sky(sun_disc=True)
    theta, _, _ = proj.angles()
    horizon = (np.broadcast_to(theta, labels.shape) > np.radians(84.0)) & (labels != MASKED)
    pix[horizon] = 3.0  # a clipped white band along the horizon, longer than the sun's bloom
    camera = Camera(exposure=exposure, bloom=0.03, ghost=0.3, obstruction_deg=0.0)
    path, _ = _frame(tmp_path, "sun", pix, labels, proj, camera)
    image = load_sky_image(str(path))
    assert image.sun is not None and image.sun_source == "detected"
    cos = np.dot(image.sun.direction, SUN.direction)
    assert np.degrees(np.arccos(min(cos, 1.0))) < 6.0


# -- the camera simulator ---------------------------------------------------------------------------
def test_camera_is_deterministic_and_labels_the_outside_masked():
    pix, labels, proj = _latlong_sky(cloud_rows=slice(20, 40))
    cam = Camera.draw(np.random.default_rng(5))
    a, la = shoot(pix, labels, proj, SUN, cam, seed=2)
    b, lb = shoot(pix, labels, proj, SUN, cam, seed=2)
    assert np.array_equal(a, b) and np.array_equal(la, lb)
    assert a.shape == (cam.height, cam.width, 3) and a.dtype == np.uint8
    yy, xx = np.mgrid[0 : cam.height, 0 : cam.width] + 0.5
    outside = np.hypot(xx - cam.cx, yy - cam.cy) > cam.radius + 1
    assert np.all(la[outside] == MASKED)
    assert np.count_nonzero(la == 1) > 0


def test_the_cameras_glow_and_ghost_are_the_scenes_light_scaled_by_the_exposure():
    """Every light the sensor records scales with the exposure: the barrel's glow round the circle and
    the sun's ghost keep their ratio to the sky at any exposure that clips nothing."""
    pix, labels, proj = _latlong_sky()
    pix *= np.float32(0.1)  # dim, so that nothing clips at twice the exposure
    ratios = []
    for exposure in (0.5, 1.0):
        cam = Camera(exposure=exposure, surround=0.25, ghost=0.5, bloom=0.0, noise=0.0, vignetting=0.0,
                     jpeg_quality=95, obstruction_deg=0.0, arm=False)  # fmt: skip
        img, lab = shoot(pix, labels, proj, SUN, cam)
        lin = (img.astype(np.float64) / 255.0) ** 2.2 @ np.array([0.2126, 0.7152, 0.0722])
        yy, xx = np.mgrid[0 : cam.height, 0 : cam.width] + 0.5
        rr = np.hypot(xx - cam.cx, yy - cam.cy) / cam.radius
        sx, sy, _ = Fisheye(cam.width, cam.height, cx=cam.cx, cy=cam.cy, radius=cam.radius).pixel_of(
            np.array(np.radians(90.0 - SUN.elevation_deg)), np.array(np.radians(SUN.azimuth_deg))
        )
        ghost = np.hypot(xx - (2 * cam.cx - float(sx)), yy - (2 * cam.cy - float(sy))) < 0.02 * cam.radius
        sky = np.median(lin[(lab != MASKED) & ~ghost])
        ratios.append((np.mean(lin[(rr > 1.02) & (rr < 1.05)]) / sky, np.mean(lin[ghost]) / sky))
    assert ratios[0][0] == pytest.approx(ratios[1][0], rel=0.1)
    assert ratios[0][1] == pytest.approx(ratios[1][1], rel=0.1)
    assert ratios[1][0] > 0.1 and ratios[1][1] > 1.5  # the glow and the ghost are there to measure


# -- the labelled captures ---------------------------------------------------------------------------
def test_capture_labels_ship_with_provenance_and_cover_the_sky():
    prov = (LABELS / "PROVENANCE.md").read_text()
    for stem in ("kloofendal_48d_partly_cloudy", "rustig_koppie", "wasteland_clouds", "evening_road_01"):
        assert f"{stem}_labels.png" in prov
        assert (LABELS / f"{stem}_labels.png").is_file()


def test_kloofendal_labels_read_against_the_capture_and_methods_are_measured(classifier):
    image = load_sky_image(str(KLOOFENDAL))
    truth = read_label_map(LABELS / "kloofendal_48d_partly_cloudy_labels.png", image)
    sky = truth != MASKED
    assert 0.2 < np.mean(truth[sky] != CLEAR) < 0.4
    accuracy = {m: _cloud_sky_accuracy(classify_image(image, classifier, method=m).labels, truth) for m in
                ("nbr", "adaptive", "kmeans")}  # fmt: skip
    # The capture's teal cast puts its cloud above the global threshold: the baseline calls it sky.
    assert accuracy["nbr"] < 0.75
    assert accuracy["adaptive"] > accuracy["nbr"]
    assert accuracy["kmeans"] > accuracy["nbr"]


def test_kloofendal_through_sky_cameras_adaptive_beats_the_baseline_by_more_than_a_point(tmp_path, classifier):
    """The capture and its labels through two simulated 8-bit cameras (the bench's first two draws),
    read back as a user's PNG with no options: the shipped 8-bit default stays above the baseline."""
    from skytool.bench.classify_real import camera_frames, cloud_sky_scores

    frames = camera_frames(
        "kloofendal_48d_partly_cloudy", KLOOFENDAL, LABELS / "kloofendal_48d_partly_cloudy_labels.png", 2, tmp_path
    )
    for name, path, truth in frames[1:]:
        image = load_sky_image(path)
        assert resolve_method("auto", image) == "adaptive"
        said = {m: cloud_sky_scores(classify_image(image, classifier, method=m).labels, truth) for m in
                ("nbr", "auto")}  # fmt: skip
        # Independently: the literal baseline on the frame's pixels.
        r, b = image.pixels[..., 0], image.pixels[..., 2]
        literal = (truth != MASKED) & (image.theta < np.pi / 2)
        nbr = (b - r) / np.maximum(b + r, 1e-30) < NBR_THRESHOLD
        right = literal & (nbr == (truth != CLEAR))
        assert said["nbr"][0] == pytest.approx(np.count_nonzero(right) / np.count_nonzero(truth != MASKED), abs=0.01)
        assert said["auto"][0] >= said["nbr"][0] + 0.05, name
        assert said["auto"][0] >= 0.88, name
        assert said["auto"][1] < 0.02, name  # the masked share


def test_the_guided_colour_finds_more_of_kloofendal_s_cloud_through_jpeg_than_a_3x3_mean(
    tmp_path, classifier, monkeypatch
):
    """JPEG keeps an 8-bit frame's colour at half resolution and its luminance at full: guided by ln L,
    the smoothed ln(B/R) keeps the cumulus rims that a 3x3 mean of the blocky colour loses. On the
    bench's first two camera frames of Kloofendal, more pixels are right with the guided colour than
    with the 3x3 mean in its place."""
    import skytool.classify.cloudmask as cloudmask
    from skytool.bench.classify_real import camera_frames
    from skytool.classify.train import cloud_sky_counts
    from skytool.photo.box import masked_mean3

    frames = camera_frames(
        "kloofendal_48d_partly_cloudy", KLOOFENDAL, LABELS / "kloofendal_48d_partly_cloudy_labels.png", 2, tmp_path
    )

    def right() -> int:
        return sum(
            cloud_sky_counts(classify_image(load_sky_image(p), classifier).labels, t)[0] for _, p, t in frames[1:]
        )

    guided = right()
    monkeypatch.setattr(cloudmask, "guided_mean", lambda values, guide, mask, r, eps: masked_mean3(values, mask))
    box = right()
    labelled = sum(int(np.count_nonzero(t != MASKED)) for _, _, t in frames[1:])
    assert guided > box + 0.001 * labelled  # 0.19 % of the labelled pixels when it was written


def test_the_bench_scores_each_real_set_against_the_goal_and_the_baseline(capsys):
    """Per set: each method's mean over the set's frames, the default's worst frame and masked share, and
    the goal: at least 95 % and the baseline plus a point. One set meets it; one is at 95 % but within a
    point of the baseline; one is over the baseline but under 95 %."""
    from skytool.bench.classify_real import _print_sets, set_summary

    def row(stem, nbr, auto, masked=0.0):
        methods = {"nbr": {"accuracy": nbr, "masked": 0.0}, "auto": {"accuracy": auto, "masked": masked}}
        return {"set": stem, "methods": methods}

    rows = [row("a", 0.80, 0.97, 0.01), row("a", 0.70, 0.95, 0.03), row("b", 0.95, 0.955), row("b", 0.95, 0.955),
            row("c", 0.60, 0.94), row("c", 0.60, 0.95)]  # fmt: skip
    got = set_summary(rows, ("nbr", "auto"))
    assert got["a"]["frames"] == 2
    assert got["a"]["auto"]["mean"] == pytest.approx(0.96)
    assert got["a"]["auto"]["min"] == pytest.approx(0.95)
    assert got["a"]["auto"]["masked_mean"] == pytest.approx(0.02)
    assert got["a"]["nbr"]["mean"] == pytest.approx(0.75)
    assert [got[k]["meets_goal"] for k in "abc"] == [True, False, False]
    _print_sets(got, ("nbr", "auto"))
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln[:2] in ("a ", "b ", "c ")]
    assert [ln.split()[-1] if "not met" not in ln else "not met" for ln in lines] == ["met", "not met", "not met"]


def test_type_accuracy_counts_the_pixels_both_call_cloud_and_names_the_labels_dominant_type():
    from skytool.bench.classify_real import type_scores

    truth = np.full((4, 10), CLEAR, dtype=np.uint8)
    truth[:, :6] = CUMULUS
    truth[0, 6:8] = CIRRUS
    truth[3, 9] = MASKED
    pred = truth.copy()
    pred[1, :3] = CIRRUS  # 3 of the cumulus typed wrong
    pred[2, :6] = CLEAR  # 6 missed: cloud-vs-sky's error, not the type's
    pred[0, 6] = MASKED
    share, dominant = type_scores(pred, truth, np.ones(truth.shape))
    # Both call cloud: 24 + 2 labelled cloud, less the 6 missed and the masked one: 19, of which 16 right.
    assert share == pytest.approx(16 / 19)
    assert dominant == LABEL_NAMES[CUMULUS]
    # A nearly clear sky (one cloud pixel in 40, under the 5 % of the whole-sky rule) is clear as a whole.
    sparse = np.full((4, 10), CLEAR, dtype=np.uint8)
    sparse[0, 0] = CUMULUS
    share, dominant = type_scores(sparse, sparse, np.ones(sparse.shape))
    assert share == 1.0 and dominant == LABEL_NAMES[CLEAR]
    share, dominant = type_scores(sparse, np.full_like(sparse, CLEAR), np.ones(sparse.shape))
    assert np.isnan(share)


@pytest.mark.parametrize("cast", [(0.7, 1.45), (1.3, 0.8)])
def test_adaptive_follows_a_colour_cast_that_defeats_the_global_threshold(tmp_path, classifier, cast):
    """A strong white balance moves the clear sky and the cloud together: a blue cast lifts a white
    band of cloud over the baseline's threshold, a warm one pulls the clear sky under it."""
    pix, labels, proj = _latlong_sky(cloud_rows=slice(20, 40))
    camera = Camera(wb_red=cast[0], wb_blue=cast[1], vignetting=0.2, obstruction_deg=0.0, ghost=0.0)
    path, truth = _frame(tmp_path, "cast", pix, labels, proj, camera)
    image = load_sky_image(str(path))
    by = {m: _cloud_sky_accuracy(classify_image(image, classifier, method=m).labels, truth) for m in
          ("nbr", "adaptive")}  # fmt: skip
    assert by["adaptive"] >= 0.95
    assert by["nbr"] < 0.9


def test_overcast_frame_with_a_warm_or_cold_cast_is_all_cloud_by_adaptive(tmp_path, classifier):
    grey, glabels, gproj = _latlong_sky(grey=True)
    for wb in ((1.15, 0.85), (0.85, 1.15)):
        camera = Camera(wb_red=wb[0], wb_blue=wb[1], obstruction_deg=0.0)
        path, truth = _frame(tmp_path, "grey", grey, glabels, gproj, camera, sun=None)
        result = classify_image(load_sky_image(str(path)), classifier, method="adaptive")
        assert _cloud_sky_accuracy(result.labels, truth) >= 0.97
        assert result.decision is not None and result.decision.populations == "cloud"


def test_cli_method_option_is_recorded_and_bad_values_exit_2(tmp_path, runner):
    pix, labels, proj = _latlong_sky(cloud_rows=slice(20, 40))
    path, _ = _frame(tmp_path, "band", pix, labels, proj, Camera(obstruction_deg=0.0))
    result = invoke(runner, ["classify", str(path), "-c", str(CLASSIFIER), "--method", "nbr"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["method"] == "nbr" and summary["method_option"] == "nbr"
    result = invoke(runner, ["classify", str(path), "-c", str(CLASSIFIER)])
    assert json.loads(result.output)["method"] == "adaptive"
    bad = invoke(runner, ["classify", str(path), "-c", str(CLASSIFIER), "--method", "otsu"])
    assert bad.exit_code == 2 and "--method" in bad.output


def test_the_lens_circles_edge_pixels_take_the_sky_inside_them(tmp_path, classifier, monkeypatch):
    """JPEG keeps colour at half resolution in 8x8 blocks, and beside the circle's edge it mixes a deep
    blue sky with the black and the flare glow beyond: ln(B/R) falls from 1.8 to 1.0 over the last four
    pixels. Without the rule (switched off here) a quarter of the clear sky in the last three rings
    reads cloud; with it under 2 %, and a cloud bank on the horizon stays cloud."""
    import skytool.classify.cloudmask as cm

    pix, labels, proj = _latlong_sky()
    pix[..., 0] *= 0.4  # as blue as the real captures' clear sky (ln B/R about 1.8)
    pix[54:64, :128], labels[54:64, :128] = 0.6, CUMULUS  # a bank in the last 7 deg, half way round
    cam = Camera(surround=0.6, vignetting=0.0, obstruction_deg=0.0, ghost=0.0, jpeg_quality=70, mapping="equidistant")
    path, truth = _frame(tmp_path, "glow", pix, labels, proj, cam)
    image = load_sky_image(str(path))
    view = (image.theta < np.pi / 2) & ~image.masks["outside"]
    edge = np.logical_or.reduce(cm.edge_rings(view, 3))
    bank, clear = edge & (truth == CUMULUS), edge & (truth == CLEAR)
    assert np.count_nonzero(bank) > 100 and np.count_nonzero(clear) > 100
    cloud, _, _ = cloud_mask(image, classifier.config.work_size, "adaptive")
    assert np.mean(cloud[clear]) < 0.02 and np.mean(cloud[bank]) > 0.9
    monkeypatch.setattr(cm, "EDGE_PX", 0)
    before, _, _ = cloud_mask(image, classifier.config.work_size, "adaptive")
    assert np.mean(before[clear]) > 0.15 and np.mean(before[bank]) > 0.9


def test_the_edge_rings_are_the_pixels_within_so_many_steps_of_the_circle_or_an_obstruction():
    """Ring k holds the view's pixels k 4-connected steps from outside it, round the lens circle and
    round an obstruction's edge alike (scipy's taxicab distance transform, independently)."""
    from scipy import ndimage

    from skytool.classify.cloudmask import edge_rings

    yy, xx = np.mgrid[0:120, 0:130] + 0.5
    view = np.hypot(xx - 65, yy - 60) < 55
    view[80:, 20:50] = False  # a building on the circle's edge
    rings = edge_rings(view, 5)
    steps = ndimage.distance_transform_cdt(view, metric="taxicab")
    for k, ring in enumerate(rings, start=1):
        assert np.array_equal(ring, view & (steps == k))
    assert np.all(rings[0][79, 20:50]) and not np.any(rings[0][40:75, 40:90])


# -- obstructions ------------------------------------------------------------------------------------
def test_half_the_circle_obstructed_is_masked_by_a_mask_image_and_the_rest_classified(tmp_path, classifier):
    """A building fills the eastern half of the frame. Given as a mask (white = obstructed), its pixels
    are all masked and counted as obstructed, and the open half classifies as well as the same half of
    the unobstructed frame; left out, the building's dark pixels are read as sky or cloud."""
    pix, labels, proj = _latlong_sky(cloud_rows=slice(10, 30))
    cam = Camera(obstruction_deg=0.0, ghost=0.0, arm=False)
    img, truth = shoot(pix, labels, proj, SUN, cam, seed=1)
    yy, xx = np.mgrid[0 : cam.height, 0 : cam.width] + 0.5
    half = (xx > cam.cx) & (np.hypot(xx - cam.cx, yy - cam.cy) < cam.radius * 1.05)
    clear_path = tmp_path / "open.png"
    write_png(clear_path, img)
    blocked = img.copy()
    blocked[half] = (40, 38, 30)  # a dark wall
    frame = tmp_path / "wall.png"
    write_png(frame, blocked)
    mask = tmp_path / "wall_mask.png"
    write_png(mask, np.repeat((half * 255).astype(np.uint8)[..., None], 3, axis=2))

    open_half = (truth != MASKED) & ~half
    plain = classify_image(load_sky_image(str(clear_path)), classifier).labels
    image = load_sky_image(str(frame), obstruction=str(mask))
    result = classify_image(image, classifier)
    sky_half = (truth != MASKED) & half
    assert np.all(result.labels[sky_half] == MASKED)
    assert image.mask_counts()["obstructed"] >= 0.95 * np.count_nonzero(sky_half)
    assert result.summary(image)["masked_pixels"]["obstructed"] == image.mask_counts()["obstructed"]
    t = np.where(open_half, truth, MASKED)
    assert _cloud_sky_accuracy(result.labels, t) >= _cloud_sky_accuracy(plain, t) - 0.02
    # with no file the dark wall on the horizon is found; with "none" it is classified as cloud or sky
    found = load_sky_image(str(frame))
    assert found.obstruction_source == "found" and image.obstruction_source == "file"
    assert np.count_nonzero(found.masks["obstructed"] & sky_half) >= 0.95 * np.count_nonzero(sky_half)
    assert not np.any(found.masks["obstructed"] & open_half)
    unmasked = classify_image(load_sky_image(str(frame), obstruction="none"), classifier).labels
    assert np.count_nonzero(unmasked[sky_half] != MASKED) > 0.5 * np.count_nonzero(sky_half)
    # the same frame as HDR: searched only when asked ("auto"), so that no HDR result moves unasked
    from skytool.io.exr import read_image, write_exr

    hdr = tmp_path / "wall.exr"
    write_exr(hdr, np.ascontiguousarray(read_image(str(frame)).pixels[..., :3]), {})
    assert load_sky_image(str(hdr)).obstruction_source == "none"
    asked = load_sky_image(str(hdr), obstruction="auto")
    assert asked.obstruction_source == "found"
    assert np.count_nonzero(asked.masks["obstructed"] & sky_half) >= 0.95 * np.count_nonzero(sky_half)


def test_an_8bit_frames_skyline_and_camera_arm_are_found_without_a_file(tmp_path, classifier, runner):
    """The camera simulator's skyline (blocks up to 12 deg high) and its arm across the circle: with no
    obstruction option, 95 % of their pixels are masked as obstructed and no open-sky pixel is; with
    ``none`` nothing is, and the summary says where the mask came from."""
    pix, labels, proj = _latlong_sky(cloud_rows=slice(20, 34))
    cam = Camera(obstruction_deg=12.0, arm=True, ghost=0.0)
    path, truth = _frame(tmp_path, "skyline", pix, labels, proj, cam)
    image = load_sky_image(str(path))
    sky = (image.theta < np.pi / 2) & ~image.masks["outside"]
    blocked, open_sky = sky & (truth == MASKED), sky & (truth != MASKED)
    assert np.count_nonzero(blocked) > 2000  # (the draw has a skyline and an arm)
    got = image.masks["obstructed"]
    assert np.count_nonzero(got & blocked) >= 0.95 * np.count_nonzero(blocked)
    assert np.count_nonzero(got & open_sky) <= 1e-3 * np.count_nonzero(open_sky)
    result = classify_image(image, classifier)
    assert result.summary(image)["obstruction"] == "found"
    assert result.summary(image)["masked_pixels"]["obstructed"] == np.count_nonzero(got)
    off = load_sky_image(str(path), obstruction="none")
    assert "obstructed" not in off.masks and off.obstruction_source == "none"
    for option, source in (("none", "none"), ("auto", "found")):
        res = invoke(runner, ["classify", str(path), "-c", str(CLASSIFIER), "--obstruction", option])
        assert res.exit_code == 0 and json.loads(res.output)["obstruction"] == source, res.output


def test_the_camera_arm_does_not_flood_a_deep_blue_zenith_darker_than_the_bright_side(tmp_path):
    """A clear sky whose zenith, out to 55 deg, is 0.2 of the bright side's luminance (a deep blue sky
    beside a low sun's bright half): the arm across the circle is found, and the dark zenith it touches
    is not taken with it (before, the growth from the arm masked the whole zenith: rustig koppie lost
    20-29 % of its sky so on 3 of 8 camera frames)."""
    from skytool.photo.obstruction import DARK_GROW, DARK_SEED

    pix, labels, proj = _latlong_sky()
    theta = np.broadcast_to(proj.angles()[0], labels.shape)
    pix[theta < np.radians(55.0)] *= np.float32(0.35)
    cam = Camera(obstruction_deg=0.0, arm=True, ghost=0.0, bloom=0.0, vignetting=0.0)
    path, truth = _frame(tmp_path, "arm", pix, labels, proj, cam)
    image = load_sky_image(str(path))
    sky = (image.theta < np.pi / 2) & ~image.masks["outside"]
    lum = image.pixels[..., :3] @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    level = np.quantile(lum[sky], 0.75)
    zenith = sky & (truth != MASKED) & (image.theta < np.radians(50.0))
    # the zenith lies between the seed and the growth levels: the case the growth's reach decides
    assert DARK_SEED * level < np.median(lum[zenith]) < DARK_GROW * level
    blocked, open_sky = sky & (truth == MASKED), sky & (truth != MASKED)
    got = image.masks["obstructed"]
    assert np.count_nonzero(got & blocked) >= 0.95 * np.count_nonzero(blocked)
    assert np.count_nonzero(got & open_sky) <= 1e-3 * np.count_nonzero(open_sky)


@pytest.mark.parametrize(("where", "level"), [("overhead", 0.05), ("horizon", 0.45)])
def test_dark_cloud_overhead_or_grey_cloud_on_the_horizon_is_no_obstruction(tmp_path, where, level):
    """A silhouette is both very dark and on the horizon: a patch as dark as a wall but overhead, and a
    grey cloud bank on the horizon at 0.45 of the sky's level, are not masked."""
    pix, labels, proj = _latlong_sky()
    theta = np.broadcast_to(proj.angles()[0], labels.shape)
    rows = theta < np.radians(20) if where == "overhead" else (theta > np.radians(80)) & (theta < np.pi / 2)
    median = float(np.median((pix @ np.array([0.2126, 0.7152, 0.0722]))[labels != MASKED]))
    pix[rows] = np.float32(level * median)
    labels[rows] = CUMULUS
    path, _ = _frame(tmp_path, "dark", pix, labels, proj, Camera(obstruction_deg=0.0, arm=False, ghost=0.0))
    image = load_sky_image(str(path))
    assert image.obstruction_source == "none" and "obstructed" not in image.masks


def test_a_horizon_table_masks_below_its_skyline_round_the_circle(tmp_path, classifier):
    """30 deg of skyline from azimuth 350 through north to 10 (the table wraps through 360), none
    elsewhere: exactly the pixels below it are masked, for a lat-long image as for any other."""
    from skytool.photo.obstruction import obstructed_pixels

    table = tmp_path / "horizon.csv"
    table.write_text("azimuth_deg,elevation_deg\n10,30\n11,0\n349,0\n350,30\n")
    pix, _, _ = _latlong_sky()
    path = tmp_path / "sky.exr"
    from skytool.io.exr import write_exr

    write_exr(path, pix, {"projection": "latlong"})
    image = load_sky_image(str(path), obstruction=str(table), sun=SUN)
    theta, phi = image.theta, image.phi
    az = np.degrees(phi) % 360.0
    elev = 90.0 - np.degrees(theta)
    inside = ((az <= 10) | (az >= 350)) & (elev < 30 - 0.2) & (elev > 0)
    outside = ~(((az < 11) | (az > 349)) & (elev < 30.2))
    got = image.masks["obstructed"]
    assert np.all(got[inside]) and not np.any(got[outside & (elev > 0)])
    assert np.array_equal(obstructed_pixels(str(table), theta, phi, theta.shape) & (elev > 0), got)
    summary = classify_image(image, classifier).summary(image)
    assert summary["masked_pixels"]["obstructed"] == int(got.sum())


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("h.csv", "azimuth,elevation\n0,10\n", "azimuth_deg and elevation_deg"),
        ("h.csv", "azimuth_deg,elevation_deg\n0,10\n", "at least two rows"),
        ("h.csv", "azimuth_deg,elevation_deg\n0,10\n400,5\n", "[0, 360]"),
        ("h.csv", "azimuth_deg,elevation_deg\n0,ten\n90,5\n", "numbers"),
        ("h.txt", "0 10\n", "image mask or a horizon table"),
    ],
)
def test_bad_obstruction_files_are_one_line_errors_naming_the_file(tmp_path, runner, name, text, message):
    pix, _, _ = _latlong_sky()
    from skytool.io.exr import write_exr

    write_exr(tmp_path / "sky.exr", pix, {"projection": "latlong"})
    bad = tmp_path / name
    bad.write_text(text)
    res = invoke(runner, ["classify", str(tmp_path / "sky.exr"), "-c", str(CLASSIFIER), "--obstruction", str(bad)])
    assert res.exit_code == 1 and message in res.output and name in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1


def test_an_obstruction_mask_of_another_size_or_covering_the_sky_is_refused(tmp_path):
    pix, _, _ = _latlong_sky()
    from skytool.io.exr import write_exr

    write_exr(tmp_path / "sky.exr", pix, {"projection": "latlong"})
    small = tmp_path / "small.png"
    write_png(small, np.zeros((10, 20, 3), dtype=np.uint8))
    with pytest.raises(SkytoolError, match=r"20x10, the image 256x128"):
        load_sky_image(str(tmp_path / "sky.exr"), obstruction=str(small), sun=SUN)
    white = tmp_path / "white.png"
    write_png(white, np.full((128, 256, 3), 255, dtype=np.uint8))
    with pytest.raises(SkytoolError, match="covers the whole sky"):
        load_sky_image(str(tmp_path / "sky.exr"), obstruction=str(white), sun=SUN)


# -- cloud types and nearly clear skies on real captures ---------------------------------------------
def test_kloofendal_fair_weather_cumulus_is_cumulus(classifier):
    """The CC0 capture shows detached fair-weather cumulus (about 15 % of the sky within 70 deg of the
    zenith): with no options its dominant type is cumulus, and its cloud edges are not an ice layer.
    Before the whole-sky type rules, the same classifier called it stratocumulus (Sc 8.3, Cu 2.4, Ci 4.1 %);
    the two-stage method called it cirrus (its thin cloud edges)."""
    image = load_sky_image(str(KLOOFENDAL))
    for method in ("auto", "kmeans", "adaptive"):
        result = classify_image(image, classifier, method=method)
        assert result.dominant == "cumulus", method
        assert result.fractions["cumulus"] > 2 * result.fractions["cirrus"], method
        assert result.fractions["stratocumulus"] == 0.0, method


def test_rustig_koppie_nearly_clear_capture_aureole_is_sky(shared, classifier):
    """Two small clouds near the horizon, a bright aureole round the sun (28 deg up): the aureole is
    smooth sky fading from the sun, not cirrus (the classifier read 9.6 % cloud before the aureole rule).
    The default picks ``adaptive`` for this capture (its sky is not a Hosek-Wilkie sky); the hazy last
    few degrees above the horizon, which it read as cloud (4.1 %), need twice the contrast now."""
    image = load_sky_image(str(shared / "datasets" / "hdr_skies" / "rustig_koppie_puresky_1k.hdr"))
    kmeans = classify_image(image, classifier, method="kmeans")
    assert 1.0 - kmeans.fractions["clear"] < 0.03
    default = classify_image(image, classifier)
    assert default.method == "adaptive"
    assert default.dominant == "clear"
    assert 1.0 - default.fractions["clear"] < 0.03


def test_a_sky_with_no_red_reads_no_bluer_than_the_ceiling():
    """A pixel whose red channel is zero (a capture's colour conversion clipped it) reads ln(B/R) at the
    ceiling, not at the floor that keeps the logarithm finite (ln 1000 and more); an ordinary blue sky,
    B/R = 3, reads ln 3; black reads neutral; red-only reads the negative ceiling."""
    rgb = np.array([[0.0, 0.3, 0.9], [0.3, 0.5, 0.9], [0.0, 0.0, 0.0], [0.9, 0.2, 0.0]], dtype=np.float32)
    b = log_blue_red(rgb)
    assert b[0] == pytest.approx(LBR_CEILING)
    assert b[1] == pytest.approx(np.log(3.0), abs=1e-3)
    assert b[2] == pytest.approx(0.0)
    assert b[3] == pytest.approx(-LBR_CEILING)


def test_evening_road_s_cloudlets_are_cloud_where_its_clear_sky_has_no_red(shared, classifier):
    """Evening road's clear sky has a red channel of zero: ln(B/R) there measured the floor (7-8), and
    the clear-sky surface fitted to it ran through the cloudlets near the horizon (82.6 % cloud-vs-sky
    against its labels). With the ceiling it follows the sky."""
    capture = shared / "datasets" / "hdr_skies" / "evening_road_01_puresky_1k.hdr"
    image = load_sky_image(str(capture))
    truth = read_label_map(LABELS / "evening_road_01_labels.png", image)
    result = classify_image(image, classifier, method="adaptive")
    assert _cloud_sky_accuracy(result.labels, truth) > 0.9
    # The surface (a smooth fit) may overshoot the ceiling a little; it had reached 6.8.
    assert np.quantile(result.decision.clear_level, 0.95) < LBR_CEILING + 0.5


def test_a_hazy_horizon_band_is_sky_and_a_cloud_in_it_is_cloud(tmp_path, classifier):
    """The last 3 deg above the horizon whitened by haze over half the horizon (ln B/R 0.3 below the
    sky's trend, more than the 0.2 contrast of cloud elsewhere, and not round the whole horizon, so the
    smooth surface cannot follow it): sky. A white cloud in the same band, and one higher up with
    the haze's own colour offset, are cloud."""
    from skytool.io.exr import write_exr

    pix, labels, proj = _latlong_sky()
    theta = np.broadcast_to(proj.angles()[0], labels.shape)
    elevation = 90.0 - np.degrees(theta)
    haze = (elevation > 0) & (elevation < 3.0)
    haze[:, 128:] = False
    pix[haze] *= np.array([1.1, 1.0, 0.8], dtype=np.float32)  # ln(B/R) down by 0.32
    cloud = (slice(62, 64), slice(100, 130))  # 0-3 deg up, 42 deg wide
    pix[cloud] = 0.6
    labels[cloud] = 1
    high = (slice(36, 48), slice(170, 230))  # 22-39 deg up, as off the sky's colour as the haze
    pix[high] *= np.array([1.1, 1.0, 0.8], dtype=np.float32)
    labels[high] = 1
    write_exr(tmp_path / "haze.exr", np.ascontiguousarray(pix), {"projection": "latlong"})
    image = load_sky_image(str(tmp_path / "haze.exr"), sun=SUN)
    result = classify_image(image, classifier, method="adaptive")
    said = (result.labels != CLEAR) & (result.labels != MASKED)
    assert np.mean(said[haze & (labels == CLEAR)]) < 0.05
    assert np.mean(said[cloud]) > 0.9 and np.mean(said[high]) > 0.8  # (its rim blurs into the sky)


def test_auto_keeps_the_classifier_for_a_hosek_sky_and_not_for_a_real_capture(tmp_path, classifier):
    """``auto`` on HDR: the classifier's features are ratios to the fitted Hosek-Wilkie clear sky; where
    that fit explains the clear pixels (a render) it decides, where it does not (a real capture's haze
    and colour processing) the image-based reference does. The summary says which and why."""
    from skytool.classify.cloudmask import AUTO_MAX_HOSEK_RESIDUAL
    from skytool.render.envmap import render_sky, write_envmap
    from skytool.sky import make_sky

    sky = make_sky("hosek", turbidity=4.0, albedo=0.3, sun_elevation_deg=35.0)
    path = tmp_path / "clear.exr"
    write_envmap(render_sky(sky, LatLong(256), sun_from_angles(35.0, 200.0)), str(path))
    render = classify_image(load_sky_image(str(path)), classifier)
    assert render.method == "kmeans"
    assert "kmeans" in render.method_note
    capture = load_sky_image(str(KLOOFENDAL))
    result = classify_image(capture, classifier)
    assert result.method == "adaptive"
    summary = result.summary(capture)
    assert "adaptive" in summary["method_choice"] and str(AUTO_MAX_HOSEK_RESIDUAL) in summary["method_choice"]
    # Asked for by name, each method is what runs.
    assert classify_image(capture, classifier, method="kmeans").method == "kmeans"


@pytest.mark.parametrize("method", ["auto", "adaptive"])
def test_clear_sunrise_is_clear_not_overcast(tmp_path, classifier, method):
    """A clear sky with the sun 0.7 deg up is nowhere as blue as a clear noon sky, but it runs from red
    by the sun to blue opposite: that is not a grey overcast (the adaptive method called it 100 % cloud)."""
    from skytool.render.envmap import render_sky, write_envmap
    from skytool.sky import make_sky

    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=0.7)
    path = tmp_path / "sunrise.exr"
    write_envmap(render_sky(sky, LatLong(512), sun_from_angles(0.7, 100.0)), str(path))
    result = classify_image(load_sky_image(str(path)), classifier, method=method)
    assert 1.0 - result.fractions["clear"] < 0.03
    assert result.decision is None or "no blue sky" not in " ".join(result.decision.notes)


def test_grey_cloud_as_blue_as_the_sky_but_darker_is_cloud(tmp_path, classifier):
    """A patch of cloud with the sky's own colour at 60 % of its luminance (a shadowed base lit by the
    blue sky): no colour rule sees it; the adaptive luminance cue does. A clear sky through a camera
    with strong vignetting (a smooth fall of light to the rim) gains no cloud from it."""
    pix, labels, proj = _latlong_sky()
    patch = (slice(30, 44), slice(40, 110))  # 14 deg high, 100 deg wide
    pix[patch] *= 0.6
    labels[patch] = 1
    camera = Camera(vignetting=0.1, obstruction_deg=0.0, ghost=0.0, bloom=0.0)
    image, result, truth = _adaptive_frame(tmp_path, "grey", pix, labels, proj, camera, classifier)
    on_band = truth == 1
    assert np.mean(result.labels[on_band] != CLEAR) > 0.9
    assert _cloud_sky_accuracy(result.labels, truth) >= 0.95
    nbr = classify_image(image, classifier, method="nbr")
    assert np.mean(nbr.labels[on_band] != CLEAR) < 0.1
    clear_pix, clear_labels, _ = _latlong_sky()
    vignetted = Camera(vignetting=0.4, obstruction_deg=0.0, ghost=0.0, bloom=0.0)
    _, result, truth = _adaptive_frame(tmp_path, "vignetted", clear_pix, clear_labels, proj, vignetted, classifier)
    assert _cloud_sky_accuracy(result.labels, truth) >= 0.97


@pytest.mark.parametrize("exposure", [1.5, 3.0])
def test_the_white_halo_round_a_clipped_sun_in_a_clear_sky_is_sky(tmp_path, classifier, exposure):
    """Exposed bright, the sun clips into a wide white bloom and, around it, a halo of glare that is
    whiter than the sky but not clipped: both are the sun's, where the sky beyond is clear (before, the
    halo read as a ring of cloud). A cloud beyond the halo stays cloud."""
    pix, labels, proj = _latlong_sky(sun_disc=True, cloud_rows=slice(54, 62))  # 76-87 deg from the zenith
    camera = Camera(exposure=exposure, bloom=0.05, ghost=0.0, obstruction_deg=0.0, vignetting=0.1)
    image, result, truth = _adaptive_frame(tmp_path, "halo", pix, labels, proj, camera, classifier)
    assert image.sun is not None
    gamma = _degrees_to(image.theta, image.phi, image.sun.direction)
    near = (truth == CLEAR) & (gamma < 30.0)
    assert np.mean(result.labels[near] == CLEAR) > 0.97
    assert np.mean(result.labels[truth == 1] != CLEAR) > 0.9


def test_a_veil_a_little_less_blue_and_a_little_darker_than_the_sky_is_cloud(tmp_path, classifier):
    """The colour and darkness cues add: a patch 0.7 of the way to cloud in colour (ln B/R 0.14 below
    the sky, against a contrast of 0.2) and 0.7 in darkness (ln B 0.28 below, against 0.4) is cloud;
    a patch with only its colour (ln B 0.07 below) or only its darkness (0.21) is sky."""
    pix, labels, proj = _latlong_sky()
    colour = np.array([np.exp(0.07), 1.0, np.exp(-0.07)], dtype=np.float32)  # ln(B/R) down by 0.14
    both, tint, dim = (slice(30, 42), slice(20, 80)), (slice(30, 42), slice(100, 160)), (slice(30, 42), slice(180, 240))
    pix[both] *= colour * np.float32(np.exp(-0.21))
    pix[tint] *= colour
    pix[dim] *= np.float32(np.exp(-0.21))
    labels[both] = 1
    camera = Camera(vignetting=0.1, obstruction_deg=0.0, ghost=0.0, bloom=0.0)
    _, result, _ = _adaptive_frame(tmp_path, "veil", pix, labels, proj, camera, classifier)
    cloud = result.labels != CLEAR
    _, marks = shoot(*_marked(pix, (both, tint, dim)), proj, SUN, camera, seed=1)
    assert np.mean(cloud[marks == 1]) > 0.8  # measured 0.86; 0.0 with the cues apart
    assert np.mean(cloud[marks == 2]) < 0.1
    assert np.mean(cloud[marks == 3]) < 0.1


def test_a_cloud_base_darker_in_blue_only_is_cloud_where_the_red_is_zero(tmp_path, classifier):
    """Where the red channel is zero (evening road's colour conversion clipped it), ln(B/R) sits at its
    ceiling on the clear sky and on pale cloud alike. A cloud base 40 % darker in blue and 15 % greener
    than the sky, its luminance 5 % up, is found by the darker cue in ln B (in ln L it was missed)."""
    pix, labels, proj = _latlong_sky()
    pix[..., 0] = 0.0
    base = (slice(30, 42), slice(40, 200))
    pix[base] *= np.array([1.0, 1.15, 0.6], dtype=np.float32)
    labels[base] = 2
    camera = Camera(vignetting=0.1, obstruction_deg=0.0, ghost=0.0, bloom=0.0, wb_red=1.0, wb_blue=1.0)
    _, result, truth = _adaptive_frame(tmp_path, "base", pix, labels, proj, camera, classifier)
    cloud = result.labels != CLEAR
    assert np.mean(cloud[truth == 2]) > 0.8
    assert np.mean(cloud[truth == CLEAR]) < 0.02


def test_a_lone_speck_that_only_darkness_finds_is_sky(tmp_path, classifier, monkeypatch):
    """A patch only the darker cue finds (the sky's colour at 0.55 of its light), under a thousandth of
    the sky and touching no other cloud, is sky; the same patch beside a white cloud, and a large one,
    stay cloud. With the rule switched off the lone speck reads cloud."""
    import skytool.classify.cloudmask as cm

    pix, labels, proj = _latlong_sky()
    lone, beside, large = (
        (slice(20, 23), slice(30, 33)),
        (slice(20, 23), slice(120, 123)),
        (slice(40, 50), slice(180, 230)),
    )
    for patch in (lone, beside, large):
        pix[patch] *= np.float32(0.55)
    pix[20:23, 123:130], labels[20:23, 123:130] = 0.6, 1  # white cloud beside the second patch
    labels[beside], labels[large] = 1, 1
    camera = Camera(vignetting=0.1, obstruction_deg=0.0, ghost=0.0, bloom=0.0, noise=0.001)
    _, marks = shoot(*_marked(pix, (lone, beside, large)), proj, SUN, camera, seed=1)
    sky = np.count_nonzero(marks != MASKED)
    assert 0 < np.count_nonzero(marks == 1) < cm.DARK_SPECK_SHARE * sky
    for share, lone_cloud in ((cm.DARK_SPECK_SHARE, False), (0.0, True)):
        monkeypatch.setattr(cm, "DARK_SPECK_SHARE", share)
        _, result, _ = _adaptive_frame(tmp_path, "specks", pix, labels, proj, camera, classifier)
        cloud = result.labels != CLEAR
        assert (np.mean(cloud[marks == 1]) > 0.5) == lone_cloud
        assert np.mean(cloud[marks == 2]) > 0.7 and np.mean(cloud[marks == 3]) > 0.9


def test_a_sunlit_veil_a_little_less_blue_and_brighter_than_the_sky_is_cloud(tmp_path, classifier, monkeypatch):
    """Brightness adds too, at less weight than darkness: a patch 0.7 of the way to cloud in colour
    (ln B/R 0.14 below the sky) and 0.6 brighter in ln L (0.6 of ``BRIGHT_CONTRAST``) is cloud, and
    without the brightness cue it is not; the colour alone, or the brightness alone with the sky's
    colour (a bright patch of haze), is sky."""
    import skytool.classify.cloudmask as cloudmask

    assert 0.7 + 0.6 / cloudmask.BRIGHT_CONTRAST >= 1.0
    pix, labels, proj = _latlong_sky()
    colour = np.array([np.exp(0.07), 1.0, np.exp(-0.07)], dtype=np.float32)  # ln(B/R) down by 0.14
    lit, tint, bright = (
        (slice(30, 42), slice(20, 80)),
        (slice(30, 42), slice(100, 160)),
        (slice(30, 42), slice(180, 240)),
    )
    pix[lit] *= colour * np.float32(np.exp(0.6))
    pix[tint] *= colour
    pix[bright] *= np.float32(np.exp(0.6))
    labels[lit] = 1
    camera = Camera(vignetting=0.1, obstruction_deg=0.0, ghost=0.0, bloom=0.0)
    path, _ = _frame(tmp_path, "lit", pix, labels, proj, camera)
    _, marks = shoot(*_marked(pix, (lit, tint, bright)), proj, SUN, camera, seed=1)

    def shares() -> list[float]:
        cloud = classify_image(load_sky_image(str(path)), classifier, method="adaptive").labels != CLEAR
        return [float(np.mean(cloud[marks == k])) for k in (1, 2, 3)]

    lit_share, tint_share, bright_share = shares()
    assert lit_share > 0.8  # measured 0.95
    assert tint_share < 0.1 and bright_share < 0.1
    monkeypatch.setattr(cloudmask, "BRIGHT_CONTRAST", 1e9)
    assert shares()[0] < 0.1


def _marked(pix: np.ndarray, patches: tuple) -> tuple[np.ndarray, np.ndarray]:
    """``pix`` and a label map that numbers ``patches`` 1, 2, ... (0 elsewhere), to find them in a frame."""
    marks = np.zeros(pix.shape[:2], dtype=np.uint8)
    for i, patch in enumerate(patches, start=1):
        marks[patch] = i
    return pix, marks


@pytest.mark.parametrize("exposure", [1.0, 1.5])
def test_grey_cloud_in_the_halo_of_a_clipped_sun_stays_cloud(tmp_path, classifier, exposure):
    """The halo round a clipped sun is glare over clear sky, whiter and brighter than it; a cloud there,
    5-12 deg from the sun with the sky's colour at 0.7 of its luminance (wasteland's grey cloud beside
    its low sun), is darker, not glare, and stays cloud (before, the halo took it: under 1 % found).
    The clear sky round the sun stays sky."""
    pix, labels, proj = _latlong_sky(sun_disc=True)
    theta, phi, _ = proj.angles()
    theta = np.broadcast_to(theta, labels.shape)
    phi = np.broadcast_to(phi, labels.shape)
    gamma = _degrees_to(theta, phi, SUN.direction)
    grey = (gamma > 5.0) & (gamma < 12.0) & (theta < np.radians(45.0))  # the side above the sun (40 deg up)
    pix[grey] *= 0.7
    labels[grey] = 1
    camera = Camera(exposure=exposure, bloom=0.05, ghost=0.0, obstruction_deg=0.0, vignetting=0.1)
    image, result, truth = _adaptive_frame(tmp_path, "grey_halo", pix, labels, proj, camera, classifier)
    assert image.sun is not None
    g = _degrees_to(image.theta, image.phi, image.sun.direction)
    assert np.mean(result.labels[truth == 1] != CLEAR) > 0.6
    assert np.mean(result.labels[(truth == CLEAR) & (g < 30.0)] == CLEAR) > 0.98


@pytest.mark.parametrize("block", [1, 3, 8])
def test_the_distance_from_a_region_on_blocks_is_within_a_blocks_diagonal(block):
    """The bloom's ring on blocks: every pixel's distance within block * sqrt(2) of scipy's exact one
    (equal for a block of 1), 0 on the region, and on a frame whose size is no multiple of the block."""
    from scipy import ndimage

    from skytool.classify.sunzone import distance_from

    rng = np.random.default_rng(3)
    region = np.zeros((203, 157), dtype=bool)
    yy, xx = np.mgrid[0:203, 0:157]
    region |= (yy - 90) ** 2 + (xx - 70) ** 2 < 35**2
    region[rng.integers(0, 203, 12), rng.integers(0, 157, 12)] = True  # specks
    exact = ndimage.distance_transform_edt(~region)
    got = distance_from(region, block)
    assert got.shape == region.shape
    assert np.all(got[region] == 0)
    assert np.max(np.abs(got - exact)) <= block * np.sqrt(2) + 1e-6
    if block == 1:
        assert np.array_equal(got, exact)


@pytest.mark.parametrize("exposure", [1.0, 2.0])
def test_a_clear_sky_with_the_suns_bloom_and_lens_flare_ghost_reads_clear(tmp_path, classifier, exposure):
    """A hard case of the issue: a clear sky through a camera whose sun blooms (veiling glare) and throws
    a flare ghost across the centre at the simulator's strongest (0.5): the sun is found, and the
    frame reads clear with under 0.1 % cloud (measured 0.00-0.01 %; the ghost read as cloud before,
    0.2-0.4 %)."""
    pix, labels, proj = _latlong_sky(sun_disc=True)
    camera = Camera(exposure=exposure, bloom=0.05, ghost=0.5, obstruction_deg=0.0, vignetting=0.1)
    path, truth = _frame(tmp_path, "flare", pix, labels, proj, camera)
    image = load_sky_image(str(path))
    assert image.sun_source == "detected"
    result = classify_image(image, classifier)
    assert result.dominant == "clear"
    assert 1.0 - result.fractions["clear"] < 0.001
    assert _cloud_sky_accuracy(result.labels, truth) > 0.99


@pytest.mark.parametrize("case", ["grey cloud", "cloud band"])
def test_cloud_where_the_flare_ghost_falls_stays_cloud(tmp_path, classifier, case):
    """The ghost is a glow, brighter than the sky, the size of the sun's bloom, at the sun's mirror
    image through the lens centre (the same zenith angle, the opposite azimuth). A grey cloud there,
    darker than the sky (at 0.45 of it: under the simulator's strongest ghost, one at 0.6 is as bright
    as the sky and is taken for the ghost), and a band of cloud that runs through it and on beyond
    are cloud. Without the brightness check the grey cloud is erased."""
    pix, labels, proj = _latlong_sky(sun_disc=True)
    theta, phi, _ = proj.angles()
    theta = np.broadcast_to(theta, labels.shape)
    phi = np.broadcast_to(phi, labels.shape)
    mirror = sun_from_angles(SUN.elevation_deg, SUN.azimuth_deg + 180.0)
    at_mirror = _degrees_to(theta, phi, mirror.direction)
    if case == "grey cloud":
        cloud = at_mirror < 6.0
        pix[cloud] *= 0.45
    else:
        cloud = (np.abs(np.degrees(theta) - (90.0 - SUN.elevation_deg)) < 4.0) & (labels != MASKED)
        pix[cloud] = 0.6
    labels[cloud] = 1
    camera = Camera(bloom=0.05, ghost=0.5, obstruction_deg=0.0, vignetting=0.1)
    path, truth = _frame(tmp_path, "under_ghost", pix, labels, proj, camera)
    image = load_sky_image(str(path))
    assert image.sun_source == "detected"
    result = classify_image(image, classifier, method="adaptive")
    assert np.mean(result.labels[truth == 1] != CLEAR) > 0.9


def test_a_small_cloud_beside_a_sun_near_the_zenith_is_not_taken_for_its_ghost(tmp_path, classifier):
    """With the sun 80 deg up its mirror image through the lens centre (80 deg up, the opposite azimuth,
    20 deg from the sun) lies among its own glare and the clouds beside it: no region there is taken
    for the ghost, and a small white cloud on that point stays cloud."""
    sun = sun_from_angles(80.0, 120.0)
    pix, labels, proj = _latlong_sky()
    theta, phi, _ = proj.angles()
    theta = np.broadcast_to(theta, labels.shape)
    phi = np.broadcast_to(phi, labels.shape)
    gamma = _degrees_to(theta, phi, sun.direction)
    pix[gamma < 3.0] = 500.0
    mirror = sun_from_angles(80.0, 300.0)
    cloud = _degrees_to(theta, phi, mirror.direction) < 4.0
    pix[cloud] = 0.6
    labels[cloud] = 1
    camera = Camera(bloom=0.03, ghost=0.0, obstruction_deg=0.0, vignetting=0.1)
    path, truth = _frame(tmp_path, "zenith_sun", pix, labels, proj, camera, sun=sun)
    image = load_sky_image(str(path))
    assert image.sun is not None
    result = classify_image(image, classifier, method="adaptive")
    assert np.mean(result.labels[truth == 1] != CLEAR) > 0.9
