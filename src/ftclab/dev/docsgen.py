"""Generate ``docs/scenarios.md`` from the scenario schema and the controller registry, and
``docs/signals.md`` from the signal table and the laws' signal declarations.

    python -m ftclab.dev.docsgen            # rewrite docs/scenarios.md and docs/signals.md
    python -m ftclab.dev.docsgen --check    # exit 1 if a file is stale (what tests/test_docs.py checks)
    python -m ftclab.dev.docsgen --stdout   # print the text of docs/scenarios.md

Everything in the generated file comes from :mod:`ftclab.sim.scenario` (the pydantic models: each
field's annotation, default, constraints and ``description``; the checks of validation, :data:`ftclab.sim.scenario.CHECKS`) and the built-in laws of :mod:`ftclab.sim.controllers` (each
controller parameter's default, unit, range and source), so the documentation cannot drift from
what the validator accepts. The unit and the source equation of a scenario field are read from
its description, which states them by convention as ``"…, <unit> (<equation>)."``: see
:func:`unit_of` and :func:`sources_of`.
"""

from __future__ import annotations

import math
import re
import sys
import types
import typing
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from ftclab.sim import scenario as S
from ftclab.sim import signals as sg
from ftclab.sim.law import LawSpec, Param
from ftclab.sim.registry import builtins

DOC_PATH = Path(__file__).resolve().parents[3] / "docs" / "scenarios.md"
SIGNALS_DOC_PATH = DOC_PATH.with_name("signals.md")

#: Units a description may state (the ``"…, <unit>"`` convention).
UNITS = ("s", "rad", "rad/s", "rad/s²", "kg", "m", "kg m²", "N m", "N m s", "N m/s", "1/s", "1/s²", "m/s²", "rad s")

#: A skeleton scenario shown in the docs; tests/test_docs.py checks that it validates.
EXAMPLE = '''\
name = "fault"                       # letters, digits, - _ .; used in run ids
description = "Disturbance (40) and actuator faults (41) from t = 1 s"

[sim]
duration = 10.0                      # s
mode = "continuous"                  # or "sampled"

[plant]
model = "two_link_tool"              # Table 1 defaults; or model = "planar"

[reference]
kind = "sinusoid"                    # (39)
offset = [0.33, 0.41]
amplitude = [0.1, 0.1]
omega = [3.0, 3.0]
phase = [0.54, 2.1108]

[disturbance]
kind = "paper_eq40"

[[faults]]
joint = 1
kind = "additive_acceleration"
expression = "15*sin(q1*q2) + 3*cos(qd1*q2) + 0.3*cos(qd2)"
start = 1.0

[[faults]]
joint = 2
kind = "effectiveness"
effectiveness = 0.8
start = 1.0

[controllers.inftsmc]                # the paper's gains by default
[controllers.inftsmc_fast]           # a second INFTSMC with other gains
type = "inftsmc"
zeta = 90
[controllers.ntsmc]
'''


# ----------------------------------------------------------------------------- field descriptions


def _strip_parens(text: str) -> str:
    out, depth = [], 0
    for ch in text:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth = max(depth - 1, 0)
        elif depth == 0:
            out.append(ch)
    return "".join(out)


def _parens(text: str) -> list[str]:
    """Top-level parenthesised groups of a text (their contents)."""
    out, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch == "(":
            if depth == 0:
                start = i + 1
            depth += 1
        elif ch == ")" and depth:
            depth -= 1
            if depth == 0:
                out.append(text[start:i])
    return out


def unit_of(description: str) -> str | None:
    """The unit a description states: a comma-separated segment that is a unit (``"Link 1 mass,
    kg (Table 1)."`` → ``kg``), a parenthesis of units (``"(rad, rad/s)"``), or a unit as the last
    word (``"… the last late_window s."``). None when it states none."""
    for seg in description.split(", ")[1:]:
        seg = _strip_parens(seg).split(";")[0].strip().rstrip(".").strip()
        if seg in UNITS:
            return seg
    for group in _parens(description):
        parts = [p.strip() for p in group.split(",")]
        if parts and all(p in UNITS for p in parts):
            return ", ".join(parts)
    words = _strip_parens(description).strip().rstrip(".").split()
    if words and words[-1] in UNITS and len(words) > 1:
        return words[-1]
    return None


# A section of docs/paper.md is cited as "docs/paper.md, § Errata, 2" or "docs/paper.md, § Plant (Table 1)".
_SOURCE_RE = re.compile(
    r"\((\d+)\)|Table \d+|docs/paper\.md(?:, § [A-Z][A-Za-z ]*[a-z](?: \(Table \d+\))?(?:, \d+)?)?"
)


