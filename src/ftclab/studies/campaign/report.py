"""A campaign's outputs: the table (parquet or CSV), paired statistics, summary.md, plots (on request); compare.

Light on purpose: the table and summary need numpy (loaded with the kernel) and, for parquet,
pyarrow; the statistics' two null distributions come from :mod:`~ftclab.studies.campaign.distributions`
(not scipy.stats, whose import alone costs 1-2 s); matplotlib is imported only to draw the plots.

Paired statistics. Every point runs all controllers on the same scenario (common random numbers),
so a controller is compared with the reference point by point: for a metric ``m`` and point ``i``,
``d_i = m_c,i - m_ref,i`` and ``r_i = m_c,i / m_ref,i``. Reported: the median of ``d`` with a 95 %
percentile-bootstrap interval (2000 resamples of the points, seeded: the summary is reproducible),
the mean of ``d`` with its 95 % t-interval, the median ratio with a bootstrap interval (ratios read
better than differences when metrics span decades, as tail RMSEs do), the share of points where the
controller is better (lower), and the Wilcoxon signed-rank p-value. A run that diverged has no
comparable metrics (they stop at the divergence): it is counted apart and left out, like any
missing value, of its controller's distribution and of the pairs.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any, Sequence

from ftclab.errors import RunError
from ftclab.sim.metrics import METRICS
from ftclab.store import runstore as rs
from ftclab.studies.campaign.distributions import t_quantile, wilcoxon_p
from ftclab.studies.campaign.layout import (CAMPAIGN_FILE, PLOTS_DIR, SUMMARY_FILE, TABLE_CSV, TABLE_PARQUET,
                                            is_campaign, read_campaign)
from ftclab.views.table import TEXT_COLUMNS, parquet_available, scenario_keys, table_row, write_rows

BOOTSTRAP = 2000
BOOT_SEED = 20240


def metric_label(key: str) -> tuple[str, str]:
    """(label, unit) of a metric in the reports: ``rmse_late`` -> ("tail RMSE", "rad"), ``.jN``: joint N."""
    if key in METRICS:
        return METRICS[key].campaign_label, METRICS[key].unit
    base, _, j = key.rpartition(".j")
    if base in METRICS:
        return f"{METRICS[base].campaign_label} joint {j}", METRICS[base].unit
    return key, ""


# ----------------------------------------------------------------------------- rows


def build_rows(campaign_id: str, points: Sequence[Any], records: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per point × controller (the schema of :mod:`ftclab.views.table`, shared with ``ftclab export``):
    ids, the values of the point's overrides (--set, [set], axes), status, metrics (a point not complete
    has none)."""
    rows = []
    for p in points:
        rec = records.get(p.hash)
        st = (rec or {}).get("status") or "not run"
        for c in p.controllers:
            m = ((rec or {}).get("metrics") or {}).get(c.label) if st == "complete" else None
            rows.append(table_row(
                campaign=campaign_id, point=p.index, point_id=p.point_id, sample=p.sample, scenario=p.scenario.name,
                controller=c.label, type=c.type, keys=scenario_keys(p.overrides, p.values),
                status=(m or {}).get("status", "?") if st == "complete" else st, run_id=(rec or {}).get("run_id"),
                metrics=m, n_joints=len(p.scenario.plant.q0), error=(rec or {}).get("error"), hash=p.hash,
                overrides=p.overrides, name=(rec or {}).get("name"), tags=(rec or {}).get("tags") or ()))
    return rows


def write_table(rows: list[dict[str, Any]], cdir: Path, *, parquet: bool | None = None) -> Path:
    """campaign.parquet (pyarrow), else campaign.csv; the other one is removed. Returns the path."""
    if parquet is None:
        parquet = parquet_available()
    path = write_rows(rows, cdir / (TABLE_PARQUET if parquet else TABLE_CSV), "parquet" if parquet else "csv")
    # the table written, then the other one removed: a full disk leaves the old table
    (cdir / (TABLE_CSV if parquet else TABLE_PARQUET)).unlink(missing_ok=True)
    return path


