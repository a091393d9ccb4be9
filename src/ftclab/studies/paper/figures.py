"""The paper's figures 3-9, and ρ̂, the bounds, the sampled-mode audit and the modern baselines, drawn from the runs (PNG).

matplotlib (Agg) and numpy are imported inside the functions that draw.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ftclab.sim import signals as sg
from ftclab.store.output import write_output
from ftclab.studies.paper.claims import Claim, lambda_drift, true_effectiveness, verdict
from ftclab.studies.paper.jobs import BASELINES, DEADZONE
from ftclab.studies.paper.notation import NAMES, e_
from ftclab.studies.paper.runs import JobRun, controller_metrics
from ftclab.studies.paper.theory_cases import CONVERGED_RAD, REACH_FRACTION, TheoryCase, v2_series

#: One colour per controller type, the same in every figure.
COLORS = {"inftsmc": "tab:red", "nftsmc": "tab:blue", "ntsmc": "tab:green", "inftsmc_redundant": "tab:purple",
          "sta": "tab:brown", "asta": "tab:pink", "fixed_time_ntsm": "tab:olive"}

_SUB = "₀₁₂₃₄₅₆₇₈₉"


def _save(fig: Any, path: Path) -> None:
    """Write a figure through a temp file: a full disk leaves no partial PNG (RunError naming it)."""
    import matplotlib.pyplot as plt

    try:
        write_output(path, lambda tmp: fig.savefig(tmp, dpi=110, format=path.suffix[1:] or "png"), streams=False)
    finally:
        plt.close(fig)


def _sub(i: int) -> str:
    return "".join(_SUB[int(c)] for c in str(i))


def _onsets(run: JobRun, label: str) -> list[float]:
    import numpy as np

    sig = run.sig(label)
    fa = sig.get(sg.FAULTS_ACTIVE.name)
    if fa is None or not sig[sg.T.name].size:
        return sorted(set(run.fault_starts()))
    out = set()
    for j in range(fa.shape[1]):
        col = fa[:, j].astype(bool)
        rise = np.nonzero(col & ~np.concatenate([[False], col[:-1]]))[0]
        out.update(float(sig[sg.T.name][i]) for i in rise)
    return sorted(out) or sorted(set(run.fault_starts()))


def _mark_onsets(ax: Any, onsets: list[float], label: bool) -> None:
    for t0 in onsets:
        ax.axvline(t0, color="crimson", ls="--", lw=1.0, alpha=0.85, zorder=0)
        if label:
            ax.annotate(f"fault t = {t0:g} s", xy=(t0, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -3),
                        textcoords="offset points", va="top", fontsize=8, color="crimson", zorder=10,
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.85))


def _late(run: JobRun, labels: list[str]) -> dict[tuple[float, float], None]:
    """The spans (s) over which the controllers' rmse_late is averaged (:func:`ftclab.sim.metrics.late_span`:
    the metric's own rows), one per distinct window; a diverged law's is empty (its late metrics are undefined)."""
    from ftclab.sim.metrics import late_span

    out: dict[tuple[float, float], None] = {}
    for lab in labels:
        if lab not in run.labels():
            continue
        t = run.sig(lab)[sg.T.name]
        span = late_span(t, status=str(controller_metrics(run, lab).get("status") or "ok"), duration=run.duration,
                         late_window=run.late_window) if t.size else None
        if span is not None:
            out[span] = None
    return out


def _shade_late(ax: Any, spans: dict[tuple[float, float], None], window: float, label: bool) -> None:
    """Shade the late window(s) of rmse_late; ``label``: name it in the legend (once per figure)."""
    for k, (a, b) in enumerate(spans):
        ax.axvspan(a, b, color="0.5", alpha=0.12, lw=0, zorder=0,
                   label=f"late window of rmse_late (the last {window:g} s)" if label and k == 0 else None)


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "legend.fontsize": 8, "axes.grid": True,
                         "grid.alpha": 0.3})
    return plt


def _series(run: JobRun, labels: list[str], key: str) -> list[tuple[str, str, Any, Any, dict[str, Any]]]:
    out = []
    for lab in labels:
        if lab not in run.labels():
            continue
        sig = run.sig(lab)
        ctype = run.params(lab).get("type", lab)
        out.append((lab, ctype, sig[sg.T.name], sig[key], controller_metrics(run, lab)))
    return out


def error_figure(run: JobRun, labels: list[str], key: str, path: Path, title: str,
                 names: dict[str, str] | None = None) -> Path:
    """A paper-style figure: (a) joint 1, (b) joint 2; top row the signal, bottom row |signal| on a log axis."""
    import numpy as np

    plt = _plt()
    series = _series(run, labels, key)
    n = series[0][3].shape[1]
    shown = sg.E if key == sg.E.name else sg.E_DOT
    sym, unit = shown.label, shown.unit
    fig, axes = plt.subplots(2, n, figsize=(5.6 * n, 6.6), sharex=True, squeeze=False,
                             gridspec_kw={"height_ratios": [1, 1.15]})
    onsets = _onsets(run, series[0][0])
    windows = _late(run, labels) if key == sg.E.name else {}  # rmse_late is of e: ė's figures are not shaded
    notes = []
    for j in range(n):
        ax, axl = axes[0, j], axes[1, j]
        _shade_late(ax, windows, run.late_window, j == 0)
        _shade_late(axl, windows, run.late_window, False)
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
    _save(fig, path)
    return path


def lambda_figure(normal: JobRun, fault: JobRun, normal_dz: JobRun | None, fault_dz: JobRun | None, path: Path,
                  claim: Claim | None) -> Path:
    """Figure 7: Λ̂ (a) without and (b) with faults; the paper's law, and the dead-zone option dashed."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11.2, 4.4), squeeze=False)
    for j, (run, dz, name) in enumerate(((normal, normal_dz, "normal"), (fault, fault_dz, "fault"))):
        ax = axes[0, j]
        lab = run.label("inftsmc")
        sig = run.sig(lab)
        d = lambda_drift(run, lab)
        ax.plot(sig[sg.T.name], sig[sg.LAMBDA_HAT.name][:, 0], color="tab:red", lw=1.4,
                label=f"paper's law (23): late drift {e_(d['rate'][0])} /s ({d['relative'][0]:.1%} over the last "
                      f"{d['window']:.3g} s)")
        if dz is not None and dz.label("inftsmc"):
            s2 = dz.sig(dz.label("inftsmc"))
            d2 = lambda_drift(dz, dz.label("inftsmc"))
            ax.plot(s2[sg.T.name], s2[sg.LAMBDA_HAT.name][:, 0], color="black", ls="--", lw=1.2,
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
    _save(fig, path)
    return path


def rho_figure(run: JobRun, path: Path) -> Path:
    """ρ̂_i(t) of the redundant controller under total loss, beside the true effectiveness ρ_i(t)."""

    plt = _plt()
    lab = run.label("inftsmc_redundant")
    sig = run.sig(lab)
    t, rh = sig[sg.T.name], sig[sg.RHO_HAT.name]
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
    _save(fig, path)
    return path


def sampled_figure(cont: JobRun, samp: JobRun, path: Path) -> Path:
    """The audit: INFTSMC continuous vs sampled (|e| per joint, Λ̂), the baselines sampled in light."""
    import numpy as np

    plt = _plt()
    lab = cont.label("inftsmc")
    n = cont.sig(lab)[sg.E.name].shape[1]
    fig, axes = plt.subplots(1, n + 1, figsize=(5.0 * (n + 1), 4.4), squeeze=False)
    for j in range(n):
        ax = axes[0, j]
        for b in BASELINES:
            if samp.label(b):
                s = samp.sig(samp.label(b))
                ax.semilogy(s[sg.T.name], np.clip(np.abs(s[sg.E.name][:, j]), 1e-12, None), color=COLORS[b], lw=0.7, alpha=0.45,
                            label=f"{NAMES[b]}, sampled 1 kHz")
        for run, style, mode in ((cont, "-", "continuous"), (samp, "-", "sampled 1 kHz")):
            s = run.sig(run.label("inftsmc"))
            ax.semilogy(s[sg.T.name], np.clip(np.abs(s[sg.E.name][:, j]), 1e-12, None), lw=1.0,
                        color="tab:red" if mode == "continuous" else "darkorange", ls=style, label=f"INFTSMC, {mode}")
        _shade_late(ax, _late(cont, [lab]) | _late(samp, [samp.label("inftsmc") or lab]), cont.late_window, j == 0)
        ax.set_ylim(bottom=1e-11)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"|e{_sub(j + 1)}| [rad], log")
        ax.set_title(f"({'abc'[j]}) joint {j + 1}")
        ax.grid(True, which="both", alpha=0.25)
        _mark_onsets(ax, _onsets(cont, lab), j == 0)
    ax = axes[0, n]
    for run, mode, col in ((cont, "continuous", "tab:red"), (samp, "sampled 1 kHz", "darkorange")):
        s = run.sig(run.label("inftsmc"))
        ax.semilogy(s[sg.T.name], np.clip(s[sg.LAMBDA_HAT.name][:, 0], 1e-6, None), color=col, lw=1.3, label=f"INFTSMC, {mode}")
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
    _save(fig, path)
    return path