def sources_of(description: str) -> list[str]:
    """Equation numbers ``(39)``, tables ``Table 1`` and ``docs/paper.md`` sections cited by a description, in order."""
    out: list[str] = []
    for m in _SOURCE_RE.finditer(description):
        if m.group(0) not in out:
            out.append(m.group(0))
    return out


def _type_text(ann: Any) -> str:
    origin = typing.get_origin(ann)
    args = typing.get_args(ann)
    if ann is type(None):
        return "none"
    if origin is typing.Literal:
        return " \\| ".join(f'`"{a}"`' if isinstance(a, str) else f"`{a}`" for a in args)
    if origin is typing.Union or origin is types.UnionType:
        return " or ".join(_type_text(a) for a in args)
    if origin in (list, tuple):
        return f"list of {_type_text(args[0])}" if args else "list"
    if origin is dict:
        return "table"
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return "table"
    names = {float: "number", int: "integer", str: "string", bool: "boolean"}
    if ann in names:
        return names[ann]
    return str(ann)


def _num(x: float) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.6g}"


def _value(v: Any) -> str:
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "`true`" if v else "`false`"
    if isinstance(v, str):
        return f'`"{v}"`' if v else '`""`'
    if isinstance(v, (int, float)):
        return f"`{_num(v)}`"
    if isinstance(v, list):
        return "`[" + ", ".join(_num(x) if isinstance(x, (int, float)) else repr(x) for x in v) + "]`"
    return f"`{v}`"


def _default(field: Any) -> str:
    if field.default_factory is not None:
        try:
            v = field.default_factory()
        except TypeError:
            return "—"
        if isinstance(v, BaseModel):
            return "(table defaults)"
        return _value(v)
    if field.default is PydanticUndefined:
        return "**required**"
    return _value(field.default)


def _range(field: Any) -> str:
    lo, hi, lo_open, hi_open = None, None, False, False
    for m in field.metadata:
        name = type(m).__name__
        if name == "Gt":
            lo, lo_open = m.gt, True
        elif name == "Ge":
            lo, lo_open = m.ge, False
        elif name == "Lt":
            hi, hi_open = m.lt, True
        elif name == "Le":
            hi, hi_open = m.le, False
    if lo is None and hi is None:
        return "—"
    left = ("(" if lo_open else "[") + (_num(lo) if lo is not None else "-inf")
    right = (_num(hi) if hi is not None else "inf") + ("]" if hi is not None and not hi_open else ")")
    if lo is None:
        left = "(-inf"
    return f"{left}, {right}"


def _numeric(ann: Any) -> bool:
    args = typing.get_args(ann)
    if ann in (float, int):
        return True
    return any(_numeric(a) for a in args) if args and typing.get_origin(ann) is not typing.Literal else False


def _stringy(ann: Any) -> bool:
    """A free string (or list of strings), e.g. an expression in N m; not a Literal choice."""
    if ann is str:
        return True
    if typing.get_origin(ann) is typing.Literal:
        return False
    return any(_stringy(a) for a in typing.get_args(ann))


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _is_section(ann: Any) -> bool:
    """A field documented in its own section: a table, a list of tables, a union of tables, a mapping."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return True
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is dict:
        return True
    if origin in (list, typing.Union, types.UnionType) and args:
        return all(isinstance(a, type) and issubclass(a, BaseModel) for a in args)
    return False


def field_rows(model: type[BaseModel], prefix: str, discriminator: str | None = None) -> list[str]:
    """The rows of one model's table: key, type, default, range, unit, source, description."""
    rows = []
    for name, f in model.model_fields.items():
        ann = f.annotation
        if _is_section(ann):
            continue
        desc = f.description or ""
        if name == discriminator and not desc:
            desc = f"Selects this {prefix.rstrip('.')} variant."
        unit = unit_of(desc) if (_numeric(ann) or _stringy(ann)) else None
        src = ", ".join(sources_of(desc)) or "—"
        rows.append("| " + " | ".join([f"`{prefix}{name}`", _type_text(ann), _default(f), _range(f), unit or "—",
                                       _cell(src), _cell(desc)]) + " |")
    return rows


HEAD = ("| key | type | default | range | unit | source | description |",
        "| --- | --- | --- | --- | --- | --- | --- |")


