"""What streaming a run to Rerun costs: ``python -m ftclab.dev.livebench``.

One run of ``scenarios/fault.toml`` (3 controllers x 10 s at 1 kHz) stored by
:func:`ftclab.store.runner.execute`, alone and streamed as it simulates (``ftclab run --connect``:
:class:`ftclab.views.live.LiveRun` as the run's ``on_logged``) to a real receiver,
``rerun --port P --save out.rrd`` (the venv's ``rerun``, as a viewer would take it). The two are
interleaved in one process (the machine is shared: medians of :data:`REPEATS` pairs, after one warm-up
of each), the streamed time includes connecting and waiting for the receiver to take the last rows.
Prints both, their ratio and issue 22's target (a streamed run <= 1.3x the run), and the same ratio of
this process's CPU time (less noisy on a shared machine, where the wall time mostly measures the others'
load; the receiver's CPU is not in it). Then what bounds the streamed time: the run's end (from the last
rows landing to the viewer having them: the sender's last block and the flush) and the receiver's CPU per
streamed run (from /proc, Linux). No assertion.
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


def _tree_cpu(pid: int) -> float | None:
    """CPU time (user + system) of process ``pid`` and its descendants, s; None without Linux's /proc."""
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    total, todo = 0.0, [pid]
    try:
        while todo:
            p = todo.pop()
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime (fields 14, 15 of stat)
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
    except (OSError, ValueError, IndexError):
        return None
    return total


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
            ends: list[float] = []  # per streamed run: from the run's end to the viewer having its rows, s
            received: list[float | None] = []  # per streamed run: the receiver's CPU, s

            plain_cpu: list[float] = []

            def plain() -> float:
                t, c = time.perf_counter(), time.process_time()
                execute(plan_run(FAULT), root)
                plain_cpu.append(time.process_time() - c)
                return time.perf_counter() - t

            def streamed() -> float:
                r = _tree_cpu(proc.pid)
                t, c = time.perf_counter(), time.process_time()
                plan = plan_run(FAULT)
                live = LiveRun(connect_target(url), plan, warnings.append)
                try:
                    execute(plan, root, on_logged=live.on_chunk)
                finally:
                    e = time.perf_counter()
                    live.close()
                end = time.perf_counter()
                cpu.append((time.process_time() - c, live.send_cpu))
                ends.append(end - e)
                r1 = _tree_cpu(proc.pid)
                received.append(None if r is None or r1 is None else r1 - r)
                return end - t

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
    print(f"  {'live.streamed_end':<44} {statistics.median(ends[1:]):>10.3f} s   from the run's end to the "
          "receiver having its rows (the last block, the flush)")
    got = [x for x in received[1:] if x is not None]
    if got:
        print(f"  {'live.receiver_cpu':<44} {statistics.median(got):>10.3f} s   the receiver's CPU per streamed run "
              "(on the same cores)")
    else:
        print(f"  {'live.receiver_cpu':<44} {'n/a':>10}     (no /proc to read it from)")
    for w in warnings:
        print(f"  warning: {w}")


if __name__ == "__main__":
    main()
