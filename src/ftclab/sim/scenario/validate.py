"""Validation in one pass: the schema, then every check across sections, all errors reported together.

A scenario's errors are found at once, whatever their kind: pydantic's (a type, a range, an unknown
key), the lengths per joint, the URDF, ``[model]``, the controllers' gains, the expressions and the
memory a run would hold. Each check of :data:`CHECKS` states the parts it needs; a part is a
section that passed the schema (``plant``, ``sim``, ...) or the product of an earlier check
(``joints``: the joint count, known once a URDF is read). A check whose parts are not all valid is
skipped, and only it: a bad ``[sim]`` value does not hide a bad gain. docs/scenarios.md lists the
checks from this table (:func:`ftclab.dev.docsgen.validation_section`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pydantic import TypeAdapter, ValidationError

from ftclab.errors import ScenarioError
from ftclab.sim.scenario.controllers import ControllerConfig, controller_errors
from ftclab.sim.scenario.document import Scenario
from ftclab.sim.scenario.faults import (DisturbanceConfig, FaultConfig, disturbance_errors, expressions_of,
                                        fault_errors)
from ftclab.sim.scenario.messages import pydantic_errors
from ftclab.sim.scenario.plant import PlantConfig, UrdfPlant, plant_errors
from ftclab.sim.scenario.realism import (ActuatorConfig, SensorConfig, actuator_errors, actuator_step_errors,
                                         delay_steps, nominal_model, sensor_errors)
from ftclab.sim.scenario.reference import ReferenceConfig, reference_errors
from ftclab.sim.scenario.settings import LawSize, MetricsConfig, SimConfig, buffer_errors, limits_errors, sim_errors

SECTIONS: dict[str, Any] = {
    "sim": SimConfig, "plant": PlantConfig, "actuators": ActuatorConfig, "sensor": SensorConfig,
    "reference": ReferenceConfig, "disturbance": DisturbanceConfig, "faults": list[FaultConfig],
    "metrics": MetricsConfig, "controllers": dict[str, dict[str, Any]], "model": dict[str, Any],
}
"""The sections the checks read, each validated alone when the whole file does not pass the schema."""


@dataclass
class Parts:
    """What the checks have to go on: the sections that passed the schema (by name), and what earlier
    checks found (``joints``: n; ``laws``: the controllers resolved). ``ok`` names the valid parts."""

    file: str | None
    sections: dict[str, Any]
    ok: set[str] = field(default_factory=set)
    n: int = 0
    nominal: Any = None
    scale: float = 1.0
    controllers: list[ControllerConfig] = field(default_factory=list)

    def get(self, name: str) -> Any:
        """A valid section, None when it did not pass the schema."""
        return self.sections[name] if name in self.ok else None


@dataclass(frozen=True)
class Check:
    """One check across sections: it runs when every part of ``needs`` is valid; ``gives`` is the part
    it makes valid when it finds nothing. ``reports``: the fields its errors name; ``doc``: what it refuses."""

    name: str
    needs: tuple[str, ...]
    reports: str
    doc: str
    run: Callable[[Parts], list[ScenarioError]]
    gives: str | None = None


def _joints(p: Parts) -> list[ScenarioError]:
    plant = p.sections["plant"]
    if isinstance(plant, UrdfPlant):
        try:
            plant.load(p.file)
        except ScenarioError as err:
            return list(err.errors)
    p.n = plant.n
    return []


def _model(p: Parts) -> list[ScenarioError]:
    p.nominal, p.scale, errors = nominal_model(p.sections["model"], p.sections["plant"], p.file)
    return errors


def _controllers(p: Parts) -> list[ScenarioError]:
    act = p.get("actuators")
    p.controllers, errors = controller_errors(p.sections["controllers"], p.n if "joints" in p.ok else None,
                                              act.backup if act is not None else None, p.file)
    return errors


def _expressions(p: Parts) -> list[ScenarioError]:
    from ftclab.sim.expr import compile_expressions  # validates every expression now, not at run time

    texts, fields = expressions_of(p.get("disturbance"), p.get("faults"))
    try:
        compile_expressions(texts, p.n, file=p.file, fields=fields)
    except ScenarioError as err:
        return list(err.errors)
    return []


def _memory(p: Parts) -> list[ScenarioError]:
    from ftclab.sim.law import sizes

    sim, sensor, faults, act = p.sections["sim"], p.sections["sensor"], p.sections["faults"], p.sections["actuators"]
    noisy = sensor.noise_q > 0 or sensor.noise_qd > 0
    reading = noisy or sensor.resolution_q > 0 or any(f.kind.startswith("sensor_") for f in faults)
    known = []
    for c in p.controllers:
        try:
            s = sizes(c.spec, p.n, c.params)
        except ValueError:  # a plugin's sizes that do not fit: the run's build says so
            continue
        known.append(LawSize(c.label, s.state, s.out, s.work))
    return buffer_errors(sim, p.n, noisy=noisy, reading=reading, n_faults=len(faults),
                         delay_steps=delay_steps(act, sim.step), laws=known, file=p.file)


CHECKS: tuple[Check, ...] = (
    Check("the plant's joints", ("plant",), "plant.urdf, plant.robot, plant.locked_joints",
          "a urdf plant's URDF is read (docs/robots.md): a file Pinocchio refuses (with its parser's reason); per "
          "link or joint, named: a number that is not finite, a negative mass (or 0 with an inertia), an inertia "
          "with a negative principal moment or whose moments break the triangle inequality, a moving joint's axis "
          "of no direction, a lower limit above the upper, a negative effort or velocity limit, damping or "
          "friction, a joint that moves no inertia (M(q) singular); a locked joint unknown, named twice or not of "
          "one coordinate; a joint left moving that is not revolute or that mimics another", _joints, gives="joints"),
    Check("initial state", ("joints",), "plant.q0, plant.qd0", "one angle and one rate per joint",
          lambda p: plant_errors(p.sections["plant"], p.n, p.file)),
    Check("reference", ("joints", "reference"), "reference.*", "one value per joint in every list",
          lambda p: reference_errors(p.sections["reference"], p.n, p.file)),
    Check("actuators", ("joints", "actuators"), "actuators.*",
          "one value per joint (or one for all), limits > 0, \"urdf\" limits of a urdf plant only (its effort "
          "limits > 0), lag, delay ≥ 0, rate limit > 0", lambda p: actuator_errors(p.sections["actuators"], p.sections["plant"], p.n, p.file)),
    Check("actuators against the step", ("actuators", "sim"), "actuators.time_constant, actuators.delay",
          "a lag of 0 or at least one step; a delay of whole steps, within the run",
          lambda p: actuator_step_errors(p.sections["actuators"], p.sections["sim"], p.file), gives="delay"),
    Check("position limits", ("sim", "plant"), "sim.enforce_position_limits",
          "enforcing position limits needs a urdf plant (its limits)",
          lambda p: limits_errors(p.sections["sim"], p.sections["plant"], p.file)),
    Check("disturbance", ("joints", "disturbance"), "disturbance.kind, disturbance.torque",
          "(40) only on two joints; one torque expression per joint",
          lambda p: disturbance_errors(p.sections["disturbance"], p.n, p.file)),
    Check("fault joints", ("joints", "faults"), "faults.N.joint", "a fault on a joint the plant has",
          lambda p: fault_errors(p.sections["faults"], p.n, p.file)),
    Check("steps", ("sim",), "sim.step, sim.duration, sim.control_period, sim.log_period",
          "at most 1e10 steps in the run and in each period; periods of whole steps",
          lambda p: sim_errors(p.sections["sim"], p.file), gives="steps"),
    Check("encoder resolution", ("sim", "sensor"), "sensor.resolution_q",
          "a resolution fine enough to count in float64: every reading up to the divergence bound (and the sensor "
          "faults' offsets) is at most 2^52 quanta",
          lambda p: sensor_errors(p.sections["sensor"], p.sections["sim"], p.get("faults"), p.file)),
    Check("nominal model", ("joints", "model"), "model.*",
          "keys of the plant's table but model, q0, qd0, valid as the plant's; scale > 0; the same joint count",
          _model),
    Check("controllers", ("controllers",), "controllers.LABEL.*",
          "at least one; a known law (or a plugin's); known gains, each in its range and the law's conditions; "
          "per-joint gains of one value per joint (with valid joints); the backup actuators a law needs (with a "
          "valid [actuators])", _controllers),
    Check("expressions", ("joints",), "disturbance.torque.N, faults.N.expression",
          "arithmetic of numbers, + - * / **, the functions of ftclab.sim.expr and the variables t, q1.., qd1.., "
          "u1.. of the plant's joints, nothing else (those of a valid [disturbance] and valid [[faults]])", _expressions),
    Check("memory", ("joints", "steps", "delay", "sensor", "faults"), "sim.log_period, sensor, actuators.delay",
          "every buffer a run allocates up front (logs, readings, sensor noise, delay line, ...) within 2 GiB; "
          "the controllers' own state and signals counted for those that resolved", _memory),
)
"""The checks after the schema, in the order their errors are reported."""

_ADAPTERS: dict[str, TypeAdapter[Any]] = {}


def _valid_sections(data: dict[str, Any], err: ValidationError) -> tuple[dict[str, Any], set[str]]:
    """The sections of a file that did not pass the schema as a whole: each one that has no error,
    validated alone (a section absent from the file is its default), and their names."""
    bad = {str(e["loc"][0]) for e in err.errors() if e.get("loc")}
    out: dict[str, Any] = {}
    for name, typ in SECTIONS.items():
        if name in bad:
            continue
        if name not in data:
            f = Scenario.model_fields[name]
            if f.is_required():
                continue
            out[name] = f.get_default(call_default_factory=True)
            continue
        adapter = _ADAPTERS.get(name) or _ADAPTERS.setdefault(name, TypeAdapter(typ))
        try:
            out[name] = adapter.validate_python(data[name])
        except ValidationError:  # not expected (no error was at this section), but then it is not valid
            continue
    return out, set(out)


def _plant_union_fix(data: dict[str, Any]) -> None:
    """Make the plant and reference discriminators explicit defaults, as the issue's file shape does."""
    plant = data.get("plant")
    if isinstance(plant, dict) and "model" not in plant:
        plant["model"] = "two_link_tool"


