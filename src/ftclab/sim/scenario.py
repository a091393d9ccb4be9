"""Scenario files: the pydantic schema, loading from TOML, dotted overrides and resolution.

This is the only place where pydantic is used. Everything a scenario can say is declared here with
its unit, range, default and source equation (the ``description`` of each field), so the docs can
be generated from the models. Errors become :class:`ftclab.errors.ScenarioError` naming the file
and the dotted field; validation reports every error it finds, not just the first.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from ftclab.errors import ScenarioError
from ftclab.sim.law import LawSpec
from ftclab.sim.registry import how_to_load, laws
from ftclab.sim.tomlinput import (  # noqa: F401 - the limits and the scan are also this module's API
    MAX_DEPTH, MAX_FILE_BYTES, NotRegular, TomlLimit, TooLarge, data_too_deep, loads, read_regular, toml_limit_error)


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=False, validate_assignment=False, allow_inf_nan=False)


FloatList = list[float]


class SimConfig(Strict):
    duration: float = Field(10.0, gt=0, le=1e5, description="Simulated time, s.")
    mode: Literal["continuous", "sampled"] = Field(
        "continuous",
        description="continuous: the controller is evaluated at every RK4 stage and its states "
        "(σ1, Λ̂, ρ̂) are integrated with the plant, like the paper's simulation; sampled: a digital "
        "controller runs every control_period, its torque held (ZOH) and its states advanced by Euler.",
    )
    step: float = Field(1e-4, gt=0, le=0.1, description="RK4 step of the plant, s; duration / step is at most "
                        "1e10 steps (the paper's 10 s run is 1e5).")
    control_period: float = Field(1e-3, gt=0, description="Sampled mode: controller period, s (a multiple of step).")
    log_period: float = Field(1e-3, gt=0, description="Signals are recorded at this period, s (a multiple of step); the torques u and tau as their means over it.")
    seed: int = Field(0, ge=0, description="Seed of every random draw of the run (sensor noise).")
    divergence_bound: float = Field(
        1e6, gt=0, description="A run whose |q| or |q̇| exceeds this (rad, rad/s) stops as diverged."
    )
    enforce_position_limits: bool = Field(
        False, description="A urdf plant: a run that leaves the URDF's position limits stops there with status "
        "`limit` (off: it goes on, and the metrics report when, which joint and by how much; docs/robots.md).",
    )


class TwoLinkToolPlant(Strict):
    """The paper's two-link arm holding a tool (Table 1)."""

    model: Literal["two_link_tool"]
    m1: float = Field(1.0, gt=0, description="Link 1 mass, kg (Table 1).")
    l1: float = Field(1.0, gt=0, description="Link 1 length, m (Table 1).")
    lc1: float = Field(0.5, ge=0, description="Link 1 centre of mass from joint 1, m (Table 1).")
    I1: float = Field(1 / 12, ge=0, description="Link 1 inertia about its centre of mass, kg m² (Table 1).")
    me: float = Field(3.0, gt=0, description="Tool (link 2) mass, kg (Table 1).")
    lce: float = Field(1.0, ge=0, description="Tool centre of mass from joint 2, m (Table 1).")
    Ie: float = Field(2 / 5, ge=0, description="Tool inertia about its centre of mass, kg m² (Table 1).")
    de: float = Field(0.0, description="Tool centre-of-mass angle δ_e, rad (Table 1).")
    gravity: Literal["paper", "rigid_body"] = Field(
        "paper",
        description="paper: e1 = -7/12 as printed in Table 1; rigid_body: e1 = m1 l1 lc1 - I1 - m1 lc1² "
        "(+1/6 with Table 1), the gravity of the rigid arm (docs/paper.md, § Plant (Table 1)).",
    )
    e1: float | None = Field(None, description="Overrides e1 of G(q) (Table 1); default set by gravity.")
    e2: float | None = Field(None, description="Overrides e2 = g / l1, 1/s² (Table 1: 9.81).")
    g: float = Field(9.81, ge=0, description="Gravity, m/s², used for e2 = g / l1.")
    tool_length: float = Field(1.0, gt=0, description="Drawn length of the tool, m (kinematics only).")
    q0: FloatList = Field(default_factory=lambda: [0.0, 0.0], description="Initial joint angles, rad.")
    qd0: FloatList = Field(default_factory=lambda: [0.0, 0.0], description="Initial joint rates, rad/s.")

    @property
    def n(self) -> int:
        return 2


