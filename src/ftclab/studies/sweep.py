"""Sweep files: the axes of many points of one base scenario, and the validated points they make.

``ftclab sweep SWEEP.toml [--workers N] [--scheduler tcp://host:8786] [--resume CAMPAIGN]``

A *sweep file* names a base scenario and the axes to vary; a *campaign* runs every *point* (the
base scenario with the point's overrides, every controller on it) and gathers the metrics into
``campaign.parquet`` and ``summary.md``. This module only reads sweep files and makes points; see
:mod:`ftclab.studies.campaign.run` for the execution, :mod:`ftclab.studies.campaign.layout` for the
directory, :mod:`ftclab.studies.campaign.report` for the statistics.

The sweep file
--------------
::

    [sweep]
    name = "fault_time"              # campaign name; the campaign id is <date>-<time>-<name>-<4 hex>
    description = "Fault onset from 0.5 to 5 s"
    base = "../fault.toml"           # the base scenario (relative to this file)
    only = ["inftsmc", "nftsmc"]     # optional: a subset of the base scenario's controllers
    reference = "nftsmc"             # paired differences are taken against it (default: the first)
    log = "metrics"                  # "full" (default): each point is an ordinary tracked run with its
                                     # MCAP log; "metrics": metrics only, for large campaigns
    metrics = ["rmse_late", "rmse"]  # metrics of summary.md and of the plots (default: rmse_late,
                                     # rmse, max_abs_e_after_fault, peak_u)
    seeds = 4                        # optional axis over sim.seed (sensor noise): 0..3, or [0, 7, 9]

    [set]                            # fixed overrides of every point (like --set)
    "sim.duration" = 5.0

    [grid]                           # axes of a Cartesian product, over dotted scenario keys
    "faults.0.start" = [1.0, 2.0, 3.0]
    "controllers.inftsmc.zeta" = {linspace = [60, 120, 4]}   # or {geomspace = [0.01, 1, 5]}

    [zip.onset]                      # one axis named "onset": its keys take their i-th values together
    "faults.0.start" = {linspace = [0.5, 5.0, 10]}
    "faults.1.start" = {linspace = [0.5, 5.0, 10]}

    [random]                         # Monte Carlo: `samples` independent draws of every key below
    samples = 200
    seed = 1                         # seed of the draws (not sim.seed)
    "plant.q0" = {uniform = [[-0.1, 0.1], [-0.1, 0.1]]}     # one [low, high] per element
    "plant.qd0" = {normal = [[0.0, 0.05], [0.0, 0.05]]}     # one [mean, std] per element
    gain = {uniform = [0.5, 1.5]}    # a key without a dot is a *variable*, used by [template]
    bias = {normal = [0.0, 1.0], clip = [-2.0, 2.0]}

    [template]                       # string values built from variables ({name}: Python format)
    "faults.0.expression" = "{gain}*(15*sin(q1*q2) + 3*cos(qd1*q2) + 0.3*cos(qd2))"

Keys may be written quoted (``"faults.0.start" = ...``) or as TOML dotted keys
(``faults.0.start = ...``); both mean the dotted scenario key of ``ftclab run --set``. List
elements are addressed by index (``plant.q0.0``).

Points
------
The points are the Cartesian product of the ``[grid]`` keys, the ``[zip]`` axes and ``seeds`` (in
file order, the last varying fastest), each repeated for the ``samples`` random draws (or once
without ``[random]``). Draw *i* is the same at every grid point and for every controller: the
controllers of a point run on the same scenario (common random numbers), so every comparison is
paired. Each key's draws come from their own stream, seeded by ``[random].seed`` and the key's
name, so adding a key or samples does not change the draws of the others.

Every point's overrides (``--set`` of the command line, ``[set]``, the axes' values, the draws, the
templates, in this order) are applied with :func:`ftclab.sim.scenario.set_override` and validated by
:func:`ftclab.sim.scenario.parse_scenario`, like ``ftclab run --set``: a bad value is an error naming
the sweep file and the key that produced it, before anything runs. A point is addressed by the
SHA-256 of its resolved scenario (the hash in a run's manifest), so ``--resume`` skips the points
already done, even after the sweep file gained values or samples; two identical points run once.
"""

