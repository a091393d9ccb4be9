"""The ftclab command line: run scenarios into tracked runs, list, show and compare them.

Startup is kept fast: only typer and the standard library are imported here; the numeric stack
(numpy, numba, pydantic, mcap, matplotlib) and rich are imported inside the commands that need
them. User errors (:class:`ftclab.errors.FtclabError`, bad command lines) print one line and exit
2; internal errors exit 1 with a short message (the traceback with ``--debug``).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from ftclab.version import __version__
from ftclab.store import runstore as rs
from ftclab.errors import FtclabError
from ftclab.cli.progress import isatty, run_reporter
from ftclab.store.stopper import Stopper

if TYPE_CHECKING:  # pragma: no cover
    from rich.console import Console

    from ftclab.store.runner import Plan

EXIT_USER = 2
EXIT_INTERNAL = 1


class _State:
    debug = False
    argv: list[str] | None = None
    fast_exit = False  # the run is stored: skip the interpreter's slow teardown of numba/LLVM


app = typer.Typer(
    name="ftclab",
    help="Fault-tolerant sliding-mode control lab: simulate robot arms under faults, keep every "
    "run (resolved scenario, manifest, metrics, MCAP signal log) and compare runs.",
    epilog="Examples:  ftclab run scenarios/fault.toml  ·  ftclab runs  ·  ftclab compare latest --plot e.png",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ftclab {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
    debug: Annotated[
        bool, typer.Option("--debug", help="Show the traceback of internal errors (also: FTCLAB_DEBUG=1).")
    ] = False,
) -> None:
    if debug:
        _State.debug = True


RunsDir = Annotated[
    Optional[str],
    typer.Option(
        "--runs-dir", metavar="DIR", envvar=rs.ENV_RUNS_DIR, show_envvar=True,
        help="Directory of the runs \\[default: ./runs].",
    ),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print machine-readable JSON on stdout.")]


# ----------------------------------------------------------------------------- output helpers


def _console(stderr: bool = False) -> "Console":
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    width = None
    if not isatty(stream):
        width = int(os.environ.get("COLUMNS", 0) or 100)
    return Console(file=stream, highlight=False, width=width, soft_wrap=False)


def _print_json(data: Any) -> None:
    sys.stdout.write(json.dumps(data, indent=2, ensure_ascii=False, default=str) + "\n")
    sys.stdout.flush()


def _warn(message: str) -> None:
    prefix = "\x1b[33mwarning:\x1b[0m " if isatty(sys.stderr) else "warning: "
    sys.stderr.write(f"{prefix}{message}\n")
    sys.stderr.flush()


def _error_line(message: str) -> None:
    prefix = "\x1b[1;31merror:\x1b[0m " if isatty(sys.stderr) else "error: "
    sys.stderr.write(f"{prefix}{' '.join(message.split())}\n")
    sys.stderr.flush()


def fmt(x: Any, sci: bool = False) -> str:
    """A number for a table: scientific for errors and very small or large values."""
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, (list, tuple)):
        return ", ".join(fmt(v, sci) for v in x) if x else "—"
    if isinstance(x, (int, float)):
        if x != x:
            return "nan"
        if x == 0:
            return "0"
        a = abs(x)
        if sci or a < 1e-2 or a >= 1e5:
            return f"{x:.2e}"
        return f"{x:.4g}"
    return str(x)


def compact(x: Any) -> str:
    """A number for the narrow metrics table: 3 significant digits, scientific outside [0.01, 1e5)."""
    if isinstance(x, (list, tuple)):
        return ", ".join(compact(v) for v in x) if x else "—"
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return fmt(x)
    a = abs(x)
    if x == 0 or x != x:
        return fmt(x)
    if a < 1e-2 or a >= 1e5:
        return f"{x:.2e}"
    return f"{x:.3g}" if a < 1e4 else f"{x:.0f}"


def _status_text(m: dict[str, Any]) -> str:
    status = m.get("status", "?")
    t_stop = m.get("t_stop")
    if status == "ok":
        return "[green]ok[/]"
    if status == "diverged":
        return f"[bold red]diverged[/] {compact(t_stop)} s"
    if status == "interrupted":
        return f"[yellow]interrupted[/] {compact(t_stop)} s"
    if status == "not run":
        return "[dim]not run[/]"
    return status


def _when(iso: str | None) -> str:
    if not iso:
        return "—"
    return iso[:19].replace("T", " ")


def _duration(s: float | None) -> str:
    if s is None:
        return "—"
    if s < 60:
        return f"{s:.2f} s" if s < 10 else f"{s:.1f} s"
    m, sec = divmod(int(round(s)), 60)
    return f"{m} min {sec:02d} s" if m < 60 else f"{m // 60} h {m % 60:02d} min"


def metrics_table(metrics: dict[str, Any], title: str | None = None, late_window: float | None = None,
                  settle_band: float | None = None) -> Any:
    """The compact per-controller table of run and show (fits 100 columns)."""
    from rich import box
    from rich.table import Table

    ov = {k: (v.get("overall") or {}) for k, v in metrics.items()}
    has_fault = any("max_abs_e_after_fault" in o for o in ov.values())
    has_rho = any("rho_hat_final" in o for o in ov.values())
    has_lam = any("lambda_hat_final" in o for o in ov.values())
    late = f"the last {late_window:g} s" if late_window else "the late window"
    band = f"|e| < {settle_band:g} rad" if settle_band else "|e| in the band"
    caption = (f"RMSE over all joints; late: over {late}; max|e| fault: after the first fault onset; "
               f"settle: {band} for good (— never); peak|u|: commanded torque; Λ̂, ρ̂: final estimates")
    table = Table(box=box.SIMPLE_HEAD, show_edge=False, padding=0)  # the box puts one space between columns
    table.add_column("controller", style="bold", no_wrap=True)
    table.add_column("status", no_wrap=True)
    num = dict(justify="right", no_wrap=True)
    table.add_column("RMSE\nrad", **num)
    table.add_column("late\nrad", **num)
    if has_fault:
        table.add_column("max|e|\nfault", **num)
    table.add_column("settle\ns", **num)
    table.add_column("peak|u|\nN m", **num)
    if has_lam:
        table.add_column("Λ̂\nend", **num)
    if has_rho:
        table.add_column("ρ̂\nend", **num)
    for label, m in metrics.items():
        o = ov[label]
        row = [label, _status_text(m), fmt(o.get("rmse"), True), fmt(o.get("rmse_late"), True)]
        if has_fault:
            row.append(fmt(o.get("max_abs_e_after_fault"), True))
        row += [compact(o.get("settling_time")), compact(o.get("peak_u"))]
        if has_lam:
            row.append(compact(o.get("lambda_hat_final")))
        if has_rho:
            row.append(compact(o.get("rho_hat_final")))
        table.add_row(*row)
    from rich.console import Group
    from rich.text import Text

    parts: list[Any] = [Text.from_markup(title)] if title else []
    return Group(*parts, table, Text(caption, style="dim"))


# ----------------------------------------------------------------------------- run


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


@app.command()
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
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress output.")] = False,
    replay: Annotated[bool, typer.Option("--replay", help="Write the run's Rerun recording (replay.rrd) after it.")] = False,
) -> None:
    """Run every controller of a scenario (or those named) and store the run.

    Prints a metrics table and the run id. The run directory holds the resolved scenario, a manifest, the metrics and the MCAP signal log. Ctrl-C (or SIGTERM) stops the run and keeps everything simulated so far (exit 130, 143 for SIGTERM).
    """
    stopper = _Stopper()
    stopper.install()
    reporter: Any = None
    import gc

    gc.disable()  # startup imports (numba, pydantic) create no garbage worth collecting: ~5% faster
    try:
        from ftclab.store.runner import execute, plan_run

        plan = plan_run(scenario, only=only or (), overrides=set_ or ())
        root = rs.runs_dir(runs_dir)
        if root.exists() and not root.is_dir():
            raise FtclabError("is not a directory", file=str(root))
        if stopper.signum is not None:
            _warn(f"{stopper.name} before the run started: nothing was written")
            raise typer.Exit(stopper.exit_code)
        err_console = _console(stderr=True)
        from ftclab.sim.engine import kernel_cached

        if not quiet and not kernel_cached(len(plan.scenario.plant.q0)):
            err_console.print("[dim]first run: compiling the simulation kernel for this number of joints "
                              "(10-20 s, cached afterwards)[/]")
        reporter = run_reporter(quiet, err_console)
        stopper.notice = getattr(reporter, "notice", None)
        outcome = execute(
            plan, root, reporter=reporter, should_stop=stopper.should_stop, argv=_State.argv,
            stop_reason=lambda: stopper.name or None,
        )
    finally:
        gc.enable()
        if reporter is not None and hasattr(reporter, "close"):
            reporter.close()
        stopper.restore()
    _State.fast_exit = True
    code = stopper.exit_code if stopper.signum is not None else 0
    if json_out:
        _print_json({
            "run_id": outcome.run_id,
            "run_dir": str(outcome.run_dir),
            "status": outcome.status,
            "interrupted_by": outcome.manifest.get("interrupted_by"),
            "controllers": outcome.manifest["controllers"],
            "metrics": outcome.metrics,
        })
        raise typer.Exit(code)
    con = _console()
    sc = plan.scenario
    faults = f", {len(sc.faults)} fault(s)" if sc.faults else ""
    title = f"[bold]{sc.name}[/]  [dim]{sc.description}  ({sc.sim.duration:g} s{faults})[/]"
    con.print(metrics_table(outcome.metrics, title=title, late_window=sc.metrics.late_window,
                            settle_band=sc.metrics.settle_band))
    con.print()
    status = "[green]complete[/]" if outcome.status == "complete" else f"[yellow]{outcome.status}[/]"
    con.print(f"run [bold cyan]{outcome.run_id}[/]  {status} in {_duration(outcome.manifest.get('wall_time'))}"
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


# ----------------------------------------------------------------------------- replay


def _replay(run_dir: Path, out: Optional[Path], con: "Console") -> Path:
    import time

    from ftclab.views.replay import replay_run

    t0 = time.perf_counter()
    path = replay_run(Path(run_dir), out)
    con.print(f"replay written in {time.perf_counter() - t0:.2f} s → {path}", soft_wrap=True)
    con.print(f"open it with: rerun {path}", soft_wrap=True, highlight=False)
    return path


@app.command("replay")
def replay_cmd(
    run_: Annotated[str, typer.Argument(metavar="RUN", help="Run id, unique prefix, run directory or 'latest'.",
                                        show_default=False)],
    out: Annotated[Optional[str], typer.Option("--output", "-o", metavar="FILE.rrd",
                                               help="Where to write the recording (default: RUN/replay.rrd).",
                                               show_default=False)] = None,
    runs_dir: RunsDir = None,
) -> None:
    """Replay a run's MCAP log into a Rerun recording: the arms moving beside their error traces."""
    info = rs.resolve_run(run_, rs.runs_dir(runs_dir))
    target = None
    if out is not None:
        if not out.endswith(".rrd"):
            raise FtclabError("the output file must end in .rrd", file=out)
        target = Path(out)
    _replay(info.path, target, _console())


