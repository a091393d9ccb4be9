"""Running a campaign: the points of a sweep on worker processes or a Dask cluster, stored for resume.

The directory it writes is described in :mod:`ftclab.studies.campaign.layout`, the workers in
:mod:`ftclab.studies.campaign.workers` and :mod:`ftclab.studies.campaign.backends`, the outputs in
:mod:`ftclab.studies.campaign.report`.

Execution. Points are grouped in batches of about 10^5 RK4 steps (one 10 s point of the paper's
arm; short points are batched so that dispatch stays negligible) and at most two batches per
worker are in flight. Simulations are deterministic, so local workers and a Dask cluster give
bit-identical metrics.

Resume. Every finished point is appended to ``points.jsonl`` as it arrives (and, with full logs,
is a committed run whose manifest holds its scenario hash), so an interrupted campaign (Ctrl-C,
SIGTERM, a killed process) continues with ``--resume`` where it stopped: a point whose hash is
recorded as complete is not run again. Failed points (an internal error in a point) are retried.
"""

from __future__ import annotations

import errno
import json
import math
import os
import shlex
import shutil
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Sequence

from ftclab.errors import PluginError, RunError
from ftclab.store import runstore as rs
from ftclab.store.provenance import GitProbe, changed_plugin, environment, plugin_code
from ftclab.store.reader import list_runs
from ftclab.store.stopper import Stopper
from ftclab.studies.campaign import report as cr
from ftclab.studies.campaign.backends import Backend, DaskBackend, LocalBackend
from ftclab.studies.campaign.layout import (BASE_COPY, CAMPAIGN_FILE, CAMPAIGN_FORMAT, PLOTS_DIR, POINTS_FILE,
                                            SWEEP_COPY, CampaignLock, read_campaign, read_records)
from ftclab.studies.campaign.reporter import Reporter
from ftclab.studies.campaign.workers import PointTask, WorkerContext, shipped_plugins
from ftclab.studies.sweep import Point, Sweep, base_data, controller_labels

#: RK4 steps (× controllers) per batch: one 10 s point of the paper's arm at h = 1e-4 s.
BATCH_STEPS = 100_000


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
    #: the command that draws the plots this session did not draw (None: drawn, or nothing to plot)
    plots_command: str | None = None
    #: per point executed: worker pid, end time (epoch), task and simulation times, worker start-up
    timeline: list[dict[str, Any]] = field(default_factory=list)
    t_epoch0: float = 0.0  # time.time() when the executor was started

    @property
    def exit_code(self) -> int:
        if self.signum is not None:
            return 128 + self.signum
        return 1 if self.failed else 0


def outcome_json(o: CampaignOutcome) -> dict[str, Any]:
    """The outcome as ``ftclab sweep --json`` prints it."""
    return {
        "campaign_id": o.campaign_id, "dir": str(o.dir), "status": o.status, "points": o.points,
        "distinct": o.distinct, "executed": o.executed, "skipped": o.skipped, "failed": o.failed,
        "not_run": o.not_run, "wall_time": o.wall, "exec_wall_time": o.exec_wall, "sim_time": o.sim_time,
        "executor": o.executor, "table": str(o.table) if o.table else None,
        "summary": str(o.summary) if o.summary else None, "plots": [str(p) for p in o.plots],
        "plots_command": o.plots_command, "report_wall_time": o.report_wall, "errors": o.errors,
        "interrupted_by": signal.Signals(o.signum).name if o.signum else None,
        "statistics": o.stats,
        # epoch s of the first point's result (None: none ran): with the launch time, how long a
        # campaign's start-up kept its first point waiting (ftclab.dev.sweepbench prints it)
        "first_result_at": min((e["t_end"] for e in o.timeline if e.get("t_end")), default=None),
    }


# ----------------------------------------------------------------------------- the steps of a session


