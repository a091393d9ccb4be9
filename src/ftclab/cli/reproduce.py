"""The ``ftclab reproduce`` command: its options; the work is in :mod:`ftclab.studies.paper`.

Heavy imports stay inside the command, so that registering it costs the CLI's start-up nothing.
"""

from __future__ import annotations

import sys
from typing import Annotated, Optional

import typer

from ftclab.cli.app import app
from ftclab.cli.plugins import with_plugins
from ftclab.cli.common import QuietOpt, RunsDir, whole_number
from ftclab.cli.progress import JobLines, campaign_reporter
from ftclab.studies.paper import DEFAULT_OUT, DEFAULT_SCENARIOS


@app.command("reproduce")
@with_plugins
def reproduce_command(
    out: Annotated[str, typer.Option("--out", metavar="DIR", help="Where the figures, report.md and "
                                     "summary.json go.")] = DEFAULT_OUT,
    runs_dir: RunsDir = None,
    scenarios: Annotated[str, typer.Option("--scenarios", metavar="DIR",
                                           help="Directory of normal.toml, fault.toml, tloe.toml.")] = DEFAULT_SCENARIOS,
    set_: Annotated[
        Optional[list[str]],
        typer.Option("--set", "-s", metavar="KEY=VALUE", hidden=True,
                     help="Override applied to every scenario (controllers.X.* only where X exists; "
                     "STEM:KEY=VALUE for one scenario), e.g. --set sim.duration=4 for a quick check."),
    ] = None,
    job: Annotated[Optional[list[str]], typer.Option("--job", metavar="NAME", hidden=True,
                                                     help="Run only these jobs (repeatable).")] = None,
    part: Annotated[str, typer.Option("--part", metavar="all|paper|beyond|tuned",
                                      help="paper: the paper's runs, claims and figures; beyond: the realism studies "
                                      "and the modern baselines; all: both; tuned: every law tuned on the realistic "
                                      "profiles and judged on held-out cases (report_tuned.md; not part of all).")] = "all",
    budget: Annotated[
        Optional[int],
        typer.Option("--budget", metavar="N", show_default=False, parser=whole_number,
                     help="--part tuned: trials per law and profile \\[default: 20: about a minute on 2 cores]."),
    ] = None,
    workers: Annotated[
        Optional[int],
        typer.Option("--workers", "-w", metavar="N", show_default=False, parser=whole_number,
                     help="Worker processes of the realism studies' campaigns (--part tuned: trials at once) "
                     "\\[default: the number of cores]."),
    ] = None,
    quiet: QuietOpt = False,
) -> None:
    """Reproduce the paper: run its scenarios, check its claims with numbers, draw its figures.

    Runs scenarios/normal.toml, fault.toml and tloe.toml, and the variants the claims need (other baseline gains, a finer RK4 step, the Λ̂ dead zone, the reaching phase logged at every step, the 1 kHz sampled controller), as tracked runs in the runs directory; reads them back from their MCAP logs and writes the paper's figures, report.md (metrics, claims judged with numbers, the finite-time bounds beside the measured times, the sampled-mode audit, the errata) and summary.json into --out. Beyond the paper, it runs the ten realism studies (the shipped sweeps scenarios/sweeps/beyond_{torque_limit,period,mismatch,encoder,lag}.toml and beyond_panda_*.toml, as campaigns: claim 2 under torque limits, a digital controller, model error, encoders and actuator lag, on the paper's arm and the Panda) and the modern baselines. The paper's part takes about 20 s, the studies about 4 min on 2 cores (plus ~20 s per arm the first time, to compile the kernel). --part paper or --part beyond runs one half and writes report_paper.md or report_beyond.md (and summary_*.json), leaving a whole report.md in --out alone. --part tuned (not part of all) tunes every law on the realistic profiles scenarios/profiles/*_realistic.toml with --budget trials each, judges them on held-out cases and re-judges claim 2 (report_tuned.md, docs/profiles.md): about a minute with the default budget on 2 cores.
    """

    def say(text: str) -> None:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()

    from ftclab.errors import FtclabError
    from ftclab.studies.paper.claims import verdict
    from ftclab.studies.paper.realism_section import PAPER
    from ftclab.studies.paper.reproduce import reproduce

    if workers is not None and workers < 1:
        raise FtclabError(f"--workers {workers}: must be ≥ 1")
    if budget is not None and part != "tuned":
        raise FtclabError("--budget is the tuned comparison's trials per law: use it with --part tuned")
    if budget is not None and budget < 1:
        raise FtclabError(f"--budget {budget}: must be ≥ 1")
    res = reproduce(out, runs_dir, scenarios=scenarios, overrides=set_ or (), jobs=job or None, part=part,
                    workers=workers, budget=budget, progress=None if quiet else say,
                    reporter=None if quiet else (lambda i, n, j: JobLines(i, n, j, say)),
                    study_reporter=lambda i, n, st: campaign_reporter(quiet))
    w = max((len(verdict(c.holds)) for c in res.claims), default=0)
    for prof in (res.tuned or {}).get("profiles", []):
        for c in prof["claim2"]:
            typer.echo(f"tuned, {prof['arm']}: claim 2 ({c.numbers['proposed']}) {verdict(c.holds)}: {c.measured}")
    for c in res.claims if part not in ("beyond", "tuned") else ():
        typer.echo(f"claim {c.number}: {verdict(c.holds):<{w}}  {c.statement}")
        for v in c.variants:
            typer.echo(f"         {verdict(v.holds):<{w}}  variant: {v.label}")
    for r in res.realism or ():
        if PAPER in r["thresholds"]:
            typer.echo(f"beyond: {r['arm']}, {r['effect']}: claim 2 {r['thresholds'][PAPER]['sentence']}")
    typer.echo(f"report: {res.report}")
    typer.echo(f"figures: {', '.join(f.name for f in res.figures) or 'none'} in {res.out}/")