class PlanarPlant(Strict):
    """An n-link planar arm (revolute joints, relative angles, q from +x, gravity along -y)."""

    model: Literal["planar"]
    masses: FloatList = Field(description="Link masses, kg (n ≥ 1 entries, each > 0).")
    lengths: FloatList = Field(description="Link lengths, m (> 0).")
    com: FloatList = Field(description="Centre of mass of each link from its joint, along the link, m.")
    inertias: FloatList = Field(description="Link inertias about their centres of mass, kg m² (≥ 0).")
    g: float = Field(9.81, ge=0, description="Gravity along -y, m/s².")
    q0: FloatList | None = Field(None, description="Initial joint angles, rad (default zeros).")
    qd0: FloatList | None = Field(None, description="Initial joint rates, rad/s (default zeros).")

    @model_validator(mode="after")
    def _shapes(self) -> "PlanarPlant":
        n = len(self.masses)
        if n < 1:
            raise ValueError("masses: a planar arm needs at least one link")
        for name in ("lengths", "com", "inertias"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} entries, masses has {n}")
        if any(m <= 0 for m in self.masses) or any(v <= 0 for v in self.lengths):
            raise ValueError("masses and lengths must be > 0")
        if any(v < 0 for v in self.inertias) or any(v < 0 for v in self.com):
            raise ValueError("com and inertias must be ≥ 0")
        if self.q0 is None:
            self.q0 = [0.0] * n
        if self.qd0 is None:
            self.qd0 = [0.0] * n
        return self

    @property
    def n(self) -> int:
        return len(self.masses)


class PayloadConfig(Strict):
    mass: float = Field(gt=0, le=1e4, description="Payload mass, kg, a point mass on the last moving link.")
    com: FloatList = Field(default_factory=lambda: [0.0, 0.0, 0.0],
                           description="Its position in the last moving joint's URDF frame, m (3 entries).")

    @field_validator("com")
    @classmethod
    def _com(cls, v: list[float]) -> list[float]:
        if len(v) != 3:
            raise ValueError(f"com has {len(v)} entries, a position has 3")
        return v


class UrdfPlant(Strict):
    """A 3D arm of revolute joints read from URDF by Pinocchio (the extra `ftclab[robots]`; docs/robots.md)."""

    model: Literal["urdf"]
    robot: str | None = Field(None, description="A shipped arm by name (`ftclab robots`: panda, ur5, ...); or urdf.")
    urdf: str | None = Field(None, description="A URDF file, relative to the scenario file (stored resolved to an "
                             "absolute path); or robot.")
    q0: FloatList | None = Field(None, description="Initial joint angles, rad, one per moving joint (default zeros).")
    qd0: FloatList | None = Field(None, description="Initial joint rates, rad/s (default zeros).")
    g: float = Field(9.81, ge=0, description="Gravity along the URDF's -z, m/s².")
    locked_joints: list[str] | None = Field(
        None, description="Joints held fixed (at 0, or the limit nearest 0); default: the prismatic joints with no "
        "moving joint after them (a gripper's fingers, at their lower limit). Every other joint must be revolute.")
    joint_damping: bool = Field(True, description="The URDF's <dynamics damping> acts as viscous friction τ_f = -d q̇.")
    payload: PayloadConfig | None = Field(None, description="A point mass on the last moving link: {mass, com}.")
    _arm: Any = PrivateAttr(None)

    @model_validator(mode="after")
    def _source(self) -> "UrdfPlant":
        if (self.robot is None) == (self.urdf is None):
            raise ValueError("give exactly one of robot (a shipped arm) and urdf (a file)")
        return self

    def load(self, file: str | None) -> None:
        """Read the URDF (once): joint count, limits and the rigid-body arrays; ScenarioError otherwise.

        A relative ``urdf`` is resolved against the scenario file's folder and kept absolute, so the
        resolved scenario of a run names the file it used.
        """
        from ftclab.sim.urdf import load_arm

        base = Path(file).resolve().parent if file else Path.cwd()
        if self.urdf is not None and not Path(self.urdf).is_absolute():
            self.urdf = str((base / self.urdf).resolve())
        pay = self.payload
        self._arm = load_arm(robot=self.robot, urdf=self.urdf, g=self.g, locked_joints=self.locked_joints,
                             joint_damping=self.joint_damping, payload_mass=pay.mass if pay else 0.0,
                             payload_com=tuple(pay.com) if pay else (0.0, 0.0, 0.0), file=file)
        n = self._arm.n
        if self.q0 is None:
            self.q0 = [0.0] * n
        if self.qd0 is None:
            self.qd0 = [0.0] * n

    @property
    def arm(self) -> Any:
        """The :class:`ftclab.sim.urdf.UrdfArm` read by :meth:`load`."""
        if self._arm is None:
            self.load(None)
        return self._arm

    @property
    def n(self) -> int:
        return self.arm.n


PlantConfig = Annotated[Union[TwoLinkToolPlant, PlanarPlant, UrdfPlant], Field(discriminator="model")]


class ActuatorConfig(Strict):
    torque_limit: FloatList | Literal["urdf"] | None = Field(
        None, description="Per-joint limit of the primary actuators, N m (> 0); \"urdf\": the URDF's effort limits "
        "(a urdf plant); none by default.")
    backup: bool = Field(True, description="A backup actuator per joint delivers the redundant controller's u_b (33).")
    backup_limit: FloatList | None = Field(None, description="Per-joint limit of the backup actuators, N m (> 0).")
    time_constant: float | FloatList | None = Field(
        None, description="First-order lag T of the primary actuators, τ̇_a = (u - τ_a) / T from τ_a = 0 (0: no lag); "
        "one value or one per joint, s.")
    rate_limit: float | FloatList | None = Field(
        None, description="Most |τ̇_a| of the primary actuators (> 0; without a time_constant they follow the "
        "command with a lag of one step while the limit does not bind); one value or one per joint, N m/s.")
    delay: float | FloatList | None = Field(
        None, description="Transport delay of the primary actuators' command (a whole multiple of sim.step; the "
        "command before t = delay is 0); one value or one per joint, s.")