# ----------------------------------------------------------------------------- validate


@app.command()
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
        _print_json({"file": scenario, "valid": True, "hash": plan.scenario_hash, "scenario": plan.resolved})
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
    limit: Annotated[
        Optional[int], typer.Option("--limit", "-n", metavar="N", help="Only the N most recent runs.", show_default=False)
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """List the runs (oldest first): id, scenario, controllers, status, time."""
    root = rs.runs_dir(runs_dir)
    if root.exists() and not root.is_dir():
        raise FtclabError("is not a directory", file=str(root))
    runs = rs.list_runs(root)
    pending = rs.list_pending(root)
    if limit is not None:
        runs = runs[-limit:] if limit > 0 else []
    if json_out:
        _print_json([
            {
                "id": r.run_id,
                "path": str(r.path),
                "scenario": r.scenario_name,
                "status": r.status,
                "started_at": r.manifest.get("started_at"),
                "wall_time": r.manifest.get("wall_time"),
                "controllers": {k: v.get("status") for k, v in r.controllers().items()},
                "error": r.error,
            }
            for r in runs
        ])
        return
    con = _console()
    if not runs:
        con.print(f"no runs in {root}/ yet: start one with  ftclab run SCENARIO.toml")
    else:
        from rich import box
        from rich.table import Table

        table = Table(box=box.SIMPLE_HEAD, show_edge=False, padding=(0, 1, 0, 0))
        table.add_column("run", style="cyan", no_wrap=True)
        table.add_column("scenario")
        table.add_column("controllers", overflow="fold")
        table.add_column("status")
        table.add_column("started", no_wrap=True)
        table.add_column("wall", justify="right", no_wrap=True)
        for r in runs:
            ctrls = []
            for k, v in r.controllers().items():
                st = v.get("status")
                ctrls.append({"ok": k, "diverged": f"[red]{k}✗[/]", "interrupted": f"[yellow]{k}⏸[/]",
                              "not run": f"[dim]{k}–[/]"}.get(st, f"{k}({st})"))
            status = r.status
            style = {"complete": "green", "interrupted": "yellow", "unreadable": "red"}.get(status, "")
            table.add_row(r.run_id, r.scenario_name, ", ".join(ctrls) or "—",
                          f"[{style}]{status}[/]" if style else status,
                          _when(r.manifest.get("started_at"))[5:16], _duration(r.manifest.get("wall_time")))
        con.print(table)
        if any(r.status == "interrupted" for r in runs) or any("diverged" in str(r.controllers()) for r in runs):
            con.print("[dim]✗ diverged  ⏸ interrupted  – not run[/]")
    for p in pending:
        state = f"in progress (pid {p.pid})" if p.alive else "unfinished, its process is gone"
        con.print(f"[dim]{p.path}: {state}[/]")


@app.command()
def show(
    run_: Annotated[str, typer.Argument(metavar="RUN", help="Run id, unique prefix, run directory or 'latest'.",
                                        show_default=False)],
    runs_dir: RunsDir = None,
    json_out: JsonOpt = False,
) -> None:
    """Print a run's manifest and metrics."""
    info = rs.resolve_run(run_, rs.runs_dir(runs_dir))
    metrics = rs.read_metrics(info.path)
    warnings: list[str] = []
    if metrics is None:
        from ftclab.views.compare import load_run

        rd = load_run(info, signals=False)
        metrics, warnings = rd.metrics, rd.warnings
    for w in warnings:
        _warn(w)
    if json_out:
        _print_json({"run_id": info.run_id, "path": str(info.path), "manifest": info.manifest, "metrics": metrics})
        return
    from rich.table import Table

    m = info.manifest
    con = _console()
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
            + (f" {_duration(v['wall_time'])}" if isinstance(v.get("wall_time"), (int, float)) else "")
            for k, v in ctrl.items()))
    grid.add_row("command", str(m.get("command", "?")))
    grid.add_row("started", f"{_when(m.get('started_at'))}   ended {_when(m.get('ended_at'))}   "
                 f"wall {_duration(m.get('wall_time'))}")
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
            note = ""
            if name == rs.SIGNALS_FILE:
                note = "" if _has_footer(p) else " [red](no footer: writer killed)[/]"
            files.append(f"{name} {_size(size)}{note}")
        else:
            files.append(f"[red]{name} missing[/]")
    grid.add_row("files", "  ".join(files))
    grid.add_row("path", str(info.path))
    con.print(grid)
    met = _scenario_metrics(info.path)
    con.print(metrics_table(metrics, late_window=met.get("late_window"), settle_band=met.get("settle_band")))


