"""Shared helpers for the tests: build and run scenarios from dicts or the shipped files, and run the
command line in this process (:func:`run_cli`) or as a real process (:func:`ftclab_process`)."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, NamedTuple

from ftclab.sim.build import build
from ftclab.sim.engine import Result
from ftclab.sim.session import simulate_all
from ftclab.sim.scenario import load_scenario, parse_scenario, read_toml, set_override

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


def scenario_data(name: str, *overrides: str) -> dict[str, Any]:
    data = read_toml(SCENARIOS / f"{name}.toml")
    for ov in overrides:
        set_override(data, ov)
    return data


def run_data(data: dict[str, Any], **kw) -> dict[str, tuple[Result, dict]]:
    """Run every controller of a scenario mapping: label -> (result, metrics)."""
    sc, ctrls = parse_scenario(copy.deepcopy(data))
    return {o.label: (o.result, o.metrics) for o in simulate_all(build(sc, ctrls), **kw)}


def run_file(name: str, *overrides: str) -> dict[str, tuple[Result, dict]]:
    sc, ctrls, _ = load_scenario(SCENARIOS / f"{name}.toml", list(overrides))
    return {o.label: (o.result, o.metrics) for o in simulate_all(build(sc, ctrls))}


def minimal(**extra: Any) -> dict[str, Any]:
    """A small valid scenario: the paper's arm, the paper's reference, no faults, 0.5 s."""
    data: dict[str, Any] = {
        "name": "t",
        "sim": {"duration": 0.5},
        "plant": {"model": "two_link_tool"},
        "reference": {"kind": "sinusoid", "offset": [0.33, 0.41], "amplitude": [0.1, 0.1],
                      "omega": [3.0, 3.0], "phase": [0.54, 2.1108]},
        "controllers": {"computed_torque": {}},
    }
    data.update(extra)
    return data


#: A small sweep of scenarios/fault.toml (the body under [sweep]): 4 points, two zipped fault onsets × two
#: seeded draws of q0, 0.3 s each (past both onsets). tests/studies/test_sweep.py and tests/views/test_export.py.
TINY_SWEEP = """
[set]
"sim.duration" = 0.3
[zip.onset]
"faults.0.start" = [0.1, 0.2]
"faults.1.start" = [0.1, 0.2]
[random]
samples = 2
seed = 7
"plant.q0" = {uniform = [[-0.1, 0.1], [-0.1, 0.1]]}
"""


def sweep_text(body: str = TINY_SWEEP, head: str = "", name: str = "t") -> str:
    """A sweep file's text on scenarios/fault.toml: ``head`` (keys of [sweep], e.g. ``log = "full"``), then
    ``body`` (its axes; by default :data:`TINY_SWEEP`)."""
    return f'[sweep]\nname = "{name}"\nbase = "{(SCENARIOS / "fault.toml").as_posix()}"\n{head}\n{body}\n'


def write_sweep(d: Path, body: str = TINY_SWEEP, head: str = "", name: str = "s.toml") -> Path:
    """:func:`sweep_text` written to ``d / name``."""
    p = d / name
    p.write_text(sweep_text(body, head))
    return p


class CliResult(NamedTuple):
    """What a command printed: its exit code, stdout and stderr."""

    code: int
    out: str
    err: str


def run_cli(capsys: Any, *args: str | os.PathLike[str]) -> CliResult:
    """``ftclab ARGS`` in this process (``ftclab.cli.main``), its output captured by pytest's capsys."""
    from ftclab.cli import main

    capsys.readouterr()
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return CliResult(code, out, err)


def cli_env(**extra: str) -> dict[str, str]:
    """The environment of a real ftclab process in a test: this checkout's sources first, and none of the
    caller's FTCLAB_RUNS_DIR, FTCLAB_DEBUG or FTCLAB_SWEEP_START; ``extra`` on top."""
    env = dict(os.environ)
    for name in ("FTCLAB_RUNS_DIR", "FTCLAB_DEBUG", "FTCLAB_SWEEP_START"):
        env.pop(name, None)
    src = str(ROOT / "src")
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(extra)
    return env


def ftclab_process(*args: str | os.PathLike[str], cwd: str | os.PathLike[str] | None = None,
                   env: dict[str, str] | None = None, timeout: float = 300,
                   **kw: Any) -> subprocess.CompletedProcess[str]:
    """``python -m ftclab ARGS`` as a real process, to its end or ``timeout`` s (a hang fails the test);
    ``env``: variables on top of :func:`cli_env`."""
    return subprocess.run([sys.executable, "-m", "ftclab", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=cli_env(**(env or {})), timeout=timeout, **kw)


def ftclab_popen(*args: str | os.PathLike[str], cwd: str | os.PathLike[str] | None = None,
                 env: dict[str, str] | None = None, **kw: Any) -> subprocess.Popen[str]:
    """``python -m ftclab ARGS`` started as a real process (to signal or race it), stdout and stderr piped."""
    return subprocess.Popen([sys.executable, "-m", "ftclab", *map(str, args)], cwd=cwd, env=cli_env(**(env or {})),
                            text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def minimal_toml(**extra: Any) -> str:
    """:func:`minimal` as the text of a scenario file (tables given in ``extra`` replace its own)."""
    import tomli_w

    return tomli_w.dumps(minimal(**extra))


def single_error(code: int, err: str | list[str], *parts: str) -> str:
    """A user error as the CLI reports it: exit 2 and exactly one ``error: ...`` line on stderr, holding
    every part, with no traceback and no "internal error"; the line is returned."""
    lines = err.strip().splitlines() if isinstance(err, str) else err
    assert code == 2, lines
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert "internal error" not in lines[0], lines
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]



def cli_subprocess(tmp_path: Path) -> tuple[list[str], dict[str, str]]:
    """``python ftc.py`` (the CLI's main, run as a script) and its environment: the start of a command line
    for tests that signal a real ftclab process."""
    script = tmp_path / "ftc.py"
    script.write_text("import sys\nfrom ftclab.cli import main\nif __name__ == '__main__':\n    sys.exit(main())\n")
    return [sys.executable, str(script)], cli_env()


def sigint_after_points(cmd: list[str], cwd: Path, env: dict[str, str], runs: Path, points: int,
                        wait: float) -> tuple[int, str, str, Path]:
    """Start ``cmd`` in its own process group, wait (at most ``wait`` s) until a campaign under ``runs`` has
    recorded ``points`` points, then SIGINT the group, like Ctrl-C in a terminal (the workers get it too).
    Returns the exit code, stdout, stderr and the campaign's points file."""
    import signal
    import time

    from ftclab.studies.campaign.layout import POINTS_FILE

    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + wait
    found: Path | None = None
    while time.monotonic() < deadline:
        files = list(runs.glob(f"*/{POINTS_FILE}")) if runs.exists() else []
        if files and len(files[0].read_text().splitlines()) >= points:
            found = files[0]
            break
        time.sleep(0.05)
    assert found is not None, proc.communicate(timeout=30)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, out, err, found