class SensorConfig(Strict):
    noise_q: float = Field(0.0, ge=0, description="Std. dev. of white noise on measured q, rad (seeded by sim.seed).")
    noise_qd: float = Field(0.0, ge=0, description="Std. dev. of white noise on measured q̇, rad/s.")
    resolution_q: float = Field(0.0, ge=0, description="Encoder quantisation: the position reading is the nearest "
                                "multiple of this (2π / counts per revolution; 0: none), rad.")


class SinusoidReference(Strict):
    kind: Literal["sinusoid"]
    offset: FloatList = Field(description="q_d,i = offset_i + amplitude_i sin(omega_i t + phase_i): offset, rad (39).")
    amplitude: FloatList = Field(description="Amplitude, rad (39).")
    omega: FloatList = Field(description="Angular frequency, rad/s (39).")
    phase: FloatList = Field(description="Phase, rad; the paper's cos(0.54 + 3t) is phase 0.54 + π/2 (39).")


class SetpointReference(Strict):
    kind: Literal["setpoint"]
    position: FloatList = Field(description="Constant desired joint angles, rad.")


ReferenceConfig = Annotated[Union[SinusoidReference, SetpointReference], Field(discriminator="kind")]


class DisturbanceConfig(Strict):
    kind: Literal["none", "paper_eq40", "expression"] = Field(
        "none",
        description="paper_eq40: F(q̇) + τ_d of (40), entering as Δ = M⁻¹(-F - τ_d); expression: torque "
        "expressions, one per joint, N m.",
    )
    torque: list[str] | None = Field(None, description="kind = expression: F + τ_d per joint, N m.")

    @model_validator(mode="after")
    def _torque(self) -> "DisturbanceConfig":
        if self.kind == "expression" and not self.torque:
            raise ValueError("kind = 'expression' needs torque = [...] (one expression per joint)")
        if self.kind != "expression" and self.torque is not None:
            raise ValueError("torque is only valid with kind = 'expression'")
        return self


class FaultConfig(Strict):
    joint: int = Field(ge=1, description="Faulty joint, numbered from 1 as in the paper.")
    kind: Literal["additive_acceleration", "effectiveness", "bias", "sensor_bias", "sensor_drift", "sensor_stuck"] = Field(
        description="additive_acceleration: φ added to q̈ (1); effectiveness: the primary actuator "
        "delivers ρ u (31); bias: a constant torque added to the actuator output, N m; sensor_bias: the joint's "
        "position reading is off by bias; sensor_drift: off by drift (t - start); sensor_stuck: the position "
        "reading freezes at its value at onset (and the velocity reading reads 0)."
    )
    expression: str | None = Field(None, description="additive_acceleration: φ, rad/s², in t, q1.., qd1.., u1.. (u: commanded torque).")
    effectiveness: float | None = Field(None, ge=0, le=1, description="effectiveness: ρ in [0, 1]; 0 is total loss (TLOE).")
    torque: float | None = Field(None, description="bias: torque, N m.")
    bias: float | None = Field(None, description="sensor_bias: offset of the position reading, rad.")
    drift: float | None = Field(None, description="sensor_drift: rate of the reading's offset, rad/s.")
    start: float = Field(0.0, ge=0, description="Onset T_f, s (3).")
    end: float | None = Field(None, description="The fault clears at this time, s (default: never).")
    profile: Literal["abrupt", "incipient"] = Field(
        "abrupt", description="abrupt: the step (3); incipient: 1 - exp(-rate (t - start))."
    )
    rate: float = Field(10.0, gt=0, description="incipient: rate κ, 1/s.")
    label: str | None = Field(None, description="Name in logs and plots (default: kind and joint).")

    @model_validator(mode="after")
    def _kind_fields(self) -> "FaultConfig":
        need = {"additive_acceleration": "expression", "effectiveness": "effectiveness", "bias": "torque",
                "sensor_bias": "bias", "sensor_drift": "drift"}
        for kind, key in need.items():
            value = getattr(self, key)
            if self.kind == kind and value is None:
                raise ValueError(f"kind = '{kind}' needs {key}")
            if self.kind != kind and value is not None:
                raise ValueError(f"{key} is only valid with kind = '{kind}'")
        if self.end is not None and self.end <= self.start:
            raise ValueError(f"end = {self.end:g} s must be after start = {self.start:g} s")
        return self

    def display_label(self) -> str:
        return self.label or f"{self.kind}[joint {self.joint}]"


class MetricsConfig(Strict):
    late_window: float = Field(5.0, gt=0, description="RMSE is also reported over the last late_window s.")
    settle_band: float = Field(1e-2, gt=0, description="Settling time: when |e_i| enters this band for good, rad.")


