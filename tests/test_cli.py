"""The command group: help, info, the error policy, lazy imports."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO, invoke

from skytool.io.exr import write_exr
from skytool.io.metadata import provenance


def test_help_lists_the_commands(runner):
    res = invoke(runner, ["--help"])
    assert res.exit_code == 0
    for name in ("render-envmap", "info", "bench"):
        assert name in res.output


@pytest.mark.parametrize("command", ["fit-sky", "export-onnx", "reconstruct-clouds", "render-envmap", "export-clouds"])
def test_help_describes_ranges_without_none(runner, command):
    # An option that must only be finite has no range to state; click wrote "[x<=None]".
    res = invoke(runner, [command, "--help"])
    assert res.exit_code == 0
    assert "None]" not in res.output and "x<=None" not in res.output.replace("\n", "")
    assert "x>=" in res.output or "<=x" in res.output or command == "export-onnx"


def test_info_prints_the_metadata_as_json(runner, tmp_path):
    path = tmp_path / "s.exr"
    res = invoke(runner, ["render-envmap", "--width", "32", "--sun-elevation", "10", "-o", str(path)])
    assert res.exit_code == 0
    res = invoke(runner, ["info", str(path), "--stats"])
    assert res.exit_code == 0
    data = json.loads(res.output)
    assert data["skytool"]["kind"] == "envmap" and data["width"] == 32 and data["height"] == 16
    assert data["stats"]["nonfinite_values"] == 0


def test_info_counts_nan_and_negative_pixels(runner, tmp_path):
    px = np.ones((4, 4, 3), np.float32)
    px[0, 0, 0] = np.nan
    px[1, 1, 1] = -2.0
    write_exr(tmp_path / "n.exr", px, provenance("envmap"))
    data = json.loads(invoke(runner, ["info", str(tmp_path / "n.exr"), "--stats"]).output)
    assert data["stats"]["nonfinite_values"] == 1 and data["stats"]["negative_values"] == 1
    assert data["stats"]["min"][1] == -2.0


def test_info_on_npz(runner, tmp_path):
    from skytool.io.artefacts import write_npz

    write_npz(tmp_path / "c.npz", "clouds", {"density": np.zeros((2, 3, 4), np.float32)})
    data = json.loads(invoke(runner, ["info", str(tmp_path / "c.npz")]).output)
    assert data["skytool"]["kind"] == "clouds" and data["arrays"]["density"]["shape"] == [2, 3, 4]


@pytest.mark.parametrize("name", ["bad.exr", "bad.npz", "bad.txt"])
def test_bad_files_fail_with_one_line_and_no_traceback(runner, tmp_path, name):
    (tmp_path / name).write_text("garbage")
    res = invoke(runner, ["info", str(tmp_path / name)])
    assert res.exit_code == 1
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and name in lines[0] and lines[0].startswith("Error:")


def test_debug_shows_the_traceback(tmp_path):
    (tmp_path / "bad.exr").write_text("garbage")
    proc = subprocess.run(
        [sys.executable, "-m", "skytool", "--debug", "info", str(tmp_path / "bad.exr")],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert proc.returncode == 1 and "Traceback" in proc.stderr and "ArtefactError" in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "skytool", "info", str(tmp_path / "bad.exr")], capture_output=True, text=True, cwd=REPO
    )
    assert proc.returncode == 1 and "Traceback" not in proc.stderr


_PROBE = """
import sys
from skytool.cli.main import main
try:
    main({args!r})
except SystemExit as e:
    assert e.code in (0, None), e.code
heavy = sorted(m for m in ("torch", "onnxruntime", "sklearn", "pvlib", "pandas", "numba") if m in sys.modules)
print(",".join(heavy) + "|" + str("numpy" in sys.modules))
"""


def _probe(args):
    proc = subprocess.run([sys.executable, "-c", _PROBE.format(args=args)], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    heavy, numpy_loaded = proc.stdout.strip().splitlines()[-1].split("|")
    return heavy, numpy_loaded == "True"


def test_help_imports_nothing_heavy():
    heavy, numpy_loaded = _probe(["--help"])
    assert heavy == "" and not numpy_loaded


def test_render_envmap_does_not_import_the_learning_stack(tmp_path):
    heavy, _ = _probe(["render-envmap", "--width", "16", "--sun-elevation", "20", "-o", str(tmp_path / "x.exr")])
    assert heavy == ""
