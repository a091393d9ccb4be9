"""Beyond the paper, in the reproduction: claim 2 under each realism study, its table, figure and verdicts.

Each study (:data:`ftclab.studies.paper.jobs.STUDIES`) is a campaign of a shipped sweep; claim 2 is
judged at every point by :func:`ftclab.studies.paper.realism.verdicts` (the claim's own criterion,
:func:`ftclab.studies.paper.claims.check_claim2`). This module turns the verdicts along the swept
value into the report's sentences ("holds for L ≥ 1e4 N m; fails for L ≤ 5000 N m"), its tables and
its figures. Every number comes from the campaigns' records.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from ftclab.studies.paper.notation import NAMES as LAWS, e_, g_
from ftclab.studies.paper.runs import tail
from ftclab.studies.paper.realism import NAMES, PAPER, PAPER_BASELINES, UNITS

__all__ = ["study_result", "study_lines", "section_lines", "realism_figures", "PAPER"]


def _x(value: Any) -> float | None:
    """A swept value on a figure's axis: a number, or the largest magnitude of a per-joint list."""
    if isinstance(value, list):
        nums = [abs(float(v)) for v in value if isinstance(v, (int, float)) and not isinstance(v, bool)]
        return max(nums) if nums else None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return None


def _tail_max(m: dict[str, Any]) -> float | None:
    """A law's worst joint's late RMSE, rad (None when it did not finish or a joint's is undefined)."""
    t = tail(m)
    return max(t) if m.get("status") == "ok" and t and None not in t else None  # type: ignore[type-var]


def _worst_joint(m: dict[str, Any]) -> int | None:
    """The joint (from 1) of a finished law's largest late RMSE."""
    worst = _tail_max(m)
    return None if worst is None else tail(m).index(worst) + 1


def study_result(study: Any, cdir: Path) -> dict[str, Any]:
    """One finished study: per point the swept values, each law's status, worst late RMSE and peak |u|, and
    claim 2's verdicts; per comparison its :class:`~ftclab.studies.paper.realism.Threshold` along the first
    swept key (as a dict, with its sentence and requirement).

    study: a :class:`ftclab.studies.paper.jobs.Study`; cdir: its campaign directory.
    """
    from dataclasses import asdict

    from ftclab.studies.campaign.layout import read_campaign, read_records
    from ftclab.studies.paper.realism import summary, threshold, verdicts

    manifest = read_campaign(cdir)
    vs = verdicts(cdir)
    by_point = {v.point: v for v in vs}
    points = []
    for rec in sorted((r for r in read_records(cdir).values() if r.get("metrics")), key=lambda r: r["point"]):
        v = by_point.get(rec["point"])
        if v is None:
            continue
        laws = {lab: {"status": m.get("status"), "t_stop": m.get("t_stop"), "tail_max": _tail_max(m),
                      "worst_joint": _worst_joint(m), "joints": len((m.get("per_joint") or {}).get("rmse_late") or []),
                      "peak_u": (m.get("overall") or {}).get("peak_u")}
                for lab, m in rec["metrics"].items()}
        points.append({"point": v.point, "values": dict(v.raw), "x": {k: _x(x) for k, x in v.raw.items()},
                       "shown": dict(v.values), "laws": laws, "holds": dict(v.holds)})
    keys = list(vs[0].values) if vs else []
    comps = list(vs[0].holds) if vs else []
    ths = {}
    for c in comps:
        th = threshold(vs, c, keys[0]) if keys else None
        if th is not None:
            ths[c] = {**asdict(th), "sentence": th.sentence(), "requirement": th.requirement()}
    return {"key": study.key, "arm": study.arm, "effect": study.effect, "campaign": cdir.name, "dir": str(cdir),
            "description": (manifest.get("sweep") or {}).get("description"), "keys": keys, "comparisons": comps,
            "points": points, "thresholds": ths, "summaries": {c: summary(vs, c) for c in comps}}


def _against(comp: str) -> str:
    return "NTSMC and NFTSMC" if comp == PAPER else LAWS.get(comp, comp).split(" ")[0]


