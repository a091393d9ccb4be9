"""The tune command: an Optuna study over a tuning file's [space], its best points stored as runs.

Imports only typer at module level (the study, Optuna and the workers load when the command runs).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

import typer

from ftclab.cli.app import State, app
from ftclab.cli.common import JsonOpt, QuietOpt, RunsDir, whole_number
from ftclab.cli.plugins import with_plugins
from ftclab.cli.progress import _Bars, _Lines, progress_style
from ftclab.errors import FtclabError


@app.command("tune")
@with_plugins
def tune_cmd(
    tune_file: Annotated[str, typer.Argument(metavar="TUNE.toml", help="The tuning file.", show_default=False)],
    trials: Annotated[
        Optional[int],
        typer.Option("--trials", "-n", metavar="N", show_default=False, parser=whole_number,
                     help="Trials to finish (overrides the file's trials; with --resume, the total)."),
    ] = None,
    workers: Annotated[
        Optional[int],
        typer.Option("--workers", "-w", metavar="N", show_default=False, parser=whole_number,
                     help="Trials asked and evaluated at once, on local worker processes (1: in this process) "
                     "or on the cluster; the same N gives the same trials \\[default: 1; with --scheduler the "
                     "cluster's threads]."),
    ] = None,
    scheduler: Annotated[
        Optional[str],
        typer.Option("--scheduler", metavar="ADDRESS", show_default=False,
                     help="Run the trials on a Dask distributed cluster, e.g. tcp://host:8786, as ftclab sweep "
                     "does (pip install 'ftclab\\[dask]')."),
    ] = None,
    resume: Annotated[
        Optional[str],
        typer.Option("--resume", "-r", metavar="ID", show_default=False,
                     help="Continue a tune: its id, a unique prefix, its directory or 'latest'."),
    ] = None,
    runs_dir: RunsDir = None,
    quiet: QuietOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Tune a controller's gains (or any scenario key) with Optuna: see docs/tune.md.

    The study, trials.csv, best.toml (one objective) or pareto/<trial>.toml (several) and report.md land in runs/tunes/<id>/; the best points are re-run and stored as tracked runs. Ctrl-C (or SIGTERM) stops after the running trials (exit 130, 143); --resume ID continues.
    """
    code = run_command(tune_file, trials=trials, workers=workers, scheduler=scheduler, resume=resume,
                       runs_dir=runs_dir, quiet=quiet, json_out=json_out)
    if code:
        raise typer.Exit(code)


class TuneLines(_Lines):
    """Progress lines on stderr (logs, pipes): trials done of all, the best so far, the time left."""

    every = 2.0  # s of wall time between lines (and the last trial's, and any trial not complete)

    def __init__(self) -> None:
        self.t0 = self.last = time.monotonic()
        self.first = 0

    def started(self, tune_id: str, tdir: Path, target: int, done: int, executor: str) -> None:
        self.t0 = self.last = time.monotonic()
        self.first = done
        self._out(f"ftclab: tune {tune_id}: {target} trials" + (f", {done} done before" if done else "")
                  + f", on {executor}")

    def trial_done(self, number: int, state: str, done: int, target: int, best: Callable[[], str | None]) -> None:
        now = time.monotonic()
        if now - self.last < self.every and done < target and state == "complete":
            return
        self.last = now
        eta = _eta(self.t0, now, done - self.first, target - done)
        extra = "" if state == "complete" else f" (trial {number}: {state})"
        self._out(f"  {done}/{target} trials; {best() or 'no feasible trial yet'}; eta {eta}{extra}")


class TuneBars(_Bars):
    """A rich bar on stderr over the trials: done of all, the best so far, elapsed and ETA."""

    every = 0.5  # s between two updates of the best so far (it scans every trial)

    def __init__(self, console: Any) -> None:
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        super().__init__(console, Progress(
            TextColumn("[bold]{task.description}"), BarColumn(bar_width=30), MofNCompleteColumn(),
            TextColumn("{task.fields[best]}"), TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
            console=console, transient=False,
        ))
        self.task: Any = None
        self.last = 0.0

    def started(self, tune_id: str, tdir: Path, target: int, done: int, executor: str) -> None:
        self.console.print(f"[dim]tune[/] [bold cyan]{tune_id}[/]: {target} trials"
                           + (f", {done} done before" if done else "") + f", on {executor}")
        self.task = self.progress.add_task("trials", total=target, completed=done, best="")
        self.progress.start()

    def trial_done(self, number: int, state: str, done: int, target: int, best: Callable[[], str | None]) -> None:
        now = time.monotonic()
        fields: dict[str, Any] = {}
        if now - self.last >= self.every or done >= target:
            self.last = now
            fields["best"] = best() or "no feasible trial yet"
        self.progress.update(self.task, completed=done, **fields)
        if state not in ("complete",):
            self.notice(f"trial {number}: {state}")


def _eta(t0: float, now: float, run: int, left: int) -> str:
    if run <= 0:
        return "?"
    return f"{left * (now - t0) / run:.0f} s"


def _counted(tdir: Path, spec: Any) -> int | None:
    """The trials that count in the tune's journal (read as ``--resume`` reads it); None if it cannot be read."""
    from ftclab.studies.tune import study as st

    try:
        return sum(1 for t in st.open_study(tdir, spec).get_trials(deepcopy=False) if st.counts(t))
    except Exception:  # noqa: BLE001 - the process is ending on an abandoned trial: the line must still go out
        return None


