"""``ftclab reproduce``: the paper's figures, its claims checked with numbers, the theory beside them.

Runs the paper's three scenarios (``normal``, ``fault``, ``tloe``) as ordinary tracked runs, plus
the variants the claims need (the baselines with another gain set, the Λ̂ dead zone, a finely
logged reaching phase, the 1 kHz sampled controller), reads every run back from its MCAP log, and
writes into the output directory (default ``reports/paper/``):

* ``fig3.png`` … ``fig9.png``, ``fig_rho.png``, ``fig_theory.png``, ``fig_sampled.png``;
* ``report.md``: the metrics per scenario, the paper's claims 1-4 stated, measured and judged
  (the criteria are written in the report), the finite-time bounds (22) and (13) beside the
  measured times, the sampled-versus-continuous audit, and the errata as applied in these runs;
* ``summary.json``: the same numbers, machine-readable.

Every verdict comes from a function of the run data (:func:`claim1` … :func:`claim4`); nothing in
the report is written by hand. The criteria are the constants below.

This module is imported by the CLI at startup: only the standard library and typer at import time;
numpy, matplotlib and the simulation stack are imported inside the functions that need them.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Callable, Optional, Sequence

import typer  # light, and already loaded by the CLI; the command's annotations are resolved here

from ftclab.store.runstore import ENV_RUNS_DIR  # standard library only

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from ftclab.views.compare import RunData

from ftclab.cli.reproduce import DEFAULT_OUT, DEFAULT_SCENARIOS  # noqa: E402

# ----------------------------------------------------------------------------- criteria
#: Claim 2: "larger steady-state error" means at least this factor in late RMSE, per joint.
CLAIM2_FACTOR = 10.0
#: Claim 3: Λ̂ "settles" when it changes by at most this fraction of its final value over the
#: scenario's late window (metrics.late_window).
SETTLE_REL = 0.01
#: Claim 4: "loses stability" means diverged, or max |e| after the fault above this, rad.
UNSTABLE_RAD = 1.0
#: Claim 4: ρ̂ "estimates" the effectiveness when |ρ̂_i(T) - ρ_i(T)| is at most this.
RHO_TOL = 0.1
#: Theory: "reached" is the first time V2 ≤ REACH_FRACTION · V2(0).
REACH_FRACTION = 1e-3
#: Theory: "converged" is the time after which max_i |e_i| stays below this, rad.
CONVERGED_RAD = 1e-6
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

PROPOSED, REDUNDANT, BASELINES = "inftsmc", "inftsmc_redundant", ("nftsmc", "ntsmc")
NAMES = {"inftsmc": "INFTSMC (proposed)", "nftsmc": "NFTSMC", "ntsmc": "NTSMC",
         "inftsmc_redundant": "redundant (32)-(37)"}
COLORS = {"inftsmc": "tab:red", "nftsmc": "tab:blue", "ntsmc": "tab:green", "inftsmc_redundant": "tab:purple"}


# ----------------------------------------------------------------------------- the runs


@dataclass(frozen=True)
class Job:
    """One tracked run of the reproduction: a scenario file, its overrides, what it is for."""

    key: str
    scenario: str  # file stem in the scenarios directory
    purpose: str
    overrides: tuple[str, ...] = ()
    only: tuple[str, ...] = ()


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
)
JOB_KEYS = tuple(j.key for j in JOBS)


def _applies(assignment: str, stem: str, data: dict[str, Any]) -> str | None:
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
    job: Job
    plan: Any  # ftclab.store.runner.Plan
    path: Path
    overrides: list[str]


def plan_jobs(scenarios: Path, extra: Sequence[str] = (), jobs: Sequence[str] | None = None) -> list[Planned]:
    """Validate every run of the reproduction before any is started (raises FtclabError)."""
    from ftclab.errors import FtclabError
    from ftclab.store.runner import plan_run
    from ftclab.sim.scenario import read_toml

    wanted = list(JOB_KEYS) if not jobs else list(dict.fromkeys(jobs))
    for k in wanted:
        if k not in JOB_KEYS:
            raise FtclabError(f"--job {k}: unknown; the jobs are {', '.join(JOB_KEYS)}")
    if not scenarios.is_dir():
        raise FtclabError("no such scenarios directory (run from the project root or pass --scenarios DIR)",
                          file=str(scenarios))
    out = []
    for job in JOBS:
        if job.key not in wanted:
            continue
        path = scenarios / f"{job.scenario}.toml"
        if not path.exists():
            raise FtclabError(f"missing: reproduce needs {job.scenario}.toml of the paper's scenarios "
                              "(pass --scenarios DIR)", file=str(path))
        data = read_toml(path)
        ov = [a for a in (_applies(x, job.scenario, data) for x in extra) if a is not None]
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


class _Progress:
    """Progress lines on stderr: one per run and per controller (a Reporter of ftclab.store.runner)."""

    def __init__(self, index: int, total: int, job: Job, write: Callable[[str], None]) -> None:
        self.index, self.total, self.job, self.write = index, total, job, write

    def run_started(self, run_id: str, run_dir: Path, plan: Any) -> None:
        sim = plan.scenario.sim
        self.write(f"[{self.index}/{self.total}] {self.job.key}: {self.job.purpose} "
                   f"({sim.mode}, {sim.duration:g} s) -> run {run_id}")

    def controller_started(self, label: str, index: int, total: int, duration: float) -> None:
        self.t0 = time.perf_counter()

    def controller_progress(self, label: str, t: float, duration: float) -> None:
        pass

    def controller_finished(self, label: str, status: str, t_stop: float, wall_time: float) -> None:
        extra = "" if status == "ok" else f" at t = {t_stop:.3g} s"
        self.write(f"      {label}: {status}{extra} ({wall_time:.2f} s)")

    def controller_skipped(self, label: str) -> None:
        self.write(f"      {label}: not run")


@dataclass
class Run:
    """A finished run read back from disk: its log and metrics recomputed from the log."""

    job: Job
    data: "RunData"
    metrics: dict[str, Any]

    @property
    def id(self) -> str:
        return self.data.run_id

    @property
    def resolved(self) -> dict[str, Any]:
        return self.data.resolved

    def labels(self, ctype: str | None = None) -> list[str]:
        ctrls = self.resolved.get("controllers") or {}
        return [lab for lab, c in ctrls.items() if ctype is None or c.get("type", lab) == ctype]

    def label(self, ctype: str) -> str | None:
        found = self.labels(ctype)
        return found[0] if found else None

    def params(self, label: str) -> dict[str, Any]:
        return dict((self.resolved.get("controllers") or {}).get(label) or {})

    def sig(self, label: str) -> dict[str, "np.ndarray"]:
        return self.data.log.controllers[label]

    @property
    def late_window(self) -> float:
        return float((self.resolved.get("metrics") or {}).get("late_window", 5.0))

    @property
    def settle_band(self) -> float:
        return float((self.resolved.get("metrics") or {}).get("settle_band", 1e-2))

    @property
    def duration(self) -> float:
        return float((self.resolved.get("sim") or {}).get("duration", 0.0))

    @property
    def mode(self) -> str:
        return str((self.resolved.get("sim") or {}).get("mode", "continuous"))

    def fault_starts(self) -> list[float]:
        return [float(f.get("start", 0.0)) for f in self.resolved.get("faults") or []]


def read_run(job: Job, run_dir: Path) -> Run:
    """Read a run from its directory: the MCAP log, and the metrics recomputed from it."""
    from ftclab.store import runstore as rs
    from ftclab.views.compare import load_run, recompute_metrics

    info = rs.RunInfo(run_dir.name, run_dir, manifest=rs.read_manifest(run_dir))
    rd = load_run(info, signals=True)
    return Run(job, rd, recompute_metrics(rd))


# ----------------------------------------------------------------------------- metric helpers


def _m(run: Run | None, label: str | None) -> dict[str, Any]:
    if run is None or label is None:
        return {}
    return run.metrics.get(label) or {}


def tail(m: dict[str, Any]) -> list[float | None]:
    """Late RMSE per joint, rad (None when undefined, e.g. a diverged run)."""
    v = (m.get("per_joint") or {}).get("rmse_late") or []
    return [None if x is None or not math.isfinite(x) else float(x) for x in v]


def settle(m: dict[str, Any]) -> float | None:
    v = (m.get("overall") or {}).get("settling_time")
    return None if v is None else float(v)


def e_(x: float | None, digits: int = 2) -> str:
    """An error-like number in scientific notation ('—' for None)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:.{digits}e}"


