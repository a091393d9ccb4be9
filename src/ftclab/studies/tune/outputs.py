"""What a tune leaves in its directory: trials.csv, best.toml or pareto/<number>.toml, report.md and figures.

The best points are chosen here, among the feasible COMPLETE trials only: for one objective the
best value (the lowest trial number among equals); for several, every trial no other feasible
trial dominates (computed here rather than taken from the study's best_trials, which ignores
feasibility in places), one per distinct vector of values (the lowest number).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any, Sequence

from ftclab.studies.tune.objective import case_scenario
from ftclab.studies.tune.spec import TuneSpec

TRIALS_CSV = "trials.csv"
BEST_TOML = "best.toml"
PARETO_DIR = "pareto"
REPORT = "report.md"
FIG_HISTORY = "history.png"
FIG_PARETO = "pareto.png"


def feasible(trial: Any) -> bool:
    from optuna.trial import TrialState

    return trial.state == TrialState.COMPLETE and all(c <= 0 for c in trial.constraints.values())


def _losses(spec: TuneSpec, t: Any) -> list[float]:
    return [o.loss(v) for o, v in zip(spec.objectives, t.values)]


def dominates(a: Sequence[float], b: Sequence[float]) -> bool:
    """Whether loss vector ``a`` dominates ``b``: no worse in every objective, better in one."""
    return all(x <= y for x, y in zip(a, b)) and any(x < y for x, y in zip(a, b))


def best_points(spec: TuneSpec, trials: Sequence[Any]) -> list[Any]:
    """The best feasible trials (see the module docstring), in trial-number order."""
    cands = [t for t in sorted(trials, key=lambda t: t.number) if feasible(t)
             and all(math.isfinite(x) for x in _losses(spec, t))]
    if not cands:
        return []
    if len(spec.objectives) == 1:
        return [min(cands, key=lambda t: (_losses(spec, t)[0], t.number))]
    losses = {t.number: _losses(spec, t) for t in cands}
    front = [t for t in cands if not any(dominates(losses[u.number], losses[t.number]) for u in cands)]
    out, seen = [], set()
    for t in front:
        key = tuple(losses[t.number])
        if key not in seen:
            seen.add(key)
            out.append(t)
    return out


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    return str(v)


def trials_csv(spec: TuneSpec, trials: Sequence[Any]) -> str:
    """number, state, params.<key>, values.<metric>, constraints.<i>, feasible, wall_time, error; with
    several cases then cases.<i>.status and cases.<i>.<metric> (each case's own values)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(dict.fromkeys([o.metric for o in spec.objectives] + [c.metric for c in spec.constraints]))
    per_case = len(spec.cases) > 1
    case_cols = [f"cases.{c}.{k}" for c in range(len(spec.cases)) for k in ["status", *names]] if per_case else []
    w.writerow(["number", "state", *[f"params.{d.key}" for d in spec.dims],
                *[f"values.{o.metric}" for o in spec.objectives],
                *[f"constraints.{i}" for i in range(len(spec.constraints))], "feasible", "wall_time", "error",
                *case_cols])
    for t in sorted(trials, key=lambda t: t.number):
        if t.state.name == "WAITING":  # values enqueued to be tried again: not a trial yet
            continue
        cons = [t.constraints.get(str(i)) for i in range(len(spec.constraints))]
        vals = list(t.values) if t.values is not None else [None] * len(spec.objectives)
        err = t.user_attrs.get("error") or ("interrupted" if t.user_attrs.get("interrupted") else "")
        w.writerow([t.number, t.state.name, *[_cell(t.params.get(d.key)) for d in spec.dims],
                    *[_cell(v) for v in vals],
                    *[_cell(c) for c in cons],
                    _cell(feasible(t)), _cell(t.user_attrs.get("wall_time")), err, *_case_cells(t, names, per_case,
                                                                                             len(spec.cases))])
    return buf.getvalue()


def _case_cells(t: Any, names: list[str], per_case: bool, k: int) -> list[str]:
    if not per_case:
        return []
    metrics = t.user_attrs.get("cases") or [{}] * k
    status = t.user_attrs.get("status") or [None] * k
    return [_cell(v) for c in range(k) for v in [status[c], *[metrics[c].get(n) for n in names]]]


def best_scenario_text(spec: TuneSpec, trial: Any, tune_id: str) -> str:
    """A runnable scenario: the base (case 0) with the trial's values, only the tuned controller, resolved."""
    from ftclab.sim.scenario import toml_value

    desc = f"tuned by ftclab tune {tune_id}, trial {trial.number}"
    return case_scenario(spec, trial.params, 0, extra=[f"description={toml_value(desc)}"]).resolved_toml


def write_scenarios(spec: TuneSpec, tdir: Path, points: Sequence[Any]) -> list[Path]:
    from ftclab.store import runstore as rs

    out = []
    if len(spec.objectives) == 1:
        if points:
            p = tdir / BEST_TOML
            rs.write_text_atomic(p, best_scenario_text(spec, points[0], tdir.name))
            out.append(p)
        return out
    pdir = tdir / PARETO_DIR
    pdir.mkdir(exist_ok=True)
    keep = {f"{t.number}.toml" for t in points}
    for old in pdir.glob("*.toml"):  # a resumed tune's front moved on
        if old.name not in keep:
            old.unlink()
    for t in points:
        p = pdir / f"{t.number}.toml"
        rs.write_text_atomic(p, best_scenario_text(spec, t, tdir.name))
        out.append(p)
    return out


def _figure(w: float, h: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def history_figure(spec: TuneSpec, trials: Sequence[Any], path: Path) -> None:
    """Each objective against the trial number: feasible and infeasible trials, the best so far."""
    done = [t for t in sorted(trials, key=lambda t: t.number) if t.values is not None]
    k = len(spec.objectives)
    fig = _figure(7.0, 2.6 * k)
    for i, o in enumerate(spec.objectives):
        ax = fig.add_subplot(k, 1, i + 1)
        fin = [t for t in done if math.isfinite(t.values[i])]
        ok = [t for t in fin if feasible(t)]
        bad = [t for t in fin if not feasible(t)]
        ax.scatter([t.number for t in ok], [t.values[i] for t in ok], s=12, label="feasible")
        if bad:
            ax.scatter([t.number for t in bad], [t.values[i] for t in bad], s=12, marker="x", color="0.6",
                       label="infeasible")
        if k == 1 and ok:
            xs, ys, best = [], [], math.inf
            for t in done:
                if feasible(t) and math.isfinite(t.values[0]):
                    best = min(best, o.loss(t.values[0]))
                if math.isfinite(best):
                    xs.append(t.number)
                    ys.append(o.loss(best))
            ax.step(xs, ys, where="post", color="C3", label="best so far")
        ax.set_ylabel(_axis_label(o), fontsize=8)
        if any(t.values[i] > 0 for t in fin) and all(t.values[i] > 0 for t in fin):
            ax.set_yscale("log")
        ax.legend(fontsize=7)
    ax.set_xlabel("trial")
    fig.tight_layout()
    fig.savefig(path)


def _axis_label(o: Any) -> str:
    """An objective as an axis says it: the metric's name and unit, and which way is better."""
    from ftclab.sim.metrics import METRICS

    info = METRICS.get(o.metric)
    name = info.label if info else o.metric
    unit = f", {info.unit}" if info and info.unit else ""
    return f"{name}{unit} ({'lower' if o.direction == 'minimize' else 'higher'} is better)"


def pareto_figure(spec: TuneSpec, trials: Sequence[Any], points: Sequence[Any], path: Path) -> None:
    fig = _figure(5.5, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    fin = [t for t in trials if t.values is not None and all(math.isfinite(v) for v in t.values)]
    ok = [t for t in fin if feasible(t)]
    bad = [t for t in fin if not feasible(t)]
    ax.scatter([t.values[0] for t in ok], [t.values[1] for t in ok], s=10, color="0.5", label="feasible")
    if bad:
        ax.scatter([t.values[0] for t in bad], [t.values[1] for t in bad], s=10, marker="x", color="0.8",
                   label="infeasible")
    front = sorted(points, key=lambda t: t.values[0])
    ax.plot([t.values[0] for t in front], [t.values[1] for t in front], "o-", color="C3", label="Pareto front")
    for i, setter in enumerate((ax.set_xscale, ax.set_yscale)):  # errors span decades: log when it can be
        vals = [t.values[i] for t in fin]
        if vals and min(vals) > 0 and max(vals) > 100 * min(vals):
            setter("log")
    ax.set_xlabel(_axis_label(spec.objectives[0]))
    ax.set_ylabel(_axis_label(spec.objectives[1]))
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def importances(spec: TuneSpec, trials: Sequence[Any]) -> dict[str, dict[str, float] | str]:
    """Per objective: each parameter's importance (optuna.importance, PED-ANOVA), over the feasible
    trials with finite values; or the reason it cannot be computed."""
    import optuna

    usable = [t for t in trials if feasible(t) and all(math.isfinite(v) for v in t.values)]
    out: dict[str, dict[str, float] | str] = {}
    for i, o in enumerate(spec.objectives):
        if len(usable) < 4:  # fewer than a handful of points say nothing about a parameter
            out[o.text] = f"cannot be computed from {len(usable)} feasible finished trials (at least 4 are needed)"
            continue
        try:
            import warnings

            study = optuna.create_study(directions=spec.directions)
            study.add_trials(usable)
            with warnings.catch_warnings():  # PED-ANOVA says it ranks for low targets: the loss is one
                warnings.simplefilter("ignore")
                out[o.text] = dict(optuna.importance.get_param_importances(
                    study, target=lambda t, i=i, o=o: o.loss(t.values[i])))
        except Exception as err:  # noqa: BLE001 - a report section, not a failure of the tune
            out[o.text] = f"cannot be computed: {type(err).__name__}: {err}"
    return out


def _num(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def report_text(spec: TuneSpec, tune_id: str, trials: Sequence[Any], points: Sequence[Any],
                figures: Sequence[str], imps: dict[str, Any], runs: dict[int, str]) -> str:
    from optuna.trial import TrialState

    n_complete = sum(1 for t in trials if t.state == TrialState.COMPLETE)
    n_fail = sum(1 for t in trials if t.state == TrialState.FAIL)
    n_feas = sum(1 for t in trials if feasible(t))
    lines = [f"# Tune {tune_id}", "", spec.description or "", "",
             f"- tuning file: `{Path(spec.file).name}` (copy: tune.toml), base: `{spec.base.name}` (copy: base.toml)",
             f"- controller: `{spec.controller}`; objectives: {', '.join(f'`{o.text}`' for o in spec.objectives)}; "
             f"constraints: {', '.join(f'`{c.text}`' for c in spec.constraints) or 'none'}",
             f"- sampler: {spec.sampler}, seed {spec.seed}; cases: {len(spec.cases)}"
             + (f" (aggregate: {spec.aggregate}" + (f", alpha {spec.alpha:g}" if spec.aggregate == 'cvar' else "") + ")"
                if len(spec.cases) > 1 else ""),
             f"- trials: {len(trials)} ({n_complete} complete, {n_feas} feasible, {n_fail} failed or interrupted)",
             ""]
    lines += ["## Best" if len(spec.objectives) == 1 else f"## Pareto front ({len(points)} points)", ""]
    if not points:
        lines += ["No feasible finished trial.", ""]
    else:
        head = ["trial", *[d.key for d in spec.dims], *[o.text for o in spec.objectives], "run", "scenario"]
        lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for t in points:
            scen = BEST_TOML if len(spec.objectives) == 1 else f"{PARETO_DIR}/{t.number}.toml"
            lines.append("| " + " | ".join([str(t.number), *[_num(t.params[d.key]) for d in spec.dims],
                                             *[_num(v) for v in t.values], runs.get(t.number, "—"), scen]) + " |")
        lines.append("")
    lines += ["## Figures", "", "The optimisation history (each objective per trial; for one objective the best so far)"
              + (" and the Pareto front (feasible trials, the front in red)" if len(figures) > 1 else "") + ":", ""]
    lines += [f"![{f}]({f})" for f in figures] + [""]
    lines += ["## Parameter importances", "",
              "optuna.importance.get_param_importances (PED-ANOVA) over the feasible finished trials.", ""]
    for name, imp in imps.items():
        if isinstance(imp, str):
            lines.append(f"- `{name}`: {imp}")
        else:
            lines.append(f"- `{name}`: " + ", ".join(f"{k} {v:.2f}" for k, v in imp.items()))
    lines.append("")
    return "\n".join(lines)


def write_outputs(spec: TuneSpec, tdir: Path, trials: Sequence[Any], runs: dict[int, str] | None = None) -> list[Path]:
    """trials.csv, the best scenarios, the figures and report.md; returns the paths written."""
    from ftclab.store import runstore as rs

    trials = [t for t in trials if t.state.name != "WAITING"]  # values enqueued to be tried again
    points = best_points(spec, trials)
    out = [tdir / TRIALS_CSV]
    rs.write_text_atomic(out[0], trials_csv(spec, trials))
    out += write_scenarios(spec, tdir, points)
    figs = []
    if any(t.values is not None for t in trials):
        history_figure(spec, trials, tdir / FIG_HISTORY)
        figs.append(FIG_HISTORY)
        if len(spec.objectives) == 2 and points:
            pareto_figure(spec, trials, points, tdir / FIG_PARETO)
            figs.append(FIG_PARETO)
    out += [tdir / f for f in figs]
    rs.write_text_atomic(tdir / REPORT, report_text(spec, tdir.name, trials, points, figs,
                                                    importances(spec, trials), runs or {}))
    out.append(tdir / REPORT)
    return out


def store_runs(spec: TuneSpec, tdir: Path, points: Sequence[Any], root: Path, argv: Sequence[str],
               known: dict[str, str] | None = None) -> dict[int, str]:
    """Re-run each best scenario as a tracked run (the runner of ``ftclab run``), tagged tune and
    tune:<id>; trial number -> run id. ``known``: runs made before ("number" -> run id, a resumed
    tune's), kept when the run is still in ``root``."""
    from ftclab.store.annotations import new_annotations
    from ftclab.store.runner import execute, plan_run

    runs: dict[int, str] = {}
    for t in points:
        old = (known or {}).get(str(t.number))
        if old and (root / old).is_dir():
            runs[t.number] = old
            continue
        path = tdir / BEST_TOML if len(spec.objectives) == 1 else tdir / PARETO_DIR / f"{t.number}.toml"
        plan = plan_run(path)
        notes = new_annotations(None, ["tune", f"tune:{tdir.name}"], None)
        outcome = execute(plan, root, argv=list(argv), annotations=notes)
        runs[t.number] = outcome.run_id
    return runs
