"""The commands of single runs: run, replay, validate, runs (the query), show."""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from ftclab.cli.app import State, app
from ftclab.cli.plugins import with_plugins
from ftclab.cli.common import (JsonOpt, QuietOpt, RunArg, RunsDir, console, duration, fmt, live_options,
                               metrics_table, print_json, warn, when, whole_number)
from ftclab.cli.common import isatty
from ftclab.errors import FtclabError, RunError
from ftclab.store import runstore as rs
from ftclab.store.stopper import Stopper

if TYPE_CHECKING:  # pragma: no cover
    from rich.console import Console

    from ftclab.cli.progress import RunReporter


def run_reporter(*args: Any, **kwargs: Any) -> "RunReporter":
    """:func:`ftclab.cli.progress.run_reporter`, imported with the first run: ``runs``, ``show`` and
    ``validate`` start without the progress display and the runner it draws."""
    from ftclab.cli.progress import run_reporter as make

    return make(*args, **kwargs)


class _Stopper(Stopper):
    """The run's stopper: tells the user once that the run is stopping."""

    def __init__(self) -> None:
        super().__init__()
        self.notice: Any = None  # callable(str)
        self._told = False

    def should_stop(self) -> bool:
        if self.signum is not None and not self._told:
            self._told = True
            if self.notice is not None:
                self.notice(f"{self.name}: stopping; the run is kept with everything simulated so far")
        return self.signum is not None


_RUN_VIEW, _RUN_CONNECT = live_options("the run as it simulates")
_REPLAY_VIEW, _REPLAY_CONNECT = live_options("the recording", "instead of writing a file")


