"""The volumetric path tracer against known answers, and its hard cases."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest
from conftest import invoke

from skytool.clouds.procedural import make_clouds
from skytool.clouds.types import CIRRUS, CUMULUS, TYPES, mie_blend
from skytool.clouds.volume import CloudVolume, load_volume, load_volumes
from skytool.render.volume import integrator, phase, rng, tracking
from skytool.render.volume.packing import pack
from skytool.render.volume.render import CloudSettings

R = 6371.0e3
NR = (np.empty((0, 3)), np.zeros(1, dtype=np.int64))  # no record of tentative collisions


def _type(g: float | None = None, ssa: float = 1.0, mie: bool = False):
    t = TYPES["cumulus"].optics() if mie else TYPES["cirrus"].optics()
    return t.with_(single_scattering_albedo=ssa, **({} if g is None else {"g": g}))


def slab(sigma: float, z0: float, z1: float, half: float = 5000.0, n: int = 8, **kw) -> CloudVolume:
    nz = 4
    ext = np.full((nz, n, n), sigma, np.float32)
    return CloudVolume(
        ext,
        np.zeros(ext.shape, np.uint8),
        (-half, -half, z0),
        (2 * half / n, 2 * half / n, (z1 - z0) / nz),
        [kw.pop("optics", _type())],
        curved=kw.pop("curved", False),
        interpolation=kw.pop("interpolation", "nearest"),
    )


def _sun_row(elevation: float, azimuth: float = 0.0, e0: float = 1.0, on: bool = True) -> np.ndarray:
    from skytool.geometry.frames import sun_direction

    d = sun_direction(elevation, azimuth)
    return np.array([*d, float(on), e0, e0, e0, 1.0, 0, 0, 0, 0, 0, 0, 8000.0, 1200.0])


def _trace(
    volumes, dirs, spp, sun, sky_value=0.0, max_bounces=1024, seed=0, camera=(0, 0, 0), solid=False, curved=False,
    peak="exact",
):  # fmt: skip
    p = pack(volumes, curved, forward_peak=peak)
    n = len(dirs)
    traced = integrator.Traced.zeros(n, 5)
    dirs = np.asarray(dirs, dtype=np.float64)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    zero = np.zeros_like(dirs)
    sky = np.full((16, 64, 3), float(sky_value))
    ground = np.array([0, 0, 0, 0, float(curved), float(solid)])
    rays = integrator.Rays(np.array(camera, float), dirs, zero, zero, np.arange(n, dtype=np.int64))
    integrator.render_pixels(p.medium, integrator.Light(sky, sun, ground), rays, spp, max_bounces, seed, traced)
    return traced


# -- tracking ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("interpolation", ["nearest", "trilinear"])
@pytest.mark.parametrize("majorant_scale", [1.0, 1000.0])
def test_ratio_and_delta_tracking_give_beer_lambert(interpolation, majorant_scale):
    sigma, z0, z1 = 2e-3, 1000.0, 1600.0  # optical depth 1.2 vertically
    v = slab(sigma, z0, z1, half=50e3, interpolation=interpolation)
    p = pack([v], curved=False)
    p.maj *= majorant_scale  # a loose majorant must not bias ratio tracking, only slow it
    state = rng.seed_state(1, 2)
    acc = np.zeros(2)
    o = np.array([0.0, 0.0, 0.0])
    for elevation in (90.0, 40.0):
        e = math.radians(elevation)
        d = np.array([0.0, math.cos(e), math.sin(e)])
        exact = math.exp(-sigma * (z1 - z0) / math.sin(e))
        n = 3000
        est = np.array(
            [tracking.transmittance(p.ext, p.typ, p.maj, p.gi, p.gf, o, d, state, acc, *NR) for _ in range(n)]
        )
        se = est.std() / math.sqrt(n) + 1e-12
        assert abs(est.mean() - exact) < 4 * se + 1e-9, (est.mean(), exact, se)
        escaped = np.mean(
            [
                tracking.free_flight(p.ext, p.typ, p.maj, p.gi, p.gf, o, d, state, acc, *NR)[0] == math.inf
                for _ in range(n)
            ]
        )
        assert abs(escaped - exact) < 4 * math.sqrt(exact * (1 - exact) / n)


def test_empty_and_zero_majorant_regions_cost_nothing_and_transmit_everything():
    v = slab(0.0, 1000.0, 2000.0)
    v.extinction[2:] = 0.0
    p = pack([v], curved=False)
    assert p.maj.max() == 0.0
    state = rng.seed_state(0, 0)
    acc = np.zeros(2)
    o, d = np.zeros(3), np.array([0.0, 0.0, 1.0])
    assert tracking.transmittance(p.ext, p.typ, p.maj, p.gi, p.gf, o, d, state, acc, *NR) == 1.0
    assert tracking.free_flight(p.ext, p.typ, p.maj, p.gi, p.gf, o, d, state, acc, *NR)[0] == math.inf


def test_majorant_bounds_every_lookup_over_the_curved_earth():
    from skytool.clouds.procedural import make_clouds

    v = make_clouds("cumulus", seed=2, extent=8000.0, voxel=200.0)
    p = pack([v], curved=True)
    rng = np.random.default_rng(0)
    lo, hi = p.gf[0, 12:15], p.gf[0, 15:18]
    pts = rng.uniform(lo, hi, size=(20000, 3))
    m0, mc = p.gf[0, 6:9], p.gf[0, 9:12]
    mnx, mny = p.gi[0, 8], p.gi[0, 9]
    worst = 0.0
    for x, y, z in pts:
        sigma, _ = tracking.lookup(p.ext, p.typ, p.gi, p.gf, 0, x, y, z)
        c = np.floor((np.array([x, y, z]) - m0) / mc).astype(int)
        mu = p.maj[(c[2] * mny + c[1]) * mnx + c[0]]
        worst = max(worst, sigma - mu)
    assert worst <= 1e-7
    assert p.maj.max() > 0


def test_a_low_ray_meets_a_layer_at_the_spherical_distance():
    h, elevation = 1000.0, 2.0
    ext = np.zeros((3, 400, 400), np.float32)
    ext[1] = 5.0  # a thin opaque sheet at 1005-1010 m
    v = CloudVolume(
        ext,
        np.zeros(ext.shape, np.uint8),
        (-40e3, -40e3, h),
        (200.0, 200.0, 5.0),
        [_type()],
        curved=True,
        interpolation="nearest",
    )
    p = pack([v], curved=True)
    e = math.radians(elevation)
    d = np.array([0.0, math.cos(e), math.sin(e)])
    state = rng.seed_state(0, 0)
    t, _ = tracking.free_flight(p.ext, p.typ, p.maj, p.gi, p.gf, np.zeros(3), d, state, np.zeros(2), *NR)
    sheet = h + 5.0
    spherical = math.sqrt((R + sheet) ** 2 - (R * math.cos(e)) ** 2) - R * math.sin(e)
    flat = sheet / math.sin(e)
    assert abs(t - spherical) < 250.0  # within a few mean free paths and a voxel
    assert abs(flat - spherical) > 1000.0  # the flat answer would be far off


# -- phase functions --------------------------------------------------------------------------------------


@pytest.mark.parametrize("g", [0.0, 0.3, -0.3, 0.9, -0.9, 0.99])
def test_hg_is_normalised(g):
    from scipy.integrate import quad

    total, _ = quad(lambda mu: 2 * math.pi * phase.hg_eval(mu, g), -1, 1, points=[1.0 if g > 0 else -1.0], limit=200)
    assert total == pytest.approx(1.0, rel=1e-6)


def test_hg_draine_blend_is_normalised():
    from scipy.integrate import quad

    t = np.array([[1.0, 1.0, *[mie_blend(20.0)[k] for k in ("g_hg", "g_draine", "alpha", "w_draine")], 1.0]])
    total, _ = quad(lambda mu: 2 * math.pi * phase.phase_eval(t, 0, mu), -1, 1, points=[0.99, 0.999], limit=400)
    assert total == pytest.approx(1.0, rel=1e-5)


@pytest.mark.parametrize("kind", ["hg 0.5", "hg -0.7", "hg 0.95", "mie"])
def test_phase_sampling_passes_a_chi_square_test(kind):
    from scipy.integrate import quad
    from scipy.stats import chisquare

    if kind == "mie":
        b = mie_blend(20.0)
        tp = np.array([[1.0, 1.0, b["g_hg"], b["g_draine"], b["alpha"], b["w_draine"], 1.0]])
    else:
        tp = np.array([[0.0, 1.0, float(kind.split()[1]), 0, 0, 0, 1.0]])
    state = rng.seed_state(3, 0)
    n = 100_000
    mu = np.array([phase.phase_sample_cos(tp, 0, state) for _ in range(n)])
    # bins equally spaced in the angle, so the forward peak is resolved
    edges = np.cos(np.linspace(np.pi, 0, 41))
    counts, _ = np.histogram(mu, bins=edges)
    probs = np.array(
        [
            quad(lambda m: 2 * math.pi * phase.phase_eval(tp, 0, m), a, b, limit=200)[0]
            for a, b in itertools.pairwise(edges)
        ]
    )
    expected = probs / probs.sum() * n
    keep = expected > 5
    stat = chisquare(counts[keep], expected[keep] * counts[keep].sum() / expected[keep].sum())
    assert stat.pvalue > 1e-3, stat


@pytest.mark.parametrize("g", [0.0, 1e-6, -1e-6, 0.999, -0.999, 1.0, -1.0])
@pytest.mark.parametrize("u", [0.0, 0.5, 1.0])
def test_hg_sampling_and_evaluation_never_give_nan(g, u):
    mu = phase.hg_sample_cos(g, u)
    assert math.isfinite(mu) and -1.0 <= mu <= 1.0
    for m in (-1.0, 0.0, mu, 1.0):
        value = phase.hg_eval(m, g)
        assert math.isfinite(value) and value >= 0.0
    out = np.empty(3)
    phase.rotate_about(np.array([0.0, 0.0, -1.0]), mu, 2 * math.pi * u, out)
    assert np.all(np.isfinite(out)) and abs(np.linalg.norm(out) - 1) < 1e-12


# -- light transport --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("mie", "peak"), [(False, "exact"), (True, "exact"), (True, "delta")])
def test_furnace_a_white_medium_under_a_unit_sky_is_one_everywhere(mie, peak):
    # optical depth 10 vertically; the camera is inside it
    v = slab(0.01, 0.0, 1000.0, half=4000.0, optics=_type(mie=mie, ssa=1.0))
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(24, 3))
    L, T, *_ = _trace([v], dirs, 256, _sun_row(30, on=False), sky_value=1.0, camera=(0, 0, 500.0), peak=peak)
    L = L + T[:, None]  # the scattered light plus the unit sky seen through the medium
    assert np.all(np.abs(L - 1.0) < 0.08)
    assert abs(L.mean() - 1.0) < 0.01


def test_single_scattering_matches_quadrature():
    from scipy.integrate import quad

    sigma, z0, z1, g, e_sun = 2e-3, 1000.0, 1500.0, 0.6, 40.0
    v = slab(sigma, z0, z1, half=200e3, optics=_type(g=g))
    sun = _sun_row(e_sun, 0.0)
    s = sun[:3]
    dirs = np.array([[0.0, 0.0, 1.0], [0.0, 0.5, 1.0], [0.3, -0.8, 1.0]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    runs = [_trace([v], dirs, 2048, sun, max_bounces=1, seed=k)[0][:, 1] for k in range(6)]
    got, se = np.mean(runs, axis=0), np.std(runs, axis=0) / math.sqrt(len(runs))
    for d, value, err in zip(dirs, got, se, strict=True):
        ta, tb = z0 / d[2], z1 / d[2]
        cos_t = float(d @ s)

        def f(t, d=d, cos_t=cos_t, ta=ta):
            z = t * d[2]
            return sigma * math.exp(-sigma * (t - ta)) * phase.hg_eval(cos_t, g) * math.exp(-sigma * (z1 - z) / s[2])

        exact, _ = quad(f, ta, tb)
        assert abs(value - exact) < 4 * err + 0.01 * exact, (value, exact, err)


def test_a_very_dense_cloud_finishes_in_bounded_time_with_finite_output():
    v = slab(1.0, 1000.0, 3000.0, half=8000.0, optics=_type(ssa=0.9999996, mie=True))  # 1 m-1 over 2 km
    dirs = np.array([[0.0, 0.0, 1.0], [0.1, 0.2, 1.0], [0.0, 1.0, 0.5]])
    t0 = time.perf_counter()
    L, T, dist, _ = _trace([v], dirs, 4, _sun_row(30.0), sky_value=1.0, max_bounces=1024)
    assert time.perf_counter() - t0 < 120.0
    assert np.all(np.isfinite(L)) and np.all(L >= 0) and np.all(T < 1e-6)
    assert np.all(np.abs(dist[:2] - 1000.0 / (dirs[:2, 2] / np.linalg.norm(dirs[:2], axis=1))) < 20.0)


def test_same_seed_same_image_for_any_thread_count():
    import numba

    v = slab(0.01, 1000.0, 1500.0)
    dirs = np.random.default_rng(2).normal(size=(16, 3)) * [1, 1, 0] + [0, 0, 1.5]
    a = _trace([v], dirs, 8, _sun_row(30.0), sky_value=0.5)[0]
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        b = _trace([v], dirs, 8, _sun_row(30.0), sky_value=0.5)[0]
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(a, b)
    c = _trace([v], dirs, 8, _sun_row(30.0), sky_value=0.5, seed=1)[0]
    assert not np.array_equal(a, c)


def test_sunlight_at_cloud_height_is_brighter_and_bluer_than_at_the_ground():
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.volume.packing import sun_vector

    row = sun_vector(sun_from_angles(20.0, 0.0), np.ones(3), 3.0, True)
    out = np.empty(3)
    integrator.sun_at(0.0, row, out)
    np.testing.assert_allclose(out, 1.0)
    integrator.sun_at(2000.0, row, out)
    assert np.all(out > 1.0) and out[2] > out[1] > out[0]
    integrator.sun_at(1e6, row, out)  # above the atmosphere: the extraterrestrial value, finite
    assert np.all(np.isfinite(out)) and np.all(out < 10)


# -- the renderer and its CLI -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cumulus(tmp_path_factory):
    from skytool.clouds.procedural import make_clouds

    path = tmp_path_factory.mktemp("clouds") / "cu.npz"
    make_clouds("cumulus", seed=4, coverage=0.4, extent=8000.0, voxel=200.0).save(path)
    return path


def test_make_clouds_is_reproducible_and_plausible(tmp_path, runner):
    args = ["make-clouds", "--type", "stratocumulus", "--coverage", "0.6", "--seed", "5", "--extent", "4000"]
    assert invoke(runner, [*args, "-o", str(tmp_path / "a.npz")]).exit_code == 0
    assert invoke(runner, [*args, "-o", str(tmp_path / "b.npz")]).exit_code == 0
    a, b = load_volume(tmp_path / "a.npz"), load_volume(tmp_path / "b.npz")
    np.testing.assert_array_equal(a.extinction, b.extinction)
    assert a.header["kind"] == "clouds" and a.header["generator"]["seed"] == 5
    assert abs((a.extinction.max(axis=0) > 0).mean() - 0.6) < 0.05
    lo, hi = a.height_range
    assert lo == pytest.approx(1500.0) and hi < 2100.0
    res = invoke(runner, ["make-clouds", "--type", "cirrus", "--coverage", "1.5", "-o", str(tmp_path / "c.npz")])
    assert res.exit_code == 2 and "--coverage" in res.output


def test_no_clouds_or_empty_clouds_is_the_clear_render_bit_for_bit(tmp_path, runner):
    from skytool.clouds.procedural import make_clouds
    from skytool.io.exr import read_image

    make_clouds("cumulus", coverage=0.0, extent=2000.0).save(tmp_path / "empty.npz")
    base = ["render-envmap", "--width", "64", "--sun-elevation", "30", "--sun-azimuth", "100"]
    assert invoke(runner, [*base, "-o", str(tmp_path / "clear.exr")]).exit_code == 0
    res = invoke(runner, [*base, "--clouds", str(tmp_path / "empty.npz"), "-o", str(tmp_path / "e.exr")])
    assert res.exit_code == 0 and "empty" in res.output
    a, b = read_image(tmp_path / "clear.exr"), read_image(tmp_path / "e.exr")
    np.testing.assert_array_equal(a.pixels, b.pixels)
    assert "clouds" not in b.metadata["effects"]


def test_cloudy_render_labels_transmittance_and_effects(tmp_path, runner, cumulus):
    from skytool.io.exr import read_image

    out = tmp_path / "c.exr"
    res = invoke(
        runner,
        [
            "render-envmap", "--width", "96", "--sun-elevation", "35", "--sun-azimuth", "120", "--clouds", str(cumulus),
            "--spp", "4", "--channels", "label,transmittance,distance", "-v", "-o", str(out),
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "clouds_trace" in res.output
    img = read_image(out)
    ch = {n: i for i, n in enumerate(img.channels)}
    label, trans, dist = (img.pixels[..., ch[k]] for k in ("label", "transmittance", "distance"))
    sky = slice(0, 24)
    assert set(np.unique(label[sky])) <= {0.0, float(CUMULUS)} and np.any(label[sky] == CUMULUS)
    assert np.all(label[24:] == 255)  # below the horizon: masked
    cloudy = label[sky] == CUMULUS
    assert np.all(trans[sky][cloudy] < 0.96) and np.all(trans[sky][~cloudy] > 0.94)
    assert np.all(dist[sky][cloudy] > 1000.0)
    assert np.all(np.isfinite(img.pixels))
    effects = img.metadata["effects"].split(",")
    assert {"clouds", "multiple_scattering", "cloud_sun_light"} <= set(effects)
    assert img.metadata["cloud_spp"] == 4


def test_single_scattering_and_sun_switches_are_recorded(tmp_path, runner, cumulus):
    from skytool.io.exr import read_image

    base = ["render-envmap", "--width", "32", "--sun-elevation", "35", "--clouds", str(cumulus), "--spp", "1"]
    assert invoke(runner, [*base, "--max-bounces", "1", "--no-sun-light", "-o", str(tmp_path / "a.exr")]).exit_code == 0
    effects = read_image(tmp_path / "a.exr").metadata["effects"].split(",")
    assert "single_scattering" in effects and "cloud_sun_light" not in effects


def test_scene_file_drives_the_render_and_unknown_keys_are_named(tmp_path, runner, cumulus):
    import shutil

    from skytool.io.exr import read_image

    shutil.copy(cumulus, tmp_path / "cu.npz")  # a scene's files lie inside its folder
    cumulus = tmp_path / "cu.npz"
    scene = tmp_path / "scene.toml"
    scene.write_text(
        f'[sky]\nmodel = "hosek"\nturbidity = 4.0\n[sun]\nelevation = 25.0\nazimuth = 200.0\n'
        f'[clouds]\nfiles = ["{cumulus}"]\nspp = 2\n[render]\nwidth = 32\nchannels = ["label"]\n'
    )
    res = invoke(runner, ["render-envmap", "--scene", str(scene), "-o", str(tmp_path / "s.exr")])
    assert res.exit_code == 0, res.output
    img = read_image(tmp_path / "s.exr")
    assert img.metadata["sun_elevation_deg"] == 25.0 and img.width == 32 and "label" in img.channels
    assert img.metadata["cloud_spp"] == 2
    # an option on the command line overrides the scene
    res = invoke(
        runner, ["render-envmap", "--scene", str(scene), "--sun-elevation", "10", "-o", str(tmp_path / "t.exr")]
    )
    assert read_image(tmp_path / "t.exr").metadata["sun_elevation_deg"] == 10.0
    for text, name in (
        ("[sky]\nmodle = 'hosek'\n", "sky.modle"),
        ("[camera]\nx = 1\n", "[camera]"),
        ("[clouds]\nspp = 'many'\n", "clouds.spp"),
    ):
        scene.write_text(text)
        res = invoke(runner, ["render-envmap", "--scene", str(scene), "-o", str(tmp_path / "u.exr")])
        assert res.exit_code == 2 and name in res.output and "--scene" in res.output, res.output


def test_a_scene_sets_the_denoiser_and_a_target_error_and_the_command_line_overrides_either(tmp_path, runner, cumulus):
    import shutil

    from skytool.io.exr import read_image

    shutil.copy(cumulus, tmp_path / "cu.npz")
    scene = tmp_path / "scene.toml"
    base = '[sun]\nelevation = 30.0\n[render]\nwidth = 24\n[clouds]\nfiles = ["cu.npz"]\n'

    def render(text: str, *extra: str) -> dict:
        scene.write_text(base + text)
        out = tmp_path / "o.exr"
        out.unlink(missing_ok=True)
        res = invoke(runner, ["render-envmap", "--scene", str(scene), "--no-progress", "-o", str(out), *extra])
        assert res.exit_code == 0, res.output
        return read_image(out).metadata

    m = render("spp = 2\ndenoise = true\n")
    assert m["cloud_denoised"] is True and m["cloud_spp"] == 2
    assert not render("spp = 2\ndenoise = true\n", "--no-denoise").get("cloud_denoised", False)
    m = render("target_error = 0.5\nmax_spp = 64\n")
    assert m["cloud_spp"] == "adaptive" and m["cloud_target_error"] == 0.5 and m["cloud_max_spp"] == 64
    # a fixed --spp on the command line replaces the scene's target error, and the other way round
    assert render("target_error = 0.5\nmax_spp = 64\nmax_time = 9.0\n", "--spp", "3")["cloud_spp"] == 3
    assert render("spp = 3\n", "--target-error", "0.5")["cloud_spp"] == "adaptive"
    for text, name in (("target_error = 0.0\n", "clouds.target_error"), ("denoise = 1\n", "clouds.denoise")):
        scene.write_text(base + text)
        res = invoke(runner, ["render-envmap", "--scene", str(scene), "-o", str(tmp_path / "u.exr")])
        assert res.exit_code == 2 and name in res.output, res.output


def test_overlapping_volumes_and_foreign_files_are_refused(tmp_path, runner, cumulus):
    base = ["render-envmap", "--width", "16", "--sun-elevation", "30", "-o", str(tmp_path / "x.exr")]
    import shutil

    shutil.copy(cumulus, tmp_path / "copy.npz")  # the same volume twice, from two files
    res = invoke(runner, [*base, "--clouds", str(cumulus), "--clouds", str(tmp_path / "copy.npz")])
    assert res.exit_code == 2 and "overlap" in res.output
    np.savez(tmp_path / "foreign.npz", x=np.zeros(2))
    res = invoke(runner, [*base, "--clouds", str(tmp_path / "foreign.npz")])
    assert res.exit_code == 1 and "foreign.npz" in res.output


def test_thin_cirrus_is_labelled_and_lets_the_sky_through(tmp_path):
    from skytool.clouds.procedural import make_clouds
    from skytool.geometry import LatLong
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.cloudy import render_cloudy
    from skytool.sky import make_sky

    v = make_clouds("cirrus", seed=1, coverage=0.6, extent=20000.0, voxel=500.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=40.0)
    res = render_cloudy(
        sky, LatLong(64), sun_from_angles(40.0, 0.0), [v], CloudSettings(spp=4), channels=("label", "transmittance")
    )
    label, trans = res.extra["label"][:16], res.extra["transmittance"][:16]
    assert np.any(label == CIRRUS)
    high = np.zeros_like(label, dtype=bool)
    high[:8] = True  # within 45 deg of the zenith; near the horizon the slant path is long
    assert trans[high & (label == CIRRUS)].min() > 0.2  # optical depth 0.03-3: thin
    assert np.all(np.isfinite(res.pixels))


def test_pixels_whose_rays_miss_every_volume_are_the_analytic_sky_exactly():
    from skytool.geometry import LatLong
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.cloudy import render_cloudy
    from skytool.render.envmap import render_sky
    from skytool.sky import make_sky

    ext = np.full((4, 8, 8), 0.01, np.float32)  # a small cloud 5-6 km east of the observer
    v = CloudVolume(ext, np.zeros(ext.shape, np.uint8), (5000.0, -500.0, 1000.0), (125.0, 125.0, 100.0), [_type()])
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=30.0)
    sun = sun_from_angles(30.0, 200.0)
    clear = render_sky(sky, LatLong(64), sun).pixels
    res = render_cloudy(sky, LatLong(64), sun, [v], CloudSettings(spp=2))
    traced = res.metadata["cloud_traced_pixels"]
    assert 0 < traced < 64 * 16 // 8
    changed = np.any(res.pixels != clear, axis=2)
    assert changed.sum() <= traced and changed[:16, 16].any()  # column 16 looks east
    np.testing.assert_array_equal(res.pixels[:, 40:], clear[:, 40:])  # looking west: untouched


def test_delta_scaling_keeps_the_diffuse_light_and_passes_the_peak_as_transmittance():
    # The similarity transform takes the forward lobe's share off the extinction: more light passes
    # unscattered, while the total radiance (scattered plus transmitted) stays that of the exact phase
    # function. Under a uniform sky with some absorption there are no fireflies to hide a difference.
    from skytool.clouds.types import mie_blend

    v = slab(0.004, 1000.0, 1500.0, half=100e3, optics=_type(mie=True, ssa=0.95))
    sun = _sun_row(40.0, 0.0, on=False)
    dirs = np.array([[0.0, -0.3, 1.0], [0.4, -0.2, 1.0], [0.0, 0.0, 1.0]])
    total = {}
    trans = {}
    for peak in ("exact", "delta"):
        # The transmittance is a hit-or-miss count: 16k samples keep its log within 1.5 % (1 sigma).
        L, T, *_ = _trace([v], dirs, 16384, sun, sky_value=1.0, peak=peak)
        total[peak], trans[peak] = L[:, 1] + T, T
    np.testing.assert_allclose(total["delta"], total["exact"], rtol=0.03)
    f = 1.0 - mie_blend(20.0)["w_draine"]
    np.testing.assert_allclose(np.log(trans["delta"]) / np.log(trans["exact"]), 1.0 - f * 0.95, rtol=0.05)


def test_a_clouds_npz_of_several_parts_round_trips(tmp_path):
    from skytool.clouds.volume import save_volumes
    from skytool.errors import ArtefactError

    low = make_clouds("cumulus", seed=4, coverage=0.4, extent=4000.0, voxel=200.0)
    high = make_clouds("cirrus", seed=5, coverage=0.5, extent=8000.0, voxel=400.0)
    header = save_volumes(tmp_path / "c.npz", [low, high], note="two layers")
    assert header["note"] == "two layers" and len(header["parts"]) == 2
    a, b = load_volumes(tmp_path / "c.npz")
    for old, new in ((low, a), (high, b)):
        np.testing.assert_array_equal(new.extinction, old.extinction)
        np.testing.assert_array_equal(new.type_index, old.type_index)
        assert new.origin == old.origin and new.voxel == old.voxel and new.types == old.types
    with pytest.raises(ArtefactError, match="holds 2 cloud volumes"):
        load_volume(tmp_path / "c.npz")


def test_boxes_that_meet_render_as_one():
    # A slab cut in two at x = 500 m (nearest lookup, so each box ends where its voxels do) gives the
    # radiance and transmittance of the whole slab, for rays that cross the cut inside the cloud.
    whole = slab(0.004, 1000.0, 1500.0, half=4000.0, n=16)
    ext = whole.extinction
    cut = 9  # voxel 500 m wide: the cut at x = -4000 + 9 * 500 = 500 m
    left = CloudVolume(ext[:, :, :cut], np.zeros_like(whole.type_index[:, :, :cut]), whole.origin, whole.voxel,
                       whole.types, curved=False, interpolation="nearest")  # fmt: skip
    right = CloudVolume(ext[:, :, cut:], np.zeros_like(whole.type_index[:, :, cut:]),
                        (whole.origin[0] + cut * whole.voxel[0], whole.origin[1], whole.origin[2]), whole.voxel,
                        whole.types, curved=False, interpolation="nearest")  # fmt: skip
    sun = _sun_row(40.0, 90.0)
    dirs = np.array([[1.0, 0.0, 1.0], [1.0, 0.2, 1.5], [-1.0, 0.0, 2.0]])
    camera = (-700.0, 0.0, 0.0)  # the first two rays cross x = 500 m between 1000 and 1500 m up
    L1, T1, *_ = _trace([whole], dirs, 16384, sun, sky_value=0.2, camera=camera, seed=1)
    L2, T2, *_ = _trace([left, right], dirs, 16384, sun, sky_value=0.2, camera=camera, seed=2)
    np.testing.assert_allclose(T2, T1, atol=0.015)
    np.testing.assert_allclose(L2, L1, rtol=0.05)


def _disc_irradiance(volumes, width: int, sun, sky) -> float:
    """The solar disc's light in a cloudy render (luminance, sum of L d(omega)): the render with the disc
    less the same render (same seed) without it."""
    from skytool.geometry import LatLong
    from skytool.render.cloudy import render_cloudy
    from skytool.sky.colour import LUMA

    proj = LatLong(width)
    args = (sky, proj, sun, volumes, CloudSettings(spp=4, seed=3))
    with_disc = render_cloudy(*args).pixels.astype(np.float64)
    without = render_cloudy(*args, sun_disk=False).pixels.astype(np.float64)
    omega = np.broadcast_to(proj.solid_angles(), with_disc.shape[:2])
    return float(np.sum(((with_disc - without) @ LUMA) * omega))


def test_the_solar_disc_is_dimmed_along_its_own_rays_at_any_resolution():
    """A dense cloud around the sun, with a hole just wider than the disc: at 32 px across, the sun's
    pixel is mostly cloud, yet the whole disc shows. A uniform slab passes exp(-tau / sin e) of it."""
    from skytool.geometry.sun import sun_from_angles
    from skytool.sky import make_sky
    from skytool.sky.colour import LUMA
    from skytool.sky.sun_disc import disc_samples

    sun = sun_from_angles(45.0, 180.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.2, sun_elevation_deg=45.0)
    dni = float(disc_samples(sun.direction, 3.0, sky.solar_scale, n_rings=16).irradiance @ LUMA)
    d = sun.direction
    # 10 m voxels from 1000 to 1100 m, centred on the sun's ray; the hole is 30 m (1.2 deg) around it.
    n, vox, z0 = 40, 10.0, 1000.0
    ext = np.full((5, n, n), 0.2, np.float32)  # optical depth 20 through the layer: opaque
    centre = np.array(d[:2]) / d[2] * (z0 + 50.0)
    xs = centre[0] - n * vox / 2 + (np.arange(n) + 0.5) * vox
    ys = centre[1] - n * vox / 2 + (np.arange(n) + 0.5) * vox
    for k in range(5):
        hit = np.array(d[:2]) / d[2] * (z0 + (k + 0.5) * 20.0)
        gx, gy = np.meshgrid(xs - hit[0], ys - hit[1], indexing="xy")
        ext[k][np.hypot(gx, gy) < 30.0] = 0.0
    holed = CloudVolume(ext, np.zeros(ext.shape, np.uint8), (xs[0] - vox / 2, ys[0] - vox / 2, z0),
                        (vox, vox, 20.0), [_type()], curved=False)  # fmt: skip
    for width in (32, 256):
        assert _disc_irradiance([holed], width, sun, sky) == pytest.approx(dni, rel=0.02), width
    # Without the hole the disc is gone, at either resolution.
    solid = CloudVolume(np.full_like(ext, 0.2), np.zeros(ext.shape, np.uint8), holed.origin, holed.voxel,
                        [_type()], curved=False)  # fmt: skip
    assert _disc_irradiance([solid], 32, sun, sky) < 1e-6 * dni
    # A uniform slab of vertical optical depth 0.5: exp(-0.5 / sin 45 deg) of the disc.
    thin = slab(0.001, 1000.0, 1500.0, half=20000.0)
    want = dni * math.exp(-0.5 / math.sin(math.radians(45.0)))
    for width in (32, 256):
        assert _disc_irradiance([thin], width, sun, sky) == pytest.approx(want, rel=0.03), width


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"g": 1.5}, "g"),
        ({"g": float("nan")}, "g"),
        ({"single_scattering_albedo": -0.1}, "single_scattering_albedo"),
        ({"single_scattering_albedo": float("inf")}, "single_scattering_albedo"),
        ({"label": 9}, "label"),
        ({"phase": "rayleigh"}, "phase"),
    ],
)
def test_optics_out_of_range_are_refused_by_name(changes, field):
    with pytest.raises(ValueError, match=field):
        TYPES["cirrus"].optics().with_(**changes)


def test_optics_round_trip_and_refuse_unknown_or_missing_fields():
    from skytool.clouds.types import Optics

    for name in TYPES:
        optics = TYPES[name].optics()
        assert Optics.from_dict(optics.to_dict()) == optics
    with pytest.raises(ValueError, match="unknown field"):
        Optics.from_dict({**TYPES["cirrus"].optics().to_dict(), "colour": "blue"})
    with pytest.raises(ValueError, match="missing g_hg"):
        Optics.from_dict({k: v for k, v in TYPES["cumulus"].optics().to_dict().items() if k != "g_hg"})


def test_a_clouds_file_with_bad_optics_is_refused_in_one_line(tmp_path, runner):
    import json

    from skytool.clouds.procedural import make_clouds

    make_clouds("cirrus", coverage=0.5, extent=2000.0).save(tmp_path / "c.npz")
    with np.load(tmp_path / "c.npz") as d:
        arrays = {k: d[k] for k in d.files}
    header = json.loads(str(arrays["__skytool__"]))
    header["parts"][0]["types"][0]["g"] = 3.0
    arrays["__skytool__"] = np.array(json.dumps(header))
    np.savez(tmp_path / "bad.npz", **arrays)
    res = invoke(runner, ["render-envmap", "--clouds", str(tmp_path / "bad.npz"), "--sun-elevation", "30",
                          "--width", "16", "-o", str(tmp_path / "x.exr")])  # fmt: skip
    assert res.exit_code == 1 and "bad.npz" in res.output and "g must be in" in res.output
    assert not (tmp_path / "x.exr").exists()


def test_threads_share_the_cloud_pixels_whatever_their_order_in_the_image():
    """The traced pixels go to the kernel in a shuffled order (each keeps its own random stream), so
    two threads share a field whose clouds all lie in one half of the image; the image does not change."""
    import numba

    from skytool.geometry import LatLong
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.cloudy import render_cloudy
    from skytool.render.volume import render as volume_render
    from skytool.sky import make_sky

    v = make_clouds("cumulus", coverage=0.6, extent=3000.0, voxel=150.0, seed=4)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=40.0)
    sun = sun_from_angles(40.0, 90.0)
    seen = []
    real = volume_render.render_pixels

    def spy(medium, light, rays, *args):
        seen.append(rays.ids.copy())
        return real(medium, light, rays, *args)

    before = numba.get_num_threads()
    images = []
    try:
        volume_render.render_pixels = spy
        for n in (1, 2):
            numba.set_num_threads(n)
            images.append(render_cloudy(sky, LatLong(48), sun, [v], CloudSettings(spp=2)).pixels)
    finally:
        numba.set_num_threads(before)
        volume_render.render_pixels = real
    np.testing.assert_array_equal(images[0], images[1])
    ids = seen[0]
    assert not np.all(np.diff(ids) > 0)  # not in image order
    half = ids.size // 2
    # each half of the work (what each of two threads takes) holds pixels from all over the image
    assert abs(np.median(ids[:half]) - np.median(ids[half:])) < 0.1 * (ids.max() - ids.min())


def test_progress_in_chunks_gives_the_same_image():
    from skytool.geometry import LatLong
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.cloudy import render_cloudy
    from skytool.sky import make_sky

    v = make_clouds("cumulus", coverage=0.6, extent=3000.0, voxel=150.0, seed=4)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=40.0)
    sun = sun_from_angles(40.0, 90.0)
    reports = []
    quiet = render_cloudy(sky, LatLong(128), sun, [v], CloudSettings(spp=1)).pixels
    told = render_cloudy(
        sky, LatLong(128), sun, [v], CloudSettings(spp=1), progress=lambda d, t: reports.append((d, t))
    )
    np.testing.assert_array_equal(quiet, told.pixels)
    done = [d for d, _ in reports]
    total = reports[-1][1]
    assert len(reports) > 1 and done == sorted(done) and done[-1] == total == told.metadata["cloud_traced_pixels"]


# -- rendering to a target error ------------------------------------------------------------------


def _cloudy_cli(tmp_path, *extra):
    from click.testing import CliRunner
    from conftest import invoke

    from skytool.clouds.procedural import make_clouds
    from skytool.clouds.volume import save_volumes

    vol = tmp_path / "cu.npz"
    if not vol.exists():
        save_volumes(vol, [make_clouds("cumulus", coverage=0.4, extent=6000.0, voxel=200.0, seed=2)])
    out = tmp_path / "t.exr"
    out.unlink(missing_ok=True)
    res = invoke(CliRunner(), ["render-envmap", "--clouds", str(vol), "--sun-elevation", "35", "--width", "48",
                               "--no-progress", "-o", str(out), *extra])  # fmt: skip
    return res, out


def test_an_unreachable_target_stops_at_max_spp_with_a_warning(tmp_path):
    from skytool.io.exr import read_image

    res, out = _cloudy_cli(tmp_path, "--target-error", "1e-6", "--max-spp", "16")
    assert res.exit_code == 0, res.output
    assert "Warning" in res.output and "not reached" in res.output
    m = read_image(out).metadata
    assert m["cloud_target_met"] is False and m["cloud_stop_reason"] == "max spp 16"
    assert m["cloud_spp_max"] <= 16 and m["cloud_estimated_error"] > 1e-6
    res, out = _cloudy_cli(tmp_path, "--target-error", "0.5")
    m = read_image(out).metadata
    assert res.exit_code == 0 and m["cloud_target_met"] is True and m["cloud_estimated_error"] <= 0.5
    assert "Warning" not in res.output


def test_target_error_options_are_checked(tmp_path):
    res, _ = _cloudy_cli(tmp_path, "--max-spp", "64")
    assert res.exit_code == 2 and "--target-error" in res.output
    res, _ = _cloudy_cli(tmp_path, "--target-error", "0.05", "--spp", "8")
    assert res.exit_code == 2 and "one of them" in res.output
    res, _ = _cloudy_cli(tmp_path, "--target-error", "-1")
    assert res.exit_code == 2


def test_the_adaptive_estimate_falls_as_samples_grow(tmp_path):
    """Two targets: the tighter one spends more samples and reaches a lower estimate; pixels that no
    ray of which meets a cloud are the clear sky exactly."""
    from skytool.clouds.procedural import make_clouds
    from skytool.geometry import LatLong
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.cloudy import render_cloudy
    from skytool.render.envmap import render_sky
    from skytool.sky import make_sky

    v = make_clouds("cumulus", coverage=0.4, extent=6000.0, voxel=200.0, seed=2)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=35.0)
    sun = sun_from_angles(35.0, 90.0)
    loose = render_cloudy(sky, LatLong(48), sun, [v], CloudSettings(target_error=0.2, max_spp=256), sun_disk=False)
    tight = render_cloudy(sky, LatLong(48), sun, [v], CloudSettings(target_error=0.05, max_spp=256), sun_disk=False)
    assert tight.metadata["cloud_spp_mean"] > loose.metadata["cloud_spp_mean"]
    assert tight.metadata["cloud_estimated_error"] < loose.metadata["cloud_estimated_error"]
    clear = render_sky(sky, LatLong(48), sun, sun_disk=False).pixels
    untouched = tight.metadata["cloud_traced_pixels"] < 48 * 24
    assert untouched and np.any(tight.pixels == clear)


@pytest.mark.slow
def test_the_target_error_estimate_is_honest_over_five_scenes():
    """--target-error 0.05 at 64 px on five scenes (cumulus, cirrus, stratocumulus; the sun from 12 to 60
    deg): the error reached, against two independent 1024-spp references (their own noise taken out),
    is within 20 % of the estimate that the render records."""
    from skytool.clouds.procedural import make_clouds
    from skytool.geometry import LatLong
    from skytool.geometry.sun import sun_from_angles
    from skytool.metrics import upper_weights
    from skytool.render.cloudy import render_cloudy
    from skytool.sky import make_sky

    scenes = [("cumulus", 0.35, 30, 1), ("cirrus", 0.5, 40, 2), ("stratocumulus", 0.5, 20, 3),
              ("cumulus", 0.5, 60, 4), ("cirrus", 0.6, 12, 5)]  # fmt: skip
    w, _ = upper_weights(LatLong(64))
    wc = w[..., None] * np.ones(3)
    ratios = []
    for kind, coverage, elevation, seed in scenes:
        v = make_clouds(kind, coverage=coverage, seed=seed)
        sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=elevation)
        sun = sun_from_angles(elevation, 120.0)
        r = render_cloudy(sky, LatLong(64), sun, [v], CloudSettings(target_error=0.05, max_spp=1024, seed=seed),
                          sun_disk=False)  # fmt: skip
        refs = [render_cloudy(sky, LatLong(64), sun, [v], CloudSettings(spp=1024, seed=100 + seed + k),
                              sun_disk=False).pixels.astype(np.float64) for k in range(2)]  # fmt: skip
        mean, noise = 0.5 * (refs[0] + refs[1]), 0.25 * (refs[0] - refs[1]) ** 2
        square = (np.sum(wc * (r.pixels - mean) ** 2) - np.sum(wc * noise)) / wc.sum()
        reached = np.sqrt(max(square, 0.0)) / (np.sum(wc * mean) / wc.sum())
        ratios.append(reached / r.metadata["cloud_estimated_error"])
    assert np.all(np.abs(np.array(ratios) - 1.0) < 0.2), ratios


def test_max_time_bounds_the_adaptive_render(tmp_path):
    """A target out of reach with --max-time 1: the trace ends near the limit, not a pass later, and
    the EXR says the time limit stopped it."""
    import time as _time

    from skytool.io.exr import read_image

    t0 = _time.perf_counter()
    res, out = _cloudy_cli(tmp_path, "--target-error", "1e-4", "--max-time", "1", "--width", "96")
    elapsed = _time.perf_counter() - t0
    assert res.exit_code == 0, res.output
    m = read_image(out).metadata
    assert m["cloud_stop_reason"] == "time limit 1 s" and m["cloud_target_met"] is False
    assert elapsed < 10.0  # unbounded, 1e-4 at up to 1024 spp would take minutes


def test_denoise_keeps_the_unbiased_image_and_the_light(tmp_path):
    """--denoise at 4 spp: the unbiased image is in the EXR's unbiased.R/G/B (the same as a render
    without --denoise), the denoised one is less noisy between two seeds, the irradiance moves by under
    1 %, and pixels that no ray of which meets a cloud are the clear sky's, unchanged."""
    from skytool.geometry import LatLong
    from skytool.io.exr import read_image
    from skytool.metrics import relative_rmse

    images = {}
    for seed in ("1", "2"):
        res, out = _cloudy_cli(tmp_path, "--spp", "4", "--denoise", "--seed", seed, "--width", "96")
        assert res.exit_code == 0, res.output
        images[seed] = read_image(out)
    res, out = _cloudy_cli(tmp_path, "--spp", "4", "--seed", "1", "--width", "96")
    plain = read_image(out)
    img = images["1"]
    m = img.metadata
    assert m["cloud_denoised"] is True and "Open Image Denoise" in m["cloud_denoiser"] and "denoised" in m["effects"]
    assert abs(m["cloud_denoise_irradiance_change"]) < 0.01
    ch = img.channels
    unbiased = img.pixels[..., [ch.index(f"unbiased.{c}") for c in "RGB"]]
    np.testing.assert_array_equal(unbiased, plain.pixels[..., :3])
    proj = LatLong(96)
    noisy = relative_rmse(plain.pixels[..., :3], images["2"].pixels[..., [ch.index(f"unbiased.{c}") for c in "RGB"]],
                          proj)  # fmt: skip
    clean = relative_rmse(img.pixels[..., :3], images["2"].pixels[..., :3], proj)
    assert clean < 0.7 * noisy
    same = np.all(plain.pixels[..., :3] == unbiased, axis=2) & np.all(img.pixels[..., :3] == unbiased, axis=2)
    assert same.mean() > 0.5  # the clear sky and the ground, untouched


