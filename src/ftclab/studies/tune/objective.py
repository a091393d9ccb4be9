"""One trial's parameters over the cases: the scenarios it runs, and its objective and constraint values.

A trial's scenario of a case is the base scenario's TOML with the case's overrides and then the
trial's values applied, validated by :func:`ftclab.sim.scenario.parse_scenario`, with only the
tuned controller: exactly what ``ftclab run`` builds from best.toml, so a trial's metrics are a
stored run's metrics bit for bit. The simulation is the campaign workers' metrics-only point
(:func:`ftclab.sim.session.simulate_all`, no log written).

A run that did not end "ok" (diverged, left the position limits) never looks better than one
that did: each of its objectives is +inf as a loss (inf for :min, -inf for :max) and each of its
constraints +inf (violated), whatever metrics it had up to the stop; a metric that is null for an
ok run (``settling_time`` when it never settles) counts likewise. Cases are combined per objective
on the losses: ``max`` the worst case, ``mean``, ``cvar`` the mean of the worst ceil(alpha k) of
the k cases; a constraint must hold in every case (its largest value counts).
"""

from __future__ import annotations

import copy
import hashlib
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from ftclab.errors import FtclabError
from ftclab.studies.tune.space import overrides, plain
from ftclab.studies.tune.spec import TuneSpec


@dataclass(frozen=True)
class CaseScenario:
    """One case of one trial, validated: what a worker runs and what best.toml holds."""

    case: int
    scenario: Any  # ftclab.sim.scenario.Scenario
    controllers: list[Any]  # [the tuned ControllerConfig]
    resolved_toml: str
    hash: str
    specs: list[Any] | None = None  # built (ftclab.sim.build.SimSpec), when the trial reused its case's build


def trial_overrides(spec: TuneSpec, params: Mapping[str, Any]) -> list[str]:
    return overrides(spec.dims, params, spec.joint_base)


def case_scenario(spec: TuneSpec, params: Mapping[str, Any], case_index: int,
                  extra: Sequence[str] = (), resolve: bool = True) -> CaseScenario:
    """The validated scenario of ``params`` in case ``case_index`` (ScenarioError when the values do not
    validate together, e.g. a gain check between two tuned gains). ``extra``: overrides applied first.
    ``resolve`` False: no resolved TOML and hash (a trial's simulation needs neither; writing them
    out was a fifth of a 2 s trial's time)."""
    from ftclab.sim.scenario import parse_scenario, resolved_toml, set_override

    data = copy.deepcopy(spec.base_data)
    bfile = str(spec.base)
    for ov in [*extra, *spec.cases[case_index].overrides, *trial_overrides(spec, params)]:
        set_override(data, ov, file=bfile)
    sc, ctrls = parse_scenario(data, file=bfile)
    ctrls = [c for c in ctrls if c.label == spec.controller]
    if not resolve:
        return CaseScenario(case_index, sc, ctrls, "", "")
    text = resolved_toml(sc, ctrls)
    return CaseScenario(case_index, sc, ctrls, text, "sha256:" + hashlib.sha256(text.encode()).hexdigest())