def prefetch_table_writer() -> None:
    """Import the parquet writer (pyarrow: ~0.2 s) on a background thread, while the points run.

    The campaign's process mostly waits for results then (for the workers' preload first of
    all), so the import is off the path from the last result to the report; the report's own
    import then finds the module loaded (or waits for the thread; Python's import lock). A
    missing pyarrow only means the table is CSV, as without the prefetch.
    """
    import threading

    threading.Thread(target=parquet_available, name="ftclab-prefetch-pyarrow", daemon=True).start()


def load_table(cdir: Path) -> list[dict[str, Any]]:
    """The rows of a campaign's table (parquet or CSV; CSV numbers come back as numbers)."""
    pq_path, csv_path = cdir / TABLE_PARQUET, cdir / TABLE_CSV
    if pq_path.exists():
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise RunError("reading campaign.parquet needs pyarrow (pip install pyarrow)", file=str(pq_path)) from None
        return pq.read_table(pq_path).to_pylist()
    if not csv_path.exists():
        raise RunError(f"has no {TABLE_PARQUET} or {TABLE_CSV} (run or resume the campaign)", file=str(cdir))
    with open(csv_path, newline="", encoding="utf-8") as f:
        raw = list(csv.DictReader(f))
    if not raw:
        return []
    out: list[dict[str, Any]] = [dict() for _ in raw]
    for c in raw[0]:
        vals = [r[c] for r in raw]
        conv: Any = None
        for fn in (int, float):
            try:
                conv = [None if v == "" else fn(v) for v in vals]
                break
            except ValueError:
                continue
        if conv is None or c in TEXT_COLUMNS:
            conv = [None if v == "" else v for v in vals]
        for i, v in enumerate(conv):
            out[i][c] = v
    return out


# ----------------------------------------------------------------------------- statistics


def _values_by_point(rows: list[dict[str, Any]], metric: str) -> dict[str, dict[Any, float | None]]:
    """controller -> point -> value; None when missing or the run diverged (its metrics stop there)."""
    out: dict[str, dict[Any, float | None]] = {}
    for r in rows:
        if r.get("status") in ("failed", "not run", "interrupted"):
            continue
        v = r.get(metric)
        ok = v is not None and r.get("status") != "diverged"
        out.setdefault(r["controller"], {})[r["point"]] = float(v) if ok else None
    return out


def _describe(x: Any) -> dict[str, Any]:
    import numpy as np

    if x.size == 0:
        return {"n": 0, "median": None, "q25": None, "q75": None, "min": None, "max": None, "mean": None}
    q25, med, q75 = np.percentile(x, [25, 50, 75])
    return {"n": int(x.size), "median": float(med), "q25": float(q25), "q75": float(q75),
            "min": float(x.min()), "max": float(x.max()), "mean": float(x.mean())}


def _boot_ci(x: Any, stat: Any, rng: Any) -> list[float]:
    import numpy as np

    if x.size == 1:
        v = float(stat(x))
        return [v, v]
    idx = rng.integers(0, x.size, size=(BOOTSTRAP, x.size))
    s = stat(x[idx], axis=1)
    lo, hi = np.percentile(s, [2.5, 97.5])
    return [float(lo), float(hi)]


def paired(c: Any, r: Any, rng: Any) -> dict[str, Any]:
    """Paired comparison of a controller's values ``c`` with the reference's ``r`` (same points)."""
    import numpy as np

    d = c - r
    n = int(d.size)
    out: dict[str, Any] = {"n": n}
    if n == 0:
        return out
    out["median_diff"] = float(np.median(d))
    out["median_diff_ci"] = _boot_ci(d, np.median, rng)
    mean = float(d.mean())
    out["mean_diff"] = mean
    if n >= 2:
        half = float(t_quantile(0.975, n - 1) * d.std(ddof=1) / math.sqrt(n))
        out["mean_diff_ci"] = [mean - half, mean + half]
    else:
        out["mean_diff_ci"] = [mean, mean]
    pos = (c > 0) & (r > 0)
    if pos.all():
        lr = np.log10(c / r)
        out["ratio_median"] = float(10 ** np.median(lr))
        out["ratio_ci"] = [float(10 ** v) for v in _boot_ci(lr, np.median, rng)]
    out["better"] = float(np.mean(c < r))
    out["worse"] = float(np.mean(c > r))
    out["ties"] = float(np.mean(c == r))
    if np.any(d != 0) and n >= 2:
        out["p_wilcoxon"] = wilcoxon_p(d.tolist())
    return out