def _recover_runs(cdir: Path, records: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Complete runs in the campaign directory that points.jsonl lacks (the parent died first)."""
    found = []
    for info in list_runs(cdir):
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
        sim = sum(float(v.get("wall_time") or 0.0) for v in info.recorded_controllers.values())
        found.append({"hash": h, "status": "complete", "run_id": info.id, "metrics": metrics,
                      "sim_time": sim, "recovered": True})
    return found


def _to_run(points: list[Point], done: dict[str, Any]) -> list[Point]:
    """The points not done yet, each distinct scenario once, in order."""
    todo, seen = [], set(done)
    for p in points:
        if p.hash not in seen:
            seen.add(p.hash)
            todo.append(p)
    return todo


def _batches(todo: list[Point], workers: int) -> list[list[Point]]:
    """Batches of about BATCH_STEPS steps, and at least 4 per worker when there are enough points."""
    if not todo:
        return []
    s = todo[0].scenario.sim
    cost = max(1, round(s.duration / s.step)) * max(1, len(todo[0].controllers))
    size = max(1, min(BATCH_STEPS // cost, math.ceil(len(todo) / (4 * workers))))
    return [todo[i:i + size] for i in range(0, len(todo), size)]


def _start_backend(todo: list[Point], full: bool, workers: int | None, scheduler: str | None) -> Backend | None:
    """The executor of the points to run (None when every point is done). It starts before anything
    is written, so a bad --scheduler leaves nothing behind; its workers warm up on the first point."""
    if not todo:
        return None
    warm = (todo[0].scenario, todo[0].controllers, shipped_plugins(c for p in todo for c in p.controllers))
    if scheduler:
        return DaskBackend(scheduler, warm, full)
    return LocalBackend(min(workers or os.cpu_count() or 1, len(todo)), warm, full)


def _session(argv: list[str], skipped: int, changed: bool) -> dict[str, Any]:
    """This session's entry of campaign.json, completed when it ends."""
    return {"started_at": rs.now_iso(), "ended_at": None, "wall_time": None, "command": argv,
            "executor": None, "executed": 0, "skipped": skipped, "failed": 0, "interrupted": 0,
            "sweep_changed": bool(changed)}


def _axes_json(sw: Sweep) -> list[dict[str, Any]]:
    out = []
    for a in sw.axes:
        out.append({"name": a.name, "kind": a.kind, "keys": a.keys, "levels": a.levels})
    if sw.random is not None:
        out.append({"name": "random", "kind": "random", "keys": sw.random.keys, "samples": sw.samples,
                    "seed": sw.random_seed,
                    "draws": {k: d.model_dump(exclude_none=True) for k, d in zip(sw.random.keys, sw.random.dists)}})
    return out


def _manifest(old: dict[str, Any] | None, sw: Sweep, points: list[Point], campaign_id: str, labels: list[str],
              reference: str | None, cli_overrides: Sequence[str], session: dict[str, Any],
              git: dict[str, Any]) -> dict[str, Any]:
    """campaign.json at the start of a session: the old one (resume) updated, this session appended."""
    manifest = dict(old or {})
    if manifest.get("interrupted_by") == "error":  # the write error that stopped a session before this one
        del manifest["interrupted_by"]
    manifest.pop("error", None)
    manifest.update({
        "format": CAMPAIGN_FORMAT, "kind": "ftclab-campaign", "campaign_id": campaign_id, "name": sw.name,
        "description": sw.description,
        "sweep": {"file": sw.file, "file_abs": str(Path(sw.file).resolve()), "hash": sw.text_hash},
        "base": {"file": str(sw.base), "file_abs": str(Path(sw.base).resolve())},
        "overrides": list(cli_overrides), "log": sw.log, "controllers": labels, "reference": reference,
        "metrics": sw.metrics, "axes": _axes_json(sw), "points": len(points),
        "distinct": len({p.hash for p in points}),
        "status": "running", "pid": os.getpid(), "updated_at": rs.now_iso(), "git": git.get("cwd"),
    })
    manifest.setdefault("created_at", session["started_at"])
    manifest.update(environment())
    manifest["sessions"] = [*(manifest.get("sessions") or []), session]
    return manifest


def _write_start(cdir: Path, sw: Sweep, cli_overrides: Sequence[str], manifest: dict[str, Any],
                 recovered: list[dict[str, Any]]) -> None:
    """The copies of the sweep and base scenario, campaign.json, and the recovered runs' records."""
    from ftclab.sim.scenario import dump_toml

    raw = sw.raw  # the bytes load_sweep parsed and hashed: the file is not read again
    if raw:
        rs.write_atomic(cdir / SWEEP_COPY, lambda tmp: tmp.write_bytes(raw), fsync=False)
    rs.write_text_atomic(cdir / BASE_COPY, dump_toml(base_data(sw, cli_overrides)), fsync=False)
    rs.write_json_atomic(cdir / CAMPAIGN_FILE, manifest, fsync=False)
    if recovered:
        with _PointsFile(cdir) as pf:
            for rec in recovered:
                pf.append(rec)


def _ends_torn(path: Path) -> bool:
    """Whether a file's last line lacks its newline."""
    try:
        with open(path, "rb") as f:
            if f.seek(0, os.SEEK_END) == 0:
                return False
            f.seek(-1, os.SEEK_END)
            return f.read(1) != b"\n"
    except FileNotFoundError:
        return False


class _PointsFile:
    """points.jsonl opened for appending: a record per line, its write errors a RunError naming the file.

    A line torn by an earlier failure (a full disk, a killed process) is ended first, so the next
    record starts a line of its own (read_records skips the torn one)."""

    def __init__(self, cdir: Path) -> None:
        self.path = cdir / POINTS_FILE
        self._f: IO[str] | None = None

    def __enter__(self) -> "_PointsFile":
        try:
            torn = _ends_torn(self.path)
            self._f = open(self.path, "a", encoding="utf-8")
            if torn:
                self._f.write("\n")
        except OSError as err:
            self._close_quietly()
            raise RunError(f"cannot write: {rs.os_cause(err)}", file=str(self.path)) from None
        return self

    def append(self, rec: dict[str, Any]) -> None:
        assert self._f is not None
        try:
            self._f.write(json.dumps(rec, allow_nan=False, ensure_ascii=False) + "\n")
            self._f.flush()
        except OSError as err:
            raise RunError(f"cannot write: {rs.os_cause(err)}", file=str(self.path)) from None

    def _close_quietly(self) -> None:
        if self._f is not None:
            try:
                self._f.close()
            except OSError:  # the buffer of a failed write: the error raised says why
                pass
            self._f = None

    def __exit__(self, *exc: object) -> None:
        self._close_quietly()


@dataclass
class _Execution:
    """What the executor did in this session."""

    executor: str = "nothing (every point is done)"
    executed: int = 0
    failed: int = 0
    interrupted: int = 0
    sim_time: float = 0.0
    task_time: float = 0.0
    errors: list[str] = field(default_factory=list)
    timeline: list[dict[str, Any]] = field(default_factory=list)
    stopping: bool = False
    broken: str | None = None  # why the executor cannot take more batches
    disk_error: str | None = None  # a point's run could not be written (a full disk): stop, then raise it


def _batch_results(fut: Any, batch: list[Point], ex: _Execution) -> list[dict[str, Any]] | None:
    """A finished batch's results; a batch that died gives one failure per point (None: cancelled)."""
    try:
        return fut.result()
    except Exception as err:  # the batch itself died (a worker process crashed)
        if ex.stopping and type(err).__name__ == "CancelledError":
            return None
        msg = f"{type(err).__name__}: {err}".strip()
        if type(err).__name__ == "BrokenProcessPool":
            ex.broken = msg
        return [{"index": p.index, "hash": p.hash, "status": "failed", "error": msg} for p in batch]


#: A point failing with these (its result's "errno") could not write its files: the next ones cannot either.
_DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EROFS, errno.EDQUOT})


