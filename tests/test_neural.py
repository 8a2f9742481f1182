"""The neural sky model: encoding, fitting, export to ONNX, rendering with it, and its hard cases."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import invoke

from skytool.errors import ArtefactError, ParameterError, SkytoolError
from skytool.geometry import LatLong
from skytool.geometry.frames import direction_from_angles, sun_direction
from skytool.io.exr import read_image, write_exr
from skytool.io.metadata import provenance
from skytool.neural.data import analytic_samples, capture_samples, parse_range
from skytool.neural.encoding import encode_numpy, encode_torch, sky_row
from skytool.neural.fit import FitConfig, fit_model, output_transform
from skytool.neural.model import load_model

TINY = FitConfig(hidden=(16, 16), epochs=8, batch=1024, progress=False, seed=3)


@pytest.fixture(scope="module")
def tiny_samples():
    return analytic_samples("hosek", (2.0, 6.0), (0.1, 0.5), (5.0, 60.0), 24, 256, seed=1)


@pytest.fixture(scope="module")
def tiny_model(tiny_samples):
    model, _ = fit_model(tiny_samples, "analytic", TINY)
    model.header.update(source=tiny_samples.source, units=tiny_samples.units, input_ranges=tiny_samples.input_ranges)
    return model


@pytest.mark.parametrize("encoding", ["analytic", "capture"])
def test_numpy_and_torch_encodings_agree(encoding):
    rng = np.random.default_rng(0)
    view = direction_from_angles(np.arccos(rng.uniform(-0.1, 1, 500)), rng.uniform(0, 2 * np.pi, 500))
    view = np.concatenate([view, [[0, 0, 1.0], sun_direction(30, 40), -sun_direction(30, 40)]])
    sky = sky_row(sun_direction(30, 40), 3.0, 0.2)
    a = encode_numpy(view, sky, encoding)
    f_view, f_sky = encode_torch(torch.from_numpy(view.astype(np.float32)), torch.from_numpy(sky), encoding)
    b = np.concatenate([f_view.numpy(), np.broadcast_to(f_sky.numpy(), (view.shape[0], f_sky.shape[1]))], axis=1)
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(a, b, atol=2e-6)
    per_row = encode_numpy(view, np.repeat(sky, view.shape[0], axis=0), encoding)
    np.testing.assert_array_equal(per_row, a)


def test_training_is_deterministic_and_finite(tiny_samples, tiny_model):
    again, _ = fit_model(tiny_samples, "analytic", TINY)
    for (w1, b1), (w2, b2) in zip(tiny_model.weights, again.weights, strict=True):
        np.testing.assert_array_equal(w1, w2)
        np.testing.assert_array_equal(b1, b2)
        assert np.all(np.isfinite(w1)) and np.all(np.isfinite(b1))


def test_view_sampling_is_denser_near_the_sun_and_the_horizon(tiny_samples):
    view, sky = tiny_samples.view, tiny_samples.sky
    cos_gamma = np.sum(view * sky[:, :3], axis=1)
    near_sun = np.mean(cos_gamma > np.cos(np.radians(10)))
    near_horizon = np.mean(view[:, 2] < 0.05)
    cap = 1 - np.cos(np.radians(10))  # solid-angle share of a 10 deg cap in the hemisphere
    assert near_sun > 5 * cap and near_horizon > 2 * 0.05
    assert np.all(view[:, 2] >= 0)


def test_constant_targets_do_not_divide_by_zero():
    eps, mean, std = output_transform(np.full((100, 3), 2.5))
    assert np.all(std == 1.0) and np.all(np.isfinite(mean)) and np.all(eps > 0)
    eps, mean, std = output_transform(np.zeros((10, 3)))
    assert np.all(np.isfinite(mean)) and np.all(std == 1.0)


def test_constant_source_fits_without_nan(tiny_samples):
    flat = analytic_samples("hosek", (3.0, 3.0), (0.3, 0.3), (45.0, 45.0), 4, 128, seed=0)
    flat.target[:] = 1.0
    model, _ = fit_model(flat, "analytic", FitConfig(hidden=(4,), epochs=60, batch=64, progress=False))
    out = model.forward(flat.view[:10], flat.sky[:10])
    np.testing.assert_allclose(out, 1.0, rtol=0.05)


def test_sun_at_the_horizon_source(tmp_path):
    samples = analytic_samples("hosek", (3.0, 3.0), (0.3, 0.3), (0.0, 0.0), 6, 256, seed=0)
    assert np.all(np.isfinite(samples.target))
    model, _ = fit_model(samples, "analytic", FitConfig(hidden=(8,), epochs=3, progress=False))
    assert np.all(np.isfinite(model.forward(samples.view, samples.sky)))


def test_divergence_stops_with_a_message(tiny_samples):
    with pytest.raises(SkytoolError, match=r"diverged|no usable model"):
        fit_model(tiny_samples, "analytic", FitConfig(hidden=(16,), epochs=5, lr=1e9, progress=False))


def test_interrupt_keeps_the_best_model(tiny_samples, monkeypatch):
    import skytool.neural.fit as fit

    calls = {"n": 0}
    real = fit._loss

    def flaky(*args):
        calls["n"] += 1
        if calls["n"] > 30:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(fit, "_loss", flaky)
    model, log = fit.fit_model(tiny_samples, "analytic", FitConfig(hidden=(8,), epochs=50, batch=2048, progress=False))
    assert "interrupted" in log["stop_reason"] and log["epochs_run"] >= 1
    assert all(np.all(np.isfinite(w)) for w, _ in model.weights)


@pytest.mark.parametrize("architecture", ["mlp", "hyper"])
@pytest.mark.parametrize("encoding", ["analytic", "capture"])
def test_numpy_torch_and_onnx_give_the_same_function(tiny_samples, architecture, encoding):
    """The numpy forward pass, the plain torch reference, the rearranged (exported) torch module and
    onnxruntime are four implementations of one function; they must agree, per state and per row."""
    from skytool.neural.export import export_bytes, fast_module, torch_module, verify
    from skytool.neural.runtime import OnnxEvaluator

    config = FitConfig(hidden=(8, 8), architecture=architecture, pixel_hidden=6, epochs=2, batch=1024, progress=False)
    model, _ = fit_model(tiny_samples, encoding, config)
    model.header.update(input_ranges=tiny_samples.input_ranges, source=tiny_samples.source)
    assert model.describe() == ("hyper 2x8 -> 6 silu" if architecture == "hyper" else "2x8 silu")
    data = export_bytes(model)
    assert verify(data, model)["max_rel_diff"] <= 1e-5
    rows = np.arange(0, tiny_samples.view.shape[0], 7)
    view, sky = tiny_samples.view[rows], tiny_samples.sky[rows]  # many sky states, one per row
    ref = model.forward(view, sky).astype(np.float64)
    scale = np.maximum(ref, model.eps)
    got = OnnxEvaluator(data)(view, sky)
    assert np.max(np.abs(got - ref) / scale) < 1e-5
    one = sky[:1]
    with torch.no_grad():
        plain = torch_module(model).double()(torch.from_numpy(view).double(), torch.from_numpy(one).double()).numpy()
        fast = fast_module(model)(torch.from_numpy(view), torch.from_numpy(one)).numpy()
    per_state = model.forward(view, one)
    for other in (plain, fast):
        assert np.max(np.abs(other - per_state) / np.maximum(per_state, model.eps)) < 1e-5


def test_hyper_network_costs_the_pixel_net_per_pixel(tiny_samples):
    model, _ = fit_model(
        tiny_samples, "analytic", FitConfig(hidden=(32, 32), pixel_hidden=16, epochs=1, progress=False)
    )
    # 5 view features -> 16 -> 3 per pixel, whatever the width of the state network
    assert model.per_pixel_macs == 16 * 5 + 3 * 16
    assert model.n_parameters > 32 * 32  # the state network's parameters are there, run once per image
    wide, _ = fit_model(
        tiny_samples, "analytic", FitConfig(hidden=(64, 64), architecture="mlp", epochs=1, progress=False)
    )
    assert wide.per_pixel_macs == 8 * 64 + 64 * 64 + 64 * 3
    from skytool.neural.export import export_bytes

    default, _ = fit_model(tiny_samples, "analytic", FitConfig(epochs=1, progress=False))
    assert (default.architecture, default.hidden, default.pixel_hidden) == ("hyper", [64, 64], 16)
    assert len(export_bytes(default)) < 100_000  # the model file goal, against 25 MB for one envmap


def test_hyper_model_round_trip_keeps_its_architecture(tmp_path, tiny_model):
    assert tiny_model.architecture == "hyper"
    tiny_model.save(tmp_path / "m.npz")
    back = load_model(tmp_path / "m.npz")
    assert (back.architecture, back.pixel_hidden) == ("hyper", tiny_model.pixel_hidden)
    arrays = dict(np.load(tmp_path / "m.npz"))
    header = json.loads(str(arrays["__skytool__"]))
    header["pixel_hidden"] = tiny_model.pixel_hidden + 1  # the weights no longer fit the header
    arrays["__skytool__"] = np.array(json.dumps(header))
    np.savez(tmp_path / "wrong.npz", **arrays)
    with pytest.raises(ArtefactError, match=r"wrong\.npz"):
        load_model(tmp_path / "wrong.npz")


def test_model_npz_round_trip_and_refusals(tmp_path, tiny_model):
    path = tmp_path / "m.npz"
    tiny_model.save(path)
    back = load_model(path)
    view = direction_from_angles(np.full(5, 0.5), np.linspace(0, 6, 5))
    sky = sky_row(sun_direction(20, 10), 3.0, 0.2)
    np.testing.assert_array_equal(back.forward(view, sky), tiny_model.forward(view, sky))
    assert back.header["kind"] == "sky-model" and back.header["hidden"] == [16, 16]
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 3])
    np.savez(tmp_path / "foreign.npz", w0=np.zeros(3))
    from skytool.io.artefacts import write_npz

    write_npz(tmp_path / "labels.npz", "labels", {"x": np.zeros(2)})
    for name in ("cut.npz", "foreign.npz", "labels.npz"):
        with pytest.raises(ArtefactError) as err:
            load_model(tmp_path / name)
        assert name in str(err.value)
    arrays = dict(np.load(path))
    arrays["w0"] = np.full_like(arrays["w0"], np.nan)
    np.savez(tmp_path / "nan.npz", **arrays)
    with pytest.raises(ArtefactError, match="NaN"):
        load_model(tmp_path / "nan.npz")


def test_export_onnx_verifies_and_carries_metadata(tmp_path, tiny_model, runner):
    import onnx

    npz = tmp_path / "m.npz"
    tiny_model.save(npz)
    res = invoke(runner, ["export-onnx", str(npz), "-o", str(tmp_path / "m.onnx")])
    assert res.exit_code == 0, res.output
    report = json.loads(res.output)
    assert report["max_rel_diff"] <= 1e-5 and report["bytes"] < 100_000
    proto = onnx.load(str(tmp_path / "m.onnx"))
    assert proto.opset_import[0].version >= 17
    assert not list(tmp_path.glob("*.data"))
    assert [i.name for i in proto.graph.input] == ["view", "sky"]
    dims = proto.graph.input[0].type.tensor_type.shape.dim
    assert dims[0].dim_param and dims[1].dim_value == 3  # dynamic batch axis
    meta = json.loads({p.key: p.value for p in proto.metadata_props}["skytool"])
    assert meta["kind"] == "sky-model" and meta["encoding"] == "analytic"
    info = json.loads(invoke(runner, ["info", str(tmp_path / "m.onnx")]).output)
    assert info["format"] == "onnx" and info["skytool"]["hidden"] == [16, 16]


def test_corrupt_or_foreign_onnx_is_refused(tmp_path, runner):
    (tmp_path / "bad.onnx").write_bytes(b"\x00garbage")
    res = invoke(
        runner,
        [
            "render-envmap",
            "--model",
            str(tmp_path / "bad.onnx"),
            "--sun-elevation",
            "30",
            "-o",
            str(tmp_path / "x.exr"),
        ],
    )
    assert res.exit_code == 1 and "bad.onnx" in res.output and "Traceback" not in res.output


def test_render_with_the_network_matches_numpy_and_refuses_extrapolation(tmp_path, tiny_model, runner):
    npz = tmp_path / "m.npz"
    tiny_model.save(npz)
    invoke(runner, ["export-onnx", str(npz), "-o", str(tmp_path / "m.onnx")])
    for model in ("m.onnx", "m.npz"):
        out = tmp_path / f"{model}.exr"
        res = invoke(
            runner,
            [
                "render-envmap",
                "--model",
                str(tmp_path / model),
                "--width",
                "64",
                "--sun-elevation",
                "30",
                "--sun-azimuth",
                "200",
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
        img = read_image(out)
        ll = LatLong(64)
        theta, phi, _ = ll.angles()
        t, p = np.broadcast_arrays(theta[:16], phi)
        view = direction_from_angles(t, p).reshape(-1, 3)
        want = tiny_model.forward(view, sky_row(sun_direction(30, 200), 4.0, 0.2)).reshape(16, 64, 3)
        sky = img.pixels[:16].copy()
        np.testing.assert_allclose(sky, want, rtol=2e-4, atol=1e-6 * want.max())
        assert img.metadata["model"] == "neural"
    res = invoke(
        runner,
        [
            "render-envmap",
            "--model",
            str(tmp_path / "m.onnx"),
            "--width",
            "32",
            "--sun-elevation",
            "80",
            "-o",
            str(tmp_path / "x.exr"),
        ],
    )
    assert res.exit_code == 2 and "--sun-elevation" in res.output and "trained range" in res.output
    res = invoke(
        runner,
        [
            "render-envmap",
            "--model",
            str(tmp_path / "m.onnx"),
            "--width",
            "32",
            "--sun-elevation",
            "30",
            "--turbidity",
            "9",
            "-o",
            str(tmp_path / "x.exr"),
        ],
    )
    assert res.exit_code == 2 and "--turbidity" in res.output
    args = ["render-envmap", "--model", str(tmp_path / "m.onnx"), "--width", "32", "--sun-elevation", "80"]
    with pytest.warns(UserWarning, match=r"extrapolating: sun_elevation_deg 80 is outside the trained range"):
        res = invoke(runner, [*args, "--allow-extrapolation", "-o", str(tmp_path / "x.exr")])
    assert res.exit_code == 0
    assert read_image(tmp_path / "x.exr").metadata["sun_elevation_deg"] == 80.0


def test_parse_range():
    assert parse_range("1:10", "turbidity", 1, 10) == (1.0, 10.0)
    assert parse_range("3", "turbidity", 1, 10) == (3.0, 3.0)
    for bad in ("0:5", "5:2", "a", "1:2:3"):
        with pytest.raises(ParameterError):
            parse_range(bad, "turbidity", 1, 10)


# -- captures -----------------------------------------------------------------------------------


def _captures(folder, elevations, width=64, extra=None):
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.envmap import render_sky
    from skytool.sky import make_sky

    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for i, e in enumerate(elevations):
        sky = make_sky("hosek", turbidity=3, albedo=0.3, sun_elevation_deg=e)
        result = render_sky(sky, LatLong(width), sun_from_angles(e, 90 + 10 * i), sun_disk=False)
        px = result.pixels
        if extra is not None:
            px = extra(i, px.copy())
        path = folder / f"cap{i}.exr"
        write_exr(path, px, provenance("envmap", **{k: v for k, v in result.metadata.items() if k != "kind"}))
        files.append(str(path))
    return files


def test_single_capture_is_a_clear_error(tmp_path, runner):
    files = _captures(tmp_path, [30])
    res = invoke(runner, ["fit-sky", "--source", "envmaps", *files, "--quick", "-o", str(tmp_path / "m.npz")])
    assert res.exit_code == 2 and "two or more" in res.output


def test_two_captures_with_the_same_sun_are_one_state(tmp_path):
    files = _captures(tmp_path / "a", [30, 30])
    img = read_image(files[0])
    write_exr(files[1], img.pixels, img.metadata)  # same sun position in both
    with pytest.raises(ParameterError, match="same sun position"):
        capture_samples(files, None, None, None, 512, 0)
    samples = capture_samples([*files, *_captures(tmp_path / "b", [55])], None, None, None, 512, 0)
    assert len(samples.states) == 2 and len(samples.states[0]["files"]) == 2


def test_nan_negative_and_inf_pixels_are_masked_and_counted(tmp_path):
    def spoil(i, px):
        px[2, 5] = np.nan
        px[3, 7, 1] = -1.0
        px[4, 9, 2] = np.inf
        return px

    files = _captures(tmp_path / "a", [20, 40], extra=spoil)
    samples = capture_samples(files, None, None, None, 4096, 0)
    assert all(v == 3 for v in samples.masked.values())
    assert np.all(np.isfinite(samples.target)) and np.all(samples.target >= 0)

    def ruin(i, px):
        px[: px.shape[0] // 2] = np.nan
        return px

    with pytest.raises(ArtefactError, match="NaN, Inf or negative"):
        capture_samples(_captures(tmp_path / "b", [20, 40], extra=ruin), None, None, None, 512, 0)


def test_foreign_capture_sun_is_found_or_needs_a_manifest(tmp_path):
    from conftest import REPO

    hdr = str(REPO / "data_samples" / "kloofendal_48d_partly_cloudy_puresky_1k.hdr")
    with pytest.raises(ParameterError, match="same sun position"):
        capture_samples([hdr, hdr], None, None, None, 512, 0)  # the sun is found: one state twice
    manifest = tmp_path / "m.csv"
    manifest.write_text(
        "file,time,lat,lon\nkloofendal_48d_partly_cloudy_puresky_1k.hdr,2024-06-21T12:00+02:00,-26.0,28.0\n"
    )
    with pytest.raises(ParameterError, match="same sun position"):
        capture_samples([hdr, hdr], str(manifest), None, None, 512, 0)
    # An overcast capture with no metadata: nothing stands out, so a manifest row is asked for.
    grey = tmp_path / "grey.hdr"
    px = np.full((32, 64, 3), 0.5, np.float32)
    px[16:] = 0.1
    _write_foreign(grey, px)
    with pytest.raises(ParameterError, match="manifest row"):
        capture_samples([str(grey), hdr], None, None, None, 512, 0)


def _write_foreign(path, px):
    """An image with no skytool metadata (a foreign capture)."""
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(px.shape[1], px.shape[0], 3, "float"))
    assert out.write_image(np.ascontiguousarray(px))
    out.close()


def test_the_sun_found_in_a_real_capture_matches_its_name():
    """Poly Haven's Kloofendal capture is named for its 48 deg sun."""
    from conftest import REPO

    from skytool.io.exr import read_image
    from skytool.neural.capture_sun import find_sun
    from skytool.neural.data import _upper

    img = read_image(REPO / "data_samples" / "kloofendal_48d_partly_cloudy_puresky_1k.hdr", allow_nonfinite=True)
    sun = find_sun(*_upper(img))
    assert sun is not None and abs(sun.elevation_deg - 48.0) < 1.5


