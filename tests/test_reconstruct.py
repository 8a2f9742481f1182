"""Cloud reconstruction from one image: geometry, the work grid, the estimators and the hard cases."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from conftest import invoke

from skytool.clouds.procedural import make_clouds
from skytool.clouds.types import CIRRUS, CLEAR, CUMULUS, MASKED, STRATOCUMULUS, STRATUS
from skytool.clouds.volume import EARTH_RADIUS_M, load_volumes, save_volumes
from skytool.geometry import LatLong
from skytool.geometry.sun import sun_from_angles
from skytool.metrics import COARSE_SIGMA_DEG, horizontal_irradiance, relative_rmse, sigma_px_of
from skytool.photo.image import SkyImage
from skytool.reconstruct.earth import distance_to_height
from skytool.reconstruct.layout import (
    NEST_FINEST,
    NEST_RATIO,
    build_layout,
    layer_groups,
    layer_heights,
    make_volume,
    nested_boxes,
)
from skytool.reconstruct.pipeline import reconstruct
from skytool.reconstruct.quality import Quality
from skytool.reconstruct.solve import Renderer, chroma, floor_curves, solve_densities
from skytool.reconstruct.sun import SUN_COLOUR_RANGE, fit_sun_colour
from skytool.reconstruct.target import disc_label, fill_masked, to_work_grid
from skytool.render.envmap import render_sky
from skytool.sky import make_sky
from skytool.sky.colour import LUMA
from skytool.sky.skyfit import ClearSkyFit, FittedSky, model_radiance

#: A tiny preset: the tests check behaviour, the bench checks accuracy.
TINY = Quality("tiny", work_width=64, columns=48, layers=12, iterations=1, spp=4, final_spp=8)


def sky_image(pixels: np.ndarray, sun, path: str = "synthetic.exr") -> SkyImage:
    """A lat-long SkyImage around ``pixels`` (H, W, 3), the sun given."""
    h, w = pixels.shape[:2]
    proj = LatLong(w)
    theta, phi, _ = proj.angles()
    theta, phi = np.broadcast_to(theta, (h, w)), np.broadcast_to(phi, (h, w))
    none = np.zeros((h, w), dtype=bool)
    masks = {"outside": none, "below_horizon": theta >= np.pi / 2, "glare": none}
    return SkyImage(
        path,
        np.ascontiguousarray(pixels, dtype=np.float32),
        proj,
        "options",
        theta,
        phi,
        masks,
        False,
        sun=sun,
        sun_source="options",
    )


def reconstruct_cli(runner, image, labels, output, *extra: str, quality: str = "tiny"):
    """``skytool reconstruct-clouds`` at the tiny preset (a round trip, not a reconstruction to judge),
    without a progress bar."""
    args = ["reconstruct-clouds", str(image), "--labels", str(labels), "-o", str(output), "--quality", quality]
    return invoke(runner, [*args, "--no-progress", *extra])


def hosek_image(width: int, sun) -> np.ndarray:
    sky = make_sky("hosek", turbidity=3.0, albedo=0.2, sun_elevation_deg=sun.elevation_deg)
    return render_sky(sky, LatLong(width), sun, sun_disk=False).pixels


@pytest.fixture(scope="module")
def cumulus_scene():
    """A procedural cumulus field rendered at 128 px with its label channel, and the volume."""
    from skytool.render.cloudy import render_cloudy
    from skytool.render.volume.render import CloudSettings

    volume = make_clouds("cumulus", coverage=0.4, extent=6000.0, seed=2)
    sun = sun_from_angles(45.0, 150.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.2, sun_elevation_deg=45.0)
    result = render_cloudy(sky, LatLong(128), sun, [volume], CloudSettings(spp=8, seed=1), channels=("label",))
    image = sky_image(result.pixels, sun)
    return image, result.extra["label"].astype(np.uint8), volume


# -- geometry ----------------------------------------------------------------------------------------


def test_distance_to_height_is_the_curved_earth_root():
    h, cam = 1200.0, 1.0
    assert distance_to_height(np.pi / 2, h, cam) == pytest.approx(h - cam, rel=1e-9)
    for e_deg in (0.0, 0.5, 2.0, 10.0, 45.0):
        e = math.radians(e_deg)
        t = float(distance_to_height(e, h, cam))
        # The point reached lies at height h above the sphere (independent check with vectors).
        p = np.array([t * math.cos(e), 0.0, cam + t * math.sin(e) + EARTH_RADIUS_M])
        assert np.linalg.norm(p) - EARTH_RADIUS_M == pytest.approx(h, abs=1e-3)
    # At the horizon the distance is sqrt(2 R h) (about 124 km), where a flat Earth has none; at 2 deg
    # the flat h / sin(e) overshoots by 7 %.
    assert float(distance_to_height(0.0, h, 0.0)) == pytest.approx(math.sqrt(2 * EARTH_RADIUS_M * h + h * h))
    curved, flat = float(distance_to_height(math.radians(2.0), h, 0.0)), h / math.sin(math.radians(2.0))
    assert flat / curved == pytest.approx(1.07, abs=0.01)


def test_clouds_at_the_horizon_are_lifted_over_the_curved_earth():
    sun = sun_from_angles(30.0, 180.0)
    rgb = hosek_image(256, sun)
    labels = np.zeros(rgb.shape[:2], dtype=np.uint8)
    theta = LatLong(256).angles()[0][:, 0]
    elevation = 90.0 - np.degrees(theta)
    band = (elevation > 1.0) & (elevation < 3.0)
    labels[band, 20:40] = CUMULUS
    labels[elevation < 0] = MASKED
    image = sky_image(rgb, sun)
    quality = Quality(
        "q", work_width=256, columns=400, layers=12, iterations=0, spp=4, final_spp=4, max_extent_m=80000.0
    )
    work = to_work_grid(image, labels, quality.work_width)
    layout = build_layout(work, quality)
    assert layout.dropped_pixels == 0
    volumes = make_volume(layout, np.zeros(int(work.cloud.sum())))
    reach = np.concatenate([np.hypot(*_voxel_centres(part)[:2]) for part in layout.parts])
    # 1-3 deg at the cumulus base (1.2 km) is 20-48 km away over the curved Earth (a flat Earth: 23-69 km).
    lo, hi = (float(distance_to_height(math.radians(e), 1200.0)) for e in (3.0, 1.0))
    assert np.quantile(reach, 0.02) > 0.8 * lo
    assert np.quantile(reach, 0.98) < 1.3 * float(distance_to_height(math.radians(1.0), 2400.0))
    assert hi < 1200.0 / math.sin(math.radians(1.0))
    # Rendered from the camera, the volume covers the labelled pixels and not those above them.
    renderer = Renderer(work, FittedSky(_exact_fit(sun), sun), sun)
    from skytool.render.volume.render import CloudSettings, render_clouds

    out = render_clouds(
        renderer.clear, work.projection, volumes, renderer.table, sun, renderer.dni, 3.0, 0.0, CloudSettings(spp=2)
    )
    t = out.transmittance
    assert float(np.mean(t[work.cloud])) < 0.2
    above = np.zeros_like(work.cloud)
    rows = np.nonzero(np.any(work.cloud, axis=1))[0]
    above[: rows.min() - 3] = True
    assert float(np.min(t[above & work.valid])) > 0.999


def _on_base(theta, phi, base: float):
    """Where each direction meets a flat cloud base ``base`` m up (x, y [m]; far off near the horizon)."""
    reach = base / np.maximum(np.cos(theta), 1e-6) * np.sin(theta)  # horizontal distance at the base
    return reach * np.cos(phi), reach * np.sin(phi)


def _overhead_cumulus(radius_m: float, elevation_deg: float = 90.0):
    """The work grid of a round cumulus of ``radius_m`` on the 1.2 km base, its centre seen at
    ``elevation_deg`` (azimuth 0), every direction onto its base disc labelled cumulus."""
    sun = sun_from_angles(40.0, 150.0)
    rgb = hosek_image(256, sun)
    theta, phi, _ = LatLong(256).angles()
    theta, phi = np.broadcast_to(theta, rgb.shape[:2]), np.broadcast_to(phi, rgb.shape[:2])
    base = 1200.0
    centre = base / math.tan(math.radians(elevation_deg)) if elevation_deg < 90 else 0.0
    up = np.cos(theta)
    x, y = _on_base(theta, phi, base)
    labels = np.where((np.hypot(x - centre, y) < radius_m) & (up > 0.05), CUMULUS, CLEAR).astype(np.uint8)
    labels[theta >= np.pi / 2] = MASKED
    return to_work_grid(sky_image(rgb, sun), labels, 256)


def _columns(layout):
    """Per occupied column (part, j, i): the lowest and highest occupied height above the cumulus base."""
    out = {}
    for n, part in enumerate(layout.parts):
        k, j, i = np.unravel_index(part.voxel_index, part.shape)
        h = (k + 0.5) * part.voxel[2] + part.origin[2] - 1200.0
        for key, hk in zip(zip(j.tolist(), i.tolist(), strict=True), h.tolist(), strict=True):
            lo, hi = out.get((n, *key), (math.inf, -math.inf))
            out[(n, *key)] = (min(lo, hk), max(hi, hk))
    return out


def test_heaps_make_a_cumulus_a_dome_on_a_flat_base_as_deep_as_half_its_width():
    from skytool.reconstruct.layout import HEAP_ASPECT

    r = 600.0
    work = _overhead_cumulus(r)
    quality = Quality("q", work_width=256, columns=240, layers=24, iterations=0, spp=4, final_spp=4)
    hull, heaps = (build_layout(work, quality, shape) for shape in ("hull", "heaps"))
    dz = 1200.0 / 24
    # The hull raises every pixel's view through the whole layer (1.2 km); the heaps prior stops the
    # tallest column at its depth, half its width (2 HEAP_ASPECT r), and the rim's columns lower.
    assert max(hi for _, hi in _columns(hull).values()) > 1200.0 - dz
    tops = np.array([hi for _, hi in _columns(heaps).values()])
    depth = 2 * HEAP_ASPECT * r
    assert depth - 2 * dz < np.quantile(tops, 0.999)
    # (A few pixels at the zenith own no voxel under the dome and keep their lowest one, above it.)
    assert np.mean(tops > depth + 2 * dz) < 0.01
    assert np.quantile(tops, 0.1) < 0.6 * tops.max()
    # Every column stands on the flat base.
    assert max(lo for lo, _ in _columns(heaps).values()) < dz

    # The dome's volume: a half-ellipsoid of semi-axes r, r and the depth.
    def volume(layout):
        return sum(part.voxel_index.size * float(np.prod(part.voxel)) for part in layout.parts)

    assert volume(heaps) == pytest.approx(2 / 3 * math.pi * r**2 * (2 * HEAP_ASPECT * r), rel=0.25)
    assert volume(heaps) < 0.6 * volume(hull)
    # No cloud pixel that owns a voxel of the hull is left without one to carry its density.
    assert _owners(heaps) == _owners(hull)


def _owners(layout) -> set[int]:
    return set(np.concatenate([part.voxel_pixel for part in layout.parts]).tolist())


def test_heaps_keep_no_overhang_of_a_cloud_seen_low():
    work = _overhead_cumulus(800.0, elevation_deg=25.0)
    quality = Quality("q", work_width=256, columns=240, layers=24, iterations=0, spp=4, final_spp=4)
    hull, heaps = (build_layout(work, quality, shape) for shape in ("hull", "heaps"))
    # Seen at 25 deg, the view of the layer slants 2.6 km away behind the cloud; the prior keeps the
    # columns that stand on the base, as deep as the dome allows.
    columns = _columns(heaps)
    assert max(lo for lo, _ in columns.values()) < 1200.0 / 24
    assert heaps.occupied_voxels < 0.5 * hull.occupied_voxels
    assert max(hi for _, hi in columns.values()) < 800.0 + 100.0
    assert _owners(heaps) == _owners(hull)


def test_heaps_lie_inside_the_true_cumulus_more_often_than_the_hull(cumulus_scene):
    image, labels, truth = cumulus_scene
    work = to_work_grid(image, labels, 128)
    quality = Quality("q", work_width=128, columns=240, layers=24, iterations=0, spp=4, final_spp=4)
    ext = truth.extinction
    nz, ny, nx = ext.shape

    def inside(layout) -> tuple[float, float]:
        """The share of the layout's volume inside the true cloud, and its volume over the truth's."""
        hit = total = 0.0
        for part in layout.parts:
            x, y, h = _voxel_centres(part)
            i = np.floor((x - truth.origin[0]) / truth.voxel[0]).astype(int)
            j = np.floor((y - truth.origin[1]) / truth.voxel[1]).astype(int)
            k = np.floor((h - truth.origin[2]) / truth.voxel[2]).astype(int)
            ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny) & (k >= 0) & (k < nz)
            cell = float(np.prod(part.voxel))
            hit += cell * np.count_nonzero(ext[k[ok], j[ok], i[ok]] > 0)
            total += cell * x.size
        return hit / total, total / (np.count_nonzero(ext > 0) * float(np.prod(truth.voxel)))

    (p_hull, v_hull), (p_heaps, v_heaps) = (inside(build_layout(work, quality, s)) for s in ("hull", "heaps"))
    # The hull's slanted prisms run far outside the clouds (17 % inside, 5.9x the true volume when
    # written); the heaps are half cloud, at 2x.
    assert p_heaps > 2 * p_hull
    assert v_heaps < 0.5 * v_hull and v_heaps > 1.0


def test_small_clouds_across_the_sky_cover_little_clear_sky_beside_them():
    """Discs of 300 m radius on the cumulus base, 1.5 km apart out to 6 km, made opaque: the path
    tracer's primary rays through the clear work pixels beside them meet cloud over 12 % of the clouds'
    own solid angle (22 % with the voxels of a whole work pixel before 2026-12-23), and no ray passes
    through a cloud pixel."""
    sun = sun_from_angles(40.0, 150.0)
    rgb = hosek_image(256, sun)
    image = sky_image(rgb, sun)
    up = np.cos(image.theta)
    x, y = _on_base(image.theta, image.phi, 1200.0)
    g = np.arange(-6000.0, 6001.0, 1500.0)
    cx, cy = np.meshgrid(g, g)
    near = np.min(np.hypot(x[..., None] - cx.ravel(), y[..., None] - cy.ravel()), axis=-1)
    labels = np.where((near < 300.0) & (up > 0.05), CUMULUS, CLEAR).astype(np.uint8)
    labels[image.theta >= np.pi / 2] = MASKED
    work = to_work_grid(image, labels, 128)
    quality = Quality("q", work_width=128, columns=480, layers=40, iterations=0, spp=4, final_spp=4)
    layout = build_layout(work, quality)
    volumes = make_volume(layout, np.full(int(np.count_nonzero(work.cloud)), 4.0))
    renderer = Renderer(work, FittedSky(ClearSkyFit(3.0, 1.0, 0.0, 1000, False, 40.0), sun), sun, aerial=False)
    _, t = renderer.render_with_transmittance(volumes, 16, seed=1)
    solid = work.projection.solid_angles() * np.ones(work.theta.shape)
    clear = work.valid & (work.labels == CLEAR)
    cloud_solid = float(solid[work.cloud].sum())
    assert float((solid * (1.0 - t))[clear].sum()) < 0.16 * cloud_solid
    assert float((solid * t)[work.cloud].sum()) < 0.01 * cloud_solid


#: Two box cumuli north of the camera (azimuth 0), 2 km across, on the 1.2 km base and 1.2 km deep:
#: from 8 to 10 km and from 14 to 17 km out. Seen 7-17 and 4-10 deg up, they make one run of pixels.
BOX_HEAPS = ((8000.0, 10000.0), (14000.0, 17000.0))


def _box_first_hit(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """The horizontal distance [m] at which each direction's ray, from the camera 1 m up over a flat
    Earth, first enters one of BOX_HEAPS (inf where it meets none)."""
    from skytool.geometry.frames import direction_from_angles

    d = direction_from_angles(theta, phi)
    first = np.full(np.shape(theta), np.inf)
    for near, far in BOX_HEAPS:
        lo, hi = np.array([-1000.0, near, 1199.0]), np.array([1000.0, far, 2399.0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = lo / d, hi / d
        enter = np.nanmax(np.minimum(t1, t2), axis=-1)
        leave = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (leave > np.maximum(enter, 0.0)) & (d[..., 2] > 0)
        first = np.where(hit, np.minimum(first, enter * np.hypot(d[..., 0], d[..., 1])), first)
    return first


def _box_heaps_work(sun, width_px: int = 512):
    image = sky_image(hosek_image(width_px, sun), sun)
    labels = np.where(np.isfinite(_box_first_hit(image.theta, image.phi)), CUMULUS, CLEAR).astype(np.uint8)
    labels[image.theta >= np.pi / 2] = MASKED
    return to_work_grid(image, labels, width_px)


def _nearest_voxel(layout, pixels: int) -> np.ndarray:
    """Per volume cloud pixel, the horizontal distance of the nearest voxel it owns: where its cloud
    begins along its view."""
    nearest = np.full(pixels, np.inf)
    for part in layout.parts:
        x, y, _ = _voxel_centres(part)
        np.minimum.at(nearest, part.voxel_pixel, np.hypot(x, y))
    return nearest


def test_distant_cumulus_with_their_faces_in_the_sun_stand_where_they_are():
    """Two heaps 8-10 and 14-17 km out, one run of pixels 4-17 deg up. The hull (and the dome on its
    footprint) lifts them to a wedge of base from 4 km out, its top along the view of the highest
    pixel: each pixel's cloud begins 2.5 km nearer than the heap it shows. With the sun behind the
    camera, the towers begin where the heaps do, within half a heap's width (1.2 km)."""
    from skytool.reconstruct.heaps import heap_width

    quality = Quality("q", work_width=512, columns=480, layers=24, iterations=0, spp=4, final_spp=4)
    behind = sun_from_angles(40.0, 180.0)  # the sun in the south: the faces towards the camera are lit
    work = _box_heaps_work(behind)
    truth = _box_first_hit(work.theta, work.phi)[work.volume_cloud]
    assert np.all(np.isfinite(truth))
    hull, heaps, no_sun = (build_layout(work, quality, s, sun) for s, sun in
                           (("hull", behind), ("heaps", behind), ("heaps", None)))  # fmt: skip
    far = truth > 13000.0
    for layout in (hull, no_sun):
        miss = np.abs(_nearest_voxel(layout, truth.size) - truth)
        assert np.median(miss) > 2000.0
    # The towers' domes begin in front of the boxes' faces, by less than half a heap's width (the
    # dome's crest stands where the box's top edge does: see the next test).
    width = heap_width(*layer_heights(CUMULUS))
    miss = np.abs(_nearest_voxel(heaps, truth.size) - truth)
    assert np.median(miss) < 0.5 * width
    assert np.quantile(miss, 0.9) < 0.6 * width
    # The farther heap, seen below the nearer one, stands within the footprint, not beyond it.
    assert np.median(miss[far]) < 300.0
    # Every pixel that owned a voxel of the hull owns one still.
    assert _owners(heaps) == _owners(hull)
    # A view through a tower crosses it about a heap's width: its density's slant factor is the
    # heap's depth over its width, not the sine of the elevation (under 0.2 below 10 deg).
    from skytool.reconstruct.layout import HEAP_ASPECT

    assert np.all(hull.slant[far] < 0.2)
    assert np.all(heaps.slant[far] == pytest.approx(HEAP_ASPECT))

    # Stratocumulus is a layer whose cells join: seen low, its underside, and nothing is cut.
    import dataclasses

    def as_sc(labels):
        return None if labels is None else np.where(labels == CUMULUS, STRATOCUMULUS, labels).astype(np.uint8)

    sc = dataclasses.replace(work, labels=as_sc(work.labels), filled=as_sc(work.filled))
    lit, plain = (build_layout(sc, quality, "heaps", sun) for sun in (behind, None))
    assert lit.occupied_voxels == plain.occupied_voxels
    assert np.array_equal(lit.slant, plain.slant)

    # The sun beyond the heaps: their faces towards the camera are shaded, and nothing is cut; a sun
    # at the zenith lights no vertical face.
    beyond = sun_from_angles(40.0, 0.0)
    work = _box_heaps_work(beyond)
    plain = build_layout(work, quality, "heaps", None)
    for sun in (beyond, sun_from_angles(90.0, 0.0)):
        assert build_layout(work, quality, "heaps", sun).occupied_voxels == plain.occupied_voxels


