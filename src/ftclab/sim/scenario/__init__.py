"""Scenario files: the pydantic schema, loading from TOML, dotted overrides and resolution.

This package is the only place where pydantic is used. Everything a scenario can say is declared
here with its unit, range, default and source equation (the ``description`` of each field), so the
docs can be generated from the models. Errors become :class:`ftclab.errors.ScenarioError` naming
the file and the dotted field; validation reports every error it finds, of every kind, in one pass
(:mod:`ftclab.sim.scenario.validate`).

One module per concept::

    table        the strict base of every table; names; "did you mean"
    plant        [plant]: two_link_tool, planar, urdf (and its payload)
    reference    [reference]: sinusoid (39), setpoint
    faults       [disturbance] (40) and [[faults]]; their expressions
    realism      [actuators], [sensor] and [model] (the controllers' nominal plant)
    controllers  [controllers.LABEL]: resolution against the registry, gain checks
    settings     [sim], [metrics]; the limits of a run (steps, memory)
    document     Scenario, the whole file
    messages     pydantic's errors in ftclab's words
    validate     parse_scenario: the schema and every check, all errors at once
    load         read_toml, set_override, load_scenario; the resolved scenario as TOML

Every name is importable from ``ftclab.sim.scenario`` as before the split.
"""

from __future__ import annotations

from ftclab.errors import ScenarioError
from ftclab.sim.law import LawSpec
from ftclab.sim.registry import how_to_load, laws
from ftclab.sim.scenario.controllers import ControllerConfig, controller_errors, resolve_controllers
from ftclab.sim.scenario.document import Scenario
from ftclab.sim.scenario.faults import DisturbanceConfig, FaultConfig, expression_fields
from ftclab.sim.scenario.load import (INPUT_LIMITS_DOC, dump_toml, load_scenario, parse_toml, read_input, read_toml,
                                      resolved_dict, resolved_toml, set_override, toml_value)
from ftclab.sim.scenario.plant import PayloadConfig, PlanarPlant, PlantConfig, TwoLinkToolPlant, UrdfPlant
from ftclab.sim.scenario.realism import ActuatorConfig, SensorConfig
from ftclab.sim.scenario.reference import ReferenceConfig, SetpointReference, SinusoidReference
from ftclab.sim.scenario.settings import MAX_BUFFER_BYTES, MAX_STEPS, MAX_STEPS_TEXT, MetricsConfig, SimConfig
from ftclab.sim.scenario.table import FloatList, Strict, check_name
from ftclab.sim.scenario.validate import CHECKS, parse_scenario
from ftclab.sim.tomlinput import (MAX_DEPTH, MAX_FILE_BYTES, NotRegular, TomlLimit, TooLarge, data_too_deep, loads,
                                  read_regular, toml_limit_error)

__all__ = [
    "ActuatorConfig", "CHECKS", "ControllerConfig", "DisturbanceConfig", "FaultConfig", "FloatList",
    "INPUT_LIMITS_DOC", "LawSpec", "MAX_BUFFER_BYTES", "MAX_DEPTH", "MAX_FILE_BYTES", "MAX_STEPS", "MAX_STEPS_TEXT",
    "MetricsConfig", "NotRegular", "PayloadConfig", "PlanarPlant", "PlantConfig", "ReferenceConfig", "Scenario",
    "ScenarioError", "SensorConfig", "SetpointReference", "SimConfig", "SinusoidReference", "Strict", "TomlLimit",
    "TooLarge", "TwoLinkToolPlant", "UrdfPlant", "check_name", "controller_errors", "data_too_deep", "dump_toml",
    "expression_fields", "how_to_load", "laws", "load_scenario", "loads", "parse_scenario", "parse_toml",
    "read_input", "read_regular", "read_toml", "resolve_controllers", "resolved_dict", "resolved_toml",
    "set_override", "toml_limit_error", "toml_value",
]
