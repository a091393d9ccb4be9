"""The scenario file as one model: :class:`Scenario`, the top-level table holding every section.

Each section is declared in the module of its concept (plant, reference, faults, realism,
controllers, settings); this one puts them together in the file's order, the order the docs and
the errors follow.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field, PrivateAttr, field_validator

from ftclab.sim.scenario.faults import DisturbanceConfig, FaultConfig
from ftclab.sim.scenario.plant import PlantConfig
from ftclab.sim.scenario.realism import ActuatorConfig, SensorConfig
from ftclab.sim.scenario.reference import ReferenceConfig
from ftclab.sim.scenario.settings import MetricsConfig, SimConfig
from ftclab.sim.scenario.table import Strict, check_name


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
