"""Archives: one classify command over many images, on a real Dask LocalCluster."""

from __future__ import annotations

import datetime as dt
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pvlib
import pytest
from conftest import REPO, invoke

from skytool.archive.classify import COLUMNS, classify_archive
from skytool.archive.inputs import expand_inputs, image_time, parse_time_from, timezone_of
from skytool.errors import ParameterError

CLASSIFIER = str(REPO / "data_samples" / "classifier.npz")
LAT, LON, ZONE = -26.06, 27.87, "Africa/Johannesburg"
PATTERN = "name:cam_%Y%m%d_%H%M%S"


def _frames(folder: Path, count: int, size: int = 200, corrupt: int | None = None) -> list[Path]:
    """``count`` frames of the Kloofendal capture through random 8-bit cameras, one a minute."""
    import OpenImageIO as oiio

    from skytool.datasets.camera import Camera, shoot
    from skytool.geometry import LatLong
    from skytool.io.exr import read_image

    folder.mkdir(parents=True, exist_ok=True)
    img = read_image(REPO / "data_samples" / "kloofendal_48d_partly_cloudy_puresky_1k.hdr", allow_nonfinite=True)
    px = img.pixels[..., :3]
    rng = np.random.default_rng(1)
    t0 = dt.datetime(2026, 12, 17, 9, 0)
    out = []
    for k in range(count):
        name = folder / f"cam_{t0 + dt.timedelta(minutes=k):%Y%m%d_%H%M%S}.jpg"
        if k == corrupt:
            name.write_bytes(b"not a jpeg")
        else:
            frame, _ = shoot(px, np.zeros(px.shape[:2], np.uint8), LatLong(img.width), None,
                             Camera.draw(rng, size, size), seed=k)  # fmt: skip
            o = oiio.ImageOutput.create(str(name))
            assert o.open(str(name), oiio.ImageSpec(size, size, 3, "uint8"))
            assert o.write_image(np.ascontiguousarray(frame))
            o.close()
        out.append(name)
    return out


def _table(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, index_col="time", parse_dates=True, keep_default_na=False)


def _run(folder: Path, table: Path, **kw):
    return classify_archive([str(folder)], CLASSIFIER, str(table), method="auto", lat=LAT, lon=LON,
                            time_from=PATTERN, timezone=ZONE, progress=False, **kw)  # fmt: skip


def test_inputs_and_times(tmp_path):
    files = _frames(tmp_path / "a", 3)
    (tmp_path / "a" / "notes.txt").write_text("not an image")
    assert expand_inputs([str(tmp_path / "a")]) == [str(f) for f in files]
    assert expand_inputs([str(tmp_path / "a" / "*.jpg"), str(files[0])]) == [str(f) for f in files]
    with pytest.raises(ParameterError, match="no file matches"):
        expand_inputs([str(tmp_path / "*.exr")])
    source, pattern = parse_time_from(PATTERN)
    t = image_time(str(files[1]), {}, source, pattern, timezone_of(ZONE))
    assert t.isoformat() == "2026-12-17T09:01:00+02:00"
    assert image_time(str(files[1]), {"time": "2026-01-01T00:00+01:00"}, "auto", None, timezone_of(None)).hour == 0
    with pytest.raises(ParameterError, match="timezone"):
        timezone_of("Mars/Olympus")


