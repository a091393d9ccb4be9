"""Running a campaign: the points of a sweep on worker processes or a Dask cluster, stored for resume.

Layout of a campaign directory, ``runs/<campaign_id>/`` (the id: ``<date>-<time>-<name>-<4 hex>``)::

    campaign.json        the campaign's manifest: sweep file and hash, axes, controllers, counts,
                         status, one entry per session (executor, times), versions, git
    sweep.toml           the sweep file as given
    base.toml            the base scenario with --set and [set] applied (before the axes)
    points.jsonl         one JSON line per finished point: hash, overrides, status, metrics, run id,
                         simulation and task times (append-only: the record --resume reads)
    campaign.parquet     one row per point × controller (campaign.csv without pyarrow)
    summary.md           paired statistics against the reference controller, tables by axis
    plots/<axis>.png     the summary metrics against each axis
    <run_id>/            log = "full": an ordinary tracked run per point (ftclab.store.runner); list them
                         with  ftclab runs --runs-dir runs/<campaign_id>

A campaign directory has no ``manifest.json``, so ``ftclab runs`` does not list it as a run.

Execution. Points are grouped in batches of about 10^5 RK4 steps (one 10 s point of the paper's
arm; short points are batched so that dispatch stays negligible) and at most two batches per
worker are in flight. Local workers are persistent ``spawn`` processes (not ``fork``: numba and
threads) that import the numeric stack and load the cached kernel once, in their initializer, on
the campaign's first point; they ignore SIGINT (the parent handles it). With a scheduler address
the same batch function runs on a Dask distributed cluster; its workers must have ftclab installed
and, for ``log = "full"``, see the runs directory at the same path (a shared file system).
Simulations are deterministic, so both give bit-identical metrics.

Resume. Every finished point is appended to ``points.jsonl`` as it arrives (and, with full logs,
is a committed run whose manifest holds its scenario hash), so an interrupted campaign (Ctrl-C,
SIGTERM, a killed process) continues with ``--resume`` where it stopped: a point whose hash is
recorded as complete is not run again. Failed points (an internal error in a point) are retried.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ftclab.store import runstore as rs
from ftclab.store.provenance import environment, git_state
from ftclab.errors import FtclabError, RunError

CAMPAIGN_FILE = "campaign.json"
POINTS_FILE = "points.jsonl"
SWEEP_COPY = "sweep.toml"
BASE_COPY = "base.toml"
TABLE_PARQUET = "campaign.parquet"
TABLE_CSV = "campaign.csv"
SUMMARY_FILE = "summary.md"
PLOTS_DIR = "plots"
LOCK_FILE = ".lock"
CAMPAIGN_FORMAT = 1

#: Simulated seconds between two polls of the stop flag in metrics-only points.
METRICS_CHUNK = 1.0
#: RK4 steps (× controllers) per batch: one 10 s point of the paper's arm at h = 1e-4 s.
BATCH_STEPS = 100_000


# ----------------------------------------------------------------------------- finding campaigns


def is_campaign(path: Path) -> bool:
    return (path / CAMPAIGN_FILE).is_file()


def list_campaigns(root: Path) -> list[Path]:
    """Campaign directories under ``root``, oldest first (by id: ids start with the time)."""
    if not root.is_dir():
        return []
    return sorted((Path(e.path) for e in os.scandir(root) if e.is_dir() and not e.name.startswith(".")
                   and (Path(e.path) / CAMPAIGN_FILE).is_file()), key=lambda p: p.name)


def find_campaign(spec: str, root: Path, *, latest: bool = False) -> Path | None:
    """The campaign directory ``spec`` names, else None (never raises).

    ``spec``: a path to a campaign directory, a campaign id in ``root``, or a unique prefix of one
    that is no run's prefix (runs win: ``ftclab compare`` asks this first, then falls back to runs);
    with ``latest``, also 'latest' (the newest campaign). 'campaign:latest' always works.
    """
    text = spec.strip()
    if not text:
        return None
    p = Path(text)
    if p.is_dir() and is_campaign(p):
        return p
    if text == "campaign:latest" or (latest and text == "latest"):
        found = list_campaigns(root)
        return found[-1] if found else None
    if os.sep in text or text.startswith("."):
        return None
    if (root / text).is_dir() and is_campaign(root / text):
        return root / text
    matches = [c for c in list_campaigns(root) if c.name.startswith(text)]
    if len(matches) != 1:
        return None
    if any(r.run_id.startswith(text) for r in rs.list_runs(root)):
        return None
    return matches[0]


def resolve_campaign(spec: str, root: Path) -> Path:
    """Like :func:`find_campaign` (with 'latest') but raises a one-line RunError saying what is wrong."""
    found = find_campaign(spec, root, latest=True)
    if found is not None:
        return found
    p = Path(spec)
    if p.is_dir():
        raise RunError(f"is not a campaign directory (no {CAMPAIGN_FILE})", file=spec)
    if os.sep in spec or spec.startswith("."):
        raise RunError("no such campaign directory", file=spec)
    camps = list_campaigns(root)
    matches = [c.name for c in camps if c.name.startswith(spec)]
    if len(matches) > 1:
        raise RunError(f"ambiguous: {len(matches)} campaigns start with it: {', '.join(matches[:5])}", run=spec)
    if not camps:
        raise RunError(f"no campaigns in {root}/ (start one with: ftclab sweep SWEEP.toml)", run=spec)
    import difflib

    near = difflib.get_close_matches(spec, [c.name for c in camps], n=3, cutoff=0.5)
    hint = f" (did you mean {', '.join(near)}?)" if near else f"; campaigns: {', '.join(c.name for c in camps[-5:])}"
    raise RunError(f"no such campaign in {root}/{hint}", run=spec)


# ----------------------------------------------------------------------------- progress


class Reporter:
    """Progress of a campaign; the methods are no-ops here."""

    def started(self, campaign_id: str, cdir: Path, total: int, todo: int, skipped: int, executor: str) -> None: ...

    def point_done(self, ok: bool) -> None: ...

    def notice(self, text: str) -> None: ...

    def close(self) -> None: ...


class _BarReporter(Reporter):
    """A rich progress bar on stderr: done / failed / remaining, elapsed and ETA."""

    def __init__(self) -> None:
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        self.console = Console(file=sys.stderr, highlight=False)
        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(bar_width=30), MofNCompleteColumn(),
            TextColumn("[green]done {task.fields[done]}[/] · [red]failed {task.fields[failed]}[/] · "
                       "remaining {task.fields[remaining]}"),
            TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
            console=self.console, transient=False,
        )
        self.task: Any = None
        self.done = self.failed = self.total = 0

    def started(self, campaign_id: str, cdir: Path, total: int, todo: int, skipped: int, executor: str) -> None:
        self.total = todo
        self.console.print(f"[dim]campaign[/] [bold cyan]{campaign_id}[/]: {total} points, {todo} to run"
                           + (f", {skipped} done before" if skipped else "") + f", on {executor}")
        self.task = self.progress.add_task(campaign_id.split("-", 2)[-1].rsplit("-", 1)[0], total=todo, done=0,
                                           failed=0, remaining=todo)
        self.progress.start()

    def point_done(self, ok: bool) -> None:
        if ok:
            self.done += 1
        else:
            self.failed += 1
        self.progress.update(self.task, advance=1, done=self.done, failed=self.failed,
                             remaining=self.total - self.done - self.failed)

    def notice(self, text: str) -> None:
        from rich.markup import escape

        self.console.print(f"[yellow]{escape(text)}[/]")

    def close(self) -> None:
        self.progress.stop()


class _LineReporter(Reporter):
    """Plain lines on stderr when it is not a terminal (logs, CI)."""

    every = 5.0

    def __init__(self) -> None:
        self.done = self.failed = self.total = 0
        self.t0 = self.last = time.monotonic()

    def _out(self, text: str) -> None:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def started(self, campaign_id: str, cdir: Path, total: int, todo: int, skipped: int, executor: str) -> None:
        self.total = todo
        self.t0 = self.last = time.monotonic()
        self._out(f"ftclab: campaign {campaign_id}: {total} points, {todo} to run"
                  + (f", {skipped} done before" if skipped else "") + f", on {executor}")

    def point_done(self, ok: bool) -> None:
        if ok:
            self.done += 1
        else:
            self.failed += 1
        now = time.monotonic()
        n = self.done + self.failed
        if now - self.last >= self.every or n == self.total:
            self.last = now
            rate = n / max(now - self.t0, 1e-9)
            eta = (self.total - n) / rate if rate > 0 else float("nan")
            self._out(f"  {n}/{self.total}: done {self.done}, failed {self.failed}, remaining {self.total - n}, "
                      f"elapsed {now - self.t0:.0f} s, eta {eta:.0f} s")

    def notice(self, text: str) -> None:
        self._out(f"ftclab: {text}")


def make_reporter(quiet: bool) -> Reporter:
    if quiet:
        return Reporter()
    try:
        tty = sys.stderr.isatty()
    except (AttributeError, ValueError):
        tty = False
    if tty and os.environ.get("TERM") != "dumb":
        return _BarReporter()
    return _LineReporter()


# ----------------------------------------------------------------------------- the worker side


@dataclass
class WorkerContext:
    """What every task of a campaign shares (small: sent with each batch)."""

    log: str  # "full" | "metrics"
    root: str  # the campaign directory (full logs: the runs are written there)
    base_file: str
    argv: list[str]
    git: dict[str, Any] | None


class _FixedGit:
    """Plan.git for runs made by a campaign: the git state probed once by the parent."""

    def __init__(self, info: dict[str, Any] | None) -> None:
        self.info = info or {}

    def get(self) -> dict[str, Any]:
        return self.info


_STOP: Any = None  # the local pool's stop event (a multiprocessing Event), None on Dask
_READY = False


def _stop_requested() -> bool:
    return _STOP is not None and _STOP.is_set()


def _prepare(warm: Any = None, full: bool = False) -> None:
    """Import the numeric stack and load the kernel (once per process)."""
    global _READY
    import dataclasses
    import gc

    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.sim.metrics import result_metrics  # noqa: F401

    if full:
        import ftclab.store.mcaplog  # noqa: F401
        import ftclab.store.runner  # noqa: F401
    if not _READY and warm is not None:
        scenario, ctrls = warm
        for spec in build(scenario, ctrls)[:1]:
            simulate(dataclasses.replace(spec, n_steps=min(spec.n_steps, 10)))
        gc.freeze()  # the imported modules are not garbage: later collections skip them
    _READY = True


_INIT: dict[str, float] = {}


def _init_worker(stop_event: Any, warm: Any, full: bool) -> None:
    """Initializer of the local pool's processes."""
    global _STOP
    _INIT["t0"] = time.time()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the campaign
    _STOP = stop_event
    _prepare(warm, full)
    _INIT["t1"] = time.time()


