"""The README is a user's manual that works: under 300 lines, and every command in it runs."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def _blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_is_a_manual_under_300_lines():
    text = README.read_text()
    assert len(text.splitlines()) < 300
    assert "../shared/docs" not in text and "DOMAIN.md" not in text
    assert len(_blocks("sh")) >= 5


@pytest.mark.slow
def test_every_readme_command_runs(tmp_path):
    """All the ``sh`` blocks, in order, in one folder that holds data_samples/, then the Python block."""
    (tmp_path / "data_samples").symlink_to(ROOT / "data_samples")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    script = "set -euo pipefail\n" + "\n".join(_blocks("sh"))
    done = subprocess.run(
        ["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900, check=False
    )
    assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-4000:])
    for made in ("sky.exr", "day/sky_07.exr", "model.onnx", "cloudy.png", "evening.exr", "labels.npz",
                 "my_classifier.npz", "clouds.npz", "rec.png", "relit_0.exr", "cumulus.vol"):  # fmt: skip
        assert (tmp_path / made).is_file(), made
    for code in _blocks("python"):
        done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=False)
        assert done.returncode == 0, done.stderr[-2000:]
