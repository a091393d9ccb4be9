"""What the per-channel digests cost and save: ``python -m ftclab.dev.rerunbench``.

On one run of ``scenarios/fault.toml`` (3 controllers × 10 s at 1 kHz), made in a temporary runs
directory, it prints:

- the cost of computing the digests while the run writes its log (every block hashed as
  :func:`ftclab.store.runner.execute` does), against the run's wall time;
- the time of ``--verify``'s comparison with digests (the original's log decoded once, the rerun's
  not) and without (both logs decoded and compared array by array), on the run and its rerun;
- the time to export N copies of the run as a CSV and a Parquet table.

Best of 5 for each timing; no assertion (a benchmark prints, the tests check).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

from ftclab.sim import signals as sg

ROOT = Path(__file__).resolve().parents[3]
FAULT = ROOT / "scenarios" / "fault.toml"
COPIES = 200


def _best(fn: Callable[[], Any], n: int = 5) -> float:
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    from ftclab.store import runstore as rs
    from ftclab.store.digest import ChannelDigests
    from ftclab.store.mcaplog import read_log
    from ftclab.store.reader import list_runs
    from ftclab.store.resolve import resolve_run
    from ftclab.store.rerun import plan_rerun, verify
    from ftclab.store.runner import execute, plan_run
    from ftclab.views.export import export_table

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "runs"
        execute(plan_run(FAULT), root)  # warm: the kernel loaded, the caches filled
        first = execute(plan_run(FAULT), root)
        wall = float(first.manifest["wall_time"])
        log = read_log(first.run_dir / rs.SIGNALS_FILE)
        steps = sum(v[sg.T.name].size for v in log.controllers.values())
        nbytes = sum(a.nbytes for v in log.controllers.values() for a in v.values())

        def digest_all() -> None:
            d = ChannelDigests(list(log.controllers))
            for label, sig in log.controllers.items():
                t = sig[sg.T.name]
                rest = {k: v for k, v in sig.items() if k not in (sg.T.name, sg.FAULTS_ACTIVE.name)}
                for i0 in range(0, t.size, 100):  # the blocks of 100 steps a run hands over
                    d.update(label, t[i0:i0 + 100], {k: v[i0:i0 + 100] for k, v in rest.items()},
                             sig[sg.FAULTS_ACTIVE.name][i0:i0 + 100] if sg.FAULTS_ACTIVE.name in sig else None)
            d.result()

        t_digest = _best(digest_all)
        print(f"run: {FAULT.name}, {len(log.controllers)} controllers, {steps} logged steps, "
              f"{nbytes / 1e6:.2f} MB of arrays; run wall time {wall:.3f} s")
        print(f"digests while writing: {1e3 * t_digest:.1f} ms ({100 * t_digest / wall:.2f} % of the run)")

        original = resolve_run(str(first.run_dir), root).load()
        again = execute(plan_rerun(original), root, extra={"rerun_of": original.run_id})

        def with_digests() -> None:
            a = resolve_run(str(first.run_dir), root).load()
            b = resolve_run(str(again.run_dir), root).load()
            assert verify(a, b).exact

        def without() -> None:
            a = resolve_run(str(first.run_dir), root).load()
            b = resolve_run(str(again.run_dir), root).load()
            a.info.manifest.pop("digests")
            b.info.manifest.pop("digests")
            assert verify(a, b).exact

        t_with, t_without = _best(with_digests), _best(without)
        print(f"verify: {1e3 * t_with:.1f} ms with digests (one log decoded), {1e3 * t_without:.1f} ms "
              f"without (both decoded and compared)")

        for i in range(COPIES):
            shutil.copytree(first.run_dir, root / f"{first.run_id[:-4]}{i:04x}")
        runs = [run.load() for run in list_runs(root)]
        for fmt in ("csv", "parquet"):
            t = _best(lambda: export_table(runs, Path(tmp) / f"t.{fmt}", fmt), n=3)
            print(f"export {len(runs)} runs ({3 * len(runs)} rows) as {fmt}: {1e3 * t:.0f} ms")
        t_read = _best(lambda: [run.load() for run in list_runs(root)], n=3)
        print(f"(reading those {len(runs)} runs: {1e3 * t_read:.0f} ms)")


if __name__ == "__main__":
    main()