def paired_statistics(rows: list[dict[str, Any]], labels: Sequence[str], reference: str | None,
                      metrics: Sequence[str]) -> dict[str, Any]:
    """Per metric: each controller's distribution and its paired comparison with the reference."""
    import numpy as np

    rng = np.random.default_rng(BOOT_SEED)
    points = sorted({r["point"] for r in rows if r.get("status") not in ("failed", "not run", "interrupted")})
    diverged = {lab: sum(1 for r in rows if r["controller"] == lab and r.get("status") == "diverged")
                for lab in labels}
    out: dict[str, Any] = {"reference": reference, "controllers": list(labels), "points": len(points),
                           "diverged": diverged, "metrics": {}}
    for m in metrics:
        label, unit = metric_label(m)
        by = _values_by_point(rows, m)
        entry: dict[str, Any] = {"label": label, "unit": unit, "per_controller": {}, "paired": {}}
        for lab in labels:
            vals = np.array([v for v in by.get(lab, {}).values() if v is not None], dtype=float)
            desc = _describe(vals)
            desc["missing"] = sum(1 for v in by.get(lab, {}).values() if v is None)
            entry["per_controller"][lab] = desc
        ref = by.get(reference or "", {})
        for lab in labels:
            if lab == reference:
                continue
            mine = by.get(lab, {})
            common = [p for p in points if mine.get(p) is not None and ref.get(p) is not None]
            c = np.array([mine[p] for p in common], dtype=float)
            r = np.array([ref[p] for p in common], dtype=float)
            pr = paired(c, r, rng)
            pr["excluded"] = sum(1 for p in points if p in mine or p in ref) - len(common)
            entry["paired"][lab] = pr
        out["metrics"][m] = entry
    return out


def _f(x: Any, digits: int = 3) -> str:
    if x is None:
        return "—"
    if isinstance(x, float) and not math.isfinite(x):
        return "nan"
    a = abs(x)
    if a == 0:
        return "0"
    if a < 1e-2 or a >= 1e4:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}"


def _ci(v: Any) -> str:
    return f"[{_f(v[0])}, {_f(v[1])}]" if v else "—"


def _pct(x: Any) -> str:
    return "—" if x is None else f"{100 * x:.0f}%"


