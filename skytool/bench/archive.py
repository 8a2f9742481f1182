"""``skytool bench archive``: a sky camera's archive classified in one command, against one process
per image, and with 1 against 2 workers.

The archive is frames of the Kloofendal capture through random simulated 8-bit fisheye cameras
(480 x 450, as the reporter's camera), one a minute, named by their time. The baseline runs the
single-image command once per image, as many at a time as there are cores (the fair use of the
machine); the batch is ``skytool classify FOLDER --table``.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

CAPTURE = "kloofendal_48d_partly_cloudy_puresky_1k.hdr"


def make_frames(folder: Path, count: int, capture: Path, width: int = 480, height: int = 450) -> list[Path]:
    from skytool.datasets.camera import Camera, shoot
    from skytool.geometry import LatLong
    from skytool.io.exr import read_image
    from skytool.io.preview import write_png

    folder.mkdir(parents=True, exist_ok=True)
    img = read_image(capture, allow_nonfinite=True)
    px = img.pixels[..., :3]
    rng = np.random.default_rng(2026)
    t0 = dt.datetime(2026, 12, 17, 8, 0)
    out = []
    for k in range(count):
        name = folder / f"cam_{t0 + dt.timedelta(minutes=k):%Y%m%d_%H%M%S}.png"
        frame, _ = shoot(px, np.zeros(px.shape[:2], np.uint8), LatLong(img.width), None,
                         Camera.draw(rng, width, height), seed=k)  # fmt: skip
        write_png(name, frame)  # the simulated camera has applied its JPEG already
        out.append(name)
    return out


def _skytool(args: list[str], cwd: Path) -> tuple[float, str]:
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "skytool", *args], cwd=cwd, capture_output=True, text=True, check=False
    )
    if done.returncode not in (0,):
        raise RuntimeError(f"skytool {' '.join(args[:3])}...: exit {done.returncode}: {done.stderr[-400:]}")
    return time.perf_counter() - t0, done.stdout


def run(
    images: int = 200, capture: str | None = None, classifier: str | None = None, keep: str | None = None
) -> dict[str, Any]:
    cores = os.cpu_count() or 1
    root = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="skytool_bench_archive_"))
    cap = Path(capture) if capture else Path(__file__).resolve().parents[2] / "data_samples" / CAPTURE
    clf = classifier or str(Path(__file__).resolve().parents[2] / "data_samples" / "classifier.npz")
    frames = make_frames(root / "cam", images, cap)
    print(f"{images} frames of {cap.name} through simulated cameras in {root / 'cam'}; {cores} cores")

    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=cores) as pool:
        list(pool.map(lambda f: _skytool(["classify", str(f), "-c", clf], root), frames))
    singles = time.perf_counter() - t0
    print(f"{images} single-image processes, {cores} at a time: {singles:.1f} s ({singles / images:.3f} s per image)")

    rows = {}
    for workers in (2, 1):
        table = root / f"table_{workers}.csv"
        table.unlink(missing_ok=True)
        # The suns are found in the images, as the single-image runs find them; the times come from the names.
        args = ["classify", str(root / "cam"), "-c", clf, "--table", str(table), "--no-labels", "--workers",
                str(workers), "--no-progress", "--time-from", "name:cam_%Y%m%d_%H%M%S",
                "--timezone", "+02:00"]  # fmt: skip
        seconds, out = _skytool(args, root)
        summary = json.loads(out)
        engine = summary["engine"]
        busy = engine["task_seconds_total"]
        wall_tasks = summary["seconds"] - engine["cluster_start_seconds"]
        per_task = max(0.0, (wall_tasks * engine["workers"] - busy) / max(1, engine["tasks"]))
        rows[workers] = {"seconds": seconds, **engine, "per_task_overhead_s": per_task}
        print(
            f"batch, {workers} worker(s): {seconds:.1f} s in all ({engine['tasks']} tasks; cluster start "
            f"{engine['cluster_start_seconds']:.2f} s; scheduling overhead {per_task * 1e3:.0f} ms per task)"
        )
    print(f"ratio batch (2 workers) / single-image processes: {rows[2]['seconds'] / singles:.3f} (goal <= 0.4)")
    print(f"scaling 1 -> 2 workers: {rows[1]['seconds'] / rows[2]['seconds']:.2f}x (goal >= 1.7)")
    image_s = rows[2]["image_seconds_total"] / images
    tasks = rows[2]["tasks"]
    per_task_s = rows[2]["task_seconds_total"] / tasks
    over = rows[2]["per_task_overhead_s"]
    print(
        f"per image {image_s:.3f} s of work; per task {per_task_s:.3f} s; at 100 workers and {tasks} tasks a chunk of "
        f"{images // tasks} images keeps the scheduler's {over * 1e3:.0f} ms per task under "
        f"{100 * over / max(per_task_s, 1e-9):.1f} % of a worker's time"
    )
    return {"singles_seconds": singles, "batch": rows}