def study_lines(r: dict[str, Any]) -> list[str]:
    """One study as markdown: per point each law's worst-joint late RMSE (or how and when it stopped),
    INFTSMC's peak |u| and claim 2's verdicts; then per comparison where it holds and its threshold.
    The one rendering of a study: the report's section and docs/beyond.md (``python -m ftclab.dev.beyond``)."""
    keys, comps = r["keys"], r["comparisons"]
    laws = list(r["points"][0]["laws"]) if r["points"] else []
    if not laws:
        return [f"{r['campaign']}: no finished points"]
    head = [NAMES.get(k, k) + (f" [{UNITS[k]}]" if UNITS.get(k) else "") for k in keys]
    head += [f"{LAWS.get(lab, lab).split(' ')[0]} worst late RMSE [rad]" for lab in laws]
    head += ["INFTSMC peak \\|u\\| [N m]"] + [f"claim 2 vs {_against(c)}" for c in comps]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    mark = {True: "holds", False: "**fails**", None: "—"}
    for p in r["points"]:
        cells = [p["shown"].get(k, "—") for k in keys]
        for lab in laws:
            law = p["laws"][lab]
            if law["tail_max"] is not None:
                cells.append(e_(law["tail_max"]) + (f" (j{law['worst_joint']})" if law["joints"] > 3 else ""))
            else:
                cells.append(f"{law['status']}" + (f" at {law['t_stop']:.2f} s" if law.get("t_stop") is not None
                                                   and law["status"] != "ok" else ""))
        prop = p["laws"].get("inftsmc") or {}
        cells.append(g_(prop.get("peak_u")) if prop.get("status") == "ok" else "—")
        cells += [mark[p["holds"].get(c)] for c in comps]
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |")
    lines.append("")
    for c in comps:
        th = r["thresholds"].get(c)
        lines.append(f"- against {_against(c)}: {r['summaries'][c]}."
                     + (f" In one sentence: claim 2 {th['sentence']}." if th else ""))
    return lines


def _peaks(r: dict[str, Any]) -> tuple[float, float] | None:
    """INFTSMC's peak |u| and the larger of NTSMC's and NFTSMC's at the least limited point of a torque
    study, N m (None for another study, or when one of them did not finish there)."""
    key = r["keys"][0] if r["keys"] else None
    if key != "actuators.torque_limit":
        return None
    top = max(r["points"], key=lambda p: p["x"].get(key) or 0.0)
    if top["holds"].get(PAPER) is not True:
        return None  # no advantage there to buy
    laws = top["laws"]
    peaks = [laws.get(lab, {}).get("peak_u") for lab in ("inftsmc", *PAPER_BASELINES)]
    if any(laws.get(lab, {}).get("status") != "ok" for lab in ("inftsmc", *PAPER_BASELINES)) or None in peaks:
        return None
    return float(peaks[0]), float(max(peaks[1:]))


def _what_it_means(results: list[dict[str, Any]]) -> list[str]:
    """Sentences drawn from the thresholds: what the paper's claim asks of a real robot, and against whom it holds."""
    out = []
    for arm in dict.fromkeys(r["arm"] for r in results):
        rs_ = [r for r in results if r["arm"] == arm and PAPER in r["thresholds"]]
        needs = [(r, q) for r in rs_ if (q := r["thresholds"][PAPER]["requirement"]) is not None]
        robust = [r["effect"] for r in rs_ if r["thresholds"][PAPER]["kind"] == "holds"]
        lost = [r["effect"] for r in rs_ if r["thresholds"][PAPER]["kind"] == "fails"]
        if needs:
            out.append(f"- {arm}: INFTSMC's advantage over NTSMC and NFTSMC needs " + "; ".join(q for _, q in needs) + ".")
        if lost:
            out.append(f"- {arm}: it is lost at every level swept of " + ", ".join(lost) + ".")
        if robust:
            out.append(f"- {arm}: it survives, over the range swept, " + ", ".join(robust) + ".")
        for r in rs_:
            pk = _peaks(r)
            if pk is not None:
                ratio = pk[0] / pk[1]
                why = ("its advantage is bought with torque" if ratio >= 2 else
                       f"its advantage needs only {ratio:.2g}× their torque")
                out.append(f"- {arm}: with the largest limit swept, INFTSMC's peak |u| is {pk[0]:.0f} N m, {ratio:.2g}× "
                           f"the larger of NTSMC's and NFTSMC's peaks ({pk[1]:.0f} N m): {why}.")
    modern = list(dict.fromkeys(c for r in results for c in r["comparisons"] if c != PAPER))
    for c in modern:
        held = sum(1 for r in results for p in r["points"] if p["holds"].get(c) is True)
        total = sum(1 for r in results for p in r["points"] if p["holds"].get(c) is not None)
        below = sum(1 for r in results for p in r["points"]
                    if (a := p["laws"].get("inftsmc", {}).get("tail_max")) is not None
                    and (b := p["laws"].get(c, {}).get("tail_max")) is not None and b < a)
        both = sum(1 for r in results for p in r["points"]
                   if p["laws"].get("inftsmc", {}).get("tail_max") is not None
                   and p["laws"].get(c, {}).get("tail_max") is not None)
        if total:
            out.append(f"- Against {_against(c)} alone, claim 2 holds at {held} of the {total} points judged; "
                       f"{_against(c)}'s worst late RMSE is below INFTSMC's at {below} of the {both} points where "
                       "both finish.")
    return out


