"""The run-store benchmark: ``ftclab runs`` queries and the index rebuild with 10,000 runs.

    python -m ftclab.dev.storebench [--runs 10000] [--keep DIR]

How the runs are made: one real run (``scenarios/fault.toml``, 0.2 s, every controller) is
simulated into a temporary runs directory; its small files are then copied 10,000 times with
varied values: ``controllers.inftsmc.zeta``, ``beta``, ``sim.mode`` and the fault onset in
scenario.toml (rewritten through tomli_w, the manifest's scenario hash recomputed, so every run
checks as complete, not modified), every metric of metrics.json scaled by a per-run factor (its
checksum recomputed), the start time one second apart, a name on every 10th run and tags on every
3rd; the run ids are ``<time>-fault-<hex>``. A tenth of the runs are the runs of 4 campaigns
(``runs/<campaign>/<run_id>/``, each with a campaign.json). signals.mcap is not copied: each run
gets a 16-byte MCAP (the magic, twice: the footer check passes) and the manifest records that size.
Each run then gets its record (record.json), as a run writes it when it ends; ``--no-records``
makes runs of an older ftclab instead, which the index reads from their files.

Prints the wall and CPU time (s; CPU: user + system of this process and its children, which a
busy machine inflates much less than wall time): the generation; the index rebuild from scratch in-process; ``ftclab runs --where ...
--limit 20`` as a subprocess with the index missing (cold: rebuild included) and warm (median of
5, Python's start-up included), the same after one run was tagged (one run read again), the
in-process query alone; and a bare ``ftclab --version`` for the start-up share.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[3]
MAGIC = b"\x89MCAP0\r\n"
QUERY = 'metrics.inftsmc.rmse_late < 0.3 and scenario.sim.mode == "continuous" and not (tags has "slow")'


def make_seed_run(root: Path) -> Path:
    """One real, short run of scenarios/fault.toml into ``root`` (the template of the others)."""
    from ftclab.store.runner import execute, plan_run

    plan = plan_run(ROOT / "scenarios" / "fault.toml", overrides=["sim.duration=0.2"])
    return execute(plan, root, argv=["ftclab", "run", "scenarios/fault.toml", "--set", "sim.duration=0.2"]).run_dir


def _scaled(x: object, f: float) -> object:
    if isinstance(x, float):
        return x * f
    if isinstance(x, list):
        return [_scaled(v, f) for v in x]
    if isinstance(x, dict):
        return {k: _scaled(v, f) for k, v in x.items()}
    return x


def generate(root: Path, seed_run: Path, n: int, *, campaigns: int = 4, rng: random.Random | None = None,
             records: bool = True) -> None:
    """``n`` synthetic runs under ``root`` made from ``seed_run``'s small files (see the module's doc);
    ``records``: each with its record, as a run writes it when it ends (without: runs of an older ftclab)."""
    import tomli_w

    from ftclab.store import runstore as rs
    from ftclab.store.annotations import Annotations, annotations_text
    from ftclab.store.index import run_values

    rng = rng or random.Random(13)
    scenario = tomllib.loads((seed_run / rs.SCENARIO_FILE).read_text())
    manifest = json.loads((seed_run / rs.MANIFEST_FILE).read_text())
    metrics = json.loads((seed_run / rs.METRICS_FILE).read_text())
    camp_dirs = []
    t0 = time.mktime((2026, 1, 1, 0, 0, 0, 0, 0, -1))
    for c in range(campaigns):
        cid = rs.new_run_id(f"camp{c}", t0 - 86400 + c)
        d = root / cid
        d.mkdir(parents=True)
        (d / "campaign.json").write_text(json.dumps({"format": 1, "kind": "ftclab-campaign", "campaign_id": cid,
                                                     "name": f"camp{c}", "points": n // 10 // campaigns,
                                                     "status": "complete", "log": "full"}))
        camp_dirs.append(d)
    for i in range(n):
        when = t0 + i
        run_id = rs.new_run_id("fault", when)
        parent = camp_dirs[(i // 10) % campaigns] if campaigns and i % 10 == 0 else root
        d = parent / run_id
        d.mkdir(parents=True)
        sc = json.loads(json.dumps(scenario))
        sc["controllers"]["inftsmc"]["zeta"] = round(rng.uniform(50, 300), 3)
        sc["controllers"]["inftsmc"]["beta"] = round(rng.uniform(10, 100), 3)
        sc["sim"]["mode"] = "sampled" if i % 4 == 0 else "continuous"
        for f in sc.get("faults") or []:
            f["start"] = round(rng.uniform(0.5, 5.0), 3)
        text = tomli_w.dumps(sc).encode()
        (d / rs.SCENARIO_FILE).write_bytes(text)
        met = _scaled(metrics, rng.uniform(0.5, 1.5))
        mbytes = rs.json_bytes(met)
        (d / rs.METRICS_FILE).write_bytes(mbytes)
        (d / rs.SIGNALS_FILE).write_bytes(MAGIC + MAGIC)
        m = dict(manifest)
        m["run_id"] = run_id
        m["scenario"] = {**manifest["scenario"], "hash": rs.sha256_bytes(text),
                         "overrides": [f"controllers.inftsmc.zeta={sc['controllers']['inftsmc']['zeta']}"]}
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(when))
        m["started_at"] = f"{stamp}.000000+00:00"
        m["files"] = {rs.SCENARIO_FILE: len(text), rs.SIGNALS_FILE: 2 * len(MAGIC)}
        m["checksums"] = {rs.METRICS_FILE: rs.sha256_bytes(mbytes)}
        mb = rs.json_bytes(m)
        (d / rs.MANIFEST_FILE).write_bytes(mb)
        if records:  # the values from the bytes written, as the run's end makes them (store.runner)
            rs.write_record(d, run_values(run_id, json.loads(mb), sc, json.loads(mbytes)), mb)
        if i % 10 == 0 or i % 3 == 0:
            a = Annotations(name=f"run{i}" if i % 10 == 0 else None,
                            tags=["bench"] + (["slow"] if i % 9 == 0 else []) if i % 3 == 0 else [])
            (d / "annotations.toml").write_text(annotations_text(a))


CPU: list[float] = []  # the CPU time (user + system) of each _cli call, s


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _cli(args: list[str], root: Path) -> float:
    """Wall time of one ``ftclab`` process (its CPU time is appended to :data:`CPU`)."""
    env = dict(os.environ, FTCLAB_RUNS_DIR=str(root), COLUMNS="160")
    env["PYTHONPATH"] = str(ROOT / "src") + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    c = _children_cpu()
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "ftclab", *args], env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    CPU.append(_children_cpu() - c)
    if p.returncode != 0:
        raise SystemExit(f"ftclab {' '.join(args)} failed: {p.stderr.strip()}")
    return dt


def _timed(fn: Callable[[], object]) -> tuple[float, float]:
    """(wall, CPU of this process and its children) of ``fn()``, s."""
    c0 = time.process_time() + _children_cpu()
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t, time.process_time() + _children_cpu() - c0


def _median_cli(args: list[str], root: Path, n: int = 5) -> tuple[float, float]:
    walls = [_cli(args, root) for _ in range(n)]
    return statistics.median(walls), statistics.median(CPU[-n:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ftclab.dev.storebench", description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--keep", metavar="DIR", help="Make the runs in DIR (kept) instead of a temporary directory.")
    ap.add_argument("--no-records", action="store_true",
                    help="Runs without their record (as an older ftclab wrote them): the index reads their files.")
    args = ap.parse_args(argv)
    from ftclab.store.index import INDEX_FILE, open_index, select_runs

    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="ftclab-storebench-"))
    root = base / "runs"
    try:
        seed_root = base / "seed"
        seed_run = make_seed_run(seed_root)
        rows = [("generate" + (" (no records)" if args.no_records else ""),
                 _timed(lambda: generate(root, seed_run, args.runs, records=not args.no_records)))]
        rows.append(("index rebuild from scratch, in-process (target <= 5 s)",
                     _timed(lambda: open_index(root, rebuild=True).close())))
        query = ["runs", "--where", QUERY, "--limit", "20"]
        (root / INDEX_FILE).unlink()
        rows.append(("ftclab runs --where ... --limit 20, no index (cold)", (_cli(query, root), CPU[-1])))
        rows.append(("ftclab runs --where ... --limit 20, warm, median of 5 (target <= 0.5 s)",
                     _median_cli(query, root)))
        sort = ["runs", "--where", QUERY, "--sort", "metrics.inftsmc.rmse:desc", "--limit", "20"]
        rows.append(("ftclab runs --where ... --sort ... --limit 20, warm (median of 5)", _median_cli(sort, root)))
        target = next(p for p in sorted(root.iterdir()) if p.is_dir() and (p / "manifest.json").exists())
        _cli(["tag", target.name, "+touched"], root)
        rows.append(("ftclab runs --where ... --limit 20 after one tag (1 run re-read)", (_cli(query, root), CPU[-1])))
        found: list[int] = []

        def query_alone() -> None:
            with open_index(root) as idx:
                found[:] = [len(select_runs(idx, where=QUERY, limit=20)), len(idx.entries)]

        query_alone()
        rows.append(("in-process: open the index and query (warm)", _timed(query_alone)))
        n, total = found
        rows.append(("ftclab --version (start-up alone, median of 5)", _median_cli(["--version"], root)))
        size = (root / INDEX_FILE).stat().st_size
        print(f"store bench: {total} runs ({args.runs} made; a tenth in 4 campaigns) in {root}")
        print(f"  {'':<72} {'wall':>8}   {'CPU':>8}")
        for name, (wall, cpu) in rows:
            print(f"  {name:<72} {wall:8.3f} s {cpu:8.3f} s")
        print(f"  {'index size':<72} {size / 1e6:8.1f} MB; the query showed {n} of {total} runs")
        print(f"  (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs: wall times grow with it, "
              "CPU times much less)")
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