def print_statistics(stats: dict[str, Any], con: Any, title: str | None = None,
                     metrics: Sequence[str] | None = None) -> None:
    """The paired statistics as rich tables (one per metric)."""
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    ref = stats.get("reference")
    if title:
        con.print(f"{title}: {stats.get('points', 0)} points, paired against [bold]{ref}[/] (n: values, "
                  "without diverged runs; ÷: median ratio controller/reference over the pairs; better: "
                  "share of pairs lower)")
    for m, e in stats.get("metrics", {}).items():
        if metrics and m not in metrics:
            continue
        unit = escape(f" [{e['unit']}]") if e.get("unit") else ""
        t = Table(title=f"[bold]{e['label']}[/]{unit}", title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
        t.add_column("controller", style="bold", no_wrap=True)
        for col in ("n", "median", "IQR", "pairs", f"÷ {ref} [95% CI]", "better", "p"):
            t.add_column(col, justify="right", no_wrap=True)
        for lab, d in e["per_controller"].items():
            pr = e["paired"].get(lab)
            iqr = f"{_f(d['q25'], 2)}–{_f(d['q75'], 2)}" if d["n"] else "—"
            n = f"{d['n']}" + (f"/{d['n'] + d['missing']}" if d.get("missing") else "")
            if pr is None:
                t.add_row(lab, n, _f(d["median"]), iqr, "", "[dim]reference[/]", "", "")
                continue
            ratio = (f"{_f(pr['ratio_median'])} {_ci(pr['ratio_ci'])}"
                     if "ratio_median" in pr else f"Δ {_f(pr.get('median_diff'))}")
            t.add_row(lab, n, _f(d["median"]), iqr, str(pr.get("n", 0)), ratio, _pct(pr.get("better")),
                      _f(pr.get("p_wilcoxon"), 2))
        con.print(t)
    div = {k: v for k, v in (stats.get("diverged") or {}).items() if v}
    if div:
        con.print("[red]diverged:[/] " + ", ".join(f"{k} in {v} point(s)" for k, v in div.items())
                  + " (left out of the statistics)")


# ----------------------------------------------------------------------------- axes and plots


def plot_columns(sw: Any, rows: list[dict[str, Any]]) -> list[tuple[str, str, str, str]]:
    """(title, column, kind, file name) of every numeric axis column: one per grid/zip/seeds axis, one per random
    scalar (each element of a vector draw)."""
    cols = set(rows[0]) if rows else set()
    out: list[tuple[str, str, str, str]] = []

    def numeric(c: str) -> bool:
        return c in cols and all(isinstance(r.get(c), (int, float)) and not isinstance(r.get(c), bool)
                                 for r in rows if r.get(c) is not None)

    for a in sw.axes:
        k = a.keys[0]
        cand = k if k in cols else f"{k}.0"
        if numeric(cand):
            title = a.name if a.kind != "zip" else f"{a.name} ({', '.join(a.keys)})"
            out.append((title, cand, "level", a.name))
    if sw.random is not None:
        for k in sw.random.keys:
            if k in cols and numeric(k):
                out.append((k, k, "scatter", k))
            else:
                i = 0
                while f"{k}.{i}" in cols:
                    out.append((f"{k}.{i}", f"{k}.{i}", "scatter", f"{k}.{i}"))
                    i += 1
    return out


def has_plots(rows: list[dict[str, Any]], sw: Any) -> bool:
    """Whether :func:`plot_axes` would draw anything: a numeric axis and a point with metrics."""
    return bool(plot_columns(sw, rows)) and any(r.get("status") not in ("failed", "not run", "interrupted")
                                                for r in rows)


def _slug(s: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).strip("_")[:60] or "axis"


def plot_axes(rows: list[dict[str, Any]], sw: Any, labels: Sequence[str], outdir: Path) -> list[Path]:
    """plots/<axis>.png: each summary metric against the axis, one colour per controller (levels:
    median line and interquartile band over the other axes; random draws: one dot per point)."""
    if not has_plots(rows, sw):
        return []
    targets = plot_columns(sw, rows)
    ok_rows = [r for r in rows if r.get("status") not in ("failed", "not run", "interrupted")]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    try:
        outdir.mkdir(exist_ok=True)
    except OSError as err:
        raise RunError(f"cannot create the plots directory: {rs.os_cause(err)}", file=str(outdir)) from None
    metrics = list(sw.metrics)
    paths = []
    colours = {lab: f"C{i % 10}" for i, lab in enumerate(labels)}
    ncols = 2 if len(metrics) > 2 else len(metrics)
    nrows = math.ceil(len(metrics) / ncols)
    for title, col, kind, name in targets:
        fig, axes = plt.subplots(nrows, ncols, figsize=(5.4 * ncols, 3.3 * nrows + 0.6), squeeze=False)
        for mi, m in enumerate(metrics):
            ax = axes[mi // ncols, mi % ncols]
            allv = []
            for lab in labels:
                pts = [(r[col], r[m], r.get("status") == "diverged") for r in ok_rows
                       if r["controller"] == lab and r.get(col) is not None and r.get(m) is not None]
                bad = [(x, y) for x, y, d in pts if d]
                pts = [(x, y) for x, y, d in pts if not d]
                if bad:
                    yb = np.array([b[1] for b in bad], dtype=float)
                    ax.scatter([b[0] for b in bad], yb, s=14, marker="x", alpha=0.6, color=colours[lab], lw=0.8)
                    allv.append(yb)
                if not pts:
                    continue
                x = np.array([p[0] for p in pts], dtype=float)
                y = np.array([p[1] for p in pts], dtype=float)
                allv.append(y)
                if kind == "level":
                    xs = np.unique(x)
                    q = np.array([np.percentile(y[x == v], [25, 50, 75]) for v in xs])
                    ax.plot(xs, q[:, 1], "o-", ms=3, lw=1.3, color=colours[lab], label=lab)
                    if len(x) > len(xs):
                        ax.fill_between(xs, q[:, 0], q[:, 2], color=colours[lab], alpha=0.18, lw=0)
                else:
                    ax.scatter(x, y, s=9, alpha=0.6, color=colours[lab], label=lab, lw=0)
            if allv:
                v = np.concatenate(allv)
                if np.all(v > 0) and v.max() / v.min() > 50:
                    ax.set_yscale("log")
            lab_m, unit = metric_label(m)
            ax.set_ylabel(f"{lab_m} [{unit}]" if unit else lab_m)
            ax.set_xlabel(title if len(title) < 50 else col)
            ax.grid(True, alpha=0.3, which="both")
        for k in range(len(metrics), nrows * ncols):
            axes[k // ncols, k % ncols].set_visible(False)
        handles, leg = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, leg, loc="lower center", ncol=min(len(leg), 6), fontsize=9, frameon=False,
                   markerscale=2.5 if kind != "level" else 1.0)
        what = "median and interquartile range over the other axes" if kind == "level" else "one dot per point"
        if any(r.get("status") == "diverged" for r in ok_rows):
            what += "; ×: diverged, metrics up to the divergence"
        fig.suptitle(f"{sw.name}: metrics against {title} ({what})", fontsize=10)
        fig.tight_layout(rect=(0, 0.05, 1, 1))
        path = outdir / f"{_slug(name)}.png"
        try:  # the PNG writer's OSError (a full disk) becomes a RunError naming the plot
            rs.write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=100, format="png"), fsync=False)
        finally:
            plt.close(fig)
        paths.append(path)
    return paths