class Scenario(Strict):
    name: str = Field(description="Short name; used in run ids.")
    description: str = Field("", description="One line about the experiment.")
    sim: SimConfig = Field(default_factory=SimConfig)
    plant: PlantConfig
    actuators: ActuatorConfig = Field(default_factory=ActuatorConfig)
    sensor: SensorConfig = Field(default_factory=SensorConfig)
    reference: ReferenceConfig
    disturbance: DisturbanceConfig = Field(default_factory=DisturbanceConfig)
    faults: list[FaultConfig] = Field(default_factory=list)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    controllers: dict[str, dict[str, Any]] = Field(description="Controller label -> gains; `type` selects the law (default: the label).")
    model: dict[str, Any] = Field(
        default_factory=dict,
        description="The controllers' nominal model: any key of [plant] but model, q0 and qd0 (absent keys: the "
        "plant's), and scale (all masses and inertias ×scale, > 0); a urdf plant's payload is the plant's only "
        "unless given here. Empty: the controllers know the plant exactly.")
    _model_plant: Any = PrivateAttr(None)
    _model_scale: float = PrivateAttr(1.0)

    @property
    def nominal_plant(self) -> Any:
        """The plant config the controllers' model is built from (None: the plant itself)."""
        return self._model_plant

    @property
    def nominal_scale(self) -> float:
        """model.scale: the factor on the nominal model's masses and inertias."""
        return self._model_scale

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return check_name(v)


def check_name(v: str) -> str:
    """A name that goes into run and campaign ids."""
    if not v or not all(c.isalnum() or c in "-_." for c in v):
        raise ValueError("name must be non-empty and use only letters, digits, '-', '_', '.'")
    return v


# ----------------------------------------------------------------------------- resolution


class ControllerConfig(BaseModel):
    """A resolved controller table: its label, its law and every parameter's value."""

    label: str
    type: str
    params: dict[str, float | bool | list[float]]

    @property
    def spec(self) -> LawSpec:
        return laws()[self.type]


def _close(name: str, options: list[str]) -> str:
    import difflib

    near = difflib.get_close_matches(name, options, n=3, cutoff=0.5)
    return f" (did you mean {', '.join(repr(x) for x in near)}?)" if near else ""


def resolve_controllers(sc: Scenario, file: str | None) -> list[ControllerConfig]:
    """Validate every controller table against the registry and fill in defaults.

    Raises one :class:`ScenarioError` carrying every problem found (see :meth:`ScenarioError.of`).
    """
    if not sc.controllers:
        raise ScenarioError("no controllers: add at least one [controllers.NAME] table", file=file, field="controllers")
    out = []
    errors: list[ScenarioError] = []
    for label, table in sc.controllers.items():
        found = _controller_errors(sc, label, table, file)
        if isinstance(found, ControllerConfig):
            out.append(found)
        else:
            errors += found
    if errors:
        raise ScenarioError.of(errors)
    return out


