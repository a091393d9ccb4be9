"""report.md of the reproduction: the runs, the claims, the theory, the audit, the metrics, the errata.

Every number is computed from the runs; nothing in the report is written by hand.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

from ftclab.store.output import write_output
from ftclab.studies.paper.claims import CLAIM2_FACTOR, Claim, verdict
from ftclab.studies.paper.jobs import BASELINES, BEYOND_SCENARIO, DEADZONE, FINE_STEP, MODERN
from ftclab.studies.paper.notation import NAMES, e_, g_, s_
from ftclab.studies.paper.realism_section import section_lines
from ftclab.studies.paper.runs import JobRun, controller_metrics, status_text, tail
from ftclab.studies.paper.theory_cases import CONVERGED_RAD, REACH_FRACTION, TheoryCase


def _md_row(cells: Sequence[Any]) -> str:
    return "| " + " | ".join(str(c).replace("|", "\\|").replace("\n", " ") for c in cells) + " |"


def metrics_table(run: JobRun) -> list[str]:
    labels = run.labels()
    has_fault = any("max_abs_e_after_fault" in (controller_metrics(run, lab).get("overall") or {}) for lab in labels)
    head = ["controller", "status", "RMSE [rad]", "late RMSE j1 / j2 [rad]"]
    if has_fault:
        head.append("max \\|e\\| after fault [rad]")
    head += ["settling [s]", "peak \\|u\\| [N m]", "Λ̂(T)", "ρ̂(T)"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for lab in labels:
        m = controller_metrics(run, lab)
        ov = m.get("overall") or {}
        row = [lab, status_text(m), e_(ov.get("rmse")), " / ".join(e_(x) for x in tail(m)) or "—"]
        if has_fault:
            row.append(e_(ov.get("max_abs_e_after_fault")))
        lam = ov.get("lambda_hat_final")
        rho = ov.get("rho_hat_final")
        row += [g_(ov.get("settling_time")), g_(ov.get("peak_u")),
                ", ".join(g_(x) for x in lam) if lam else "—", ", ".join(f"{x:.3f}" for x in rho) if rho else "—"]
        lines.append(_md_row(row))
    return lines


def _errata_lines(runs: dict[str, JobRun]) -> list[str]:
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


BEYOND_TITLE = "Beyond the paper"
MODERN_TITLE = "Modern baselines"
_LONG = {"sta": "super-twisting, Levant 1993, gains after Moreno & Osorio 2012",
         "asta": "adaptive super-twisting, Shtessel, Taleb & Plestan 2012",
         "fixed_time_ntsm": "fixed-time nonsingular terminal SMC after Zuo 2015"}


def _beyond_lines(b: dict[str, Any] | None, realism: list[dict[str, Any]] | None, skipped: Sequence[str],
                  figures: Sequence[Path], part: str) -> list[str]:
    """The beyond-the-paper section: claim 2 under the realism studies, then against each modern baseline."""
    lines = ["", f"## {BEYOND_TITLE}"]
    if part == "paper":
        return lines + ["", "Not run: `--part paper` runs the paper's own runs only (`--part beyond` runs this section)."]
    lines += section_lines(realism or [], skipped, figures)
    lines += ["", f"### {MODERN_TITLE}", ""]
    if b is None:
        return lines + [f"Not evaluated: the runs of `{BEYOND_SCENARIO}.toml` are missing."]
    lines.append(
        f"The paper's fault case (`{BEYOND_SCENARIO}.toml`: disturbance (40), faults (41) from t = 1 s, "
        f"{b['duration']:g} s) with three designs the paper does not compare against: "
        + ", ".join(f"`{c}` ({_LONG[c]}, {NAMES.get(c, c).split(' ')[0]} below)" for c in MODERN)
        + ", with the default gains of docs/controllers.md, § Modern baselines (chosen before this comparison, not tuned to it). "
        f"Each is judged by claim 2's criterion against INFTSMC of the same run: its late RMSE (last "
        f"{b['late_window']:g} s) is at least {CLAIM2_FACTOR:g}× INFTSMC's at every joint, and both finish the run. "
        "The paper's own baselines are listed with the same columns; their verdicts are claim 2's.")
    for m in b["modes"]:
        label = "continuous (the controller at every RK4 stage)" if m["mode"] == "continuous" else \
            "sampled (the controllers at 1 kHz, torque held)"
        lines += ["", f"**{label}**, run `{m['run']}`:", "",
                  "| controller | status | RMSE [rad] | late RMSE j1 / j2 [rad] | max \\|e\\| after fault [rad] | "
                  "settling [s] | peak \\|u\\| [N m] | late RMSE / INFTSMC's, j1 / j2 | claim 2 against it |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for lab, r in m["rows"].items():
            name = NAMES.get(r["type"], r["type"]) + (f" [{lab}]" if lab != r["type"] else "")
            ratio = " / ".join(g_(x) for x in r["ratio"]) if r["ratio"] is not None else "1 (reference)"
            claim = f"**{verdict(r['claim2'])}**" if "claim2" in r else "—"
            lines.append(_md_row([name, r["status"], e_(r["rmse"]), " / ".join(e_(x) for x in r["tail"]) or "—",
                                  e_(r["max_after_fault"]), g_(r["settling"]), g_(r["peak_u"]), ratio, claim]))
        lines += ["", _beyond_sentence(m)]
        same = m.get("same_as_paper_run")
        if same is not None:
            lines += ["", (f"The paper's three laws in this run reproduce the paper's `{same['job']}` run (`{same['run']}`): "
                           f"largest relative difference of their late RMSE {g_(same['max_rel_diff'])}"
                           + (" (identical)." if same["max_rel_diff"] == 0 else "."))]
    return lines


def _beyond_sentence(m: dict[str, Any]) -> str:
    """One sentence per mode, computed: against which modern baselines claim 2 holds, and by what factor."""
    rows = m["rows"]
    held = [lab for lab, h in m["verdicts"].items() if h]
    lost = [lab for lab, h in m["verdicts"].items() if h is False]
    parts = []
    if held:
        parts.append("claim 2 holds against " + ", ".join(
            f"{NAMES.get(rows[lab]['type'], lab).split(' ')[0]} (smallest ratio {g_(rows[lab].get('min_ratio'))})"
            for lab in held))
    if lost:
        parts.append(("it" if held else "claim 2") + " does not hold against " + ", ".join(
            f"{NAMES.get(rows[lab]['type'], lab).split(' ')[0]} (smallest ratio {g_(rows[lab].get('min_ratio'))}"
            + ("; its late error is below INFTSMC's" if all(x is not None and x < 1 for x in rows[lab]["ratio"] or [])
               else "") + ")" for lab in lost))
    undecided = [lab for lab, h in m["verdicts"].items() if h is None]
    if undecided:
        parts.append("not evaluated for " + ", ".join(undecided))
    mode = "In continuous mode" if m["mode"] == "continuous" else "With the controllers at 1 kHz"
    return f"{mode}, " + "; ".join(parts) + "." if parts else f"{mode}: no modern baseline in the run."


def report_name(part: str) -> str:
    """report.md for the whole reproduction; report_paper.md, report_beyond.md for a part (a part run into
    the same directory leaves the whole report alone)."""
    return "report.md" if part == "all" else f"report_{part}.md"


_CAPTIONS = {
    "fig3.png": "Figure 3 — position error, normal situation", "fig4.png": "Figure 4 — velocity error, normal situation",
    "fig5.png": "Figure 5 — position error, fault situation", "fig6.png": "Figure 6 — velocity error, fault situation",
    "fig7.png": "Figure 7 — Λ̂ without and with faults", "fig8.png": "Figure 8 — position error, total loss",
    "fig9.png": "Figure 9 — velocity error, total loss", "fig_rho.png": "ρ̂ under total loss",
    "fig_theory.png": "bounds (22) and (13) beside the measured times",
    "fig_sampled.png": "continuous versus 1 kHz sampled controller, fault scenario",
    "fig_beyond.png": "beyond the paper: the fault case with three modern baselines, continuous and sampled"}


def _figure_lines(figures: Sequence[Path]) -> list[str]:
    lines = ["## Figures", "", "Top rows: the signal as in the paper; bottom rows: its magnitude on a log axis, where the "
             "steady-state differences between the controllers are visible. Dashed red lines: fault onsets."]
    for f in figures:
        cap = _CAPTIONS.get(f.name, f.stem)
        lines += ["", f"**{cap}** (`{f.name}`)", "", f"![{cap}]({f.name})"]
    return lines


def write_report(out: Path, runs: dict[str, JobRun], claims: list[Claim], theory_cases: list[TheoryCase],
                 audits: list[dict[str, Any]], figures: list[Path], extra: Sequence[str], meta: dict[str, Any],
                 beyond: dict[str, Any] | None = None, realism: list[dict[str, Any]] | None = None,
                 skipped: Sequence[str] = (), realism_figures: Sequence[Path] = (),
                 tuned: dict[str, Any] | None = None) -> Path:
    """Write ``out/report.md``; ``extra``: the overrides applied to every run; ``meta``: when, version, git,
    part; ``beyond``: :func:`ftclab.studies.paper.beyond.beyond` (its section says "not evaluated" when
    None); ``realism``: the studies' results (:func:`ftclab.studies.paper.realism_section.study_result`),
    ``skipped``: why a study did not run, ``realism_figures``: their figures; ``tuned``: the tuned
    comparison (:func:`ftclab.studies.paper.tuned.run_tuned`; part "tuned" writes only its section)."""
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
            + ", ".join(f"`{x}`" for x in extra) + "."
            + (" A realism study whose sweep sets one of these keys itself keeps its own value (its section says "
               "which)." if any(r.get("shadowed") for r in realism or []) else ""))
    if meta.get("part") != "tuned":  # the tuned comparison lists its own runs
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
    part = meta.get("part", "all")
    if part == "tuned":  # the tuned comparison alone (studies/paper/tuned.py)
        from ftclab.studies.paper.tuned import section_lines as tuned_lines

        lines += tuned_lines(tuned, [f for f in realism_figures if f.name == "fig_tuned.png"])
    elif part != "beyond":  # the paper's own sections
        add("")
        add("## The claims")
        add("")
        add("The paper prints no numbers: its figures are its only quantitative record (docs/paper.md, § Claims). "
            "Each claim is judged by a stated criterion from the runs' metrics and signals.")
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
    if part != "tuned":
        lines += _beyond_lines(beyond, realism, skipped, realism_figures, part)
    if part not in ("beyond", "tuned"):
        add("")
        add("## Theory beside the measurement")
        add("")
        add("Bound (22), with (21) corrected (docs/paper.md, § Errata, 5), for the reaching phase of ϑ1 = σ1, "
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
            "(`ftclab.studies.paper.theory.surface_time`, down to the convergence threshold).")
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
                "floors, exact Ξ⁻¹); the implementation regularises all three (docs/paper.md, § Errata, 2-3), so the "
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
            "metrics.settle_band for good (— never); peak |u|: the largest logged commanded torque (each row after t = 0 is its mean over the log interval: what the plant received); "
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
        lines += _figure_lines(figures)
        add("")
        add("## Errata and interpretations, as applied in these runs")
        add("")
        add("Values read from the resolved scenarios of the runs; the reasoning is in `docs/paper.md`, "
            "§ Readings and corrections.")
        add("")
        lines += _errata_lines(runs) if runs else ["Not evaluated: no run of the paper's scenarios."]
        add("")
    elif part == "beyond":
        add("")
        lines += _figure_lines(figures)
    path = out / report_name(meta.get("part", "all"))
    text = "\n".join(lines)  # a RunError naming it on a full disk, a FIFO or device in its place
    write_output(path, lambda tmp: tmp.write_bytes(text.encode("utf-8")), streams=False)
    return path