@app.command()
@with_plugins
def run(
    scenario: Annotated[str, typer.Argument(metavar="SCENARIO.toml", help="The scenario file.", show_default=False)],
    only: Annotated[
        Optional[list[str]],
        typer.Option("--only", "-o", metavar="NAME", help="Run only this controller (repeatable).", show_default=False),
    ] = None,
    set_: Annotated[
        Optional[list[str]],
        typer.Option(
            "--set", "-s", metavar="KEY=VALUE", show_default=False,
            help="Override a scenario value, validated like the file (repeatable), e.g. "
            "--set sim.duration=2 --set controllers.inftsmc.zeta=90.",
        ),
    ] = None,
    runs_dir: RunsDir = None,
    json_out: JsonOpt = False,
    quiet: QuietOpt = False,
    replay: Annotated[bool, typer.Option("--replay", help="Write the run's Rerun recording (replay.rrd) after it.")] = False,
    name: Annotated[Optional[str], typer.Option("--name", metavar="NAME", show_default=False,
                                                help="Name the run (refs accept name:NAME).")] = None,
    tag: Annotated[Optional[list[str]], typer.Option("--tag", "-t", metavar="TAG", show_default=False,
                                                     help="Tag the run (repeatable; refs accept tag:TAG).")] = None,
    note: Annotated[Optional[str], typer.Option("--note", metavar="TEXT", show_default=False,
                                                help="A note kept with the run.")] = None,
    view: Annotated[bool, _RUN_VIEW] = False,
    connect: Annotated[Optional[str], _RUN_CONNECT] = None,
) -> None:
    """Run every controller of a scenario (or those named) and store the run.

    Prints a metrics table and the run id. The run directory holds the resolved scenario, a manifest, the metrics and the MCAP signal log. Ctrl-C (or SIGTERM) stops the run and keeps everything simulated so far (exit 130, 143 for SIGTERM).
    """
    stopper = _Stopper()
    stopper.install()
    reporter: RunReporter | None = None
    import gc

    gc.disable()  # startup imports (numba, pydantic) create no garbage worth collecting: ~5% faster
    try:
        from ftclab.store.annotations import new_annotations
        from ftclab.store.runner import execute, plan_run

        notes = new_annotations(name, tag or (), note)  # checked before anything runs
        plan = plan_run(scenario, only=only or (), overrides=set_ or ())
        root = rs.runs_dir(runs_dir)
        if root.exists() and not root.is_dir():
            raise FtclabError("is not a directory", file=str(root))
        if stopper.signum is not None:
            warn(f"{stopper.name} before the run started: nothing was written")
            raise typer.Exit(stopper.exit_code)
        err_console = console(stderr=True)
        from ftclab.sim.engine import kernel_cached

        if not quiet and not kernel_cached(len(plan.scenario.plant.q0)):
            err_console.print("[dim]first run: compiling the simulation kernel for this number of joints "
                              "(10-20 s, cached afterwards)[/]")
        from ftclab.sim.lawgen import compiled

        n = len(plan.scenario.plant.q0)
        new = sorted({c.type for c in plan.controllers if not compiled(c.spec, n, c.params)})
        if not quiet and new:
            err_console.print(f"[dim]compiling the law{'s' if len(new) > 1 else ''} {', '.join(new)} for {n} joints "
                              "(a few seconds each, cached afterwards)[/]")
        live = None
        if view or connect is not None:  # checked before anything is simulated or stored
            from ftclab.views.live import LiveRun, live_target

            live = LiveRun(live_target(view, connect), plan, warn)
        reporter = run_reporter(quiet, err_console)
        stopper.notice = reporter.notice
        if live is not None:  # the recording is named after the run once its id exists
            started = reporter.run_started

            def run_started(run_id: str, run_dir: Path, plan_: Any) -> None:
                live.named(run_id)
                started(run_id, run_dir, plan_)

            reporter.run_started = run_started  # type: ignore[method-assign]
        if json_out:  # a law stuck in a call, abandoned: the run kept is reported all the same
            stdout = sys.stdout  # (the runner sends what laws print to stderr meanwhile)

            def report(kept: Any) -> None:
                with contextlib.redirect_stdout(stdout):
                    print_json(_outcome_json(kept))

            stopper.on_abandoned = report
        try:
            outcome = execute(
                plan, root, reporter=reporter, should_stop=stopper.should_stop, argv=State.argv,
                stop_reason=lambda: stopper.name or None, annotations=notes, stopper=stopper,
                on_logged=live.on_chunk if live is not None else None,
            )
        finally:
            if live is not None:
                live.close()
    finally:
        gc.enable()
        if reporter is not None:
            reporter.close()
        stopper.restore()
    State.fast_exit = True
    code = stopper.exit_code if stopper.signum is not None else 0
    if json_out:
        print_json(_outcome_json(outcome))
        raise typer.Exit(code)
    con = console()
    sc = plan.scenario
    faults = f", {len(sc.faults)} fault(s)" if sc.faults else ""
    title = f"[bold]{sc.name}[/]  [dim]{sc.description}  ({sc.sim.duration:g} s{faults})[/]"
    con.print(metrics_table(outcome.metrics, title=title, late_window=sc.metrics.late_window,
                            settle_band=sc.metrics.settle_band))
    con.print()
    status = "[green]complete[/]" if outcome.status == "complete" else f"[yellow]{outcome.status}[/]"
    con.print(f"run [bold cyan]{outcome.run_id}[/]  {status} in {duration(outcome.manifest.get('wall_time'))}"
              f"  → {outcome.run_dir}")
    if outcome.status == "interrupted":
        got = [f"{k} to t = {v['t_stop']:g} s" for k, v in outcome.manifest["controllers"].items()
               if v["status"] != "not run"]
        notrun = [k for k, v in outcome.manifest["controllers"].items() if v["status"] == "not run"]
        con.print(f"[yellow]interrupted by {outcome.manifest.get('interrupted_by') or 'a signal'}[/]: kept "
                  f"{', '.join(got) or 'nothing simulated'}" + (f"; not run: {', '.join(notrun)}" if notrun else ""))
    short = outcome.run_id
    if replay:
        _replay(outcome.run_dir, None, con)
    con.print(f"[dim]next:[/] ftclab show {short}\n      ftclab compare {short} --plot {sc.name}.png")
    raise typer.Exit(code)


def _outcome_json(outcome: Any) -> dict[str, Any]:
    return {
        "run_id": outcome.run_id,
        "run_dir": str(outcome.run_dir),
        "status": outcome.status,
        "interrupted_by": outcome.manifest.get("interrupted_by"),
        "controllers": outcome.manifest["controllers"],
        "metrics": outcome.metrics,
    }