def test_the_towers_faces_towards_the_camera_are_domed():
    """A tower's top rises from the base at its front to the layer's top half a heap's width behind
    (the near side of a cumulus dome), and that crest lies on the view of the run's highest pixel: the
    face the camera sees leans back towards a sun behind the camera, as a heap's dome does, where a
    wall's face would stand upright at the crest's distance."""
    from skytool.reconstruct.heaps import heap_width

    quality = Quality("q", work_width=512, columns=480, layers=24, iterations=0, spp=4, final_spp=4)
    behind = sun_from_angles(40.0, 180.0)
    work = _box_heaps_work(behind)
    layout = build_layout(work, quality, "heaps", behind)
    base, top = layer_heights(CUMULUS)
    x, y, z = (np.concatenate(c) for c in zip(*(_voxel_centres(p) for p in layout.parts), strict=True))
    # The plane of the heaps (azimuth 0, north), the first tower (in front of the farther heap).
    plane = (np.abs(x) < 150.0) & (y > 5000.0) & (y < 12000.0)
    y, z = y[plane], z[plane]
    front, width = y.min(), heap_width(base, top)
    crest = y[z >= z.max() - 1.0].min()
    assert z.max() > top - 100.0
    assert crest - front == pytest.approx(0.5 * width, rel=0.2)
    # An eighth of a heap's width behind its front, the dome is two thirds of the layer's depth up (a
    # wall: all of it).
    near = np.abs(y - (front + width / 8)) < 100.0
    assert z[near].max() < base + 0.85 * (top - base)
    assert z[near].max() > base + 0.4 * (top - base)
    # The crest is where the highest pixel's view meets the layer's top: the run's upper edge.
    run = work.volume_cloud & (np.abs((np.degrees(work.phi) + 180.0) % 360.0 - 180.0) < 2.0)
    highest = 90.0 - np.degrees(work.theta[run].min()) + 90.0 / work.theta.shape[0]
    assert math.degrees(math.atan2(z.max(), crest)) == pytest.approx(highest, abs=1.0)


