"""Compare runs: metrics side by side with differences, the scenario keys that differ, a plot.

* One run: its controllers side by side (the first is the reference of the differences).
* Several runs: for each controller, the runs side by side (the first run is the reference),
  then the resolved scenario keys whose values differ between the runs.

Runs are read by :mod:`ftclab.store.reader` (:class:`Run`, :meth:`Run.load`):
signals from each run's ``signals.mcap``, metrics from ``metrics.json`` or recomputed from the log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ftclab.errors import FtclabError, RunError
from ftclab.sim import signals as sg
from ftclab.sim.metrics import METRICS, PER_JOINT
from ftclab.store.output import Output, check_output
from ftclab.store.reader import Run

# The rows of a comparison, from the one metric table: status and simulated time first, the
# overall metrics (key, label, unit, lower-is-better, scientific notation), then the wall time.
TOP: tuple[tuple[str, str, str], ...] = tuple((k, METRICS[k].label, METRICS[k].unit)
                                             for k in ("status", "t_stop", "wall_time"))
ROWS: tuple[tuple[str, str, str, bool, bool], ...] = tuple(
    (k, i.label, i.unit, i.lower_better, i.sci) for k, i in METRICS.items() if i.scope == "overall")


# ----------------------------------------------------------------------------- comparison


def _metric(m: dict[str, Any] | None, key: str, joint: int | None = None) -> Any:
    if not m:
        return None
    if joint is not None:
        v = (m.get("per_joint") or {}).get(key)
        return v[joint] if isinstance(v, list) and joint < len(v) else None
    if key in ("status", "t_stop", "wall_time", "duration"):
        return m.get(key)
    return (m.get("overall") or {}).get(key)


@dataclass
class Column:
    run: int  # index into runs
    label: str  # controller label
    title: str


@dataclass
class Row:
    key: str
    label: str
    unit: str
    values: list[Any]
    lower_better: bool = False
    sci: bool = False

    def numbers(self) -> list[float | None]:
        return [_scalar(v) for v in self.values]


@dataclass
class Group:
    title: str
    columns: list[Column]
    rows: list[Row]


@dataclass
class Comparison:
    runs: list[Run]
    groups: list[Group]
    scenario_diff: list[tuple[str, list[Any]]]
    letters: list[str]
    unpaired: list[tuple[str, list[str]]] = field(default_factory=list)  # controllers in one run only

    @property
    def single(self) -> bool:
        return len(self.runs) == 1


def _scalar(v: Any) -> float | None:
    if isinstance(v, bool):
        return None
    if isinstance(v, (int, float)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, list) and len(v) == 1:
        return _scalar(v[0])
    return None


def _letters(k: int) -> list[str]:
    out = []
    for i in range(k):
        s, j = "", i
        while True:
            s = chr(ord("A") + j % 26) + s
            j = j // 26 - 1
            if j < 0:
                break
        out.append(s)
    return out


def _rows(runs: list[Run], columns: list[Column], joints: bool) -> list[Row]:
    ms = [runs[c.run].metrics.get(c.label) for c in columns]
    rows = [Row(k, lab, unit, [_metric(m, k) for m in ms]) for k, lab, unit in TOP[:2]]
    n = 0
    for key, lab, unit, low, sci in ROWS:
        values = [_metric(m, key) for m in ms]
        if all(v is None for v in values):
            continue
        rows.append(Row(key, lab, unit, values, low, sci))
        if joints and key in PER_JOINT:
            for m in ms:
                pj = (m or {}).get("per_joint") or {}
                n = max(n, len(pj.get(key) or []))
            for j in range(n):
                rows.append(Row(f"{key}[{j + 1}]", f"  joint {j + 1}", unit, [_metric(m, key, j) for m in ms], low, sci))
    k, lab, unit = TOP[2]
    rows.append(Row(k, lab, unit, [_metric(m, k) for m in ms], True, False))
    return rows


def flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted keys of a nested mapping; lists of tables are indexed (``faults.0.start``)."""
    out: dict[str, Any] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(d, list) and d and all(isinstance(x, dict) for x in d):
        for i, v in enumerate(d):
            out.update(flatten(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = d
    return out


_MISSING = object()


class TableSummary(str):
    """A whole table shown as one value in a scenario diff (not a TOML string)."""


def _table_summary(d: Any) -> Any:
    """How a whole table that only some scenarios have is shown: a controller by its type."""
    if isinstance(d, dict):
        if "type" in d:
            return TableSummary(f"{{type = \"{d['type']}\", …}}")
        if "kind" in d:
            return TableSummary(f"{{kind = \"{d['kind']}\", …}}")
        return TableSummary("{…}")
    return d


def _get(d: Any, path: list[str]) -> Any:
    for part in path:
        if isinstance(d, dict) and part in d:
            d = d[part]
        elif isinstance(d, list) and part.isdigit() and int(part) < len(d):
            d = d[int(part)]
        else:
            return _MISSING
    return d


def scenario_diff(resolved: list[dict[str, Any]]) -> list[tuple[str, list[Any]]]:
    """The dotted keys whose resolved values differ between scenarios (absent: None).

    A table that some scenarios lack altogether (a controller run in only some of the runs, an
    extra fault) is one row, ``controllers.ntsmc``, not one row per key inside it.
    """
    flats = [flatten(r) for r in resolved]
    keys: list[str] = []
    seen: set[str] = set()
    for f in flats:
        for k in f:
            if k not in seen:
                seen.add(k)
                keys.append(k)
    out = []
    done: set[str] = set()
    for k in keys:
        vals = [f.get(k, _MISSING) for f in flats]
        if not any(v != vals[0] or type(v) is not type(vals[0]) for v in vals[1:]):
            continue
        if any(v is _MISSING for v in vals):
            parts = k.split(".")
            # the shortest prefix that some scenario lacks entirely
            for i in range(1, len(parts)):
                prefix = parts[:i]
                tables = [_get(r, prefix) for r in resolved]
                if any(t is _MISSING for t in tables):
                    name = ".".join(prefix)
                    if name not in done:
                        done.add(name)
                        out.append((name, [None if t is _MISSING else _table_summary(t) for t in tables]))
                    break
            else:
                out.append((k, [None if v is _MISSING else v for v in vals]))
            continue
        out.append((k, vals))
    return out


def build_comparison(runs: list[Run], *, controllers: list[str] | None = None, joints: bool = False) -> Comparison:
    """Group the metrics of runs for display: see the module docstring."""
    letters = _letters(len(runs))
    all_labels: list[str] = []
    for r in runs:
        for lab in r.labels:
            if lab not in all_labels:
                all_labels.append(lab)
    if controllers:
        for name in controllers:
            if name not in all_labels:
                import difflib

                near = difflib.get_close_matches(name, all_labels, n=3, cutoff=0.5)
                hint = f" (did you mean {', '.join(repr(x) for x in near)}?)" if near else ""
                raise RunError(f"--only {name}: no controller {name!r} in the run(s){hint}; "
                               f"controllers: {', '.join(all_labels)}")
        all_labels = [lab for lab in all_labels if lab in controllers]
    groups: list[Group] = []
    unpaired: list[tuple[str, list[str]]] = []
    if len(runs) == 1:
        cols = [Column(0, lab, lab) for lab in all_labels]
        groups.append(Group(f"run {runs[0].run_id}", cols, _rows(runs, cols, joints)))
        diff: list[tuple[str, list[Any]]] = []
    else:
        for lab in all_labels:
            cols = [Column(i, lab, letters[i]) for i, r in enumerate(runs) if lab in r.labels]
            if len(cols) < 2 and not controllers:
                unpaired.append((lab, [letters[c.run] for c in cols]))
                continue
            groups.append(Group(lab, cols, _rows(runs, cols, joints)))
        diff = scenario_diff([_with_code(r) for r in runs])
    return Comparison(runs, groups, diff, letters, unpaired)


def _with_code(run: Run) -> dict[str, Any]:
    """The resolved scenario plus the code of its plugin laws (``plugins.<type>``: the file's sha256,
    12 digits), so that the same scenario run with different plugin code shows as a difference."""
    code = {c: str(e.get("sha256", ""))[:12] for e in run.info.manifest.get("plugins") or []
            for c in e.get("controllers") or []}
    return {**run.resolved, "plugins": code} if code else run.resolved


def differences(row: Row) -> list[tuple[float | None, float | None]]:
    """(absolute, relative) difference of each value to the first one (None if undefined)."""
    nums = row.numbers()
    ref = nums[0] if nums else None
    out: list[tuple[float | None, float | None]] = []
    for v in nums:
        if v is None or ref is None:
            out.append((None, None))
            continue
        d = v - ref
        out.append((d, d / abs(ref) if ref != 0 else (0.0 if d == 0 else None)))
    return out


def to_json(comp: Comparison) -> dict[str, Any]:
    runs = [
        {
            "id": r.run_id,
            "letter": comp.letters[i],
            "path": str(r.info.path),
            "scenario": r.resolved.get("name"),
            "status": r.info.manifest.get("status"),
            "metrics_recomputed": r.recomputed,
            "log_truncated": bool(r.log is not None and r.log.truncated),
            "plugins": r.info.manifest.get("plugins") or [],
        }
        for i, r in enumerate(comp.runs)
    ]
    groups = []
    for g in comp.groups:
        cols = [{"run": comp.runs[c.run].run_id, "controller": c.label} for c in g.columns]
        metrics = {}
        for row in g.rows:
            diffs = differences(row)
            metrics[row.key] = {
                "unit": row.unit,
                "values": row.values,
                "diff": [d for d, _ in diffs],
                "rel_diff": [r for _, r in diffs],
            }
        groups.append({"title": g.title, "columns": cols, "metrics": metrics})
    return {
        "runs": runs,
        "groups": groups,
        "scenario_diff": {k: v for k, v in comp.scenario_diff},
        "only_in_one_run": {lab: [comp.runs[comp.letters.index(x)].run_id for x in where] for lab, where in comp.unpaired},
        "warnings": [w for r in comp.runs for w in r.warnings],
    }


# ----------------------------------------------------------------------------- plot


def _onsets(sig: dict[str, Any], labels: list[str] | None, starts: list[tuple[str, float]]) -> list[tuple[str, float]]:
    """Fault onsets (label, t) from the log's faults_active (first rising edge), else the scenario."""
    import numpy as np

    fa = sig.get(sg.FAULTS_ACTIVE.name)
    t = sig[sg.T.name]
    if fa is None or not t.size:
        return starts
    out = []
    for j in range(fa.shape[1]):
        col = fa[:, j]
        rise = np.nonzero(col & ~np.concatenate([[False], col[:-1]]))[0]
        name = labels[j] if labels and j < len(labels) else f"fault {j + 1}"
        out.extend((name, float(t[i])) for i in rise)
    return out or starts


def plot(comp: Comparison, path: str | Path | Output, *, log: bool = False) -> Path:
    """Overlay e and ė per joint (rows e, ė; one column per joint) with fault onsets marked and the
    late window that ``rmse_late`` averages over shaded (:func:`ftclab.sim.metrics.late_span`; one band
    per distinct window of the runs shown, named in the legend).

    ``path``: the file, checked by :func:`ftclab.store.output.check_output` (or already checked):
    a FIFO gets the plot as a stream, a run's directory or a device is refused.
    ``log``: plot |e| and |ė| on a logarithmic axis (shows the steady-state error).
    """
    target = path if isinstance(path, Output) else check_output(path, field="--plot")
    try:
        import matplotlib
    except ImportError:
        raise FtclabError("--plot needs matplotlib: pip install matplotlib", file=str(target.path)) from None

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = target.path
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise FtclabError("the plot file must end in .png, .pdf or .svg", file=str(out))
    lines = []  # (legend label, run data, controller label)
    for g in comp.groups:
        for c in g.columns:
            rd = comp.runs[c.run]
            name = c.label if comp.single else f"{comp.letters[c.run]}: {c.label}"
            lines.append((name, rd, c.label))
    n = 0
    for _, rd, lab in lines:
        sig = rd.log.controllers.get(lab) if rd.log else None
        if sig is not None and sg.E.name in sig:
            n = max(n, sig[sg.E.name].shape[1])
    if n == 0:
        raise FtclabError("nothing to plot: no signals were logged for these controllers")
    fig, axes = plt.subplots(2, n, figsize=(5.2 * n + 1.0, 6.4), sharex=True, squeeze=False)
    onsets: dict[tuple[str, float], None] = {}
    windows: dict[tuple[float, float], float] = {}  # (start, end) s -> its length, s
    for name, rd, lab in lines:
        sig = rd.log.controllers.get(lab) if rd.log else None
        if sig is None or sg.E.name not in sig or not sig[sg.T.name].size:
            continue
        t = sig[sg.T.name]
        span, length = _late_window(rd, lab, t)
        if span is not None:
            windows[span] = length
        for j in range(sig[sg.E.name].shape[1]):
            for row, key in enumerate((sg.E.name, sg.E_DOT.name)):
                y = sig[key][:, j]
                if log:
                    axes[row, j].semilogy(t, np.maximum(np.abs(y), 1e-300), lw=1.0, label=name)
                else:
                    axes[row, j].plot(t, y, lw=1.0, label=name)
        starts = [(f.get("label") or f"{f.get('kind')}[joint {f.get('joint')}]", float(f.get("start", 0.0)))
                  for f in rd.resolved.get("faults") or []]
        for onset in _onsets(sig, rd.log.fault_labels, starts):
            onsets[onset] = None
    by_time: dict[float, list[str]] = {}
    for name, t0 in onsets:
        by_time.setdefault(round(t0, 9), []).append(name)
    for j in range(n):
        for row, (sym, unit) in enumerate(((sg.E.label, sg.E.unit), (sg.E_DOT.label, sg.E_DOT.unit))):
            ax = axes[row, j]
            ax.set_ylabel(f"|{sym}{_sub(j + 1)}| [{unit}]" if log else f"{sym}{_sub(j + 1)} [{unit}]")
            ax.grid(True, alpha=0.3, which="both" if log else "major")
            if not log:
                ax.axhline(0.0, color="0.5", lw=0.6)
            for t0, names in by_time.items():
                ax.axvline(t0, color="crimson", ls="--", lw=0.9, alpha=0.8)
                if row == 0 and j == 0:
                    uniq = list(dict.fromkeys(names))
                    text = uniq[0] if len(uniq) == 1 else f"{len(uniq)} faults"
                    ax.annotate(text, xy=(t0, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -3),
                                textcoords="offset points", va="top", fontsize=7, color="crimson")
        axes[0, j].set_title(f"joint {j + 1}")
        axes[1, j].set_xlabel("t [s]")
    for k, ((a, b), length) in enumerate(windows.items()):
        for i, ax in enumerate(axes.flat):
            ax.axvspan(a, b, color="0.5", alpha=0.12, lw=0, zorder=0,
                       label=(f"late window of rmse_late: the last {length:g} s ({a:g}–{b:g} s)"
                              if i == 0 else None))
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fault_note = "; ".join(f"t = {t0:g} s: {', '.join(dict.fromkeys(ns))}" for t0, ns in sorted(by_time.items()))
    names = sorted({str(r.resolved.get("name")) for r in comp.runs})
    ids = ", ".join(f"{comp.letters[i]} = {r.run_id}" if not comp.single else r.run_id for i, r in enumerate(comp.runs))
    fig.suptitle(f"{', '.join(names)} — tracking error ({ids})", fontsize=10)
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=8, frameon=False)
    if fault_note:
        fig.text(0.5, 0.045, "fault onsets (dashed): " + fault_note, ha="center", fontsize=7, color="crimson")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    try:  # through a temp file: a full disk leaves neither a partial plot nor a temp file
        target.write(lambda tmp: fig.savefig(tmp, dpi=120, format=out.suffix[1:].lower()), what=" the plot")
    finally:
        plt.close(fig)
    return out


def _late_window(rd: Run, label: str, t: Any) -> tuple[tuple[float, float] | None, float]:
    """The span (s) of one controller's rows that its rmse_late averages (None when empty), and the
    window's length (s), as :func:`ftclab.sim.metrics.compute_metrics` defines them."""
    from ftclab.sim.metrics import late_span

    sc = rd.resolved
    length = float((sc.get("metrics") or {}).get("late_window", 5.0))
    status = str((rd.metrics.get(label) or {}).get("status") or "ok")
    duration = float((sc.get("sim") or {}).get("duration", t[-1]))
    return late_span(t, status=status, duration=duration, late_window=length), length


def _sub(i: int) -> str:
    return "".join("₀₁₂₃₄₅₆₇₈₉"[int(c)] for c in str(i))


__all__ = ["Comparison", "build_comparison", "to_json", "plot", "scenario_diff"]