def g_(x: float | None, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    if x != 0 and (abs(x) < 1e-2 or abs(x) >= 1e5):
        return f"{x:.{max(digits - 1, 1)}e}"
    return f"{x:.{digits}g}"


def s_(x: float | None) -> str:
    """A time in seconds."""
    return "never" if x is None else f"{x:.3f} s"


def _status(m: dict[str, Any]) -> str:
    st = m.get("status", "?")
    if st == "ok":
        return "ok"
    if st == "diverged":
        return f"diverged at {m.get('t_stop', 0):.3g} s"
    return str(st)


# ----------------------------------------------------------------------------- the claims


@dataclass
class Variant:
    """The verdict of a claim under another setting (gains, Λ̂ law, sampled mode)."""

    label: str
    holds: bool | None
    measured: str
    runs: list[str]


@dataclass
class Claim:
    number: int
    statement: str
    criterion: str
    holds: bool | None  # None: not evaluated (its runs are missing)
    measured: str
    runs: list[str]
    details: list[str] = field(default_factory=list)
    variants: list[Variant] = field(default_factory=list)
    numbers: dict[str, Any] = field(default_factory=dict)


STATEMENTS = {
    1: "No faults (Figs 3-4): the proposed controller and NFTSMC converge faster than NTSMC; the "
       "proposed one has the lowest steady-state error, most visibly at joint 2.",
    2: "Disturbance (40) + faults (41) (Figs 5-6): NTSMC and NFTSMC keep larger steady-state errors "
       "than the proposed controller.",
    3: "Fig 7: Λ̂ settles to a constant when the loop is stable, and to a larger value when faults "
       "are present.",
    4: "Total loss (Figs 8-9): the controller (32) without redundancy loses stability; the redundant "
       "controller tracks, with ρ̂ estimated online.",
}


def verdict(holds: bool | None) -> str:
    return {True: "holds", False: "does not hold", None: "not evaluated"}[holds]


def _not_evaluated(n: int, criterion: str, why: str) -> Claim:
    return Claim(n, STATEMENTS[n], criterion, None, why, [])


def check_claim1(prop: dict, nft: dict, nt: dict) -> tuple[bool | None, dict[str, Any]]:
    """Claim 1 on three controllers' metrics (no fault): (verdict, the numbers it used)."""
    ts = {"inftsmc": settle(prop), "nftsmc": settle(nft), "ntsmc": settle(nt)}
    tl = {"inftsmc": tail(prop), "nftsmc": tail(nft), "ntsmc": tail(nt)}
    if any(not v for v in tl.values()):
        return None, {"settling": ts, "tail": tl}

    def faster(a: str, b: str) -> bool:
        return ts[a] is not None and (ts[b] is None or ts[a] < ts[b])

    faster_ok = faster("inftsmc", "ntsmc") and faster("nftsmc", "ntsmc")
    n = len(tl["inftsmc"])
    lowest = [all(tl["inftsmc"][j] is not None and tl[b][j] is not None and tl["inftsmc"][j] < tl[b][j]
                  for b in BASELINES) for j in range(n)]
    ratio = [min(tl[b][j] for b in BASELINES) / tl["inftsmc"][j] if tl["inftsmc"][j] else None
             for j in range(n)]
    return faster_ok and all(lowest), {"settling": ts, "tail": tl, "faster": faster_ok, "lowest": lowest,
                                       "best_baseline_over_proposed": ratio}


CRITERION1 = ("(a) *faster*: the settling time (|e_i| inside the scenario's settle band, "
              "metrics.settle_band, for good, all joints) of INFTSMC and of NFTSMC are both shorter than "
              "NTSMC's; (b) *lowest steady-state error*: INFTSMC's late RMSE (over the last "
              "metrics.late_window s) is below both baselines' at every joint. Holds if (a) and (b).")


def _claim1_text(nums: dict[str, Any]) -> str:
    ts, tl = nums["settling"], nums["tail"]
    st = ", ".join(f"{NAMES[c].split(' ')[0]} {s_(ts[c])}" for c in ("inftsmc", "nftsmc", "ntsmc"))
    lt = "; ".join(f"{NAMES[c].split(' ')[0]} " + " / ".join(e_(x) for x in tl[c]) for c in ("inftsmc", "nftsmc", "ntsmc"))
    parts = [f"settling: {st}", f"late RMSE (joint 1 / 2, rad): {lt}"]
    if "faster" in nums:
        parts.append(f"(a) {'yes' if nums['faster'] else 'no'}, (b) "
                     + ("yes" if all(nums["lowest"]) else "no (" + ", ".join(
                         f"joint {j + 1}: {'lowest' if ok else 'not lowest'}" for j, ok in enumerate(nums["lowest"])) + ")"))
    return "; ".join(parts)


def claim1(normal: Run | None, alt: Run | None = None, fine: Run | None = None, alt_fine: Run | None = None) -> Claim:
    """Claim 1 from the normal run; variants: the alternative baseline gains, a finer RK4 step, both."""
    if normal is None:
        return _not_evaluated(1, CRITERION1, "the normal run is missing")
    labs = {c: normal.label(c) for c in ("inftsmc", "nftsmc", "ntsmc")}
    if any(v is None for v in labs.values()):
        return _not_evaluated(1, CRITERION1, "the normal run lacks one of the three controllers")
    ms = {c: _m(normal, lab) for c, lab in labs.items()}
    holds, nums = check_claim1(ms["inftsmc"], ms["nftsmc"], ms["ntsmc"])
    c = Claim(1, STATEMENTS[1], CRITERION1, holds, _claim1_text(nums), [normal.id], numbers=nums)
    gains = ", ".join(f"{b}.{k} = {normal.params(labs[b]).get(k):g}" for b in BASELINES for k in ALT_GAINS.get(b, {}))
    step = (normal.resolved.get("sim") or {}).get("step")
    c.details.append(f"Setting of this verdict: the scenario file's baseline gains ({gains}, …; the paper gives none) "
                     f"and RK4 step {step:g} s.")
    alt_text = ", ".join(f"{b}.{k} = {v:g}" for b, g in ALT_GAINS.items() for k, v in g.items())

    def variant(key: str, label: str, prop_run: Run | None, base_run: Run | None) -> None:
        if prop_run is None or base_run is None or not prop_run.label("inftsmc") or not all(
                base_run.label(b) for b in BASELINES):
            return
        h, n = check_claim1(_m(prop_run, prop_run.label("inftsmc")), _m(base_run, base_run.label("nftsmc")),
                            _m(base_run, base_run.label("ntsmc")))
        c.variants.append(Variant(label, h, _claim1_text(n), list(dict.fromkeys([prop_run.id, base_run.id]))))
        c.numbers[key] = n

    variant("alternative", f"alternative baseline gains ({alt_text}); INFTSMC unchanged", normal, alt)
    variant("fine_step", f"RK4 step {FINE_STEP:g} s instead of {step:g} s (the scenario's gains)", fine, fine)
    variant("alternative_fine_step", f"alternative baseline gains and RK4 step {FINE_STEP:g} s", fine, alt_fine)
    return c


CRITERION2 = (f"every baseline's late RMSE is at least {CLAIM2_FACTOR:g}× INFTSMC's, at every joint, "
              "and every controller finishes the run (an order of magnitude, so that the verdict does "
              "not rest on differences at the integrator's noise floor).")


def check_claim2(prop: dict, bases: dict[str, dict]) -> tuple[bool | None, dict[str, Any]]:
    tp = tail(prop)
    tb = {b: tail(m) for b, m in bases.items()}
    statuses = {"inftsmc": prop.get("status"), **{b: m.get("status") for b, m in bases.items()}}
    if not tp or any(not v for v in tb.values()):
        return False if any(s == "diverged" for s in statuses.values()) else None, {"tail": {"inftsmc": tp, **tb},
                                                                                   "status": statuses}
    ratios = {b: [(v[j] / tp[j]) if (tp[j] and v[j] is not None) else (math.inf if v[j] else None)
                  for j in range(len(tp))] for b, v in tb.items()}
    flat = [r for v in ratios.values() for r in v]
    ok = all(s == "ok" for s in statuses.values()) and all(r is not None and r >= CLAIM2_FACTOR for r in flat)
    return ok, {"tail": {"inftsmc": tp, **tb}, "ratio": ratios, "min_ratio": min((r for r in flat if r is not None),
                                                                               default=None), "status": statuses}


def _claim2_text(nums: dict[str, Any]) -> str:
    tl = nums["tail"]
    parts = ["late RMSE (joint 1 / 2, rad): " + "; ".join(
        f"{NAMES.get(c, c).split(' ')[0]} " + " / ".join(e_(x) for x in v) for c, v in tl.items())]
    if nums.get("min_ratio") is not None:
        parts.append(f"smallest baseline/INFTSMC ratio {g_(nums['min_ratio'])}")
    bad = [f"{c} {s}" for c, s in nums["status"].items() if s != "ok"]
    if bad:
        parts.append("status: " + ", ".join(bad))
    return "; ".join(parts)


def claim2(fault: Run | None, alt: Run | None = None, sampled: Run | None = None) -> Claim:
    """Claim 2 from the fault run (variants: the alternative baseline gains, the sampled mode)."""
    if fault is None or not fault.label("inftsmc"):
        return _not_evaluated(2, CRITERION2, "the fault run (with INFTSMC) is missing")

    def bases(run: Run) -> dict[str, dict]:
        return {b: _m(run, run.label(b)) for b in BASELINES if run.label(b)}

    prop = _m(fault, fault.label("inftsmc"))
    holds, nums = check_claim2(prop, bases(fault))
    c = Claim(2, STATEMENTS[2], CRITERION2, holds, _claim2_text(nums), [fault.id], numbers=nums)
    if alt is not None and bases(alt):
        h, n = check_claim2(prop, bases(alt))
        alt_text = ", ".join(f"{b}.{k} = {v:g}" for b, g in ALT_GAINS.items() for k, v in g.items())
        c.variants.append(Variant(f"alternative baseline gains ({alt_text}); INFTSMC unchanged", h,
                                  _claim2_text(n), [fault.id, alt.id]))
        c.numbers["alternative"] = n
    if sampled is not None and sampled.label("inftsmc"):
        h, n = check_claim2(_m(sampled, sampled.label("inftsmc")), bases(sampled))
        c.variants.append(Variant("all three controllers sampled at 1 kHz (sim.mode = sampled)", h,
                                  _claim2_text(n), [sampled.id]))
        c.numbers["sampled"] = n
    return c


CRITERION3 = (f"*settles*: over the late window (the last metrics.late_window s) Λ̂ changes by at most "
              f"{SETTLE_REL:.0%} of its final value, in both the normal and the fault run (every component "
              "when Λ̂ is per joint); *larger*: the final Λ̂ (summed over components) is larger with faults. "
              "Holds if both runs settle and the fault value is larger.")


def lambda_drift(run: Run, label: str) -> dict[str, Any]:
    """Λ̂ of a run: final value, change over the late window (absolute, per second, relative)."""
    import numpy as np

    sig = run.sig(label)
    t, lam = sig["t"], sig["lambda_hat"]
    w = run.late_window
    end = lam[-1]
    i0 = int(np.searchsorted(t, t[-1] - w - 1e-9))
    start = lam[i0]
    change = end - start
    rel = np.where(end > 0, change / np.where(end > 0, end, 1.0), np.where(change > 0, np.inf, 0.0))
    span = float(t[-1] - t[i0])
    return {"final": end.tolist(), "start": start.tolist(), "change": change.tolist(),
            "rate": (change / span if span > 0 else change * np.nan).tolist(), "relative": rel.tolist(),
            "window": span, "t_end": float(t[-1]), "status": (run.metrics.get(label) or {}).get("status")}


def check_claim3(normal: dict[str, Any], fault: dict[str, Any]) -> tuple[bool, dict[str, Any]]:
    settled = {k: d["status"] == "ok" and all(r <= SETTLE_REL for r in d["relative"])
               for k, d in (("normal", normal), ("fault", fault))}
    larger = sum(fault["final"]) > sum(normal["final"])
    return settled["normal"] and settled["fault"] and larger, {"settled": settled, "larger": larger,
                                                                "normal": normal, "fault": fault}


def _claim3_text(nums: dict[str, Any]) -> str:
    out = []
    for k in ("normal", "fault"):
        d = nums[k]
        out.append(f"{k}: Λ̂(T) = {', '.join(g_(x) for x in d['final'])}, late change "
                   f"{', '.join(g_(x) for x in d['change'])} over {d['window']:.3g} s "
                   f"({', '.join(f'{x:.2%}' for x in d['relative'])} of its value; "
                   f"drift {', '.join(e_(x) for x in d['rate'])} /s) → "
                   f"{'settles' if nums['settled'][k] else 'does not settle'}")
    out.append("larger with faults: " + ("yes" if nums["larger"] else "no"))
    return "; ".join(out)


def claim3(normal: Run | None, fault: Run | None, normal_dz: Run | None = None, fault_dz: Run | None = None) -> Claim:
    """Claim 3 from Λ̂ of the normal and fault runs (variant: the Λ̂ dead zone)."""
    if normal is None or fault is None or not normal.label("inftsmc") or not fault.label("inftsmc"):
        return _not_evaluated(3, CRITERION3, "the normal or the fault run is missing")
    ln, lf = lambda_drift(normal, normal.label("inftsmc")), lambda_drift(fault, fault.label("inftsmc"))
    holds, nums = check_claim3(ln, lf)
    dz = normal.params(normal.label("inftsmc")).get("lambda_deadzone", 0.0)
    c = Claim(3, STATEMENTS[3], CRITERION3, holds, _claim3_text(nums), [normal.id, fault.id], numbers=nums)
    c.details.append(f"Adaptation law of this verdict: the paper's (23), Λ̂̇ = ‖ϑ2‖₁/δ "
                     f"(lambda_deadzone = {dz:g}). Λ̂ never decreases under (23); inside the boundary layer "
                     "of sat(ϑ2/ω) ϑ2 does not vanish, so Λ̂ keeps creeping up (NOTES.md erratum 6).")
    if normal_dz is not None and fault_dz is not None and normal_dz.label("inftsmc") and fault_dz.label("inftsmc"):
        h, n = check_claim3(lambda_drift(normal_dz, normal_dz.label("inftsmc")),
                            lambda_drift(fault_dz, fault_dz.label("inftsmc")))
        c.variants.append(Variant(f"Λ̂ frozen while ‖ϑ2‖₁ < {DEADZONE:g} (lambda_deadzone = {DEADZONE:g}, "
                                  "an ftclab option)", h, _claim3_text(n), [normal_dz.id, fault_dz.id]))
        c.numbers["deadzone"] = n
    return c


CRITERION4 = (f"(32) alone *loses stability*: its run diverges (|q| or |q̇| beyond sim.divergence_bound) "
              f"or max |e| after the fault exceeds {UNSTABLE_RAD:g} rad; the redundant controller *tracks*: "
              "it finishes with a late RMSE below the settle band (metrics.settle_band) at every joint; "
              f"*ρ̂ estimated*: |ρ̂_i(T) − ρ_i(T)| ≤ {RHO_TOL:g} at every joint with an effectiveness fault "
              "(ρ_i from the scenario's faults). Holds if all three.")


def true_effectiveness(resolved: dict[str, Any], t: "np.ndarray", n: int) -> "np.ndarray":
    """ρ_i(t) of the scenario's effectiveness faults (abrupt or incipient; products of several)."""
    import numpy as np

    rho = np.ones((t.size, n))
    for f in resolved.get("faults") or []:
        if f.get("kind") != "effectiveness":
            continue
        j = int(f["joint"]) - 1
        start = float(f.get("start", 0.0))
        end = float(f["end"]) if f.get("end") is not None else math.inf
        on = (t >= start) & (t < end)
        if f.get("profile") == "incipient":
            level = np.where(on, 1.0 - np.exp(-float(f.get("rate", 10.0)) * np.maximum(t - start, 0.0)), 0.0)
        else:
            level = on.astype(float)
        rho[:, j] *= 1.0 - level * (1.0 - float(f["effectiveness"]))
    return rho


def check_claim4(run: Run) -> tuple[bool | None, dict[str, Any]]:
    import numpy as np

    plain, red = run.label("inftsmc"), run.label("inftsmc_redundant")
    if plain is None or red is None:
        return None, {}
    mp, mr = _m(run, plain), _m(run, red)
    maxe = (mp.get("overall") or {}).get("max_abs_e_after_fault")
    lost = mp.get("status") == "diverged" or (maxe is not None and maxe > UNSTABLE_RAD)
    tr = tail(mr)
    band = run.settle_band
    tracks = mr.get("status") == "ok" and bool(tr) and all(x is not None and x < band for x in tr)
    sig = run.sig(red)
    rho_hat = sig["rho_hat"][-1]
    rho = true_effectiveness(run.resolved, sig["t"][-1:], rho_hat.size)[0]
    faulty = sorted({int(f["joint"]) - 1 for f in run.resolved.get("faults") or [] if f.get("kind") == "effectiveness"})
    est = all(abs(rho_hat[j] - rho[j]) <= RHO_TOL for j in faulty) if faulty else None
    onsets = [float(f.get("start", 0.0)) for f in run.resolved.get("faults") or []]
    before = None
    if onsets and min(onsets) > 0:
        i = int(np.searchsorted(sig["t"], min(onsets))) - 1
        before = sig["rho_hat"][max(i, 0)].tolist()
    holds = bool(lost and tracks and (est is not False))
    return holds, {"plain_status": mp.get("status"), "plain_t_stop": mp.get("t_stop"), "plain_max_e": maxe,
                   "lost": lost, "redundant_status": mr.get("status"), "redundant_tail": tr, "band": band,
                   "tracks": tracks, "rho_hat": rho_hat.tolist(), "rho": rho.tolist(), "faulty": [j + 1 for j in faulty],
                   "estimated": est, "t_end": float(sig["t"][-1]),
                   "rho_hat_max_dev": float(np.max(np.abs(rho_hat - rho))), "rho_hat_before_fault": before,
                   "first_onset": min(onsets) if onsets else None}


def _claim4_text(nums: dict[str, Any]) -> str:
    if not nums:
        return "the run lacks inftsmc or inftsmc_redundant"
    plain = (f"(32) alone: {nums['plain_status']}" + (f" at t = {nums['plain_t_stop']:.3g} s"
                                                     if nums["plain_status"] == "diverged" else
                                                     f", max |e| after the fault {e_(nums['plain_max_e'])} rad"))
    red = (f"redundant: {nums['redundant_status']}, late RMSE " + " / ".join(e_(x) for x in nums["redundant_tail"])
           + f" rad (band {nums['band']:g})")
    rho = ("ρ̂(T) = " + ", ".join(f"{x:.3f}" for x in nums["rho_hat"]) + " against ρ(T) = "
           + ", ".join(f"{x:g}" for x in nums["rho"]) + f" (faulty joint(s) {nums['faulty']})")
    return f"{plain}; {red}; {rho}"


def claim4(tloe: Run | None, sampled: Run | None = None) -> Claim:
    """Claim 4 from the total-loss run (variant: sampled mode)."""
    if tloe is None:
        return _not_evaluated(4, CRITERION4, "the tloe run is missing")
    holds, nums = check_claim4(tloe)
    c = Claim(4, STATEMENTS[4], CRITERION4, holds, _claim4_text(nums), [tloe.id], numbers=nums)
    if nums.get("rho_hat_before_fault") is not None:
        c.details.append(
            f"ρ̂ is not an estimate before the fault: just before t = {nums['first_onset']:g} s, with every actuator "
            "healthy, ρ̂ = " + ", ".join(f"{x:.3f}" for x in nums["rho_hat_before_fault"])
            + " (the initial torque spike drives (36) down, see fig_rho.png); it identifies the loss only once the "
            "fault excites it.")
    if sampled is not None:
        h, n = check_claim4(sampled)
        c.variants.append(Variant("both controllers sampled at 1 kHz (sim.mode = sampled)", h, _claim4_text(n),
                                  [sampled.id]))
        c.numbers["sampled"] = n
    return c


# ----------------------------------------------------------------------------- theory vs measurement

#: F(q̇) + τ_d of (40), N m, as the kernel applies it (disturbance.kind = "paper_eq40").
EQ40 = ("0.5*qd1 + sin(3*q1) + 0.3*sin(qd1)", "1.3*qd2 + 1.1*sin(2*q2) + 0.8*sin(qd2)")


def disturbance_torque(resolved: dict[str, Any], t: "np.ndarray", q: "np.ndarray", qd: "np.ndarray",
                       u: "np.ndarray | None" = None) -> "np.ndarray":
    """F + τ_d of the scenario's disturbance at logged states: (k, n) N m."""
    import numpy as np

    dist = resolved.get("disturbance") or {}
    kind = dist.get("kind", "none")
    n = q.shape[1]
    if kind == "none":
        return np.zeros_like(q)
    texts = list(EQ40) if kind == "paper_eq40" else list(dist.get("torque") or [])
    from ftclab.sim.expr import compile_expressions, evaluate

    prog = compile_expressions(texts, n)
    uu = np.zeros_like(q) if u is None else u
    out = np.empty_like(q)
    for k in range(q.shape[0]):
        v = np.concatenate([[t[k]], q[k], qd[k], uu[k]])
        for j in range(n):
            out[k, j] = evaluate(prog, j, v)
    return out


def uncertainty_bound(run: Run, label: str, upto: float) -> dict[str, "np.ndarray"]:
    """The true bound Λ(t) = ‖Ξ Δ‖∞ of Theorem 1 at the logged samples with t < upto.

    Δ = -M(q)⁻¹ (F + τ_d) is what the controller's model does not know before the first fault
    (the model is exact; additive and effectiveness faults are not included, so ``upto`` should
    be the first fault onset). Ξ = diag(p |s_i|^(p-1)) is the paper's (unregularised) Ξ, with
    s = ė + k1 e. Returns t, Λ (per joint when Λ̂ is per joint, else the ∞-norm) and Λ̂ + ς.
    """
    import numpy as np

    from ftclab.sim.build import build_plant
    from ftclab.sim.scenario import parse_scenario

    sig = run.sig(label)
    sel = sig["t"] < upto
    t, q, qd = sig["t"][sel], sig["q"][sel], sig["q_dot"][sel]
    e, ed, u = sig["e"][sel], sig["e_dot"][sel], sig["u"][sel]
    pr = run.params(label)
    sc, _ = parse_scenario(run.resolved)
    plant = build_plant(sc)
    F = disturbance_torque(run.resolved, t, q, qd, u)
    delta = np.zeros_like(q)
    if np.any(F != 0.0):
        for k in range(t.size):
            delta[k] = -np.linalg.solve(plant.mass_matrix(q[k]), F[k])
    s = ed + pr["k1"] * e
    xi = pr["p"] * np.abs(s) ** (pr["p"] - 1.0)
    xd = np.abs(xi * delta)
    lam = sig["lambda_hat"][sel] + pr["varsigma"]
    bound = xd if lam.shape[1] > 1 else xd.max(axis=1, keepdims=True)
    return {"t": t, "bound": bound, "lam": lam}


def _v2(sig: dict[str, "np.ndarray"]) -> "np.ndarray":
    """V2(t) = ½(‖ϑ1‖² + ‖ϑ2‖²) from the logged ϑ1, ϑ2."""
    import numpy as np

    return 0.5 * (np.sum(sig["theta1"] ** 2, axis=1) + np.sum(sig["theta2"] ** 2, axis=1))


def _below_for_good(t: "np.ndarray", y: "np.ndarray", level: float) -> float | None:
    import numpy as np

    above = np.nonzero(~(y < level))[0]
    if above.size == 0:
        return float(t[0])
    if above[-1] == y.size - 1:
        return None
    return float(t[above[-1] + 1])


@dataclass
class TheoryCase:
    case: str
    runs: list[str]
    numbers: dict[str, Any]
    notes: list[str]


def theory_case(case: str, fine: Run | None, coarse: Run | None) -> TheoryCase | None:
    """Bounds (22) and (13) from the gains and the logged initial values, beside the measured times.

    ``fine``: the reaching-phase run logged at every step; ``coarse``: the full run (1 ms log).
    """
    import numpy as np

    from ftclab.studies.paper import theory

    src = fine if fine is not None and fine.label("inftsmc") else coarse
    if src is None or not src.label("inftsmc"):
        return None
    lab = src.label("inftsmc")
    pr = src.params(lab)
    sig = src.sig(lab)
    t = sig["t"]
    V = _v2(sig)
    v0 = float(V[0])
    level = REACH_FRACTION * v0
    onsets = src.fault_starts()
    # The reaching phase ends at the first fault onset (or with the run): "reached" is for good within it.
    win = t < min(onsets) if onsets else np.ones(t.size, dtype=bool)
    t_r = _below_for_good(t[win], V[win], level)
    if t_r is None and coarse is not None and src is not coarse and coarse.label("inftsmc"):
        cs = coarse.sig(coarse.label("inftsmc"))
        cw = cs["t"] < min(onsets) if onsets else np.ones(cs["t"].size, dtype=bool)
        t_r = _below_for_good(cs["t"][cw], _v2(cs)[cw], level)
    fractions = {f"{f:g}": _below_for_good(t[win], V[win], f * v0) for f in (1e-2, 1e-3, 1e-4)}
    ipk = int(np.argmax(V))
    peak = {"ratio": float(V[ipk] / v0), "t": float(t[ipk])}
    after = None
    if t_r is not None:
        sel = (t > t_r) & (t <= t_r + 0.02) & win
        after = float(np.median(V[sel]) / v0) if sel.any() else None
    upto = min(onsets) if onsets else math.inf
    unc = uncertainty_bound(src, lab, upto)
    ok = np.all(unc["lam"] >= unc["bound"], axis=1)
    in_reach = unc["t"] <= (t_r if t_r is not None else unc["t"][-1])
    lam_max = float(unc["bound"][in_reach].max()) if in_reach.any() else 0.0
    lam_med = float(np.median(unc["bound"][in_reach].max(axis=1))) if in_reach.any() else 0.0
    lhat = float(unc["lam"][in_reach].max()) if in_reach.any() else float("nan")
    b0 = theory.reaching_time_bound(v0, pr["zeta"], pr["beta"], pr["gamma"], 0.0)
    notes = []
    if lam_max == 0.0:
        t0, bound, how = 0.0, b0, "exact"
        notes.append("Δ ≡ 0 before the measured reaching time (no disturbance, no fault, exact model, no sensor "
                     "noise), so Λ = 0 < ς ≤ Λ̂ + ς from t = 0: t0 = 0 exactly.")
    elif ok[in_reach].all():
        t0, bound, how = 0.0, b0, "holds"
        notes.append(f"Λ̂ + ς ≥ Λ = ‖ΞΔ‖∞ at every logged sample up to the measured reaching time: t0 = 0.")
    else:
        bad = np.nonzero(~ok & in_reach)[0]
        i0 = int(bad[-1]) + 1
        if t_r is not None and i0 < in_reach.sum() and unc["t"][i0] < t_r:
            t0 = float(unc["t"][i0])
            bound = theory.reaching_time_bound(float(V[np.searchsorted(t, t0)]), pr["zeta"], pr["beta"],
                                               pr["gamma"], t0)
            how = "holds from t0"
            notes.append(f"Λ̂ + ς < Λ until t0 = {t0:.4g} s, then Λ̂ + ς ≥ Λ up to the measured reaching time: "
                         "(22) is evaluated from V2(t0).")
        else:
            t0, bound, how = None, None, "not met"
            notes.append(
                f"The precondition of (22), Λ̂ + ς ≥ Λ, is NOT met during the reaching phase: Λ = ‖ΞΔ‖∞ "
                f"reconstructed from the logged states (Δ = −M⁻¹(F + τ_d) of the scenario's disturbance, "
                f"Ξ = diag(p|s_i|^(p−1))) is {g_(lam_med)} (median; max {g_(lam_max)}) while Λ̂ + ς ≤ "
                f"{g_(lhat)}. (22) therefore does not apply; its value with t0 = 0, {s_(b0)}, is shown "
                "for reference only."
                + (" The measured reaching is within it anyway: while ϑ2 is large the ζϑ2 and βϑ2^[γ] terms "
                   "dominate ‖ΞΔ‖; the Λ̂ term matters only near the surface." if t_r is not None and t_r <= b0
                   else ""))
    if (src.resolved.get("sensor") or {}).get("noise_q", 0) or (src.resolved.get("sensor") or {}).get("noise_qd", 0):
        notes.append("Sensor noise is not included in the reconstructed Λ.")
    # Convergence on the surface, (13): from e(t_r) (fine log) to the full run's convergence time.
    conv: dict[str, Any] = {}
    if t_r is not None:
        k = int(np.searchsorted(t, t_r)) if t_r <= t[-1] else None
        e_tr = sig["e"][k] if k is not None else None
        if e_tr is None and coarse is not None:
            cs = coarse.sig(coarse.label("inftsmc"))
            e_tr = cs["e"][int(np.searchsorted(cs["t"], t_r))]
        tc = theory.convergence_time_bound(list(e_tr), pr["k1"], pr["k2"], pr["p"])
        ideal = max(theory.surface_time(x, pr["k1"], pr["k2"], pr["p"], to=CONVERGED_RAD) for x in e_tr)
        measured = None
        if coarse is not None and coarse.label("inftsmc"):
            cs = coarse.sig(coarse.label("inftsmc"))
            if (coarse.metrics.get(coarse.label("inftsmc")) or {}).get("status") == "ok":
                measured = _below_for_good(cs["t"], np.max(np.abs(cs["e"]), axis=1), CONVERGED_RAD)
        conv = {"e_tr": list(map(float, e_tr)), "t_c_bound": tc, "converge_bound": t_r + tc,
                "surface_ideal": t_r + ideal, "measured": measured,
                "run_end": coarse.duration if coarse is not None else None}
        if onsets and t_r + tc > min(onsets):
            notes.append(f"The faults start at t = {min(onsets):g} s, before the predicted convergence: (13) is "
                         "derived for motion on σ2 = 0 without faults, so here it is a reference only.")
        if measured is None and coarse is not None:
            notes.append(f"max |e| does not stay below {CONVERGED_RAD:g} rad to the end of the run.")
    if peak["ratio"] > 1.0:
        notes.append(f"V2 is not monotone: it first rises to {peak['ratio']:.3g}·V2(0) at t = {peak['t'] * 1e3:.2g} ms "
                     "(σ1(0) = 0 is where α1 = −ζϑ1 − βϑ1^[γ] has an infinite slope, NOTES.md erratum 3; the ε_α "
                     "floor leaves that term uncompensated), then decays while ϑ2 changes sign every few ms, which "
                     "is why “reached” is judged for good.")
    floor = float(np.median(V[t >= t[-1] * 0.8])) if t.size > 10 else None
    nums = {"params": {k: pr[k] for k in ("k1", "k2", "p", "zeta", "beta", "gamma", "varsigma", "eps_s", "eps_alpha")},
            "v2_0": v0, "theta1_0": sig["theta1"][0].tolist(), "theta2_0": sig["theta2"][0].tolist(),
            "e_0": sig["e"][0].tolist(), "t0": t0, "precondition": how, "reach_bound": bound,
            "reach_bound_t0_0": b0, "reach_measured": t_r, "reach_fractions": fractions,
            "lambda_true_median": lam_med, "lambda_true_max": lam_max, "lambda_hat_plus_varsigma_max": lhat,
            "v2_floor": floor, "v2_peak": peak, "v2_after_reach": after, "log_period": float(t[1] - t[0]) if t.size > 1 else None, **conv}
    runs = [r.id for r in (fine, coarse) if r is not None]
    return TheoryCase(case, runs, nums, notes)


# ----------------------------------------------------------------------------- the audit


def audit(cont: Run | None, samp: Run | None) -> dict[str, Any] | None:
    """Continuous versus sampled mode of one scenario: per controller, the error metrics side by side."""
    if cont is None or samp is None:
        return None
    rows = {}
    for lab in cont.labels():
        if lab not in samp.labels():
            continue
        a, b = _m(cont, lab), _m(samp, lab)
        ta, tb = tail(a), tail(b)
        row = {"status": [_status(a), _status(b)], "tail": [ta, tb],
               "tail_ratio": [(y / x) if (x and y is not None) else None for x, y in zip(ta, tb)],
               "rmse": [(a.get("overall") or {}).get("rmse"), (b.get("overall") or {}).get("rmse")],
               "max_after_fault": [(a.get("overall") or {}).get("max_abs_e_after_fault"),
                                   (b.get("overall") or {}).get("max_abs_e_after_fault")],
               "peak_u": [(a.get("overall") or {}).get("peak_u"), (b.get("overall") or {}).get("peak_u")],
               "lambda_final": [(a.get("overall") or {}).get("lambda_hat_final"),
                                (b.get("overall") or {}).get("lambda_hat_final")],
               "rho_final": [(a.get("overall") or {}).get("rho_hat_final"),
                             (b.get("overall") or {}).get("rho_hat_final")]}
        rows[lab] = row
    sim = samp.resolved.get("sim") or {}
    return {"scenario": cont.resolved.get("name"), "runs": [cont.id, samp.id], "rows": rows,
            "control_period": sim.get("control_period"), "step": sim.get("step")}


# ----------------------------------------------------------------------------- figures

_SUB = "₀₁₂₃₄₅₆₇₈₉"


def _sub(i: int) -> str:
    return "".join(_SUB[int(c)] for c in str(i))


def _onsets(run: Run, label: str) -> list[float]:
    import numpy as np

    sig = run.sig(label)
    fa = sig.get("faults_active")
    if fa is None or not sig["t"].size:
        return sorted(set(run.fault_starts()))
    out = set()
    for j in range(fa.shape[1]):
        col = fa[:, j].astype(bool)
        rise = np.nonzero(col & ~np.concatenate([[False], col[:-1]]))[0]
        out.update(float(sig["t"][i]) for i in rise)
    return sorted(out) or sorted(set(run.fault_starts()))


def _mark_onsets(ax: Any, onsets: list[float], label: bool) -> None:
    for t0 in onsets:
        ax.axvline(t0, color="crimson", ls="--", lw=1.0, alpha=0.85, zorder=0)
        if label:
            ax.annotate(f"fault t = {t0:g} s", xy=(t0, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -3),
                        textcoords="offset points", va="top", fontsize=8, color="crimson", zorder=10,
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.85))


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "legend.fontsize": 8, "axes.grid": True,
                         "grid.alpha": 0.3})
    return plt


