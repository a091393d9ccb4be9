"""Benchmarks of the CLI, for ftclab.dev.bench: startup, a warm run of scenarios/fault.toml, the log.

:func:`startup_bench` and :func:`cli_bench` return ``(name, value, unit)`` rows. Everything runs in a temporary directory
through real subprocesses of the installed ``ftclab`` console script (``python -m ftclab`` if it
is not on PATH beside the interpreter); the numba kernel is warmed (compiled and cached on disk
if needed) by one run before the timed ones.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ftclab.sim import signals as sg

ROOT = Path(__file__).resolve().parents[3]
FAULT = ROOT / "scenarios" / "fault.toml"


def _command() -> list[str]:
    script = Path(sys.executable).with_name("ftclab")
    if script.exists():
        return [str(script)]
    found = shutil.which("ftclab")
    return [found] if found else [sys.executable, "-m", "ftclab"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("FTCLAB_RUNS_DIR", None)
    env["COLUMNS"] = "100"
    return env


def _time(args: list[str], cwd: Path, repeat: int) -> tuple[float, subprocess.CompletedProcess[str]]:
    """The best wall time of ``repeat`` runs of the command (s), and the last result."""
    best = float("inf")
    proc: subprocess.CompletedProcess[str] | None = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        proc = subprocess.run([*_command(), *args], cwd=cwd, env=_env(), capture_output=True, text=True,
                              timeout=900)
        best = min(best, time.perf_counter() - t0)
        if proc.returncode != 0:
            raise RuntimeError(f"ftclab {' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()}")
    assert proc is not None
    return best, proc


# A process that starts ftclab as the console script does, but ends the moment the command's function
# would be called (its options parsed): it prints when that was (time.time(), comparable with the
# parent's clock) and the CPU the process had used by then.
_PROBE = """
import os, sys, time
from typer._click import core
from typer.core import TyperGroup

_invoke = core.Command.invoke


def invoke(self, ctx):
    if isinstance(self, TyperGroup):
        return _invoke(self, ctx)
    sys.stderr.write(f"\\nftclab-start {time.time()!r} {time.process_time()!r}\\n")
    sys.stderr.flush()
    os._exit(0)


