from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
#: The slice of shared/reference/ that ships with the tests (tests/data/reference/PROVENANCE.md).
REFERENCE_SLICE = REPO / "tests" / "data" / "reference"


@pytest.fixture(scope="session")
def shared() -> Path:
    """The project's reference data folder beside the repository (read-only)."""
    if not (SHARED / "README.md").is_file():
        pytest.skip(f"reference data folder {SHARED} is not present")
    return SHARED


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    """The reference tables: shared/reference/ (full) where it is beside the clone, else the slice that
    ships in tests/data/reference/. Never a skip: a clone checks the reference values too."""
    full = SHARED / "reference"
    return full if (full / "hosek_wilkie" / "reference_rgb.npz").is_file() else REFERENCE_SLICE


@pytest.fixture
def runner():
    from click.testing import CliRunner

    return CliRunner()


def invoke(runner, args: list[str]):
    """Run the skytool CLI in-process, recording the command as main() does."""
    from skytool.cli.main import cli
    from skytool.io.metadata import set_command

    set_command(["skytool", *args])
    return runner.invoke(cli, args, catch_exceptions=False)