def _table(model: type[BaseModel], prefix: str, discriminator: str | None = None) -> list[str]:
    return [*HEAD, *field_rows(model, prefix, discriminator)]


# ----------------------------------------------------------------------------- controllers


def param_row(p: Param) -> str:
    default = ("`true`" if p.default else "`false`") if p.boolean else f"`{_num(float(p.default))}`"
    if p.per_joint:
        default += " (or one per joint)"
    return "| " + " | ".join([f"`{p.name}`", default, p.unit or "—", _cell(p.range_text()), _cell(p.source or "—"),
                              _cell(p.doc)]) + " |"


def controller_section(spec: LawSpec) -> list[str]:
    lines = [f"### `{spec.name}`", "", spec.summary, ""]
    extra = []
    if spec.signal_names:
        extra.append("logs " + ", ".join(f"`{s}`" for s in spec.signal_names))
    if spec.needs_backup:
        extra.append("needs `actuators.backup = true`")
    for a, op, b in spec.checks:
        extra.append(f"requires `{a}` {op} `{b}`")
    if extra:
        lines += ["Also: " + "; ".join(extra) + ".", ""]
    if not spec.params:
        return lines + ["No parameters.", ""]
    lines += ["| parameter | default | unit | range | source | meaning |", "| --- | --- | --- | --- | --- | --- |"]
    lines += [param_row(p) for p in spec.params]
    return lines + [""]


# ----------------------------------------------------------------------------- the document


def _first_line(doc: str | None) -> str:
    return (doc or "").strip().splitlines()[0] if doc else ""


