"""The paper's four claims (Section 4), each judged from the runs by a stated criterion.

The paper prints no numbers (docs/paper.md, § Claims), so every claim gets a criterion, the
constants below, written into the report with the verdict and the numbers it used. The
``check_claimN`` functions work on metrics dictionaries only; ``claimN`` reads the runs and adds
the variants (other baseline gains, a finer step, the Λ̂ dead zone, sampled mode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from ftclab.sim import signals as sg
from ftclab.studies.paper.jobs import ALT_GAINS, BASELINES, DEADZONE, FINE_STEP
from ftclab.studies.paper.notation import NAMES, e_, g_, s_
from ftclab.studies.paper.runs import JobRun, controller_metrics, settle, tail

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

#: Claim 2: "larger steady-state error" means at least this factor in late RMSE, per joint.
CLAIM2_FACTOR = 10.0
#: Claim 3: Λ̂ "settles" when it changes by at most this fraction of its final value over the
#: scenario's late window (metrics.late_window).
SETTLE_REL = 0.01
#: Claim 4: "loses stability" means diverged, or max |e| after the fault above this, rad.
UNSTABLE_RAD = 1.0
#: Claim 4: ρ̂ "estimates" the effectiveness when |ρ̂_i(T) - ρ_i(T)| is at most this.
RHO_TOL = 0.1


@dataclass
class Variant:
    """The verdict of a claim under another setting (gains, Λ̂ law, sampled mode)."""

    label: str
    holds: bool | None
    measured: str
    runs: list[str]


@dataclass
class Claim:
    """One claim judged: its criterion, the verdict, what was measured, and the runs it rests on."""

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


def claim1(normal: JobRun | None, alt: JobRun | None = None, fine: JobRun | None = None, alt_fine: JobRun | None = None) -> Claim:
    """Claim 1 from the normal run; variants: the alternative baseline gains, a finer RK4 step, both."""
    if normal is None:
        return _not_evaluated(1, CRITERION1, "the normal run is missing")
    labs = {c: normal.label(c) for c in ("inftsmc", "nftsmc", "ntsmc")}
    if any(v is None for v in labs.values()):
        return _not_evaluated(1, CRITERION1, "the normal run lacks one of the three controllers")
    ms = {c: controller_metrics(normal, lab) for c, lab in labs.items()}
    holds, nums = check_claim1(ms["inftsmc"], ms["nftsmc"], ms["ntsmc"])
    c = Claim(1, STATEMENTS[1], CRITERION1, holds, _claim1_text(nums), [normal.id], numbers=nums)
    gains = ", ".join(f"{b}.{k} = {normal.params(labs[b]).get(k):g}" for b in BASELINES for k in ALT_GAINS.get(b, {}))
    step = (normal.resolved.get("sim") or {}).get("step")
    c.details.append(f"Setting of this verdict: the scenario file's baseline gains ({gains}, …; the paper gives none) "
                     f"and RK4 step {step:g} s.")
    alt_text = ", ".join(f"{b}.{k} = {v:g}" for b, g in ALT_GAINS.items() for k, v in g.items())

    def variant(key: str, label: str, prop_run: JobRun | None, base_run: JobRun | None) -> None:
        if prop_run is None or base_run is None or not prop_run.label("inftsmc") or not all(
                base_run.label(b) for b in BASELINES):
            return
        h, n = check_claim1(controller_metrics(prop_run, prop_run.label("inftsmc")), controller_metrics(base_run, base_run.label("nftsmc")),
                            controller_metrics(base_run, base_run.label("ntsmc")))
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


def claim2(fault: JobRun | None, alt: JobRun | None = None, sampled: JobRun | None = None) -> Claim:
    """Claim 2 from the fault run (variants: the alternative baseline gains, the sampled mode)."""
    if fault is None or not fault.label("inftsmc"):
        return _not_evaluated(2, CRITERION2, "the fault run (with INFTSMC) is missing")

    def bases(run: JobRun) -> dict[str, dict]:
        return {b: controller_metrics(run, run.label(b)) for b in BASELINES if run.label(b)}

    prop = controller_metrics(fault, fault.label("inftsmc"))
    holds, nums = check_claim2(prop, bases(fault))
    c = Claim(2, STATEMENTS[2], CRITERION2, holds, _claim2_text(nums), [fault.id], numbers=nums)
    if alt is not None and bases(alt):
        h, n = check_claim2(prop, bases(alt))
        alt_text = ", ".join(f"{b}.{k} = {v:g}" for b, g in ALT_GAINS.items() for k, v in g.items())
        c.variants.append(Variant(f"alternative baseline gains ({alt_text}); INFTSMC unchanged", h,
                                  _claim2_text(n), [fault.id, alt.id]))
        c.numbers["alternative"] = n
    if sampled is not None and sampled.label("inftsmc"):
        h, n = check_claim2(controller_metrics(sampled, sampled.label("inftsmc")), bases(sampled))
        c.variants.append(Variant("all three controllers sampled at 1 kHz (sim.mode = sampled)", h,
                                  _claim2_text(n), [sampled.id]))
        c.numbers["sampled"] = n
    return c


CRITERION3 = (f"*settles*: over the late window (the last metrics.late_window s) Λ̂ changes by at most "
              f"{SETTLE_REL:.0%} of its final value, in both the normal and the fault run (every component "
              "when Λ̂ is per joint); *larger*: the final Λ̂ (summed over components) is larger with faults. "
              "Holds if both runs settle and the fault value is larger.")


def lambda_drift(run: JobRun, label: str) -> dict[str, Any]:
    """Λ̂ of a run: final value, change over the late window (absolute, per second, relative)."""
    import numpy as np

    sig = run.sig(label)
    t, lam = sig[sg.T.name], sig[sg.LAMBDA_HAT.name]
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


def claim3(normal: JobRun | None, fault: JobRun | None, normal_dz: JobRun | None = None, fault_dz: JobRun | None = None) -> Claim:
    """Claim 3 from Λ̂ of the normal and fault runs (variant: the Λ̂ dead zone)."""
    if normal is None or fault is None or not normal.label("inftsmc") or not fault.label("inftsmc"):
        return _not_evaluated(3, CRITERION3, "the normal or the fault run is missing")
    ln, lf = lambda_drift(normal, normal.label("inftsmc")), lambda_drift(fault, fault.label("inftsmc"))
    holds, nums = check_claim3(ln, lf)
    dz = normal.params(normal.label("inftsmc")).get("lambda_deadzone", 0.0)
    c = Claim(3, STATEMENTS[3], CRITERION3, holds, _claim3_text(nums), [normal.id, fault.id], numbers=nums)
    c.details.append(f"Adaptation law of this verdict: the paper's (23), Λ̂̇ = ‖ϑ2‖₁/δ "
                     f"(lambda_deadzone = {dz:g}). Λ̂ never decreases under (23); inside the boundary layer "
                     "of sat(ϑ2/ω) ϑ2 does not vanish, so Λ̂ keeps creeping up (docs/paper.md, § Errata, 6).")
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


def check_claim4(run: JobRun) -> tuple[bool | None, dict[str, Any]]:
    import numpy as np

    plain, red = run.label("inftsmc"), run.label("inftsmc_redundant")
    if plain is None or red is None:
        return None, {}
    mp, mr = controller_metrics(run, plain), controller_metrics(run, red)
    maxe = (mp.get("overall") or {}).get("max_abs_e_after_fault")
    lost = mp.get("status") == "diverged" or (maxe is not None and maxe > UNSTABLE_RAD)
    tr = tail(mr)
    band = run.settle_band
    tracks = mr.get("status") == "ok" and bool(tr) and all(x is not None and x < band for x in tr)
    sig = run.sig(red)
    rho_hat = sig[sg.RHO_HAT.name][-1]
    rho = true_effectiveness(run.resolved, sig[sg.T.name][-1:], rho_hat.size)[0]
    faulty = sorted({int(f["joint"]) - 1 for f in run.resolved.get("faults") or [] if f.get("kind") == "effectiveness"})
    est = all(abs(rho_hat[j] - rho[j]) <= RHO_TOL for j in faulty) if faulty else None
    onsets = [float(f.get("start", 0.0)) for f in run.resolved.get("faults") or []]
    before = None
    if onsets and min(onsets) > 0:
        i = int(np.searchsorted(sig[sg.T.name], min(onsets))) - 1
        before = sig[sg.RHO_HAT.name][max(i, 0)].tolist()
    holds = bool(lost and tracks and (est is not False))
    return holds, {"plain_status": mp.get("status"), "plain_t_stop": mp.get("t_stop"), "plain_max_e": maxe,
                   "lost": lost, "redundant_status": mr.get("status"), "redundant_tail": tr, "band": band,
                   "tracks": tracks, sg.RHO_HAT.name: rho_hat.tolist(), "rho": rho.tolist(), "faulty": [j + 1 for j in faulty],
                   "estimated": est, "t_end": float(sig[sg.T.name][-1]),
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
    rho = ("ρ̂(T) = " + ", ".join(f"{x:.3f}" for x in nums[sg.RHO_HAT.name]) + " against ρ(T) = "
           + ", ".join(f"{x:g}" for x in nums["rho"]) + f" (faulty joint(s) {nums['faulty']})")
    return f"{plain}; {red}; {rho}"


def claim4(tloe: JobRun | None, sampled: JobRun | None = None) -> Claim:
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
