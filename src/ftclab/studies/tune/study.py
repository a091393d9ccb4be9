"""The Optuna study of a tune: its directory and journal, the sampler, and the ask/tell loop.

The study lives in ``<runs dir>/tunes/<id>/study.journal`` (Optuna's JournalStorage on a
JournalFileBackend: an append-only log that survives a kill; Optuna advises against SQLite for
parallel trials). Only this process writes it: the workers just simulate.

Determinism: each round asks ``workers`` trials from the seeded sampler, evaluates them at once
(on the campaign's persistent local worker processes, or in this process for one worker) and
tells the results in trial order, so the same file, seed and ``--workers`` give the same trials. With
``--scheduler`` the batch runs on a Dask cluster (the campaign's DaskBackend) under the same rule: the
batch size (``--workers``, by default the cluster's thread count) fixes the trials, whichever worker
runs which.

Counting: a trial counts toward ``trials`` when it is COMPLETE, or FAIL with an ``error`` (its
evaluation raised: the message is kept). A trial cut short (this process killed while it ran, so
it is still RUNNING in the journal; or stopped by a second Ctrl-C) is marked FAIL with
``interrupted`` and its parameters are enqueued, so ``--resume`` redoes it under a new number.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ContextManager

from ftclab.errors import FtclabError, RunError
from ftclab.studies.tune.objective import Evaluation, TrialScenarios, case_scenario, evaluate, scenario_error_text
from ftclab.studies.tune.space import distributions
from ftclab.studies.tune.spec import TuneSpec

TUNES_DIR = "tunes"
JOURNAL = "study.journal"
TUNE_COPY = "tune.toml"
BASE_COPY = "base.toml"
STUDY_NAME = "tune"


class Reporter:
    """Progress of a tune; no-ops here (the command line draws it)."""

    def started(self, tune_id: str, tdir: Path, target: int, done: int, executor: str) -> None: ...

    def trial_done(self, number: int, state: str, done: int, target: int, best: Callable[[], str | None]) -> None:
        """A trial was told; ``best()``: the best so far in words (computed on demand: it scans every trial)."""

    def notice(self, text: str) -> None: ...

    def close(self) -> None: ...


@dataclass
class TuneOutcome:
    tune_id: str
    dir: Path
    status: str  # "complete" | "interrupted"
    counted: int
    target: int
    executor: str
    best: list[dict[str, Any]] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    exit_code: int = 0


def make_sampler(spec: TuneSpec, earlier: int = 0) -> Any:
    """The sampler, seeded by the file's seed; ``earlier``: trials the study holds already (a resumed
    study's sampler gets a seed of its own, derived from both, or it would propose its first trials again)."""
    import numpy as np
    import optuna

    seed = spec.seed if not earlier else int(np.random.SeedSequence([spec.seed, earlier]).generate_state(1)[0])

    if spec.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=seed)
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=spec.population or 50)
    if spec.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed)
    if spec.sampler == "grid":
        return _grid_sampler({d.key: d.grid() for d in spec.dims}, seed)
    return optuna.samplers.RandomSampler(seed=seed)


def _grid_sampler(space: dict[str, Any], seed: int) -> Any:
    import optuna

    class Grid(optuna.samplers.GridSampler):
        def after_trial(self, study: Any, trial: Any, state: Any, values: Any) -> None:
            """No ``study.stop()`` at the grid's end (it raises outside ``study.optimize``): the loop
            stops at the grid's size itself."""

    return Grid(space, seed=seed)


def grid_size(spec: TuneSpec) -> int | None:
    if spec.sampler != "grid":
        return None
    n = 1
    for d in spec.dims:
        n *= len(d.grid() or ())
    return n