def _warm_dask(warm: Any, full: bool) -> int:
    _prepare(warm, full)
    return os.getpid()


def _run_batch(ctx: WorkerContext, batch: list[tuple]) -> list[dict[str, Any]]:
    """Run a batch of points; one result per point (never raises for a point's own failure)."""
    _prepare(None, ctx.log == "full")
    out: list[dict[str, Any]] = []
    if _INIT.get("t0") and not _INIT.get("sent"):
        _INIT["sent"] = 1.0
        out_init = {"init": [_INIT["t0"], _INIT["t1"], time.time()]}
    else:
        out_init = None
    for task in batch:
        t0 = time.perf_counter()
        index, hash_ = task[0], task[1]
        try:
            if _stop_requested():
                res = {"status": "interrupted"}
            elif ctx.log == "full":
                res = _run_full(ctx, task)
            else:
                res = _run_metrics(task)
        except FtclabError as err:
            res = {"status": "failed", "error": str(err)}
        except Exception as err:  # an internal error of this point: record it, go on
            res = {"status": "failed", "error": f"{type(err).__name__}: {err}"}
        res.update(index=index, hash=hash_, task_time=time.perf_counter() - t0, pid=os.getpid(),
                   t_end=time.time())
        if out_init:
            res.update(out_init)
            out_init = None
        out.append(res)
    return out