def _record(res: dict[str, Any], p: Point, ex: _Execution, jf: _PointsFile, done: dict[str, Any],
            records: dict[str, Any], rep: Reporter) -> None:
    """Count a point's result and append its record to points.jsonl (not when it was interrupted)."""
    ex.timeline.append({k: res.get(k) for k in ("pid", "t_end", "task_time", "sim_time", "init", "status")})
    st = res.get("status")
    if st == "interrupted":
        ex.interrupted += 1
        return
    rec = {"hash": p.hash, "point": p.index, "status": st, "run_id": res.get("run_id"),
           "overrides": p.overrides, "metrics": res.get("metrics"),
           "error": res.get("error"), "sim_time": res.get("sim_time"),
           "task_time": res.get("task_time"), "pid": res.get("pid"),
           "finished_at": rs.now_iso()}
    jf.append(rec)
    if st == "complete":
        ex.executed += 1
        done[p.hash] = rec
        ex.sim_time += float(res.get("sim_time") or 0.0)
        ex.task_time += float(res.get("task_time") or 0.0)
    else:
        ex.failed += 1
        records[p.hash] = rec
        if len(ex.errors) < 5:
            ex.errors.append(f"point {p.index}: {res.get('error')}")
        if res.get("errno") in _DISK_ERRNOS and ex.disk_error is None:
            # the point is recorded failed (a failed point runs again on --resume); the campaign stops
            ex.disk_error = f"point {p.index}: {res.get('error')}"
    rep.point_done(st == "complete")


