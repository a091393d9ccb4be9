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


#: What both xdist workers need first, compiled before they start: one process per core, each filling
#: numba's on-disk cache (ftclab.sim.jit) with the kernel of one arm and its laws. Without it both workers
#: compile the paper arm's kernel and laws at once (a compile in progress is not shared), and then the
#: Panda's (a fresh-clone suite on 2 cores: 360 s without this, 307 s with it). The 3-link planar arm
#: (test_engine, test_baselines: every built-in law) goes with the paper's arm: compiled alone, one
#: process after the other, the paper's arm takes 21 s of CPU, the planar arm 18 s, the Panda and the
#: UR5 34 s.
PREWARM = (("fault_baselines", "tloe", "minimal", "planar3"), ("panda_fault", "ur5_fault"))
#: The 3-link planar arm of test_engine and test_baselines, with every law they run on it.
PLANAR3 = {"plant": {"model": "planar", "masses": [1.0, 2.0, 1.5], "lengths": [1.0, 0.8, 0.6],
                     "com": [0.5, 0.4, 0.3], "inertias": [0.1, 0.2, 0.05]},
           "reference": {"kind": "sinusoid", "offset": [0.3, 0.2, 0.1], "amplitude": [0.1] * 3,
                         "omega": [2.0] * 3, "phase": [0.0] * 3},
           "controllers": {c: {} for c in ("inftsmc", "nftsmc", "ntsmc", "computed_torque", "sta", "asta",
                                           "fixed_time_ntsm")}}


def pytest_configure(config: pytest.Config) -> None:
    import subprocess
    import sys

    workers = getattr(config.option, "numprocesses", None)
    if hasattr(config, "workerinput") or not workers or config.option.collectonly:
        return
    if [Path(a).resolve() for a in config.args] != [Path(__file__).resolve().parent]:
        return  # a part of the suite: it may need neither arm
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from helpers import minimal, run_data, run_file\n"
            f"extra = {{'minimal': {{}}, 'planar3': {PLANAR3!r}}}\n"
            "for name in sys.argv[2:]:\n"
            "    if name in extra:\n"
            "        run_data(minimal(sim={'duration': 0.002}, **extra[name]))\n"
            "    else:\n"
            "        run_file(name, 'sim.duration=0.002')")
    here = str(Path(__file__).resolve().parent)
    procs = [subprocess.Popen([sys.executable, "-c", code, here, *names], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL) for names in PREWARM]
    for p in procs:
        p.wait()  # a failure here shows again, with its traceback, in the tests that run the same arm
