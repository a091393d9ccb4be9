"""What goes wrong: the disturbance (40) on the plant and the faults (1), (31) of actuators and sensors.

:func:`fault_errors` checks what needs the joint count; :func:`expression_fields` lists the
expressions both carry (the disturbance's torques, additive faults' φ), each with its dotted field.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from ftclab.errors import ScenarioError
from ftclab.sim.scenario.table import Strict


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


def disturbance_errors(d: DisturbanceConfig, n: int, file: str | None) -> list[ScenarioError]:
    """(40) is written for the two-link arm; expressions, one per joint."""
    if d.kind == "paper_eq40" and n != 2:
        return [ScenarioError(f"(40) is written for 2 joints, the plant has {n}", file=file, field="disturbance.kind")]
    if d.kind == "expression" and d.torque is not None and len(d.torque) != n:
        return [ScenarioError(f"has {len(d.torque)} expressions, the plant has {n} joints", file=file,
                              field="disturbance.torque")]
    return []


def fault_errors(faults: list[FaultConfig], n: int, file: str | None) -> list[ScenarioError]:
    """Each fault on a joint the plant has (1..n)."""
    return [ScenarioError(f"joint {f.joint} does not exist: the plant has joints 1..{n}", file=file,
                          field=f"faults.{i}.joint") for i, f in enumerate(faults) if f.joint > n]


def expression_fields(sc: Any) -> tuple[list[str], list[str]]:
    """All expressions of a scenario with their dotted field paths, in kernel order."""
    return expressions_of(sc.disturbance, sc.faults)


def expressions_of(disturbance: DisturbanceConfig | None,
                   faults: list[FaultConfig] | None) -> tuple[list[str], list[str]]:
    """:func:`expression_fields` of the sections given (None: a section left out)."""
    texts: list[str] = []
    fields: list[str] = []
    if disturbance is not None and disturbance.kind == "expression":
        for i, t in enumerate(disturbance.torque or []):
            texts.append(t)
            fields.append(f"disturbance.torque.{i}")
    for i, f in enumerate(faults or []):
        if f.expression is not None:
            texts.append(f.expression)
            fields.append(f"faults.{i}.expression")
    return texts, fields