from __future__ import annotations

import copy
import hashlib
import math
import os
import string
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Sequence

from ftclab.errors import FtclabError, ScenarioError, SweepError
from ftclab.sim.metrics import OVERALL_METRICS
from ftclab.sim.scenario import toml_value
from ftclab.views.table import value_columns

#: Metrics of summary.md and the plots when the sweep file names none.
DEFAULT_METRICS = ("rmse_late", "rmse", "max_abs_e_after_fault", "peak_u")
MAX_POINTS = 200_000


# ----------------------------------------------------------------------------- schema

def _models() -> dict[str, Any]:
    """The pydantic models of a sweep file (built on first use: pydantic is a heavy import)."""
    if _MODELS:
        return _MODELS
    from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

    class Strict(BaseModel):
        model_config = ConfigDict(extra="forbid")

    class SweepTable(Strict):
        name: str = Field(description="Campaign name; used in the campaign id.")
        description: str = Field("", description="One line about the campaign.")
        base: str = Field(description="The base scenario file, relative to the sweep file.")
        only: list[str] = Field(default_factory=list, description="Controllers to run (default: all).")
        reference: str | None = Field(None, description="Reference controller of the paired differences.")
        log: Literal["full", "metrics"] = Field("full", description="full: tracked runs with MCAP logs; metrics: metrics only.")
        metrics: list[str] | None = Field(None, description="Metrics of summary.md and the plots.")
        seeds: int | list[int] | None = Field(None, description="Axis over sim.seed: a count or a list.")

        @field_validator("name")
        @classmethod
        def _name(cls, v: str) -> str:
            from ftclab.sim.scenario import check_name

            return check_name(v)

        @field_validator("seeds")
        @classmethod
        def _seeds(cls, v: Any) -> Any:
            if isinstance(v, int) and not 1 <= v <= MAX_POINTS:
                raise ValueError(f"seeds = {v}: a count must be in [1, {MAX_POINTS}]")
            if isinstance(v, list):
                if not v:
                    raise ValueError("seeds: the list is empty")
                if any(s < 0 for s in v) or len(set(v)) != len(v):
                    raise ValueError("seeds: the list must hold distinct integers ≥ 0")
            return v

        @field_validator("metrics")
        @classmethod
        def _metrics(cls, v: Any) -> Any:
            if v is not None:
                if not v:
                    raise ValueError("metrics: the list is empty")
                for m in v:
                    if not _metric_ok(m):
                        raise ValueError(f"unknown metric {m!r}; known: {', '.join(OVERALL_METRICS)} "
                                         f"(per joint: rmse_late.j1, ...)")
            return v

    class Spaced(Strict):
        linspace: tuple[float, float, int] | None = None
        geomspace: tuple[float, float, int] | None = None

        @model_validator(mode="after")
        def _one(self) -> "Spaced":
            given = [k for k in ("linspace", "geomspace") if getattr(self, k) is not None]
            if len(given) != 1:
                raise ValueError("give one of linspace = [start, stop, count], geomspace = [start, stop, count]")
            a, b, n = getattr(self, given[0])
            if not (1 <= n <= MAX_POINTS):
                raise ValueError(f"{given[0]}: the count {n} must be in [1, {MAX_POINTS}]")
            if not (math.isfinite(a) and math.isfinite(b)):
                raise ValueError(f"{given[0]}: start and stop must be finite")
            if given[0] == "geomspace" and (a <= 0 or b <= 0):
                raise ValueError("geomspace: start and stop must be > 0")
            return self

        def values(self) -> list[float]:
            import numpy as np

            if self.linspace is not None:
                a, b, n = self.linspace
                return [float(x) for x in np.linspace(a, b, n)]
            a, b, n = self.geomspace  # type: ignore[misc]
            return [float(x) for x in np.geomspace(a, b, n)]

    Pair = tuple[float, float]

    class Dist(Strict):
        uniform: Pair | list[Pair] | None = Field(None, description="[low, high], or one pair per element.")
        normal: Pair | list[Pair] | None = Field(None, description="[mean, std], or one pair per element.")
        clip: Pair | None = Field(None, description="Draws are clipped to [low, high].")

        @model_validator(mode="after")
        def _one(self) -> "Dist":
            given = [k for k in ("uniform", "normal") if getattr(self, k) is not None]
            if len(given) != 1:
                raise ValueError("give one of uniform = [low, high], normal = [mean, std] "
                                 "(or a list of pairs, one per element)")
            pairs = self.pairs()
            if not pairs:
                raise ValueError(f"{given[0]}: the list of pairs is empty")
            for a, b in pairs:
                if not (math.isfinite(a) and math.isfinite(b)):
                    raise ValueError(f"{given[0]}: values must be finite")
                if self.uniform is not None and a > b:
                    raise ValueError(f"uniform: low = {a:g} must be ≤ high = {b:g}")
                if self.normal is not None and b < 0:
                    raise ValueError(f"normal: std = {b:g} must be ≥ 0")
            if self.clip is not None and not self.clip[0] < self.clip[1]:
                raise ValueError("clip: low must be < high")
            return self

        @property
        def kind(self) -> str:
            return "uniform" if self.uniform is not None else "normal"

        @property
        def vector(self) -> bool:
            v = self.uniform if self.uniform is not None else self.normal
            return isinstance(v, list)

        def pairs(self) -> list[tuple[float, float]]:
            v = self.uniform if self.uniform is not None else self.normal
            return list(v) if isinstance(v, list) else [v]  # type: ignore[list-item]

    class RandomHead(Strict):
        samples: int = Field(ge=1, le=MAX_POINTS, description="Number of draws.")
        seed: int = Field(0, ge=0, description="Seed of the draws.")

    _MODELS.update(SweepTable=SweepTable, Spaced=Spaced, Dist=Dist, RandomHead=RandomHead)
    return _MODELS