def test_denoise_and_target_error_need_clouds(tmp_path):
    from click.testing import CliRunner
    from conftest import invoke

    for flag in (["--denoise"], ["--target-error", "0.05"]):
        res = invoke(CliRunner(), ["render-envmap", "--sun-elevation", "30", "--width", "32", "-o",
                                   str(tmp_path / "x.exr"), *flag])  # fmt: skip
        assert res.exit_code == 2 and "--clouds" in res.output


@pytest.mark.parametrize("elevation", [3.0, 30.0, 90.0])
def test_sun_transmittance_of_a_slab_is_beer_lambert_over_the_disc(elevation):
    """A flat homogeneous slab (tau = 0.5 straight up) wide enough for a low sun: the disc's mean
    transmittance is exp(-tau / sin(elevation)), averaged over the disc's own directions; no cloud
    passes everything, and a sun below the horizon sends no direct light."""
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.volume.render import disc_directions, sun_transmittance
    from skytool.sky.hosek_wilkie2012 import SOLAR_RADIUS_RAD

    sun = sun_from_angles(elevation, 40.0)
    deck = slab(0.5 / 1000.0, 1000.0, 2000.0, half=200_000.0)
    dirs = disc_directions(sun, SOLAR_RADIUS_RAD)
    assert dirs.shape == (1 + 6 + 12 + 18, 3)
    assert np.all(np.degrees(np.arccos(np.clip(dirs @ sun.direction, -1, 1))) < np.degrees(SOLAR_RADIUS_RAD))
    expected = float(np.mean(np.exp(-0.5 / dirs[:, 2])))
    got = sun_transmittance([deck], sun, SOLAR_RADIUS_RAD, curved=False, estimates=1024)
    # a homogeneous deck's majorant is its extinction: every estimate is 0 or 1, sd 0.5 / sqrt(37 x 1024)
    assert got == pytest.approx(expected, abs=0.012)
    empty = slab(0.0, 1000.0, 2000.0)
    assert sun_transmittance([empty], sun, SOLAR_RADIUS_RAD, curved=False) == 1.0
    assert sun_transmittance([deck], sun_from_angles(-2.0, 40.0), SOLAR_RADIUS_RAD, curved=False) == 0.0


