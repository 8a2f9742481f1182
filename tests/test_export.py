"""Cloud volumes for other renderers: Mitsuba 3's .vol grid and scene file."""

from __future__ import annotations

import json
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import invoke

from skytool.clouds.export import (
    Lighting,
    cropped,
    export_mitsuba,
    mitsuba_scene_xml,
    read_mitsuba_vol,
    write_mitsuba_vol,
)
from skytool.clouds.procedural import make_clouds
from skytool.clouds.types import cloud_type, mean_cosine
from skytool.errors import ArtefactError


@pytest.fixture(scope="module")
def volume():
    return make_clouds("cumulus", extent=1500.0, seed=4)


def test_vol_header_and_values_round_trip(tmp_path, volume):
    path = write_mitsuba_vol(volume, tmp_path / "c.vol")
    raw = path.read_bytes()
    nz, ny, nx = volume.extinction.shape
    assert raw[:4] == b"VOL\x03"
    assert struct.unpack("<iiiii", raw[4:24]) == (1, nx, ny, nz, 1)
    assert len(raw) == 48 + 4 * nx * ny * nz
    values, bbox = read_mitsuba_vol(path)
    np.testing.assert_array_equal(values[..., 0], volume.extinction)
    lo, hi = volume.bounds()
    np.testing.assert_allclose(bbox, np.concatenate([lo, hi]), rtol=1e-6)
    path.write_bytes(raw[:-4])
    with pytest.raises(ArtefactError, match="truncated"):
        read_mitsuba_vol(path)


def test_scene_file_places_the_grid_and_keeps_the_optics(volume):
    root = ET.fromstring(mitsuba_scene_xml(volume, "c.vol"))
    medium = root.find("medium")
    assert medium is not None and medium.get("type") == "heterogeneous"
    g = float(medium.find("phase/float").get("value"))
    assert g == pytest.approx(mean_cosine(cloud_type("cumulus").optics()), abs=1e-6)
    assert 0.85 < g < 0.9  # the HG + Draine blend of 20 um droplets
    scale = [float(v) for v in medium.find("volume/transform/scale").get("value").split(",")]
    translate = [float(v) for v in medium.find("volume/transform/translate").get("value").split(",")]
    lo, hi = volume.bounds()
    np.testing.assert_allclose(translate, lo, rtol=1e-5)
    np.testing.assert_allclose(np.array(translate) + scale, hi, rtol=1e-5)


