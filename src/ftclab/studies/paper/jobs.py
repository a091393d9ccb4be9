"""The tracked runs of the paper's reproduction: the jobs, their overrides, and their planning.

A job is one ``ftclab run`` of a paper scenario (``normal``, ``fault``, ``tloe``) with the
overrides of what it is for: the scenario itself, or a variant a claim needs (other baseline gains,
a finer RK4 step, the Λ̂ dead zone, a finely logged reaching phase, the 1 kHz sampled controller).
Beyond the paper, ``fault_baselines`` (the fault case with three modern baselines added) runs in both
modes; its jobs are optional: a scenarios directory without that file skips them (unless they are
asked for by name). The realism studies (:data:`STUDIES`) are the shipped sweeps
``scenarios/sweeps/beyond_*.toml``, each run as a campaign; they are optional in the same way.
Every job and study belongs to a part (:data:`PARTS`): ``--part paper`` runs the paper's own runs,
``--part beyond`` the rest.
Only the standard library at import time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

#: The dead zone of the Λ̂ law used for the claim-3 variant (controllers.X.lambda_deadzone).
DEADZONE = 0.005
#: The alternative baseline gains of the claim-1/2 sensitivity runs: a slower sliding surface
#: (half the NTSMC β of s = e + β⁻¹ ė^[p/q]; twice the NFTSMC k2 of s = e + k1 e^[γ1] + k2 ė^[γ2]).
ALT_GAINS: dict[str, dict[str, float]] = {"ntsmc": {"beta": 0.5}, "nftsmc": {"k2": 1.0}}
#: Length of the finely logged reaching-phase runs, s (logged at every RK4 step).
REACH_WINDOW = 0.5
#: The RK4 step of the claim-1 step-sensitivity runs, s (the scenarios use 1e-4 s): with an exact
#: model the steady-state errors of the normal case are numerical floors that shrink with the step.
FINE_STEP = 2e-5
#: The controller types of the paper's scenarios: the proposed INFTSMC, its redundant form, the baselines.
PROPOSED, REDUNDANT, BASELINES = "inftsmc", "inftsmc_redundant", ("nftsmc", "ntsmc")
#: The modern baselines of the beyond-the-paper comparison (docs/controllers.md, § Modern baselines).
MODERN = ("sta", "asta", "fixed_time_ntsm")
#: The scenario of that comparison: the paper's fault case with the modern baselines added.
BEYOND_SCENARIO = "fault_baselines"


@dataclass(frozen=True)
class Job:
    """One tracked run of the reproduction: a scenario file, its overrides, what it is for."""

    key: str
    scenario: str  # file stem in the scenarios directory
    purpose: str
    overrides: tuple[str, ...] = ()
    only: tuple[str, ...] = ()
    optional: bool = False  # skipped when its scenario file is not in the scenarios directory
    part: str = "paper"


def _alt_overrides() -> tuple[str, ...]:
    return tuple(f"controllers.{c}.{k}={v:g}" for c, gains in ALT_GAINS.items() for k, v in gains.items())


JOBS: tuple[Job, ...] = (
    Job("normal", "normal", "Figs 3-4, 7a; claim 1"),
    Job("fault", "fault", "Figs 5-6, 7b; claims 2-3"),
    Job("tloe", "tloe", "Figs 8-9, ρ̂; claim 4"),
    Job("fault_sampled", "fault", "audit: 1 kHz sampled controller", ("sim.mode=sampled",)),
    Job("tloe_sampled", "tloe", "audit: 1 kHz sampled controller", ("sim.mode=sampled",)),
    Job("normal_alt", "normal", "claim 1 with the alternative baseline gains", _alt_overrides(), BASELINES),
    Job("fault_alt", "fault", "claim 2 with the alternative baseline gains", _alt_overrides(), BASELINES),
    Job("normal_fine", "normal", f"claim 1 with the RK4 step {FINE_STEP:g} s", (f"sim.step={FINE_STEP!r}",)),
    Job("normal_alt_fine", "normal", f"claim 1 with the alternative baseline gains and the step {FINE_STEP:g} s",
        (*_alt_overrides(), f"sim.step={FINE_STEP!r}"), BASELINES),
    Job("normal_deadzone", "normal", "claim 3 with the Λ̂ dead zone",
        (f"controllers.inftsmc.lambda_deadzone={DEADZONE:g}",), (PROPOSED,)),
    Job("fault_deadzone", "fault", "claim 3 with the Λ̂ dead zone",
        (f"controllers.inftsmc.lambda_deadzone={DEADZONE:g}",), (PROPOSED,)),
    Job("normal_reach", "normal", "theory: reaching phase logged at every step", (), (PROPOSED,)),
    Job("fault_reach", "fault", "theory: reaching phase logged at every step", (), (PROPOSED,)),
    Job("fault_baselines", BEYOND_SCENARIO, "beyond the paper: modern baselines in the fault case", optional=True,
        part="beyond"),
    Job("fault_baselines_sampled", BEYOND_SCENARIO, "beyond the paper: modern baselines, 1 kHz sampled controller",
        ("sim.mode=sampled",), optional=True, part="beyond"),
)
JOB_KEYS = tuple(j.key for j in JOBS)
#: What ``--part`` selects: the paper's own runs, the runs beyond it, or both.
PARTS = ("all", "paper", "beyond")


@dataclass(frozen=True)
class Study:
    """One realism study: a shipped sweep of ``scenarios/sweeps/``, run as a campaign.

    arm: the arm it runs on, as the report names it; effect: what the sweep makes realistic.
    """

    key: str  # file stem in scenarios/sweeps/
    arm: str
    effect: str
    part: str = "beyond"


_EFFECTS = (("torque_limit", "torque limit"), ("period", "controller period (sampled)"),
            ("mismatch", "model error"), ("encoder", "encoder resolution × position noise"), ("lag", "actuator lag"))
#: What the model-error sweep gets wrong on each arm.
_MISMATCH = {"paper arm": "model error (tool mass)", "Panda": "model error (every mass and inertia × scale)"}
#: The realism studies, the paper's arm first, then the Panda (its sweeps need the ``robots`` extra).
STUDIES: tuple[Study, ...] = tuple(
    Study(f"beyond_{prefix}{k}", arm, _MISMATCH[arm] if k == "mismatch" else e)
    for arm, prefix in (("paper arm", ""), ("Panda", "panda_")) for k, e in _EFFECTS)
STUDY_KEYS = tuple(s.key for s in STUDIES)


def override_for(assignment: str, stem: str, data: dict[str, Any]) -> str | None:
    """An extra override as it applies to one scenario, or None.

    ``stem:key=value`` applies to that scenario only; ``controllers.X.key=value`` only to the
    scenarios that have a controller X (so it cannot add a controller); anything else to all.
    """
    text = assignment.strip()
    head, sep, rest = text.partition(":")
    if sep and "=" not in head and "." not in head:
        if head != stem:
            return None
        text = rest.strip()
    key = text.partition("=")[0].strip()
    parts = key.split(".")
    if parts[0] == "controllers" and len(parts) >= 2 and parts[1] not in (data.get("controllers") or {}):
        return None
    return text


@dataclass
class Planned:
    """A job validated and planned, not started: its plan, scenario file and the overrides it runs with."""

    job: Job
    plan: Any  # ftclab.store.runner.Plan
    path: Path
    overrides: list[str]


def _wanted(jobs: Sequence[str] | None, part: str) -> list[str]:
    """The job and study keys to run: those named (any part), else every one of ``part``."""
    from ftclab.errors import FtclabError

    if part not in PARTS:
        raise FtclabError(f"--part {part}: expected one of {', '.join(PARTS)}, tuned")  # tuned: studies/paper/tuned.py
    if jobs:
        wanted = list(dict.fromkeys(jobs))
        for k in wanted:
            if k not in JOB_KEYS and k not in STUDY_KEYS:
                raise FtclabError(f"--job {k}: unknown; the jobs are {', '.join(JOB_KEYS + STUDY_KEYS)}")
        return wanted
    return [x.key for x in (*JOBS, *STUDIES) if part in ("all", x.part)]


def plan_jobs(scenarios: Path, extra: Sequence[str] = (), jobs: Sequence[str] | None = None,
              part: str = "all") -> list[Planned]:
    """Validate every run of the reproduction before any is started (raises FtclabError).

    ``jobs``: keys of :data:`JOBS` (and of :data:`STUDIES`, planned by :func:`plan_studies`); default:
    those of ``part``."""
    from ftclab.errors import FtclabError
    from ftclab.store.runner import plan_run
    from ftclab.sim.scenario import read_toml

    wanted = _wanted(jobs, part)
    if not scenarios.is_dir():
        raise FtclabError("no such scenarios directory (run from the project root or pass --scenarios DIR)",
                          file=str(scenarios))
    out = []
    for job in JOBS:
        if job.key not in wanted:
            continue
        path = scenarios / f"{job.scenario}.toml"
        if not path.exists() and job.optional and not jobs:
            continue  # asked for by name, a missing optional scenario is an error like any other
        if not path.exists():
            what = f"for the job {job.key}" if job.optional else "of the paper's scenarios"
            raise FtclabError(f"missing: reproduce needs {job.scenario}.toml {what} (pass --scenarios DIR)",
                              file=str(path))
        data = read_toml(path)
        ov = [a for a in (override_for(x, job.scenario, data) for x in extra) if a is not None]
        ov += list(job.overrides)
        labels = list((data.get("controllers") or {}).keys())
        only = [c for c in job.only if c in labels]
        if job.only and not only:
            continue  # the scenario lacks the controllers this variant is about
        if job.key.endswith("_reach"):
            base = plan_run(path, only=only, overrides=ov)
            step = base.scenario.sim.step
            window = min(REACH_WINDOW, base.scenario.sim.duration)
            window = max(step, round(window / step) * step)
            ov += [f"sim.duration={window!r}", f"sim.log_period={step!r}"]
        plan = plan_run(path, only=only, overrides=ov)
        out.append(Planned(job, plan, path, ov))
    return out


@dataclass
class PlannedStudy:
    """A realism study validated, not started: its sweep and every point it makes."""

    study: Study
    sweep: Any  # ftclab.studies.sweep.Sweep
    points: list[Any]  # ftclab.studies.sweep.Point
    path: Path
    overrides: list[str]
    #: keys of ``overrides`` the sweep's own [set] sets again (its value wins: the study runs with it)
    shadowed: list[str]


def plan_studies(scenarios: Path, extra: Sequence[str] = (), jobs: Sequence[str] | None = None,
                 part: str = "all", skipped: list[str] | None = None) -> list[PlannedStudy]:
    """Validate every point of the realism studies asked for (raises FtclabError).

    A study whose sweep file is missing is skipped, and so is a Panda study when the ``robots`` extra
    is not installed, unless it is asked for by name; each skip is appended to ``skipped`` as a
    sentence. ``extra`` overrides apply to each sweep's base scenario as to the jobs'
    (``stem:key=value`` with the sweep's stem for one study).
    """
    import importlib.util
    import os

    from ftclab.errors import FtclabError
    from ftclab.sim.scenario import read_toml
    from ftclab.studies.sweep import load_sweep, parse_sweep

    wanted = _wanted(jobs, part)
    named = bool(jobs)
    out = []
    for st in STUDIES:
        if st.key not in wanted:
            continue
        path = scenarios / "sweeps" / f"{st.key}.toml"
        if not os.path.lexists(path):  # a dangling link is not a missing file: reading it says why
            if not named:
                if skipped is not None:
                    skipped.append(f"{st.key}: no sweeps/{st.key}.toml in the scenarios directory")
                continue
            raise FtclabError(f"missing: reproduce needs sweeps/{st.key}.toml for the study {st.key} "
                              "(pass --scenarios DIR)", file=str(path))
        if st.arm == "Panda" and importlib.util.find_spec("pinocchio") is None and not named:
            if skipped is not None:
                skipped.append(f"{st.key}: the Panda needs Pinocchio (pip install 'ftclab[robots]')")
            continue
        sw = parse_sweep(read_toml(path), str(path))
        base = read_toml(sw.base)
        ov = [a for a in (override_for(x, st.key, base) for x in extra) if a is not None]
        sw, points = load_sweep(path, ov)
        shadowed = [k for k in dict.fromkeys(a.partition("=")[0].strip() for a in ov) if k in sw.fixed]
        out.append(PlannedStudy(st, sw, points, path, ov, shadowed))
    return out