# ----------------------------------------------------------------------------- summary.md


def _md_table(header: list[str], rows: list[list[str]], align: str | None = None) -> str:
    align = align or "l" + "r" * (len(header) - 1)
    sep = ["---:" if a == "r" else "---" for a in align]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _level_tables(rows: list[dict[str, Any]], sw: Any, labels: Sequence[str], reference: str | None) -> list[str]:
    """For each grid/zip/seeds axis (≤ 30 levels): the median of each metric per level and controller."""
    import numpy as np

    out = []
    ok = [r for r in rows if r.get("status") not in ("failed", "not run", "interrupted")]
    for title, col, kind, _ in plot_columns(sw, rows):
        if kind != "level":
            continue
        levels = sorted({r[col] for r in ok if r.get(col) is not None})
        if not levels or len(levels) > 30:
            continue
        out.append(f"### Against {title}\n")
        multi = any(sum(1 for r in ok if r[col] == lv and r["controller"] == labels[0]) > 1 for lv in levels)
        note = " (median over the other axes)" if multi else ""
        for m in sw.metrics:
            lab_m, unit = metric_label(m)
            header = [col] + [f"{lab}" for lab in labels]
            others = [lab for lab in labels if lab != reference]
            header += [f"{lab}/{reference}" for lab in others]
            body = []
            for lv in levels:
                cells = [_f(lv) if isinstance(lv, float) else str(lv)]
                meds = {}
                for lab in labels:
                    ys = [r[m] for r in ok if r[col] == lv and r["controller"] == lab and r.get(m) is not None]
                    meds[lab] = float(np.median(ys)) if ys else None
                    cells.append(_f(meds[lab]))
                for lab in others:
                    a, b = meds.get(lab), meds.get(reference or "")
                    cells.append(_f(a / b) if a is not None and b not in (None, 0) else "—")
                body.append(cells)
            out.append(f"{lab_m} [{unit}]{note}:\n\n" + _md_table(header, body) + "\n")
    return out


