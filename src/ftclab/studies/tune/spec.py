"""The tuning file: its schema (pydantic, unknown keys are errors) and every check made before a trial runs.

::

    [tune]
    name = "inftsmc_on_fault"            # the tune id is <date>-<time>-<name>-<4 hex>
    base = "../fault.toml"               # the base scenario, relative to this file
    controller = "inftsmc"               # the label tuned (the only controller the trials run)
    objectives = ["rmse_late:min", "peak_u:min"]
    constraints = ["peak_u <= 80"]       # metric <= number | metric >= number
    trials = 200
    seed = 1
    sampler = "auto"                     # auto (tpe: one objective, nsga2: several), tpe, nsga2, cmaes, random, grid
    population = 20                      # nsga2's population size (default 50)
    start_from_base = true               # trial 0: the base scenario's own values (the gains as they are)

    [space]
    "controllers.inftsmc.k1" = { log_uniform = [0.1, 100.0] }
    "controllers.ismc.lam[2]" = { uniform = [0.5, 20.0] }     # joint 2 of a per-joint gain
    "controllers.inftsmc.p" = { choice = [1.2, 1.5, 1.8] }
    "faults.0.start" = { uniform = [0.5, 2.0], step = 0.5 }

    [cases]                              # robust tuning: every trial runs every case
    aggregate = "max"                    # the worst case; mean; cvar (the mean of the worst alpha of the cases)
    alpha = 0.25
    variants = [{ "faults.0.start" = 1.0 }, { "faults.0.start" = 2.5, "plant.m2" = 2.4 }]

Every problem is a :class:`TuneError` naming the tuning file and the field (``space."plant.m2"``),
raised before anything is created.
"""

from __future__ import annotations

import copy
import hashlib
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ftclab.errors import ScenarioError, TuneError
from ftclab.sim.metrics import OVERALL_METRICS
from ftclab.studies.tune.space import JOINT_KEY, KINDS, Dimension, finite_pair

MAX_TRIALS = 100_000
SAMPLERS = ("auto", "tpe", "nsga2", "cmaes", "random", "grid")
TABLES = ("tune", "space", "cases")


@dataclass(frozen=True)
class Objective:
    metric: str  # a name of OVERALL_METRICS
    direction: str  # "minimize" | "maximize"

    @property
    def text(self) -> str:
        return f"{self.metric}:{'min' if self.direction == 'minimize' else 'max'}"

    def loss(self, value: float) -> float:
        """The value as a loss (lower is better)."""
        return value if self.direction == "minimize" else -value


@dataclass(frozen=True)
class Constraint:
    metric: str
    op: str  # "<=" | ">="
    bound: float
    text: str

    def violation(self, value: float | None) -> float:
        """Optuna's constraint value: <= 0 when it holds; +inf when the metric is missing (a diverged run)."""
        if value is None or not math.isfinite(value):
            return math.inf
        return value - self.bound if self.op == "<=" else self.bound - value


@dataclass(frozen=True)
class Case:
    """One case of robust tuning: the base scenario with these overrides (none: the base itself)."""

    index: int
    overrides: tuple[str, ...]


@dataclass
class TuneSpec:
    """A validated tuning file."""

    file: str
    raw: bytes
    name: str
    description: str
    base: Path
    base_raw: bytes
    controller: str
    objectives: list[Objective]
    constraints: list[Constraint]
    trials: int
    seed: int
    sampler: str  # resolved: never "auto"
    population: int | None
    dims: list[Dimension]
    cases: list[Case]
    aggregate: str
    alpha: float
    joint_base: dict[str, list[float]] = field(default_factory=dict)
    base_data: dict[str, Any] = field(default_factory=dict)  # the base scenario's TOML mapping
    #: start_from_base: the base scenario's value of every [space] key (the first trial of a new study)
    start: dict[str, Any] | None = None

    @property
    def directions(self) -> list[str]:
        return [o.direction for o in self.objectives]

    @property
    def text_hash(self) -> str:
        return "sha256:" + hashlib.sha256(self.raw).hexdigest()