def _controller_errors(
    sc: Scenario, label: str, table: Any, file: str | None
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
            f"unknown controller {ctype!r}{_close(str(ctype), list(known))}; "
            f"known: {', '.join(sorted(known))}; {how_to_load()}",
            file=file,
            field=f"controllers.{label}.type" if "type" in table else f"controllers.{label}",
        )]
    spec = known[ctype]
    n = sc.plant.n
    errors: list[ScenarioError] = []
    for key in table:
        if key != "type" and key not in spec.param_names:
            errors.append(ScenarioError(
                f"unknown parameter {key!r} for {ctype}{_close(key, list(spec.param_names))}; "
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
            if len(value) != n:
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
    if spec.needs_backup and not sc.actuators.backup:
        errors.append(ScenarioError(
            f"{ctype} needs the backup actuators (actuators.backup = true)", file=file, field=f"controllers.{label}"
        ))
    return errors or ControllerConfig(label=label, type=ctype, params=params)


MAX_STEPS = 1e10
"""Most RK4 steps in a run (and in a control or log period): 1e10 steps take hours (about 1e6 steps/s),
far past any useful run. It also keeps the kernel's int64 step counters and its time t = k step
exact enough: a step is then at least 1e-10 of the duration, far above float64's 2.2e-16."""
MAX_STEPS_TEXT = "1e10"

MAX_BUFFER_BYTES = 2 * 2**30
"""Most memory the engine may allocate up front for one controller: the logged signals (12 of n joints
per logged row) and the sensor-noise table. 2 GiB is 10^7 logged rows of the two-link arm (the
paper's 10 s run needs 10^4, 2 MB); beyond it a run is a MemoryError after validation said OK."""
# (n,) signals a logged row may hold, an upper bound: the kernel's 9 (kernel.N_SIGNALS; that module needs
# numba: not imported here), the reading's 2 and one of the law's
_LOGGED_SIGNALS = 12


def _shape_errors(sc: Scenario, file: str | None) -> list[ScenarioError]:
    """Checks across sections: lengths per joint, limits, fault joints, periods as multiples of step."""
    n = sc.plant.n
    errors: list[ScenarioError] = []

    def need(field: str, values: list | None, what: str = "entries") -> None:
        if values is not None and len(values) != n:
            errors.append(ScenarioError(f"has {len(values)} {what}, the plant has {n} joints", file=file, field=field))

    need("plant.q0", sc.plant.q0)
    need("plant.qd0", sc.plant.qd0)
    ref = sc.reference
    if isinstance(ref, SinusoidReference):
        for key in ("offset", "amplitude", "omega", "phase"):
            need(f"reference.{key}", getattr(ref, key))
    else:
        need("reference.position", ref.position)
    urdf_plant = isinstance(sc.plant, UrdfPlant)
    if sc.actuators.torque_limit == "urdf":
        if not urdf_plant:
            errors.append(ScenarioError("\"urdf\" takes the limits of a urdf plant; this plant is "
                                        f"{sc.plant.model}: give the limits, N m", file=file, field="actuators.torque_limit"))
    else:
        need("actuators.torque_limit", sc.actuators.torque_limit)
    if sc.sim.enforce_position_limits and not urdf_plant:
        errors.append(ScenarioError(f"needs the position limits of a urdf plant; this plant is {sc.plant.model}",
                                    file=file, field="sim.enforce_position_limits"))
    need("actuators.backup_limit", sc.actuators.backup_limit)
    for key in ("torque_limit", "backup_limit"):
        lim = getattr(sc.actuators, key)
        if isinstance(lim, list) and any(not (v > 0) for v in lim):
            errors.append(ScenarioError("limits must be > 0", file=file, field=f"actuators.{key}"))
    act = sc.actuators
    for key, low, strict in (("time_constant", 0.0, False), ("rate_limit", 0.0, True), ("delay", 0.0, False)):
        value = getattr(act, key)
        if value is None:
            continue
        values = value if isinstance(value, list) else [value]
        if isinstance(value, list):
            need(f"actuators.{key}", value)
        if any(not (v > low if strict else v >= low) or not math.isfinite(v) for v in values):
            errors.append(ScenarioError(f"must be {'>' if strict else '≥'} {low:g} and finite", file=file,
                                        field=f"actuators.{key}"))
        elif key == "time_constant" and any(0.0 < v < sc.sim.step for v in values):
            # the lag is integrated by the plant's explicit RK4 step: stable only for T > step / 2.785
            errors.append(ScenarioError(f"must be 0 (no lag) or at least sim.step = {sc.sim.step:g} s", file=file,
                                        field="actuators.time_constant"))
        elif key == "delay":
            for v in values:
                if v > sc.sim.duration:
                    errors.append(ScenarioError(f"{v:g} s is longer than the run (sim.duration = {sc.sim.duration:g} s)",
                                                file=file, field="actuators.delay"))
                    break
                ratio = v / sc.sim.step
                if abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio) or ratio > MAX_STEPS:
                    errors.append(ScenarioError(f"{v:g} s must be a whole multiple of step = {sc.sim.step:g} s",
                                                file=file, field="actuators.delay"))
                    break
    if sc.disturbance.kind == "paper_eq40" and n != 2:
        errors.append(ScenarioError(f"(40) is written for 2 joints, the plant has {n}", file=file,
                                    field="disturbance.kind"))
    if sc.disturbance.kind == "expression":
        need("disturbance.torque", sc.disturbance.torque, "expressions")
    for i, f in enumerate(sc.faults):
        if f.joint > n:
            errors.append(ScenarioError(
                f"joint {f.joint} does not exist: the plant has joints 1..{n}", file=file, field=f"faults.{i}.joint"
            ))
    sim = sc.sim
    if sim.duration / sim.step > MAX_STEPS:  # the periods would say so too: name the step once
        errors.append(ScenarioError(
            f"{sim.step:g} s makes {sim.duration / sim.step:.3g} steps over duration = {sim.duration:g} s, more "
            f"than the {MAX_STEPS_TEXT} a run may take (the paper's 10 s run takes 1e5)", file=file, field="sim.step"))
        return errors
    for name in ("duration", "control_period", "log_period"):
        value = getattr(sim, name)
        ratio = value / sim.step
        if ratio > MAX_STEPS:  # before the multiple test: a float this large is always "whole"
            errors.append(ScenarioError(f"{value:g} s is {ratio:.3g} steps of {sim.step:g} s, more than {MAX_STEPS_TEXT}",
                                        file=file, field=f"sim.{name}"))
            continue
        if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio) or round(ratio) < 1:
            errors.append(ScenarioError(f"{value:g} s must be a whole multiple of step = {sim.step:g} s",
                                        file=file, field=f"sim.{name}"))
    if not errors:
        errors += _buffer_errors(sc, file)
    return errors


_NOT_IN_MODEL = ("model", "q0", "qd0")