def test_cli_export_clouds(tmp_path, runner, volume):
    volume.save(tmp_path / "c.npz")
    result = invoke(
        runner,
        ["export-clouds", str(tmp_path / "c.npz"), "-o", str(tmp_path / "c.vol"), "--scene", str(tmp_path / "c.xml")],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["resolution_xyz"] == list(volume.extinction.shape[::-1])
    assert (tmp_path / "c.xml").is_file()
    bad = invoke(runner, ["export-clouds", str(tmp_path / "c.npz"), "-o", str(tmp_path / "c.npy")])
    assert bad.exit_code == 2 and "--output" in bad.output
    elsewhere = tmp_path / "sub"
    elsewhere.mkdir()
    bad = invoke(
        runner,
        ["export-clouds", str(tmp_path / "c.npz"), "-o", str(tmp_path / "c.vol"), "--scene", str(elsewhere / "c.xml")],
    )
    assert bad.exit_code == 2 and "--scene" in bad.output


@pytest.mark.peer
def test_mitsuba_loads_the_grid_and_the_scene(tmp_path, volume):
    import mitsuba as mi

    from skytool.bench.mitsuba_volume import set_variant

    set_variant()
    vol, xml = tmp_path / "c.vol", tmp_path / "c.xml"
    export_mitsuba(volume, vol, str(xml), crop=False)
    grid = mi.VolumeGrid(str(vol))
    nz, ny, nx = volume.extinction.shape
    assert list(grid.size()) == [nx, ny, nz] and grid.channel_count() == 1
    np.testing.assert_array_equal(np.array(grid).reshape(nz, ny, nx), volume.extinction)
    scene = mi.load_file(str(xml))
    medium = scene.shapes()[0].interior_medium()
    params = mi.traverse(medium)
    loaded = np.array(params["sigma_t.data"]).reshape(nz, ny, nx)
    np.testing.assert_array_equal(loaded, volume.extinction)
    g = np.ravel(np.array(params["phase_function.g"]))[0]  # an array in the llvm variants, a float in scalar
    assert float(g) == pytest.approx(mean_cosine(volume.types[0]), abs=1e-6)
    bbox = scene.shapes()[0].bbox()
    lo, hi = volume.bounds()
    np.testing.assert_allclose(np.array(bbox.min).ravel(), lo, rtol=1e-5)
    np.testing.assert_allclose(np.array(bbox.max).ravel(), hi, rtol=1e-5)


def _two_layers():
    low = make_clouds("cumulus", extent=1500.0, seed=4)
    high = make_clouds("cirrus", extent=3000.0, seed=5)
    assert low.height_range[1] < high.height_range[0]
    return [low, high]


def test_cli_exports_every_part_of_a_clouds_npz(tmp_path, runner):
    from skytool.clouds.volume import save_volumes

    parts = _two_layers()
    save_volumes(tmp_path / "c.npz", parts)
    result = invoke(
        runner,
        ["export-clouds", str(tmp_path / "c.npz"), "-o", str(tmp_path / "c.vol"), "--scene", str(tmp_path / "c.xml")],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["written"] == [str(tmp_path / f) for f in ("c_0.vol", "c_1.vol", "c.xml")]
    assert [p["resolution_xyz"] for p in report["parts"]] == [list(cropped(v).shape[::-1]) for v in parts]
    for k, v in enumerate(parts):
        values, _ = read_mitsuba_vol(tmp_path / f"c_{k}.vol")
        np.testing.assert_array_equal(values[..., 0], cropped(v).extinction)
    root = ET.fromstring((tmp_path / "c.xml").read_text())
    files = [e.get("value") for e in root.findall("medium/volume/string[@name='filename']")]
    assert files == ["c_0.vol", "c_1.vol"]
    assert [r.get("id") for r in root.findall("shape/ref")] == ["clouds_0", "clouds_1"]


@pytest.mark.peer
def test_mitsuba_loads_a_scene_of_several_parts(tmp_path):
    import mitsuba as mi

    from skytool.bench.mitsuba_volume import set_variant

    set_variant()
    parts = _two_layers()
    written = export_mitsuba(parts, tmp_path / "c.vol", str(tmp_path / "c.xml"))
    scene = mi.load_file(str(written[-1]))
    boxes = sorted((np.array(s.bbox().min).ravel()[2], np.array(s.bbox().max).ravel()[2]) for s in scene.shapes())
    expected = sorted((c.bounds()[0][2], c.bounds()[1][2]) for c in map(cropped, parts))
    np.testing.assert_allclose(boxes, expected, rtol=1e-5)


def test_the_grid_is_cropped_to_its_cloud_without_changing_the_medium(tmp_path):
    """Cloud in one corner of a large box: the cropped grid holds every non-zero voxel at the same
    place in space (one empty voxel kept all round), and is a fraction of the size."""
    from skytool.clouds.volume import CloudVolume

    ext = np.zeros((10, 40, 50), dtype=np.float32)
    ext[2:5, 30:38, 3:9] = np.random.default_rng(0).uniform(0.001, 0.05, (3, 8, 6))
    whole = CloudVolume(ext, np.zeros(ext.shape, np.uint8), (-2500.0, -2000.0, 800.0), (100.0, 100.0, 50.0),
                        [cloud_type("cumulus").optics()])  # fmt: skip
    part = cropped(whole)
    assert part.shape == (5, 10, 8)  # 3 + 2, 8 + 2, 6 + 2
    np.testing.assert_allclose(part.origin, (-2500.0 + 2 * 100.0, -2000.0 + 29 * 100.0, 800.0 + 1 * 50.0))
    assert float(part.extinction.sum()) == pytest.approx(float(ext.sum()), rel=1e-7)

    def at(v, x, y, h):  # extinction of the voxel holding (x, y, h)
        i = int((x - v.origin[0]) // v.voxel[0])
        j = int((y - v.origin[1]) // v.voxel[1])
        k = int((h - v.origin[2]) // v.voxel[2])
        return v.extinction[k, j, i]

    rng = np.random.default_rng(1)
    lo, hi = part.bounds()
    for x, y, h in rng.uniform(lo, hi, (200, 3)):
        assert at(part, x, y, h) == at(whole, x, y, h)
    empty = CloudVolume(np.zeros((3, 4, 5), np.float32), np.zeros((3, 4, 5), np.uint8), (0.0, 0.0, 500.0),
                        (10.0, 10.0, 10.0), [cloud_type("cumulus").optics()])  # fmt: skip
    assert cropped(empty).shape == (1, 1, 1)
    written = export_mitsuba(whole, tmp_path / "c.vol")
    assert written[0].stat().st_size == 48 + 4 * 5 * 10 * 8


@pytest.mark.peer
def test_a_scene_with_the_sun_renders_in_mitsuba_with_skytools_sky(tmp_path, volume):
    """With a sun the exported scene holds Mitsuba's sunsky, scaled to skytool's units, a ground and a
    camera: it loads and renders as it is, and its sky matches skytool's Hosek-Wilkie radiance."""
    import drjit as dr
    import mitsuba as mi

    from skytool.bench.mitsuba_volume import set_variant
    from skytool.geometry.sun import sun_from_angles
    from skytool.sky import make_sky

    set_variant()
    sun = sun_from_angles(35.0, 120.0)
    vol, xml = tmp_path / "c.vol", tmp_path / "c.xml"
    export_mitsuba(volume, vol, str(xml), Lighting(sun, turbidity=4.0, albedo=0.2, width=8))
    scene = mi.load_file(str(xml))
    emitter = [e for e in scene.emitters() if "SunSky" in type(e).__name__ or "sunsky" in str(e).lower()]
    assert emitter, [str(e)[:40] for e in scene.emitters()]
    view = np.array([0.3, -0.2, 0.93])
    view /= np.linalg.norm(view)
    if mi.variant().startswith("llvm"):
        si = dr.zeros(mi.SurfaceInteraction3f, 1)
        si.wi = mi.Vector3f(*(-view.astype(np.float32)[:, None]))
    else:
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = mi.Vector3f(*(-view))
    theirs = np.ravel(np.array(emitter[0].eval(si)))[:3]
    sky = make_sky("hosek", turbidity=4.0, albedo=0.2, sun_elevation_deg=35.0)
    ours = sky.radiance(np.array([view[2]]), np.array([view @ sun.direction]))[0]
    np.testing.assert_allclose(theirs, ours, rtol=1e-3)
    image = np.array(mi.render(scene, spp=1))
    assert image.shape[:2] == (8, 8) and np.all(np.isfinite(image)) and image.mean() > 0
    root = ET.fromstring(xml.read_text())
    assert root.find("sensor") is not None and root.find("emitter[@type='sunsky']") is not None


def test_cli_takes_the_reconstructions_sun_and_states_the_export_size(tmp_path, runner, volume):
    from skytool.clouds.volume import save_volumes

    save_volumes(tmp_path / "c.npz", [volume], reconstruction={"sun": {"sun_elevation_deg": 22.0,
                 "sun_azimuth_deg": 250.0}, "sky_fit": {"turbidity": 4.5}})  # fmt: skip
    args = ["export-clouds", str(tmp_path / "c.npz"), "-o", str(tmp_path / "c.vol"), "--scene", str(tmp_path / "c.xml")]
    result = invoke(runner, args)
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    light = report["scene_lighting"]
    assert light["sun_elevation_deg"] == 22.0 and light["source"] == "reconstruction" and light["turbidity"] == 4.5
    assert report["bytes"] == (tmp_path / "c.vol").stat().st_size <= report["bytes_uncropped"]
    root = ET.fromstring((tmp_path / "c.xml").read_text())
    assert root.find("emitter/float[@name='turbidity']").get("value") == "4.5"
    # a sun on the command line wins; a bare grid says how to get the lit scene
    for f in ("c.vol", "c.xml"):
        (tmp_path / f).unlink()
    result = invoke(runner, [*args, "--sun-elevation", "50"])
    assert json.loads(result.output)["scene_lighting"]["source"] == "options"
    save_volumes(tmp_path / "bare.npz", [make_clouds("cumulus", extent=1500.0, seed=4)])
    result = invoke(runner, ["export-clouds", str(tmp_path / "bare.npz"), "-o", str(tmp_path / "b.vol"), "--scene",
                             str(tmp_path / "b.xml")])  # fmt: skip
    assert "--sun-elevation" in json.loads(result.output)["scene_lighting"]
    assert ET.fromstring((tmp_path / "b.xml").read_text()).find("emitter") is None