def section_lines(results: list[dict[str, Any]], skipped: Sequence[str], figures: Sequence[Path]) -> list[str]:
    """The report's realism studies: the summary table, what it means, each study's points and its figure."""
    lines = ["", "### Claim 2 under realistic conditions", ""]
    lines.append(
        "The paper's simulation knows the plant's model exactly, has unlimited torque, evaluates the controller at "
        "every RK4 stage, and has perfect sensors and instantaneous actuators. Each study below relaxes one of "
        "these on the fault case, as a shipped sweep (`scenarios/sweeps/`, run as a campaign with common random "
        "numbers: every law sees the same noise draw), with the paper's three laws and the modern baselines. At "
        "every point claim 2 is judged by its own criterion: against NTSMC and NFTSMC together, and against each "
        "modern baseline alone. A level of the swept value holds when every point at it holds.")
    if not results:
        lines += ["", "Not evaluated: no realism study was run."]
    else:
        comps = list(dict.fromkeys(c for r in results for c in r["comparisons"]))
        lines += ["", "| arm | effect | swept | " + " | ".join(f"claim 2 vs {_against(c)}" for c in comps) + " | campaign |",
                  "|" + " --- |" * (4 + len(comps))]
        for r in results:
            swept = ", ".join(f"`{k}`" for k in r["keys"])
            cells = [r["thresholds"][c]["sentence"] if c in r["thresholds"] else "—" for c in comps]
            lines.append("| " + " | ".join([r["arm"], r["effect"], swept, *cells, f"`{r['campaign']}`"]) + " |")
        lines += ["", "**What this means for using the controller.** Each study varies one effect with the others "
                  "ideal (a requirement below holds at every level of a study's other swept key); a robot has "
                  "them all at once, and their combinations were not swept: meeting each requirement alone does "
                  "not show that claim 2 holds on the robot.", "", *_what_it_means(results)]
    for s in skipped:
        lines += ["", f"Not run: {s}."]
    for r in results:
        lines += ["", f"#### {r['arm']}: {r['effect']} (`{r['key']}.toml`, campaign `{r['campaign']}`)", ""]
        if r.get("description"):
            lines += [f"{r['description']}.", ""]
        if r.get("shadowed"):
            lines += ["The reproduction's overrides of " + ", ".join(f"`{k}`" for k in r["shadowed"]) + " do not apply "
                      "here: this sweep sets them itself (its `[set]`).", ""]
        if r.get("status", "complete") != "complete":
            lines += [f"**The campaign ended {r['status']}**: " + "; ".join(r.get("errors") or []) + "; the points "
                      "below are those that finished.", ""]
        lines += study_lines(r)
    for f in figures:
        lines += ["", f"![{f.stem}]({f.name})"]
    return lines


#: Panels per row of a realism figure: two keep each panel ~4.8 in wide, readable on a laptop screen and
#: when the figure is scaled to a PDF page's text width (~6.5 in): a row of five was 2310 × 429 px.
FIGURE_COLUMNS = 2


