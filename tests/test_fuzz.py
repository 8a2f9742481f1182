"""Property-based fuzzing (hypothesis) over the numeric options and the artefacts' fields.

Every case must hold: the command either succeeds with finite, non-negative radiance, or fails with
one line that names what is wrong (exit 2 for usage, 1 for failed work), writes nothing, and shows no
internal exception. The counts of cases tried and held go to ``$SKYTOOL_FUZZ_REPORT`` (JSON) when set.
"""

from __future__ import annotations

import json
import math
import os
import re
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, invoke
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skytool.clouds.procedural import make_clouds
from skytool.clouds.volume import load_volumes
from skytool.errors import ArtefactError
from skytool.io.exr import read_image

pytestmark = pytest.mark.slow  # about two minutes: run by make test and CI, not make test-fast

COUNTS: Counter[str] = Counter()
FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
#: An internal exception that reached the user: "Error: TypeError: ...".
INTERNAL = re.compile(r"Error: [A-Z]\w*(Error|Exception):")

#: Floats as a hostile user types them: ordinary, huge, tiny, negative, NaN and infinities.
WILD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1.0, 90.0000001, -90.0000001, 1e23]),
)


def _held(kind: str, result, outputs: list[Path]) -> None:
    """The property every command case must hold; counted under ``kind``."""
    COUNTS[f"{kind}: tried"] += 1
    text = result.output
    assert result.exit_code in (0, 1, 2), (result.exit_code, text)
    assert "Traceback" not in text and not INTERNAL.search(text), text
    if result.exit_code == 0:
        for out in outputs:
            if out.suffix == ".exr" and out.exists():
                px = read_image(out).pixels[..., :3]
                assert np.all(np.isfinite(px)) and px.min() >= 0.0, text
    else:
        errors = [line for line in text.splitlines() if line.startswith("Error:")]
        assert len(errors) == 1, text
        assert not any(o.exists() for o in outputs), text
    COUNTS[f"{kind}: held"] += 1


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    target = os.environ.get("SKYTOOL_FUZZ_REPORT")
    if target:
        Path(target).write_text(json.dumps(dict(sorted(COUNTS.items())), indent=1))


def _fresh(tmp_path: Path, name: str) -> Path:
    out = tmp_path / name
    for p in tmp_path.glob(name.split(".")[0] + "*"):
        p.unlink()
    return out


# -- numeric options -----------------------------------------------------------------------------------
@FUZZ
@given(
    elevation=WILD,
    azimuth=WILD,
    turbidity=WILD,
    albedo=WILD,
    model=st.sampled_from(["hosek", "preetham"]),
    ground=st.sampled_from(["black", "lambert"]),
)
def test_render_envmap_sky_options(tmp_path, runner, elevation, azimuth, turbidity, albedo, model, ground):
    out = _fresh(tmp_path, "sky.exr")
    args = ["render-envmap", "--model", model, "--sun-elevation", repr(elevation), "--sun-azimuth", repr(azimuth),
            "--turbidity", repr(turbidity), "--albedo", repr(albedo), "--ground", ground, "--width", "16",
            "-o", str(out)]  # fmt: skip
    _held("render-envmap sky options", invoke(runner, args), [out])


@FUZZ
@given(
    width=st.one_of(st.integers(-5, 70), st.sampled_from([0, 1, 2, 10**6, 2**31, -(2**31)])),
    spp=st.one_of(st.integers(-3, 9), st.sampled_from([0, 10**6, 2**40])),
    projection=st.sampled_from(["latlong", "fisheye"]),
    rotation=WILD,
    exposure=st.one_of(WILD.map(repr), st.sampled_from(["auto", "series", "bright", ""])),
)
def test_render_envmap_image_options(tmp_path, runner, width, spp, projection, rotation, exposure):
    out, prev = _fresh(tmp_path, "img.exr"), _fresh(tmp_path, "imgp.png")
    args = ["render-envmap", "--sun-elevation", "30", "--width", str(width), "--spp", str(spp),
            "--projection", projection, "--fisheye-rotation", repr(rotation), "--exposure", exposure,
            "-o", str(out), "--preview", str(prev)]  # fmt: skip
    _held("render-envmap image options", invoke(runner, args), [out, prev])