def _reporter(quiet: bool) -> Any:
    from ftclab.studies.tune.study import Reporter

    style = progress_style(quiet)
    if style == "quiet":
        return Reporter()
    if style == "lines":
        return TuneLines()
    from rich.console import Console

    return TuneBars(Console(file=sys.stderr, highlight=False))


def run_command(tune_file: str, *, trials: int | None = None, workers: int | None = None,
                scheduler: str | None = None, resume: str | None = None, runs_dir: str | None = None,
                quiet: bool = False, json_out: bool = False) -> int:
    """The body of ``ftclab tune``: returns the exit code (FtclabError for user errors)."""
    from ftclab.store import runstore as rs
    from ftclab.store.stopper import Stopper
    from ftclab.studies.tune import outputs as out
    from ftclab.studies.tune import study as st
    from ftclab.studies.tune.spec import TuneError, load_tune

    if workers is not None and workers < 1:
        raise FtclabError(f"--workers {workers}: must be ≥ 1")
    if trials is not None and trials < 1:
        raise FtclabError(f"--trials {trials}: must be ≥ 1")
    root = rs.runs_dir(runs_dir)
    if root.exists() and not root.is_dir():
        raise FtclabError("is not a directory", file=str(root))
    if resume is not None:
        tdir = st.resolve_tune(resume, root)
        # the files themselves (a base's relative paths, a URDF, resolve from where it is), checked
        # against the copies the tune made: its trials so far were made of exactly these bytes
        spec = load_tune(tune_file)
        for got, copy, what, name in ((spec.raw, st.TUNE_COPY, "tuning file", tune_file),
                                      (spec.base_raw, st.BASE_COPY, "base scenario", str(spec.base))):
            try:
                same = (tdir / copy).read_bytes() == got
            except OSError:
                same = False
            if not same:
                raise TuneError(f"differs from the {what} tune {tdir.name} was started with ({tdir / copy})",
                                file=name)
    else:
        spec = load_tune(tune_file)
        tdir = None
    try:
        import optuna  # noqa: F401
    except ImportError:
        raise FtclabError("ftclab tune needs Optuna: pip install 'ftclab[tune]'") from None
    # the cluster before the tune's directory: a bad --scheduler leaves nothing behind
    pool = st.start_pool(spec, 0, scheduler) if scheduler else None
    batch = workers if workers is not None else (pool.workers if pool is not None else 1)
    stopper = Stopper()
    stopper.install()
    reporter = _reporter(quiet)
    told = [False]

    def should_stop() -> bool:
        if stopper.signum is not None and not told[0]:
            told[0] = True
            reporter.notice(f"{stopper.name}: stopping after the running trials (again: at once); "
                            f"continue with --resume")
        return stopper.signum is not None

    try:
        if tdir is None:
            tdir = st.create_tune_dir(spec, root)
        if json_out:  # a trial abandoned (stuck in a call) ends the process: --json still names the tune
            kept = tdir
            stopper.on_abandoned = lambda _: sys.stdout.write(json.dumps(
                {"id": kept.name, "dir": str(kept), "status": "interrupted", "trials": _counted(kept, spec),
                 "best": []}) + "\n")
        outcome = st.run_tune(spec, tdir, workers=batch, target=trials, reporter=reporter,
                              should_stop=should_stop, hard_stop=lambda: stopper.count > 1, pool=pool,
                              guard=stopper.guard)
        study = st.open_study(tdir, spec)
        trials_all = study.get_trials(deepcopy=False)
        points = out.best_points(spec, trials_all)
        runs: dict[int, str] = {}
        if outcome.status == "complete" and stopper.signum is None and points:
            out.write_scenarios(spec, tdir, points)
            runs = out.store_runs(spec, tdir, points, root, State.argv or ["ftclab", "tune", tune_file],
                                  known=study.user_attrs.get("runs"))
            study.set_user_attr("runs", {str(k): v for k, v in runs.items()})  # a resume keeps them
        files = out.write_outputs(spec, tdir, trials_all, runs)
    finally:
        if pool is not None:
            pool.close()
        reporter.close()
        stopper.restore()
    code = stopper.exit_code if stopper.signum is not None else 0
    best = [{"number": t.number, "params": dict(t.params), "values": dict(zip([o.metric for o in spec.objectives],
                                                                               t.values)),
             "run": runs.get(t.number)} for t in points]
    if json_out:
        sys.stdout.write(json.dumps({"id": tdir.name, "dir": str(tdir), "status": outcome.status,
                                     "trials": outcome.counted, "best": best}, indent=2, default=str) + "\n")
        sys.stdout.flush()
        return code
    w = sys.stdout.write
    w(f"tune {tdir.name}  {outcome.status}: {outcome.counted}/{outcome.target} trials on {outcome.executor}\n")
    for b in best:
        vals = ", ".join(f"{k} = {v:.6g}" for k, v in b["values"].items())
        pars = ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}" for k, v in b["params"].items())
        w(f"  trial {b['number']}: {vals}  ({pars})" + (f"  run {b['run']}" if b["run"] else "") + "\n")
    if not best:
        w("  no feasible finished trial\n")
    w(f"  → {tdir}/  {', '.join(p.name if p.parent == tdir else f'{p.parent.name}/{p.name}' for p in files)}\n")
    if outcome.status != "complete":
        w(f"continue: ftclab tune {tune_file} --resume {tdir.name}\n")
    sys.stdout.flush()
    return code