def open_study(tdir: Path, spec: TuneSpec, *, owned: bool = False) -> Any:
    """The tune's study; ``owned``: this process holds the tune's lock, and writes the journal
    (:class:`~ftclab.studies.tune.journal.TuneJournal`: the study in memory, its changes appended)."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    from ftclab.studies.tune.journal import TuneJournal

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    path = str(tdir / JOURNAL)
    storage: Any = TuneJournal(path) if owned else JournalStorage(JournalFileBackend(path))
    if any(s.study_name == STUDY_NAME for s in storage.get_all_studies()):
        # loaded, not created with load_if_exists: on a JournalStorage that appends a CREATE_STUDY record
        # before it finds the name taken, so every reader of a finished tune wrote into its journal
        study = optuna.load_study(study_name=STUDY_NAME, storage=storage)
        study.sampler = make_sampler(spec, len(study.get_trials(deepcopy=False)))
        return study
    return optuna.create_study(study_name=STUDY_NAME, storage=storage, sampler=make_sampler(spec),
                               directions=spec.directions)


def counts(trial: Any) -> bool:
    """Whether a finished trial counts toward the requested number (see the module docstring)."""
    from optuna.trial import TrialState

    return trial.state == TrialState.COMPLETE or (trial.state == TrialState.FAIL and "error" in trial.user_attrs)


def resolve_tune(ref: str, root: Path) -> Path:
    """A tune directory from an id, a unique prefix, a directory or 'latest' (RunError otherwise)."""
    p = Path(ref)
    if (p / JOURNAL).is_file():
        return p
    tunes = root / TUNES_DIR
    try:
        ids = sorted(e.name for e in os.scandir(tunes) if e.is_dir() and (Path(e.path) / JOURNAL).is_file())
    except OSError:
        ids = []
    if ref == "latest" and ids:
        return tunes / ids[-1]
    hits = [i for i in ids if i.startswith(ref)]
    if len(hits) == 1:
        return tunes / hits[0]
    if len(hits) > 1:
        raise RunError(f"--resume {ref}: ambiguous: {', '.join(hits[:5])}", file=str(tunes))
    raise RunError(f"--resume {ref}: no such tune" + (f"; tunes: {', '.join(ids[-5:])}" if ids else ""),
                   file=str(tunes))


#: :func:`run_tune`'s ``guard``: :meth:`ftclab.store.stopper.Stopper.guard`, given the abandon callback.
Guard = Callable[[Callable[[str], "str | None"]], ContextManager[None]]


class _InProcess:
    """One worker: the trials run here, through the campaign workers' own batch function.

    ``guard`` (the command's :meth:`~ftclab.store.stopper.Stopper.guard`), active while this worker is:
    a trial stuck in a call (a law's endless loop never returns to see the stop) is abandoned on a second
    signal, ``line(signal name)`` printed and the process ended. Nothing is half-written then: the
    trial's ask is in the journal already (a resume fails and redoes it, as after ``kill -9``), and
    this thread, when it returns, waits on the lock the watchdog keeps."""

    workers = 1
    label = "this process"

    def __init__(self, guard: Guard | None = None, line: Callable[[str], str] | None = None) -> None:
        self._lock = threading.Lock()
        self._running = False
        self._line = line or (lambda name: f"{name}: a trial did not return from a call: ended")
        self._stack = contextlib.ExitStack()
        if guard is not None:
            self._stack.enter_context(guard(self._abandon))

    def _abandon(self, name: str) -> str | None:
        self._lock.acquire()  # kept when the trial is abandoned: the process ends with it held
        if not self._running:  # between trials: the loop sees the stop by itself
            self._lock.release()
            return None
        return self._line(name)

    def run(self, ctx: Any, batches: list[list[Any]], hard: Callable[[], bool]) -> list[list[dict[str, Any]]]:
        """``hard`` is not polled: the campaign's batch function polls only a worker pool's stop event,
        so a running trial here always finishes (a trial is one short simulation per case), unless the
        guard abandons it."""
        from ftclab.studies.campaign.workers import run_batch

        with self._lock:
            self._running = True
        try:
            return [run_batch(ctx, b) for b in batches]
        finally:
            with self._lock:
                self._running = False

    def close(self, abandon: bool = False) -> None:
        self._stack.close()


class _Pool:
    """Trials on a campaign :class:`~ftclab.studies.campaign.backends.Backend`: ``workers`` persistent
    local processes (LocalBackend: the kernel loaded once), or a Dask cluster (DaskBackend)."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend
        self.workers = backend.workers
        self.label = backend.label

    @classmethod
    def local(cls, workers: int, warm: Any) -> "_Pool":
        from ftclab.studies.campaign.backends import LocalBackend

        return cls(LocalBackend(workers, warm, False))

    @classmethod
    def dask(cls, address: str, warm: Any) -> "_Pool":
        from ftclab.studies.campaign.backends import DaskBackend

        return cls(DaskBackend(address, warm, False))

    def run(self, ctx: Any, batches: list[list[Any]], hard: Callable[[], bool]) -> list[list[dict[str, Any]]]:
        from concurrent.futures.process import BrokenProcessPool

        from ftclab.store.stopper import GRACE

        try:
            futs = [self.backend.submit(ctx, b) for b in batches]
            pending = set(futs)
            stopping: float | None = None
            while pending:
                pending -= self.backend.wait(list(pending), 0.05)
                if stopping is None and hard():
                    stopping = time.monotonic()
                    self.backend.request_stop()  # the running simulations end "interrupted" at their next poll
                elif stopping is not None and pending and time.monotonic() - stopping > GRACE:
                    # a trial that has not seen the stop within GRACE is stuck in a call (a law's endless
                    # loop): its workers are ended, its trial is interrupted (redone on resume)
                    self.close(abandon=True)
                    return [f.result() if f not in pending else [{"status": "interrupted", "index": t.index,
                                                                  "hash": t.hash} for t in b]
                            for f, b in zip(futs, batches)]
            return [f.result() for f in futs]
        except BrokenProcessPool:
            raise FtclabError("a worker process died (killed, or out of memory); the trials it ran are "
                              "redone with --resume") from None

    def close(self, abandon: bool = False) -> None:
        if self.backend is not None:  # once: a stuck trial's workers may have been ended already
            self.backend.close(abandon)
            self.backend = None


class _Kept:
    """A pool the caller owns (several tunes in a row on one pool): used, never closed here."""

    def __init__(self, pool: _Pool) -> None:
        self.pool = pool
        self.workers = pool.workers
        self.label = pool.label

    def run(self, ctx: Any, batches: list[list[Any]], hard: Callable[[], bool]) -> list[list[dict[str, Any]]]:
        return self.pool.run(ctx, batches, hard)

    def close(self, abandon: bool = False) -> None:
        pass


def start_pool(spec: TuneSpec, workers: int, scheduler: str | None = None) -> _Pool:
    """Worker processes (or a Dask cluster's workers) warmed on ``spec``'s base scenario, for
    :func:`run_tune`'s ``pool``: several tunes on the same arm share one (the caller closes it)."""
    from ftclab.studies.campaign.workers import shipped_plugins

    base = case_scenario(spec, {d.key: d.extremes()[0] for d in spec.dims}, 0, resolve=False)
    warm = (base.scenario, base.controllers, shipped_plugins(base.controllers))
    return _Pool.dask(scheduler, warm) if scheduler else _Pool.local(workers, warm)


def _best_text(spec: TuneSpec, study: Any) -> str | None:
    from ftclab.studies.tune.outputs import best_points

    pts = best_points(spec, study.get_trials(deepcopy=False))
    if not pts:
        return None
    if len(spec.objectives) == 1:
        t = pts[0]
        return f"best {spec.objectives[0].metric} = {t.values[0]:.4g} (trial {t.number})"
    return f"{len(pts)} Pareto point{'s' if len(pts) > 1 else ''}"


def create_tune_dir(spec: TuneSpec, root: Path) -> Path:
    from ftclab.store import runstore as rs

    tunes = root / TUNES_DIR
    try:
        tunes.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunError(f"cannot create the tunes directory: {rs.os_cause(err)}", file=str(tunes)) from None
    tdir = rs.reserve_dir(tunes, spec.name, kind="tune")
    rs.write_bytes_atomic(tdir / TUNE_COPY, spec.raw)
    rs.write_bytes_atomic(tdir / BASE_COPY, spec.base_raw)
    return tdir


def repair_journal(path: Path) -> None:
    """Make a journal left by a killed process appendable again (we hold the tune's lock: no other
    process of ours writes it): drop Optuna's lock file (a symlink the writer removes after each
    append; left behind, Optuna waits 30 s for it) and a last line cut mid-write (Optuna skips it
    when it is last, but a line appended after it would join it and spoil the journal)."""
    try:
        os.unlink(str(path) + ".lock")
    except FileNotFoundError:
        pass
    try:
        with open(path, "rb+") as f:
            size = f.seek(0, os.SEEK_END)
            if size == 0:
                return
            f.seek(size - 1)
            if f.read(1) == b"\n":
                return
            f.seek(0)
            data = f.read()
            f.truncate(data.rfind(b"\n") + 1)
    except FileNotFoundError:
        pass


def run_tune(spec: TuneSpec, tdir: Path, *, workers: int = 1, target: int | None = None,
             reporter: Reporter | None = None, should_stop: Callable[[], bool] | None = None,
             hard_stop: Callable[[], bool] | None = None, scheduler: str | None = None,
             pool: _Pool | None = None, guard: Guard | None = None) -> TuneOutcome:
    """Run the study of ``tdir`` (made by :func:`create_tune_dir`, or resumed) until ``target`` trials
    count (default: the file's ``trials``). ``should_stop()``: stop after the running trials;
    ``hard_stop()``: also cut them short (they are redone on resume).

    ``workers``: the trials asked and evaluated at once (the batch: the same number gives the same
    trials); they run in this process for 1, else on ``workers`` local processes, or on the Dask
    cluster at ``scheduler`` (its workers take the batch's trials as they are free), or on ``pool``
    (:func:`start_pool`, which the caller closes). ``guard``: the command's ``Stopper.guard``, so that
    a trial in this process stuck in a call is abandoned on a second signal (:class:`_InProcess`); on
    worker processes a trial that ignores ``hard_stop`` for ``GRACE`` s has its workers ended."""
    import optuna
    from optuna.trial import TrialState

    from ftclab.store import runstore as rs
    from ftclab.studies.campaign.workers import PointTask, WorkerContext, shipped_plugins

    rep = reporter or Reporter()
    stop = should_stop or (lambda: False)
    hard = hard_stop or (lambda: False)
    fd = rs.lock_dir(tdir)
    if fd is None:
        raise RunError("the tune is running in another process (its directory is locked)", file=str(tdir))
    try:
        repair_journal(tdir / JOURNAL)
        study = open_study(tdir, spec, owned=True)
        held = study._storage.held  # a step's journal records in one write (see TuneJournal)
        # a trial RUNNING in the journal belongs to a process gone (we hold the lock): fail and redo it
        for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            with held():  # marked, failed and enqueued in one write: a kill between them loses no redo
                optuna.trial.Trial(study, t._trial_id).set_user_attr("interrupted", True)
                study.tell(t.number, state=TrialState.FAIL)
                study.enqueue_trial(dict(t.params), skip_if_exists=False)
        if spec.start is not None and not study.get_trials(deepcopy=False):  # a new study: the base first
            study.enqueue_trial(dict(spec.start), skip_if_exists=False)
        target = target if target is not None else spec.trials
        gsize = grid_size(spec)
        if gsize is not None and target > gsize:
            rep.notice(f"the grid has {gsize} points: {target} trials requested, {gsize} run")
            target = gsize
        dists = distributions(spec.dims)
        scenarios = TrialScenarios(spec)
        base = case_scenario(spec, {d.key: d.extremes()[0] for d in spec.dims}, 0, resolve=False)
        plugins = shipped_plugins(base.controllers)
        ctx = WorkerContext(log="metrics", root=str(tdir), base_file=str(spec.base), argv=[], git=None,
                            plugins=plugins)
        done = sum(1 for t in study.get_trials(deepcopy=False) if counts(t))
        backend: Any = None
        status = "complete"
        try:
            while done < target:
                if stop():
                    status = "interrupted"
                    break
                if backend is None:
                    warm = (base.scenario, base.controllers, plugins)
                    backend = (_Kept(pool) if pool is not None else _Pool.dask(scheduler, warm) if scheduler
                               else _InProcess(guard, lambda name: _abandoned(name, tdir, spec, done))
                               if workers == 1 else _Pool.local(workers, warm))
                    rep.started(tdir.name, tdir, target, done, backend.label)
                k = min(workers, target - done)
                with held():
                    trials = [study.ask(dists) for _ in range(k)]
                batches: list[list[Any]] = []
                errors: dict[int, str] = {}
                for i, trial in enumerate(trials):
                    tasks = []
                    try:
                        for c in range(len(spec.cases)):
                            cs = scenarios.case(trial.params, c, build=isinstance(backend, _InProcess))
                            tasks.append(PointTask(c, cs.hash, cs.scenario, cs.controllers, specs=cs.specs))
                    except FtclabError as err:  # the values do not make a valid scenario together
                        errors[i] = scenario_error_text(err)
                        tasks = []
                    batches.append(tasks)
                results = backend.run(ctx, batches, hard)
                for i, trial in enumerate(trials):
                    if i in errors:
                        ev = Evaluation(None, [], False, errors[i], False, [], [], 0.0)
                    else:
                        ev = evaluate(spec, results[i])
                    with held():
                        state = _tell(study, trial, ev, spec)
                    if ev.interrupted:
                        status = "interrupted"
                    else:
                        done += 1
                    rep.trial_done(trial.number, state, done, target, lambda: _best_text(spec, study))
            if status == "complete" and done < target:  # pragma: no cover - the loop ends at target
                status = "interrupted"
        finally:
            if backend is not None:
                backend.close(abandon=status != "complete")
        return TuneOutcome(tdir.name, tdir, status, done, target, backend.label if backend else "no trial left to run")
    finally:
        os.close(fd)


def _abandoned(name: str, tdir: Path, spec: TuneSpec, done: int) -> str:
    """The line of a tune whose running trial was abandoned (:class:`_InProcess`)."""
    from ftclab.store.stopper import GRACE

    return (f"{name}: a trial did not return from a call for {GRACE:g} s (a control law stuck in a call?): "
            f"ended; tune {tdir.name} kept with {done} trials done, the running one is redone on resume: "
            f"ftclab tune {spec.file} --resume {tdir.name}")


@functools.lru_cache(maxsize=1)
def _internal_tell() -> Callable[..., Any] | None:
    """Optuna's ``_tell_with_warning`` (what ``Study.tell`` calls before it deep-copies the trial it
    returns), where it is there and takes the keywords used here; None otherwise."""
    try:
        import inspect

        from optuna.study._tell import _tell_with_warning
    except ImportError:  # pragma: no cover - another Optuna
        return None
    wanted = {"study", "trial", "value_or_values", "state"}
    return _tell_with_warning if wanted <= set(inspect.signature(_tell_with_warning).parameters) else None


def told(study: Any, trial: Any, values: list[float] | None = None, state: Any = None) -> None:
    """``study.tell`` without the deep copy of the trial that it returns and that is not used here (a
    sixth of a tell); ``study.tell`` itself where Optuna's internal function is not as expected."""
    fn = _internal_tell()
    if fn is None:
        study.tell(trial, values, state=state)
    else:
        fn(study=study, trial=trial, value_or_values=values, state=state)


def _tell(study: Any, trial: Any, ev: Evaluation, spec: TuneSpec) -> str:
    from optuna.trial import TrialState

    trial.set_user_attr("wall_time", ev.wall_time)
    if ev.interrupted:
        trial.set_user_attr("interrupted", True)
        told(study, trial, state=TrialState.FAIL)
        study.enqueue_trial(dict(trial.params), skip_if_exists=False)
        return "interrupted"
    if ev.error is not None:
        trial.set_user_attr("error", ev.error)
        told(study, trial, state=TrialState.FAIL)
        return "fail"
    for i, c in enumerate(ev.constraints):  # tpe and nsga2 read them (values <= 0: feasible)
        trial.set_constraint(str(i), c)
    trial.set_user_attr("feasible", ev.feasible)
    trial.set_user_attr("status", ev.statuses)
    if len(spec.cases) > 1:
        trial.set_user_attr("cases", ev.metrics)
    told(study, trial, ev.values)
    return "complete" if all(math.isfinite(v) for v in ev.values or ()) else "complete (not ok: penalised)"
