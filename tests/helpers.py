"""Shared helpers for the tests: build and run scenarios from dicts or the shipped files."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from ftclab.sim.build import build
from ftclab.sim.engine import Result
from ftclab.sim.session import simulate_all
from ftclab.sim.scenario import load_scenario, parse_scenario, read_toml, set_override

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


def scenario_data(name: str, *overrides: str) -> dict[str, Any]:
    data = read_toml(SCENARIOS / f"{name}.toml")
    for ov in overrides:
        set_override(data, ov)
    return data


def run_data(data: dict[str, Any], **kw) -> dict[str, tuple[Result, dict]]:
    """Run every controller of a scenario mapping: label -> (result, metrics)."""
    sc, ctrls = parse_scenario(copy.deepcopy(data))
    return {o.label: (o.result, o.metrics) for o in simulate_all(build(sc, ctrls), **kw)}


def run_file(name: str, *overrides: str) -> dict[str, tuple[Result, dict]]:
    sc, ctrls, _ = load_scenario(SCENARIOS / f"{name}.toml", list(overrides))
    return {o.label: (o.result, o.metrics) for o in simulate_all(build(sc, ctrls))}


def minimal(**extra: Any) -> dict[str, Any]:
    """A small valid scenario: the paper's arm, the paper's reference, no faults, 0.5 s."""
    data: dict[str, Any] = {
        "name": "t",
        "sim": {"duration": 0.5},
        "plant": {"model": "two_link_tool"},
        "reference": {"kind": "sinusoid", "offset": [0.33, 0.41], "amplitude": [0.1, 0.1],
                      "omega": [3.0, 3.0], "phase": [0.54, 2.1108]},
        "controllers": {"computed_torque": {}},
    }
    data.update(extra)
    return data
