"""The plant: the paper's two-link arm, an n-link planar arm, or a 3D arm from URDF (with its payload).

``[plant]`` is one of the three tables, selected by ``model``; :func:`plant_errors` checks what the
schema cannot (the initial state's length against the joint count, known once a URDF is read).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import Field, PrivateAttr, field_validator, model_validator

from ftclab.errors import ScenarioError
from ftclab.sim.scenario.table import FloatList, Strict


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


def plant_errors(plant: Any, n: int, file: str | None) -> list[ScenarioError]:
    """The initial state of a plant of n joints: one angle and one rate per joint."""
    return [ScenarioError(f"has {len(v)} entries, the plant has {n} joints", file=file, field=f"plant.{key}")
            for key in ("q0", "qd0") if (v := getattr(plant, key)) is not None and len(v) != n]
