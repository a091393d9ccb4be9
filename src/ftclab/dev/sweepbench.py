"""The campaign benchmark of ``make bench``: a 200-point sweep on local worker processes, then on Dask."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from ftclab.studies.sweep import load_sweep

ROOT = Path(__file__).resolve().parents[3]


def bench_sweep_file(directory: Path, points: int = 200, duration: float = 10.0) -> Path:
    """The bench's sweep: fault onset of both faults over ``points`` values, INFTSMC only, metrics only."""
    fault = ROOT / "scenarios" / "fault.toml"
    text = (
        "[sweep]\n"
        'name = "bench"\n'
        f'base = "{fault.as_posix()}"\n'
        'only = ["inftsmc"]\n'
        'log = "metrics"\n'
        "[set]\n"
        f'"sim.duration" = {duration!r}\n'
        "[zip.onset]\n"
        f'"faults.0.start" = {{linspace = [0.5, 5.0, {points}]}}\n'
        f'"faults.1.start" = {{linspace = [0.5, 5.0, {points}]}}\n'
    )
    p = directory / "bench_sweep.toml"
    p.write_text(text)
    return p


def sweep_bench(points: int = 200, workers: int | None = None, dask: bool = True) -> list[tuple[str, float, str]]:
    """Rows (name, value, unit) for ``make bench``: a 200-point campaign of scenarios/fault.toml
    (INFTSMC, 10 s each, metrics only) on local worker processes, then on a two-worker LocalCluster.

    - ``sweep.single_run``: one point simulated in a warm process (mean over 5 points), s;
    - ``sweep.local.wall``: the campaign's wall time, as ``ftclab sweep`` spends it: starting the
      workers, validating the points, running them (not writing the report), s;
    - ``sweep.local.efficiency``: points × single_run / (cores × wall), %;
    - ``sweep.local.overhead_per_point``: worker time not spent in the simulation, per point
      ((wall × workers − Σ simulation) / points: start-up, dispatch, build, metrics, records, idle tail), ms;
    - ``sweep.local.task_overhead``: the same inside the tasks only (task − simulation), ms;
    - ``sweep.report``: writing campaign.parquet, summary.md and the plots, s;
    - the same ``sweep.dask.*`` on a LocalCluster of 2 single-threaded worker processes on 127.0.0.1
      (``sweep.dask.cluster_start``: starting it, not in the wall time; the workers import ftclab
      and load the kernel in the campaign), then ``sweep.dask_warm.*``: a second campaign on the
      same workers (a long-lived cluster).
    """
    import tempfile

    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.studies.campaign.run import Reporter, run_campaign
    from ftclab.studies.campaign.backends import prestart_workers
    from ftclab.studies.campaign.workers import METRICS_CHUNK

    cores = os.cpu_count() or 1
    workers = workers or cores
    rows: list[tuple[str, float, str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        sweep_file = bench_sweep_file(tmpd, points)
        sw, pts = load_sweep(sweep_file)
        # single-run time, warm, in this process (kernel loaded by the first call)
        specs0 = build(pts[0].scenario, pts[0].controllers)
        simulate(specs0[0])
        sample = [pts[int(i)] for i in (0, points // 4, points // 2, 3 * points // 4, points - 1)]
        times = []
        for p in sample:
            spec = build(p.scenario, p.controllers)[0]
            t = time.perf_counter()
            simulate(spec, chunk_time=METRICS_CHUNK)
            times.append(time.perf_counter() - t)
        single = sum(times) / len(times)
        rows.append(("sweep.single_run", single, "s"))

        def figures(prefix: str, out: Any, n_workers: int, wall: float) -> None:
            rows.append((f"{prefix}.wall", wall, "s"))
            rows.append((f"{prefix}.efficiency", 100.0 * points * single / (n_workers * wall), "%"))
            rows.append((f"{prefix}.overhead_per_point", 1e3 * (wall * n_workers - out.sim_time) / points, "ms"))
            rows.append((f"{prefix}.task_overhead", 1e3 * (out.task_time - out.sim_time) / points, "ms"))

        # as `ftclab sweep` does it: start the workers, validate the points, run them
        t = time.perf_counter()
        prestart_workers()
        sw, pts = load_sweep(sweep_file)
        out = run_campaign(sw, pts, tmpd / "local", workers=workers, reporter=Reporter())
        figures("sweep.local", out, workers, time.perf_counter() - t - out.report_wall)
        rows.append(("sweep.report", out.report_wall, "s"))
        if dask:
            try:
                from distributed import LocalCluster
            except ImportError:
                rows.append(("sweep.dask (not installed)", float("nan"), ""))
                return rows
            t = time.perf_counter()
            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address=None) as cluster:
                rows.append(("sweep.dask.cluster_start", time.perf_counter() - t, "s"))
                for prefix in ("sweep.dask", "sweep.dask_warm"):  # fresh workers, then the same ones again
                    t = time.perf_counter()
                    sw, pts = load_sweep(sweep_file)
                    out = run_campaign(sw, pts, tmpd / prefix, scheduler=cluster.scheduler_address,
                                       reporter=Reporter())
                    figures(prefix, out, 2, time.perf_counter() - t - out.report_wall)
    return rows