def generate() -> str:
    """The text of docs/scenarios.md."""
    sc = S.Scenario.model_fields
    out: list[str] = [
        "# Scenario files",
        "",
        "<!-- GENERATED by `python -m ftclab.dev.docsgen` from src/ftclab/sim/scenario/ and src/ftclab/sim/controllers/."
        " Do not edit: tests/test_docs.py fails when this file is stale. -->",
        "",
        "A scenario is one TOML file: the simulation settings, the plant, the reference, the disturbance, the "
        "faults, the metrics and the controllers to compare. Every key below is validated (unknown keys are "
        "errors that name the file and the dotted field, with the closest valid key); a value outside its range "
        "is an error naming the range and, for controller gains, the source equation. Equation numbers refer to "
        "Li, Yang, Chen, Lai (2022); where ftclab reads the paper differently from its text, `docs/paper.md` "
        "says so.",
        "",
        "```toml",
        EXAMPLE.rstrip("\n"),
        "```",
        "",
        "`ftclab validate FILE` checks a file without running it and reports every error, one line each (the first "
        "10, then how many more), of every kind in one pass: the schema's and every check across sections (lengths "
        "per joint, the URDF, controller gains, expressions, memory; a check that needs a section the schema refused "
        "is skipped, and only it: [Validation errors](#validation-errors)). `--set KEY=VALUE` (on `ftclab run`) overrides "
        "any key with a TOML value, validated like the file: `--set sim.duration=2`, "
        "`--set controllers.inftsmc.zeta=90`, `--set faults.0.start=2` (lists of tables are indexed from 0); "
        "a bare word is a string. The run stores the fully resolved scenario (every default written out) as "
        "`scenario.toml`.",
        "",
        S.INPUT_LIMITS_DOC,
        "",
        "Columns: *range* is the interval the validator accepts (`(` open, `[` closed); *unit* and *source* are "
        "those stated in the field's description; list values have one entry per joint unless said otherwise.",
        "",
        "## Top level",
        "",
        *_table(S.Scenario, ""),
        "",
        "Tables: " + ", ".join(f"`[{k}]`" if k != "faults" else "`[[faults]]`" for k, f in sc.items()
                               if _is_section(f.annotation)).replace("[controllers]", "[controllers.LABEL]")
        + " (below); all but `[plant]`, `[reference]` and `[controllers.LABEL]` may be omitted.",
        "",
    ]
    sections = [("sim", S.SimConfig, "[sim]"), ("actuators", S.ActuatorConfig, "[actuators]"),
                ("sensor", S.SensorConfig, "[sensor]"), ("disturbance", S.DisturbanceConfig, "[disturbance]"),
                ("metrics", S.MetricsConfig, "[metrics]")]
    order = list(sc)
    blocks: dict[str, list[str]] = {}
    for key, model, head in sections:
        doc = _first_line(model.__doc__)
        blocks[key] = [f"## `{head}`", "", *([doc, ""] if doc else []), *_table(model, f"{key}."), ""]
    for key in ("plant", "reference"):
        variants = typing.get_args(typing.get_args(sc[key].annotation)[0]) or typing.get_args(sc[key].annotation)
        lines = [f"## `[{key}]`", ""]
        disc = "model" if key == "plant" else "kind"
        names = []
        for v in variants:
            tag = typing.get_args(v.model_fields[disc].annotation)[0]
            names.append(f'`{disc} = "{tag}"`')
        lines.append(f"One of {', '.join(names)}, selected by `{key}.{disc}`"
                     + (' (default `"two_link_tool"` when `model` is omitted).' if key == "plant" else "."))
        lines.append("")
        for v in variants:
            tag = typing.get_args(v.model_fields[disc].annotation)[0]
            lines += [f'### `{disc} = "{tag}"`', ""]
            doc = _first_line(v.__doc__)
            if doc:
                lines += [doc, ""]
            lines += [*_table(v, f"{key}.", disc), ""]
        blocks[key] = lines
    blocks["faults"] = ["## `[[faults]]`", "",
                        "An array of tables, one per fault, applied from `start` (abrupt: the step of (3); incipient: "
                        "1 − exp(−rate (t − start))) until `end`. Each kind needs its own key: `expression` for "
                        "`additive_acceleration`, `effectiveness` for `effectiveness`, `torque` for `bias`, `bias` "
                        "for `sensor_bias`, `drift` for `sensor_drift`. The three sensor kinds change what the "
                        "controllers read, never the plant; a run with any of them, or with sensor noise or "
                        "quantisation, also logs the reading as `q_meas`, `q_dot_meas`.", "",
                        *_table(S.FaultConfig, "faults.N."), ""]
    ctrl = ["## `[controllers.LABEL]`", "",
            (sc["controllers"].description or "").rstrip(".") + ". Each table runs one controller in the same "
            "run, on the same plant, faults and noise; the label (letters, digits, `-`, `_`) names it in the logs "
            "and the metrics. Every parameter may be omitted (its default applies).", "",
            "| key | type | default | description |", "| --- | --- | --- | --- |",
            "| `controllers.LABEL.type` | " + " \\| ".join(f'`"{n}"`' for n in builtins())
            + " | the label | the control law (or a plugin's: docs/controllers.md); its parameters are the keys "
            "of its table below |", ""]
    for spec in builtins().values():
        ctrl += controller_section(spec)
    blocks["controllers"] = ctrl
    blocks["model"] = ["## `[model]`", "", (sc["model"].description or ""), "",
                       "| key | type | default | description |", "| --- | --- | --- | --- |",
                       "| `model.KEY` | as `plant.KEY` | the plant's | any key of the plant's table above but `model`, "
                       "`q0`, `qd0`: the value the controllers' M(q) and C(q, q̇)q̇ + G(q) use |",
                       "| `model.scale` | number > 0 | `1` | every mass and inertia of the model × scale (M, C q̇ and G "
                       "scale by it; a urdf arm's joint damping does not) |", ""]
    for key in order:
        if key in blocks:
            out += blocks[key]
    out += validation_section()
    return "\n".join(out).rstrip("\n") + "\n"


# ----------------------------------------------------------------------------- docs/signals.md

_SOURCES = {"clock": "the log's clock", "kernel": "the kernel's log", "reading": "the controller's reading",
            "faults": "the fault flags"}
_HEAD = ["| signal | symbol | per step | unit | from | meaning |", "| --- | --- | --- | --- | --- | --- |"]


def _signal_row(s: sg.Signal, source: str) -> str:
    return "| " + " | ".join([f"`{s.name}`", _cell(s.symbol or "—"), s.shape or "—", _cell(s.unit or "—"), source,
                              _cell(s.meaning or "—")]) + " |"


