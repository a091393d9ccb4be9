"""The reference: the desired joint trajectory q_d(t), a sinusoid per joint (39) or a constant setpoint."""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import Field

from ftclab.errors import ScenarioError
from ftclab.sim.scenario.table import FloatList, Strict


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


def reference_errors(ref: Any, n: int, file: str | None) -> list[ScenarioError]:
    """One value per joint in every list of the reference (n joints)."""
    keys = ("offset", "amplitude", "omega", "phase") if isinstance(ref, SinusoidReference) else ("position",)
    return [ScenarioError(f"has {len(v)} entries, the plant has {n} joints", file=file, field=f"reference.{key}")
            for key in keys if len(v := getattr(ref, key)) != n]