# ----------------------------------------------------------------------------- replay


def _replay(run_dir: Path, out: Optional[Path], con: "Console", runs_root: Optional[Path] = None) -> Path:

    from ftclab.views.replay import replay_run

    t0 = time.perf_counter()
    path = replay_run(Path(run_dir), out, runs_root=runs_root, warn=warn)
    con.print(f"replay written in {time.perf_counter() - t0:.2f} s → {path}", soft_wrap=True)
    con.print(f"open it with: rerun {path}", soft_wrap=True, highlight=False)
    return path


@app.command("replay")
def replay_cmd(
    run_: RunArg,
    out: Annotated[Optional[str], typer.Option("--output", "-o", metavar="FILE.rrd",
                                               help="Where to write the recording (default: RUN/replay.rrd).",
                                               show_default=False)] = None,
    runs_dir: RunsDir = None,
    view: Annotated[bool, _REPLAY_VIEW] = False,
    connect: Annotated[Optional[str], _REPLAY_CONNECT] = None,
) -> None:
    """Replay a run's MCAP log into a Rerun recording: the arms moving beside their error traces."""
    from ftclab.store.resolve import resolve_run

    root = rs.runs_dir(runs_dir)
    info = resolve_run(run_, root)
    if view or connect is not None:
        if out is not None:
            raise FtclabError(f"--output {out}: a file, or a viewer ({'--view' if view else '--connect'}): not both")
        from ftclab.views.replay import stream_stored

        t0 = time.perf_counter()
        url = stream_stored(info.path, view, connect, warn=warn)
        console().print(f"replay sent in {time.perf_counter() - t0:.2f} s → {url}", soft_wrap=True, highlight=False)
        return
    target = None
    if out is not None:
        if not out.endswith(".rrd"):
            raise FtclabError("the output file must end in .rrd", file=out)
        target = Path(out)
    _replay(info.path, target, console(), root)


# ----------------------------------------------------------------------------- validate


@app.command()
@with_plugins
def validate(
    scenario: Annotated[str, typer.Argument(metavar="SCENARIO.toml", help="The scenario file.", show_default=False)],
    set_: Annotated[
        Optional[list[str]],
        typer.Option("--set", "-s", metavar="KEY=VALUE", help="Override a value, as for run.", show_default=False),
    ] = None,
    only: Annotated[
        Optional[list[str]], typer.Option("--only", "-o", metavar="NAME", help="As for run.", show_default=False)
    ] = None,
    print_resolved: Annotated[
        bool, typer.Option("--print", "-p", help="Print the resolved scenario (every default written out).")
    ] = False,
    json_out: JsonOpt = False,
) -> None:
    """Check a scenario file without running it."""
    from ftclab.store.runner import plan_run

    plan = plan_run(scenario, only=only or (), overrides=set_ or ())
    sc = plan.scenario
    if json_out:
        print_json({"file": scenario, "valid": True, "hash": plan.scenario_hash, "scenario": plan.resolved})
        return
    if print_resolved:
        sys.stdout.write(plan.resolved_toml)
        return
    faults = f", {len(sc.faults)} fault(s)" if sc.faults else ", no faults"
    ok = "\x1b[32m✓\x1b[0m" if isatty(sys.stdout) else "OK"
    sys.stdout.write(
        f"{ok} {scenario}: {sc.name}, {len(plan.controllers)} controller(s) ({', '.join(plan.labels)}), "
        f"{sc.sim.duration:g} s at step {sc.sim.step:g} s, {sc.plant.n} joints{faults}\n"
    )


# ----------------------------------------------------------------------------- runs / show