def generate_signals() -> str:
    """The text of docs/signals.md: every signal a run logs, from ftclab.sim.signals and the built-in laws."""
    out = [
        "# Logged signals",
        "",
        "<!-- GENERATED by `python -m ftclab.dev.docsgen` from src/ftclab/sim/signals.py and src/ftclab/sim/controllers/."
        " Do not edit: tests/test_docs.py fails when this file is stale. -->",
        "",
        "Every signal of a run's `signals.mcap`, as `Run.signals(label)` returns it (name → array of one row per "
        "logged step). Each is declared once, in `ftclab.sim.signals` (the signals of every run) or beside its "
        "law (`@controller(signals=..., state_signals=...)`, keyed by a `Signal` that gives its unit and meaning); "
        "the logger, the reader, replay, compare, the exports, the metrics and these tables take it from there. "
        "Columns per step: n joints, m faults.",
        "",
        "## Every run",
        "",
        "In log order; a law's own signals come between the reading and `u`. The reading (`q_meas`, `q_dot_meas`) "
        "is logged only when it differs from the truth.",
        "",
        *_HEAD,
    ]
    for s in sg.CORE:
        out.append(_signal_row(s, _SOURCES[s.source]))
        if s is sg.Q_DOT_MEAS:
            out.append("| *the law's own* | | | | the law | below |")
    out += ["", "## The laws' own signals", "",
            "*from*: the law's `out` (`signals=`) or a part of its state z (`state_signals=`). `theta1`, `theta2`, "
            "`lambda_hat` and `rho_hat` have fields of their own in the message `ftclab.Step` (docs/mcap.md); every "
            "other law signal is an extra field of its channel's schema.", ""]
    for spec in builtins().values():
        if not spec.signal_records:
            continue
        outs = {name for name, _ in spec.signals}
        out += [f"### `{spec.name}`", "", *_HEAD]
        out += [_signal_row(r, "out" if r.name in outs else "state z") for r in spec.signal_records]
        out.append("")
    return "\n".join(out).rstrip("\n") + "\n"


#: Each generated file and the function that writes its text.
GENERATED = ((DOC_PATH, generate), (SIGNALS_DOC_PATH, generate_signals))


def validation_section() -> list[str]:
    """The checks of validation, from :data:`ftclab.sim.scenario.CHECKS`: what each refuses and what it needs."""
    lines = ["## Validation errors", "",
             "`ftclab validate`, `ftclab run` (before anything is stored), `ftclab sweep` (for every point) and "
             "`ftclab.load_scenario` validate a scenario in one pass and report every error found, one line each "
             "(`FILE: FIELD: what is wrong`; the CLI prefixes `error: ` and exits with code 2; after 10 lines, "
             "`FILE: and N more errors`). First the schema: a value of the wrong type or outside its range (the "
             "*range* column above), an unknown key (with the closest valid ones), a missing key, a value a table's "
             "own rule refuses (a fault kind without its key, ...). Then each check below, in this order; a check "
             "runs when every part it needs is valid: a section that passed the schema, or what a check before it "
             "gives (*joints*: the joint count, once the plant and its URDF are read; *steps*: the run's steps and "
             "periods; *delay*: the actuators' delay in whole steps).", "",
             "| check | needs | gives | reports | refuses |", "| --- | --- | --- | --- | --- |"]
    for c in S.CHECKS:
        lines.append("| " + " | ".join([c.name, ", ".join(f"`{x}`" for x in c.needs), f"`{c.gives}`" if c.gives else "—",
                                        _cell(", ".join(f"`{x.strip()}`" for x in c.reports.split(","))), _cell(c.doc)])
                     + " |")
    return lines + ["", "For example, the skeleton at the top of this page with a duration of -1 s, a gain out of its "
                    "range and a misspelt key:", "", "```", *_example_errors(), "```", ""]


#: Three independent mistakes in EXAMPLE: a [sim] value, a controller gain, an unknown key.
EXAMPLE_MISTAKES = (("duration = 10.0 ", "duration = -1.0 "), ("zeta = 90", "zeta = -90"),
                    ('mode = "continuous"', 'mode = "continuous"\nsteps = 3'))


def _example_errors() -> list[str]:
    """The lines ``ftclab validate fault.toml`` prints for EXAMPLE with EXAMPLE_MISTAKES made."""
    import tomllib

    from ftclab.errors import ScenarioError

    text = EXAMPLE
    for old, new in EXAMPLE_MISTAKES:
        text = text.replace(old, new, 1)
    try:
        S.parse_scenario(tomllib.loads(text), file="fault.toml")
    except ScenarioError as err:
        return [f"error: {line}" for line in err.lines()]
    raise AssertionError("the example's mistakes are not errors")


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if "--stdout" in args:
        sys.stdout.write(generate())
        return 0
    stale = 0
    for path, make in GENERATED:
        text = make()
        current = path.read_text(encoding="utf-8") if path.exists() else None
        if current == text:
            continue
        if "--check" in args:
            sys.stderr.write(f"{path} is stale: run python -m ftclab.dev.docsgen\n")
            stale = 1
        else:
            path.write_text(text, encoding="utf-8")
            sys.stderr.write(f"wrote {path}\n")
    return stale


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