def _models() -> dict[str, Any]:
    if _MODELS:
        return _MODELS
    from pydantic import BaseModel, ConfigDict, Field, field_validator

    class Strict(BaseModel):
        model_config = ConfigDict(extra="forbid")

    class TuneTable(Strict):
        name: str = Field(description="The tune's name; used in its id.")
        description: str = Field("", description="One line about the tune.")
        base: str = Field(description="The base scenario, relative to the tuning file.")
        controller: str = Field(description="The controller label tuned.")
        objectives: list[str] = Field(min_length=1, description="metric:min or metric:max, one or more.")
        constraints: list[str] = Field(default_factory=list, description="metric <= number, metric >= number.")
        trials: int = Field(ge=1, le=MAX_TRIALS, description="Trials to finish.")
        seed: int = Field(0, ge=0, description="The sampler's seed.")
        sampler: Literal["auto", "tpe", "nsga2", "cmaes", "random", "grid"] = Field("auto")
        population: int | None = Field(None, ge=2, le=10_000, description="nsga2's population size.")
        start_from_base: bool = Field(False, description="The first trial is the base scenario's own values.")

        @field_validator("name")
        @classmethod
        def _name(cls, v: str) -> str:
            from ftclab.sim.scenario import check_name

            return check_name(v)

    class Dist(Strict):
        uniform: tuple[float, float] | None = None
        log_uniform: tuple[float, float] | None = None
        int: tuple[int, int] | None = None
        choice: list[float | int | bool | str] | None = None
        step: float | None = None

    class Cases(Strict):
        aggregate: Literal["max", "mean", "cvar"] = "max"
        alpha: float = Field(0.25, gt=0, le=1, description="cvar: the fraction of worst cases averaged.")
        variants: list[dict[str, Any]] = Field(min_length=1)

    _MODELS.update(TuneTable=TuneTable, Dist=Dist, Cases=Cases)
    return _MODELS


_MODELS: dict[str, Any] = {}


def _validate(model: Any, data: Any, file: str, fld: str) -> Any:
    from pydantic import ValidationError

    try:
        return model.model_validate(data)
    except ValidationError as err:
        e = err.errors()[0]
        loc = [str(x) for x in e.get("loc", ()) if not str(x).startswith(("tuple[", "list[", "function"))]
        kind = e.get("type", "")
        msg = e.get("msg", "invalid value").removeprefix("Value error, ")
        if kind == "extra_forbidden":
            msg = f"unknown key {loc[-1]!r}" if loc else "unknown key"
        elif kind == "missing":
            msg = "is required"
        elif "input" in e and (kind.endswith("_type") or kind.endswith("_parsing") or kind == "literal_error"):
            msg = f"{msg} (got {e['input']!r})"
        # a union's branch names (int, float, str...) say nothing to a user
        loc = [x for x in loc if x not in ("int", "float", "bool", "str")]
        raise TuneError(msg, file=file, field=".".join([fld, *loc]) if fld else ".".join(loc)) from None


def _q(key: str) -> str:
    return f'"{key}"' if not key.isidentifier() else key