def _model_errors(sc: Scenario, file: str | None) -> list[ScenarioError]:
    """Resolve [model] (the controllers' nominal plant) into ``sc._model_plant``; its errors."""
    table = dict(sc.model)
    sc._model_scale = 1.0
    sc._model_plant = None
    if not table and not isinstance(sc.plant, UrdfPlant):
        return []
    errors: list[ScenarioError] = []
    if "scale" in table:
        scale = table.pop("scale")
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (0 < scale < math.inf):
            errors.append(ScenarioError(f"must be a number > 0, got {scale!r}", file=file, field="model.scale"))
        else:
            sc._model_scale = float(scale)
    cls = type(sc.plant)
    for key in list(table):
        if key in _NOT_IN_MODEL or key not in cls.model_fields:
            valid = [k for k in cls.model_fields if k not in _NOT_IN_MODEL] + ["scale"]
            errors.append(ScenarioError(f"not a key of the model of a {sc.plant.model} plant{_close(key, valid)}; "
                                        f"valid: {', '.join(valid)}", file=file, field=f"model.{key}"))
            table.pop(key)
    if errors:
        return errors
    base = sc.plant.model_dump()
    if isinstance(sc.plant, UrdfPlant) and "payload" not in table:
        if not table and sc.plant.payload is None:
            return []
        base["payload"] = None  # the payload is the plant's: the controllers do not know it
    try:
        nominal = cls.model_validate({**base, **table})
    except ValidationError as err:
        return [ScenarioError(e.message, file=file, field=f"model.{e.field}" if e.field else "model")
                for e in _pydantic_errors(err, file).errors]
    if isinstance(nominal, UrdfPlant):
        try:
            nominal.load(file)
        except ScenarioError as err:
            return [ScenarioError(err.message, file=file, field="model")]
    if nominal.n != sc.plant.n:
        return [ScenarioError(f"the model has {nominal.n} joints, the plant {sc.plant.n}", file=file, field="model")]
    sc._model_plant = nominal
    return []


def _buffer_errors(sc: Scenario, file: str | None) -> list[ScenarioError]:
    """The memory the engine allocates before the first step (see :data:`MAX_BUFFER_BYTES`)."""
    sim, n = sc.sim, sc.plant.n
    rows = sim.duration / sim.log_period + 1
    log_bytes = rows * (8 + _LOGGED_SIGNALS * n * 8 + len(sc.faults))
    noisy = sc.sensor.noise_q > 0 or sc.sensor.noise_qd > 0
    every = sim.control_period / sim.step if sim.mode == "sampled" else 1.0
    noise_bytes = (sim.duration / sim.step / every + 1) * 2 * n * 8 if noisy else 0.0
    limit = f"more than the {MAX_BUFFER_BYTES / 2**30:g} GiB a run may hold"
    if log_bytes > MAX_BUFFER_BYTES:
        return [ScenarioError(
            f"{log_bytes / 2**30:.3g} GiB of logged signals ({rows:.3g} rows of duration / log_period), {limit}: "
            "raise sim.log_period or shorten sim.duration", file=file, field="sim.log_period")]
    if log_bytes + noise_bytes > MAX_BUFFER_BYTES:
        return [ScenarioError(
            f"{noise_bytes / 2**30:.3g} GiB of sensor noise drawn up front (one row per "
            f"{'control period' if sim.mode == 'sampled' else 'step'}), {limit}: shorten sim.duration or raise "
            f"sim.{'control_period' if sim.mode == 'sampled' else 'step'}", file=file, field="sensor")]
    return []


def _pydantic_errors(err: ValidationError, file: str | None) -> ScenarioError:
    """Every error pydantic found, in its order (the fields' order in the schema)."""
    return ScenarioError.of([_pydantic_error(e, file) for e in err.errors()])


def _pydantic_error(e: Any, file: str | None) -> ScenarioError:
    """One pydantic error (an ``ErrorDetails`` mapping) in ftclab's words, naming the dotted field."""
    loc = [str(x) for x in e.get("loc", ())]
    # Drop pydantic's union tags (e.g. 'two_link_tool') from the dotted path.
    # (only right after its union's key: plant.urdf is also a field of the urdf plant)
    tags = {"plant": ("two_link_tool", "planar", "urdf"), "reference": ("sinusoid", "setpoint")}
    loc = [x for i, x in enumerate(loc) if not (i > 0 and x in tags.get(loc[i - 1], ()))]
    field = ".".join(loc) or None
    kind = e.get("type", "")
    ctx = e.get("ctx") or {}
    if kind == "extra_forbidden":
        msg = f"unknown key {loc[-1]!r}" if loc else "unknown key"
        parent = _model_at(loc[:-1])
        if parent is not None:
            names = list(parent.model_fields)
            msg += f"{_close(loc[-1], names)}; valid keys: {', '.join(names)}"
    elif kind == "missing":
        msg = "is required"
    elif kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        sym = {"greater_than": ">", "greater_than_equal": "≥", "less_than": "<", "less_than_equal": "≤"}[kind]
        bound = next(iter(ctx.values())) if ctx else "?"
        msg = f"{e.get('input')!r} is outside its valid range: must be {sym} {bound}"
    elif kind == "union_tag_invalid":
        disc = str(ctx.get("discriminator", "kind")).strip("'")
        field = ".".join(loc + [disc])
        msg = f"{ctx.get('tag')!r} is not valid; expected {ctx.get('expected_tags')}"
    elif kind == "literal_error":
        msg = f"{e.get('input')!r} is not valid; expected {ctx.get('expected_tags') or ctx.get('expected')}"
    elif kind == "union_tag_not_found":
        msg = f"needs a '{ctx.get('discriminator', 'kind').strip(chr(39))}' key"
    else:
        msg = e.get("msg", "invalid value")
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if "input" in e and kind.endswith("_type") or kind.endswith("_parsing"):
            msg += f" (got {e.get('input')!r})"
    return ScenarioError(msg, file=file, field=field)