def _scenario_metrics(run_dir: Path) -> dict[str, Any]:
    import tomllib

    try:
        data = tomllib.loads((run_dir / rs.SCENARIO_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    m = data.get("metrics")
    return m if isinstance(m, dict) else {}


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"  # pragma: no cover


def _has_footer(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 16:
                return False
            f.seek(-8, os.SEEK_END)
            return f.read(8) == b"\x89MCAP0\r\n"
    except OSError:
        return False


# ----------------------------------------------------------------------------- compare


@app.command()
def compare(
    runs: Annotated[
        list[str],
        typer.Argument(metavar="RUN", help="One run (its controllers), or several (the same controllers "
                       "across runs), or a campaign. Run id, unique prefix, run directory, 'latest', "
                       "'latest~N' or 'campaign:latest'.",
                       show_default=False),
    ],
    plot: Annotated[
        Optional[str],
        typer.Option("--plot", metavar="FILE.png", help="Overlay e and ė per joint, fault onsets marked.",
                     show_default=False),
    ] = None,
    only: Annotated[
        Optional[list[str]],
        typer.Option("--only", "-o", metavar="NAME", help="Only this controller (repeatable).", show_default=False),
    ] = None,
    joints: Annotated[bool, typer.Option("--joints", "-j", help="Also per-joint metrics.")] = False,
    log: Annotated[bool, typer.Option("--log", help="Plot |e| and |ė| on a log scale.")] = False,
    runs_dir: RunsDir = None,
    json_out: JsonOpt = False,
) -> None:
    """Compare metrics side by side with differences, then the scenario keys that differ."""
    from ftclab.views import compare as cmp

    if plot is not None:
        p = Path(plot)
        if p.suffix.lower() not in (".png", ".pdf", ".svg"):
            raise FtclabError("--plot: the file must end in .png, .pdf or .svg", file=plot)
        if not p.parent.exists():
            raise FtclabError(f"--plot: no such directory {p.parent}", file=plot)
    root = rs.runs_dir(runs_dir)
    if len(runs) == 1:
        from ftclab.studies.sweep import compare_campaign, find_campaign

        camp = find_campaign(runs[0], root)
        if camp is not None:
            compare_campaign(camp, controllers=only or None, json_out=json_out, console=_console())
            return
    infos = [rs.resolve_run(r, root) for r in runs]
    data = [cmp.load_run(i, signals=True) for i in infos]
    comp = cmp.build_comparison(data, controllers=only or None, joints=joints)
    for rd in data:
        for w in rd.warnings:
            _warn(w)
        if rd.info.unfinished:
            _warn(f"{rd.info.path}: an unfinished run (its process was killed)")
    plotted = cmp.plot(comp, plot, log=log) if plot is not None else None
    if json_out:
        out = cmp.to_json(comp)
        out["plot"] = str(plotted) if plotted else None
        _print_json(out)
        return
    _print_comparison(comp)
    if plotted:
        _console().print(f"plot → {plotted}")


def _print_comparison(comp: Any) -> None:
    from rich import box
    from rich.table import Table

    from ftclab.views.compare import differences

    con = _console()
    if not comp.single:
        legend = Table.grid(padding=(0, 2))
        for i, r in enumerate(comp.runs):
            m = r.info.manifest
            legend.add_row(f"[bold]{comp.letters[i]}[/]", f"[cyan]{r.run_id}[/]", str(r.resolved.get("name", "")),
                           " ".join((m.get("scenario") or {}).get("overrides") or []))
        con.print(legend)
    for g in comp.groups:
        two = len(g.columns) == 2
        table = Table(title=f"[bold]{g.title}[/]", title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
        table.add_column("metric", no_wrap=True)
        table.add_column("unit", style="dim", no_wrap=True)
        for c in g.columns:
            table.add_column(c.title, justify="right", no_wrap=True)
        if two:
            table.add_column(f"Δ {g.columns[1].title}−{g.columns[0].title}", justify="right", no_wrap=True)
            table.add_column("Δ %", justify="right", no_wrap=True)
        for row in g.rows:
            diffs = differences(row)
            nums = row.numbers()
            cells = []
            best = None
            if row.lower_better and len([x for x in nums if x is not None]) > 1:
                cand = [x for x in nums if x is not None]
                best = min(cand) if len(set(cand)) > 1 else None
            for j, v in enumerate(row.values):
                text = _status_text({"status": v, "t_stop": _stop_of(comp, g, j)}) if row.key == "status" else fmt(v, row.sci)
                if best is not None and nums[j] == best:
                    text = f"[bold green]{text}[/]"
                if not two and j > 0 and diffs[j][1] is not None and row.key not in ("status", "t_stop"):
                    text += f" [dim]{_pct(diffs[j][1])}[/]"
                cells.append(text)
            if two:
                d, r = diffs[1]
                if row.key in ("status",) or d is None:
                    cells += ["", ""]
                else:
                    cells += [fmt(d, row.sci) if d != 0 else "0", _pct(r)]
            table.add_row(row.label, row.unit, *cells)
        con.print(table)
    for lab, where in comp.unpaired:
        con.print(f"[dim]{lab}: only in run {', '.join(where)} (nothing to compare it with)[/]")
    if not comp.single:
        if comp.scenario_diff:
            table = Table(title="[bold]scenario keys that differ[/]", title_justify="left", box=box.SIMPLE_HEAD,
                          pad_edge=False)
            table.add_column("key", no_wrap=True)
            for i in range(len(comp.runs)):
                table.add_column(comp.letters[i], justify="right")
            for key, values in comp.scenario_diff:
                table.add_row(key, *[("[dim]absent[/]" if v is None else _toml_value(v)) for v in values])
            con.print(table)
        else:
            con.print("[dim]the resolved scenarios are identical[/]")


def _pct(r: float | None) -> str:
    if r is None:
        return "—"
    a = abs(r) * 100
    if a == 0:
        return "0%"
    if a >= 1000:  # a ratio reads better than +13635788%
        return f"×{1 + r:.3g}"
    if a < 0.01:
        return f"{r * 100:+.1e}%"
    if a < 10:
        return f"{r * 100:+.2f}%"
    return f"{r * 100:+.0f}%"


def _stop_of(comp: Any, g: Any, j: int) -> Any:
    c = g.columns[j]
    m = comp.runs[c.run].metrics.get(c.label) or {}
    return m.get("t_stop")


def _toml_value(v: Any) -> str:
    from ftclab.views.compare import TableSummary

    if isinstance(v, TableSummary):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}" if abs(v) < 1e16 else repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


# ----------------------------------------------------------------------------- entry point


# Commands that live with their concept; their modules import the heavy stack only when run.
from ftclab.cli.reproduce import register as _register_reproduce  # noqa: E402
from ftclab.studies.sweep import register as _register_sweep  # noqa: E402

_register_reproduce(app)
_register_sweep(app)


def _click_exceptions() -> tuple[type[BaseException], type[BaseException], type[BaseException]]:
    from typer._click import exceptions as ce

    return ce.ClickException, typer.Abort, getattr(ce, "NoArgsIsHelpError", ())  # type: ignore[return-value]


def _light_coercion() -> None:
    """Coerce plain str/int/bool parameters without pydantic.

    typer >= 0.2x validates every parameter that is not an already-parsed flag through a
    pydantic TypeAdapter, and importing pydantic costs ~0.1 s of startup (a third of
    ``ftclab runs``). Strings, integers and booleans need no pydantic; any other annotation (or
    another typer layout) keeps typer's own coercion.
    """
    try:
        from dataclasses import dataclass as _dc

        from typer._coercion import RuntimeParam
        from typer.core import _TyperParameter
    except ImportError:  # pragma: no cover - other typer versions
        return
    if getattr(_TyperParameter, "_ftclab_light", False):
        return
    truthy = {"1": True, "true": True, "yes": True, "on": True, "0": False, "false": False, "no": False, "off": False}

    @_dc(frozen=True)
    class _Light(RuntimeParam):  # type: ignore[misc]
        kind: type = str

        def _coerce_value(self, value: Any, param: Any, ctx: Any) -> Any:
            if isinstance(value, (list, tuple)):
                return [self._one(v, param, ctx) for v in value]
            return self._one(value, param, ctx)

        def _one(self, value: Any, param: Any, ctx: Any) -> Any:
            if self.kind is str:
                return str(value)
            if self.kind is bool:
                if isinstance(value, bool):
                    return value
                if str(value).lower() in truthy:
                    return truthy[str(value).lower()]
                raise typer.BadParameter(f"{value!r} is not true or false", ctx=ctx, param=param)
            try:
                return int(value)
            except (TypeError, ValueError):
                raise typer.BadParameter(f"{value!r} is not a whole number", ctx=ctx, param=param) from None

    kinds = {str: str, list[str]: str, int: int, bool: bool}
    original = _TyperParameter.get_runtime_param

    def get_runtime_param(self: Any) -> Any:
        if getattr(self, "_runtime_param", 1) is None:
            desc = getattr(self, "type_descriptor", None)
            kind = kinds.get(getattr(desc, "annotation", None))
            if kind is not None and getattr(desc, "file_annotation", None) is None:
                try:
                    self._runtime_param = _Light(parameter_info=desc.parameter_info, annotation=desc.annotation,
                                                 kind=kind)
                except TypeError:  # pragma: no cover - RuntimeParam changed
                    pass
        return original(self)

    _TyperParameter.get_runtime_param = get_runtime_param  # type: ignore[method-assign]
    _TyperParameter._ftclab_light = True  # type: ignore[attr-defined]


def _exit_now(code: int) -> None:
    """Exit without the interpreter teardown (~0.2 s with numba loaded); everything is written."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        return  # let the normal path report it
    os._exit(code)


def main(argv: list[str] | None = None) -> int:
    """Console entry point: returns the exit code (0 ok, 1 internal error, 2 user error, 130/143 signal)."""
    args = list(sys.argv[1:] if argv is None else argv)
    cut = args.index("--") if "--" in args else len(args)
    _State.debug = os.environ.get("FTCLAB_DEBUG", "") not in ("", "0")
    if "--debug" in args[:cut]:
        _State.debug = True
        args = [a for i, a in enumerate(args) if not (a == "--debug" and i < cut)]
    _State.argv = ["ftclab", *args]
    _light_coercion()
    command = typer.main.get_command(app)
    click_exc, abort, no_args = _click_exceptions()
    try:
        rv = command.main(args=args, prog_name="ftclab", standalone_mode=False)
        code = rv if isinstance(rv, int) else 0
        if argv is None and _State.fast_exit:
            _exit_now(code)
        return code
    except FtclabError as err:
        _error_line(str(err))
        return EXIT_USER
    except click_exc as err:  # type: ignore[misc]
        if no_args and isinstance(err, no_args):  # the help was printed while raising it
            return EXIT_USER
        msg = err.format_message()  # type: ignore[attr-defined]
        ctx = getattr(err, "ctx", None)
        where = f"{ctx.command_path}: " if ctx is not None else ""
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        _error_line(f"{where}{msg.rstrip('.')}{hint}")
        return int(getattr(err, "exit_code", EXIT_USER) or EXIT_USER)
    except (KeyboardInterrupt, abort):  # type: ignore[misc]
        sys.stderr.write("interrupted\n")
        return 130
    except BrokenPipeError:
        try:  # stdout was closed (e.g. piped into head): no noise at exit
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except OSError:
            pass
        return 141
    except SystemExit as err:
        return err.code if isinstance(err.code, int) else (0 if err.code is None else 1)
    except Exception as err:  # an internal error: short message, traceback with --debug
        if _State.debug:
            import traceback

            traceback.print_exc()
        where = ""
        tb = err.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        if tb is not None:
            where = f" at {Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}"
        _error_line(f"internal error: {type(err).__name__}: {err}{where}")
        if not _State.debug:
            sys.stderr.write("(this is a bug in ftclab; run again with --debug for the traceback)\n")
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