def test_the_disc_and_its_glow_are_left_out_of_the_samples(tmp_path):
    """Renders with the disc on: a cone around each sun is left out, holding the disc's pixels, and no
    training sample lies in it; a render without the disc leaves nothing out."""
    from skytool.geometry.sun import sun_from_angles

    files = _captures_with_disc(tmp_path, [10, 35, 60])
    samples = capture_samples(files, None, None, None, 4096, 0)
    for k, st in enumerate(samples.states):
        assert 1.5 <= st["sun_excluded_deg"] < 10.0 and st["sun_excluded_pixels"] >= 1
        assert st["exposures"] == [1.0]  # skytool units: the exposure is known
        sun = sun_from_angles(st["sun_elevation_deg"], st["sun_azimuth_deg"]).direction
        gamma = np.degrees(np.arccos(np.clip(samples.view[samples.state == k] @ sun, -1, 1)))
        assert gamma.min() > st["sun_excluded_deg"] - 1e-6
    clear = capture_samples(_captures(tmp_path / "b", [20, 40]), None, None, None, 512, 0)
    assert all(st["sun_excluded_deg"] == 0.0 for st in clear.states)


def test_unknown_exposures_are_solved(tmp_path):
    """One sky written at two exposures 8x apart, with no units on the files: the solved exposures are
    8x apart too (the clear-sky fit sees the same sky), and the targets agree after dividing."""
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.envmap import render_sky
    from skytool.sky import make_sky

    files = []
    for k, (e, gain) in enumerate([(30.0, 1.0), (30.0, 0.125), (50.0, 0.5)]):
        sky = make_sky("hosek", turbidity=3, albedo=0.3, sun_elevation_deg=e)
        px = render_sky(sky, LatLong(128), sun_from_angles(e, 120.0), sun_disk=False).pixels * gain
        path = tmp_path / f"c{k}.hdr"
        _write_foreign(path, px)
        files.append(str(path))
    manifest = tmp_path / "m.csv"
    manifest.write_text("file,sun_elevation,sun_azimuth\nc0.hdr,30,120\nc1.hdr,30,120\nc2.hdr,50,120\n")
    samples = capture_samples(files, str(manifest), None, None, 512, 0)
    g = samples.states[0]["exposures"]
    assert g[0] / g[1] == pytest.approx(8.0, rel=0.02)
    assert samples.states[1]["exposures"][0] / g[0] == pytest.approx(0.5, rel=0.1)
    assert "relative" in samples.units
    fixed = capture_samples(files, str(manifest), None, None, 512, 0, exposure="fixed")
    assert fixed.states[0]["exposures"] == [1.0, 1.0]