def write_summary(cdir: Path, manifest: dict[str, Any], rows: list[dict[str, Any]], sw: Any,
                  labels: Sequence[str], reference: str | None, stats: dict[str, Any],
                  plots: Sequence[Path], plots_command: str | None = None) -> Path:
    """summary.md: the campaign, its axes, the paired statistics, the medians by axis level, the plots
    (or, when ``plots_command`` is given, the command that draws them), its files."""
    counts = manifest.get("counts") or {}
    lines = [f"# Campaign {manifest.get('campaign_id')}: {sw.name}", ""]
    if sw.description:
        lines += [sw.description, ""]
    lines += [
        f"- sweep: `{sw.file}` ({str(sw.text_hash)[:19]}…), base scenario `{sw.base}`"
        + (f", --set {' '.join(manifest.get('overrides') or [])}" if manifest.get("overrides") else ""),
        f"- points: {manifest.get('points')} ({counts.get('done', 0)} done, {counts.get('failed', 0)} failed, "
        f"{counts.get('not_run', 0)} not run); status: **{manifest.get('status')}**; log = \"{sw.log}\"",
        f"- controllers: {', '.join(labels)}; reference of the paired differences: **{reference}**",
        "- every controller of a point runs on the same scenario and draws (common random numbers)",
        "",
        "## Axes",
        "",
    ]
    ax_rows = []
    for a in sw.axes:
        vals = [v[0] for v in a.levels or []]
        shown = ", ".join(_f(v) if isinstance(v, float) else str(v) for v in vals[:8]) + (" …" if len(vals) > 8 else "")
        ax_rows.append([a.name, a.kind, ", ".join(f"`{k}`" for k in a.keys), f"{a.size} levels: {shown}"])
    if sw.random is not None:
        for k, d in zip(sw.random.keys, sw.random.dists):
            spec = json.dumps(d.model_dump(exclude_none=True))
            ax_rows.append([k, "random", f"`{k}`", f"{sw.samples} draws of {spec} (seed {sw.random_seed})"])
    for k, tpl in sw.templates.items():
        ax_rows.append([k, "template", f"`{k}`", f"`{tpl}`"])
    lines += [_md_table(["axis", "kind", "keys", "values"], ax_rows, "llll") if ax_rows else "(none)", ""]

    lines += [f"## Paired statistics against {reference}", "",
              "Per controller: median and interquartile range over the points. Against the reference, point "
              "by point (pairs): Δ = controller − reference (median with a 95 % bootstrap interval; mean with a 95 % "
              "t-interval), the median ratio controller / reference (95 % bootstrap interval), the share of "
              "points where the controller is lower (better), and the Wilcoxon signed-rank p-value.", ""]
    div = {k: v for k, v in (stats.get("diverged") or {}).items() if v}
    if div:
        lines += ["**Diverged**: " + ", ".join(f"{k} in {v} point(s)" for k, v in div.items())
                  + " (their metrics stop at the divergence: left out of the statistics; n counts the "
                  "runs kept, pairs the points where both controllers have a value).", ""]
    for m, e in (stats.get("metrics") or {}).items():
        unit = f" [{e['unit']}]" if e.get("unit") else ""
        lines += [f"### {e['label']}{unit} (`{m}`)", ""]
        body = []
        for lab, d in e["per_controller"].items():
            pr = e["paired"].get(lab)
            row = [f"{lab}" + (" (reference)" if pr is None else ""),
                   f"{d['n']}" + (f" of {d['n'] + d['missing']}" if d.get("missing") else ""), _f(d["median"]),
                   f"{_f(d['q25'])} – {_f(d['q75'])}" if d["n"] else "—"]
            if pr is None or not pr.get("n"):
                row += ["", "", "", "", "", ""]
            else:
                row += [str(pr["n"]), f"{_f(pr['median_diff'])} {_ci(pr['median_diff_ci'])}",
                        f"{_f(pr['mean_diff'])} {_ci(pr['mean_diff_ci'])}",
                        f"{_f(pr['ratio_median'])} {_ci(pr['ratio_ci'])}" if "ratio_median" in pr else "—",
                        _pct(pr.get("better")), _f(pr.get("p_wilcoxon"), 2)]
            body.append(row)
        lines += [_md_table(["controller", "n", "median", "IQR", "pairs", "Δ median [95% CI]", "Δ mean [95% t-CI]",
                             "ratio [95% CI]", "better", "p (Wilcoxon)"], body), ""]
    level = _level_tables(rows, sw, labels, reference)
    if level:
        lines += ["## By axis", ""] + level
    if plots:
        lines += ["## Plots", ""]
        for p in plots:
            lines += [f"![{p.stem}]({p.parent.name}/{p.name})", ""]
    elif plots_command:
        lines += ["## Plots", "",
                  "Each metric against each axis, one colour per controller: not drawn by this session "
                  f"(on request: `--plots`). `{plots_command}` draws them into `{PLOTS_DIR}/` and links them here "
                  "(nothing is run again).", ""]
    lines += ["## Files", "",
              "- `campaign.parquet` (or `campaign.csv`): one row per point × controller — the axes' values, "
              "status, run id, metrics (`.jN`: joint N), the point's `--set` overrides of the base scenario",
              "- `points.jsonl`: the record of every finished point (what `--resume` reads)",
              "- `campaign.json`: the campaign's manifest", ""]
    path = cdir / SUMMARY_FILE
    rs.write_text_atomic(path, "\n".join(lines), fsync=False)
    return path