@app.command("runs")
def runs_cmd(
    runs_dir: RunsDir = None,
    where: Annotated[Optional[str], typer.Option(
        "--where", "-w", metavar="EXPR", show_default=False,
        help="Only the runs that fit, e.g. 'status == \"complete\" and metrics.inftsmc.rmse_late < 1e-3' "
        "(keys and operators: docs/runs.md).")] = None,
    sort: Annotated[Optional[str], typer.Option(
        "--sort", metavar="KEY[:desc]", show_default=False,
        help="Order by a key (runs without it last), e.g. metrics.inftsmc.rmse:desc \\[default: start time].")] = None,
    columns: Annotated[Optional[str], typer.Option(
        "--columns", "-c", metavar="K1,K2", show_default=False,
        help="The columns after the run id, e.g. name,scenario.sim.mode,metrics.inftsmc.rmse.")] = None,
    limit: Annotated[
        Optional[int], typer.Option("--limit", "-n", metavar="N", show_default=False, parser=whole_number,
                                    help="At most N runs: the N most recent, or the first N of --sort.")
    ] = None,
    campaign: Annotated[Optional[str], typer.Option(
        "--campaign", metavar="ID", show_default=False,
        help="Only the runs of this campaign (id, unique prefix or 'latest').")] = None,
    json_out: JsonOpt = False,
) -> None:
    """List the runs, campaigns' included (oldest first): id, scenario, overrides, tags, controllers, status.

    With --where, --sort, --columns and --limit it is a query over every run (an index in runs/.index.sqlite keeps it fast; the run directories stay the only record).
    """
    from ftclab.store import query as q
    from ftclab.store.index import open_index, select_runs

    root = rs.runs_dir(runs_dir)
    if root.exists() and not root.is_dir():
        raise FtclabError("is not a directory", file=str(root))
    if limit is not None and limit < 0:
        raise FtclabError(f"--limit {limit}: must be ≥ 0")
    camp = None
    if campaign is not None:
        from ftclab.studies.campaign.layout import resolve_campaign

        camp = resolve_campaign(campaign, root).name
    with open_index(root) as idx:
        shown = select_runs(idx, where=where, sort=sort, limit=limit, campaign=camp)
        cols = q.parse_columns(columns, idx.known()) if columns is not None else None
        values = idx.all_values(shown)
    for e in shown:
        for w in values[e.rel].get("_warnings") or []:
            warn(w)
    if json_out:
        out = []
        for e in shown:
            v = values[e.rel]
            item = {
                "id": v.get("id", e.path.name), "path": str(e.path), "campaign": e.campaign,
                "scenario": v.get("_scenario"), "status": v.get("status"), "started_at": v.get("started"),
                "wall_time": v.get("wall"), "controllers": v.get("_ctrl") or {}, "overrides": v.get("overrides") or [],
                "name": v.get("name"), "tags": v.get("tags") or [], "note": v.get("note"),
                "error": v.get("_error"), "problems": v.get("_problems") or [],
            }
            if cols is not None:
                item["columns"] = {k: (e.campaign if k == "campaign" else v.get(k)) for k in cols}
            out.append(item)
        print_json(out)
        return
    con = console()
    if not shown:
        if idx.entries:
            con.print(f"no run fits (of {len(idx.entries)} in {root}/)")
        else:
            con.print(f"no runs in {root}/ yet: start one with  ftclab run SCENARIO.toml")
    else:
        con.print(_runs_table(shown, values, cols))
        if cols is None and any(
                st in ("interrupted", "diverged", "not run") for e in shown for st in (values[e.rel].get("_ctrl") or {}).values()):
            con.print("[dim]✗ diverged  ⏸ interrupted  – not run[/]")
        if len(shown) < len(idx.entries) and (where or limit is not None or camp):
            con.print(f"[dim]{len(shown)} of {len(idx.entries)} runs[/]")
    dirs = [root, *sorted({e.path.parent for e in idx.entries if e.campaign is not None})]
    for d in dirs:
        for p in rs.list_pending(d):
            state = f"in progress (pid {p.pid})" if p.alive else "unfinished, its process is gone (ftclab gc --unfinished)"
            con.print(f"[dim]{p.path}: {state}[/]")


_STYLE = {"complete": "green", "interrupted": "yellow", "unreadable": "red", "damaged": "red", "modified": "red"}


def _status_cell(v: dict[str, Any]) -> str:
    from rich.markup import escape

    status = str(v.get("status") or "?")
    style = _STYLE.get(status, "")
    text = status
    if v.get("_error_short"):
        text = f"unreadable: {v['_error_short']}"
    elif v.get("_problems"):
        text = f"{status}: {', '.join(v['_problems'])}"
    return f"[{style}]{escape(text)}[/]" if style else escape(text)