@pytest.mark.slow
def test_a_cluster_survives_a_killed_worker_and_a_corrupt_image(tmp_path):
    """A LocalCluster of 2 workers: one worker is killed (by its pid) mid-run; the table is complete and
    identical to a run without the kill; the corrupt image has its row; a re-run does no work."""
    from dask.distributed import Client, LocalCluster

    _frames(tmp_path / "cam", 24, corrupt=5)
    calm = _run(tmp_path / "cam", tmp_path / "calm.csv", workers=2, chunk=1)
    assert calm["images"] == 24 and calm["failed"] == 1 and calm["classified"] == 24

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    with cluster, Client(cluster) as client:
        pids = client.run(os.getpid)
        labels = tmp_path / "killed_labels"
        result: dict = {}
        run = threading.Thread(
            target=lambda: result.update(
                _run(tmp_path / "cam", tmp_path / "killed.csv", scheduler=cluster.scheduler_address, chunk=1)
            )
        )
        run.start()
        t0 = time.monotonic()
        while len(list(labels.glob("*.npz"))) < 4 and time.monotonic() - t0 < 120:
            time.sleep(0.05)
        os.kill(next(iter(pids.values())), signal.SIGKILL)
        killed_at = len(list(labels.glob("*.npz")))
        run.join(300)
        assert not run.is_alive()
        assert killed_at < 24  # mid-run
        t1 = time.monotonic()
        while len(client.scheduler_info()["workers"]) < 2 and time.monotonic() - t1 < 60:
            time.sleep(0.1)
        assert set(client.run(os.getpid).values()) != set(pids.values())  # the killed one was replaced
    assert result["images"] == 24 and result["failed"] == 1
    calm_t, killed_t = _table(tmp_path / "calm.csv"), _table(tmp_path / "killed.csv")
    assert len(killed_t) == 24 and killed_t.file.is_unique
    same = [c for c in COLUMNS if c not in ("time", "seconds", "labels")]
    pd.testing.assert_frame_equal(calm_t[same], killed_t[same])
    bad = killed_t[killed_t.status != 0]
    assert len(bad) == 1 and bad.file.iloc[0].endswith("090500.jpg")
    assert "not a readable image" in bad.error.iloc[0]

    again = _run(tmp_path / "cam", tmp_path / "calm.csv", workers=2, chunk=1)
    assert again["classified"] == 0 and again["reused"] == 24 and "engine" not in again


def test_the_table_reads_back_with_pandas_and_pvlib(tmp_path):
    _frames(tmp_path / "cam", 4)
    out = _run(tmp_path / "cam", tmp_path / "t.csv", workers=1, labels_dir=None)
    assert out["failed"] == 0 and out["labels_dir"] is None and not (tmp_path / "t_labels").exists()
    table = _table(tmp_path / "t.csv")
    want = pd.date_range("2026-12-17 09:00", periods=4, freq="1min", tz=ZONE)
    assert (table.index == want).all()
    pos = pvlib.solarposition.get_solarposition(table.index, LAT, LON)
    np.testing.assert_allclose(table.sun_elevation_deg, pos.apparent_elevation, atol=1e-4)
    assert set(table.sun_source) == {"time"}
    np.testing.assert_allclose(table[["clear", "cumulus", "stratocumulus", "cirrus", "overcast"]].sum(axis=1), 1.0,
                               atol=1e-5)  # fmt: skip
    np.testing.assert_allclose(table.cloud_fraction, 1.0 - table.clear, atol=1e-5)
    # --no-labels: the re-run takes its rows from the table, and does no work
    again = _run(tmp_path / "cam", tmp_path / "t.csv", workers=1, labels_dir=None)
    assert again["classified"] == 0 and again["reused"] == 4
    # a changed image is classified again
    os.utime(next((tmp_path / "cam").glob("*.jpg")), ns=(1, 1))
    assert _run(tmp_path / "cam", tmp_path / "t.csv", workers=1, labels_dir=None)["classified"] == 1


def test_parquet_table(tmp_path):
    _frames(tmp_path / "cam", 2)
    _run(tmp_path / "cam", tmp_path / "t.parquet", workers=1, labels_dir=None)
    table = pd.read_parquet(tmp_path / "t.parquet")
    assert list(table.columns) == list(COLUMNS) and len(table) == 2
    assert table.cloud_fraction.dtype.kind == "f"


def test_the_single_image_command_is_unchanged_and_starts_no_cluster(tmp_path, runner, monkeypatch):
    import skytool.archive.engine as engine

    monkeypatch.setattr(engine, "run_tasks", lambda *a, **k: pytest.fail("a single image started a cluster"))
    frame = _frames(tmp_path / "cam", 1)[0]
    res = invoke(runner, ["classify", str(frame), "-c", CLASSIFIER, "--json", str(tmp_path / "s.json")])
    assert res.exit_code == 0, res.output
    assert '"dominant"' in res.output and "table" not in res.output
    res = invoke(runner, ["classify", str(frame), "-c", CLASSIFIER, "--workers", "2"])
    assert res.exit_code == 2 and "--table" in res.output
    res = invoke(runner, ["classify", str(tmp_path / "cam"), "-c", CLASSIFIER])
    assert res.exit_code == 2 and "--table" in res.output


def test_a_failed_image_sets_the_exit_code(tmp_path, runner):
    _frames(tmp_path / "cam", 3, corrupt=1)
    res = invoke(runner, ["classify", str(tmp_path / "cam"), "-c", CLASSIFIER, "--table", str(tmp_path / "t.csv"),
                          "--workers", "1", "--no-progress", "--no-labels"])  # fmt: skip
    assert res.exit_code == 1 and "1 of 3 images failed" in res.output
    assert len(_table(tmp_path / "t.csv")) == 3