def beyond_figure(cont: JobRun | None, samp: JobRun | None, path: Path) -> Path:
    """Beyond the paper: |e| per joint of the paper's laws and the modern baselines, one row per mode."""
    import numpy as np

    plt = _plt()
    rows = [(r, m) for r, m in ((cont, "continuous"), (samp, "sampled 1 kHz")) if r is not None]
    first = rows[0][0]
    n = first.sig(first.labels()[0])[sg.E.name].shape[1]
    fig, axes = plt.subplots(len(rows), n, figsize=(5.8 * n, 3.6 * len(rows)), squeeze=False)
    for i, (run, mode) in enumerate(rows):
        ctrls = run.resolved.get("controllers") or {}
        for j in range(n):
            ax = axes[i, j]
            for lab in run.labels():
                ctype = (ctrls.get(lab) or {}).get("type", lab)
                s = run.sig(lab)
                ax.semilogy(s[sg.T.name], np.clip(np.abs(s[sg.E.name][:, j]), 1e-12, None), lw=0.9, color=COLORS.get(ctype),
                            label=NAMES.get(ctype, lab))
            _shade_late(ax, _late(run, run.labels()), run.late_window, i == 0 and j == 0)
            ax.set_ylim(bottom=1e-11)
            ax.set_xlabel("t [s]")
            ax.set_ylabel(f"|e{_sub(j + 1)}| [rad], log")
            ax.set_title(f"({'abcdefgh'[i * n + j]}) joint {j + 1}, {mode} — run {run.id}", fontsize=9)
            ax.grid(True, which="both", alpha=0.25)
            _mark_onsets(ax, _onsets(run, run.labels()[0]), j == 0)
    h, lg = axes[0, 0].get_legend_handles_labels()
    fig.legend(h, lg, loc="lower center", ncol=min(len(lg), 6), frameon=False)
    fig.suptitle("Beyond the paper: the fault case (40)-(41) with three modern baselines (docs/controllers.md, § Modern baselines)",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    _save(fig, path)
    return path


def theory_figure(cases: list[tuple[TheoryCase, JobRun | None, JobRun | None]], path: Path) -> Path:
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
        V = v2_series(s)
        sel = s[sg.T.name] <= horizon
        ax.semilogy(s[sg.T.name][sel] * 1e3, V[sel], color=col, lw=1.3 if k == 0 else 1.0, zorder=3 - k,
                    label=f"V2, {case.case}")
        if nums.get("reach_measured") is not None:
            ax.axvline(nums["reach_measured"] * 1e3, color=col, lw=0.8, ls=":")
        b = nums.get("reach_bound") if nums.get("reach_bound") is not None else nums.get("reach_bound_t0_0")
        ax.axvline(b * 1e3, color=col, ls="--", lw=1.0,
                   label=f"bound (22), {case.case}: {b * 1e3:.1f} ms" + ("" if nums.get("reach_bound") is not None
                                                                       else " (precondition not met)"))
        if coarse is not None and coarse.label("inftsmc"):
            c = coarse.sig(coarse.label("inftsmc"))
            bx.semilogy(c[sg.T.name], np.clip(np.max(np.abs(c[sg.E.name]), axis=1), 1e-12, None), color=col, lw=1.0,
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
    _save(fig, path)
    return path


def make_figures(out: Path, runs: dict[str, JobRun], claims: list[Claim], cases: list[TheoryCase]) -> list[Path]:
    """Draw every figure whose runs are present into ``out``; returns their paths."""
    g = runs.get
    figs: list[Path] = []
    trio = ["inftsmc", "nftsmc", "ntsmc"]
    if g("normal"):
        figs.append(error_figure(g("normal"), trio, sg.E.name, out / "fig3.png",
                                 "Figure 3 — position error, normal situation (no disturbance, no fault)"))
        figs.append(error_figure(g("normal"), trio, sg.E_DOT.name, out / "fig4.png", "Figure 4 — velocity error, normal situation"))
    if g("fault"):
        figs.append(error_figure(g("fault"), trio, sg.E.name, out / "fig5.png",
                                 "Figure 5 — position error, disturbance (40) and faults (41) from t = 1 s"))
        figs.append(error_figure(g("fault"), trio, sg.E_DOT.name, out / "fig6.png",
                                 "Figure 6 — velocity error, disturbance (40) and faults (41)"))
    if g("normal") and g("fault") and g("normal").label("inftsmc") and g("fault").label("inftsmc"):
        figs.append(lambda_figure(g("normal"), g("fault"), g("normal_deadzone"), g("fault_deadzone"), out / "fig7.png",
                                  next((c for c in claims if c.number == 3), None)))
    if g("tloe"):
        names = {"inftsmc": "controller (32) without redundancy", "inftsmc_redundant": "redundant controller (32)-(37)"}
        labs = g("tloe").labels()
        figs.append(error_figure(g("tloe"), labs, sg.E.name, out / "fig8.png",
                                 "Figure 8 — position error, total loss of joint 2 at t = 1 s (TLOE)", names))
        figs.append(error_figure(g("tloe"), labs, sg.E_DOT.name, out / "fig9.png", "Figure 9 — velocity error, TLOE", names))
        if g("tloe").label("inftsmc_redundant"):
            figs.append(rho_figure(g("tloe"), out / "fig_rho.png"))
    if cases:
        src = {"normal": (g("normal_reach"), g("normal")), "fault": (g("fault_reach"), g("fault"))}
        figs.append(theory_figure([(c, *src[c.case]) for c in cases], out / "fig_theory.png"))
    if g("fault") and g("fault_sampled") and g("fault").label("inftsmc") and g("fault_sampled").label("inftsmc"):
        figs.append(sampled_figure(g("fault"), g("fault_sampled"), out / "fig_sampled.png"))
    if g("fault_baselines") or g("fault_baselines_sampled"):
        figs.append(beyond_figure(g("fault_baselines"), g("fault_baselines_sampled"), out / "fig_beyond.png"))
    return figs