_MODELS: dict[str, Any] = {}


def _metric_ok(name: str) -> bool:
    if name in OVERALL_METRICS:
        return True
    base, _, j = name.rpartition(".j")
    return base in OVERALL_METRICS and j.isdigit() and int(j) >= 1


# ----------------------------------------------------------------------------- the parsed sweep


@dataclass
class Axis:
    """One axis of the sweep: the keys it sets and, for grid/zip/seeds, its levels."""

    name: str
    kind: str  # "grid" | "zip" | "seeds" | "random"
    keys: list[str]
    levels: list[list[Any]] | None = None  # grid/zip/seeds: per level, one value per key
    dists: list[Any] | None = None  # random: one Dist per key

    @property
    def size(self) -> int:
        return len(self.levels) if self.levels is not None else 0


@dataclass
class Sweep:
    """A validated sweep file (its points are made by :func:`expand`)."""

    file: str
    name: str
    description: str
    base: Path
    only: list[str]
    reference: str | None
    log: str
    metrics: list[str]
    fixed: dict[str, Any]  # [set]
    axes: list[Axis]  # grid, zip, seeds: the product
    random: Axis | None
    samples: int
    random_seed: int
    templates: dict[str, str]
    text_hash: str
    where: dict[str, str] = field(default_factory=dict)  # key -> its place in the file, for errors
    raw: bytes = b""  # the file's bytes as read and hashed (the campaign's copy of it)

    @property
    def n_levels(self) -> int:
        n = 1
        for a in self.axes:
            n *= a.size
        return n

    @property
    def n_points(self) -> int:
        return self.n_levels * (self.samples if self.random is not None else 1)


def _q(key: str) -> str:
    """A key as written in the sweep file's table (quoted when dotted)."""
    return f'"{key}"' if "." in key or not key.isidentifier() else key