def test_an_unknown_shape_is_refused():
    work = _overhead_cumulus(600.0)
    with pytest.raises(ValueError, match="shape must be one of heaps, hull"):
        build_layout(work, TINY, "blobs")


def test_layers_far_apart_get_boxes_of_their_own():
    layers = {lab: layer_heights(lab) for lab in (CUMULUS, STRATOCUMULUS, CIRRUS, STRATUS)}
    # Stratus (0.5-1 km) and cumulus (1.2-2.4 km) are 200 m apart, less than either is thick; cirrus is
    # 6.6 km above them.
    assert layer_groups(layers) == [[STRATUS, CUMULUS, STRATOCUMULUS], [CIRRUS]]
    assert layer_groups({CIRRUS: layers[CIRRUS]}) == [[CIRRUS]]


@pytest.mark.parametrize("columns", [240, 480, 640])
def test_nested_boxes_tile_the_square_without_overlap(columns):
    half, finest = 30000.0, 25.0
    boxes = nested_boxes(half, columns, finest)
    rects = [(x0, y0, x0 + nx * s, y0 + ny * s, s) for x0, y0, nx, ny, s in boxes]
    area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1, _ in rects)
    assert area == pytest.approx((2 * half) ** 2, rel=1e-9)
    for a, b in itertools.combinations(rects, 2):
        overlap_x = min(a[2], b[2]) - max(a[0], b[0])
        overlap_y = min(a[3], b[3]) - max(a[1], b[1])
        assert overlap_x <= 1e-6 or overlap_y <= 1e-6
    assert all(nx % 4 == 0 and ny % 4 == 0 for _, _, nx, ny, _ in boxes)
    sizes = [s for *_, s in boxes]
    # The outer level has `columns` voxels across the square; the inner one's voxels are NEST_FINEST of
    # a work pixel at the base overhead (within the NEST_RATIO step), and each level is finer inwards.
    assert sizes[0] == pytest.approx(2 * half / (4 * math.ceil(columns / 4)))
    assert NEST_FINEST * finest / NEST_RATIO < sizes[-1] <= NEST_FINEST * finest
    assert sizes == sorted(sizes, reverse=True)
    inner = boxes[-1]
    assert inner[0] == inner[1] == pytest.approx(-inner[2] * inner[4] / 2)  # centred on the camera


def test_sun_colour_from_the_clouds():
    rng = np.random.default_rng(5)
    n = 400
    sky_lit = rng.uniform(0.1, 1.0, (n, 1)) * np.array([0.6, 0.8, 1.2])
    sunlit = rng.uniform(0.5, 20.0, (n, 1)) * np.array([1.0, 0.95, 0.85])
    true = np.array([1.3, 0.95, 0.8])
    true /= float((true * sunlit.mean(0)) @ LUMA / (sunlit.mean(0) @ LUMA))  # unit luminance on the sunlight
    target = sky_lit + sunlit * true * rng.uniform(0.8, 1.25, (n, 1))  # brightness off, colour exact
    gain = fit_sun_colour(sky_lit + sunlit, sky_lit, target, np.ones(n))
    np.testing.assert_allclose(gain, true, rtol=0.03)
    # A sun rendered white and seen white needs no gain; one that no pixel shows is left alone.
    np.testing.assert_allclose(fit_sun_colour(sky_lit + sunlit, sky_lit, sky_lit + sunlit, np.ones(n)), 1.0)
    np.testing.assert_allclose(fit_sun_colour(sky_lit, sky_lit, sky_lit, np.ones(n)), 1.0)


def test_response_curves_that_fall_to_black_still_solve():
    """A slab far denser than typical renders black at the top levels: the solve must still find the
    density that gives each target, on the dense side of the curve's peak, as its colour says."""
    levels = np.array([-4.5, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0])

    def response(u: np.ndarray) -> np.ndarray:  # brightens as a thin cloud scatters, then darkens
        tau = 3.0 * np.exp(u)
        return 5.0 + 40.0 * tau * np.exp(-tau)

    u_true = np.linspace(-0.8, 0.9, 50)
    target = response(u_true)
    curves = np.repeat(response(levels)[:, None], u_true.size, axis=1)
    curves[levels >= 1.0] = 0.0  # no path escapes within the renderer's bounces
    floored = floor_curves(curves)
    assert np.all(np.isfinite(np.log(floored)))
    np.testing.assert_array_equal(floored[levels < 1.0], curves[levels < 1.0])
    assert np.all(floored >= 1e-3 * curves.max(axis=0))

    def blue(u: np.ndarray) -> np.ndarray:  # log(B/R), whiter as the cloud thickens; black is white
        return np.where(u >= 1.0, 0.0, 0.8 * np.exp(-3.0 * np.exp(u)))

    colour = (np.repeat(blue(levels)[:, None], u_true.size, axis=1), blue(u_true), np.zeros(u_true.size))
    u = solve_densities(levels, floored, target, np.ones(u_true.size), colour)
    # Between levels the curve is interpolated in log luminance: the solved density gives the target
    # to within that interpolation's error (the refinements correct the rest), on the dense branch.
    dense = u_true <= 0.0
    np.testing.assert_allclose(response(u[dense]), target[dense], rtol=0.2)
    assert np.all(u[dense] > -1.1)  # past the peak (tau = 1)
    # Beyond, the curve interpolates towards its floor and the solve stays on the dense side.
    assert np.all(u[~dense] >= u[dense].max()) and np.all(np.diff(u) >= -1e-9)