def _stop(ex: _Execution, backend: Backend, inflight: dict[Any, list[Point]], pending: list[list[Point]]) -> None:
    """No batch starts any more; the running points end "interrupted" (no run is left half-written)."""
    ex.stopping = True
    backend.request_stop()
    for f in list(inflight):
        if f.cancel():
            inflight.pop(f)
    pending.clear()


def _execute(backend: Backend, ctx: WorkerContext, todo: list[Point], sw: Sweep, cdir: Path, campaign_id: str,
             done: dict[str, Any], records: dict[str, Any], rep: Reporter, stopper: Stopper,
             should_stop: Callable[[], bool] | None) -> _Execution:
    """Run the points on the backend, at most two batches per worker in flight, until done or stopped."""
    ex = _Execution(executor=backend.label)
    full = sw.log == "full"
    by_hash = {p.hash: p for p in todo}
    pending = _batches(todo, backend.workers)
    pending.reverse()  # pop() from the end keeps the points in order
    window = 2 * backend.workers
    inflight: dict[Any, list[Point]] = {}
    with _PointsFile(cdir) as jf:
        while pending or inflight:
            if not ex.stopping and (stopper.signum is not None or (should_stop and should_stop())):
                name = signal.Signals(stopper.signum).name if stopper.signum else "stop"
                rep.notice(f"{name}: stopping; the running points are interrupted (a second Ctrl-C "
                           f"abandons them); continue with: ftclab sweep {sw.file} --resume {campaign_id}")
                _stop(ex, backend, inflight, pending)
            if ex.disk_error and not ex.stopping:
                _stop(ex, backend, inflight, pending)
            if ex.stopping and stopper.count > 1:
                break
            while pending and len(inflight) < window and not ex.stopping and not ex.broken:
                batch = pending.pop()
                try:
                    inflight[backend.submit(ctx, [PointTask.of(p, full) for p in batch])] = batch
                except Exception as err:  # the pool is broken (its processes died)
                    ex.broken = f"{type(err).__name__}: {err}"
                    pending.append(batch)
            if not inflight:
                break
            if ex.broken and not ex.stopping:
                ex.stopping = True
                pending.clear()
                rep.notice(f"the worker processes died ({ex.broken}); stopping. (Calling ftclab from "
                           "a script? Guard it with  if __name__ == '__main__':)")
            for fut in backend.wait(list(inflight), 0.25):
                batch = inflight.pop(fut)
                for res in _batch_results(fut, batch, ex) or []:
                    _record(res, by_hash[res["hash"]], ex, jf, done, records, rep)
    if ex.disk_error:
        raise RunError(ex.disk_error)
    return ex


@dataclass
class _Outputs:
    status: str
    not_run: int
    table: Path | None = None
    summary: Path | None = None
    plots: list[Path] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    plots_command: str | None = None
    wall: float = 0.0  # writing them, s