def _controllers_cell(v: dict[str, Any]) -> str:
    from rich.markup import escape

    out = []
    for k, st in (v.get("_ctrl") or {}).items():
        k = escape(k)
        out.append({"ok": k, "diverged": f"[red]{k}✗[/]", "interrupted": f"[yellow]{k}⏸[/]",
                    "not run": f"[dim]{k}–[/]"}.get(st, f"{k}({escape(str(st))})"))
    return ", ".join(out) or "—"


def _cell(key: str, value: Any) -> str:
    from rich.markup import escape

    if key == "started":
        return when(value)[5:16] if value else "—"
    if key == "wall":
        return duration(value)
    if key == "tags" or key == "overrides":
        return escape(" ".join(value)) if value else ""
    if value is None:
        return "[dim]—[/]"
    if isinstance(value, float):
        return fmt(value, key.startswith("metrics."))
    return escape(fmt(value))


def _short_campaign(cid: str | None) -> str:
    if not cid:
        return ""
    parts = cid.split("-", 2)
    return parts[2] if len(parts) == 3 and rs.looks_like_run_id(cid) else cid


def _runs_table(shown: list[Any], values: dict[str, dict[str, Any]], cols: list[str] | None) -> Any:
    """The table of ``ftclab runs``: the default columns, or the run id and ``--columns``."""
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    table = Table(box=box.SIMPLE_HEAD, show_edge=False, padding=(0, 1, 0, 0))
    table.add_column("run", style="cyan", no_wrap=True)
    if cols is not None:
        for k in cols:
            table.add_column(k, overflow="fold", justify="right" if k.startswith("metrics.") else "left")
        for e in shown:
            v = values[e.rel]
            cells = []
            for k in cols:
                if k == "campaign":
                    cells.append(escape(e.campaign or "—"))
                elif k == "status":
                    cells.append(_status_cell(v))
                else:
                    cells.append(_cell(k, v.get(k)))
            table.add_row(escape(e.path.name), *cells)
        return table
    any_campaign = any(e.campaign for e in shown)
    any_tags = any(values[e.rel].get("name") or values[e.rel].get("tags") for e in shown)
    if any_campaign:
        table.add_column("campaign", overflow="fold", min_width=8)
    table.add_column("scenario", no_wrap=True)
    table.add_column("overrides", overflow="fold", min_width=9)
    if any_tags:
        table.add_column("tags", overflow="fold", min_width=4)  # the name first, in bold
    table.add_column("controllers", overflow="fold", min_width=11)
    table.add_column("status", no_wrap=True)
    table.add_column("started", no_wrap=True)
    for e in shown:
        v = values[e.rel]
        row = [escape(e.path.name)]
        if any_campaign:  # its name and hex (the full id: --columns campaign, or --json)
            row.append(escape(_short_campaign(e.campaign)))
        row += [escape(str(v.get("_scenario") or "?")), _cell("overrides", v.get("overrides"))]
        if any_tags:
            name = f"[bold]{escape(v['name'])}[/] " if v.get("name") else ""
            row.append(name + _cell("tags", v.get("tags")))
        row += [_controllers_cell(v), _status_cell(v), _cell("started", v.get("started"))]
        table.add_row(*row)
    return table