def test_colour_tells_a_thin_cloud_from_a_thick_one_of_the_same_luminance():
    """A thin cloud (the sky through it) and a thick one (its shaded base) can show the same
    luminance; only the colour tells them apart. Each group's colour cast (the camera's against the
    renderer's) must not move the solution."""
    levels = np.linspace(-4.5, 2.0, 14)  # fine enough that the interpolation's error stays small

    def luminance(u: np.ndarray) -> np.ndarray:  # brightest between the branches, equal at -3.5 and 0.5
        return 5.0 + 20.0 * np.exp(-0.5 * (u + 1.5) ** 2)

    def blue(u: np.ndarray) -> np.ndarray:  # log(B/R): the sky's blue when thin, white when thick
        return 0.8 / (1.0 + np.exp(2.0 * (u + 2.0)))

    rng = np.random.default_rng(3)
    n = 200
    thin = rng.random(n) < 0.35  # the luminance-only solution is right for most pixels of each group
    u_true = np.where(thin, -3.5, 0.5)
    groups = np.arange(n) % 2
    cast = np.where(groups == 0, 0.3, -0.25)
    curves = np.repeat(luminance(levels)[:, None], n, axis=1)
    curve_chroma = np.repeat(blue(levels)[:, None], n, axis=1)
    target, target_chroma = luminance(u_true), blue(u_true) + cast

    by_luminance = solve_densities(levels, curves, target, np.ones(n))
    assert np.all(by_luminance[thin] > -1.0)  # the pull to the typical density takes the thick branch
    u = solve_densities(levels, curves, target, np.ones(n), (curve_chroma, target_chroma, groups))
    # The right branch for every pixel, and its luminance within the interpolation's error.
    assert np.all(u[thin] < -2.5) and np.all(u[~thin] > -0.5)
    np.testing.assert_allclose(luminance(u), target, rtol=0.05)
    # With no cast, the same.
    np.testing.assert_allclose(
        solve_densities(levels, curves, target, np.ones(n), (curve_chroma, blue(u_true), groups)), u, atol=1e-9
    )
    assert np.allclose(chroma(np.array([[1.0, 1.0, 2.0]])), math.log(2.0))
    # A pixel with no red at all (log ratio +20), far from every colour of the curves, is solved by
    # its luminance alone: not pulled to the bluest, thinnest density.
    odd = np.flatnonzero(~thin)[:5]
    odd_chroma = target_chroma.copy()
    odd_chroma[odd] = chroma(np.array([0.0, 1.0, 1.0]))
    u_odd = solve_densities(levels, curves, target, np.ones(n), (curve_chroma, odd_chroma, groups))
    np.testing.assert_array_equal(u_odd[odd], by_luminance[odd])
    assert np.all(u_odd[odd] > -0.5)


def test_a_colour_cast_far_from_the_renderers_weakens_the_colour_term(monkeypatch):
    """Kloofendal: its cumulus is 0.17 (ln B/R) bluer than the renderer's, and its thin cloud whiter
    than the renderer's thin cloud of the same luminance. With the full colour weight the colour pulls
    the thin pixels thicker than their luminance allows; a cast that large weakens the colour term, and
    the luminance decides. A cast within CHROMA_TRUST keeps the full weight."""
    import skytool.reconstruct.solve as solve
    from skytool.reconstruct.solve import CHROMA_TRUST, CHROMA_WEIGHT

    levels = np.linspace(-4.5, 2.0, 14)

    def luminance(u: np.ndarray) -> np.ndarray:  # brighter as it thickens; flat where thin (the sky)
        return 5.0 + 20.0 / (1.0 + np.exp(-2.0 * (u + 0.5)))

    def blue(u: np.ndarray) -> np.ndarray:
        return 0.8 / (1.0 + np.exp(2.0 * (u + 2.0)))

    n = 300
    u_true = np.where(np.arange(n) < 100, -3.0, 0.5)  # a third thin, the rest thick
    thin = u_true < -1.0
    curves = np.repeat(luminance(levels)[:, None], n, axis=1)
    curve_chroma = np.repeat(blue(levels)[:, None], n, axis=1)
    target = luminance(u_true)
    # The camera's clouds 0.17 bluer than the renderer's; its thin ones 0.45 whiter than that.
    target_chroma = blue(u_true) + 0.17 - np.where(thin, 0.45, 0.0)
    colour = (curve_chroma, target_chroma, np.zeros(n))
    u = solve_densities(levels, curves, target, np.ones(n), colour)
    np.testing.assert_allclose(luminance(u), target, rtol=0.05)
    # A cast within CHROMA_TRUST (solved here at the shipped trust, below with no limit).
    small = (curve_chroma, blue(u_true) + 0.8 * CHROMA_TRUST - np.where(thin, 0.45, 0.0), np.zeros(n))
    shipped = solve_densities(levels, curves, target, np.ones(n), small)
    monkeypatch.setattr(solve, "CHROMA_TRUST", np.inf)
    # The full weight (as before 2026-12-24) takes the thin pixels more than 10 % too bright.
    full = solve_densities(levels, curves, target, np.ones(n), colour)
    assert np.all(luminance(full[thin]) > 1.1 * target[thin])
    # Within CHROMA_TRUST the weight is full: the same solve as with no limit.
    np.testing.assert_array_equal(shipped, solve_densities(levels, curves, target, np.ones(n), small))
    assert CHROMA_WEIGHT == 1.0 and 0.0 < CHROMA_TRUST <= 0.1


