"""The campaign benchmark of ``make bench``: a campaign's fixed and marginal costs, then a 200-point
sweep on local worker processes and on Dask.

Fixed and marginal costs. ``ftclab sweep`` runs in fresh processes (start-up included, as a user
runs it) on sweeps of three sizes, interleaved, several times; the medians are fitted with
``wall = fixed + N × marginal`` (least squares). The marginal cost per point is printed beside
its reference, one point simulated in a warm process divided by the workers (what perfect
parallel execution would cost), the fixed cost and the report (from ``--json``) beside their
targets. ``python -m ftclab.dev.sweepbench --against OTHER/src`` measures another source tree
interleaved with this one (before and after a change).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from ftclab.studies.sweep import load_sweep

ROOT = Path(__file__).resolve().parents[3]

#: Targets of issue 23, item 5: a campaign's fixed cost (start-up included) and its report, s.
FIXED_TARGET = 1.5
REPORT_TARGET = 0.5


def bench_sweep_file(directory: Path, points: int = 200, duration: float = 10.0,
                     only: Sequence[str] = ("inftsmc",), name: str = "bench_sweep.toml") -> Path:
    """The bench's sweep: fault onset of both faults over ``points`` values, ``only`` these
    controllers, metrics only."""
    fault = ROOT / "scenarios" / "fault.toml"
    text = (
        "[sweep]\n"
        'name = "bench"\n'
        f'base = "{fault.as_posix()}"\n'
        f"only = {json.dumps(list(only))}\n"
        'log = "metrics"\n'
        "[set]\n"
        f'"sim.duration" = {duration!r}\n'
        "[zip.onset]\n"
        f'"faults.0.start" = {{linspace = [0.5, {min(5.0, 0.9 * duration)!r}, {points}]}}\n'
        f'"faults.1.start" = {{linspace = [0.5, {min(5.0, 0.9 * duration)!r}, {points}]}}\n'
    )
    p = directory / name
    p.write_text(text)
    return p


def _fit(sizes: Sequence[int], walls: Sequence[float]) -> tuple[float, float]:
    """(fixed, marginal) of the least-squares line wall = fixed + N × marginal."""
    n = len(sizes)
    mx, my = sum(sizes) / n, sum(walls) / n
    sxx = sum((x - mx) ** 2 for x in sizes)
    marginal = sum((x - mx) * (y - my) for x, y in zip(sizes, walls)) / sxx
    return my - marginal * mx, marginal


def campaign_costs(trees: dict[str, Path] | None = None, sizes: Sequence[int] = (2, 12, 32), repeats: int = 3,
                   duration: float = 2.0, only: Sequence[str] = ("inftsmc", "nftsmc"),
                   workers: int | None = None) -> dict[str, dict[str, Any]]:
    """Per source tree (label -> its ``src`` directory; default: this one): the fitted fixed cost (s)
    and marginal cost per point (s), the median report time (s; None where ``--json`` lacks it) and
    the median wall time per size (s) of ``ftclab sweep`` in a fresh process, and the median time from
    launching the smallest sweep to its first point's result (s; None where ``--json`` lacks it).

    The sweeps' points simulate ``duration`` s of scenarios/fault.toml with each of ``only`` (two
    controllers: the report computes paired statistics). Runs are interleaved: each repeat runs
    every size for every tree, in turn, so a change of the machine's load hits all alike.
    """
    import tempfile

    trees = trees or {"this": ROOT / "src"}
    walls: dict[str, dict[int, list[float]]] = {k: {n: [] for n in sizes} for k in trees}
    reports: dict[str, list[float]] = {k: [] for k in trees}
    firsts: dict[str, list[float]] = {k: [] for k in trees}  # launch -> first point's result, s
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        files = {n: bench_sweep_file(tmpd, n, duration, only, name=f"fit_{n}.toml") for n in sizes}
        for r in range(repeats + 1):  # the first round warms the caches (numba's, the OS's) and is dropped
            for n in sizes:
                for label, src in trees.items():
                    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(src), os.environ.get("PYTHONPATH", "")])}
                    cmd = [sys.executable, "-m", "ftclab", "sweep", str(files[n]), "--runs-dir",
                           str(tmpd / "runs" / label), "-q", "--json"]
                    if workers:
                        cmd += ["--workers", str(workers)]
                    t = time.perf_counter()
                    t_launch = time.time()
                    p = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
                    wall = time.perf_counter() - t
                    if p.returncode != 0:
                        raise RuntimeError(f"{label}: ftclab sweep exited {p.returncode}: {p.stderr[-2000:]}")
                    if r == 0:
                        continue
                    walls[label][n].append(wall)
                    out_json = json.loads(p.stdout)
                    rep = out_json.get("report_wall_time")
                    if rep is not None:
                        reports[label].append(float(rep))
                    if n == min(sizes) and out_json.get("first_result_at") is not None:
                        firsts[label].append(float(out_json["first_result_at"]) - t_launch)
    out = {}
    for label in trees:
        med = [statistics.median(walls[label][n]) for n in sizes]
        fixed, marginal = _fit(sizes, med)
        out[label] = {"fixed": fixed, "marginal": marginal, "walls": dict(zip(sizes, med)),
                      "report": statistics.median(reports[label]) if reports[label] else None,
                      "first_result": statistics.median(firsts[label]) if firsts[label] else None}
    return out


def _point_time(sweep_file: Path, index: int = 0) -> float:
    """One point of ``sweep_file`` (every controller) simulated in this warm process, metrics only, s."""
    from ftclab.sim.build import build
    from ftclab.sim.session import simulate_all
    from ftclab.studies.campaign.workers import METRICS_CHUNK

    _, pts = load_sweep(sweep_file)
    p = pts[index]
    for _ in simulate_all(build(p.scenario, p.controllers), chunk_time=METRICS_CHUNK):  # loads the kernel
        pass
    times = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in simulate_all(build(p.scenario, p.controllers), chunk_time=METRICS_CHUNK):
            pass
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def cost_rows(costs: dict[str, dict[str, Any]], single: float, workers: int) -> list[tuple[str, float, str]]:
    """Rows (name, value, unit) of :func:`campaign_costs`, each beside its target or reference."""
    rows: list[tuple[str, float, str]] = []
    for label, c in costs.items():
        pre = "sweep.fresh" if len(costs) == 1 else f"sweep.fresh[{label}]"
        rows.append((f"{pre}.fixed (target <= {FIXED_TARGET} s)", c["fixed"], "s"))
        rows.append((f"{pre}.marginal_per_point (ref {1e3 * single / workers:.1f} ms)", 1e3 * c["marginal"], "ms"))
        rows.append((f"{pre}.report (target <= {REPORT_TARGET} s)",
                     float("nan") if c["report"] is None else c["report"], "s"))
        if c.get("first_result") is not None:  # the start-up's critical path: process launch to a point's result
            rows.append((f"{pre}.first_result_{min(c['walls'])}_points", c["first_result"], "s"))
        for n, w in c["walls"].items():
            rows.append((f"{pre}.wall_{n}_points", w, "s"))
    return rows


def sweep_bench(points: int = 200, workers: int | None = None, dask: bool = True,
                fresh: bool = True) -> list[tuple[str, float, str]]:
    """Rows (name, value, unit) for ``make bench``.

    First (``fresh``) a campaign's costs, from ``ftclab sweep`` in fresh processes on 2, 12 and 32
    points of 2 s (INFTSMC and NFTSMC; :func:`campaign_costs`): ``sweep.fresh.fixed`` (start-up,
    starting the workers, validating, the report, exiting; target ≤ 1.5 s),
    ``sweep.fresh.marginal_per_point`` (beside its reference: one such point simulated in a warm
    process ÷ the workers), ``sweep.fresh.report`` (the table, statistics and summary.md; target
    ≤ 0.5 s) and each size's median wall time. Then a 200-point campaign of scenarios/fault.toml
    (INFTSMC, 10 s each, metrics only) in this process, on local worker processes, then on a
    two-worker LocalCluster:

    - ``sweep.single_run``: one point simulated in a warm process (mean over 5 points), s;
    - ``sweep.local.wall``: the campaign's wall time, as ``ftclab sweep`` spends it: starting the
      workers, validating the points, running them (not writing the report), s;
    - ``sweep.local.efficiency``: points × single_run / (cores × wall), %;
    - ``sweep.local.task_overhead``: worker time not spent in the simulation inside the tasks
      (task − simulation: build, metrics, records), per point, ms;
    - ``sweep.local.report``: writing campaign.parquet and summary.md in this (warm) process, s;
    - the same ``sweep.dask.*`` on a LocalCluster of 2 single-threaded worker processes on 127.0.0.1
      (``sweep.dask.cluster_start``: starting it, not in the wall time; the workers import ftclab
      and load the kernel in the campaign), then ``sweep.dask_warm.*``: a second campaign on the
      same workers (a long-lived cluster).

    (``overhead_per_point``, (wall × workers − Σ simulation) / points, is gone: it spread the fixed
    cost over the points; the fit separates the two.)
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
        if fresh:
            ref = _point_time(bench_sweep_file(tmpd, 1, 2.0, ("inftsmc", "nftsmc"), name="fit_ref.toml"))
            rows += cost_rows(campaign_costs(workers=workers), ref, workers)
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
            rows.append((f"{prefix}.task_overhead", 1e3 * (out.task_time - out.sim_time) / points, "ms"))

        # as `ftclab sweep` does it: start the workers, validate the points, run them
        t = time.perf_counter()
        prestart_workers()
        sw, pts = load_sweep(sweep_file)
        out = run_campaign(sw, pts, tmpd / "local", workers=workers, reporter=Reporter())
        figures("sweep.local", out, workers, time.perf_counter() - t - out.report_wall)
        rows.append(("sweep.local.report", out.report_wall, "s"))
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


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ftclab.dev.sweepbench [--against SRC] [--repeats N]``: the fresh-process costs of this
    tree (and of another source tree, interleaved), one row per figure."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m ftclab.dev.sweepbench", description=main.__doc__)
    ap.add_argument("--against", metavar="SRC", help="another tree's src directory (e.g. a checkout before a change)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    import tempfile

    workers = os.cpu_count() or 1
    trees = {"this": ROOT / "src"}
    if args.against:
        trees = {"other": Path(args.against).resolve(), **trees}
    with tempfile.TemporaryDirectory() as tmp:
        ref = _point_time(bench_sweep_file(Path(tmp), 1, 2.0, ("inftsmc", "nftsmc"), name="fit_ref.toml"))
    print(f"one point (INFTSMC + NFTSMC, 2 s) in a warm process: {1e3 * ref:.1f} ms; {workers} workers")
    for name, value, unit in cost_rows(campaign_costs(trees, repeats=args.repeats, workers=workers), ref, workers):
        print(f"  {name:<58} {value:>10.3f} {unit}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