class TrialScenarios:
    """The trials' scenarios of one tune, each case's base validated once.

    When every key is one of the tuned law's own settings (``controllers.<label>.*``: gains), a
    trial changes nothing but that law's table: the case's scenario (the base with the case's
    overrides) is validated once, and each trial validates only its controller table, by the
    function :func:`~ftclab.sim.scenario.parse_scenario` calls for it (the same gain checks, the
    same errors), with the case's plant joint count and backup actuators. The scenario's other
    checks do not read the table, but for the memory check, which reads the law's sizes: a
    trial whose sizes differ from the case's (a plugin's sizes that depend on a gain) takes the
    full path. :func:`~ftclab.sim.build.build` reads the controllers only from the
    :class:`ControllerConfig` it is given, so the simulation is the full path's bit for bit
    (tests/studies/test_tune.py compares the two). Any other key (a plant, realism or fault
    value: co-design) changes the scenario itself, and every trial is :func:`case_scenario`:
    the whole scenario rebuilt and validated. Validating a whole scenario per trial was a third
    of the tuning's own time."""

    def __init__(self, spec: TuneSpec) -> None:
        self.spec = spec
        prefix = f"controllers.{spec.controller}."
        self.gains_only = bool(spec.dims) and all(d.target.startswith(prefix) for d in spec.dims)
        self._cases: dict[int, tuple[Any, dict[str, Any], Any, Any] | None] = {}
        self._built: dict[int, Any] = {}

    def _case(self, c: int) -> tuple[Any, dict[str, Any], Any, Any] | None:
        """Case ``c``'s validated scenario, its tuned law's table (the mapping the file gives), the
        law's validated config and sizes; None when the case alone does not validate (say, its base
        gains break a condition the tuned ones meet): its trials take the full path."""
        if c not in self._cases:
            from ftclab.errors import ScenarioError
            from ftclab.sim.law import sizes
            from ftclab.sim.scenario import parse_scenario, set_override

            spec = self.spec
            data = copy.deepcopy(spec.base_data)
            for ov in spec.cases[c].overrides:
                set_override(data, ov, file=str(spec.base))
            try:
                sc, ctrls = parse_scenario(data, file=str(spec.base))
                (ctrl,) = [k for k in ctrls if k.label == spec.controller]
                self._cases[c] = (sc, data["controllers"][spec.controller], ctrl,
                                  sizes(ctrl.spec, sc.plant.n, ctrl.params))
            except (ScenarioError, ValueError, KeyError, TypeError):
                self._cases[c] = None
        return self._cases[c]

    def case(self, params: Mapping[str, Any], c: int, build: bool = False) -> CaseScenario:
        """Trial ``params``' scenario of case ``c``, without resolved TOML and hash (a trial's run
        needs neither); ScenarioError as :func:`case_scenario`. ``build``: on the fast path, also its
        simulation's spec, the case's one built once with the trial's law arrays
        (:func:`ftclab.sim.build.with_controller`: the shared arrays are only read by the kernel);
        for a run in this process (a worker process builds its own)."""
        base = self._case(c) if self.gains_only else None
        if base is None:
            return case_scenario(self.spec, params, c, resolve=False)
        from ftclab.errors import ScenarioError
        from ftclab.sim.law import sizes
        from ftclab.sim.scenario import controller_errors

        spec = self.spec
        sc, table, ctrl0, size0 = base
        bfile = str(spec.base)
        data = {"controllers": {spec.controller: self._table(table, params)}}
        ctrls, errors = controller_errors(data["controllers"], sc.plant.n, sc.actuators.backup, bfile)
        if errors:
            raise ScenarioError.of(errors)
        try:
            same = sizes(ctrls[0].spec, sc.plant.n, ctrls[0].params) == size0 and ctrls[0].type == ctrl0.type
        except ValueError:
            same = False
        if not same:  # the memory check must see them: the full path
            return case_scenario(spec, params, c, resolve=False)
        return CaseScenario(c, sc, ctrls, "", "", self._specs(c, sc, ctrl0, ctrls[0], size0) if build else None)

    def _table(self, table: Mapping[str, Any], params: Mapping[str, Any]) -> dict[str, Any]:
        """The tuned law's table with the trial's values: what :func:`trial_overrides` applied by
        :func:`~ftclab.sim.scenario.set_override` gives (a value written in TOML reads back equal: floats
        by ``repr``), set directly for a gain's own key; a deeper key (a list element, a sub-table) goes
        through the override (writing and parsing each value was a quarter of a trial's validation)."""
        from ftclab.sim.scenario import set_override, toml_value

        out = copy.deepcopy(dict(table))
        prefix = f"controllers.{self.spec.controller}."
        lists: dict[str, list[float]] = {}
        for d in self.spec.dims:
            gain = d.target[len(prefix):]
            v = plain(params[d.key])
            if d.joint is not None:
                lst = lists.setdefault(gain, list(self.spec.joint_base[d.target]))
                lst[d.joint] = float(v)
            elif "." not in gain and isinstance(v, (bool, int, float, str)):
                out[gain] = v
            else:
                data = {"controllers": {self.spec.controller: out}}
                set_override(data, f"{d.target}={toml_value(v)}", file=str(self.spec.base))
        out.update(lists)
        return out

    def _specs(self, c: int, sc: Any, ctrl0: Any, ctrl: Any, sz: Any) -> list[Any] | None:
        """The trial's built specs (``sz``: the law's sizes, the case's); None (the worker builds it, and
        reports what fails) on any error."""
        from ftclab.sim.build import build, with_controller

        try:
            if c not in self._built:
                self._built[c] = build(sc, [ctrl0])[0]
            return [with_controller(self._built[c], ctrl, sz)]
        except Exception:  # noqa: BLE001 - the worker's build raises it again, as a failed trial
            return None