# ----------------------------------------------------------------------------- compare


def compare_campaign(path: str | Path, *, metrics: Sequence[str] | None = None, reference: str | None = None,
                     controllers: Sequence[str] | None = None, json_out: bool = False, console: Any = None,
                     show: bool = True) -> dict[str, Any]:
    """The paired comparison of a campaign's controllers (from its table), printed and returned.

    ``path``: a campaign directory. ``metrics`` default to the campaign's; ``reference`` to its
    reference controller; ``controllers`` restrict the comparison. With ``json_out`` the result is
    printed as JSON on stdout instead of tables; ``show=False`` prints nothing.
    """
    import sys

    cdir = Path(path)
    if not is_campaign(cdir):
        raise RunError(f"is not a campaign directory (no {CAMPAIGN_FILE})", file=str(cdir))
    man = read_campaign(cdir)
    rows = load_table(cdir)
    labels = list(man.get("controllers") or dict.fromkeys(r["controller"] for r in rows))
    if controllers:
        for c in controllers:
            if c not in labels:
                raise RunError(f"--only {c}: no controller {c!r} in the campaign; its controllers: "
                               f"{', '.join(labels)}", file=str(cdir))
        labels = [lab for lab in labels if lab in controllers]
    ref = reference or man.get("reference")
    if ref not in labels:
        ref = labels[0] if labels else None
    mets = list(metrics or man.get("metrics") or ["rmse_late", "rmse"])
    stats = paired_statistics([r for r in rows if r["controller"] in labels], labels, ref, mets)
    result = {"campaign_id": man.get("campaign_id"), "dir": str(cdir), "name": man.get("name"),
              "status": man.get("status"), "points": man.get("points"), "statistics": stats}
    if show:
        if json_out:
            sys.stdout.write(json.dumps(result, indent=2, ensure_ascii=False) + "\n")
        else:
            from rich.console import Console

            con = console or Console(highlight=False)
            print_statistics(stats, con, title=f"campaign [bold cyan]{man.get('campaign_id')}[/] "
                                               f"({man.get('name')}, {man.get('status')})")
    return result