@app.command()
def show(
    run_: RunArg,
    runs_dir: RunsDir = None,
    json_out: JsonOpt = False,
) -> None:
    """Print a run's manifest, its name, tags and note, and its metrics."""
    from ftclab.store.annotations import Annotations
    from ftclab.store.resolve import resolve_run

    info = resolve_run(run_, rs.runs_dir(runs_dir))
    try:
        notes = info.annotations
    except RunError as err:
        warn(str(err))
        notes = Annotations()
    metrics = info.metrics  # recomputed from the log when metrics.json is missing (then a warning says so)
    for w in info.warnings:  # the checks of the files first
        warn(w)
    if json_out:
        print_json({"run_id": info.run_id, "path": str(info.path), "manifest": info.manifest, "metrics": metrics,
                    "annotations": notes.to_dict()})
        return
    from rich.table import Table

    m = info.manifest
    con = console()
    status = m.get("status", "?")
    if info.unfinished:
        status = "unfinished (process killed)"
    style = {"complete": "green", "interrupted": "yellow"}.get(status, "red")
    con.print(f"run [bold cyan]{info.run_id}[/]  [{style}]{status}[/]"
              + (f" by {m['interrupted_by']}" if m.get("interrupted_by") else ""))
    grid = Table.grid(padding=(0, 2))
    grid.add_column(style="dim", no_wrap=True)
    grid.add_column()
    sc = m.get("scenario") or {}
    from rich.markup import escape

    if notes.name is not None:
        grid.add_row("name", f"[bold]{escape(notes.name)}[/]")
    if notes.tags:
        grid.add_row("tags", escape(" ".join(notes.tags)))
    if notes.note:
        grid.add_row("note", escape(notes.note))
    grid.add_row("scenario", f"[bold]{sc.get('name', '?')}[/]  {sc.get('description', '')}")
    grid.add_row("file", f"{sc.get('file', '?')}  (hash {str(sc.get('hash', '?'))[:19]}…)")
    if sc.get("overrides"):
        grid.add_row("overrides", "  ".join(sc["overrides"]))
    if sc.get("only"):
        grid.add_row("only", ", ".join(sc["only"]))
    grid.add_row("seed", str(m.get("seed")))
    ctrl = m.get("controllers") or {}
    if ctrl:
        grid.add_row("controllers", ",  ".join(
            f"{k} ({v.get('type', '?')}) {v.get('status', '?')}"
            + (f" {duration(v['wall_time'])}" if isinstance(v.get("wall_time"), (int, float)) else "")
            for k, v in ctrl.items()))
    grid.add_row("command", str(m.get("command", "?")))
    grid.add_row("started", f"{when(m.get('started_at'))}   ended {when(m.get('ended_at'))}   "
                 f"wall {duration(m.get('wall_time'))}")
    g = m.get("git")
    if g:
        dirty = " [yellow](dirty)[/]" if g.get("dirty") else ""
        grid.add_row("git", f"{(g.get('commit') or '?')[:12]}{dirty}  {g.get('root', '')}")
    fg = m.get("ftclab_git")
    if fg:
        dirty = " [yellow](dirty)[/]" if fg.get("dirty") else ""
        grid.add_row("ftclab git", f"{(fg.get('commit') or '?')[:12]}{dirty}  {fg.get('root', '')}")
    v = m.get("versions") or {}
    py = (m.get("python") or {}).get("version", "?")
    plat = m.get("platform") or {}
    grid.add_row("versions", ", ".join(f"{k} {val}" for k, val in v.items() if val) + f", Python {py}")
    grid.add_row("platform", f"{plat.get('system', '?')} {plat.get('release', '')} {plat.get('machine', '')}, "
                 f"{plat.get('cpus', '?')} CPUs, host {plat.get('node', '?')}")
    files = []
    for name in (rs.SCENARIO_FILE, rs.MANIFEST_FILE, rs.METRICS_FILE, rs.SIGNALS_FILE):
        p = info.path / name
        if p.exists():
            size = p.stat().st_size
            note = "".join(f" [red]({pr.kind}: {pr.reason})[/]" for pr in info.problems if pr.file == name)
            if name == rs.SIGNALS_FILE and info.unfinished and not rs.log_has_footer(p):
                note = " [red](no footer: writer killed)[/]"
            files.append(f"{name} {_size(size)}{note}")
        else:
            files.append(f"[red]{name} missing[/]")
    grid.add_row("files", "  ".join(files))
    grid.add_row("path", str(info.path))
    con.print(grid)
    met = _scenario_metrics(info.path)
    con.print(metrics_table(metrics, late_window=met.get("late_window"), settle_band=met.get("settle_band")))


def _scenario_metrics(run_dir: Path) -> dict[str, Any]:
    from ftclab.store.reader import read_scenario

    try:
        data = read_scenario(run_dir)
    except RunError:  # show prints what it has; the table then uses its defaults
        return {}
    m = data.get("metrics")
    return m if isinstance(m, dict) else {}


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"  # pragma: no cover


from ftclab.cli import tracking as _tracking  # noqa: E402,F401  (tag, note, rm, restore, gc, campaigns: after these)