def _clear_dome(width: int):
    """A lat-long work grid of ``width`` with a smooth blue fitted sky: (theta, phi, the upper hemisphere,
    the fitted sky, and ``work(rgb, labels)`` that makes a WorkTarget of it)."""
    from skytool.reconstruct.target import WorkTarget

    proj = LatLong(width)
    theta, phi, _ = proj.angles()
    theta, phi = np.broadcast_to(theta, (width // 2, width)), np.broadcast_to(phi, (width // 2, width))
    upper = theta < np.pi / 2
    fitted = np.stack([0.3, 0.5, 1.0], axis=-1) * (1.0 + np.cos(theta))[..., None]

    def work(rgb: np.ndarray, labels: np.ndarray) -> WorkTarget:
        return WorkTarget(proj, rgb, labels, upper, theta, phi)

    return theta, phi, upper, fitted, work


def test_the_sky_behind_the_clouds_takes_the_colour_of_the_captures_clear_sky_nearby():
    from skytool.reconstruct.solve import SKY_CAST_RING_PX, sky_cast

    _, phi, upper, fitted, make_work = _clear_dome(128)
    # The capture's sky: whiter towards azimuth 0, bluer opposite, and 20 % brighter than the fit.
    cast = np.stack([0.3 * np.cos(phi), np.zeros_like(phi), -0.3 * np.cos(phi)], axis=-1)
    capture = 1.2 * fitted * np.exp(cast)
    labels = np.where(upper, CLEAR, MASKED).astype(np.uint8)
    cloud = (slice(10, 20), slice(30, 50))
    labels[cloud] = CUMULUS
    capture[cloud] = 5.0  # white cloud
    ring = np.zeros((64, 128), dtype=bool)
    ring[9:21, 29:51] = True
    ring[cloud] = False
    with_halo = capture.copy()
    with_halo[ring] = 3.0  # the cloud's light in the clear pixels beside it

    def work(rgb: np.ndarray, lab: np.ndarray = labels):
        return make_work(rgb, lab)

    gain = sky_cast(work(with_halo), fitted)
    assert SKY_CAST_RING_PX >= 1
    np.testing.assert_array_equal(gain, sky_cast(work(capture), fitted))  # the halo is left out
    # The luminance is the fit's, everywhere; the colour the capture's, behind the cloud too.
    np.testing.assert_allclose((fitted * gain) @ LUMA, fitted @ LUMA, rtol=1e-9)
    got, want = chroma(fitted * gain), chroma(fitted * np.exp(cast))
    near = np.zeros((64, 128), dtype=bool)
    near[5:25, 25:55] = True
    assert np.abs(got - want)[upper & ~near].max() < 0.05 and np.ptp(want[upper]) > 1.0
    # Behind the cloud, the colour of the sky around it (which varies with azimuth across it).
    assert want[near].min() - 0.02 < got[cloud].min() and got[cloud].max() < want[near].max() + 0.02
    assert np.abs(got - want)[cloud].mean() < 0.05
    # A capture in the fit's colour, or one with no clear sky, leaves the fit as it is.
    np.testing.assert_allclose(sky_cast(work(np.where(labels[..., None] == CLEAR, 0.7 * fitted, 5.0)), fitted), 1.0)
    overcast = np.where(upper, CUMULUS, MASKED).astype(np.uint8)
    np.testing.assert_array_equal(sky_cast(work(capture, overcast), fitted), 1.0)


def test_the_air_in_front_of_the_clouds_shines_as_the_captures_clear_sky_beside_them_never_brighter():
    """Near a low sun a real sky's horizon band is dimmer than the fit (wasteland: 0.5-1.0 ln in its
    last 5 deg). The air light in front of a distant cloud takes the capture's clear luminance nearby,
    over a narrow zenith; a clear sky brighter than the fit (a cloud's halo) does not brighten it."""
    from skytool.reconstruct.solve import AIR_MAX_GAIN, air_gain

    theta, phi, upper, fitted, make_work = _clear_dome(256)
    zen = np.degrees(theta)
    # The capture: 0.45 of the fit in the last 8 deg above the horizon, the fit above; 1.5 times
    # brighter than the fit in a sector away from the cloud.
    dim = np.where(zen > 82.0, 0.45, 1.0)
    sector = (np.abs(np.degrees(phi) - 270.0) < 20.0) & (zen < 60.0)
    capture = fitted * np.where(sector, 1.5, dim)[..., None]
    labels = np.where(upper, CLEAR, MASKED).astype(np.uint8)
    row = np.flatnonzero((zen[:, 0] > 86.0) & (zen[:, 0] < 89.0))
    cloud = (slice(row[0], row[-1] + 1), slice(20, 40))  # a cloud bank low in the dim band
    labels[cloud] = CUMULUS
    capture[cloud] = 0.5 * fitted[cloud]
    halo = capture.copy()
    halo[row[0] - 2 : row[0], 20:40] *= 4.0  # cloud light in the clear pixels just above the bank

    def work(rgb: np.ndarray, lab: np.ndarray = labels):
        return make_work(rgb, lab)

    gain = air_gain(work(capture), fitted)
    np.testing.assert_array_equal(gain, air_gain(work(halo), fitted))  # the ring beside a cloud is left out
    assert AIR_MAX_GAIN == 1.0 and gain.max() <= 1.0
    # Behind the bank, the dim band's gain (within 10 %); 4 deg above the band, the fit's (within 3 %).
    np.testing.assert_allclose(gain[cloud], 0.45, rtol=0.1)
    high = (zen > 73.0) & (zen < 78.0)
    assert np.all(np.abs(gain[high] - 1.0) < 0.03)
    # The brighter sector is not taken as brighter air.
    np.testing.assert_allclose(gain[sector & (zen < 50.0)], 1.0)
    # A capture with no clear sky leaves the fit as it is.
    overcast = np.where(upper, CUMULUS, MASKED).astype(np.uint8)
    np.testing.assert_array_equal(air_gain(work(capture, overcast), fitted), 1.0)


def _voxel_centres(part) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k, j, i = np.unravel_index(part.voxel_index, part.shape)
    return (
        part.origin[0] + (i + 0.5) * part.voxel[0],
        part.origin[1] + (j + 0.5) * part.voxel[1],
        part.origin[2] + (k + 0.5) * part.voxel[2],
    )


def _exact_fit(sun) -> ClearSkyFit:
    return ClearSkyFit(3.0, 1.0, 0.0, 1000, False, sun.elevation_deg)


# -- the work grid and the estimators ----------------------------------------------------------------


def test_work_grid_averages_and_conserves_irradiance():
    sun = sun_from_angles(35.0, 100.0)
    rgb = hosek_image(512, sun)
    image = sky_image(rgb, sun)
    labels = np.where(image.theta < np.pi / 2, CLEAR, MASKED).astype(np.uint8)
    work = to_work_grid(image, labels, 128)
    up = image.theta < np.pi / 2
    e_in = horizontal_irradiance(rgb, image.projection, up)
    e_work = horizontal_irradiance(work.rgb, work.projection, work.valid)
    np.testing.assert_allclose(e_work, e_in, rtol=0.01)
    assert not work.cloud.any() and work.valid[: work.projection.height // 2].all()


def test_an_undetermined_turbidity_is_the_fallback_whatever_pixels_the_fit_draws():
    """The clear-sky fit draws 6000 of the clear pixels at random (by seed). A Hosek-Wilkie sky of
    turbidity 5 with 10 % pixel noise keeps its own turbidity for every seed. With noise of 1 in ln L
    the turbidities fit about equally well, and the seed used to pick among them (5, 6.5, 5, 5, 5, 4 for
    seeds 0-5): the fit now keeps the fallback turbidity 3 for every seed."""
    from skytool.sky.skyfit import FALLBACK_TURBIDITY, fit_clear_sky, pick_turbidity

    assert pick_turbidity([(2.0, 0.0, 0.300), (3.0, 0.0, 0.302), (8.0, 0.0, 0.299)])[0] == FALLBACK_TURBIDITY
    assert pick_turbidity([(2.0, 0.0, 0.02), (3.0, 0.0, 0.05), (8.0, 0.0, 0.30)])[0] == 2.0
    sun = sun_from_angles(8.0, 200.0)
    sky = make_sky("hosek", turbidity=5.0, albedo=0.2, sun_elevation_deg=8.0)
    base = render_sky(sky, LatLong(256), sun, sun_disk=False).pixels
    for sigma, want in ((0.1, 5.0), (1.0, FALLBACK_TURBIDITY)):
        noise = np.random.default_rng(1).lognormal(0.0, sigma, (128, 256, 1))
        image = sky_image((base * noise).astype(np.float32), sun)
        clear = image.theta < np.radians(85.0)
        fits = [fit_clear_sky(image.pixels, clear, image.theta, image.phi, sun, seed=seed) for seed in range(6)]
        assert {f.turbidity for f in fits} == {want}, [f.turbidity for f in fits]


def test_the_reconstruction_fit_keeps_the_clear_pixels_irradiance():
    """A clear sky with a brighter band half way up, which the model's smooth terms cannot follow: the median log
    ratio sets the scale for the typical pixel, and the horizontal irradiance over the clear pixels
    comes out off by several percent. With the irradiance weights the scale gives those pixels their
    own irradiance (metrics' own integral over every clear pixel, not the fit's sample). A sky the
    model follows keeps its scale, and so does one with a patch of bright veil among its clear pixels
    (the sum runs over the pixels the fit keeps, not over its outliers)."""
    from skytool.sky.skyfit import fit_clear_sky

    sun = sun_from_angles(40.0, 120.0)
    proj = LatLong(256)
    base = hosek_image(256, sun)
    theta = np.broadcast_to(proj.angles()[0], base.shape[:2])
    clear = theta < np.radians(88.0)
    veil = np.zeros(base.shape[:2], dtype=bool)
    veil[40:60, 150:190] = True  # 800 of the 16 000 clear pixels, 40 % brighter

    def irradiance(rgb):
        return float(horizontal_irradiance(rgb, proj, clear) @ LUMA)

    for case in ("model", "band", "veil"):
        gain = np.exp(0.5 * np.sin(2.0 * theta) ** 2) if case == "band" else np.ones(theta.shape)
        if case == "veil":
            gain = np.where(veil, 1.4, 1.0)
        observed = (0.02 * base * gain[..., None]).astype(np.float32)
        image = sky_image(observed, sun)
        plain = fit_clear_sky(image.pixels, clear, image.theta, image.phi, sun)
        weighted = fit_clear_sky(image.pixels, clear, image.theta, image.phi, sun, solid_angles=proj.solid_angles())
        if case == "band":
            want = irradiance(observed)
            assert abs(irradiance(model_radiance(plain, sun, image.theta, image.phi)) / want - 1.0) > 0.03
            assert irradiance(model_radiance(weighted, sun, image.theta, image.phi)) == pytest.approx(want, rel=0.005)
            assert plain.irradiance_gain == 1.0
            assert weighted.irradiance_gain == pytest.approx(weighted.scale / plain.scale)
            assert weighted.describe()["irradiance_gain"] > 1.03
        else:
            assert plain.scale == pytest.approx(0.02, rel=0.002)
            assert weighted.scale == pytest.approx(0.02, rel=0.002), case


def test_labels_take_the_majority_and_a_cloud_share():
    sun = sun_from_angles(35.0, 100.0)
    image = sky_image(hosek_image(256, sun), sun)
    labels = np.zeros(image.shape, dtype=np.uint8)
    labels[:, :128] = CIRRUS  # the western half
    labels[image.theta >= np.pi / 2] = MASKED
    work = to_work_grid(image, labels, 64)
    up = work.valid
    assert np.all(work.labels[up][:, None] == work.labels[up][:, None])
    assert set(np.unique(work.labels[up])) == {CLEAR, CIRRUS}
    assert np.count_nonzero(work.labels == CIRRUS) == pytest.approx(np.count_nonzero(up) / 2, rel=0.05)


def test_relative_rmse_removes_the_noise_of_independent_renders():
    rng = np.random.default_rng(3)
    proj = LatLong(256)
    truth = 1.0 + rng.random((128, 256, 3))
    biased = truth * 1.1  # a 10 % error in expectation
    noisy_a = biased + rng.normal(0.0, 0.5, truth.shape)
    noisy_b = biased + rng.normal(0.0, 0.5, truth.shape)
    expected = relative_rmse(biased, truth, proj)
    assert relative_rmse(noisy_a, truth, proj) > 2 * expected  # one render: dominated by its noise
    assert relative_rmse(noisy_a, truth, proj, pred_b=noisy_b) == pytest.approx(expected, rel=0.1)
    target_a = truth + rng.normal(0.0, 0.3, truth.shape)
    target_b = truth + rng.normal(0.0, 0.3, truth.shape)
    got = relative_rmse(noisy_a, target_a, proj, pred_b=noisy_b, ref_b=target_b)
    assert got == pytest.approx(expected, rel=0.15)
    half = np.zeros(truth.shape[:2], dtype=bool)
    half[:, :128] = True  # a mask: only the pixels it keeps count
    outside_changed = np.where(half[..., None], biased, 9.0)
    assert relative_rmse(outside_changed, truth, proj, mask=half) == relative_rmse(biased, truth, proj, mask=half)
    assert relative_rmse(outside_changed, truth, proj) > 3 * expected


def test_coarse_relative_rmse_keeps_a_bias_and_drops_pixel_detail():
    proj = LatLong(128)
    yy, xx = np.mgrid[0:64, 0:128]
    ref = np.full((64, 128, 3), 2.0)
    checker = np.where((yy + xx) % 2 == 0, 1.2, 0.8)[..., None]  # +-20 % from pixel to pixel
    detail = ref * checker
    sigma = sigma_px_of(COARSE_SIGMA_DEG, 128)
    assert relative_rmse(detail, ref, proj) == pytest.approx(0.2, rel=1e-6)
    assert relative_rmse(detail, ref, proj, sigma_px=sigma) < 0.02  # the detail averages out
    # A bias of the whole field stays whole at any scale.
    assert relative_rmse(ref * 1.1, ref, proj, sigma_px=sigma) == pytest.approx(0.1, rel=1e-6)
    # Only the masked pixels are smoothed together: a bright field outside does not bleed in.
    mask = np.zeros((64, 128), dtype=bool)
    mask[10:30, 40:80] = True
    outside = np.where(mask[..., None], ref, 1e5)
    assert relative_rmse(outside, ref, proj, mask=mask, sigma_px=sigma) == pytest.approx(0.0, abs=1e-9)
    # The columns wrap, as azimuth does: a cloud across the seam is smoothed as one.
    seam = np.zeros((64, 128), dtype=bool)
    seam[10:30, :2] = seam[10:30, -2:] = True  # without the wrap, each side would keep its 30 %
    left = np.where((xx < 64)[..., None], ref * 1.3, ref * 0.7)  # +30 % on the seam's east side
    one_side = relative_rmse(left, ref, proj, mask=seam)
    assert one_side == pytest.approx(0.3, rel=1e-6)
    assert relative_rmse(left, ref, proj, mask=seam, sigma_px=sigma) < 0.6 * one_side


def test_fitted_sky_is_the_fit_in_the_image_units():
    sun = sun_from_angles(25.0, 90.0)
    fit = ClearSkyFit(4.0, 2.5, 0.0, 1000, False, 25.0, white_balance=(0.5, 1.0, 2.0), shape=(0.1, 0.0, 0.0, 0.2))
    sky = FittedSky(fit, sun)
    theta = np.array([0.3, 1.0, 1.5])
    phi = np.array([0.0, 2.0, 4.0])
    from skytool.geometry.frames import direction_from_angles

    got = sky.radiance_directions(direction_from_angles(theta, phi), sun.direction)
    np.testing.assert_allclose(got, model_radiance(fit, sun, theta, phi), rtol=1e-5)
    ref = FittedSky(ClearSkyFit(4.0, 1.0, 0.0, 1000, False, 25.0), sun).sun_irradiance()
    np.testing.assert_allclose(sky.sun_irradiance(), ref * 2.5 * np.array([0.5, 1.0, 2.0]), rtol=1e-9)
    assert FittedSky(fit, sun_from_angles(-2.0, 90.0)).sun_irradiance() is None


# -- reconstruction and its hard cases ---------------------------------------------------------------


def test_reconstruction_matches_the_image_better_than_its_start(cumulus_scene):
    image, labels, _ = cumulus_scene
    quality = Quality("q", work_width=64, columns=64, layers=12, iterations=2, spp=8, final_spp=16)
    result = reconstruct(image, labels, quality)
    s = result.summary
    assert s["sun"]["source"] == "options" and not s["sky_fit"]["fallback"]
    assert s["sky_fit"]["turbidity"] == pytest.approx(3.0, abs=0.6)
    assert s["sky_fit"]["scale"] == pytest.approx(1.0, rel=0.1)
    assert s["cloud_pixels_by_type"]["cumulus"] > 50
    # The scene's sky is the model's: the colour of the sky behind its clouds stays the fit's.
    assert max(abs(v) for v in s["sky_fit"]["colour_behind_clouds"]["ln_blue_red_shift_behind_clouds"]) < 0.1
    start = result.history[list(quality.levels).index(0.0)]["error"]  # the typical density everywhere
    assert s["error"]["rel_rmse_cloud_one_render"] < start
    assert abs(s["error"]["irradiance_rel"]) < 0.1
    assert not all(v.is_empty() for v in result.volumes)
    assert all(np.all(np.isfinite(v.extinction)) for v in result.volumes)
    # The sunlight's colour from the clouds is recorded, within its bounds, and lights the final renders.
    colour = np.array(s["sky_fit"]["sun_colour"])
    assert np.all(colour >= 1 / SUN_COLOUR_RANGE) and np.all(colour <= SUN_COLOUR_RANGE)
    assert tuple(colour) == result.sun_colour == result.sky.sun_colour
    # The preview's re-rendering is denoised: nearer an independent 8x-spp render than the unbiased one,
    # with its light, and the pixels no ray of which is traced untouched.
    from skytool.metrics import relative_rmse
    from skytool.reconstruct.preview import denoised_render
    from skytool.reconstruct.solve import Renderer, traced_pixels

    clean = denoised_render(result)
    assert clean is not None and result.render is not None
    ref = Renderer(result.work, result.sky, result.sun).render(result.volumes, 8 * quality.final_spp, seed=4242)
    cloud, proj = result.work.cloud, result.work.projection
    assert relative_rmse(clean, ref, proj, mask=cloud) < 0.8 * relative_rmse(result.render, ref, proj, mask=cloud)
    assert clean[cloud].mean() == pytest.approx(result.render[cloud].mean(), rel=0.03)
    outside = ~traced_pixels(result.work)
    np.testing.assert_array_equal(clean[outside], result.render[outside].astype(np.float32))


def test_no_cloud_pixels_give_an_empty_volume_and_a_message(tmp_path, runner):
    from skytool.io.exr import write_exr

    sun = sun_from_angles(40.0, 180.0)
    rgb = np.ascontiguousarray(hosek_image(128, sun), dtype=np.float32)
    write_exr(tmp_path / "clear.exr", rgb, {"sun_elevation_deg": 40.0, "sun_azimuth_deg": 180.0})
    labels = np.zeros(rgb.shape[:2], dtype=np.uint8)
    np.savez(tmp_path / "labels.npz", label=labels)
    result = reconstruct_cli(runner, tmp_path / "clear.exr", tmp_path / "labels.npz", tmp_path / "c.npz")
    assert result.exit_code == 0, result.output
    assert "no cloud pixels" in result.output
    (volume,) = load_volumes(tmp_path / "c.npz")
    assert volume.is_empty()
    assert volume.header["reconstruction"]["sun"]["source"] == "metadata"


def test_overcast_falls_back_clearly():
    sun = sun_from_angles(30.0, 200.0)
    grey = np.full((64, 128, 3), 4.0, dtype=np.float32)
    image = sky_image(grey, sun)
    labels = np.where(image.theta < np.pi / 2, STRATUS, MASKED).astype(np.uint8)
    result = reconstruct(image, labels, TINY)
    fit = result.summary["sky_fit"]
    assert fit["fallback"] and "fallback" in fit["note"] and "clear pixels" in fit["note"]
    assert result.summary["cloud_pixels_by_type"] == {"overcast": int(result.work.cloud.sum())}
    assert np.isfinite(result.summary["error"]["rel_rmse_cloud"])
    assert not all(v.is_empty() for v in result.volumes)


def test_sun_hidden_behind_cloud_keeps_the_sun_and_hides_it():
    """A cloud over the sun: the sun comes from the options, and the volume blocks it as the image does."""
    from skytool.render.volume.render import CloudSettings, render_clouds

    sun = sun_from_angles(60.0, 180.0)
    rgb = hosek_image(128, sun)
    image = sky_image(rgb, sun)
    gamma = np.degrees(
        np.arccos(
            np.clip(
                np.sin(image.theta) * np.cos(image.phi - np.pi) * math.cos(math.radians(60))
                + np.cos(image.theta) * math.sin(math.radians(60)),
                -1,
                1,
            )
        )
    )
    cloud = gamma < 12.0
    image.pixels[cloud] = 3.0  # a grey cloud over the sun, darker than the sky beside it
    labels = np.where(cloud, CUMULUS, CLEAR).astype(np.uint8)
    labels[image.theta >= np.pi / 2] = MASKED
    result = reconstruct(image, labels, TINY)
    assert result.summary["sun"]["sun_elevation_deg"] == 60.0
    sky = result.sky
    renderer = Renderer(result.work, sky, sun)
    # The transmittance towards the sun, from the camera.
    proj = LatLong(64)
    out = render_clouds(
        renderer.clear,
        result.work.projection,
        result.volumes,
        renderer.table,
        sun,
        renderer.dni,
        3.0,
        0.0,
        CloudSettings(spp=4),
    )
    x, y, _ = proj.pixel_of(np.array(sun.zenith_rad), np.radians(sun.azimuth_deg))
    assert out.transmittance[int(y), int(x)] < 0.05


def test_a_visible_disc_is_clear_among_water_clouds_and_dimmed_among_cirrus():
    from skytool.photo.image import GLARE_CORE_DEG, angle_to_sun

    sun = sun_from_angles(35.0, 90.0)
    work = to_work_grid(sky_image(hosek_image(128, sun), sun), np.zeros((64, 128), np.uint8), 64)
    gamma = np.degrees(angle_to_sun(work.theta, work.phi, sun))
    core = gamma < GLARE_CORE_DEG
    for around, expect in ((CIRRUS, CIRRUS), (CUMULUS, CLEAR), (STRATOCUMULUS, CLEAR), (CLEAR, CLEAR)):
        work.labels = np.where(gamma < 10.0, around, CLEAR).astype(np.uint8)
        work.valid = (work.theta < np.pi / 2) & ~core  # the glare core is masked
        filled = fill_masked(work, sun)
        assert np.all(filled[core] == expect), (around, np.unique(filled[core]))
    # The majority of the ring decides: a few misclassified water pixels in cirrus do not clear it.
    assert disc_label(np.array([CIRRUS] * 6 + [CUMULUS] * 3 + [CLEAR])) == CIRRUS
    assert disc_label(np.array([CIRRUS] * 4 + [CLEAR] * 6)) == CLEAR
    assert disc_label(np.zeros(0, np.uint8)) == CLEAR


def test_interrupt_keeps_the_best_volume(cumulus_scene):
    image, labels, _ = cumulus_scene
    calls = []

    def stop_after_two(i: int, n: int, status: str) -> None:
        calls.append(status)
        if len(calls) == 2:
            raise KeyboardInterrupt

    result = reconstruct(image, labels, TINY, progress=stop_after_two)
    assert result.interrupted and len(result.history) == 2
    assert not all(v.is_empty() for v in result.volumes)
    assert result.summary["interrupted"] is True


def test_progress_counts_every_render_and_ends_on_the_summarys_error(cumulus_scene):
    """The bar's total is every render (the solve's, the sunlight colour's and the final two), it is not
    full before the final renders are done, and its last words are the error the summary reports."""
    from skytool.reconstruct.pipeline import total_renders

    image, labels, _ = cumulus_scene
    calls = []
    result = reconstruct(image, labels, TINY, progress=lambda i, n, status: calls.append((i, n, status)))
    total = total_renders(TINY)
    assert all(n == total for _, n, _ in calls) and calls[-1][0] == total
    assert [i for i, _, _ in calls] == sorted(i for i, _, _ in calls)
    before_final = [i for i, _, status in calls if status == "final renders"]
    assert before_final and before_final[0] < total
    err = result.summary["error"]
    assert calls[-1][2].startswith("final") and f"{err['rel_rmse_cloud']:.3f}" in calls[-1][2]
    assert f"{err['rel_rmse_cloud_coarse']:.3f}" in calls[-1][2]
    # what the volume implies for the direct sunlight, beside what the image showed of it
    assert 0.0 <= result.summary["sun"]["volume_transmittance"] <= 1.0


def test_labels_of_another_size_or_projection_are_refused(tmp_path, runner, cumulus_scene):
    from skytool.io.exr import write_exr

    image, labels, _ = cumulus_scene
    write_exr(
        tmp_path / "sky.exr", np.ascontiguousarray(image.pixels), {"sun_elevation_deg": 45.0, "sun_azimuth_deg": 150.0}
    )
    np.savez(tmp_path / "small.npz", label=labels[::2, ::2])
    args = ["reconstruct-clouds", str(tmp_path / "sky.exr"), "-o", str(tmp_path / "c.npz"), "--no-progress"]
    result = invoke(runner, [*args, "--labels", str(tmp_path / "small.npz")])
    assert result.exit_code == 1
    assert "small.npz" in result.output and "64x32" in result.output
    from skytool.io.artefacts import write_npz

    write_npz(tmp_path / "fish.npz", "labels", {"label": labels}, projection="fisheye")
    result = invoke(runner, [*args, "--labels", str(tmp_path / "fish.npz")])
    assert result.exit_code == 1
    assert "fisheye" in result.output and "latlong" in result.output
    assert not (tmp_path / "c.npz").exists()


def test_corrupted_clouds_npz_is_refused(tmp_path, runner, cumulus_scene):
    image, labels, _ = cumulus_scene
    result = reconstruct(image, labels, TINY, final_renders=False)
    save_volumes(tmp_path / "c.npz", result.volumes, reconstruction=result.summary)
    raw = (tmp_path / "c.npz").read_bytes()
    (tmp_path / "bad.npz").write_bytes(raw[: len(raw) // 2])
    out = invoke(
        runner,
        [
            "render-envmap",
            "--clouds",
            str(tmp_path / "bad.npz"),
            "--sun-elevation",
            "20",
            "--width",
            "64",
            "-o",
            str(tmp_path / "x.exr"),
        ],
    )
    assert out.exit_code == 1
    assert "bad.npz" in out.output and "Traceback" not in out.output
    assert not (tmp_path / "x.exr").exists()


def test_cli_reconstructs_and_relights(tmp_path, runner, cumulus_scene):
    from skytool.io.exr import read_image, write_exr

    image, labels, _ = cumulus_scene
    write_exr(tmp_path / "sky.exr", np.ascontiguousarray(image.pixels), {})
    np.savez(tmp_path / "labels.npz", label=labels)
    extra = ["--sun-elevation", "45", "--sun-azimuth", "150", "--preview", str(tmp_path / "p.png")]
    extra += ["--json", str(tmp_path / "s.json")]
    result = reconstruct_cli(runner, tmp_path / "sky.exr", tmp_path / "labels.npz", tmp_path / "c.npz", *extra)
    assert result.exit_code == 0, result.output
    volumes = load_volumes(tmp_path / "c.npz")
    volume = volumes[0]
    rec = volume.header["reconstruction"]
    assert len(volumes) == len(rec["parts"]) >= 1
    assert rec["image"].endswith("sky.exr") and rec["sun"]["source"] == "options"
    assert {"rel_rmse_cloud", "irradiance_rel"} <= set(rec["error"]) and rec["quality"] == "tiny"
    assert volume.header["kind"] == "clouds" and "reconstruct-clouds" in volume.header["command"]
    assert (tmp_path / "p.png").is_file() and (tmp_path / "s.json").is_file()
    # The shape prior is recorded; the solve before it stays selectable, and its volume is a superset.
    assert rec["shape_prior"] == "heaps"
    # An EXR without skytool's metadata is a photograph: the air in front of its clouds is rendered.
    assert rec["aerial_perspective"] == {"on": True, "source": "image"}
    hull = reconstruct_cli(runner, tmp_path / "sky.exr", tmp_path / "labels.npz", tmp_path / "h.npz", *extra[:4],
                           "--shape", "hull", "--no-aerial")  # fmt: skip
    assert hull.exit_code == 0, hull.output
    assert load_volumes(tmp_path / "h.npz")[0].header["reconstruction"]["aerial_perspective"] == {
        "on": False, "source": "option"}  # fmt: skip
    rec_hull = load_volumes(tmp_path / "h.npz")[0].header["reconstruction"]
    assert rec_hull["shape_prior"] == "hull" and rec_hull["occupied_voxels"] > rec["occupied_voxels"]
    bad = reconstruct_cli(runner, tmp_path / "sky.exr", tmp_path / "labels.npz", tmp_path / "x.npz", "--shape", "blob")
    assert bad.exit_code == 2 and "--shape" in bad.output
    relit = invoke(
        runner,
        [
            "render-envmap",
            "--clouds",
            str(tmp_path / "c.npz"),
            "--sun-elevation",
            "15",
            "--sun-azimuth",
            "250",
            "--width",
            "64",
            "--spp",
            "2",
            "-o",
            str(tmp_path / "r.exr"),
        ],
    )
    assert relit.exit_code == 0, relit.output
    px = read_image(tmp_path / "r.exr").pixels
    assert np.all(np.isfinite(px)) and px.min() >= 0


def test_sun_visibility_is_read_from_the_image():
    from skytool.reconstruct.sun import sun_visible

    sun = sun_from_angles(50.0, 120.0)
    image = sky_image(hosek_image(256, sun), sun)
    x, y, _ = image.projection.pixel_of(np.array(sun.zenith_rad), np.radians(sun.azimuth_deg))
    image.pixels[int(y), int(x)] = 5.0e4  # the solar disc
    assert sun_visible(image)
    image.pixels[int(y) - 3 : int(y) + 4, int(x) - 3 : int(x) + 4] = 8.0  # a bright cloud edge over it
    assert not sun_visible(image)
    image.masks["saturated"] = np.zeros(image.shape, dtype=bool)
    image.masks["saturated"][int(y), int(x)] = True  # a clipped sun counts as seen
    assert sun_visible(image)
    assert not sun_visible(sky_image(image.pixels, sun_from_angles(-5.0, 120.0)))


def _disc_image(width: int, sun, transmittance: float):
    """A Hosek sky with its solar disc dimmed to ``transmittance``; and the disc's luminance DNI."""
    from skytool.render.envmap import disc_for, disc_pixels
    from skytool.sky.sun_disc import DiscSamples

    sky = make_sky("hosek", turbidity=3.0, albedo=0.2, sun_elevation_deg=sun.elevation_deg)
    proj = LatLong(width)
    pixels = render_sky(sky, proj, sun, sun_disk=False).pixels.astype(np.float64)
    disc = disc_for(proj, sun, 3.0, sky.solar_scale)
    rows, cols, radiance = disc_pixels(
        proj, DiscSamples(disc.directions, disc.solid_angles, disc.radiance * transmittance)
    )
    pixels[rows, cols] += radiance
    return sky_image(pixels, sun), float(disc.irradiance @ LUMA)


@pytest.mark.parametrize("transmittance", [1.0, 0.45, 0.05])
def test_the_disc_measures_the_transmittance_towards_the_sun(transmittance):
    from skytool.reconstruct.sun import disc_transmittance

    sun = sun_from_angles(35.0, 90.0)
    image, dni = _disc_image(512, sun, transmittance)
    assert disc_transmittance(image, dni) == pytest.approx(transmittance, rel=0.03, abs=0.003)
    # A clipped disc measures nothing, nor does a sun below the horizon.
    image.masks["saturated"] = np.zeros(image.shape, dtype=bool)
    x, y, _ = image.projection.pixel_of(np.array(sun.zenith_rad), np.radians(sun.azimuth_deg))
    image.masks["saturated"][int(y), int(x)] = True
    assert disc_transmittance(image, dni) is None
    image.masks["saturated"][:] = False
    image.sun = sun_from_angles(-2.0, 90.0)
    assert disc_transmittance(image, dni) is None


def test_a_disc_seen_through_cirrus_keeps_its_measured_transmittance():
    """Cirrus all around a visible, dimmed disc: the masked core takes the density that the disc's
    brightness measures, and the reconstruction passes that share of the sun."""
    from skytool.photo.image import GLARE_CORE_DEG, angle_to_sun
    from skytool.render.cloudy import render_cloudy
    from skytool.render.volume.render import CloudSettings

    sun = sun_from_angles(35.0, 90.0)
    image, _ = _disc_image(256, sun, 0.45)
    gamma = np.degrees(angle_to_sun(image.theta, image.phi, sun))
    veil = gamma < 15.0
    haze = veil & (gamma > 2.0)  # whiter, the disc left as it is
    image.pixels[haze] = 0.6 * image.pixels[haze] + 0.4 * np.median(image.pixels[haze], axis=0)
    image.masks["glare"] = gamma < GLARE_CORE_DEG
    labels = np.where(veil, CIRRUS, CLEAR).astype(np.uint8)
    labels[image.theta >= np.pi / 2] = MASKED
    result = reconstruct(image, labels, TINY, final_renders=False)
    measured = result.summary["sun"]["disc_transmittance"]
    assert measured == pytest.approx(0.45, rel=0.05)
    assert result.summary["sun"]["disc_core"] is not None
    sky = result.sky
    out = render_cloudy(sky, LatLong(64), sun, result.volumes, CloudSettings(spp=16, seed=4))
    assert out.metadata["sun_disk_transmittance"] == pytest.approx(measured, abs=0.05)


def test_a_disc_seen_through_a_gap_narrower_than_a_pixel_stays_in_view():
    """A visible disc in a small gap among cumulus: at 64 px across, the pixel that holds the sun is
    cloud, yet the reconstruction passes the whole disc, as the image shows it."""
    from skytool.photo.image import GLARE_CORE_DEG, angle_to_sun
    from skytool.render.cloudy import render_cloudy
    from skytool.render.volume.render import CloudSettings

    sun = sun_from_angles(35.0, 90.0)
    image, _ = _disc_image(256, sun, 1.0)
    gamma = np.degrees(angle_to_sun(image.theta, image.phi, sun))
    cloud = (gamma > 1.5) & (gamma < 12.0)
    image.pixels[cloud] = 3.0 * np.median(image.pixels[cloud], axis=0)  # bright cloud around the gap
    image.masks["glare"] = gamma < GLARE_CORE_DEG
    labels = np.where(cloud, CUMULUS, CLEAR).astype(np.uint8)
    labels[image.theta >= np.pi / 2] = MASKED
    result = reconstruct(image, labels, TINY, final_renders=False)
    assert result.summary["sun"]["visible"] and result.layout.occupied_voxels > 0
    proj = LatLong(64)
    settings = CloudSettings(spp=16, seed=4)
    out = render_cloudy(result.sky, proj, sun, result.volumes, settings, channels=("transmittance",))
    assert out.metadata["sun_disk_transmittance"] > 0.97
    # The clouds beside the sun are still there.
    theta, phi, _ = proj.angles()
    around = np.degrees(angle_to_sun(*np.broadcast_arrays(theta, phi), sun)) < 12.0
    assert np.min(out.extra["transmittance"][around]) < 0.5


@pytest.mark.parametrize("fill", ["black", "nan"])
def test_an_all_black_or_all_nan_image_is_a_one_line_error(tmp_path, runner, fill):
    from skytool.io.exr import write_exr

    pix = np.zeros((32, 64, 3), np.float32) if fill == "black" else np.full((32, 64, 3), np.nan, np.float32)
    write_exr(tmp_path / "x.exr", pix, {"projection": "latlong"})
    np.savez(tmp_path / "labels.npz", label=np.zeros((32, 64), np.uint8))
    result = reconstruct_cli(runner, tmp_path / "x.exr", tmp_path / "labels.npz", tmp_path / "c.npz",
                             "--sun-elevation", "30")  # fmt: skip
    assert result.exit_code == 1, result.output
    line = result.output.strip()
    assert "x.exr" in line and ("black" in line if fill == "black" else "NaN" in line) and "\n" not in line
    assert not (tmp_path / "c.npz").exists()


@pytest.mark.parametrize(("width", "elevation"), [(8, 30.0), (128, 3.0)])
def test_a_tiny_image_and_a_sun_at_3_deg_reconstruct(tmp_path, runner, width, elevation):
    """An 8x4 capture, and cumulus under a sun 3 deg up: a volume, finite errors, and the sun's
    transmittance through it."""
    from skytool.io.exr import write_exr
    from skytool.render.cloudy import render_cloudy
    from skytool.render.volume.render import CloudSettings

    volume = make_clouds("cumulus", coverage=0.4, extent=6000.0, seed=2)
    sun = sun_from_angles(elevation, 150.0)
    sky = make_sky("hosek", turbidity=3.0, albedo=0.2, sun_elevation_deg=elevation)
    result = render_cloudy(sky, LatLong(width), sun, [volume], CloudSettings(spp=8, seed=1), channels=("label",))
    write_exr(tmp_path / "sky.exr", np.ascontiguousarray(result.pixels), {"projection": "latlong"})
    np.savez(tmp_path / "labels.npz", label=result.extra["label"].astype(np.uint8))
    extra = ["--sun-elevation", str(elevation), "--sun-azimuth", "150", "--json", str(tmp_path / "s.json")]
    out = reconstruct_cli(runner, tmp_path / "sky.exr", tmp_path / "labels.npz", tmp_path / "c.npz", *extra)
    assert out.exit_code == 0, out.output
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["sun"]["sun_elevation_deg"] == elevation
    assert 0.0 <= summary["sun"]["volume_transmittance"] <= 1.0
    assert all(np.isfinite(v) for v in summary["error"].values() if isinstance(v, float))
    assert load_volumes(tmp_path / "c.npz")


# -- dense stratocumulus is cumulus ------------------------------------------------------------------


def test_only_a_large_stratocumulus_region_denser_than_its_layer_allows_is_retyped():
    from skytool.reconstruct.target import WorkTarget
    from skytool.reconstruct.thicken import MIN_REGION_PIXELS, THICK_LOG_DENSITY, relabel_thick, thick_regions

    proj = LatLong(64)
    theta, phi, _ = proj.angles()
    theta, phi = np.broadcast_to(theta, (32, 64)), np.broadcast_to(phi, (32, 64))
    labels = np.where(theta < np.pi / 2, CLEAR, MASKED).astype(np.uint8)
    dense, thin, speck, cu = (
        (slice(4, 10), slice(2, 14)),
        (slice(4, 10), slice(30, 42)),
        (20, 50),
        (slice(20, 26), slice(2, 8)),
    )
    for region in (dense, thin, speck):
        labels[region] = STRATOCUMULUS
    labels[cu] = CUMULUS
    work = WorkTarget(proj, np.ones((32, 64, 3)), labels, theta < np.pi / 2, theta, phi)
    u_map = np.zeros((32, 64))
    u_map[dense] = THICK_LOG_DENSITY + 0.4
    u_map[thin] = THICK_LOG_DENSITY - 0.4
    u_map[speck] = 2.0  # dense, but one pixel: a dark cell edge
    u_map[cu] = 2.0  # already cumulus
    thick = thick_regions(work, u_map[work.cloud])
    assert MIN_REGION_PIXELS <= 72
    expected = np.zeros((32, 64), dtype=bool)
    expected[dense] = True
    np.testing.assert_array_equal(thick, expected)
    # On an image of another projection and size, the pixels that fall in the thick region change.
    big = LatLong(256)
    bt, bp, _ = big.angles()
    bt, bp = np.broadcast_to(bt, (128, 256)), np.broadcast_to(bp, (128, 256))
    image = sky_image(np.ones((128, 256, 3), np.float32), sun_from_angles(40.0, 100.0))
    x, y, _ = proj.pixel_of(bt, bp)
    big_labels = labels[y.astype(int).clip(0, 31), x.astype(int).clip(0, 63)]
    out = relabel_thick(image, big_labels, work, thick)
    changed = out != big_labels
    assert changed.any() and np.all(out[changed] == CUMULUS) and np.all(big_labels[changed] == STRATOCUMULUS)
    np.testing.assert_array_equal(changed, thick[y.astype(int).clip(0, 31), x.astype(int).clip(0, 63)])


def test_a_cumulus_field_read_as_stratocumulus_is_solved_again_as_deep_cumulus(cumulus_scene):
    """The classifier reads a covered cumulus sky as stratocumulus: its heaps then stand in a 400-m
    layer, and the solve needs them several times the type's density to be as dark. Those regions are
    retyped cumulus and solved again, reaching above the stratocumulus layer; ``retype=False`` keeps
    the first solve."""
    from skytool.reconstruct.pipeline import total_renders

    image, labels, _ = cumulus_scene
    as_sc = np.where((labels != CLEAR) & (labels != MASKED), STRATOCUMULUS, labels).astype(np.uint8)
    first = reconstruct(image, as_sc, TINY, seed=0, final_renders=False, retype=False)
    assert first.summary["retyped_as_cumulus"] == "off (--no-retype)"
    top = max(v.height_range[1] for v in first.volumes if not v.is_empty())
    assert top <= 1500.0 + 400.0 + 1.0
    calls = []
    again = reconstruct(image, as_sc, TINY, seed=0, progress=lambda i, n, status: calls.append((i, n, status)))
    info = again.summary["retyped_as_cumulus"]
    # The bar's total grows by the second solve, and it ends full on the final error.
    solve = len(TINY.levels) + TINY.iterations
    assert calls[-1][0] == calls[-1][1] == total_renders(TINY) + solve
    assert [i for i, _, _ in calls] == sorted(i for i, _, _ in calls) and calls[-1][2].startswith("final")
    assert info is not None and info["kept"] and info["image_pixels"] > 0.5 * np.count_nonzero(as_sc == STRATOCUMULUS)
    assert max(v.height_range[1] for v in again.volumes if not v.is_empty()) > 2000.0
    assert len(again.history) == 2 * len(first.history)
    assert any(h.get("solve") == "retyped" for h in again.history)
