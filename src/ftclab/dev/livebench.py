"""What streaming a run to Rerun costs: ``python -m ftclab.dev.livebench``.

One run of ``scenarios/fault.toml`` (3 controllers x 10 s at 1 kHz) stored by
:func:`ftclab.store.runner.execute`, alone and streamed as it simulates (``ftclab run --connect``:
:class:`ftclab.views.live.LiveRun` as the run's ``on_logged``) to a real receiver,
``rerun --port P --save out.rrd`` (the venv's ``rerun``, as a viewer would take it). The two are
interleaved in one process (the machine is shared: medians of :data:`REPEATS` pairs, after one warm-up
of each), the streamed time includes connecting and waiting for the receiver to take the last rows.
Prints both, their ratio and issue 22's target (a streamed run <= 1.3x the run), and the same ratio of
this process's CPU time (less noisy on a shared machine, where the wall time mostly measures the others'
load; the receiver's CPU is not in it). No assertion.
"""

from __future__ import annotations

import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
FAULT = ROOT / "scenarios" / "fault.toml"
REPEATS = 5
TARGET = 1.3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    from ftclab.store.runner import execute, plan_run
    from ftclab.views.live import LiveRun, connect_target, listening

    bindir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": bindir + os.pathsep + os.environ.get("PATH", "")}
    port = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.rrd"
        # its own session: the rerun script starts the real binary as a child; the group ends both
        proc = subprocess.Popen(["rerun", "--port", str(port), "--save", str(out)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            deadline = time.monotonic() + 60
            while not listening("127.0.0.1", port, timeout=0.2):
                if proc.poll() is not None or time.monotonic() > deadline:
                    print(f"  the receiver did not start (rerun --port {port}): no figure")
                    return
                time.sleep(0.1)
            url = f"rerun+http://127.0.0.1:{port}/proxy"
            root = Path(tmp) / "runs"
            warnings: list[str] = []

            cpu: list[tuple[float, float]] = []  # per streamed run: (process CPU s, the sending thread's CPU s)

            plain_cpu: list[float] = []

            def plain() -> float:
                t, c = time.perf_counter(), time.process_time()
                execute(plan_run(FAULT), root)
                plain_cpu.append(time.process_time() - c)
                return time.perf_counter() - t

            def streamed() -> float:
                t, c = time.perf_counter(), time.process_time()
                plan = plan_run(FAULT)
                live = LiveRun(connect_target(url), plan, warnings.append)
                try:
                    execute(plan, root, on_logged=live.on_chunk)
                finally:
                    live.close()
                cpu.append((time.process_time() - c, live.send_cpu))
                return time.perf_counter() - t

            plain(), streamed()  # warm: the kernel, rerun's import and first connection
            a, b = [], []
            for _ in range(REPEATS):
                a.append(plain())
                b.append(streamed())
            size = out.stat().st_size / 1e6 if out.exists() else 0.0
        finally:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=30)
    ma, mb = statistics.median(a), statistics.median(b)
    proc_cpu, send_cpu = (statistics.median(x) for x in zip(*cpu[1:]))
    print(f"  {'live.run_fault':<44} {ma:>10.3f} s   (median of {REPEATS}, interleaved)")
    print(f"  {'live.run_fault_streamed':<44} {mb:>10.3f} s   (to rerun --port P --save: {size:.1f} MB received)")
    print(f"  {'live.streamed/run':<44} {mb / ma:>10.2f} x   target <= {TARGET:g} x: "
          f"{'met' if mb / ma <= TARGET else 'NOT met'}")
    run_cpu = statistics.median(plain_cpu[1:])
    print(f"  {'live.cpu_streamed/run':<44} {proc_cpu / run_cpu:>10.2f} x   this process's CPU: {proc_cpu:.3f} s "
          f"against {run_cpu:.3f} s (the receiver's own aside), {send_cpu:.3f} s of it the sending thread")
    for w in warnings:
        print(f"  warning: {w}")


if __name__ == "__main__":
    main()