@FUZZ
@given(
    coverage=WILD,
    base=WILD,
    thickness=WILD,
    extinction=WILD,
    extent=st.one_of(WILD, st.floats(100.0, 3000.0)),
    voxel=st.one_of(WILD, st.floats(60.0, 500.0)),
    seed=st.one_of(st.integers(-10, 10), st.sampled_from([2**62, 2**63, 10**23])),
    kind=st.sampled_from(["cumulus", "stratocumulus", "cirrus", "stratus"]),
)
def test_make_clouds_options(tmp_path, runner, coverage, base, thickness, extinction, extent, voxel, seed, kind):
    out = _fresh(tmp_path, "c.npz")
    args = ["make-clouds", "--type", kind, "--coverage", repr(coverage), "--base", repr(base),
            "--thickness", repr(thickness), "--extinction", repr(extinction), "--extent", repr(extent),
            "--voxel", repr(voxel), "--seed", str(seed), "-o", str(out)]  # fmt: skip
    result = invoke(runner, args)
    _held("make-clouds options", result, [out])
    if result.exit_code == 0:
        (volume,) = load_volumes(out)
        assert np.all(np.isfinite(volume.extinction)) and volume.extinction.min() >= 0.0
        assert all(math.isfinite(v) for v in (*volume.origin, *volume.voxel))


# -- artefact fields -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_clouds(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fuzz") / "c.npz"
    make_clouds("cumulus", coverage=0.5, extent=1500.0, voxel=100.0, seed=2).save(path)
    return path


def _rewrite(src: Path, dst: Path, header_edit=None, array_edit=None) -> None:
    with np.load(src) as d:
        arrays = {k: d[k] for k in d.files}
    header = json.loads(str(arrays.pop("__skytool__")))
    if header_edit:
        header_edit(header)
    if array_edit:
        array_edit(arrays)
    np.savez(dst, __skytool__=np.array(json.dumps(header)), **arrays)


FIELD = st.one_of(WILD, st.integers(-3, 300), st.sampled_from([None, "x", [], {}, True]))


@FUZZ
@given(
    field=st.sampled_from(["g_hg", "g_draine", "alpha", "w_draine", "single_scattering_albedo", "label", "phase"]),
    value=FIELD,
)
def test_clouds_optics_fields(tmp_path, runner, small_clouds, field, value):
    bad, out = _fresh(tmp_path, "b.npz"), _fresh(tmp_path, "r.exr")

    def edit(h):
        h["parts"][0]["types"][0][field] = value

    _rewrite(small_clouds, bad, header_edit=edit)
    args = ["render-envmap", "--clouds", str(bad), "--sun-elevation", "35", "--width", "16", "--spp", "1",
            "-o", str(out)]  # fmt: skip
    _held("clouds.npz optics fields", invoke(runner, args), [out])


@FUZZ
@given(
    field=st.sampled_from(["origin_m", "voxel_m", "shape_zyx", "interpolation", "curved"]),
    value=st.one_of(st.lists(WILD, min_size=0, max_size=4), FIELD),
)
def test_clouds_grid_fields(tmp_path, runner, small_clouds, field, value):
    bad, out = _fresh(tmp_path, "g.npz"), _fresh(tmp_path, "q.exr")

    def edit(h):
        h["parts"][0][field] = value

    _rewrite(small_clouds, bad, header_edit=edit)
    args = ["render-envmap", "--clouds", str(bad), "--sun-elevation", "35", "--width", "16", "--spp", "1",
            "-o", str(out)]  # fmt: skip
    _held("clouds.npz grid fields", invoke(runner, args), [out])


