"""The controllers to compare: each ``[controllers.LABEL]`` table resolved against the registry of laws
into a :class:`ControllerConfig` (its law and every parameter's value), and every gain checked
against its range and the law's own conditions.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel

from ftclab.errors import ScenarioError
from ftclab.sim.law import LawSpec
from ftclab.sim.registry import how_to_load, laws
from ftclab.sim.scenario.table import close_names


class ControllerConfig(BaseModel):
    """A resolved controller table: its label, its law and every parameter's value."""

    label: str
    type: str
    params: dict[str, float | bool | list[float]]

    @property
    def spec(self) -> LawSpec:
        return laws()[self.type]


def resolve_controllers(sc: Any, file: str | None) -> list[ControllerConfig]:
    """Validate every controller table of a scenario against the registry and fill in defaults.

    Raises one :class:`ScenarioError` carrying every problem found (see :meth:`ScenarioError.of`).
    """
    ctrls, errors = controller_errors(sc.controllers, sc.plant.n, sc.actuators.backup, file)
    if errors:
        raise ScenarioError.of(errors)
    return ctrls


def controller_errors(tables: dict[str, Any], n: int | None, backup: bool | None,
                      file: str | None) -> tuple[list[ControllerConfig], list[ScenarioError]]:
    """The controller tables resolved (those that are valid) and the errors of the others, every one found.

    n: the plant's joints, None when the plant is invalid (per-joint lengths go unchecked); backup:
    actuators.backup, None when [actuators] is invalid (a law's need of the backup goes unchecked).
    """
    if not tables:
        return [], [ScenarioError("no controllers: add at least one [controllers.NAME] table", file=file,
                                  field="controllers")]
    out = []
    errors: list[ScenarioError] = []
    for label, table in tables.items():
        found = _controller_errors(label, table, n, backup, file)
        if isinstance(found, ControllerConfig):
            out.append(found)
        else:
            errors += found
    return out, errors


def _controller_errors(
    label: str, table: Any, n: int | None, backup: bool | None, file: str | None
) -> ControllerConfig | list[ScenarioError]:
    """One controller table resolved, or its errors (all of them, as far as they are independent)."""
    if not isinstance(table, dict):
        return [ScenarioError("must be a table of gains", file=file, field=f"controllers.{label}")]
    if not label or not all(c.isalnum() or c in "-_" for c in label):
        return [ScenarioError("a controller label uses only letters, digits, '-', '_'", file=file,
                              field=f"controllers.{label}")]
    ctype = table.get("type", label)
    known = laws()
    if not isinstance(ctype, str) or ctype not in known:
        return [ScenarioError(
            f"unknown controller {ctype!r}{close_names(str(ctype), list(known))}; "
            f"known: {', '.join(sorted(known))}; {how_to_load()}",
            file=file,
            field=f"controllers.{label}.type" if "type" in table else f"controllers.{label}",
        )]
    spec = known[ctype]
    errors: list[ScenarioError] = []
    for key in table:
        if key != "type" and key not in spec.param_names:
            errors.append(ScenarioError(
                f"unknown parameter {key!r} for {ctype}{close_names(key, list(spec.param_names))}; "
                f"valid: {', '.join(spec.param_names) or '(none)'}",
                file=file,
                field=f"controllers.{label}.{key}",
            ))
    params: dict[str, float | bool | list[float]] = {}
    for p in spec.params:
        fld = f"controllers.{label}.{p.name}"
        value = table.get(p.name, p.default)
        if p.boolean:
            if not isinstance(value, bool):
                errors.append(ScenarioError(f"must be true or false, got {value!r}", file=file, field=fld))
            else:
                params[p.name] = value
            continue
        if p.per_joint and isinstance(value, list):
            if n is not None and len(value) != n:
                errors.append(ScenarioError(f"needs one value per joint ({n}), got {len(value)}", file=file,
                                            field=fld))
                continue
            items = [(f"{fld}.{i}", v) for i, v in enumerate(value)]
        else:
            items = [(fld, value)]
        good: list[float] = []
        for where, v in items:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                kind = "a number or one number per joint" if p.per_joint else "a number"
                errors.append(ScenarioError(f"must be {kind}, got {v!r}", file=file, field=where))
                continue
            v = float(v)
            if not p.contains(v):
                eq = f"; source: {p.source}" if p.source else ""
                errors.append(ScenarioError(
                    f"{p.name} = {v:g} is outside its valid range {p.range_text()}{eq}", file=file, field=where
                ))
                continue
            good.append(v)
        if len(good) == len(items):
            params[p.name] = good if len(items) > 1 or isinstance(value, list) else good[0]
    for a, op, b in spec.checks:
        va, vb = params.get(a), params.get(b)
        if isinstance(va, float) and isinstance(vb, float) and not (va > vb if op == ">" else va < vb):
            errors.append(ScenarioError(
                f"{a} = {params[a]:g} must be {op} {b} = {params[b]:g}", file=file, field=f"controllers.{label}.{a}"
            ))
    if spec.needs_backup and backup is False:
        errors.append(ScenarioError(
            f"{ctype} needs the backup actuators (actuators.backup = true)", file=file, field=f"controllers.{label}"
        ))
    return errors or ControllerConfig(label=label, type=ctype, params=params)
