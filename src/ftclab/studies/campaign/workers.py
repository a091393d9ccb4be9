"""The worker side of a campaign: what a worker process loads once, and the batch of points it runs.

The same :func:`run_batch` runs in a local pool's process and on a Dask worker. Its arguments
(:class:`WorkerContext`, a list of :class:`PointTask`) are pickled to the worker: they are plain
frozen dataclasses of scenario models, defined at module level.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ftclab.errors import FtclabError
from ftclab.store.runstore import os_cause

#: Simulated seconds between two polls of the stop flag in metrics-only points.
METRICS_CHUNK = 1.0


@dataclass(frozen=True)
class WorkerContext:
    """What every task of a campaign shares (small: sent with each batch)."""

    log: str  # "full" | "metrics"
    root: str  # the campaign directory (full logs: the runs are written there)
    base_file: str
    argv: list[str]
    git: dict[str, Any] | None
    plugins: tuple[tuple[str, bytes], ...] = ()  # (file name, text) of the plugins the points use


@dataclass(frozen=True)
class PointTask:
    """One point to run: its address and validated scenario (with full logs, what the run records)."""

    index: int
    hash: str  # "sha256:<hex>" of resolved_toml
    scenario: Any  # ftclab.sim.scenario.Scenario
    controllers: list[Any]  # ftclab.sim.scenario.ControllerConfig
    resolved_toml: str | None = None  # log = "full" only: the run's scenario.toml
    overrides: list[str] | None = None  # log = "full" only: the run manifest's overrides
    specs: list[Any] | None = None  # metrics only, in-process: the scenario already built (a tune's trial)

    @classmethod
    def of(cls, point: Any, full: bool) -> "PointTask":
        """The task of a :class:`ftclab.studies.sweep.Point` (metrics only: without the run's texts)."""
        return cls(point.index, point.hash, point.scenario, point.controllers,
                   point.resolved_toml if full else None, point.overrides if full else None)


class _FixedGit:
    """Plan.git for runs made by a campaign: the git state probed once by the parent."""

    def __init__(self, info: dict[str, Any] | None) -> None:
        self.info = info or {}

    def get(self) -> dict[str, Any]:
        return self.info


_STOP: Any = None  # the local pool's stop event (a multiprocessing Event), None on Dask
_READY = False
_INIT: dict[str, float] = {}  # the local worker's start-up times (epoch s), sent with its first result


def _stop_requested() -> bool:
    return _STOP is not None and _STOP.is_set()


def shipped_plugins(controllers: Any) -> tuple[tuple[str, bytes], ...]:
    """(file name, text) of each plugin file behind ``controllers`` (ControllerConfigs): what a worker
    loads before it validates or builds anything (a Dask worker has no access to the user's files)."""
    from ftclab.store.provenance import plugin_files

    out = []
    for name, text, entry in plugin_files(c.spec for c in controllers):
        if text is None:
            raise FtclabError(f"plugin of {', '.join(entry['controllers'])} changed on disk since it was loaded",
                              file=entry["source"])
        out.append((name, text))
    return tuple(out)


def load_shipped(plugins: tuple[tuple[str, bytes], ...]) -> None:
    """Load the plugins a campaign ships (a no-op for those already loaded in this process)."""
    if plugins:
        from ftclab.sim.registry import load_text

        for name, text in plugins:
            load_text(name, text)


def prepare(warm: Any = None, full: bool = False) -> None:
    """Import the numeric stack and load the kernel (once per process).

    ``warm``: (scenario, controllers, plugins) whose first controller is simulated for 10 steps,
    so the kernel is loaded before the first point (plugins: :func:`shipped_plugins`, loaded
    first); ``full``: also import what a logged run needs.
    """
    global _READY
    import dataclasses
    import gc

    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.sim.session import simulate_all  # noqa: F401  (what a point runs)

    if full:
        import ftclab.store.mcaplog  # noqa: F401
        import ftclab.store.runner  # noqa: F401
    if not _READY and warm is not None:
        scenario, ctrls, plugins = warm
        load_shipped(plugins)
        for spec in build(scenario, ctrls)[:1]:
            simulate(dataclasses.replace(spec, n_steps=min(spec.n_steps, 10)))
        gc.freeze()  # the imported modules are not garbage: later collections skip them
    _READY = True


def _watch_lifeline(conn: Any) -> None:
    """Block until the campaign process is gone (EOF: it held the only write end), then exit now."""
    try:
        while True:
            conn.recv_bytes()  # nothing is ever sent: only EOF (or an error) ends the wait
    except BaseException:
        pass
    # No cleanup: metrics-only points write nothing; with log = "full" the point being run stays a
    # .tmp- run directory (never a finished-looking run), which `ftclab runs --runs-dir <campaign>`
    # lists as unfinished and --resume runs again (the point is not recorded done).
    os._exit(1)


def init_worker(stop_event: Any, warm: Any, full: bool, lifeline: Any = None) -> None:
    """Initializer of the local pool's processes; ``lifeline``: the read end of the campaign's pipe."""
    global _STOP
    _INIT["t0"] = time.time()
    if lifeline is not None:
        import threading

        threading.Thread(target=_watch_lifeline, args=(lifeline,), name="ftclab-lifeline", daemon=True).start()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops the campaign
    _STOP = stop_event
    prepare(warm, full)
    _INIT["t1"] = time.time()


def warm_dask(warm: Any, full: bool) -> int:
    """Prepare a Dask worker; returns its pid."""
    prepare(warm, full)
    return os.getpid()


def run_batch(ctx: WorkerContext, batch: list[PointTask]) -> list[dict[str, Any]]:
    """Run a batch of points; one result per point (never raises for a point's own failure)."""
    prepare(None, ctx.log == "full")
    load_shipped(ctx.plugins)
    out: list[dict[str, Any]] = []
    if _INIT.get("t0") and not _INIT.get("sent"):
        _INIT["sent"] = 1.0
        out_init = {"init": [_INIT["t0"], _INIT["t1"], time.time()]}
    else:
        out_init = None
    for task in batch:
        t0 = time.perf_counter()
        try:
            if _stop_requested():
                res = {"status": "interrupted"}
            elif ctx.log == "full":
                res = _run_full(ctx, task)
            else:
                res = _run_metrics(task)
        except FtclabError as err:
            res = {"status": "failed", "error": str(err), "errno": os_errno(err)}
        except OSError as err:  # not converted on its way up (a write of the run, a cache)
            where = f"{err.filename}: " if err.filename else ""
            res = {"status": "failed", "error": f"{where}{os_cause(err)}", "errno": err.errno}
        except Exception as err:  # an internal error of this point: record it, go on
            res = {"status": "failed", "error": f"{type(err).__name__}: {err}"}
        res.update(index=task.index, hash=task.hash, task_time=time.perf_counter() - t0, pid=os.getpid(),
                   t_end=time.time())
        if out_init:
            res.update(out_init)
            out_init = None
        out.append(res)
    return out


def os_errno(err: BaseException) -> int | None:
    """The errno of the OSError behind an error: the store's errors are raised while handling one
    (``raise ... from None`` keeps it as ``__context__``); None when there is none."""
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        if isinstance(e, OSError):
            return e.errno
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def _run_metrics(task: PointTask) -> dict[str, Any]:
    from ftclab.sim.build import build
    from ftclab.sim.session import simulate_all

    metrics: dict[str, Any] = {}
    sim = 0.0
    specs = task.specs if task.specs is not None else build(task.scenario, task.controllers)
    for out in simulate_all(specs, chunk_time=METRICS_CHUNK,
                            should_stop=_stop_requested if _STOP is not None else None):
        if out.result is None or out.result.status == "interrupted":
            return {"status": "interrupted"}
        metrics[out.label] = out.metrics
        sim += out.result.wall_time
    return {"status": "complete", "metrics": metrics, "sim_time": sim, "run_id": None}


def _run_full(ctx: WorkerContext, task: PointTask) -> dict[str, Any]:
    from ftclab.sim.scenario import resolved_dict
    from ftclab.store.runner import Plan, execute

    plan = Plan(path=ctx.base_file, scenario=task.scenario, controllers=task.controllers,
                resolved=resolved_dict(task.scenario, task.controllers), resolved_toml=task.resolved_toml,
                scenario_hash=task.hash, overrides=list(task.overrides or ()), only=[],
                git=_FixedGit(ctx.git))  # type: ignore[arg-type]
    outcome = execute(plan, Path(ctx.root), should_stop=_stop_requested, argv=ctx.argv)
    sim = sum(float(v.get("wall_time") or 0.0) for v in outcome.manifest["controllers"].values())
    if outcome.status != "complete":
        return {"status": "interrupted", "run_id": outcome.run_id}
    return {"status": "complete", "metrics": outcome.metrics, "sim_time": sim, "run_id": outcome.run_id}