def test_fit_on_renders_with_the_disc_is_accurate_off_the_disc(tmp_path, runner):
    """The must-show: skytool renders with the solar disc on, fitted as captures, score under 5 %
    relative RMSE on the pixels not left out (the same frames failed at 7,083 % with the disc in)."""
    files = _captures_with_disc(tmp_path, [12, 30, 48, 66], width=96)
    out = tmp_path / "m.npz"
    res = invoke(runner, ["fit-sky", "--source", "envmaps", *files, "--epochs", "150", "--patience", "40",
                          "--hidden", "32,32", "--views", "4096", "--no-progress", "-o", str(out), "--json",
                          str(tmp_path / "m.json")])  # fmt: skip
    assert res.exit_code == 0, res.output
    report = json.loads((tmp_path / "m.json").read_text())
    assert report["metrics"]["rel_rmse_max"] < 0.05
    assert all(row["sun_excluded_deg"] > 0 for row in report["metrics"]["left_out"])
    assert "left out" in res.output


def _captures_with_disc(folder, elevations, width=64):
    from skytool.geometry.sun import sun_from_angles
    from skytool.render.envmap import render_sky
    from skytool.sky import make_sky

    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for i, e in enumerate(elevations):
        sky = make_sky("hosek", turbidity=3, albedo=0.3, sun_elevation_deg=e)
        result = render_sky(sky, LatLong(width), sun_from_angles(e, 90 + 40 * i), sun_disk=True)
        path = folder / f"disc{i}.exr"
        write_exr(
            path, result.pixels, provenance("envmap", **{k: v for k, v in result.metadata.items() if k != "kind"})
        )
        files.append(str(path))
    return files


