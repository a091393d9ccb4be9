"""The sweep command: run every point of a sweep file as a campaign, print its outcome.

Imports only typer at module level: the studies (pydantic, numpy, the workers) load when the
command runs, so ``ftclab --help`` stays fast.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional, Sequence

import typer

from ftclab.cli.app import app
from ftclab.cli.plugins import with_plugins
from ftclab.cli.common import JsonOpt, QuietOpt, RunsDir, live_options, whole_number
from ftclab.cli.progress import campaign_reporter, isatty
from ftclab.errors import FtclabError, RunError

if TYPE_CHECKING:  # pragma: no cover
    from ftclab.studies.campaign.run import CampaignOutcome

_VIEW, _CONNECT = live_options("each point as it is stored", "a recording per point (needs log = full)")


@app.command("sweep")
@with_plugins
def sweep_cmd(
    sweep_file: Annotated[str, typer.Argument(metavar="SWEEP.toml", help="The sweep file.", show_default=False)],
    workers: Annotated[
        Optional[int],
        typer.Option("--workers", "-w", metavar="N", show_default=False, parser=whole_number,
                     help="Local worker processes \\[default: the number of cores]."),
    ] = None,
    scheduler: Annotated[
        Optional[str],
        typer.Option("--scheduler", metavar="ADDRESS", show_default=False,
                     help="Run the points on a Dask distributed cluster, e.g. tcp://host:8786 "
                     "(pip install 'ftclab\\[dask]')."),
    ] = None,
    resume: Annotated[
        Optional[str],
        typer.Option("--resume", "-r", metavar="CAMPAIGN", show_default=False,
                     help="Continue a campaign: its id, a unique prefix, its directory or 'latest'; "
                     "points already done are skipped."),
    ] = None,
    set_: Annotated[
        Optional[list[str]],
        typer.Option("--set", "-s", metavar="KEY=VALUE", show_default=False,
                     help="Override a value of the base scenario for every point (repeatable)."),
    ] = None,
    log: Annotated[
        Optional[str],
        typer.Option("--log", metavar="full|metrics", show_default=False,
                     help="Override the sweep file's log: full (tracked runs with MCAP logs) or metrics."),
    ] = None,
    runs_dir: RunsDir = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Validate every point and print the plan; run nothing.")] = False,
    plots: Annotated[bool, typer.Option("--plots", help="Also draw plots/<axis>.png, each metric against each "
                                        "axis (about 1 s more); with --resume of a finished campaign, "
                                        "only that.")] = False,
    quiet: QuietOpt = False,
    json_out: JsonOpt = False,
    view: Annotated[bool, _VIEW] = False,
    connect: Annotated[Optional[str], _CONNECT] = None,
) -> None:
    """Run a sweep or Monte Carlo campaign: every point of SWEEP.toml, in parallel.

    Points run on local worker processes (or a Dask cluster with --scheduler) under runs/<campaign>/; the metrics land in campaign.parquet (CSV without pyarrow) and summary.md, with paired statistics against the reference controller (and, with --plots, plots against each axis). Ctrl-C (or SIGTERM) stops the campaign and keeps every point finished (exit 130, 143); --resume CAMPAIGN continues it, skipping the points done.
    """
    code = run_command(sweep_file, workers=workers, scheduler=scheduler, resume=resume, overrides=set_ or (),
                       log=log, runs_dir=runs_dir, dry_run=dry_run, quiet=quiet, json_out=json_out, plots=plots,
                       view=view, connect=connect)
    if code:
        raise typer.Exit(code)


def run_command(sweep_file: str, *, workers: int | None = None, scheduler: str | None = None,
                resume: str | None = None, overrides: Sequence[str] = (), log: str | None = None,
                runs_dir: str | None = None, dry_run: bool = False, quiet: bool = False,
                json_out: bool = False, argv: Sequence[str] | None = None, plots: bool = False, view: bool = False,
                connect: str | None = None) -> int:
    """The body of ``ftclab sweep``: returns the exit code (FtclabError for user errors)."""
    if workers is not None and workers < 1:
        raise FtclabError(f"--workers {workers}: must be ≥ 1")
    if log is not None and log not in ("full", "metrics"):
        raise FtclabError(f"--log {log}: expected full or metrics")
    if scheduler is not None and workers is not None:
        raise FtclabError("--workers is for local processes; the cluster's workers are its own (drop --workers)")
    if not dry_run and scheduler is None:
        from ftclab.studies.campaign.backends import prestart_workers

        # first: the workers' preload (the kernel, ~1 s) overlaps this process's imports and validation
        prestart_workers()
    from ftclab.store import runstore as rs
    from ftclab.studies.campaign import run as cp
    from ftclab.studies.campaign.layout import resolve_campaign
    from ftclab.studies.sweep import controller_labels, load_sweep

    root = rs.runs_dir(runs_dir)
    if root.exists() and not root.is_dir():
        raise FtclabError("is not a directory", file=str(root))
    resume_dir = resolve_campaign(resume, root) if resume else None
    t0 = time.perf_counter()
    sw, points = load_sweep(sweep_file, overrides)
    if log is not None:
        sw.log = log
    t_expand = time.perf_counter() - t0
    if dry_run:
        plan = {"file": sweep_file, "name": sw.name, "base": str(sw.base), "points": len(points),
                "controllers": controller_labels(points), "log": sw.log,
                "axes": [{"name": a.name, "kind": a.kind, "keys": a.keys, "levels": a.size} for a in sw.axes]
                + ([{"name": "random", "kind": "random", "keys": sw.random.keys, "samples": sw.samples}]
                   if sw.random else []),
                "distinct": len({p.hash for p in points}), "validated_in": t_expand}
        if json_out:
            sys.stdout.write(json.dumps(plan, indent=2) + "\n")
        else:
            axes = ", ".join(f"{a['name']} ({a.get('levels', a.get('samples'))})" for a in plan["axes"]) or "none"
            sys.stdout.write(f"{sweep_file}: {len(points)} points × {len(plan['controllers'])} controllers "
                             f"({', '.join(plan['controllers'])}); axes: {axes}; log = {sw.log}; "
                             f"all valid ({t_expand:.2f} s)\n")
        return 0
    reporter = campaign_reporter(quiet)
    points_live = None
    if view or connect is not None:  # checked before any point runs
        from ftclab.cli.common import warn
        from ftclab.views.live import live_target
        from ftclab.views.replay import PointStream

        if sw.log != "full":
            raise FtclabError(f"{'--view' if view else '--connect'}: the points' signals are not logged (log = "
                              f"{sw.log!r}): add --log full", file=sweep_file)
        points_live = PointStream(live_target(view, connect), warn)
        started, done = reporter.started, reporter.point_done

        def on_started(campaign_id: str, cdir: Path, *args: object) -> None:
            points_live.started(campaign_id, cdir)
            started(campaign_id, cdir, *args)  # type: ignore[arg-type]

        def on_point(ok: bool) -> None:
            points_live.point_done()
            done(ok)

        reporter.started, reporter.point_done = on_started, on_point  # type: ignore[method-assign]
    try:
        outcome = cp.run_campaign(sw, points, root, workers=workers, scheduler=scheduler, resume=resume_dir,
                                  reporter=reporter,
                                  argv=argv if argv is not None else ["ftclab", *sys.argv[1:]],
                                  cli_overrides=list(overrides), handle_signals=True, plots=plots)
    finally:
        if points_live is not None:
            points_live.close()
    _tag_runs(outcome)
    if json_out:
        sys.stdout.write(json.dumps(cp.outcome_json(outcome), indent=2, ensure_ascii=False, default=str) + "\n")
    else:
        print_outcome(outcome)
    return outcome.exit_code


def _tag_runs(o: "CampaignOutcome") -> None:
    """Tag the campaign's runs (log = "full") ``sweep`` and ``campaign:<id>``, so refs and queries find them."""
    from ftclab.store import runstore as rs
    from ftclab.store.annotations import tag_runs

    try:
        dirs = [Path(e.path) for e in os.scandir(o.dir) if e.is_dir() and rs.looks_like_run_id(e.name)]
    except OSError:
        return
    tag_runs(dirs, ["sweep", f"campaign:{o.campaign_id}"])