def _run_metrics(task: tuple) -> dict[str, Any]:
    from ftclab.sim.build import build
    from ftclab.sim.session import simulate_all

    _, _, scenario, ctrls, _, _ = task
    metrics: dict[str, Any] = {}
    sim = 0.0
    for out in simulate_all(build(scenario, ctrls), chunk_time=METRICS_CHUNK,
                            should_stop=_stop_requested if _STOP is not None else None):
        if out.result is None or out.result.status == "interrupted":
            return {"status": "interrupted"}
        metrics[out.label] = out.metrics
        sim += out.result.wall_time
    return {"status": "complete", "metrics": metrics, "sim_time": sim, "run_id": None}


def _run_full(ctx: WorkerContext, task: tuple) -> dict[str, Any]:
    from ftclab.store.runner import Plan, execute

    _, hash_, scenario, ctrls, text, overrides = task
    from ftclab.sim.scenario import resolved_dict

    plan = Plan(path=ctx.base_file, scenario=scenario, controllers=ctrls, resolved=resolved_dict(scenario, ctrls),
                resolved_toml=text, scenario_hash=hash_, overrides=list(overrides), only=[],
                git=_FixedGit(ctx.git))  # type: ignore[arg-type]
    outcome = execute(plan, Path(ctx.root), should_stop=_stop_requested, argv=ctx.argv)
    sim = sum(float(v.get("wall_time") or 0.0) for v in outcome.manifest["controllers"].values())
    if outcome.status != "complete":
        return {"status": "interrupted", "run_id": outcome.run_id}
    return {"status": "complete", "metrics": outcome.metrics, "sim_time": sim, "run_id": outcome.run_id}