def _conclude(cdir: Path, sw: Sweep, points: list[Point], labels: list[str], reference: str | None,
              records: dict[str, Any], done: dict[str, Any], ex: _Execution, manifest: dict[str, Any],
              session: dict[str, Any], stopper: Stopper, report: bool, plots: bool, cli_overrides: Sequence[str],
              t_start: float) -> _Outputs:
    """The table, statistics, summary.md (and with ``plots`` the plots) from every point's record;
    campaign.json closed.

    The plots are drawn only on request: matplotlib's import and the drawing take 1-2 s, more than
    the rest of a campaign's fixed costs; without them summary.md names the command that draws them.
    """
    t_rep = time.perf_counter()
    all_records = {**{h: r for h, r in records.items() if r.get("status") != "complete"}, **done}
    rows = cr.build_rows(cdir.name, points, all_records)
    not_run = sum(1 for p in points if p.hash not in done and p.hash not in all_records)
    n_failed_now = sum(1 for p in points if all_records.get(p.hash, {}).get("status") == "failed")
    out = _Outputs(status="", not_run=not_run)
    if report:
        out.table = cr.write_table(rows, cdir)
        out.stats = cr.paired_statistics(rows, labels, reference, sw.metrics)
        if plots:
            out.plots = cr.plot_axes(rows, sw, labels, cdir / PLOTS_DIR)
        elif cr.has_plots(rows, sw):
            # the campaign's directory, not its id: found wherever the runs directory was
            sets = "".join(f" --set {shlex.quote(o)}" for o in cli_overrides)
            out.plots_command = (f"ftclab sweep {shlex.quote(str(sw.file))}{sets} "
                                 f"--resume {shlex.quote(str(cdir))} --plots")
    if ex.stopping and not_run:
        out.status = "interrupted"
    else:
        out.status = "incomplete" if n_failed_now or not_run else "complete"
    session.update(ended_at=rs.now_iso(), wall_time=time.perf_counter() - t_start, executed=ex.executed,
                   failed=ex.failed, interrupted=ex.interrupted)
    manifest.update(status=out.status, updated_at=rs.now_iso(),
                    counts={"done": sum(1 for p in points if p.hash in done),
                            "failed": n_failed_now, "not_run": not_run})
    if stopper.signum is not None:
        manifest["interrupted_by"] = signal.Signals(stopper.signum).name
    manifest.pop("pid", None)
    if report:
        out.summary = cr.write_summary(cdir, manifest, rows, sw, labels, reference, out.stats, out.plots,
                                       plots_command=out.plots_command)
    out.wall = time.perf_counter() - t_rep
    rs.write_json_atomic(cdir / CAMPAIGN_FILE, manifest, fsync=False)
    return out


def _stopped_by(err: OSError | RunError, cdir: Path, sw: Sweep, manifest: dict[str, Any],
                session: dict[str, Any], t_start: float) -> RunError:
    """The error that ends a campaign whose files cannot be written (a full or read-only disk).

    Every point recorded in points.jsonl stays done; campaign.json is rewritten with status
    "interrupted" and the cause (when even that cannot be written, its status stays "running"
    with a dead pid, which --resume takes over just the same); the error says how to continue.
    """
    if isinstance(err, RunError):
        where, cause = err.file, err.message
    else:
        where, cause = err.filename, f"cannot write: {rs.os_cause(err)}"
    session.update(ended_at=rs.now_iso(), wall_time=time.perf_counter() - t_start)
    manifest.update(status="interrupted", interrupted_by="error", updated_at=rs.now_iso(),
                    error=f"{where}: {cause}" if where else cause)
    manifest.pop("pid", None)
    try:
        rs.write_json_atomic(cdir / CAMPAIGN_FILE, manifest, fsync=False)
        kept = "campaign.json says interrupted"
    except RunError:
        kept = "campaign.json could not be updated either"
    return RunError(f"{cause}; the campaign stopped, its finished points kept ({kept}); "
                    f"continue with: ftclab sweep {sw.file} --resume {cdir.name}",
                    file=None if where is None and isinstance(err, RunError) else str(where or cdir))


# ----------------------------------------------------------------------------- the campaign


