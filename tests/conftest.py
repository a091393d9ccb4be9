"""Fixtures shared by the whole suite; helpers that are plain functions live in ``helpers.py``.

The tests mirror the package: ``sim/``, ``store/``, ``views/``, ``studies/``, ``cli/``, and at the top
the public API, the architecture (layers) and the docs. ``helpers.run_cli`` runs the command line in
this process, ``helpers.ftclab_process`` as a real one (keep those for what only a process shows:
signals, pipes, locks, a fresh interpreter).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import pytest

from helpers import ROOT, CliResult, run_cli


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Callable[..., CliResult]:
    """``cli("run", FILE, ...)``: the command line in this process, its (code, out, err)."""
    return lambda *args: run_cli(capsys, *args)


@pytest.fixture(scope="session")
def fault_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One stored run of scenarios/fault.toml cut to 0.3 s (its three controllers; the fault starts at
    1 s, so faults_active is logged and all False), made once for the suite. Read it, or copy it
    (shutil.copytree) before changing it."""
    from ftclab.cli import main

    root = tmp_path_factory.mktemp("fault_run")
    assert main(["run", str(ROOT / "scenarios" / "fault.toml"), "--set", "sim.duration=0.3",
                 "--runs-dir", str(root), "--quiet", "--json"]) == 0
    (run_dir,) = [p for p in root.iterdir() if not p.name.startswith(".")]
    return run_dir