def print_outcome(o: "CampaignOutcome") -> None:
    """The campaign's paired statistics, then one line of counts, its errors, its files, how to continue."""
    from rich.console import Console
    from rich.markup import escape

    from ftclab.studies.campaign import report as cr
    from ftclab.studies.campaign.layout import PLOTS_DIR

    width = None if isatty(sys.stdout) else int(os.environ.get("COLUMNS", 0) or 100)
    con = Console(highlight=False, width=width, soft_wrap=False)
    if o.stats:
        cr.print_statistics(o.stats, con, title=f"[bold]{o.campaign_id}[/]")
    style = {"complete": "green", "interrupted": "yellow"}.get(o.status, "red")
    con.print(f"campaign [bold cyan]{o.campaign_id}[/]  [{style}]{o.status}[/]: {o.points} points "
              f"({o.executed} run, {o.skipped} done before or duplicate, {o.failed} failed"
              + (f", {o.not_run} not run" if o.not_run else "") + f") in {o.wall:.1f} s on {o.executor}")
    for e in o.errors:
        con.print(f"  [red]{escape(e)}[/]", soft_wrap=True)
    outs = [str(p.name) for p in (o.table, o.summary) if p is not None]
    if o.plots:
        outs.append(f"{PLOTS_DIR}/ ({len(o.plots)} plots)")
    con.print(escape(f"  → {o.dir}/  {', '.join(outs)}"), soft_wrap=True)
    if o.plots_command and o.status == "complete":
        con.print(f"[dim]plots:[/] {escape(o.plots_command)}", soft_wrap=True)
    if o.status != "complete":
        con.print(f"[dim]continue:[/] ftclab sweep {_sweep_arg(o)} --resume {o.campaign_id}", soft_wrap=True)


def _sweep_arg(o: "CampaignOutcome") -> str:
    """The sweep file as the campaign recorded it (for the continue line)."""
    from ftclab.studies.campaign.layout import read_campaign

    try:
        return str(read_campaign(o.dir)["sweep"]["file"])
    except (RunError, KeyError, TypeError):
        return "SWEEP.toml"
