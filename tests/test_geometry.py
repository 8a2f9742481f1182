"""Lat-long and fisheye mappings, frames, and the sun's position."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from skytool.errors import ParameterError
from skytool.geometry import Fisheye, LatLong
from skytool.geometry.frames import angle_between, angles_from_direction, direction_from_angles, sun_direction
from skytool.geometry.sun import parse_duration, parse_times, sun_from_angles, sun_from_times


def test_latlong_pixel_centres_follow_the_convention():
    ll = LatLong(16)
    theta, phi, valid = ll.angles()
    assert valid is None
    np.testing.assert_allclose(theta[:, 0], (np.arange(8) + 0.5) / 8 * np.pi)
    np.testing.assert_allclose(phi[0], (np.arange(16) + 0.5) / 16 * 2 * np.pi)


@pytest.mark.parametrize(
    ("column_fraction", "expected"), [(0.0, [0, 1, 0]), (0.25, [1, 0, 0]), (0.5, [0, -1, 0]), (0.75, [-1, 0, 0])]
)
def test_latlong_left_edge_north_quarter_east_centre_south(column_fraction, expected):
    ll = LatLong(4096)
    x = column_fraction * ll.width
    _theta, phi, _ = ll.angles(dx=0.0, dy=0.0)
    d = direction_from_angles(np.pi / 2, phi[0, int(x)])
    np.testing.assert_allclose(d, expected, atol=1e-12)


def test_latlong_solid_angles_sum_to_the_sphere_and_round_trip():
    ll = LatLong(64)
    assert np.isclose(np.broadcast_to(ll.solid_angles(), (32, 64)).sum(), 4 * np.pi)
    theta, phi, _ = ll.angles()
    x, y, inside = ll.pixel_of(*np.broadcast_arrays(theta, phi))
    assert inside.all()
    xs, ys = np.meshgrid(np.arange(64) + 0.5, np.arange(32) + 0.5)
    np.testing.assert_allclose(x, xs)
    np.testing.assert_allclose(y, ys)


def test_latlong_rejects_odd_width():
    with pytest.raises(ParameterError, match="even"):
        LatLong(33)


@pytest.mark.parametrize("mapping", ["equidistant", "equisolid"])
@pytest.mark.parametrize("flip", [False, True])
@pytest.mark.parametrize("rotation", [0.0, 37.0])
def test_fisheye_round_trip(mapping, flip, rotation):
    fe = Fisheye(96, 80, mapping=mapping, rotation_deg=rotation, flip_east_west=flip, cx=50.0, cy=41.0, radius=38.0)
    theta, phi, valid = fe.angles()
    x, y, inside = fe.pixel_of(theta[valid], phi[valid])
    assert inside.all()
    xs, ys = np.meshgrid(np.arange(96) + 0.5, np.arange(80) + 0.5)
    np.testing.assert_allclose(x, xs[valid], atol=1e-9)
    np.testing.assert_allclose(y, ys[valid], atol=1e-9)


@pytest.mark.parametrize("mapping", ["equidistant", "equisolid"])
def test_fisheye_solid_angles_sum_to_the_hemisphere(mapping):
    fe = Fisheye(512, 512, mapping=mapping)
    assert abs(fe.solid_angles().sum() / (2 * np.pi) - 1) < 1e-3


def test_fisheye_radial_laws():
    r = 100.0
    fe = Fisheye(200, 200, mapping="equidistant")
    es = Fisheye(200, 200, mapping="equisolid")
    theta = np.radians([0.0, 30.0, 60.0, 90.0])
    phi = np.zeros(4)
    x, y, _ = fe.pixel_of(theta, phi)
    np.testing.assert_allclose(100 - y, r * theta / (np.pi / 2))  # north is up
    np.testing.assert_allclose(x, 100.0, atol=1e-12)
    _x, y, _ = es.pixel_of(theta, phi)
    np.testing.assert_allclose(100 - y, r * np.sin(theta / 2) / np.sin(np.pi / 4))


def test_fisheye_sky_view_has_east_on_the_left_and_map_view_on_the_right():
    east = (np.array([np.pi / 4]), np.array([np.pi / 2]))
    x, _, _ = Fisheye(100, 100).pixel_of(*east)
    assert x[0] < 50
    x, _, _ = Fisheye(100, 100, flip_east_west=True).pixel_of(*east)
    assert x[0] > 50
    x, y, _ = Fisheye(100, 100, rotation_deg=90.0).pixel_of(np.array([np.pi / 4]), np.array([0.0]))
    assert x[0] > 50 and abs(y[0] - 50) < 1e-9  # north rotated to image-right


def test_frames_round_trip_and_angle_between_is_accurate_near_zero():
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, np.pi, 100)
    phi = rng.uniform(0, 2 * np.pi, 100)
    t2, p2 = angles_from_direction(direction_from_angles(theta, phi))
    np.testing.assert_allclose(t2, theta, atol=1e-12)
    np.testing.assert_allclose(p2, phi, atol=1e-9)
    a = sun_direction(30.0, 120.0)
    b = direction_from_angles(np.radians(60.0) + 1e-9, np.radians(120.0))
    assert abs(angle_between(a, b) - 1e-9) < 1e-15


def test_sun_from_angles_checks_and_wraps():
    assert sun_from_angles(10.0, 370.0).azimuth_deg == pytest.approx(10.0)
    with pytest.raises(ParameterError):
        sun_from_angles(95.0, 0.0)
    with pytest.raises(ParameterError):
        sun_from_angles(10.0, float("inf"))


def test_solar_noon_elevation_in_cairo_on_the_june_solstice():
    """Independent check: at solar noon the elevation is 90 - |lat - declination| (declination 23.44)."""
    times = parse_times("2024-06-21T09:00Z/2024-06-21T11:00Z/PT1M")
    suns = sun_from_times(times, 30.0444, 31.2357)
    best = max(suns, key=lambda s: s.elevation_deg)
    assert best.elevation_deg == pytest.approx(90 - (30.0444 - 23.44), abs=0.1)
    assert best.azimuth_deg == pytest.approx(180.0, abs=3.0)
    # The sun is in the east in the morning (azimuth clockwise from north).
    morning = sun_from_times(
        [dt.datetime(2024, 6, 21, 7, 0, tzinfo=dt.timezone(dt.timedelta(hours=3)))], 30.0444, 31.2357
    )
    assert 60 < morning[0].azimuth_deg < 110


def test_time_parsing():
    assert parse_duration("PT1H") == dt.timedelta(hours=1)
    assert parse_duration("P1DT30M") == dt.timedelta(days=1, minutes=30)
    assert len(parse_times("2024-06-21T05:00+03:00/2024-06-21T19:00+03:00/PT1H")) == 15
    for bad in [
        "2024-06-21T12:00",
        "noon",
        "2024-06-21T12:00Z/2024-06-21T11:00Z/PT1H",
        "2024-06-21T12:00Z/2024-06-21T13:00Z/1H",
    ]:
        with pytest.raises(ParameterError) as err:
            parse_times(bad)
        assert err.value.param == "time"
    with pytest.raises(ParameterError):
        parse_duration("PT0S")