def _series(run: Run, labels: list[str], key: str) -> list[tuple[str, str, Any, Any, dict[str, Any]]]:
    out = []
    for lab in labels:
        if lab not in run.labels():
            continue
        sig = run.sig(lab)
        ctype = run.params(lab).get("type", lab)
        out.append((lab, ctype, sig["t"], sig[key], _m(run, lab)))
    return out


def error_figure(run: Run, labels: list[str], key: str, path: Path, title: str,
                 names: dict[str, str] | None = None) -> Path:
    """A paper-style figure: (a) joint 1, (b) joint 2; top row the signal, bottom row |signal| on a log axis."""
    import numpy as np

    plt = _plt()
    series = _series(run, labels, key)
    n = series[0][3].shape[1]
    sym, unit = ("e", "rad") if key == "e" else ("ė", "rad/s")
    fig, axes = plt.subplots(2, n, figsize=(5.6 * n, 6.6), sharex=True, squeeze=False,
                             gridspec_kw={"height_ratios": [1, 1.15]})
    onsets = _onsets(run, series[0][0])
    notes = []
    for j in range(n):
        ax, axl = axes[0, j], axes[1, j]
        lo_v, hi_v, lo_a, hi_a = math.inf, -math.inf, math.inf, -math.inf
        for lab, ctype, t, y, m in series:
            col = COLORS.get(ctype, None)
            name = (names or {}).get(lab) or NAMES.get(ctype, lab)
            diverged = m.get("status") == "diverged"
            if diverged:
                name += f" — diverges at {m.get('t_stop', 0):.3g} s"
            z = 1 if diverged else 3  # a diverging trace must not hide the others
            ax.plot(t, y[:, j], lw=0.8 if diverged else 1.1, color=col, label=name, zorder=z,
                    alpha=0.7 if diverged else 1.0)
            axl.semilogy(t, np.clip(np.abs(y[:, j]), 1e-12, None), lw=0.9, color=col, label=name, zorder=z)
            if not diverged:
                late = t >= min(0.05, t[-1] / 20)
                lo_a, hi_a = min(lo_a, float(np.min(y[:, j]))), max(hi_a, float(np.max(y[:, j])))
                if late.any():
                    lo_v, hi_v = min(lo_v, float(np.min(y[late, j]))), max(hi_v, float(np.max(y[late, j])))
            if diverged:
                axl.plot([t[-1]], [max(abs(y[-1, j]), 1e-12)], marker="x", color=col, ms=8)
        if math.isfinite(lo_a):
            # The whole range, unless a spike in the first 50 ms would flatten everything else.
            lo_v, hi_v = (lo_a, hi_a) if not math.isfinite(lo_v) else (min(lo_v, 0.0), max(hi_v, 0.0))
            lo_a, hi_a = min(lo_a, 0.0), max(hi_a, 0.0)
            if (hi_a - lo_a) <= 1.5 * (hi_v - lo_v):
                lo_v, hi_v = lo_a, hi_a
            else:
                peak = hi_a if abs(hi_a) >= abs(lo_a) else lo_a
                notes.append(f"joint {j + 1}: off scale: {sym}{_sub(j + 1)} reaches {peak:.3g} {unit} in the first "
                             "50 ms (see the log panel)")
            pad = 0.06 * (hi_v - lo_v) or 1e-12
            ax.set_ylim(lo_v - pad, hi_v + pad)
        lo = 1e-11
        axl.set_ylim(bottom=lo)
        ax.set_ylabel(f"{sym}{_sub(j + 1)} [{unit}]")
        axl.set_ylabel(f"|{sym}{_sub(j + 1)}| [{unit}], log")
        axl.set_xlabel("t [s]")
        ax.set_title(f"({'ab'[j] if j < 2 else j + 1}) joint {j + 1}")
        ax.axhline(0.0, color="0.4", lw=0.6)
        _mark_onsets(ax, onsets, True)
        _mark_onsets(axl, onsets, False)
        axl.grid(True, which="both", alpha=0.25)
    handles, leg = axes[0, 0].get_legend_handles_labels()
    fig.suptitle(f"{title}\nrun {run.id}", fontsize=10)
    fig.legend(handles, leg, loc="lower center", ncol=min(len(leg), 4), frameon=False)
    foot = "; ".join(notes)
    if foot:
        fig.text(0.5, 0.045, foot, ha="center", fontsize=7.5, color="0.35")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def lambda_figure(normal: Run, fault: Run, normal_dz: Run | None, fault_dz: Run | None, path: Path,
                  claim: Claim | None) -> Path:
    """Figure 7: Λ̂ (a) without and (b) with faults; the paper's law, and the dead-zone option dashed."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11.2, 4.4), squeeze=False)
    for j, (run, dz, name) in enumerate(((normal, normal_dz, "normal"), (fault, fault_dz, "fault"))):
        ax = axes[0, j]
        lab = run.label("inftsmc")
        sig = run.sig(lab)
        d = lambda_drift(run, lab)
        ax.plot(sig["t"], sig["lambda_hat"][:, 0], color="tab:red", lw=1.4,
                label=f"paper's law (23): late drift {e_(d['rate'][0])} /s ({d['relative'][0]:.1%} over the last "
                      f"{d['window']:.3g} s)")
        if dz is not None and dz.label("inftsmc"):
            s2 = dz.sig(dz.label("inftsmc"))
            d2 = lambda_drift(dz, dz.label("inftsmc"))
            ax.plot(s2["t"], s2["lambda_hat"][:, 0], color="black", ls="--", lw=1.2,
                    label=f"ftclab option lambda_deadzone = {DEADZONE:g}: late drift {e_(d2['rate'][0])} /s")
        _mark_onsets(ax, _onsets(run, lab), True)
        ax.axvspan(d["t_end"] - d["window"], d["t_end"], color="0.85", alpha=0.5, zorder=0, label="late window")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("Λ̂ [-]")
        ax.set_ylim(bottom=0)
        ax.set_title(f"({'ab'[j]}) {'normal situation' if name == 'normal' else 'fault situation'} — run {run.id}")
        ax.legend(loc="lower right")
    sub = "Figure 7 — adaptive parameter Λ̂ of INFTSMC"
    if claim is not None:
        sub += f" (claim 3 with the paper's law: {verdict(claim.holds)})"
    fig.suptitle(sub, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def rho_figure(run: Run, path: Path) -> Path:
    """ρ̂_i(t) of the redundant controller under total loss, beside the true effectiveness ρ_i(t)."""
    import numpy as np

    plt = _plt()
    lab = run.label("inftsmc_redundant")
    sig = run.sig(lab)
    t, rh = sig["t"], sig["rho_hat"]
    rho = true_effectiveness(run.resolved, t, rh.shape[1])
    n = rh.shape[1]
    fig, axes = plt.subplots(1, n, figsize=(5.6 * n, 4.0), squeeze=False)
    for j in range(n):
        ax = axes[0, j]
        ax.plot(t, rh[:, j], color="tab:purple", lw=1.4, label=f"ρ̂{_sub(j + 1)} (estimate, (36)-(37))")
        ax.plot(t, rho[:, j], color="black", ls="--", lw=1.1, label=f"ρ{_sub(j + 1)} (true, scenario)")
        ax.set_ylim(-0.05, 1.1)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"ρ̂{_sub(j + 1)} [-]")
        ax.set_title(f"({'ab'[j] if j < 2 else j + 1}) joint {j + 1}: ρ̂(T) = {rh[-1, j]:.3f}")
        _mark_onsets(ax, _onsets(run, lab), True)
        ax.legend(loc="center right")
    fig.suptitle(f"Total loss of joint 2: effectiveness estimated online by the redundant controller — run {run.id}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sampled_figure(cont: Run, samp: Run, path: Path) -> Path:
    """The audit: INFTSMC continuous vs sampled (|e| per joint, Λ̂), the baselines sampled in light."""
    import numpy as np

    plt = _plt()
    lab = cont.label("inftsmc")
    n = cont.sig(lab)["e"].shape[1]
    fig, axes = plt.subplots(1, n + 1, figsize=(5.0 * (n + 1), 4.4), squeeze=False)
    for j in range(n):
        ax = axes[0, j]
        for b in BASELINES:
            if samp.label(b):
                s = samp.sig(samp.label(b))
                ax.semilogy(s["t"], np.clip(np.abs(s["e"][:, j]), 1e-12, None), color=COLORS[b], lw=0.7, alpha=0.45,
                            label=f"{NAMES[b]}, sampled 1 kHz")
        for run, style, mode in ((cont, "-", "continuous"), (samp, "-", "sampled 1 kHz")):
            s = run.sig(run.label("inftsmc"))
            ax.semilogy(s["t"], np.clip(np.abs(s["e"][:, j]), 1e-12, None), lw=1.0,
                        color="tab:red" if mode == "continuous" else "darkorange", ls=style, label=f"INFTSMC, {mode}")
        ax.set_ylim(bottom=1e-11)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"|e{_sub(j + 1)}| [rad], log")
        ax.set_title(f"({'abc'[j]}) joint {j + 1}")
        ax.grid(True, which="both", alpha=0.25)
        _mark_onsets(ax, _onsets(cont, lab), j == 0)
    ax = axes[0, n]
    for run, mode, col in ((cont, "continuous", "tab:red"), (samp, "sampled 1 kHz", "darkorange")):
        s = run.sig(run.label("inftsmc"))
        ax.semilogy(s["t"], np.clip(s["lambda_hat"][:, 0], 1e-6, None), color=col, lw=1.3, label=f"INFTSMC, {mode}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("Λ̂ [-], log")
    ax.set_ylim(bottom=1e-3)
    ax.set_title(f"({'abc'[n]}) adaptive parameter Λ̂")
    ax.grid(True, which="major", alpha=0.3)
    _mark_onsets(ax, _onsets(cont, lab), False)
    h, lg = axes[0, 0].get_legend_handles_labels()
    h2, lg2 = ax.get_legend_handles_labels()
    fig.legend(h, lg, loc="lower center", ncol=4, frameon=False)
    ax.legend(h2, lg2, loc="lower right")
    sim = samp.resolved.get("sim") or {}
    fig.suptitle(f"Fault scenario: controller evaluated at every RK4 stage (continuous, run {cont.id}) versus a "
                 f"digital controller every {sim.get('control_period', 0) * 1e3:g} ms, torque held (run {samp.id})",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def theory_figure(cases: list[tuple[TheoryCase, Run | None, Run | None]], path: Path) -> Path:
    """(a) V2(t) in the reaching phase with the bound (22); (b) max|e| with the bound (13)."""
    import numpy as np

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11.6, 4.6), squeeze=False)
    ax, bx = axes[0, 0], axes[0, 1]
    cols = {"normal": "tab:red", "fault": "tab:orange"}
    horizon = 0.0
    for case, _, _ in cases:
        n = case.numbers
        b = n.get("reach_bound") if n.get("reach_bound") is not None else n.get("reach_bound_t0_0")
        horizon = max(horizon, 2.5 * (b or 0.0), 1.5 * (n.get("reach_measured") or 0.0))
    horizon = horizon or 0.1
    for k, (case, fine, coarse) in enumerate(cases):
        nums = case.numbers
        col = cols.get(case.case, None)
        src = fine if fine is not None else coarse
        s = src.sig(src.label("inftsmc"))
        V = _v2(s)
        sel = s["t"] <= horizon
        ax.semilogy(s["t"][sel] * 1e3, V[sel], color=col, lw=1.3 if k == 0 else 1.0, zorder=3 - k,
                    label=f"V2, {case.case}")
        if nums.get("reach_measured") is not None:
            ax.axvline(nums["reach_measured"] * 1e3, color=col, lw=0.8, ls=":")
        b = nums.get("reach_bound") if nums.get("reach_bound") is not None else nums.get("reach_bound_t0_0")
        ax.axvline(b * 1e3, color=col, ls="--", lw=1.0,
                   label=f"bound (22), {case.case}: {b * 1e3:.1f} ms" + ("" if nums.get("reach_bound") is not None
                                                                       else " (precondition not met)"))
        if coarse is not None and coarse.label("inftsmc"):
            c = coarse.sig(coarse.label("inftsmc"))
            bx.semilogy(c["t"], np.clip(np.max(np.abs(c["e"]), axis=1), 1e-12, None), color=col, lw=1.0,
                        label=f"max|eᵢ|, {case.case}")
            if nums.get("converge_bound") is not None:
                bx.axvline(nums["converge_bound"], color=col, ls="--", lw=1.0,
                           label=f"t_r + bound (13), {case.case}: {nums['converge_bound']:.2f} s")
            if nums.get("measured") is not None:
                bx.axvline(nums["measured"], color=col, ls=":", lw=0.9)
    v0 = cases[0][0].numbers["v2_0"]
    ax.axhline(REACH_FRACTION * v0, color="0.3", lw=0.8, ls="-.", label=f"'reached': V2 = {REACH_FRACTION:g}·V2(0)")
    ax.set_xlim(0, horizon * 1e3)
    ax.set_xlabel("t [ms]")
    ax.set_ylabel("V2 = ½(‖ϑ1‖² + ‖ϑ2‖²), log")
    ax.set_title("(a) reaching phase (dotted: measured reaching time)")
    ax.legend(loc="upper right")
    ax.grid(True, which="both", alpha=0.25)
    bx.axhline(CONVERGED_RAD, color="0.3", lw=0.8, ls="-.", label=f"'converged': {CONVERGED_RAD:g} rad")
    bx.set_xlabel("t [s]")
    bx.set_ylabel("max_i |e_i| [rad], log")
    bx.set_title("(b) convergence on the surface (dotted: measured)")
    bx.set_ylim(bottom=1e-11)
    bx.legend(loc="upper right")
    bx.grid(True, which="both", alpha=0.25)
    fig.suptitle("Finite-time bounds of the paper beside the measured times (INFTSMC)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- the report


def _md_row(cells: Sequence[Any]) -> str:
    return "| " + " | ".join(str(c).replace("|", "\\|").replace("\n", " ") for c in cells) + " |"


def metrics_table(run: Run) -> list[str]:
    labels = run.labels()
    has_fault = any("max_abs_e_after_fault" in (_m(run, lab).get("overall") or {}) for lab in labels)
    head = ["controller", "status", "RMSE [rad]", "late RMSE j1 / j2 [rad]"]
    if has_fault:
        head.append("max \\|e\\| after fault [rad]")
    head += ["settling [s]", "peak \\|u\\| [N m]", "Λ̂(T)", "ρ̂(T)"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for lab in labels:
        m = _m(run, lab)
        ov = m.get("overall") or {}
        row = [lab, _status(m), e_(ov.get("rmse")), " / ".join(e_(x) for x in tail(m)) or "—"]
        if has_fault:
            row.append(e_(ov.get("max_abs_e_after_fault")))
        lam = ov.get("lambda_hat_final")
        rho = ov.get("rho_hat_final")
        row += [g_(ov.get("settling_time")), g_(ov.get("peak_u")),
                ", ".join(g_(x) for x in lam) if lam else "—", ", ".join(f"{x:.3f}" for x in rho) if rho else "—"]
        lines.append(_md_row(row))
    return lines


def _errata_lines(runs: dict[str, Run]) -> list[str]:
    """The paper's ambiguous or wrong points as applied in these runs (values read from the runs)."""
    fault = runs.get("fault") or runs.get("normal") or next(iter(runs.values()))
    res = fault.resolved
    lab = fault.label("inftsmc")
    pr = fault.params(lab) if lab else {}
    plant = res.get("plant") or {}
    tloe = runs.get("tloe")
    red = tloe.params(tloe.label("inftsmc_redundant")) if tloe is not None and tloe.label("inftsmc_redundant") else {}
    f2 = [f for f in res.get("faults") or [] if int(f.get("joint", 0)) == 2]
    sim = res.get("sim") or {}
    rows = [
        ("p (7)", "“p = 9”, a positive odd number with 1 < p < 2", f"p = {pr.get('p', float('nan')):.6g}" + (" (9/7)" if abs(pr.get("p", 0) - 9 / 7) < 1e-12 else "")),
        ("η", "listed with the gains", f"η is ς of (19)/(24): varsigma = {pr.get('varsigma')}"),
        ("ω of sat (29)", "not given", f"omega = {pr.get('omega')}"),
        ("Ξ⁻¹ (14), (24)", "singular as s → 0", f"Ξ_i = p max(|s_i|, ε_s)^(p−1), eps_s = {pr.get('eps_s')}"),
        ("|ϑ1|^(γ−1) in α̇1", "unbounded at ϑ1 = 0 = σ1(0)", f"|ϑ1| floored at eps_alpha = {pr.get('eps_alpha')}"),
        ("ẋ1 in (24)", "ẋ1", "α̇1 as in (19) and (32)"),
        ("‖ϑ2‖ in (23)", "norm unspecified", "1-norm, one Λ̂" if not pr.get("lambda_per_joint") else "Λ̂ per joint"),
        ("Λ̂ drift", "—", f"the paper's law: lambda_deadzone = {pr.get('lambda_deadzone')} (variant {DEADZONE:g})"),
        ("(17), (21)", "V̇1 = ϑ1ᵀ(ϑ̇2 + α̇1); V̇2 ≤ −(ζ/2)V2 − …", "V̇1 = ϑ1ᵀσ2; V̇2 ≤ −2ζV2 − 2^((1+γ)/2)βV2^((1+γ)/2), "
         "which is what (22) as printed integrates"),
        ("Lemma 2", "β < 0", "β > 0"),
        ("(13)", "t_c ≤ p k1 (p − 1) ln(…)", "t_c ≤ p / (k1 (p − 1)) ln(…)"),
        ("e1 (Table 1)", "−7/12", f"gravity = {plant.get('gravity')!r}" + (f", e1 = {plant['e1']}" if "e1" in plant else "")),
        ("x_d (39)", "“cartesian space”", "joint space, rad; q(0) = " + str(plant.get("q0")) + ", q̇(0) = " + str(plant.get("qd0"))),
        ("(40)", "F(q)", f"F(q̇) + τ_d, disturbance.kind = {(res.get('disturbance') or {}).get('kind')!r}"),
        ("(41) joint 2", "φ2 = −0.2u2 (acceleration level), “loses 20% effectiveness”",
         ", ".join(f"kind = {f.get('kind')!r}" + (f", expression = {f.get('expression')!r}" if f.get("expression") else "")
                   + (f", effectiveness = {f.get('effectiveness')}" if f.get("effectiveness") is not None else "")
                   for f in f2) or "—"),
        ("ρ (31)-(37)", "called p, like the exponent", "ρ_i ∈ [0, 1], u_i = ρ_i u_ci"),
        ("(36)", "ρ̂̇ = diag(ϑ2 Ξ M⁻¹) u_c", f"ρ̂̇_i = rho_gain (M⁻ᵀΞϑ2)_i u_ci, rho_gain = {red.get('rho_gain')}, "
         f"projection = {red.get('projection')}"),
        ("u_b (33)", "compensation input", f"delivered by a backup actuator: actuators.backup = "
         f"{((tloe.resolved if tloe else res).get('actuators') or {}).get('backup')}"),
        ("baselines [16], [17]", "labels swapped, no gains", "NTSMC (Feng 2002), NFTSMC (Yang 2011), gains of the scenario files"),
        ("simulation", "MATLAB, continuous", f"sim.mode = {sim.get('mode')!r}, RK4 step {sim.get('step')} s, "
         f"log every {sim.get('log_period')} s"),
        ("Figs 5-6 text", "“shown in Figures 4–6”", "Figures 5–6"),
    ]
    lines = ["| topic | the paper | in these runs |", "| --- | --- | --- |"]
    lines += [_md_row(r) for r in rows]
    return lines