@pytest.mark.slow
def test_captured_day_interpolates_between_captures_better_than_a_time_blend():
    import datetime as dt

    from skytool.neural.experiments import captured_interpolation

    # Nine captures from 06:45 to 17:25 (UTC+2) in Cairo: the sun between about 20 and 83 deg.
    start = dt.datetime(2024, 6, 21, 6, 45, tzinfo=dt.timezone(dt.timedelta(hours=2)))
    config = FitConfig(epochs=40, patience=60, progress=False)  # epochs, not time: the same on a busy machine
    result = captured_interpolation(start, dt.timedelta(minutes=80), 9, 30.0444, 31.2357, config, width=128)
    assert len(result["rows"]) == 8
    assert result["network_rel_rmse_max"] < 0.05
    assert result["network_rel_rmse_mean"] < result["blend_rel_rmse_mean"]


def test_a_fit_cut_short_by_max_time_says_so(tmp_path, runner):
    """--max-time has no default; given, a fit it stops reports stopped_early in its summary, its JSON
    and the model's header, and says so on stderr."""
    out, report = tmp_path / "m.npz", tmp_path / "m.json"
    res = invoke(runner, ["fit-sky", "--source", "hosek", "--states", "8", "--views", "512", "--epochs", "100000",
                          "--patience", "100000", "--hidden", "16", "--max-time", "3", "--no-progress", "-o", str(out),
                          "--json", str(report)])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "stopped early by --max-time" in res.output
    assert json.loads(report.read_text())["training"]["stopped_early"] is True
    assert load_model(str(out)).header["training"]["stop_reason"].startswith("time limit")
    from skytool.cli.fit_sky import fit_sky

    assert next(p for p in fit_sky.params if p.name == "max_time").default is None