def _model_at(loc: list[str]) -> type[BaseModel] | None:
    model: Any = Scenario
    sub = {
        "sim": SimConfig,
        "actuators": ActuatorConfig,
        "sensor": SensorConfig,
        "disturbance": DisturbanceConfig,
        "metrics": MetricsConfig,
    }
    if not loc:
        return Scenario
    if loc[0] in sub and len(loc) == 1:
        return sub[loc[0]]
    if loc[0] == "faults" and len(loc) == 2:
        return FaultConfig
    return None if model is None else None


def _plant_union_fix(data: dict[str, Any]) -> None:
    """Make the plant and reference discriminators explicit defaults, as the issue's file shape does."""
    plant = data.get("plant")
    if isinstance(plant, dict) and "model" not in plant:
        plant["model"] = "two_link_tool"


def parse_scenario(data: dict[str, Any], file: str | None = None) -> tuple[Scenario, list[ControllerConfig]]:
    """Validate a scenario mapping; returns the model and its resolved controllers."""
    if not isinstance(data, dict):
        raise ScenarioError("a scenario is a TOML table", file=file)
    data = _deep_copy(data)
    _plant_union_fix(data)
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as err:
        raise _pydantic_errors(err, file) from None
    if isinstance(sc.plant, UrdfPlant):
        sc.plant.load(file)  # the joint count the checks below need; one error if the URDF cannot be read
    # The checks below need a model that passed the schema; each collects all its errors, and all
    # are reported together, in the order shapes, controllers, expressions.
    errors = _shape_errors(sc, file) + _model_errors(sc, file)
    ctrls: list[ControllerConfig] = []
    try:
        ctrls = resolve_controllers(sc, file)
    except ScenarioError as err:
        errors.append(err)
    from ftclab.sim.expr import compile_expressions  # validates every expression now, not at run time

    texts, fields = expression_fields(sc)
    try:
        compile_expressions(texts, sc.plant.n, file=file, fields=fields)
    except ScenarioError as err:
        errors.append(err)
    if errors:
        raise ScenarioError.of(errors)
    return sc, ctrls


def expression_fields(sc: Scenario) -> tuple[list[str], list[str]]:
    """All expressions of a scenario with their dotted field paths, in kernel order."""
    texts: list[str] = []
    fields: list[str] = []
    if sc.disturbance.kind == "expression":
        for i, t in enumerate(sc.disturbance.torque or []):
            texts.append(t)
            fields.append(f"disturbance.torque.{i}")
    for i, f in enumerate(sc.faults):
        if f.expression is not None:
            texts.append(f.expression)
            fields.append(f"faults.{i}.expression")
    return texts, fields


def _deep_copy(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _deep_copy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_deep_copy(v) for v in x]
    return x


INPUT_LIMITS_DOC = (
    f"Limits: a scenario or sweep file is a regular file (not a FIFO, device or directory) of at most "
    f"{MAX_FILE_BYTES >> 20} MiB whose values nest at most {MAX_DEPTH} levels deep (each is reached by at most "
    f"{MAX_DEPTH} keys and indices: tables, arrays, inline tables and the parts of dotted keys add up), and a "
    f"`--set` key has at most {MAX_DEPTH} parts; `duration / step` is at most "
    f"{MAX_STEPS_TEXT} steps, as are `control_period / step` and `log_period / step`; the logged signals "
    f"(and the sensor noise, drawn up front) of one controller take at most {MAX_BUFFER_BYTES >> 30} GiB."
)
"""The input limits, as docs/scenarios.md states them."""


def read_input(path: str | Path, kind: str = "scenario file") -> bytes:
    """The bytes of a regular file of at most MAX_FILE_BYTES, read without blocking
    (:func:`ftclab.sim.tomlinput.read_regular`); ScenarioError naming the file otherwise."""
    file = str(path)
    try:
        return read_regular(path, MAX_FILE_BYTES)
    except (FileNotFoundError, NotADirectoryError):
        raise ScenarioError("no such file", file=file) from None
    except NotRegular as err:
        raise ScenarioError(f"is {err.what}, not a {kind}", file=file) from None
    except TooLarge as err:
        got = f"{'at least ' if err.at_least else ''}{err.size} bytes"
        raise ScenarioError(f"is larger than {MAX_FILE_BYTES >> 20} MiB ({got}), the most ftclab reads from a {kind}",
                            file=file) from None
    except OSError as err:
        raise ScenarioError(f"cannot read: {err.strerror}", file=file) from None


