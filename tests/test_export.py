"""Cloud volumes for other renderers: Mitsuba 3's .vol grid and scene file."""

from __future__ import annotations

import json
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import invoke

from skytool.clouds.export import export_mitsuba, mitsuba_scene_xml, read_mitsuba_vol, write_mitsuba_vol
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
    export_mitsuba(volume, vol, str(xml))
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
    assert [p["resolution_xyz"] for p in report["parts"]] == [list(v.shape[::-1]) for v in parts]
    for k, v in enumerate(parts):
        values, _ = read_mitsuba_vol(tmp_path / f"c_{k}.vol")
        np.testing.assert_array_equal(values[..., 0], v.extinction)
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
    expected = sorted((v.bounds()[0][2], v.bounds()[1][2]) for v in parts)
    np.testing.assert_allclose(boxes, expected, rtol=1e-5)