def test_the_denoiser_guide_is_never_black_white_in_cloud_and_the_sky_colour_in_the_clear():
    from skytool.render.volume.denoise import albedo_guide

    clear = np.array([[[0.2, 0.4, 0.8], [0.0, 0.0, 0.0], [np.nan, 1.0, np.inf]]], dtype=np.float32)
    t = np.array([[1.0, 0.0, np.nan]], dtype=np.float32)
    g = albedo_guide(t, clear)
    assert g.dtype == np.float32 and g.flags.c_contiguous and np.all(np.isfinite(g))
    np.testing.assert_allclose(g[0, 0], [0.25, 0.5, 1.0])  # clear: the sky's colour, largest channel 1
    np.testing.assert_allclose(g[0, 1], [1.0, 1.0, 1.0])  # dense cloud: white, never black
    assert np.all(g >= 0.0) and np.all(g <= 1.0)
    half = albedo_guide(np.full((1, 1), 0.5), clear[:, :1])
    np.testing.assert_allclose(half[0, 0], [0.625, 0.75, 1.0])


@pytest.mark.slow
def test_the_denoiser_smooths_dense_cloud_too():
    """Where the primary rays' transmittance is under 0.05 (dense cumulus, 24 % of the upper sky
    here), two denoised 16-spp renders with independent seeds differ by under 0.4 of what the unbiased
    ones do (with the transmittance itself as the guide, black there: 0.46)."""
    from skytool.geometry import LatLong
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.cloudy import render_cloudy
    from skytool.sky import make_sky

    v = make_clouds("cumulus", coverage=0.5, extent=6000.0, voxel=200.0, seed=2)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=35.0)
    sun = sun_from_angles(35.0, 120.0)
    renders = [render_cloudy(sky, LatLong(192), sun, [v], CloudSettings(spp=16, seed=s, denoise=True), sun_disk=False,
                             channels=("transmittance",)) for s in (1, 2)]  # fmt: skip
    dense = (renders[0].extra["transmittance"] < 0.05) & (renders[1].extra["transmittance"] < 0.05)
    assert dense.mean() > 0.05

    def spread(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.sqrt(np.mean((a[dense] - b[dense]) ** 2)) / np.mean(0.5 * (a[dense] + b[dense])))

    unbiased = spread(renders[0].extra["unbiased.G"], renders[1].extra["unbiased.G"])
    denoised = spread(renders[0].pixels[..., 1], renders[1].pixels[..., 1])
    assert denoised < 0.4 * unbiased, (denoised, unbiased)


def test_the_air_in_front_of_the_clouds_is_on_by_default_and_switched_off_by_name(tmp_path, runner, cumulus):
    from skytool.io.exr import read_image

    base = ["render-envmap", "--width", "32", "--sun-elevation", "35", "--clouds", str(cumulus), "--spp", "1"]
    for flag, on in (([], True), (["--no-aerial"], False)):
        out = tmp_path / f"air_{on}.exr"
        assert invoke(runner, [*base, *flag, "-o", str(out)]).exit_code == 0
        meta = read_image(out).metadata
        assert ("aerial_perspective" in meta["effects"].split(",")) == on and meta["cloud_aerial_perspective"] == on
    a, b = (read_image(tmp_path / f"air_{on}.exr").pixels for on in (True, False))
    assert not np.array_equal(a, b)
    # Without clouds there is no air to leave out: the option would do nothing, so it is refused.
    clear = ["render-envmap", "--width", "32", "--sun-elevation", "35", "--no-aerial", "-o", str(tmp_path / "c.exr")]
    result = invoke(runner, clear)
    assert result.exit_code == 2 and "--no-aerial" in result.output and not (tmp_path / "c.exr").exists()