def parse_toml(raw: bytes, file: str) -> dict[str, Any]:
    """A TOML document read by :func:`read_input`: UTF-8, within the nesting limits, valid TOML.

    Syntax errors carry line and column.
    """
    if not raw.strip():
        raise ScenarioError("the file is empty", file=file)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError("is not UTF-8 text", file=file) from None
    try:
        data = _loads(text, file, lambda line, why: f"line {line}: {why}" if line is not None else why)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"TOML syntax error: {err}", file=file) from None
    if data_too_deep(data):
        raise ScenarioError(f"nests more than {MAX_DEPTH} levels deep (tables, arrays and dotted keys)",
                            file=file)
    return data


def _loads(text: str, file: str | None, word: Callable[[int | None, str], str]) -> dict[str, Any]:
    """:func:`ftclab.sim.tomlinput.loads`; ``word(line, why)`` is the message of a limit error.

    A TOMLDecodeError passes through.
    """
    try:
        return loads(text)
    except TomlLimit as err:
        raise ScenarioError(word(err.line, err.why), file=file) from None


def read_toml(path: str | Path, kind: str = "scenario file") -> dict[str, Any]:
    """Read a TOML file (see :func:`read_input` for the limits); syntax errors carry line and column."""
    return parse_toml(read_input(path, kind), str(path))


def _short(key: str, width: int = 200) -> str:
    """A key as an error names it: in full, unless absurdly long (the line stays readable)."""
    return key if len(key) <= width else key[: width - 1] + "…"


def set_override(data: dict[str, Any], assignment: str, file: str | None = None) -> None:
    """Apply one ``key.path=value`` override (value in TOML syntax; bare words are strings).

    List elements are addressed by their index from 0; a key has at most MAX_DEPTH parts.
    """
    if "=" not in assignment:
        raise ScenarioError(f"--set {_short(assignment)!r}: expected key=value", file=file)
    key, _, text = assignment.partition("=")
    key = key.strip()
    text = text.strip()
    if not key:
        raise ScenarioError(f"--set {_short(assignment)!r}: empty key", file=file)
    parts = key.split(".")
    if len(parts) > MAX_DEPTH:
        raise ScenarioError(f"--set {_short(key)}: a key has at most {MAX_DEPTH} parts, this one has {len(parts)}",
                            file=file)
    try:
        value = _loads(f"v = {text}", file, lambda _line, why: f"--set {_short(key)}: {why} in the value")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    if data_too_deep(value):  # inline tables with dotted keys nest deeper than their braces
        raise ScenarioError(f"--set {_short(key)}: nests more than {MAX_DEPTH} levels deep in the value", file=file)
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            index = _list_index(node, part, key, ".".join(parts[: i + 1]), file)
            if last:
                node[index] = value
            else:
                node = node[index]
            continue
        if last:
            node[part] = value
            return
        if part not in node or not isinstance(node[part], (dict, list)):
            node[part] = {}
        node = node[part]


def _list_index(node: list[Any], part: str, key: str, field: str, file: str | None) -> int:
    """The element ``part`` of a list in a ``--set`` key: a decimal index from 0 that exists."""
    if part.startswith("-") and part[1:].isascii() and part[1:].isdigit():
        # Python would count from the end; TOML keys have no such thing, so say it rather than edit the wrong one.
        raise ScenarioError(f"--set {_short(key)}: negative index {part}: list elements are addressed from 0",
                            file=file, field=field)
    # longer than any index of the list: refused before int(), which refuses more than 4300 digits
    digits = part.lstrip("0") or "0"
    if not (part.isascii() and part.isdigit()) or len(digits) > len(str(len(node))) or int(digits) >= len(node):
        raise ScenarioError(f"--set {_short(key)}: no element {_short(part)}", file=file, field=_short(field))
    return int(digits)


def load_scenario(
    path: str | Path, overrides: list[str] | None = None
) -> tuple[Scenario, list[ControllerConfig], dict[str, Any]]:
    """Read, override and validate a scenario file; returns the model, controllers and raw data."""
    data = read_toml(path)
    for ov in overrides or []:
        set_override(data, ov, file=str(path))
    sc, ctrls = parse_scenario(data, file=str(path))
    return sc, ctrls, data


def resolved_dict(sc: Scenario, ctrls: list[ControllerConfig]) -> dict[str, Any]:
    """The fully resolved scenario (every default written out), re-runnable as is."""
    d = sc.model_dump(mode="json", exclude_none=True)
    d["controllers"] = {c.label: {"type": c.type, **c.params} for c in ctrls}
    return d


def resolved_toml(sc: Scenario, ctrls: list[ControllerConfig]) -> str:
    return dump_toml(resolved_dict(sc, ctrls))


def dump_toml(data: dict[str, Any]) -> str:
    """The one TOML writer of scenario data (resolved scenarios, a campaign's base, ``--set`` values).

    Floats are written with ``repr``, so they read back bit for bit.
    """
    import tomli_w

    return tomli_w.dumps(data)


def toml_value(v: Any) -> str:
    """One value in TOML syntax, as the right-hand side of a ``--set key=value`` override."""
    return dump_toml({"v": v}).partition("=")[2].strip()
