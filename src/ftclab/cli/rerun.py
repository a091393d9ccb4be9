"""``ftclab rerun RUN [--verify]``: run a stored run's resolved scenario again, and check it reproduced."""

from __future__ import annotations

from typing import Annotated, Any

import typer

from ftclab.cli.app import State, app
from ftclab.cli.common import (JsonOpt, QuietOpt, RunArg, RunsDir, console, duration, metrics_table, print_json,
                               warn)
from ftclab.cli.progress import RunReporter, run_reporter
from ftclab.store import runstore as rs
from ftclab.store.stopper import Stopper

EXIT_DIFFERS = 1
"""--verify found a difference (the issue's contract: 0 reproduced exactly, 1 differs, 2 a user error)."""


@app.command("rerun")
def rerun_cmd(
    run_: RunArg,
    verify_: Annotated[bool, typer.Option(
        "--verify", help="Compare every logged signal and metric with the original: 'reproduced exactly' "
        "(exit 0) or the first difference (exit 1).")] = False,
    runs_dir: RunsDir = None,
    json_out: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Run a stored run again: its resolved scenario, with the same controllers, as a new run.

    Warns (one line each) when the git commit, the dirty flag or package versions differ from the original's manifest. Ctrl-C stops the rerun like a run (kept, no verification).
    """
    from ftclab.store.reader import Run
    from ftclab.store.resolve import open_run
    from ftclab.store.rerun import RERUN_OF_KEY, plan_rerun, provenance_changes, verify
    from ftclab.store.runner import execute

    root = rs.runs_dir(runs_dir)
    original = open_run(run_, root)
    for w in original.warnings:
        warn(w)
    plan = plan_rerun(original)
    if plan.scenario_hash != (original.manifest.get("scenario") or {}).get("hash"):
        warn(f"the stored scenario resolves differently with this ftclab (hash {plan.scenario_hash[:19]}…, "
             f"the original's {str((original.manifest.get('scenario') or {}).get('hash'))[:19]}…)")
    stopper = Stopper()
    stopper.install()
    reporter: RunReporter | None = None
    try:
        reporter = run_reporter(quiet, console(stderr=True))
        outcome = execute(plan, root, reporter=reporter, should_stop=lambda: stopper.signum is not None,
                          argv=State.argv, stop_reason=lambda: stopper.name or None,
                          extra={RERUN_OF_KEY: original.id}, stopper=stopper)
    finally:
        if reporter is not None:
            reporter.close()
        stopper.restore()
    State.fast_exit = True
    changes = provenance_changes(original.manifest, outcome.manifest)
    for line in changes:
        warn(line)
    result: dict[str, Any] = {"run_id": outcome.run_id, "run_dir": str(outcome.run_dir), "rerun_of": original.id,
                              "status": outcome.status, "provenance": changes, "verify": None}
    code = 0
    lines: list[str] = []
    if stopper.signum is not None:
        code = stopper.exit_code
        if verify_:
            warn(f"{stopper.name}: the rerun was stopped, nothing verified")
    elif verify_:
        found = verify(original, Run(outcome.run_id, outcome.run_dir, manifest=outcome.manifest).load())
        result["verify"] = found.as_dict()
        lines = found.lines()
        code = 0 if found.exact else EXIT_DIFFERS
    if json_out:
        print_json(result)
        raise typer.Exit(code)
    con = console()
    if not quiet:
        sc = plan.scenario
        con.print(metrics_table(outcome.metrics, title=f"[bold]{sc.name}[/]  [dim]rerun of {original.id}[/]",
                                late_window=sc.metrics.late_window, settle_band=sc.metrics.settle_band))
        con.print()
    status = "[green]complete[/]" if outcome.status == "complete" else f"[yellow]{outcome.status}[/]"
    con.print(f"rerun of {original.id}: run [bold cyan]{outcome.run_id}[/]  {status} in "
              f"{duration(outcome.manifest.get('wall_time'))}  → {outcome.run_dir}", soft_wrap=True)
    for line in lines:
        con.print(line, soft_wrap=True, markup=False)
    raise typer.Exit(code)