def _deep_copy(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _deep_copy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_deep_copy(v) for v in x]
    return x


def parse_scenario(data: dict[str, Any], file: str | None = None) -> tuple[Scenario, list[ControllerConfig]]:
    """Validate a scenario mapping; returns the model and its resolved controllers.

    Raises one :class:`ScenarioError` carrying every error found (:meth:`ScenarioError.of`): the schema's
    first, then each check's of :data:`CHECKS`, in that order.
    """
    if not isinstance(data, dict):
        raise ScenarioError("a scenario is a TOML table", file=file)
    data = _deep_copy(data)
    _plant_union_fix(data)
    errors: list[ScenarioError] = []
    sc: Scenario | None = None
    try:
        sc = Scenario.model_validate(data)
        sections = {name: getattr(sc, name) for name in SECTIONS}
        ok = set(SECTIONS)
    except ValidationError as err:
        errors += pydantic_errors(err, file, Scenario).errors
        sections, ok = _valid_sections(data, err)
    parts = Parts(file, sections, ok)
    for check in CHECKS:
        if not all(need in parts.ok for need in check.needs):
            continue
        found = check.run(parts)
        errors += found
        if check.gives and not found:
            parts.ok.add(check.gives)
    if errors:
        raise ScenarioError.of(errors)
    assert sc is not None  # no error: the schema passed
    sc._model_plant, sc._model_scale = parts.nominal, parts.scale
    return sc, parts.controllers
