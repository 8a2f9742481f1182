"""``render-envmap``: the prescribed mapping, the solar disc's irradiance, ground, samples, hard cases."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import invoke

from skytool.geometry import Fisheye, LatLong
from skytool.geometry.frames import angles_from_direction
from skytool.geometry.sun import sun_from_angles
from skytool.io.exr import read_image
from skytool.render.envmap import disc_for, disc_pixels, render_sky, strata
from skytool.sky import make_sky
from skytool.sky.colour import into_gamut
from skytool.sky.hosek_wilkie2012 import SOLAR_RADIUS_RAD, HosekWilkie2012, solar_band_to_rgb, solar_direct_spectral
from skytool.sky.sun_disc import disc_samples


def _domain_directions(width):
    """Pixel-centre directions written out from DOMAIN.md, independently of skytool.geometry."""
    h = width // 2
    r, c = np.meshgrid(np.arange(h), np.arange(width), indexing="ij")
    theta = (r + 0.5) / h * np.pi
    phi = (c + 0.5) / width * 2 * np.pi
    return np.stack([np.sin(theta) * np.sin(phi), np.sin(theta) * np.cos(phi), np.cos(theta)], axis=-1)


@pytest.mark.parametrize("azimuth", [0.0, 77.0, 180.0, 301.5])
def test_cli_hosek_matches_the_model_at_the_prescribed_pixel_centres(runner, tmp_path, azimuth):
    out = tmp_path / "sky.exr"
    res = invoke(
        runner,
        [
            "render-envmap",
            "--model",
            "hosek",
            "--width",
            "128",
            "--sun-elevation",
            "35",
            "--sun-azimuth",
            str(azimuth),
            "--turbidity",
            "4",
            "--albedo",
            "0.2",
            "--no-sun-disk",
            "-o",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    img = read_image(out, expected_kind="envmap")
    assert img.pixels.shape == (64, 128, 3)
    d = _domain_directions(128)
    e, a = np.radians(35.0), np.radians(azimuth)
    sun = np.array([np.cos(e) * np.sin(a), np.cos(e) * np.cos(a), np.sin(e)])
    want = HosekWilkie2012(4.0, 0.2, 35.0).radiance(d[..., 2], d @ sun)
    np.testing.assert_allclose(img.pixels[:32], want[:32], rtol=1e-5)
    assert np.all(img.pixels[32:] == 0.0)  # black ground
    meta = img.metadata
    assert meta["model"] == "hosek" and meta["projection"] == "latlong"
    assert meta["sun_azimuth_deg"] == azimuth and meta["sun_elevation_deg"] == 35.0
    assert meta["model_params"]["turbidity"] == 4.0 and "render-envmap" in meta["command"]
    assert meta["units"].startswith("W m-2 sr-1 (tristimulus")


@pytest.mark.parametrize("azimuth", [45.0, 200.0])
def test_brightest_pixel_is_at_the_sun(azimuth):
    sky = make_sky("hosek", turbidity=3, albedo=0.3, sun_elevation_deg=20)
    img = render_sky(sky, LatLong(360), sun_from_angles(20, azimuth)).pixels
    r, c = np.unravel_index(np.argmax(img[..., 1]), img.shape[:2])
    assert abs((c + 0.5) / 360 * 360 - azimuth) <= 1.0
    assert abs(90 - (r + 0.5) / 180 * 180 - 20) <= 1.0


def _dni_tangent_plane(sun_elevation, turbidity, n=600):
    """Direct irradiance of the visible disc by a gnomonic-plane grid, independent of the ring sampler."""
    e, a = np.radians(sun_elevation), np.radians(150.0)
    s = np.array([np.cos(e) * np.sin(a), np.cos(e) * np.cos(a), np.sin(e)])
    u = np.array([np.cos(a), -np.sin(a), 0.0])
    v = np.cross(s, u)
    t = np.tan(SOLAR_RADIUS_RAD) * 1.01
    g = (np.arange(n) + 0.5) / n * 2 * t - t
    x, y = np.meshgrid(g, g)
    d = s + x[..., None] * u + y[..., None] * v
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    domega = (2 * t / n) ** 2 / (1 + x * x + y * y) ** 1.5
    gamma = np.arctan(np.hypot(x, y))
    rad = solar_direct_spectral(turbidity, np.arcsin(np.clip(d[..., 2], -1, 1)), gamma) @ solar_band_to_rgb()
    # A sun near the horizon is redder than the sRGB gamut: each direction's colour is brought into it
    # at its own luminance (sky.colour.into_gamut), so the luminance is the spectrum's.
    return np.tensordot(domega, into_gamut(rad), axes=([0, 1], [0, 1])), s


@pytest.mark.parametrize("elevation", [30.0, 3.0, 0.1])
@pytest.mark.parametrize("width", [64, 256, 1024, 4096, 8192])
def test_solar_disc_delivers_the_direct_irradiance_at_any_width(elevation, width):
    dni, _ = _dni_tangent_plane(elevation, 3.0)
    proj = LatLong(width)
    disc = disc_for(proj, sun_from_angles(elevation, 150.0), 3.0, 1.0)
    rows, cols, radiance = disc_pixels(proj, disc)
    total = radiance.T @ np.broadcast_to(proj.solid_angles(), (proj.height, width))[rows, cols]
    np.testing.assert_allclose(total, dni, rtol=0.01, atol=1e-6 * float(dni.max()))
    assert np.all(np.isfinite(radiance)) and radiance.min() >= 0.0


def test_sun_disk_in_a_rendered_map_sums_to_its_recorded_dni(runner, tmp_path):
    for flag in ("--sun-disk", "--no-sun-disk"):
        res = invoke(
            runner,
            ["render-envmap", "--width", "256", "--sun-elevation", "42", flag, "-o", str(tmp_path / f"{flag}.exr")],
        )
        assert res.exit_code == 0, res.output
    on = read_image(tmp_path / "--sun-disk.exr")
    off = read_image(tmp_path / "--no-sun-disk.exr")
    sa = LatLong(256).solid_angles()[..., None]
    added = ((on.pixels.astype(np.float64) - off.pixels) * sa).sum(axis=(0, 1))
    np.testing.assert_allclose(added, on.metadata["sun_dni_rgb"], rtol=1e-4)
    dni, _ = _dni_tangent_plane(42.0, 3.0)
    np.testing.assert_allclose(added, dni, rtol=0.01)


def test_lambert_ground_conserves_the_irradiance_it_receives():
    sky = make_sky("hosek", turbidity=3, albedo=0.4, sun_elevation_deg=40)
    sun = sun_from_angles(40, 90)
    proj = LatLong(512)
    black = render_sky(sky, proj, sun, ground="black").pixels.astype(np.float64)
    lambert = render_sky(sky, proj, sun, ground="lambert").pixels
    theta = proj.angles()[0]
    w = (proj.solid_angles() * np.cos(theta) * (theta < np.pi / 2))[..., None]
    irradiance = (black * w).sum(axis=(0, 1))
    np.testing.assert_allclose(lambert[-1, 0], 0.4 / np.pi * irradiance, rtol=0.01)
    np.testing.assert_array_equal(lambert[:128], black[:128].astype(np.float32))


def test_strata_cover_the_pixel():
    for n in (1, 2, 4, 6, 7, 16):
        pts = strata(n)
        assert len(pts) == n
        assert all(0 < x < 1 and 0 < y < 1 for x, y in pts)
    assert sorted(strata(4)) == [(0.25, 0.25), (0.25, 0.75), (0.75, 0.25), (0.75, 0.75)]


def test_more_samples_approach_the_pixel_average():
    sky = make_sky("preetham", turbidity=3, albedo=0.3, sun_elevation_deg=10)
    proj = LatLong(64)
    sun = sun_from_angles(10, 0)
    ref = render_sky(sky, proj, sun, samples=256, sun_disk=False).pixels[:16]
    errs = [np.abs(render_sky(sky, proj, sun, samples=n, sun_disk=False).pixels[:16] - ref).mean() for n in (1, 4, 16)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.1 * errs[0]


def test_fisheye_render_matches_the_model_and_the_latlong_irradiance():
    sky = make_sky("hosek", turbidity=3, albedo=0.3, sun_elevation_deg=50)
    sun = sun_from_angles(50, 200)
    proj = Fisheye(257, 257)
    fish = render_sky(sky, proj, sun, sun_disk=False).pixels
    np.testing.assert_allclose(fish[128, 128], sky.radiance(1.0, np.sin(np.radians(50))), rtol=1e-5)
    assert np.all(fish[0, 0] == 0) and np.all(fish[-1, -1] == 0)
    theta, _, _valid = proj.angles()
    e_fish = (fish * (proj.solid_angles() * np.cos(theta))[..., None]).sum(axis=(0, 1))
    ll = LatLong(512)
    lat = render_sky(sky, ll, sun, sun_disk=False).pixels
    t = ll.angles()[0]
    e_ll = (lat * (ll.solid_angles() * np.cos(t) * (t < np.pi / 2))[..., None]).sum(axis=(0, 1))
    np.testing.assert_allclose(e_fish, e_ll, rtol=0.01)


def test_fisheye_sun_disc_lands_at_the_sun(runner, tmp_path):
    res = invoke(
        runner,
        [
            "render-envmap",
            "--projection",
            "fisheye",
            "--width",
            "200",
            "--sun-elevation",
            "45",
            "--sun-azimuth",
            "90",
            "-o",
            str(tmp_path / "f.exr"),
        ],
    )
    assert res.exit_code == 0, res.output
    img = read_image(tmp_path / "f.exr")
    r, c = np.unravel_index(np.argmax(img.pixels[..., 1]), (200, 200))
    assert c < 100 and abs(r + 0.5 - 100) < 2  # east is on the left when looking up
    assert img.metadata["projection"] == "fisheye" and img.metadata["mapping"] == "equidistant"


@pytest.mark.parametrize("model", ["hosek", "preetham"])
@pytest.mark.parametrize("elevation", ["0", "90"])
@pytest.mark.parametrize("ground", ["black", "lambert"])
def test_sun_at_the_horizon_and_zenith_give_finite_maps(runner, tmp_path, model, elevation, ground):
    out = tmp_path / "s.exr"
    res = invoke(
        runner,
        [
            "render-envmap",
            "--model",
            model,
            "--width",
            "64",
            "--sun-elevation",
            elevation,
            "--ground",
            ground,
            "--spp",
            "4",
            "-o",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    px = read_image(out).pixels
    assert np.all(np.isfinite(px))
    assert px[:16].mean() > 0


@pytest.mark.parametrize(
    ("args", "option", "expected"),
    [
        (["--turbidity", "0.5"], "--turbidity", "[1, 10]"),
        (["--turbidity", "11"], "--turbidity", "[1, 10]"),
        (["--model", "preetham", "--turbidity", "1"], "--turbidity", "[2, 10]"),
        (["--albedo", "1.5"], "--albedo", "[0, 1]"),
        (["--sun-elevation", "-3"], "--sun-elevation", "[0, 90]"),
        (["--sun-elevation", "120"], "--sun-elevation", "[-90, 90]"),
        (["--model", "sunsky"], "--model", "hosek, preetham"),
        (["--width", "33"], "--width", "even"),
    ],
)
def test_out_of_range_options_are_usage_errors_naming_the_option(runner, tmp_path, args, option, expected):
    base = {"--sun-elevation": "30"}
    full = ["render-envmap", *args, "-o", str(tmp_path / "x.exr")]
    if "--sun-elevation" not in args:
        full += ["--sun-elevation", base["--sun-elevation"]]
    res = invoke(runner, full)
    assert res.exit_code == 2
    assert option in res.output and expected in res.output
    assert "Traceback" not in res.output
    assert not (tmp_path / "x.exr").exists()


def test_half_overflow_from_the_sun_is_a_usage_error_and_clamp_works(runner, tmp_path):
    out = tmp_path / "h.exr"
    res = invoke(runner, ["render-envmap", "--width", "1024", "--sun-elevation", "30", "--half", "-o", str(out)])
    assert res.exit_code == 2 and "--half" in res.output and "65504" in res.output
    assert not out.exists()
    res = invoke(
        runner, ["render-envmap", "--width", "1024", "--sun-elevation", "30", "--half", "--clamp-half", "-o", str(out)]
    )
    assert res.exit_code == 0
    px = read_image(out).pixels
    assert px.max() == 65504.0 and np.isfinite(px).all()
    res = invoke(runner, ["render-envmap", "--width", "64", "--sun-elevation", "30", "--clamp-half", "-o", str(out)])
    assert res.exit_code == 2


def test_sun_options_are_checked(runner, tmp_path):
    out = str(tmp_path / "x.exr")
    cases = [
        ["render-envmap", "-o", out],
        [
            "render-envmap",
            "--sun-elevation",
            "30",
            "--time",
            "2024-06-21T12:00Z",
            "--lat",
            "0",
            "--lon",
            "0",
            "-o",
            out,
        ],
        ["render-envmap", "--time", "2024-06-21T12:00Z", "-o", out],
        ["render-envmap", "--time", "2024-06-21T12:00", "--lat", "30", "--lon", "31", "-o", out],
        ["render-envmap", "--time", "2024-06-21T00:00+03:00", "--lat", "30", "--lon", "31", "-o", out],
        ["render-envmap", "--time", "2024-06-21T12:00Z", "--lat", "95", "--lon", "31", "-o", out],
    ]
    for args in cases:
        res = invoke(runner, args)
        assert res.exit_code == 2, (args, res.output)
        assert "Error" in res.output and "Traceback" not in res.output


def test_time_range_renders_numbered_frames_and_skips_the_night(runner, tmp_path):
    pattern = str(tmp_path / "day_##.exr")
    res = invoke(
        runner,
        [
            "render-envmap",
            "--time",
            "2024-06-21T03:00+02:00/2024-06-21T07:00+02:00/PT1H",
            "--lat",
            "30.0444",
            "--lon",
            "31.2357",
            "--width",
            "32",
            "-o",
            pattern,
            "--preview",
            str(tmp_path / "day_##.png"),
        ],
    )
    assert res.exit_code == 0, res.output
    written = sorted(p.name for p in tmp_path.glob("day_*.exr"))
    assert written == ["day_02.exr", "day_03.exr", "day_04.exr"]  # sunrise in Cairo is about 04:54 UTC+2
    assert len(list(tmp_path.glob("day_*.png"))) == 3
    meta = read_image(tmp_path / "day_04.exr").metadata
    assert meta["time"].startswith("2024-06-21T07:00") and meta["lat"] == 30.0444
    assert 0 < meta["sun_elevation_deg"] < 40 and 60 < meta["sun_azimuth_deg"] < 90
    res = invoke(
        runner,
        [
            "render-envmap",
            "--time",
            "2024-06-21T01:00+02:00/2024-06-21T02:00+02:00/PT1H",
            "--lat",
            "30.0444",
            "--lon",
            "31.2357",
            "--width",
            "32",
            "-o",
            pattern,
        ],
    )
    assert res.exit_code == 1 and "below the horizon at every time" in res.output
    res = invoke(
        runner,
        [
            "render-envmap",
            "--time",
            "2024-06-21T05:00+03:00/2024-06-21T07:00+03:00/PT1H",
            "--lat",
            "30",
            "--lon",
            "31",
            "--width",
            "32",
            "-o",
            str(tmp_path / "flat.exr"),
        ],
    )
    assert res.exit_code == 2 and "#" in res.output


def test_preview_is_written(runner, tmp_path):
    res = invoke(
        runner,
        [
            "render-envmap",
            "--width",
            "64",
            "--sun-elevation",
            "30",
            "-o",
            str(tmp_path / "a.exr"),
            "--preview",
            str(tmp_path / "a.png"),
            "--exposure",
            "-3",
        ],
    )
    assert res.exit_code == 0
    img = read_image(tmp_path / "a.png")
    assert img.low_dynamic_range and img.pixels.shape == (32, 64, 3)
    assert read_image(tmp_path / "a.exr").metadata["preview_exposure_ev"] == -3.0


def test_disc_direction_round_trip():
    sun = sun_from_angles(60, 10).direction
    disc = disc_samples(sun, 2.0, 1.0)
    theta, _ = angles_from_direction(disc.directions)
    assert np.all(np.abs(np.degrees(theta) - 30) < 0.26)