@dataclass
class Evaluation:
    """What one trial gives Optuna: its objective values and constraints, or the error that failed it."""

    values: list[float] | None
    constraints: list[float]
    feasible: bool
    error: str | None
    interrupted: bool
    statuses: list[str]
    metrics: list[dict[str, Any]]  # per case: the objectives' and constraints' metrics (None: missing)
    wall_time: float


def _metric(m: Mapping[str, Any], name: str) -> float | None:
    v = (m.get("overall") or {}).get(name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def aggregate(losses: Sequence[float], how: str, alpha: float) -> float:
    """The cases' losses combined: max, mean, or cvar (the mean of the worst ceil(alpha k))."""
    if how == "max" or len(losses) == 1:
        return max(losses)
    if how == "mean":
        return math.fsum(losses) / len(losses)
    worst = sorted(losses, reverse=True)[: max(1, math.ceil(alpha * len(losses) - 1e-12))]
    return math.fsum(worst) / len(worst)


def evaluate(spec: TuneSpec, results: Sequence[Mapping[str, Any]]) -> Evaluation:
    """The trial's values from its cases' worker results (``run_batch``'s dicts, in case order)."""
    wall = math.fsum(float(r.get("task_time") or 0.0) for r in results)
    if any(r.get("status") == "interrupted" for r in results):
        return Evaluation(None, [], False, None, True, [], [], wall)
    failed = [r for r in results if r.get("status") != "complete"]
    if failed:
        return Evaluation(None, [], False, str(failed[0].get("error") or "failed"), False, [], [], wall)
    names = list(dict.fromkeys([o.metric for o in spec.objectives] + [c.metric for c in spec.constraints]))
    statuses: list[str] = []
    per_case: list[dict[str, Any]] = []
    losses: list[list[float]] = [[] for _ in spec.objectives]
    cons: list[list[float]] = [[] for _ in spec.constraints]
    for r in results:
        m = r["metrics"][spec.controller]
        status = str(m.get("status"))
        ok = status == "ok"
        statuses.append(status)
        vals = {k: _metric(m, k) for k in names}
        per_case.append(vals)
        for i, o in enumerate(spec.objectives):
            v = vals[o.metric]
            losses[i].append(o.loss(v) if ok and v is not None else math.inf)
        for i, c in enumerate(spec.constraints):
            cons[i].append(c.violation(vals[c.metric]) if ok else math.inf)
    values = []
    for i, o in enumerate(spec.objectives):
        loss = aggregate(losses[i], spec.aggregate, spec.alpha)
        values.append(o.loss(loss) if math.isfinite(loss) else (math.inf if o.direction == "minimize" else -math.inf))
    constraints = [max(c) for c in cons]
    feasible = all(c <= 0 for c in constraints)
    return Evaluation(values, constraints, feasible, None, False, statuses, per_case, wall)


def scenario_error_text(err: FtclabError) -> str:
    return "; ".join(err.lines())