core.Command.invoke = invoke
from ftclab.cli import main
sys.exit(main(sys.argv[1:]))
"""

HELP_TARGET = 0.2
"""s: ``ftclab --help``, median (issue 23, item 3)."""
START_TARGET = 0.3
"""s: from the process's start to the command's function, every command (issue 23, item 3)."""


def _startup_env() -> dict[str, str]:
    env = _env()
    env["PYTHONPATH"] = str(ROOT / "src") + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _children_cpu() -> float:
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _spawn(args: list[str], cwd: Path) -> tuple[float, float]:
    """(wall, CPU) of one process, s."""
    c0 = _children_cpu()
    t0 = time.perf_counter()
    subprocess.run(args, cwd=cwd, env=_startup_env(), capture_output=True, timeout=300)
    return time.perf_counter() - t0, _children_cpu() - c0


def _started(args: list[str], cwd: Path) -> tuple[float, float]:
    """(wall, CPU) from the process's start to the command's function, s (:data:`_PROBE`)."""
    t0 = time.time()
    p = subprocess.run([sys.executable, "-c", _PROBE, *args], cwd=cwd, env=_startup_env(), capture_output=True,
                       text=True, timeout=300)
    line = [ln for ln in p.stderr.splitlines() if ln.startswith("ftclab-start ")]
    if not line:
        raise RuntimeError(f"ftclab {' '.join(args)} did not start its command ({p.returncode}): {p.stderr.strip()}")
    _, when, cpu = line[-1].split()
    return float(when) - t0, float(cpu)


def startup_bench(repeat: int = 7) -> list[tuple[str, float, str]]:
    """Start-up rows (name, value, unit), medians of ``repeat`` runs taken in turns (a busy machine
    slows them alike), wall and CPU (user + system; a busy machine inflates it much less):

    - ``startup.floor.python`` / ``.typer`` / ``.typer_rich_help``: ``python -c pass``, ``import
      typer``, and typer with its rich help module (what any typer CLI's help pays), s;
    - ``startup.help``: ``ftclab --help``, beside :data:`HELP_TARGET`;
    - ``startup.start.<command>``: from the process's start to the command's function (its options
      parsed: typer's checks of them import pydantic), beside :data:`START_TARGET`: ``runs`` on an
      empty store, ``validate``, ``controllers``, ``run``, ``show``, ``compare``, ``sweep``, ``tune``.
    """
    import statistics

    sweep = ROOT / "scenarios" / "sweeps" / "beyond_torque_limit.toml"
    tune = ROOT / "scenarios" / "tune" / "inftsmc_fault.toml"
    floors = {"python": "pass", "typer": "import typer", "typer_rich_help": "import typer, typer.rich_utils"}
    starts = {"runs": ["runs"], "validate": ["validate", str(FAULT)], "controllers": ["controllers"],
              "run": ["run", str(FAULT)], "show": ["show", "latest"], "compare": ["compare", "latest"],
              "sweep": ["sweep", str(sweep)], "tune": ["tune", str(tune)]}
    samples: dict[str, list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory(prefix="ftclab-bench-") as tmp:
        d = Path(tmp)  # no runs/ here: an empty store
        for _ in range(repeat):
            for name, code in floors.items():
                samples.setdefault(f"startup.floor.{name}", []).append(_spawn([sys.executable, "-c", code], d))
            samples.setdefault("startup.help", []).append(_spawn([*_command(), "--help"], d))
            for name, args in starts.items():
                samples.setdefault(f"startup.start.{name}", []).append(_started(args, d))
    rows: list[tuple[str, float, str]] = []
    for name, vals in samples.items():
        unit = f"s   (target <= {_target(name):g} s)" if _target(name) else "s"
        rows.append((name, statistics.median(v[0] for v in vals), unit))
        rows.append((f"{name}.cpu", statistics.median(v[1] for v in vals), unit))
    return rows


def _target(name: str) -> float | None:
    if name == "startup.help":
        return HELP_TARGET
    if name.startswith("startup.start."):
        return START_TARGET
    return None


def cli_bench(repeat: int = 3, scenario: str | os.PathLike[str] | None = None) -> list[tuple[str, float, str]]:
    """Rows (name, value, unit): the start-up rows of :func:`startup_bench` first, then

    - ``cli.help``: ``ftclab --help`` wall time (best of ``repeat``), s;
    - ``cli.runs``: ``ftclab runs`` over the runs made here, s;
    - ``cli.run_fault_warm``: ``ftclab run scenarios/fault.toml`` wall time, kernel cached, s;
    - ``cli.run_fault_internal``: the same run's own wall time (manifest: reserve to rename), s;
    - ``cli.log_size``: its signals.mcap, MB (1e6 bytes); ``cli.log_bytes_per_message``;
    - ``cli.mcap_write`` / ``cli.mcap_read``: LogWriter (blocks of 100 messages, flushed after
      each, as a run writes) and read_log throughput on that log's arrays, in messages/s and MB/s.
    """
    from ftclab.store import runstore as rs
    from ftclab.store.mcaplog import LogWriter, read_log

    path = Path(scenario) if scenario is not None else FAULT
    rows = startup_bench()
    with tempfile.TemporaryDirectory(prefix="ftclab-bench-") as tmp:
        d = Path(tmp)
        t_help, _ = _time(["--help"], d, repeat)
        rows.append(("cli.help", t_help, "s"))
        _time(["run", str(path), "--set", "sim.duration=0.01", "-q"], d, 1)  # warm the kernel cache
        t_run, proc = _time(["run", str(path), "--json", "-q"], d, repeat)
        out = json.loads(proc.stdout)
        run_dir = d / out["run_dir"]
        manifest = rs.read_manifest(run_dir)
        rows.append(("cli.run_fault_warm", t_run, "s"))
        rows.append(("cli.run_fault_internal", float(manifest["wall_time"]), "s"))
        t_runs, _ = _time(["runs"], d, repeat)
        rows.append(("cli.runs", t_runs, "s"))

        log_path = run_dir / rs.SIGNALS_FILE
        size = log_path.stat().st_size
        t_read = math.inf  # best of 5: one pass varies by 30% here
        for _ in range(5):
            t0 = time.perf_counter()
            log = read_log(log_path)
            t_read = min(t_read, time.perf_counter() - t0)
        n_msgs = sum(c[sg.T.name].shape[0] for c in log.controllers.values())
        rows.append(("cli.log_size", size / 1e6, "MB"))
        rows.append(("cli.log_bytes_per_message", size / max(n_msgs, 1), "B"))
        rows.append(("cli.mcap_read", n_msgs / t_read, "msg/s"))
        rows.append(("cli.mcap_read_bytes", size / 1e6 / t_read, "MB/s"))

        labels = log.fault_labels
        t_write = math.inf
        for _ in range(5):
            t0 = time.perf_counter()
            with LogWriter(d / "rewrite.mcap", fault_labels=labels) as w:
                for label in log.controllers:
                    w.add_channel(label, extra=log.extra[label])
                for label, data in log.controllers.items():
                    sig = {k: v for k, v in data.items() if k not in (sg.T.name, sg.FAULTS_ACTIVE.name)}
                    fa = data.get(sg.FAULTS_ACTIVE.name)
                    for i in range(0, data[sg.T.name].shape[0], 100):
                        w.write(label, data[sg.T.name][i:i + 100], {k: v[i:i + 100] for k, v in sig.items()},
                                faults_active=None if fa is None else fa[i:i + 100])
                        w.flush()
            t_write = min(t_write, time.perf_counter() - t0)
        rows.append(("cli.mcap_write", n_msgs / t_write, "msg/s"))
        rows.append(("cli.mcap_write_bytes", (d / "rewrite.mcap").stat().st_size / 1e6 / t_write, "MB/s"))
    return rows


if __name__ == "__main__":  # pragma: no cover
    for name, value, unit in cli_bench():
        print(f"{name:34s} {value:12.4g} {unit}")