def _flatten(table: dict[str, Any], stop: set[str], prefix: str = "") -> dict[str, Any]:
    """Dotted TOML keys (nested tables) back to "a.b.c" keys; a table with a key in ``stop`` is a leaf."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v and not (set(v) & stop):
            out.update(_flatten(v, stop, key + "."))
        else:
            out[key] = v
    return out


def _pyd_error(err: Any, file: str, prefix: str) -> SweepError:
    e = err.errors()[0]
    loc = [str(x) for x in e.get("loc", ())]
    kind = e.get("type", "")
    msg = e.get("msg", "invalid value")
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if kind == "extra_forbidden":
        msg = f"unknown key {loc[-1]!r}" if loc else "unknown key"
    elif kind == "missing":
        msg = "is required"
    elif "input" in e and (kind.endswith("_type") or kind.endswith("_parsing") or kind == "literal_error"):
        msg = f"{msg} (got {e['input']!r})"
    # tuple/union internals ('tuple[float, float]', 'list[...]') say nothing to a user
    loc = [x for x in loc if "[" not in x and x not in ("function-after",)]
    fld = ".".join([prefix] + loc if prefix else loc)
    return SweepError(msg, file=file, field=fld or None)


def _validate(model: Any, data: Any, file: str, fld: str) -> Any:
    from pydantic import ValidationError

    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise _pyd_error(err, file, fld) from None


def _values(v: Any, file: str, fld: str) -> list[Any]:
    """The levels of a grid key: a non-empty list, or {linspace}/{geomspace}."""
    if isinstance(v, dict):
        return _validate(_models()["Spaced"], v, file, fld).values()
    if not isinstance(v, list) or not v:
        raise SweepError("expected a non-empty list of values, or {linspace = [start, stop, count]}",
                         file=file, field=fld)
    return list(v)


def _check_key(key: str, file: str, fld: str) -> None:
    parts = key.split(".")
    if any(not p for p in parts):
        raise SweepError(f"{key!r} is not a dotted scenario key", file=file, field=fld)
    if len(parts) == 1 and not key.isidentifier():
        raise SweepError(f"{key!r}: a variable name is a Python identifier (a scenario key has a dot, "
                         "e.g. sim.duration)", file=file, field=fld)


_SWEEP_TABLES = ("sweep", "set", "grid", "zip", "random", "template")


def load_sweep(path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> tuple[Sweep, "list[Point]"]:
    """Read and validate a sweep file and every point it makes. Raises SweepError/ScenarioError."""
    from ftclab.sim.scenario import parse_toml, read_input

    file = str(path)
    raw = read_input(path, "sweep file")  # read once (bounded, never blocking): the hash is of the bytes parsed
    data = parse_toml(raw, file)
    sw = parse_sweep(data, file, text_hash="sha256:" + hashlib.sha256(raw).hexdigest())
    sw.raw = raw
    return sw, expand(sw, overrides)


def parse_sweep(data: dict[str, Any], file: str, *, text_hash: str = "") -> Sweep:
    """Validate a sweep mapping (the file's TOML) into a :class:`Sweep`; no point is made yet."""
    M = _models()
    for k in data:
        if k not in _SWEEP_TABLES:
            import difflib

            near = difflib.get_close_matches(k, _SWEEP_TABLES, n=1, cutoff=0.5)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise SweepError(f"unknown table {k!r}{hint}; a sweep file has [{'], ['.join(_SWEEP_TABLES)}]",
                             file=file, field=k)
    for k in _SWEEP_TABLES:
        if k in data and not isinstance(data[k], dict):
            raise SweepError("must be a table", file=file, field=k)
    if "sweep" not in data:
        raise SweepError("needs a [sweep] table with name and base", file=file, field="sweep")
    head = _validate(M["SweepTable"], data["sweep"], file, "sweep")
    base = Path(os.path.normpath(Path(file).parent / head.base))
    if not base.is_file():
        raise SweepError(f"no such scenario file: {base}", file=file, field="sweep.base")

    where: dict[str, str] = {}

    def claim(key: str, fld: str) -> None:
        if key in where:
            raise SweepError(f"{key} is already set by {where[key]}", file=file, field=fld)
        where[key] = fld

    fixed = _flatten(data.get("set", {}), set())
    for k in fixed:
        _check_key(k, file, f"set.{_q(k)}")
        if "." not in k:
            raise SweepError(f"{k!r} is not a scenario key ([set] takes dotted keys, e.g. sim.duration)",
                             file=file, field=f"set.{_q(k)}")
        claim(k, f"set.{_q(k)}")

    axes: list[Axis] = []
    grid = _flatten(data.get("grid", {}), {"linspace", "geomspace"})
    for k, v in grid.items():
        fld = f"grid.{_q(k)}"
        _check_key(k, file, fld)
        claim(k, fld)
        axes.append(Axis(k, "grid", [k], [[x] for x in _values(v, file, fld)]))

    for name, table in (data.get("zip") or {}).items():
        fld0 = f"zip.{_q(name)}"
        if not name.isidentifier():
            raise SweepError("a zip axis name is an identifier, e.g. [zip.onset]", file=file, field=fld0)
        if not isinstance(table, dict) or not table:
            raise SweepError("must be a table of keys, each with a list of values", file=file, field=fld0)
        cols: dict[str, list[Any]] = {}
        for k, v in _flatten(table, {"linspace", "geomspace"}).items():
            fld = f"{fld0}.{_q(k)}"
            _check_key(k, file, fld)
            claim(k, fld)
            cols[k] = _values(v, file, fld)
        sizes = {k: len(v) for k, v in cols.items()}
        if len(set(sizes.values())) > 1:
            raise SweepError("its keys must have as many values each: "
                             + ", ".join(f"{k} has {n}" for k, n in sizes.items()), file=file, field=fld0)
        n = next(iter(sizes.values()))
        axes.append(Axis(name, "zip", list(cols), [[cols[k][i] for k in cols] for i in range(n)]))

    if head.seeds is not None:
        claim("sim.seed", "sweep.seeds")
        seeds = list(range(head.seeds)) if isinstance(head.seeds, int) else list(head.seeds)
        axes.append(Axis("sim.seed", "seeds", ["sim.seed"], [[s] for s in seeds]))

    random_axis = None
    samples = 1
    rseed = 0
    if "random" in data:
        table = dict(data["random"])
        head_keys = {k: table.pop(k) for k in ("samples", "seed") if k in table}
        rh = _validate(M["RandomHead"], head_keys, file, "random")
        samples, rseed = rh.samples, rh.seed
        keys: list[str] = []
        dists: list[Any] = []
        for k, v in _flatten(table, {"uniform", "normal", "clip"}).items():
            fld = f"random.{_q(k)}"
            _check_key(k, file, fld)
            if not isinstance(v, dict):
                raise SweepError("expected a distribution: {uniform = [low, high]} or {normal = [mean, std]}",
                                 file=file, field=fld)
            claim(k, fld)
            keys.append(k)
            dists.append(_validate(M["Dist"], v, file, fld))
        if not keys:
            raise SweepError("draws nothing: add keys such as \"plant.q0\" = {uniform = [[-0.1, 0.1], [-0.1, 0.1]]}",
                             file=file, field="random")
        random_axis = Axis("random", "random", keys, dists=dists)

    templates: dict[str, str] = {}
    variables = [k for k in where if "." not in k]
    used: set[str] = set()
    for k, v in _flatten(data.get("template", {}), set()).items():
        fld = f"template.{_q(k)}"
        _check_key(k, file, fld)
        if "." not in k:
            raise SweepError(f"{k!r} is not a scenario key ([template] sets dotted keys)", file=file, field=fld)
        if not isinstance(v, str):
            raise SweepError("a template is a string with {variable} fields", file=file, field=fld)
        try:
            names = {f for _, f, _, _ in string.Formatter().parse(v) if f is not None}
        except ValueError as err:
            raise SweepError(f"bad template: {err}", file=file, field=fld) from None
        for nm in names:
            if nm not in variables:
                known = f"; variables: {', '.join(variables)}" if variables else \
                    " (define it in [grid], [zip.*] or [random], as a key without a dot)"
                raise SweepError(f"unknown variable {{{nm}}}{known}", file=file, field=fld)
        used |= names
        claim(k, fld)
        templates[k] = v
    for nm in variables:
        if nm not in used:
            raise SweepError(f"the variable {nm!r} is used by no [template] entry (a scenario key has a dot, "
                             "e.g. sim.duration)", file=file, field=where[nm])

    metrics = list(head.metrics) if head.metrics else list(DEFAULT_METRICS)
    sw = Sweep(file=file, name=head.name, description=head.description, base=base, only=list(head.only),
               reference=head.reference, log=head.log, metrics=metrics, fixed=fixed, axes=axes,
               random=random_axis, samples=samples, random_seed=rseed, templates=templates,
               text_hash=text_hash, where=where)
    if sw.n_points > MAX_POINTS:
        raise SweepError(f"makes {sw.n_points} points, more than {MAX_POINTS}", file=file, field="sweep")
    return sw


# ----------------------------------------------------------------------------- draws


def _stream(seed: int, key: str) -> Any:
    """A generator of its own for each random key: seeded by the sweep's seed and the key's name."""
    import numpy as np

    word = int.from_bytes(hashlib.sha256(key.encode("utf-8")).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([seed, word]))


def draws(sw: Sweep) -> dict[str, Any]:
    """key -> array (samples,) or (samples, k) of the random draws (float64)."""
    import numpy as np

    out: dict[str, Any] = {}
    if sw.random is None:
        return out
    for key, d in zip(sw.random.keys, sw.random.dists or []):
        rng = _stream(sw.random_seed, key)
        pairs = np.array(d.pairs(), dtype=np.float64)  # (k, 2)
        if d.kind == "uniform":
            x = pairs[:, 0] + (pairs[:, 1] - pairs[:, 0]) * rng.random((sw.samples, len(pairs)))
        else:
            x = pairs[:, 0] + pairs[:, 1] * rng.standard_normal((sw.samples, len(pairs)))
        if d.clip is not None:
            x = np.clip(x, d.clip[0], d.clip[1])
        out[key] = x if d.vector else x[:, 0]
    return out


# ----------------------------------------------------------------------------- points


@dataclass
class Point:
    """One point of a campaign: its overrides, its validated scenario and its address (hash)."""

    index: int
    sample: int | None
    values: dict[str, Any]  # key -> value set by the axes, draws and templates (variables included)
    overrides: list[str]  # "key=value", applied to the base scenario after the command line's --set
    scenario: Any  # ftclab.sim.scenario.Scenario
    controllers: list[Any]  # ftclab.sim.scenario.ControllerConfig
    resolved_toml: str
    hash: str  # "sha256:<hex>" of resolved_toml, as in a run's manifest

    @property
    def point_id(self) -> str:
        return self.hash.split(":", 1)[-1][:12]

    def columns(self) -> dict[str, Any]:
        """The point's axis values as table columns: lists become one column per element (key.0)."""
        return value_columns(self.values)


def _format_var(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _plain(v: Any) -> Any:
    """numpy scalars/arrays to Python values."""
    if hasattr(v, "tolist"):
        return v.tolist()
    return v


def _blame(err: ScenarioError, sw: Sweep, point: int, values: dict[str, Any], cli: Sequence[str]) -> FtclabError:
    """Point a scenario error (each of them, if it holds several) at the sweep key or --set that caused it."""
    if len(err.errors) > 1:
        return FtclabError.of([_blame_one(e, sw, point, values, cli) for e in err.errors])  # type: ignore[arg-type]
    return _blame_one(err, sw, point, values, cli)


def _blame_one(err: ScenarioError, sw: Sweep, point: int, values: dict[str, Any], cli: Sequence[str]) -> FtclabError:
    fld = err.field or ""
    msg = err.message
    keys = list(sw.fixed) + list(values)
    for key in reversed(keys):
        if fld and (fld == key or fld.startswith(key + ".") or key.startswith(fld + ".")):
            where = sw.where.get(key, key)
            if key in values:
                shown = values[key]
                shown = toml_value(shown) if not isinstance(shown, str) else repr(shown)
                tail = f" (point {point}: {key} = {shown})"
            else:
                tail = f" ({key})"
            return SweepError(f"{msg}{tail}", file=sw.file, field=where)
    for ov in reversed(list(cli)):
        key = ov.partition("=")[0].strip()
        if fld == key or fld.startswith(key + ".") or key.startswith(fld + "."):
            return ScenarioError(f"{msg} (from --set {ov})", file=err.file, field=err.field)
    return err


def base_data(sw: Sweep, cli: Sequence[str] = ()) -> dict[str, Any]:
    """The base scenario's mapping with the command line's --set and the sweep's [set] applied."""
    from ftclab.sim.scenario import parse_scenario, read_toml, set_override

    bfile = str(sw.base)
    data = read_toml(sw.base)
    for ov in cli:
        set_override(data, ov, file=bfile)
    for k, v in sw.fixed.items():
        set_override(data, f"{k}={toml_value(v)}", file=bfile)
    try:
        parse_scenario(copy.deepcopy(data), file=bfile)
    except ScenarioError as err:
        raise _blame(err, sw, -1, {}, cli) from None
    return data


def expand(sw: Sweep, cli: Sequence[str] = ()) -> list[Point]:
    """Every point of the sweep, validated and hashed (see the module docstring for the order)."""
    import itertools

    from ftclab.sim.scenario import parse_scenario, resolved_toml, set_override

    data0 = base_data(sw, cli)
    bfile = str(sw.base)
    d = draws(sw)
    levels = list(itertools.product(*[range(a.size) for a in sw.axes]))
    samples: list[int | None] = list(range(sw.samples)) if sw.random is not None else [None]
    points: list[Point] = []
    fixed = [f"{k}={toml_value(v)}" for k, v in sw.fixed.items()]
    cli = list(cli)
    for lev in levels:
        for s in samples:
            values: dict[str, Any] = {}
            for a, i in zip(sw.axes, lev):
                for k, v in zip(a.keys, a.levels[i]):  # type: ignore[index]
                    values[k] = v
            if s is not None:
                for k, arr in d.items():
                    values[k] = _plain(arr[s])
            for k, tpl in sw.templates.items():
                values[k] = tpl.format_map({n: _format_var(v) for n, v in values.items() if "." not in n})
            overrides = [f"{k}={toml_value(v)}" for k, v in values.items() if "." in k]
            index = len(points)
            data = copy.deepcopy(data0)
            try:
                for ov in overrides:
                    set_override(data, ov, file=bfile)
                sc, ctrls = parse_scenario(data, file=bfile)
            except ScenarioError as err:
                raise _blame(err, sw, index, values, cli) from None
            ctrls = _select(sw, ctrls)
            text = resolved_toml(sc, ctrls)
            digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
            points.append(Point(index, s, values, [*cli, *fixed, *overrides], sc, ctrls, text, f"sha256:{digest}"))
    return points


def _select(sw: Sweep, ctrls: list[Any]) -> list[Any]:
    labels = [c.label for c in ctrls]
    for i, name in enumerate(sw.only):
        if name not in labels:
            raise SweepError(f"no controller {name!r} in the base scenario; its controllers: {', '.join(labels)}",
                             file=sw.file, field=f"sweep.only.{i}")
    if sw.only:
        ctrls = [c for c in ctrls if c.label in set(sw.only)]
    chosen = [c.label for c in ctrls]
    if sw.reference is not None and sw.reference not in chosen:
        raise SweepError(f"{sw.reference!r} is not among the controllers run: {', '.join(chosen)}",
                         file=sw.file, field="sweep.reference")
    return ctrls


def controller_labels(points: list[Point]) -> list[str]:
    return [c.label for c in points[0].controllers] if points else []
