"""Shared fixtures: the `maca` binary (for traces and checkpoints to compare against)."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _find_maca():
    given = os.environ.get("MACA_BIN")
    if given:
        path = Path(given)
        if not path.is_file():
            pytest.fail(f"MACA_BIN={given} is not a file")
        return path
    for profile in ("release", "debug"):
        path = REPO / "target" / profile / "maca"
        if path.is_file():
            return path
    found = shutil.which("maca")
    if found:
        return Path(found)
    if os.environ.get("MACA_REQUIRE_BIN") == "1":
        pytest.fail("no maca binary: build it (cargo build -p maca-cli) or set MACA_BIN")
    pytest.skip("no maca binary (cargo build -p maca-cli, or set MACA_BIN): SKIPPED")


@pytest.fixture(scope="session")
def maca_bin():
    return _find_maca()


@pytest.fixture(scope="session")
def run_maca(maca_bin):
    def run(*args, check=True):
        proc = subprocess.run(
            [str(maca_bin), *map(str, args)], capture_output=True, text=True, timeout=600
        )
        if check and proc.returncode != 0:
            raise AssertionError(
                f"maca {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stderr}"
            )
        return proc

    return run


@pytest.fixture(scope="session")
def trained_run(run_maca, tmp_path_factory):
    """A short 2U1O training run (a real checkpoint; its quality does not matter here)."""
    out = tmp_path_factory.mktemp("run") / "run"
    run_maca(
        "train", "--scenario", "2u1o", "--steps", "3000", "--batch", "64", "--envs", "8",
        "--eval-every", "2s", "--quiet", "--out", out,
    )
    return out


def load_trace(path):
    return json.loads(Path(path).read_text())