def _series(tmp_path, *extra: str, runner=None):
    from click.testing import CliRunner

    args = ["render-envmap", "--time", "2026-06-21T06:00+03:00/2026-06-21T18:00+03:00/PT2H", "--lat", "30.04",
            "--lon", "31.24", "--width", "32", "-o", str(tmp_path / "f_##.exr"), *extra]  # fmt: skip
    res = invoke(runner or CliRunner(), args)
    assert res.exit_code == 0, res.output
    return res


def test_a_render_series_resumes(tmp_path):
    """--resume keeps the frames rendered with the same settings, renders the missing one, and writes
    the same table; changed settings render every frame again."""
    _series(tmp_path)
    table = (tmp_path / "f_irradiance.csv").read_text()
    frames = sorted(tmp_path.glob("f_*.exr"))
    assert len(frames) == 7
    before = {f.name: f.stat().st_mtime_ns for f in frames}
    frames[3].unlink()
    _series(tmp_path, "--resume")
    after = {f.name: f.stat().st_mtime_ns for f in sorted(tmp_path.glob("f_*.exr"))}
    changed = [n for n in after if after[n] != before.get(n)]
    assert changed == [frames[3].name]
    assert (tmp_path / "f_irradiance.csv").read_text() == table
    _series(tmp_path, "--resume", "--turbidity", "4")
    again = {f.name: f.stat().st_mtime_ns for f in sorted(tmp_path.glob("f_*.exr"))}
    assert all(again[n] != after[n] for n in after)


@pytest.mark.slow
def test_a_render_series_on_dask_workers_is_the_sequential_one(tmp_path):
    from skytool.io.exr import read_image

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _series(tmp_path / "a", "--preview", str(tmp_path / "a" / "f_##.png"), "--exposure", "series")
    _series(tmp_path / "b", "--preview", str(tmp_path / "b" / "f_##.png"), "--exposure", "series", "--workers", "2",
            "--no-progress")  # fmt: skip
    for fa in sorted((tmp_path / "a").glob("f_*.exr")):
        a, b = read_image(fa), read_image(tmp_path / "b" / fa.name)
        np.testing.assert_array_equal(a.pixels, b.pixels)
        assert a.metadata["frame_key"] == b.metadata["frame_key"]
        assert a.metadata["preview_exposure_ev"] == b.metadata["preview_exposure_ev"]
    assert (tmp_path / "a" / "f_irradiance.csv").read_text().replace("/a/", "/b/") == (
        tmp_path / "b" / "f_irradiance.csv"
    ).read_text()


@pytest.mark.slow
def test_reconstruct_clouds_over_many_images(tmp_path, runner):
    """Two captures classified into a labels folder, then reconstructed in one command on 2 workers;
    an image without labels gets its error row; a re-run does no work."""
    import shutil

    cam = tmp_path / "cam"
    cam.mkdir()
    src = REPO / "data_samples" / "sky_fisheye_cumulus.exr"
    for name in ("a.exr", "b.exr", "c.exr"):
        shutil.copy(src, cam / name)
    out = classify_archive([str(cam / "a.exr"), str(cam / "b.exr")], CLASSIFIER, str(tmp_path / "cls.csv"),
                           method="auto", progress=False, workers=1)  # fmt: skip
    assert out["failed"] == 0
    args = ["reconstruct-clouds", str(cam), "--labels-dir", str(tmp_path / "cls_labels"), "--table",
            str(tmp_path / "rec.csv"), "--quality", "tiny", "--workers", "2", "--no-progress"]  # fmt: skip
    res = invoke(runner, args)
    assert res.exit_code == 1 and "1 of 3 images failed" in res.output
    table = pd.read_csv(tmp_path / "rec.csv", keep_default_na=False)
    assert list(table.status) == [0, 0, 1] and "c_labels.npz" in table.error.iloc[2]
    assert (tmp_path / "rec_clouds" / "a_clouds.npz").is_file()
    assert float(table.rel_rmse_cloud.iloc[0]) == pytest.approx(float(table.rel_rmse_cloud.iloc[1]))
    res = invoke(runner, args)
    assert res.exit_code == 1 and '"reconstructed": 0' in res.output