# ----------------------------------------------------------------------------- executors


def _mp_context() -> Any:
    """forkserver (preloading ftclab.studies.preload: the numeric stack and the kernel), else spawn."""
    import multiprocessing as mp

    if os.environ.get("FTCLAB_SWEEP_START") != "spawn" and "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["ftclab.studies.preload"])
        return ctx
    return mp.get_context("spawn")


def prestart_workers() -> None:
    """Start the forkserver now (it preloads the kernel while the caller validates the points)."""
    ctx = _mp_context()
    if ctx.get_start_method() == "forkserver":
        try:
            from multiprocessing import forkserver

            forkserver.ensure_running()
        except (OSError, ValueError):  # pragma: no cover - the pool will start it
            pass


class _LocalBackend:
    """Persistent worker processes (concurrent.futures), the kernel loaded once.

    They are forked by a forkserver that preloaded the numeric stack and the kernel (a fresh
    single-threaded process: safe to fork with numba), or spawned where there is no forkserver
    (then the initializer loads them). Either way no worker is forked from this process.
    """

    def __init__(self, workers: int, warm: Any, full: bool) -> None:
        from concurrent.futures import ProcessPoolExecutor

        ctx = _mp_context()
        self.stop_event = ctx.Event()
        self.workers = workers
        self.label = f"{workers} local worker process{'es' if workers > 1 else ''}"
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                        initargs=(self.stop_event, warm, full))

    def submit(self, ctx: WorkerContext, batch: list[tuple]) -> Any:
        return self.pool.submit(_run_batch, ctx, batch)

    def wait(self, futures: Sequence[Any], timeout: float) -> set[Any]:
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(futures, timeout=timeout, return_when=FIRST_COMPLETED)
        return set(done)

    def request_stop(self) -> None:
        self.stop_event.set()

    def close(self, abandon: bool = False) -> None:
        procs = list(getattr(self.pool, "_processes", {}).values()) if abandon else []
        self.pool.shutdown(wait=not abandon, cancel_futures=True)
        for p in procs:  # our own worker processes, by handle
            try:
                p.terminate()
            except (OSError, AttributeError):
                pass


class _DaskBackend:
    """The same batches on a Dask distributed cluster."""

    def __init__(self, address: str, warm: Any, full: bool) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise FtclabError("--scheduler needs Dask distributed: pip install 'ftclab[dask]'") from None
        timeout = float(os.environ.get("FTCLAB_SCHEDULER_TIMEOUT", "15"))
        try:
            self.client = Client(address, timeout=f"{timeout}s", set_as_default=False)
        except (OSError, TimeoutError) as err:
            raise FtclabError(f"--scheduler {address}: cannot connect: {err}") from None
        except ValueError as err:
            raise FtclabError(f"--scheduler {address}: {err}") from None
        try:
            self.client.wait_for_workers(1, timeout=30)
        except Exception:
            self.client.close()
            raise FtclabError(f"--scheduler {address}: the cluster has no workers") from None
        import queue

        self._done: "queue.Queue[Any]" = queue.Queue()
        nthreads = self.client.nthreads()
        self.workers = max(1, sum(nthreads.values()))
        self.label = f"Dask cluster {address} ({len(nthreads)} workers, {self.workers} threads)"
        futs = [self.client.submit(_warm_dask, warm, full, workers=[w], allow_other_workers=False, pure=False)
                for w in nthreads]
        try:
            self.client.gather(futs)
        except Exception as err:
            self.client.close()
            raise FtclabError(f"--scheduler {address}: the workers cannot run ftclab points: "
                              f"{type(err).__name__}: {err}") from None

    def submit(self, ctx: WorkerContext, batch: list[tuple]) -> Any:
        fut = self.client.submit(_run_batch, ctx, batch, pure=False)
        fut.add_done_callback(self._done.put)
        return fut

    def wait(self, futures: Sequence[Any], timeout: float) -> set[Any]:
        import queue

        live = set(futures)
        out: set[Any] = set()
        try:
            f = self._done.get(timeout=timeout)
            while True:
                if f in live:
                    out.add(f)
                f = self._done.get_nowait()
        except queue.Empty:
            pass
        return out | {f for f in live if f.done()}

    def request_stop(self) -> None:
        pass  # running tasks finish; the rest are cancelled by close()

    def close(self, abandon: bool = False) -> None:
        try:
            self.client.close()
        except Exception:  # pragma: no cover - a cluster going away
            pass