def run_campaign(
    sw: Sweep,
    points: list[Point],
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
    plots: bool = False,
) -> CampaignOutcome:
    """Run (or continue) a campaign of the validated ``points`` of sweep ``sw`` under ``root``.

    ``report``: write the table, the statistics and summary.md; ``plots``: also draw plots/<axis>.png
    (on request: they cost more than the rest of the campaign's fixed costs; resuming a finished
    campaign with ``plots`` draws them without running anything).

    ``should_stop()`` (and, with ``handle_signals``, SIGINT/SIGTERM) stops it: no new point starts,
    the running ones end "interrupted" (not recorded as done), the outputs are written for what is
    done. A second signal abandons the running points at once.
    """
    t_start = time.perf_counter()
    rep = reporter or Reporter()
    stopper = Stopper()
    if handle_signals:
        stopper.install()
    backend: Backend | None = None
    lock: CampaignLock | None = None
    git_probe = GitProbe(Path.cwd())  # two git subprocesses (~0.1 s) while the workers start
    try:
        labels = controller_labels(points)
        reference = sw.reference or (labels[0] if labels else None)
        argv = list(argv) if argv is not None else ["ftclab", "sweep", sw.file]
        old = None
        plugins = plugin_code({c.type: c.spec for p in points for c in p.controllers}.values())
        if resume is not None:
            old = read_campaign(resume)
            edited = changed_plugin(old.get("plugins"), plugins)
            if edited is not None:  # its done points came from other code: resuming would mix two laws
                raise PluginError(f"{edited[1]}: resuming campaign {resume.name} would mix its results with the "
                                  "earlier code's; start a new campaign (no --resume)", file=edited[0])
            lock = CampaignLock(resume)
            lock.acquire(rep.notice)
        records = read_records(resume) if resume is not None else {}
        recovered = _recover_runs(resume, records) if resume is not None else []
        done = {h: r for h, r in records.items() if r.get("status") == "complete"}
        done.update({r["hash"]: r for r in recovered})
        todo = _to_run(points, done)
        t_exec0 = time.perf_counter()
        t_epoch0 = time.time()
        backend = _start_backend(todo, sw.log == "full", workers, scheduler)
        if report and backend is not None:
            cr.prefetch_table_writer()
        fresh: Path | None = None  # a new campaign directory: removed if its start cannot be written
        if resume is None:
            try:
                root.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise RunError(f"cannot create the runs directory: {rs.os_cause(err)}", file=str(root)) from None
            cdir = fresh = rs.reserve_dir(root, sw.name, kind="campaign")
            lock = CampaignLock(cdir)
        else:
            cdir = resume
        campaign_id = cdir.name
        skipped = len(points) - len(todo)
        changed = old is not None and (old.get("sweep") or {}).get("hash") != sw.text_hash
        git = git_probe.get()
        session = _session(argv, skipped, changed)
        manifest = _manifest(old, sw, points, campaign_id, labels, reference, cli_overrides, session, git)
        if plugins:
            manifest["plugins"] = {**(manifest.get("plugins") or {}), **plugins}
        try:
            if fresh is not None and lock is not None:
                lock.acquire()
            _write_start(cdir, sw, cli_overrides, manifest, recovered)
        except BaseException:
            if fresh is not None:  # nothing of it is worth keeping: no half-written campaign is left
                if lock is not None:
                    lock.release()
                shutil.rmtree(fresh, ignore_errors=True)
            raise
        if changed:
            rep.notice(f"the sweep file changed since the campaign started: {len(todo)} of its {len(points)} "
                       "points are new or not done yet")

        try:
            if backend is not None:
                session["executor"] = {"kind": "dask" if scheduler else "processes", "workers": backend.workers,
                                       "scheduler": scheduler}
                ctx = WorkerContext(log=sw.log, root=str(cdir.resolve()), base_file=str(sw.base), argv=argv,
                                    git=git, plugins=shipped_plugins(c for p in todo for c in p.controllers))
                rep.started(campaign_id, cdir, len(points), len(todo), skipped, backend.label)
                ex = _execute(backend, ctx, todo, sw, cdir, campaign_id, done, records, rep, stopper, should_stop)
                t_exec1 = time.perf_counter()
                rep.close()
                backend.close(abandon=stopper.count > 1)
                backend = None
            else:
                ex = _Execution()
                t_exec1 = t_exec0
                rep.started(campaign_id, cdir, len(points), 0, skipped, ex.executor)
                rep.close()
            out = _conclude(cdir, sw, points, labels, reference, records, done, ex, manifest, session, stopper,
                            report, plots, cli_overrides, t_start)
        except (OSError, RunError) as err:  # a full or read-only disk: the campaign stops, resumable
            rep.close()
            raise _stopped_by(err, cdir, sw, manifest, session, t_start) from None
    finally:
        if backend is not None:
            backend.close(abandon=True)
        if lock is not None:
            lock.release()
        stopper.restore()
    return CampaignOutcome(
        campaign_id=campaign_id, dir=cdir, status=out.status, points=len(points), distinct=manifest["distinct"],
        executed=ex.executed, skipped=skipped, failed=ex.failed, not_run=out.not_run,
        wall=time.perf_counter() - t_start, exec_wall=t_exec1 - t_exec0, sim_time=ex.sim_time,
        task_time=ex.task_time, report_wall=out.wall, executor=ex.executor, table=out.table, summary=out.summary,
        plots=out.plots, stats=out.stats, errors=ex.errors, signum=stopper.signum, timeline=ex.timeline,
        t_epoch0=t_epoch0, plots_command=out.plots_command,
    )