def _claims_table(claims: list[Claim]) -> list[str]:
    lines = ["| # | claim (paper, Section 4) | measured | verdict | runs |", "| --- | --- | --- | --- | --- |"]
    for c in claims:
        lines.append(_md_row([c.number, c.statement, c.measured, f"**{verdict(c.holds)}**", ", ".join(c.runs)]))
    return lines


def _claim1_sensitivity(c1: Claim) -> list[str]:
    """The claim-1 table of its two halves under each setting (the scenario's, and the variants)."""
    if c1.holds is None or not c1.variants:
        return []
    lines = ["", "**Sensitivity of claim 1** (the paper gives no baseline gains and no integration step). Its two "
             "halves under each setting:", "",
             "| setting | (a) INFTSMC and NFTSMC settle before NTSMC | (b) INFTSMC has the lowest late RMSE | verdict |",
             "| --- | --- | --- | --- |"]
    settings = [("the scenario files (as above)", c1.numbers, c1.holds)]
    keys = [k for k in ("alternative", "fine_step", "alternative_fine_step") if k in c1.numbers]
    for v, key in zip(c1.variants, keys):
        settings.append((v.label, c1.numbers[key], v.holds))
    for label, nums, h in settings:
        if "faster" not in nums:
            continue
        lines.append(_md_row([label, "yes" if nums["faster"] else "no",
                              ("yes" if all(nums["lowest"]) else "no") + " (INFTSMC " + " / ".join(
                                  e_(x) for x in nums["tail"]["inftsmc"]) + " rad; best baseline / INFTSMC = "
                              + " / ".join(g_(r) for r in nums["best_baseline_over_proposed"]) + ")", verdict(h)]))
    nums = {"scenario": c1.numbers, **{k: c1.numbers[k] for k in keys}}

    def flips(part: str, pairs: list[tuple[str, str]]) -> bool:
        def val(k: str) -> bool:
            v = nums[k][part]
            return all(v) if isinstance(v, list) else bool(v)

        return any(a in nums and b in nums and "faster" in nums[a] and "faster" in nums[b] and val(a) != val(b)
                   for a, b in pairs)

    a_gain = flips("faster", [("scenario", "alternative"), ("fine_step", "alternative_fine_step")])
    b_step = flips("lowest", [("scenario", "fine_step"), ("alternative", "alternative_fine_step")])
    b_gain = flips("lowest", [("scenario", "alternative"), ("fine_step", "alternative_fine_step")])
    text = ["With an exact model and no disturbance every controller converges to zero error, so the late RMSE of "
            "the normal case is a numerical floor of each closed loop."]
    if "fine_step" in nums:
        a, b = nums["scenario"]["tail"]["inftsmc"], nums["fine_step"]["tail"]["inftsmc"]
        text.append(f"INFTSMC's floor is {' / '.join(e_(x) for x in a)} rad with the scenario's step and "
                    f"{' / '.join(e_(x) for x in b)} rad with {FINE_STEP:g} s.")
    text.append(f"(a) {'changes' if a_gain else 'does not change'} with the baseline gains; (b) "
                f"{'changes' if b_step else 'does not change'} with the RK4 step and "
                f"{'changes' if b_gain else 'does not change'} with the baseline gains.")
    if b_step:
        text.append("(b) therefore measures the integration more than the design.")
    return lines + ["", " ".join(text)]


