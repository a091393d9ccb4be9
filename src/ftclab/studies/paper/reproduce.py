"""``ftclab reproduce``: the paper's figures, its claims checked with numbers, the theory beside them.

Runs the paper's three scenarios (``normal``, ``fault``, ``tloe``) as ordinary tracked runs, plus
the variants the claims need (:mod:`.jobs`), reads every run back from its MCAP log (:mod:`.runs`),
and writes into the output directory (default ``reports/paper/``):

* ``fig3.png`` … ``fig9.png``, ``fig_rho.png``, ``fig_theory.png``, ``fig_sampled.png`` (:mod:`.figures`);
* ``report.md`` (:mod:`.report`): the metrics per scenario, the paper's claims 1-4 stated, measured
  and judged (:mod:`.claims`); beyond the paper, claim 2 under the realism studies (campaigns of the
  shipped ``beyond_*`` sweeps, :mod:`.realism_section`) and against three modern baselines
  (:mod:`.beyond`); the finite-time bounds (22) and (13) beside the measured times
  (:mod:`.theory_cases`), the sampled-versus-continuous audit (:mod:`.audit`), and the errata as
  applied in these runs;
* ``summary.json``: the same numbers, machine-readable.

With ``part`` "paper" or "beyond" the two are ``report_<part>.md`` and ``summary_<part>.json``.
``part`` "tuned" (not part of "all": it tunes 16 laws) writes ``report_tuned.md``: every law tuned on the
realistic profiles and judged on held-out cases (:mod:`.tuned`), with ``fig_tuned.png``.

Progress goes to the caller's callbacks; this module writes nothing else and never imports the
command line. Only the standard library at import time; numpy, matplotlib and the simulation stack
are imported inside the functions that need them.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

from ftclab.studies.paper import DEFAULT_OUT, DEFAULT_SCENARIOS
from ftclab.studies.paper.audit import audit
from ftclab.studies.paper.beyond import beyond
from ftclab.studies.paper.claims import (CLAIM2_FACTOR, RHO_TOL, SETTLE_REL, UNSTABLE_RAD, Claim, claim1, claim2,
                                         claim3, claim4, verdict)
from ftclab.studies.paper.figures import make_figures
from ftclab.studies.paper.jobs import ALT_GAINS, DEADZONE, Job, Study, plan_jobs, plan_studies
from ftclab.studies.paper.realism_section import realism_figures, study_result
from ftclab.studies.paper.report import report_name, write_report
from ftclab.studies.paper.runs import JobRun, read_run
from ftclab.studies.paper.theory_cases import CONVERGED_RAD, REACH_FRACTION, TheoryCase, theory_case

if TYPE_CHECKING:  # pragma: no cover
    from ftclab.store.runner import Reporter
    from ftclab.studies.campaign.reporter import Reporter as CampaignReporter

#: Makes the runner's Reporter for one job: (index from 1, number of jobs, the job).
ReporterFactory = Callable[[int, int, Job], "Reporter"]
#: Makes the campaign Reporter of one realism study: (index from 1, number of studies, the study).
StudyReporterFactory = Callable[[int, int, Study], "CampaignReporter"]


@dataclass
class Reproduction:
    """What :func:`reproduce` wrote and computed."""

    out: Path
    report: Path
    summary: Path
    figures: list[Path]
    runs: dict[str, JobRun]
    claims: list[Claim]
    theory: list[TheoryCase]
    audits: list[dict[str, Any]]
    beyond: dict[str, Any] | None = None
    #: per realism study run: :func:`ftclab.studies.paper.realism_section.study_result`
    realism: list[dict[str, Any]] | None = None
    #: the tuned comparison (:func:`ftclab.studies.paper.tuned.run_tuned`), for part "tuned"
    tuned: dict[str, Any] | None = None


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if hasattr(x, "tolist"):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


def analyse(runs: dict[str, JobRun]) -> tuple[list[Claim], list[TheoryCase], list[dict[str, Any]]]:
    """The claims, the theory cases and the audits, computed from the runs."""
    g = runs.get
    claims = [claim1(g("normal"), g("normal_alt"), g("normal_fine"), g("normal_alt_fine")), claim2(g("fault"), g("fault_alt"), g("fault_sampled")),
              claim3(g("normal"), g("fault"), g("normal_deadzone"), g("fault_deadzone")),
              claim4(g("tloe"), g("tloe_sampled"))]
    cases = [c for c in (theory_case("normal", g("normal_reach"), g("normal")),
                         theory_case("fault", g("fault_reach"), g("fault"))) if c is not None]
    audits = [a for a in (audit(g("fault"), g("fault_sampled")), audit(g("tloe"), g("tloe_sampled"))) if a is not None]
    return claims, cases, audits


def _git_short() -> str | None:
    import subprocess

    try:
        p = subprocess.run(["git", "-C", str(Path(__file__).resolve().parent), "rev-parse", "--short", "HEAD"],
                           capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return p.stdout.strip() if p.returncode == 0 else None


def reproduce(out: str | os.PathLike[str] = DEFAULT_OUT, runs_dir: str | os.PathLike[str] | None = None, *,
              scenarios: str | os.PathLike[str] = DEFAULT_SCENARIOS, overrides: Sequence[str] = (),
              jobs: Sequence[str] | None = None, part: str = "all", figures: bool = True,
              workers: int | None = None, progress: Callable[[str], None] | None = None,
              reporter: ReporterFactory | None = None,
              study_reporter: StudyReporterFactory | None = None, budget: int | None = None) -> Reproduction:
    """Run the reproduction and write the report. Raises FtclabError for user errors.

    ``overrides`` apply to every scenario (``controllers.X.*`` only where X exists; ``stem:key=value``
    to one scenario), before each job's own overrides: e.g. ``sim.duration=4`` for short runs.
    ``jobs``: a subset of :data:`ftclab.studies.paper.jobs.JOB_KEYS` and
    :data:`~ftclab.studies.paper.jobs.STUDY_KEYS` (default: every one of ``part``, "all", "paper" or
    "beyond"); claims whose runs are missing are reported as not evaluated. ``workers``: processes
    of the studies' campaigns (default: the number of cores). ``progress`` receives the reproduction's
    own progress lines; ``reporter(i, n, job)`` gives the runner's Reporter of the i-th of n runs and
    ``study_reporter(i, n, study)`` the campaign Reporter of a study (default: silent). ``part`` "tuned":
    the tuned comparison alone, ``budget`` trials per law (default :data:`ftclab.studies.paper.tuned.DEFAULT_BUDGET`),
    ``workers`` trials at once.
    """
    from ftclab.version import __version__
    from ftclab.store import runstore as rs
    from ftclab.errors import FtclabError
    from ftclab.store.annotations import Annotations
    from ftclab.store.output import check_output_dir, write_output
    from ftclab.store.runner import execute
    from ftclab.store.stopper import Stopper
    from ftclab.studies.campaign.run import run_campaign

    say = progress or (lambda s: None)
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise FtclabError("is not a directory", file=str(out_dir))
    root = rs.runs_dir(runs_dir)
    if root.exists() and not root.is_dir():
        raise FtclabError("is not a directory", file=str(root))
    check_output_dir(out_dir, runs_root=root, field="--out")  # before the runs: not into a run's directory
    skipped: list[str] = []
    if part == "tuned":  # its own runs: the tunes and the held-out cases (studies/paper/tuned.py)
        if jobs or overrides:
            raise FtclabError("--part tuned runs the tuned comparison only: --job and --set are for the other parts")
        planned, studies = [], []
    else:
        planned = plan_jobs(Path(scenarios), overrides, jobs, part)
        studies = plan_studies(Path(scenarios), overrides, jobs, part, skipped)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FtclabError(f"cannot create the output directory: {err.strerror or err}", file=str(out_dir)) from None
    say(f"ftclab reproduce: {len(planned)} runs and {len(studies)} studies into {root}/, report into {out_dir}/ "
        "(the first run after an install compiles the simulation kernel: about 15 s per arm)")
    runs: dict[str, JobRun] = {}
    t_start = time.perf_counter()
    for i, p in enumerate(planned, 1):
        argv = ["ftclab", "run", str(p.path), *[a for ov in p.overrides for a in ("--set", ov)],
                *[a for c in p.plan.only for a in ("--only", c)]]
        tags = Annotations(tags=["reproduce", f"reproduce:{p.job.key}"])  # ftclab runs --where 'tags has "reproduce"'
        # Ctrl-C keeps the run, interrupted, as ftclab run does; a second one ends a law stuck in a call
        stopper = Stopper()
        stopper.install()
        try:
            outcome = execute(p.plan, root, reporter=reporter(i, len(planned), p.job) if reporter else None,
                              argv=argv, annotations=tags, should_stop=lambda: stopper.signum is not None,
                              stop_reason=lambda: stopper.name or None, stopper=stopper)
        finally:
            stopper.restore()
        if stopper.signum is not None:
            say(f"run {outcome.run_id} ({p.job.key}) interrupted by {stopper.name}, kept as interrupted")
            raise KeyboardInterrupt
        runs[p.job.key] = read_run(p.job, outcome.run_dir)
    realism = []
    for i, ps in enumerate(studies, 1):
        argv = ["ftclab", "sweep", str(ps.path), *[a for ov in ps.overrides for a in ("--set", ov)]]
        rep = study_reporter(i, len(studies), ps.study) if study_reporter else None
        said = run_campaign(ps.sweep, ps.points, root, workers=workers, reporter=rep, argv=argv,
                            cli_overrides=ps.overrides, handle_signals=True)
        if said.signum is not None:  # Ctrl-C or SIGTERM: the campaign kept what finished, resumable
            say(f"study {ps.study.key} interrupted; continue its campaign: ftclab sweep {ps.path} --resume "
                f"{said.campaign_id} --runs-dir {root}")
            raise KeyboardInterrupt
        realism.append({**study_result(ps.study, said.dir), "status": said.status, "errors": said.errors[:3],
                        "shadowed": ps.shadowed})
        say(f"study {i}/{len(studies)} {ps.study.key}: {said.points} points, {said.status}, {said.wall:.1f} s "
            f"(campaign {said.campaign_id})")
    tuned = None
    if part == "tuned":
        from ftclab.studies.paper.tuned import DEFAULT_BUDGET, run_tuned

        tuned = run_tuned(scenarios, out_dir, root, budget=budget or DEFAULT_BUDGET, workers=workers, progress=say)
    say(f"analysing {len(runs)} runs (read back from their MCAP logs) and {len(realism)} studies")
    claims, cases, audits = analyse(runs) if part != "tuned" else ([], [], [])
    modern = beyond(runs.get("fault_baselines"), runs.get("fault_baselines_sampled"), runs.get("fault"),
                    runs.get("fault_sampled"))
    figs = make_figures(out_dir, runs, claims, cases) if figures else []
    rfigs = realism_figures(out_dir, realism) if figures else []
    if tuned is not None and figures:
        from ftclab.studies.paper.tuned import tuned_figure

        rfigs += tuned_figure(out_dir, tuned)
    meta = {"when": time.strftime("%Y-%m-%d %H:%M:%S"), "version": __version__, "git": _git_short(), "part": part}
    report = write_report(out_dir, runs, claims, cases, audits, figs, list(overrides), meta, modern,
                          realism, skipped, rfigs, tuned=tuned)
    figs += rfigs
    summary = out_dir / report_name(part).replace("report", "summary").replace(".md", ".json")
    data = {"meta": meta, "overrides": list(overrides), "runs_dir": str(root),
            "runs": {k: {"id": r.id, "path": str(r.data.info.path), "purpose": r.job.purpose} for k, r in runs.items()},
            "claims": [{"number": c.number, "statement": c.statement, "criterion": c.criterion,
                        "verdict": verdict(c.holds), "holds": c.holds, "measured": c.measured, "runs": c.runs,
                        "variants": [{"label": v.label, "verdict": verdict(v.holds), "holds": v.holds,
                                      "measured": v.measured, "runs": v.runs} for v in c.variants],
                        "numbers": c.numbers} for c in claims],
            "theory": [{"case": t.case, "runs": t.runs, "numbers": t.numbers, "notes": t.notes} for t in cases],
            "audit": audits, "beyond": modern, "realism": realism, "realism_skipped": skipped,
            **({"tuned": _tuned_json(tuned)} if tuned is not None else {}),
            "figures": [f.name for f in figs],
            "criteria": {"claim2_factor": CLAIM2_FACTOR, "settle_rel": SETTLE_REL, "unstable_rad": UNSTABLE_RAD,
                         "rho_tol": RHO_TOL, "reach_fraction": REACH_FRACTION, "converged_rad": CONVERGED_RAD,
                         "deadzone": DEADZONE, "alt_gains": ALT_GAINS}}
    text = json.dumps(_jsonable(data), indent=2, ensure_ascii=False) + "\n"
    write_output(summary, lambda tmp: tmp.write_bytes(text.encode("utf-8")), streams=False, runs_root=root)
    say(f"done in {time.perf_counter() - t_start:.1f} s")
    return Reproduction(out_dir, report, summary, figs, runs, claims, cases, audits, modern, realism, tuned)


def _tuned_json(tuned: dict[str, Any]) -> dict[str, Any]:
    """The tuned comparison for summary.json: its claims as the paper's are written."""
    def claim(c: Claim) -> dict[str, Any]:
        return {"statement": c.statement, "criterion": c.criterion, "verdict": verdict(c.holds), "holds": c.holds,
                "measured": c.measured, "runs": c.runs, "proposed": c.numbers.get("proposed"),
                "variants": [{"label": v.label, "verdict": verdict(v.holds), "holds": v.holds,
                              "measured": v.measured} for v in c.variants]}

    return {**tuned, "profiles": [{**p, "claim2": [claim(c) for c in p["claim2"]]} for p in tuned["profiles"]]}