@FUZZ
@given(
    value=st.sampled_from([np.nan, np.inf, -np.inf, -1.0, 1e30, 0.0]),
    where=st.sampled_from(["extinction_0", "type_index_0"]),
    fraction=st.floats(0.0, 1.0),
)
def test_clouds_array_values(tmp_path, runner, small_clouds, value, where, fraction):
    bad, out = _fresh(tmp_path, "v.npz"), _fresh(tmp_path, "w.exr")

    def edit(arrays):
        a = arrays[where].astype(np.float64 if where.startswith("ext") else np.int64)
        flat = a.reshape(-1)
        flat[: int(fraction * flat.size)] = value if where.startswith("ext") else (255 if value != 0 else 0)
        arrays[where] = a.astype(np.float32) if where.startswith("ext") else np.clip(a, 0, 255).astype(np.uint8)

    _rewrite(small_clouds, bad, array_edit=edit)
    args = ["render-envmap", "--clouds", str(bad), "--sun-elevation", "35", "--width", "16", "--spp", "1",
            "-o", str(out)]  # fmt: skip
    _held("clouds.npz array values", invoke(runner, args), [out])


@FUZZ
@given(
    key=st.sampled_from(["mean", "scale", "transform", "offset", "centres", "classes"]),
    value=st.sampled_from([np.nan, np.inf, -1.0, 0.0, 77.0]),
)
def test_classifier_arrays(tmp_path, runner, key, value):
    bad, out = _fresh(tmp_path, "clf.npz"), _fresh(tmp_path, "lab.npz")

    def edit(arrays):
        a = arrays[key].astype(np.float64 if key != "classes" else np.int64)
        a.reshape(-1)[0] = value if key != "classes" else int(value) if np.isfinite(value) else 99
        arrays[key] = a.astype(arrays[key].dtype)

    _rewrite(REPO / "data_samples" / "classifier.npz", bad, array_edit=edit)
    args = ["classify", str(REPO / "data_samples" / "sky_fisheye_cumulus.exr"), "-c", str(bad), "-o", str(out)]
    _held("classifier.npz arrays", invoke(runner, args), [out])


# -- corrupt files -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def valid_files(tmp_path_factory, small_clouds) -> dict[str, bytes]:
    from skytool.geometry import LatLong
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.envmap import render_sky, write_envmap
    from skytool.sky import make_sky

    folder = tmp_path_factory.mktemp("valid")
    sky = make_sky("hosek", turbidity=3.0, albedo=0.3, sun_elevation_deg=30.0)
    write_envmap(render_sky(sky, LatLong(32), sun_from_angles(30.0, 120.0)), str(folder / "s.exr"))
    return {"exr": (folder / "s.exr").read_bytes(), "npz": small_clouds.read_bytes()}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    kind=st.sampled_from(["exr", "npz"]),
    cut=st.floats(0.0, 1.0),
    flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=8),
)
def test_corrupt_files_are_refused_in_one_line(tmp_path, valid_files, kind, cut, flips):
    data = bytearray(
        valid_files[kind][: max(1, int(cut * len(valid_files[kind])))] if cut < 0.999 else valid_files[kind]
    )
    for where, byte in flips:
        data[min(int(where * len(data)), len(data) - 1)] = byte
    path = _fresh(tmp_path, f"x.{kind}")
    path.write_bytes(bytes(data))
    COUNTS[f"corrupt .{kind}: tried"] += 1
    try:
        if kind == "exr":
            px = read_image(path, allow_nonfinite=True).pixels
            assert px.ndim == 3
        else:
            load_volumes(path)
    except ArtefactError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
    except (ValueError, zipfile.BadZipFile) as exc:  # pragma: no cover - a failure, shown with its type
        pytest.fail(f"{type(exc).__name__} escaped for a corrupt .{kind}: {exc}")
    COUNTS[f"corrupt .{kind}: held"] += 1