def realism_figures(out: Path, results: list[dict[str, Any]]) -> list[Path]:
    """One figure per arm: per study, each law's worst late RMSE against the swept value (log axes), the
    panels in a grid of :data:`FIGURE_COLUMNS` columns.

    INFTSMC's markers are filled where claim 2 holds against NTSMC and NFTSMC, open where it fails; a law
    that did not finish is drawn as × at the top of the panel. The legend (the laws, the markers) fills
    the grid's spare cell, or sits below the grid when there is none."""
    import math
    import textwrap

    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    from ftclab.studies.paper.figures import COLORS, _plt, _save

    plt = _plt()
    paths = []
    for arm in dict.fromkeys(r["arm"] for r in results):
        rs_ = [r for r in results if r["arm"] == arm and r["points"]]
        if not rs_:
            continue
        cols = min(FIGURE_COLUMNS, len(rs_))
        rows = math.ceil(len(rs_) / cols)
        spare = rows * cols > len(rs_)
        with plt.rc_context({"font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10.5, "legend.fontsize": 9.5,
                             "xtick.labelsize": 9, "ytick.labelsize": 9}):
            fig, axes = plt.subplots(rows, cols, figsize=(4.8 * cols, 3.4 * rows + (1.0 if spare else 1.8)),
                                     squeeze=False)
            handles: dict[str, Any] = {}
            for ax, r in zip(axes.flat, rs_):
                key = r["keys"][0]
                other = r["keys"][1] if len(r["keys"]) > 1 else None
                levels = (sorted({p["x"].get(other) for p in r["points"]}, key=lambda v: (v is None, v))
                          if other else [None])
                styles = ["-", "--", ":", "-."]
                top = max([law["tail_max"] for p in r["points"] for law in p["laws"].values() if law["tail_max"]]
                          or [1.0])
                for li, lev in enumerate(levels):
                    pts = sorted((p for p in r["points"] if other is None or p["x"].get(other) == lev),
                                 key=lambda p: p["x"].get(key) or 0.0)
                    for lab in pts[0]["laws"] if pts else []:
                        xs = [p["x"].get(key) for p in pts]
                        ys = [p["laws"][lab]["tail_max"] for p in pts]
                        color = COLORS.get(lab)
                        ok = [(x, y) for x, y in zip(xs, ys) if x is not None and y is not None]
                        # NFTSMC's error is within 1 % of NTSMC's at most points: drawn wide and pale
                        # beneath, it shows as a band around NTSMC's line instead of vanishing under it
                        wide = dict(lw=3.4, alpha=0.45, zorder=1) if lab == "nftsmc" else dict(lw=1.2, zorder=2)
                        if ok:
                            ax.plot(*zip(*ok), styles[li % 4], color=color, **wide)
                            handles.setdefault(LAWS.get(lab, lab).split(" ")[0], Line2D(
                                [], [], color=color, **{**wide, "lw": wide["lw"] + 0.4}))
                        bad = [x for x, y in zip(xs, ys) if x is not None and y is None]
                        if bad:
                            ax.plot(bad, [top * 30] * len(bad), "x", color=color, ms=7, mew=1.5)
                        if lab == "inftsmc":
                            for p, x, y in zip(pts, xs, ys):
                                if x is None or y is None:
                                    continue
                                held = p["holds"].get(PAPER) is True
                                ax.plot([x], [y], "o", ms=5.5, color=color, mfc=color if held else "white", zorder=5)
                xs_all = [p["x"].get(key) for p in r["points"] if p["x"].get(key)]
                if xs_all and min(xs_all) > 0 and max(xs_all) / min(xs_all) > 20:
                    ax.set_xscale("log")
                ax.set_yscale("log")
                unit = UNITS.get(key, "")
                ax.set_xlabel(NAMES.get(key, key) + (" (largest joint's)" if key == "actuators.torque_limit" else "")
                              + f" [{unit or '-'}]")
                ax.set_ylabel("worst joint's late RMSE [rad]")
                th = (r["thresholds"].get(PAPER) or {}).get("sentence", "not judged")
                ax.set_title(f"{r['effect']}\n" + textwrap.fill(f"claim 2 {th}", 58), fontsize=9.5, loc="left")
                if other:  # the second swept key's levels, by line style
                    unit2 = UNITS.get(other, "")
                    ax.legend([Line2D([], [], ls=styles[i % 4], color="0.25", lw=1.2) for i in range(len(levels))],
                              [g_(lv) for lv in levels], title=NAMES.get(other, other) + f" [{unit2 or '-'}]",
                              loc="best", fontsize=8, title_fontsize=8, framealpha=0.9)
                if ax.get_xscale() == "linear":  # seconds from 0 to 0.02: a few ticks, not eleven run together
                    ax.xaxis.set_major_locator(MaxNLocator(5))
                ax.grid(True, which="both", alpha=0.25)
            marks = {
                "INFTSMC: claim 2 holds (against NTSMC and NFTSMC)": Line2D(
                    [], [], ls="none", marker="o", ms=6, color=COLORS["inftsmc"]),
                "INFTSMC: claim 2 fails": Line2D([], [], ls="none", marker="o", ms=6, color=COLORS["inftsmc"],
                                                mfc="white"),
                "did not finish (drawn at the top, in the law's colour)": Line2D([], [], ls="none", marker="x", ms=7, color="0.3",
                                                            mew=1.5),
            }
            entries = {**handles, **marks}
            if spare:
                for ax in list(axes.flat)[len(rs_):]:
                    ax.axis("off")
                axes.flat[len(rs_)].legend(list(entries.values()), list(entries), loc="center", frameon=False,
                                           title="law (its worst joint's late RMSE)", alignment="left")
            else:
                fig.legend(list(entries.values()), list(entries), loc="lower center", ncol=3, frameon=False)
            fig.suptitle(f"Beyond the paper, {arm}: claim 2 under realistic conditions", fontsize=12)
            fig.tight_layout(rect=(0, 0 if spare else 0.9 / (3.4 * rows + 1.8), 1, 1))
        path = out / f"fig_realism_{'panda' if arm == 'Panda' else 'arm'}.png"
        _save(fig, path)
        paths.append(path)
    return paths
