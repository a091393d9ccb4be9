"""Benchmarks of the CLI, for ftclab.dev.bench: startup, a warm run of scenarios/fault.toml, the log.

:func:`cli_bench` returns ``(name, value, unit)`` rows. Everything runs in a temporary directory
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


def cli_bench(repeat: int = 3, scenario: str | os.PathLike[str] | None = None) -> list[tuple[str, float, str]]:
    """Rows (name, value, unit):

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
    rows: list[tuple[str, float, str]] = []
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
        print(f"{name:28s} {value:12.4g} {unit}")