def _flatten(table: dict[str, Any], stop: set[str], prefix: str = "") -> dict[str, Any]:
    """Unquoted dotted TOML keys (nested tables) back to dotted keys; a table with a key in ``stop``, or
    without tables in it (a distribution, even a misspelt one), is a leaf."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v and not (set(v) & stop) and (not stop or any(isinstance(x, dict) for x in v.values())):
            out.update(_flatten(v, stop, key + "."))
        else:
            out[key] = v
    return out


_METRIC_DIR = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*:\s*([A-Za-z]+)\s*$")
_CONSTRAINT = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|<|>|==|=)\s*(\S+)\s*$")


def _metric(name: str, file: str, fld: str) -> str:
    if name not in OVERALL_METRICS:
        import difflib

        near = difflib.get_close_matches(name, OVERALL_METRICS, n=1, cutoff=0.6)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise TuneError(f"unknown metric {name!r}{hint}; known: {', '.join(OVERALL_METRICS)}", file=file, field=fld)
    return name


def parse_objective(text: str, file: str, fld: str) -> Objective:
    m = _METRIC_DIR.match(text)
    if not m:
        raise TuneError(f"{text!r}: an objective is metric:min or metric:max, e.g. rmse_late:min", file=file, field=fld)
    name, d = m.group(1), m.group(2)
    _metric(name, file, fld)
    if d not in ("min", "max"):
        raise TuneError(f"{text!r}: unknown direction {d!r}; use min or max", file=file, field=fld)
    return Objective(name, "minimize" if d == "min" else "maximize")


def parse_constraint(text: str, file: str, fld: str) -> Constraint:
    m = _CONSTRAINT.match(text)
    if not m:
        raise TuneError(f"{text!r}: a constraint is 'metric <= number' or 'metric >= number'", file=file, field=fld)
    name, op, num = m.groups()
    if op not in ("<=", ">="):
        raise TuneError(f"{text!r}: the comparison {op!r} is not one of <=, >=", file=file, field=fld)
    _metric(name, file, fld)
    try:
        bound = float(num)
    except ValueError:
        raise TuneError(f"{text!r}: {num!r} is not a number", file=file, field=fld) from None
    if not math.isfinite(bound):
        raise TuneError(f"{text!r}: the bound must be finite", file=file, field=fld)
    return Constraint(name, op, bound, text.strip())


def _dimension(key: str, value: Any, file: str, fld: str) -> Dimension:
    if not isinstance(value, dict):
        raise TuneError("expected a distribution: {uniform = [low, high]}, {log_uniform = [low, high]}, "
                        "{int = [low, high]} or {choice = [a, b, ...]}", file=file, field=fld)
    d = _validate(_models()["Dist"], value, file, fld)
    given = [k for k in KINDS if getattr(d, k) is not None]
    if len(given) != 1:
        raise TuneError(f"give exactly one of {', '.join(KINDS)}", file=file, field=fld)
    kind = given[0]
    m = JOINT_KEY.match(key)
    target, joint = (m.group("gain"), int(m.group("j"))) if m else (key, None)
    if joint is not None and joint < 1:
        raise TuneError(f"{key}: joints are numbered from 1", file=file, field=fld)
    if kind == "choice":
        if not d.choice:
            raise TuneError("choice: the list is empty", file=file, field=f"{fld}.choice")
        if len({repr(c) for c in d.choice}) != len(d.choice):
            raise TuneError("choice: the values must be distinct", file=file, field=f"{fld}.choice")
        if d.step is not None:
            raise TuneError("step is for uniform and int", file=file, field=f"{fld}.step")
        return Dimension(key, kind, choices=tuple(d.choice), target=target,
                         joint=None if joint is None else joint - 1)
    lo, hi = getattr(d, kind)
    if not finite_pair(lo, hi):
        raise TuneError(f"{kind}: low and high must be finite numbers", file=file, field=f"{fld}.{kind}")
    if not lo < hi:
        what = "empty" if lo == hi else "reversed"
        raise TuneError(f"{kind} = [{lo:g}, {hi:g}]: the range is {what} (low must be < high)", file=file,
                        field=f"{fld}.{kind}")
    if kind == "log_uniform" and lo <= 0:
        raise TuneError(f"log_uniform = [{lo:g}, {hi:g}]: a log range needs low > 0", file=file, field=f"{fld}.{kind}")
    step = d.step
    if step is not None:
        if kind == "log_uniform":
            raise TuneError("step is for uniform and int", file=file, field=f"{fld}.step")
        if not (math.isfinite(step) and step > 0):
            raise TuneError(f"step = {step:g} must be > 0", file=file, field=f"{fld}.step")
        if kind == "int" and step != int(step):
            raise TuneError("step of an int range is a whole number", file=file, field=f"{fld}.step")
        k = (hi - lo) / step
        if abs(k - round(k)) > 1e-9 * max(1.0, k):
            raise TuneError(f"step = {step:g} does not divide the range [{lo:g}, {hi:g}]", file=file,
                            field=f"{fld}.step")
        if kind == "int":
            step = int(step)
    return Dimension(key, kind, lo, hi, step, target=target, joint=None if joint is None else joint - 1)


def _lookup(data: Any, key: str) -> bool:
    """Whether the dotted ``key`` names a value of the resolved scenario mapping ``data``."""
    node = data
    for part in key.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            return False
    return True


def load_tune(path: str | os.PathLike[str], *, base: str | os.PathLike[str] | None = None) -> TuneSpec:
    """Read and validate a tuning file and its base scenario; ``base``: read that file instead of the
    one the tuning file names. Raises TuneError / ScenarioError."""
    from ftclab.sim.scenario import parse_toml, read_input

    file = str(path)
    raw = read_input(path, "tuning file")
    data = parse_toml(raw, file)
    return parse_tune(data, file, raw, base=base)


def parse_tune(data: dict[str, Any], file: str, raw: bytes = b"", *, base: Any = None) -> TuneSpec:
    from ftclab.sim.scenario import parse_scenario, parse_toml, read_input, resolved_dict, set_override

    M = _models()
    for k in data:
        if k not in TABLES:
            import difflib

            near = difflib.get_close_matches(k, TABLES, n=1, cutoff=0.5)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise TuneError(f"unknown table {k!r}{hint}; a tuning file has [tune], [space], [cases]", file=file,
                            field=k)
        if not isinstance(data[k], dict):
            raise TuneError("must be a table", file=file, field=k)
    if "tune" not in data:
        raise TuneError("needs a [tune] table with name, base, controller, objectives, trials", file=file,
                        field="tune")
    head = _validate(M["TuneTable"], data["tune"], file, "tune")
    objectives = [parse_objective(t, file, f"tune.objectives.{i}") for i, t in enumerate(head.objectives)]
    seen: dict[str, int] = {}
    for i, o in enumerate(objectives):
        if o.metric in seen:
            raise TuneError(f"{o.metric} is already objective {seen[o.metric]}", file=file,
                            field=f"tune.objectives.{i}")
        seen[o.metric] = i
    constraints = [parse_constraint(t, file, f"tune.constraints.{i}") for i, t in enumerate(head.constraints)]

    base_path = Path(os.path.normpath(Path(file).parent / head.base)) if base is None else Path(base)
    if not base_path.is_file():
        raise TuneError(f"no such scenario file: {base_path}", file=file, field="tune.base")
    base_raw = read_input(base_path)
    bfile = str(base_path)
    base_data = parse_toml(base_raw, bfile)
    try:
        sc, ctrls = parse_scenario(copy.deepcopy(base_data), file=bfile)
    except ScenarioError as err:  # the base's own lines name the base file and field
        raise TuneError.of([TuneError(f"the base scenario does not validate: {e.message}", file=e.file,
                                      field=e.field) for e in err.errors]) from None
    labels = [c.label for c in ctrls]
    if head.controller not in labels:
        import difflib

        near = difflib.get_close_matches(head.controller, labels, n=1, cutoff=0.5)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise TuneError(f"no controller {head.controller!r} in the base scenario{hint}; its controllers: "
                        f"{', '.join(labels)}", file=file, field="tune.controller")
    ctrl = next(c for c in ctrls if c.label == head.controller)
    resolved = resolved_dict(sc, [ctrl])
    n = sc.plant.n

    space = _flatten(data.get("space", {}), set(KINDS) | {"step"})
    if not space:
        raise TuneError("tunes nothing: add keys such as \"controllers.inftsmc.k1\" = {log_uniform = [0.1, 100]}",
                        file=file, field="space")
    dims: list[Dimension] = []
    joint_base: dict[str, list[float]] = {}
    targets: dict[tuple[str, int | None], str] = {}
    for key, value in space.items():
        fld = f"space.{_q(key)}"
        dim = _dimension(key, value, file, fld)
        where = (dim.target, dim.joint)
        clash = [v for (t, j), v in targets.items() if t == dim.target and (j == dim.joint or None in (j, dim.joint))]
        if clash:
            raise TuneError(f"{key} sets what {clash[0]} sets", file=file, field=fld)
        targets[where] = key
        _check_dimension(dim, head.controller, ctrl, resolved, n, file, fld)
        if dim.joint is not None:
            v = ctrl.params[dim.target.rsplit(".", 1)[1]]
            joint_base[dim.target] = [float(x) for x in v] if isinstance(v, list) else [float(v)] * n
        # every value the range reaches is a valid scenario: its two ends (or every choice), on the base
        for v in dim.extremes():
            from ftclab.studies.tune.space import overrides

            trial = copy.deepcopy(base_data)
            try:
                for ov in overrides([dim], {dim.key: v}, joint_base):
                    set_override(trial, ov, file=bfile)
                parse_scenario(trial, file=bfile)
            except ScenarioError as err:
                shown = f"{v:g}" if isinstance(v, float) else repr(v)
                raise TuneError(f"at {shown}: {err.errors[0].message}", file=file, field=fld) from None
        dims.append(dim)

    sampler = head.sampler
    if sampler == "auto":
        sampler = "tpe" if len(objectives) == 1 else "nsga2"
    if sampler == "grid":
        for d in dims:
            if d.grid() is None:
                raise TuneError(f"sampler = \"grid\" needs discrete keys: {d.key} is continuous (give it a step, "
                                "or use int or choice)", file=file, field="tune.sampler")
    if sampler == "cmaes":
        if len(objectives) > 1:
            raise TuneError("cmaes optimises one objective; use nsga2 or tpe for several", file=file,
                            field="tune.sampler")
        try:
            import cmaes  # noqa: F401
        except ImportError:
            raise TuneError("sampler = \"cmaes\" needs the cmaes package (pip install cmaes)", file=file,
                            field="tune.sampler") from None
    if head.population is not None and sampler != "nsga2":
        raise TuneError("population is nsga2's population size", file=file, field="tune.population")
    start = _start_values(dims, resolved, joint_base, file) if head.start_from_base else None

    cases = [Case(0, ())]
    aggregate, alpha = "max", 0.25
    if "cases" in data:
        ct = _validate(M["Cases"], data["cases"], file, "cases")
        aggregate, alpha = ct.aggregate, ct.alpha
        if "alpha" in data["cases"] and aggregate != "cvar":
            raise TuneError("alpha is for aggregate = \"cvar\"", file=file, field="cases.alpha")
        cases = []
        tuned = {d.target for d in dims}
        for i, variant in enumerate(ct.variants):
            ovs: list[str] = []
            for k, v in _flatten(variant, set()).items():
                fld = f"cases.variants.{i}.{_q(k)}"
                if k in tuned or any(k.startswith(t + ".") for t in tuned):
                    raise TuneError(f"{k} is tuned ([space]); a case may not set it", file=file, field=fld)
                from ftclab.sim.scenario import toml_value

                ovs.append(f"{k}={toml_value(v)}")
            trial = copy.deepcopy(base_data)
            try:
                for ov in ovs:
                    set_override(trial, ov, file=bfile)
                parse_scenario(trial, file=bfile)
            except ScenarioError as err:
                e = err.errors[0]
                fld = f"cases.variants.{i}" + (f".{_q(e.field)}" if e.field else "")
                raise TuneError(e.message, file=file, field=fld) from None
            cases.append(Case(i, tuple(ovs)))
    return TuneSpec(file=file, raw=raw, name=head.name, description=head.description, base=base_path,
                    base_raw=base_raw, controller=head.controller, objectives=objectives, constraints=constraints,
                    trials=head.trials, seed=head.seed, sampler=sampler, population=head.population, dims=dims,
                    cases=cases, aggregate=aggregate, alpha=alpha, joint_base=joint_base, base_data=base_data,
                    start=start)


def _start_values(dims: list[Dimension], resolved: dict[str, Any], joint_base: dict[str, list[float]],
                  file: str) -> dict[str, Any]:
    """start_from_base: each key's value in the resolved base scenario, which must lie in its range."""
    out: dict[str, Any] = {}
    for d in dims:
        node: Any = resolved
        for part in d.target.split("."):
            node = node[int(part)] if isinstance(node, list) else node[part]
        v = joint_base[d.target][d.joint] if d.joint is not None else node
        fld = f"space.{_q(d.key)}"
        if d.kind == "choice":
            if v not in d.choices:
                raise TuneError(f"start_from_base: the base's value {v!r} is not one of the choices", file=file,
                                field=fld)
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not d.low <= v <= d.high:  # type: ignore[operator]
            raise TuneError(f"start_from_base: the base's value {v!r} is outside [{d.low:g}, {d.high:g}]", file=file,
                            field=fld)
        elif d.kind == "int" and v != int(v):
            raise TuneError(f"start_from_base: the base's value {v!r} is not a whole number", file=file, field=fld)
        out[d.key] = int(v) if d.kind == "int" else v
    return out