def _audit_text(a: dict[str, Any]) -> list[str]:
    """Sentences on an audit table, computed from its rows."""
    out = []
    hz = f"{1 / a['control_period']:g} Hz" if a.get("control_period") else "the control period"
    for lab, r in a["rows"].items():
        st = r["status"]
        if st[0] != st[1]:
            out.append(f"{lab}: {st[0]} in continuous mode, {st[1]} with the controller at {hz}.")
    prop = a["rows"].get("inftsmc")
    if prop and all(x is not None for x in prop["tail_ratio"]) and prop["tail_ratio"]:
        worst = max(prop["tail_ratio"])
        text = f"INFTSMC's late error is {g_(worst)}× larger (worst joint) with the controller at {hz}"
        lam = prop["lambda_final"]
        if lam[0] and lam[1]:
            text += f", and Λ̂ ends at {g_(lam[1][0])} instead of {g_(lam[0][0])}"
        out.append(text + ".")
    base = [x for b in BASELINES if b in a["rows"] for x in a["rows"][b]["tail_ratio"] if x is not None]
    if base:
        dev = max(abs(x - 1.0) for x in base)
        out.append(f"The baselines' late errors change by at most {dev:.2%} between the two modes.")
    return out


def write_report(out: Path, runs: dict[str, Run], claims: list[Claim], theory_cases: list[TheoryCase],
                 audits: list[dict[str, Any]], figures: list[Path], extra: Sequence[str], meta: dict[str, Any]) -> Path:
    lines: list[str] = []
    add = lines.append
    add("# Reproduction of Li, Yang, Chen, Lai (2022), *Adaptive Sliding Mode Control of Robot Manipulators "
        "with System Failures*")
    add("")
    add(f"Generated by `ftclab reproduce` ({meta['when']}; ftclab {meta['version']}"
        + (f", git {meta['git']}" if meta.get("git") else "") + "). Every number below is computed from the "
        "runs listed here, read back from their MCAP logs; rerun a run with the command in its manifest "
        "(`ftclab show RUN`). Where ftclab interprets or corrects the paper: `docs/paper.md`.")
    if extra:
        add("")
        add("**Extra overrides applied to every run** (not the paper's settings): "
            + ", ".join(f"`{x}`" for x in extra) + ".")
    add("")
    add("## Runs")
    add("")
    add("| job | purpose | scenario | mode | overrides | run id |")
    add("| --- | --- | --- | --- | --- | --- |")
    for key, r in runs.items():
        ov = r.data.info.manifest.get("scenario", {}).get("overrides") or []
        only = r.data.info.manifest.get("scenario", {}).get("only") or []
        ovs = ", ".join(f"`{x}`" for x in ov) + (f" (only {', '.join(only)})" if only else "")
        add(_md_row([key, r.job.purpose, f"{r.job.scenario}.toml", r.mode, ovs or "—", f"`{r.id}`"]))
    add("")
    add("## The claims")
    add("")
    add("The paper prints no numbers: its figures are its only quantitative record (NOTES.md). Each claim is "
        "judged by a stated criterion from the runs' metrics and signals.")
    add("")
    lines += _claims_table(claims)
    for c in claims:
        add("")
        add(f"### Claim {c.number}: {verdict(c.holds)}")
        add("")
        add(f"*{c.statement}*")
        add("")
        add(f"- Criterion: {c.criterion}")
        add(f"- Measured: {c.measured}")
        for d in c.details:
            add(f"- {d}")
        for v in c.variants:
            add(f"- Variant — {v.label}: **{verdict(v.holds)}**. {v.measured} (runs {', '.join(v.runs)})")
        if c.number == 1:
            lines += _claim1_sensitivity(c)
    add("")
    add("## Theory beside the measurement")
    add("")
    add("Bound (22), with (21) corrected (NOTES.md erratum 5), for the reaching phase of ϑ1 = σ1, "
        "ϑ2 = σ2 − α1:")
    add("")
    add("    t_r ≤ t0 + ln((2ζ V2(t0)^((1−γ)/2) + 2^((1+γ)/2) β) / (2^((1+γ)/2) β)) / (ζ (1 − γ)),  "
        "V2 = ½(‖ϑ1‖² + ‖ϑ2‖²)")
    add("")
    add("and bound (13), re-derived with Lemmas 1-2, for the motion on σ2 = 0 (ė = −k1 e − k2^(1/p) e^[1/p]):")
    add("")
    add("    t_c ≤ p / (k1 (p − 1)) · ln((k1 S + k2^(1/p)) / k2^(1/p)),  S = (Σ e_i(t_r)²)^((1 − 1/p)/2)")
    add("")
    add(f"Definitions used here. **Reached**: the time from which V2 ≤ {REACH_FRACTION:g}·V2(0) "
        f"(‖(ϑ1, ϑ2)‖ at {math.sqrt(REACH_FRACTION):.1%} of its initial value) holds for good within the reaching "
        "phase (up to the first fault onset, or the end of the run). V2 never reaches 0 exactly (the "
        "regularisations ε_s, ε_α and the boundary layer ω leave a floor; in the fault case the disturbance (40) "
        "keeps V2 at the level of the column “V2 after reaching” below), so the level must sit above that floor; V2 oscillates on its way down, so a first crossing is not a reaching. The reaching "
        "phase is read from a run logged at every RK4 step (the 1 ms log of the full runs is coarse against a "
        "20 ms phase). "
        f"**Converged**: the time after which max_i |e_i| stays below {CONVERGED_RAD:g} rad to the end of the "
        "full run. **t0**: (22) holds only once Λ̂ + ς exceeds the true bound Λ of ‖ΞΔ‖∞ (Theorem 1). "
        "Λ(t) is reconstructed at the logged states from the scenario's disturbance (Δ = −M⁻¹(F + τ_d), "
        "Ξ = diag(p|s_i|^(p−1))) before the first fault; t0 is the start of the last stretch before the "
        "measured reaching time on which Λ̂ + ς ≥ Λ holds at every sample; when no such stretch exists the "
        "bound does not apply and its t0 = 0 value is shown for reference only. The full-run convergence is "
        "compared with t_r + t_c and with the exact solution of the surface dynamics per joint "
        "(`ftclab.studies.theory.surface_time`, down to the convergence threshold).")
    add("")
    if theory_cases:
        add("| case | V2(0) | ϑ2(0) | e(0) [rad] | t0 | (22): t_r bound | measured t_r | V2 ≤ 1e-2 / 1e-3 / 1e-4 ·V2(0) "
            "for good from | V2 after reaching (median of the next 20 ms) | e(t_r) [rad] | t_r + (13) | t_r + exact "
            "surface time | measured convergence |")
        add("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for tc in theory_cases:
            n = tc.numbers
            fr = n["reach_fractions"]
            t0 = "—" if n["t0"] is None else f"{n['t0']:.4g} s ({n['precondition']})"
            bound = (f"{n['reach_bound'] * 1e3:.2f} ms" if n["reach_bound"] is not None
                     else f"n/a (t0 = 0 value: {n['reach_bound_t0_0'] * 1e3:.2f} ms)")
            meas = "—" if n["reach_measured"] is None else f"{n['reach_measured'] * 1e3:.2f} ms"
            frs = " / ".join("—" if fr[k] is None else f"{fr[k] * 1e3:.1f}" for k in ("0.01", "0.001", "0.0001")) + " ms"
            add(_md_row([tc.case, g_(n["v2_0"], 4), ", ".join(f"{x:.4f}" for x in n["theta2_0"]),
                         ", ".join(f"{x:.4f}" for x in n["e_0"]), t0, bound, meas, frs,
                         "—" if n.get("v2_after_reach") is None else f"{g_(n['v2_after_reach'])}·V2(0)",
                         ", ".join(f"{x:.4f}" for x in n.get("e_tr", [])) or "—",
                         s_(n.get("converge_bound")) if "converge_bound" in n else "—",
                         s_(n.get("surface_ideal")) if "surface_ideal" in n else "—",
                         s_(n.get("measured")) if "converge_bound" in n else "—"]))
        add("")
        p = theory_cases[0].numbers["params"]
        add("Gains: " + ", ".join(f"{k} = {v:.6g}" for k, v in p.items()) + ".")
        for tc in theory_cases:
            n = tc.numbers
            add("")
            add(f"**{tc.case}** (runs {', '.join(tc.runs)}; reaching log every {g_(n['log_period'])} s):")
            add("")
            for note in tc.notes:
                add(f"- {note}")
            if n["reach_bound"] is not None and n["reach_measured"] is not None:
                ok = n["reach_measured"] <= n["reach_bound"]
                add(f"- Reaching: measured {n['reach_measured'] * 1e3:.2f} ms "
                    f"{'≤' if ok else '>'} bound {n['reach_bound'] * 1e3:.2f} ms: the bound "
                    f"{'is respected' if ok else 'is exceeded'} (ratio {n['reach_measured'] / n['reach_bound']:.2f}). "
                    f"V2 then stays near a floor of {g_(n['v2_floor'])} (the regularisations), not at 0.")
            if n.get("converge_bound") is not None and n.get("measured") is not None:
                ok = n["measured"] <= n["converge_bound"]
                add(f"- Convergence: measured {n['measured']:.3f} s {'≤' if ok else '>'} t_r + (13) = "
                    f"{n['converge_bound']:.3f} s; the exact surface dynamics from e(t_r) reach {CONVERGED_RAD:g} rad "
                    f"at {n['surface_ideal']:.3f} s.")
        add("")
        add("Read with care: both bounds are proved for the ideal law (sign instead of sat, no ε_s, ε_α "
            "floors, exact Ξ⁻¹); the implementation regularises all three (NOTES.md errata 2-3), so the "
            "measured times test how close the regularised law stays to the theory.")
    else:
        add("Not evaluated: the runs with INFTSMC are missing.")
    add("")
    add("## What the 1 kHz digital implementation costs")
    add("")
    if audits:
        for a in audits:
            add(f"Scenario `{a['scenario']}`: continuous (run `{a['runs'][0]}`, the controller evaluated at every RK4 "
                f"stage of {a['step']} s, like the paper's simulation) versus sampled (run `{a['runs'][1]}`, a digital "
                f"controller every {a['control_period']} s, torque held, its states advanced by Euler).")
            add("")
            add("| controller | status (cont. / sampled) | late RMSE j1 / j2, continuous [rad] | late RMSE j1 / j2, "
                "sampled [rad] | sampled / continuous | max \\|e\\| after fault (cont. / sampled) | Λ̂(T) (cont. / "
                "sampled) | ρ̂(T) (cont. / sampled) | peak \\|u\\| [N m] (cont. / sampled) |")
            add("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
            for lab, r in a["rows"].items():
                lam = [", ".join(g_(x) for x in v) if v else "—" for v in r["lambda_final"]]
                rho = [", ".join(f"{x:.3f}" for x in v) if v else "—" for v in r["rho_final"]]
                add(_md_row([lab, " / ".join(r["status"]), " / ".join(e_(x) for x in r["tail"][0]) or "—",
                             " / ".join(e_(x) for x in r["tail"][1]) or "—",
                             " / ".join(g_(x) for x in r["tail_ratio"]) or "—",
                             " / ".join(e_(x) for x in r["max_after_fault"]), " / ".join(lam), " / ".join(rho),
                             " / ".join(g_(x) for x in r["peak_u"])]))
            add("")
            for line in _audit_text(a):
                add(line)
                add("")
        add("The claims in sampled mode are listed as variants under claims 2 and 4 above.")
    else:
        add("Not evaluated: the sampled runs are missing.")
    add("")
    add("## Metrics per scenario")
    add("")
    add("RMSE over all joints and samples; late RMSE over the last metrics.late_window s; settling: |e_i| inside "
        "metrics.settle_band for good (— never); peak |u|: commanded torque (the RK4 stage-0 sample, as logged); "
        "Λ̂, ρ̂: final estimates. Recomputed from each run's MCAP log.")
    for key in ("normal", "fault", "tloe"):
        r = runs.get(key)
        if r is None:
            continue
        add("")
        lw, band = r.late_window, r.settle_band
        add(f"### {key} — run `{r.id}` ({r.resolved.get('description', '')}; {r.duration:g} s, late window "
            f"{lw:g} s, settle band {band:g} rad)")
        add("")
        lines += metrics_table(r)
    add("")
    add("## Figures")
    add("")
    captions = {
        "fig3.png": "Figure 3 — position error, normal situation", "fig4.png": "Figure 4 — velocity error, normal situation",
        "fig5.png": "Figure 5 — position error, fault situation", "fig6.png": "Figure 6 — velocity error, fault situation",
        "fig7.png": "Figure 7 — Λ̂ without and with faults", "fig8.png": "Figure 8 — position error, total loss",
        "fig9.png": "Figure 9 — velocity error, total loss", "fig_rho.png": "ρ̂ under total loss",
        "fig_theory.png": "bounds (22) and (13) beside the measured times",
        "fig_sampled.png": "continuous versus 1 kHz sampled controller, fault scenario"}
    add("Top rows: the signal as in the paper; bottom rows: its magnitude on a log axis, where the steady-state "
        "differences between the controllers are visible. Dashed red lines: fault onsets.")
    for f in figures:
        add("")
        add(f"**{captions.get(f.name, f.stem)}** (`{f.name}`)")
        add("")
        add(f"![{captions.get(f.name, f.stem)}]({f.name})")
    add("")
    add("## Errata and interpretations, as applied in these runs")
    add("")
    add("Values read from the resolved scenarios of the runs; the reasoning is in `docs/paper.md` and NOTES.md.")
    add("")
    lines += _errata_lines(runs)
    add("")
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


# ----------------------------------------------------------------------------- orchestration


@dataclass
class Reproduction:
    out: Path
    report: Path
    summary: Path
    figures: list[Path]
    runs: dict[str, Run]
    claims: list[Claim]
    theory: list[TheoryCase]
    audits: list[dict[str, Any]]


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


def analyse(runs: dict[str, Run]) -> tuple[list[Claim], list[TheoryCase], list[dict[str, Any]]]:
    """The claims, the theory cases and the audits, computed from the runs."""
    g = runs.get
    claims = [claim1(g("normal"), g("normal_alt"), g("normal_fine"), g("normal_alt_fine")), claim2(g("fault"), g("fault_alt"), g("fault_sampled")),
              claim3(g("normal"), g("fault"), g("normal_deadzone"), g("fault_deadzone")),
              claim4(g("tloe"), g("tloe_sampled"))]
    cases = [c for c in (theory_case("normal", g("normal_reach"), g("normal")),
                         theory_case("fault", g("fault_reach"), g("fault"))) if c is not None]
    audits = [a for a in (audit(g("fault"), g("fault_sampled")), audit(g("tloe"), g("tloe_sampled"))) if a is not None]
    return claims, cases, audits


def make_figures(out: Path, runs: dict[str, Run], claims: list[Claim], cases: list[TheoryCase]) -> list[Path]:
    g = runs.get
    figs: list[Path] = []
    trio = ["inftsmc", "nftsmc", "ntsmc"]
    if g("normal"):
        figs.append(error_figure(g("normal"), trio, "e", out / "fig3.png",
                                 "Figure 3 — position error, normal situation (no disturbance, no fault)"))
        figs.append(error_figure(g("normal"), trio, "e_dot", out / "fig4.png", "Figure 4 — velocity error, normal situation"))
    if g("fault"):
        figs.append(error_figure(g("fault"), trio, "e", out / "fig5.png",
                                 "Figure 5 — position error, disturbance (40) and faults (41) from t = 1 s"))
        figs.append(error_figure(g("fault"), trio, "e_dot", out / "fig6.png",
                                 "Figure 6 — velocity error, disturbance (40) and faults (41)"))
    if g("normal") and g("fault") and g("normal").label("inftsmc") and g("fault").label("inftsmc"):
        figs.append(lambda_figure(g("normal"), g("fault"), g("normal_deadzone"), g("fault_deadzone"), out / "fig7.png",
                                  next((c for c in claims if c.number == 3), None)))
    if g("tloe"):
        names = {"inftsmc": "controller (32) without redundancy", "inftsmc_redundant": "redundant controller (32)-(37)"}
        labs = g("tloe").labels()
        figs.append(error_figure(g("tloe"), labs, "e", out / "fig8.png",
                                 "Figure 8 — position error, total loss of joint 2 at t = 1 s (TLOE)", names))
        figs.append(error_figure(g("tloe"), labs, "e_dot", out / "fig9.png", "Figure 9 — velocity error, TLOE", names))
        if g("tloe").label("inftsmc_redundant"):
            figs.append(rho_figure(g("tloe"), out / "fig_rho.png"))
    if cases:
        src = {"normal": (g("normal_reach"), g("normal")), "fault": (g("fault_reach"), g("fault"))}
        figs.append(theory_figure([(c, *src[c.case]) for c in cases], out / "fig_theory.png"))
    if g("fault") and g("fault_sampled") and g("fault").label("inftsmc") and g("fault_sampled").label("inftsmc"):
        figs.append(sampled_figure(g("fault"), g("fault_sampled"), out / "fig_sampled.png"))
    return figs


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
              jobs: Sequence[str] | None = None, figures: bool = True,
              progress: Callable[[str], None] | None = None) -> Reproduction:
    """Run the reproduction and write the report. Raises FtclabError for user errors.

    ``overrides`` apply to every scenario (``controllers.X.*`` only where X exists; ``stem:key=value``
    to one scenario), before each job's own overrides: e.g. ``sim.duration=4`` for short runs.
    ``jobs``: a subset of :data:`JOB_KEYS` (default all); claims whose runs are missing are
    reported as not evaluated.
    """
    from ftclab.version import __version__
    from ftclab.store import runstore as rs
    from ftclab.errors import FtclabError
    from ftclab.store.runner import execute

    say = progress or (lambda s: None)
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise FtclabError("is not a directory", file=str(out_dir))
    root = rs.runs_dir(runs_dir)
    if root.exists() and not root.is_dir():
        raise FtclabError("is not a directory", file=str(root))
    planned = plan_jobs(Path(scenarios), overrides, jobs)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FtclabError(f"cannot create the output directory: {err.strerror or err}", file=str(out_dir)) from None
    say(f"ftclab reproduce: {len(planned)} runs into {root}/, report into {out_dir}/ "
        "(the first run after an install compiles the simulation kernel: about 15 s)")
    runs: dict[str, Run] = {}
    t_start = time.perf_counter()
    for i, p in enumerate(planned, 1):
        argv = ["ftclab", "run", str(p.path), *[a for ov in p.overrides for a in ("--set", ov)],
                *[a for c in p.plan.only for a in ("--only", c)]]
        outcome = execute(p.plan, root, reporter=_Progress(i, len(planned), p.job, say), argv=argv)  # type: ignore[arg-type]
        runs[p.job.key] = read_run(p.job, outcome.run_dir)
    say(f"analysing {len(runs)} runs (read back from their MCAP logs)")
    claims, cases, audits = analyse(runs)
    figs = make_figures(out_dir, runs, claims, cases) if figures else []
    meta = {"when": time.strftime("%Y-%m-%d %H:%M:%S"), "version": __version__, "git": _git_short()}
    report = write_report(out_dir, runs, claims, cases, audits, figs, list(overrides), meta)
    summary = out_dir / "summary.json"
    data = {"meta": meta, "overrides": list(overrides), "runs_dir": str(root),
            "runs": {k: {"id": r.id, "path": str(r.data.info.path), "purpose": r.job.purpose} for k, r in runs.items()},
            "claims": [{"number": c.number, "statement": c.statement, "criterion": c.criterion,
                        "verdict": verdict(c.holds), "holds": c.holds, "measured": c.measured, "runs": c.runs,
                        "variants": [{"label": v.label, "verdict": verdict(v.holds), "holds": v.holds,
                                      "measured": v.measured, "runs": v.runs} for v in c.variants],
                        "numbers": c.numbers} for c in claims],
            "theory": [{"case": t.case, "runs": t.runs, "numbers": t.numbers, "notes": t.notes} for t in cases],
            "audit": audits, "figures": [f.name for f in figs],
            "criteria": {"claim2_factor": CLAIM2_FACTOR, "settle_rel": SETTLE_REL, "unstable_rad": UNSTABLE_RAD,
                         "rho_tol": RHO_TOL, "reach_fraction": REACH_FRACTION, "converged_rad": CONVERGED_RAD,
                         "deadzone": DEADZONE, "alt_gains": ALT_GAINS}}
    summary.write_text(json.dumps(_jsonable(data), indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    say(f"done in {time.perf_counter() - t_start:.1f} s")
    return Reproduction(out_dir, report, summary, figs, runs, claims, cases, audits)


# ----------------------------------------------------------------------------- the command


from ftclab.cli.reproduce import register  # noqa: E402,F401  (the command, kept light for the CLI)