def _batches(todo: list[Any], workers: int) -> list[list[Any]]:
    """Batches of about BATCH_STEPS steps, and at least 4 per worker when there are enough points."""
    if not todo:
        return []
    s = todo[0].scenario.sim
    cost = max(1, round(s.duration / s.step)) * max(1, len(todo[0].controllers))
    size = max(1, min(BATCH_STEPS // cost, math.ceil(len(todo) / (4 * workers))))
    return [todo[i:i + size] for i in range(0, len(todo), size)]


# ----------------------------------------------------------------------------- records


def read_records(cdir: Path) -> dict[str, dict[str, Any]]:
    """hash -> the last record of each point in points.jsonl (a torn last line is ignored)."""
    out: dict[str, dict[str, Any]] = {}
    path = cdir / POINTS_FILE
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(rec, dict) and isinstance(rec.get("hash"), str):
                    prev = out.get(rec["hash"])
                    if prev is None or prev.get("status") != "complete" or rec.get("status") == "complete":
                        out[rec["hash"]] = rec
    except FileNotFoundError:
        pass
    return out


def _recover_runs(cdir: Path, records: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Complete runs in the campaign directory that points.jsonl lacks (the parent died first)."""
    found = []
    for info in rs.list_runs(cdir):
        if info.error or info.status != "complete":
            continue
        h = (info.manifest.get("scenario") or {}).get("hash")
        if not isinstance(h, str) or (h in records and records[h].get("status") == "complete"):
            continue
        try:
            metrics = rs.read_metrics(info.path)
        except RunError:
            continue
        if metrics is None:
            continue
        sim = sum(float(v.get("wall_time") or 0.0) for v in info.controllers().values())
        found.append({"hash": h, "status": "complete", "run_id": info.run_id, "metrics": metrics,
                      "sim_time": sim, "recovered": True})
    return found


class _Lock:
    """One process at a time per campaign directory (a pid file; a dead owner's lock is taken over)."""

    def __init__(self, cdir: Path) -> None:
        self.path = cdir / LOCK_FILE
        self.held = False

    def acquire(self) -> None:
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and rs._pid_alive(pid):
                    raise RunError(f"the campaign is in progress in another process (pid {pid})",
                                   file=str(self.path.parent))
                try:
                    self.path.unlink()
                except FileNotFoundError:
                    pass
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            self.held = True
            return
        raise RunError("cannot lock the campaign", file=str(self.path.parent))  # pragma: no cover

    def release(self) -> None:
        if self.held:
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
            self.held = False


# ----------------------------------------------------------------------------- the campaign


@dataclass
class CampaignOutcome:
    campaign_id: str
    dir: Path
    status: str  # "complete" | "interrupted" | "incomplete" (some points failed)
    points: int
    distinct: int
    executed: int  # points run to completion in this session
    skipped: int  # points found done (resume) or duplicates of another point
    failed: int
    not_run: int
    wall: float  # the whole session, s
    exec_wall: float  # from starting the executor to the last result, s
    sim_time: float  # Σ simulate() wall time of the points executed, s
    task_time: float  # Σ task wall time (in the workers) of the points executed, s
    report_wall: float
    executor: str
    table: Path | None
    summary: Path | None
    plots: list[Path] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    signum: int | None = None
    #: per point executed: worker pid, end time (epoch), task and simulation times, worker start-up
    timeline: list[dict[str, Any]] = field(default_factory=list)
    t_epoch0: float = 0.0  # time.time() when the executor was started

    @property
    def exit_code(self) -> int:
        if self.signum is not None:
            return 128 + self.signum
        return 1 if self.failed else 0


from ftclab.store.stopper import Stopper as _Stopper  # noqa: E402


def _axes_json(sw: Any) -> list[dict[str, Any]]:
    out = []
    for a in sw.axes:
        out.append({"name": a.name, "kind": a.kind, "keys": a.keys, "levels": a.levels})
    if sw.random is not None:
        out.append({"name": "random", "kind": "random", "keys": sw.random.keys, "samples": sw.samples,
                    "seed": sw.random_seed,
                    "draws": {k: d.model_dump(exclude_none=True) for k, d in zip(sw.random.keys, sw.random.dists)}})
    return out


def run_campaign(
    sw: Any,
    points: list[Any],
    root: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: Path | None = None,
    reporter: Reporter | None = None,
    argv: Sequence[str] | None = None,
    cli_overrides: Sequence[str] = (),
    handle_signals: bool = False,
    should_stop: Callable[[], bool] | None = None,
    report: bool = True,
) -> CampaignOutcome:
    """Run (or continue) a campaign of the validated ``points`` of sweep ``sw`` under ``root``.

    ``should_stop()`` (and, with ``handle_signals``, SIGINT/SIGTERM) stops it: no new point starts,
    the running ones end "interrupted" (not recorded as done), the outputs are written for what is
    done. A second signal abandons the running points at once.
    """
    import tomli_w

    from ftclab.studies import campaign_report as cr
    from ftclab.studies.sweep import base_data, controller_labels

    t_start = time.perf_counter()
    rep = reporter or Reporter()
    stopper = _Stopper()
    if handle_signals:
        stopper.install()
    try:
        labels = controller_labels(points)
        reference = sw.reference or (labels[0] if labels else None)
        argv = list(argv) if argv is not None else ["ftclab", "sweep", sw.file]
        backend: Any = None
        lock: _Lock | None = None
        if resume is not None:
            cdir = resume
            campaign_id = cdir.name
            old = _read_campaign(cdir)
            lock = _Lock(cdir)
            lock.acquire()
        try:
            records = read_records(cdir) if resume is not None else {}
            recovered = _recover_runs(cdir, records) if resume is not None else []
            done = {h: r for h, r in records.items() if r.get("status") == "complete"}
            done.update({r["hash"]: r for r in recovered})
            todo, seen = [], set(done)
            for p in points:
                if p.hash not in seen:
                    seen.add(p.hash)
                    todo.append(p)
            full = sw.log == "full"
            t_exec0 = time.perf_counter()
            t_epoch0 = time.time()
            if todo:  # start the executor before writing anything: a bad --scheduler leaves nothing behind
                warm = (todo[0].scenario, todo[0].controllers)
                if scheduler:
                    backend = _DaskBackend(scheduler, warm, full)
                else:
                    backend = _LocalBackend(min(workers or os.cpu_count() or 1, len(todo)), warm, full)
            if resume is None:
                root.mkdir(parents=True, exist_ok=True)
                cdir, old = _reserve(root, sw.name), None
                campaign_id = cdir.name
                lock = _Lock(cdir)
                lock.acquire()
            distinct = len({p.hash for p in points})
            skipped = len(points) - len(todo)
            changed = old is not None and (old.get("sweep") or {}).get("hash") != sw.text_hash
            env = environment()
            git = git_state(Path.cwd())
            manifest = dict(old or {})
            session = {"started_at": rs.now_iso(), "ended_at": None, "wall_time": None, "command": argv,
                       "executor": None, "executed": 0, "skipped": skipped, "failed": 0, "interrupted": 0,
                       "sweep_changed": bool(changed)}
            manifest.update({
                "format": CAMPAIGN_FORMAT, "kind": "ftclab-campaign", "campaign_id": campaign_id, "name": sw.name,
                "description": sw.description,
                "sweep": {"file": sw.file, "file_abs": str(Path(sw.file).resolve()), "hash": sw.text_hash},
                "base": {"file": str(sw.base), "file_abs": str(Path(sw.base).resolve())},
                "overrides": list(cli_overrides), "log": sw.log, "controllers": labels, "reference": reference,
                "metrics": sw.metrics, "axes": _axes_json(sw), "points": len(points), "distinct": distinct,
                "status": "running", "pid": os.getpid(), "updated_at": rs.now_iso(), "git": git.get("cwd"),
            })
            manifest.setdefault("created_at", session["started_at"])
            manifest.update(env)
            sessions = list(manifest.get("sessions") or [])
            sessions.append(session)
            manifest["sessions"] = sessions
            try:
                rs.write_text_atomic(cdir / SWEEP_COPY, Path(sw.file).read_text(encoding="utf-8"), fsync=False)
            except OSError:
                pass
            rs.write_text_atomic(cdir / BASE_COPY, tomli_w.dumps(base_data(sw, cli_overrides)), fsync=False)
            rs.write_json_atomic(cdir / CAMPAIGN_FILE, manifest, fsync=False)
            with open(cdir / POINTS_FILE, "a", encoding="utf-8") as jf:
                for rec in recovered:
                    jf.write(json.dumps(rec, allow_nan=False) + "\n")
            if changed:
                rep.notice(f"the sweep file changed since the campaign started: {len(todo)} of its {len(points)} "
                           "points are new or not done yet")

            executed = failed = interrupted = 0
            sim_time = task_time = 0.0
            errors: list[str] = []
            timeline: list[dict[str, Any]] = []
            t_exec1 = t_exec0
            stopping = False
            broken: str | None = None
            executor = "nothing (every point is done)"
            if backend is not None:
                executor = backend.label
                session["executor"] = {"kind": "dask" if scheduler else "processes", "workers": backend.workers,
                                       "scheduler": scheduler}
                ctx = WorkerContext(log=sw.log, root=str(cdir.resolve()), base_file=str(sw.base), argv=argv, git=git)
                rep.started(campaign_id, cdir, len(points), len(todo), skipped, executor)
                by_hash = {p.hash: p for p in todo}
                pending = _batches(todo, backend.workers)
                pending.reverse()  # pop() from the end keeps the points in order
                window = 2 * backend.workers
                inflight: dict[Any, list[Any]] = {}
                with open(cdir / POINTS_FILE, "a", encoding="utf-8") as jf:
                    while pending or inflight:
                        if not stopping and (stopper.signum is not None or (should_stop and should_stop())):
                            stopping = True
                            name = signal.Signals(stopper.signum).name if stopper.signum else "stop"
                            rep.notice(f"{name}: stopping; the running points are interrupted (a second Ctrl-C "
                                       f"abandons them); continue with: ftclab sweep {sw.file} --resume {campaign_id}")
                            backend.request_stop()
                            for f in list(inflight):
                                if f.cancel():
                                    inflight.pop(f)
                            pending.clear()
                        if stopping and stopper.count > 1:
                            break
                        while pending and len(inflight) < window and not stopping and not broken:
                            batch = pending.pop()
                            tasks = [(p.index, p.hash, p.scenario, p.controllers,
                                      p.resolved_toml if full else None, p.overrides if full else None)
                                     for p in batch]
                            try:
                                inflight[backend.submit(ctx, tasks)] = batch
                            except Exception as err:  # the pool is broken (its processes died)
                                broken = f"{type(err).__name__}: {err}"
                                pending.append(batch)
                        if not inflight:
                            break
                        if broken and not stopping:
                            stopping = True
                            pending.clear()
                            rep.notice(f"the worker processes died ({broken}); stopping. (Calling ftclab from "
                                       "a script? Guard it with  if __name__ == '__main__':)")
                        for fut in backend.wait(list(inflight), 0.25):
                            batch = inflight.pop(fut)
                            try:
                                results = fut.result()
                            except Exception as err:  # the batch itself died (a worker process crashed)
                                if stopping and type(err).__name__ == "CancelledError":
                                    continue
                                msg = f"{type(err).__name__}: {err}".strip()
                                if type(err).__name__ == "BrokenProcessPool":
                                    broken = msg
                                results = [{"index": p.index, "hash": p.hash, "status": "failed", "error": msg}
                                           for p in batch]
                            for res in results:
                                p = by_hash[res["hash"]]
                                timeline.append({k: res.get(k) for k in ("pid", "t_end", "task_time", "sim_time",
                                                                         "init", "status")})
                                st = res.get("status")
                                if st == "interrupted":
                                    interrupted += 1
                                    continue
                                rec = {"hash": p.hash, "point": p.index, "status": st, "run_id": res.get("run_id"),
                                       "overrides": p.overrides, "metrics": res.get("metrics"),
                                       "error": res.get("error"), "sim_time": res.get("sim_time"),
                                       "task_time": res.get("task_time"), "pid": res.get("pid"),
                                       "finished_at": rs.now_iso()}
                                jf.write(json.dumps(rec, allow_nan=False, ensure_ascii=False) + "\n")
                                jf.flush()
                                if st == "complete":
                                    executed += 1
                                    done[p.hash] = rec
                                    sim_time += float(res.get("sim_time") or 0.0)
                                    task_time += float(res.get("task_time") or 0.0)
                                else:
                                    failed += 1
                                    records[p.hash] = rec
                                    if len(errors) < 5:
                                        errors.append(f"point {p.index}: {res.get('error')}")
                                rep.point_done(st == "complete")
                t_exec1 = time.perf_counter()
                rep.close()
                backend.close(abandon=stopper.count > 1)
                backend = None
            else:
                rep.started(campaign_id, cdir, len(points), 0, skipped, executor)
                rep.close()

            # outputs, from the records of every point of this sweep
            t_rep = time.perf_counter()
            all_records = {**{h: r for h, r in records.items() if r.get("status") != "complete"}, **done}
            rows = cr.build_rows(campaign_id, points, all_records)
            table = summary = None
            plots: list[Path] = []
            stats: dict[str, Any] = {}
            if report:
                table = cr.write_table(rows, cdir)
                stats = cr.paired_statistics(rows, labels, reference, sw.metrics)
                plots = cr.plot_axes(rows, sw, labels, cdir / PLOTS_DIR)
            not_run = sum(1 for p in points if p.hash not in done and p.hash not in all_records)
            n_failed_now = sum(1 for p in points if all_records.get(p.hash, {}).get("status") == "failed")
            if stopping and not_run:
                status = "interrupted"
            else:
                status = "incomplete" if n_failed_now or not_run else "complete"
            session.update(ended_at=rs.now_iso(), wall_time=time.perf_counter() - t_start, executed=executed,
                           failed=failed, interrupted=interrupted)
            manifest.update(status=status, updated_at=rs.now_iso(),
                            counts={"done": sum(1 for p in points if p.hash in done),
                                    "failed": n_failed_now, "not_run": not_run})
            if stopper.signum is not None:
                manifest["interrupted_by"] = signal.Signals(stopper.signum).name
            manifest.pop("pid", None)
            if report:
                summary = cr.write_summary(cdir, manifest, rows, sw, labels, reference, stats, plots)
            report_wall = time.perf_counter() - t_rep
            rs.write_json_atomic(cdir / CAMPAIGN_FILE, manifest, fsync=False)
        finally:
            if backend is not None:
                backend.close(abandon=True)
            if lock is not None:
                lock.release()
    finally:
        stopper.restore()
    return CampaignOutcome(
        campaign_id=campaign_id, dir=cdir, status=status, points=len(points), distinct=distinct,
        executed=executed, skipped=skipped, failed=failed, not_run=not_run, wall=time.perf_counter() - t_start,
        exec_wall=t_exec1 - t_exec0, sim_time=sim_time, task_time=task_time, report_wall=report_wall,
        executor=executor, table=table, summary=summary, plots=plots, stats=stats, errors=errors,
        signum=stopper.signum, timeline=timeline, t_epoch0=t_epoch0,
    )


def _reserve(root: Path, name: str) -> Path:
    for _ in range(64):
        cid = rs.new_run_id(name)
        d = root / cid
        try:
            d.mkdir()
        except FileExistsError:
            continue
        except OSError as err:
            raise RunError(f"cannot create the campaign directory: {err.strerror or err}", file=str(root)) from None
        return d
    raise RunError("could not find a free campaign id", file=str(root))  # pragma: no cover


def _read_campaign(cdir: Path) -> dict[str, Any]:
    path = cdir / CAMPAIGN_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise RunError(f"cannot read: {err}", file=str(path)) from None
    if not isinstance(data, dict):
        raise RunError("corrupt: not a JSON object", file=str(path))
    return data


# ----------------------------------------------------------------------------- reporting the outcome


def outcome_json(o: CampaignOutcome) -> dict[str, Any]:
    return {
        "campaign_id": o.campaign_id, "dir": str(o.dir), "status": o.status, "points": o.points,
        "distinct": o.distinct, "executed": o.executed, "skipped": o.skipped, "failed": o.failed,
        "not_run": o.not_run, "wall_time": o.wall, "exec_wall_time": o.exec_wall, "sim_time": o.sim_time,
        "executor": o.executor, "table": str(o.table) if o.table else None,
        "summary": str(o.summary) if o.summary else None, "plots": [str(p) for p in o.plots],
        "errors": o.errors, "interrupted_by": signal.Signals(o.signum).name if o.signum else None,
        "statistics": o.stats,
    }


def print_outcome(o: CampaignOutcome) -> None:
    from rich.console import Console

    from ftclab.studies import campaign_report as cr

    width = None
    try:
        tty = sys.stdout.isatty()
    except (AttributeError, ValueError):
        tty = False
    if not tty:
        width = int(os.environ.get("COLUMNS", 0) or 100)
    con = Console(highlight=False, width=width, soft_wrap=False)
    if o.stats:
        cr.print_statistics(o.stats, con, title=f"[bold]{o.campaign_id}[/]")
    style = {"complete": "green", "interrupted": "yellow"}.get(o.status, "red")
    con.print(f"campaign [bold cyan]{o.campaign_id}[/]  [{style}]{o.status}[/]: {o.points} points "
              f"({o.executed} run, {o.skipped} done before or duplicate, {o.failed} failed"
              + (f", {o.not_run} not run" if o.not_run else "") + f") in {o.wall:.1f} s on {o.executor}")
    from rich.markup import escape

    for e in o.errors:
        con.print(f"  [red]{escape(e)}[/]", soft_wrap=True)
    outs = [str(p.name) for p in (o.table, o.summary) if p is not None]
    if o.plots:
        outs.append(f"{PLOTS_DIR}/ ({len(o.plots)} plots)")
    con.print(escape(f"  → {o.dir}/  {', '.join(outs)}"), soft_wrap=True)
    if o.status != "complete":
        con.print(f"[dim]continue:[/] ftclab sweep {_sweep_arg(o)} --resume {o.campaign_id}", soft_wrap=True)


def _sweep_arg(o: CampaignOutcome) -> str:
    try:
        return str(_read_campaign(o.dir)["sweep"]["file"])
    except (RunError, KeyError, TypeError):
        return "SWEEP.toml"