def _check_dimension(dim: Dimension, label: str, ctrl: Any, resolved: dict[str, Any], n: int, file: str,
                     fld: str) -> None:
    """A key names a field of the base scenario; a gain's range lies inside the gain's valid range."""
    parts = dim.target.split(".")
    if parts[0] == "controllers":
        if len(parts) != 3:
            raise TuneError(f"{dim.key}: a gain is controllers.<label>.<gain>", file=file, field=fld)
        if parts[1] != label:
            raise TuneError(f"{dim.key}: only the tuned controller {label!r} runs in a trial; its gains are "
                            f"controllers.{label}.<gain>", file=file, field=fld)
        spec = ctrl.spec
        if parts[2] not in spec.param_names:
            import difflib

            near = difflib.get_close_matches(parts[2], spec.param_names, n=1, cutoff=0.5)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise TuneError(f"{ctrl.type} has no gain {parts[2]!r}{hint}; its gains: {', '.join(spec.param_names)}",
                            file=file, field=fld)
        p = spec.param(parts[2])
        if dim.joint is not None:
            if not p.per_joint:
                raise TuneError(f"{parts[2]} is one value for all joints (not per joint): drop [{dim.joint + 1}]",
                                file=file, field=fld)
            if dim.joint >= n:
                raise TuneError(f"joint {dim.joint + 1}: the arm has {n} joints (joints are numbered from 1)",
                                file=file, field=fld)
        if p.boolean:
            if dim.kind != "choice" or not all(isinstance(c, bool) for c in dim.choices):
                raise TuneError(f"{parts[2]} is a switch: tune it with choice = [true, false]", file=file, field=fld)
            return
        for v in dim.extremes():
            if isinstance(v, (bool, str)) or not p.contains(float(v)):
                src = f"; source: {p.source}" if p.source else ""
                shown = f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else repr(v)
                raise TuneError(f"{shown} is outside {parts[2]}'s valid range {p.range_text()}{src}", file=file,
                                field=fld)
        return
    if dim.joint is not None:
        raise TuneError(f"{dim.key}: [j] is for a per-joint gain; a scenario list is indexed like --set "
                        "(plant.q0.0, from 0)", file=file, field=fld)
    if not _lookup(resolved, dim.target):
        raise TuneError(f"{dim.key}: no such field in the base scenario (a key is as for --set, e.g. plant.m2, "
                        "faults.0.start)", file=file, field=fld)
