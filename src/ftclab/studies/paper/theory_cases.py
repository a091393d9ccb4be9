"""The finite-time bounds (22) and (13) evaluated for the runs, beside the measured times.

For each case (normal, fault) the bounds of :mod:`ftclab.studies.paper.theory` are computed from the
gains and the logged initial values, and the precondition of (22), Λ̂ + ς ≥ Λ (Theorem 1), is
checked against the true bound Λ = ‖ΞΔ‖∞ reconstructed from the logged states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ftclab.sim import signals as sg
from ftclab.studies.paper import theory
from ftclab.studies.paper.notation import g_, s_
from ftclab.studies.paper.runs import JobRun

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

#: Theory: "reached" is the first time V2 ≤ REACH_FRACTION · V2(0).
REACH_FRACTION = 1e-3
#: Theory: "converged" is the time after which max_i |e_i| stays below this, rad.
CONVERGED_RAD = 1e-6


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


def uncertainty_bound(run: JobRun, label: str, upto: float) -> dict[str, "np.ndarray"]:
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
    sel = sig[sg.T.name] < upto
    t, q, qd = sig[sg.T.name][sel], sig[sg.Q.name][sel], sig[sg.Q_DOT.name][sel]
    e, ed, u = sig[sg.E.name][sel], sig[sg.E_DOT.name][sel], sig[sg.U.name][sel]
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
    lam = sig[sg.LAMBDA_HAT.name][sel] + pr["varsigma"]
    bound = xd if lam.shape[1] > 1 else xd.max(axis=1, keepdims=True)
    return {sg.T.name: t, "bound": bound, "lam": lam}


def v2_series(sig: dict[str, "np.ndarray"]) -> "np.ndarray":
    """V2(t) = ½(‖ϑ1‖² + ‖ϑ2‖²) from the logged ϑ1, ϑ2."""
    import numpy as np

    return 0.5 * (np.sum(sig[sg.THETA1.name] ** 2, axis=1) + np.sum(sig[sg.THETA2.name] ** 2, axis=1))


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


def theory_case(case: str, fine: JobRun | None, coarse: JobRun | None) -> TheoryCase | None:
    """Bounds (22) and (13) from the gains and the logged initial values, beside the measured times.

    ``fine``: the reaching-phase run logged at every step; ``coarse``: the full run (1 ms log).
    """
    import numpy as np


    src = fine if fine is not None and fine.label("inftsmc") else coarse
    if src is None or not src.label("inftsmc"):
        return None
    lab = src.label("inftsmc")
    pr = src.params(lab)
    sig = src.sig(lab)
    t = sig[sg.T.name]
    V = v2_series(sig)
    v0 = float(V[0])
    level = REACH_FRACTION * v0
    onsets = src.fault_starts()
    # The reaching phase ends at the first fault onset (or with the run): "reached" is for good within it.
    win = t < min(onsets) if onsets else np.ones(t.size, dtype=bool)
    t_r = _below_for_good(t[win], V[win], level)
    if t_r is None and coarse is not None and src is not coarse and coarse.label("inftsmc"):
        cs = coarse.sig(coarse.label("inftsmc"))
        cw = cs[sg.T.name] < min(onsets) if onsets else np.ones(cs[sg.T.name].size, dtype=bool)
        t_r = _below_for_good(cs[sg.T.name][cw], v2_series(cs)[cw], level)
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
    in_reach = unc[sg.T.name] <= (t_r if t_r is not None else unc[sg.T.name][-1])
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
        notes.append("Λ̂ + ς ≥ Λ = ‖ΞΔ‖∞ at every logged sample up to the measured reaching time: t0 = 0.")
    else:
        bad = np.nonzero(~ok & in_reach)[0]
        i0 = int(bad[-1]) + 1
        if t_r is not None and i0 < in_reach.sum() and unc[sg.T.name][i0] < t_r:
            t0 = float(unc[sg.T.name][i0])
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
        e_tr = sig[sg.E.name][k] if k is not None else None
        if e_tr is None and coarse is not None:
            cs = coarse.sig(coarse.label("inftsmc"))
            e_tr = cs[sg.E.name][int(np.searchsorted(cs[sg.T.name], t_r))]
        tc = theory.convergence_time_bound(list(e_tr), pr["k1"], pr["k2"], pr["p"])
        ideal = max(theory.surface_time(x, pr["k1"], pr["k2"], pr["p"], to=CONVERGED_RAD) for x in e_tr)
        measured = None
        if coarse is not None and coarse.label("inftsmc"):
            cs = coarse.sig(coarse.label("inftsmc"))
            if (coarse.metrics.get(coarse.label("inftsmc")) or {}).get("status") == "ok":
                measured = _below_for_good(cs[sg.T.name], np.max(np.abs(cs[sg.E.name]), axis=1), CONVERGED_RAD)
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
                     "(σ1(0) = 0 is where α1 = −ζϑ1 − βϑ1^[γ] has an infinite slope, docs/paper.md, § Errata, 3; "
                     "the ε_α floor leaves that term uncompensated), then decays while ϑ2 changes sign every few ms, which "
                     "is why “reached” is judged for good.")
    floor = float(np.median(V[t >= t[-1] * 0.8])) if t.size > 10 else None
    nums = {"params": {k: pr[k] for k in ("k1", "k2", "p", "zeta", "beta", "gamma", "varsigma", "eps_s", "eps_alpha")},
            "v2_0": v0, "theta1_0": sig[sg.THETA1.name][0].tolist(), "theta2_0": sig[sg.THETA2.name][0].tolist(),
            "e_0": sig[sg.E.name][0].tolist(), "t0": t0, "precondition": how, "reach_bound": bound,
            "reach_bound_t0_0": b0, "reach_measured": t_r, "reach_fractions": fractions,
            "lambda_true_median": lam_med, "lambda_true_max": lam_max, "lambda_hat_plus_varsigma_max": lhat,
            "v2_floor": floor, "v2_peak": peak, "v2_after_reach": after, "log_period": float(t[1] - t[0]) if t.size > 1 else None, **conv}
    runs = [r.id for r in (fine, coarse) if r is not None]
    return TheoryCase(case, runs, nums, notes)
