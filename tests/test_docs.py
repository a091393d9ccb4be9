"""docs/scenarios.md is generated from the scenario schema and the controller registry (ftclab.dev.docsgen).

The committed file must equal the generated text, so a change to a field, a default, a range, a
description or a controller parameter without ``python -m ftclab.dev.docsgen`` fails here.
"""

from __future__ import annotations

import tomllib
import typing

import pytest

from ftclab.dev import docsgen
from ftclab.sim import scenario as S
from ftclab.sim.registry import builtins

#: Numeric fields that are dimensionless or counts (the others must state a unit in their description).
DIMENSIONLESS = {"sim.seed", "plant.e1", "faults.N.joint", "faults.N.effectiveness"}

MODELS = {"": S.Scenario, "sim.": S.SimConfig, "plant.": S.TwoLinkToolPlant, "plant. ": S.PlanarPlant,
          "actuators.": S.ActuatorConfig, "sensor.": S.SensorConfig, "reference.": S.SinusoidReference,
          "reference. ": S.SetpointReference, "disturbance.": S.DisturbanceConfig, "faults.N.": S.FaultConfig,
          "metrics.": S.MetricsConfig}


def test_committed_scenarios_md_is_up_to_date():
    text = docsgen.generate()
    current = docsgen.DOC_PATH.read_text(encoding="utf-8")
    assert current == text, "docs/scenarios.md is stale: run `python -m ftclab.dev.docsgen` and commit the result"
    assert docsgen.main(["--check"]) == 0


def _fields():
    for prefix, model in MODELS.items():
        for name, f in model.model_fields.items():
            if docsgen._is_section(f.annotation):
                continue
            yield prefix.strip(), name, f


def test_every_field_and_parameter_is_documented():
    text = docsgen.generate()
    for prefix, name, f in _fields():
        assert f"`{prefix}{name}`" in text, f"{prefix}{name} is missing from docs/scenarios.md"
    for spec in builtins().values():
        section = text.split(f"### `{spec.name}`", 1)[1].split("\n### ", 1)[0]
        for p in spec.params:
            assert f"| `{p.name}` | " in section, f"{spec.name}.{p.name}"
            assert p.range_text().replace("|", "\\|") in section


def test_every_field_has_a_description_and_numeric_fields_state_a_unit():
    for prefix, name, f in _fields():
        key = f"{prefix}{name}"
        if name in ("model", "kind") and typing.get_origin(f.annotation) is typing.Literal \
                and len(typing.get_args(f.annotation)) == 1:
            continue  # a union's discriminator
        assert f.description, f"{key} has no description"
        if docsgen._numeric(f.annotation) and key not in DIMENSIONLESS:
            assert docsgen.unit_of(f.description), f"{key}: its description states no unit: {f.description!r}"


def test_ranges_come_from_the_constraints():
    rows = {r.split(" | ")[0].strip("| `"): r for r in docsgen.field_rows(S.SimConfig, "sim.")}
    assert "| (0, 100000] |" in rows["sim.duration"]
    assert "| [0, inf) |" in rows["sim.seed"]
    rows = {r.split(" | ")[0].strip("| `"): r for r in docsgen.field_rows(S.FaultConfig, "faults.N.")}
    assert "| [0, 1] |" in rows["faults.N.effectiveness"]
    assert "| (3) |" in rows["faults.N.start"]


def test_the_example_is_a_valid_scenario():
    sc, ctrls = S.parse_scenario(tomllib.loads(docsgen.EXAMPLE))
    assert [c.label for c in ctrls] == ["inftsmc", "inftsmc_fast", "ntsmc"]


@pytest.mark.parametrize("text, unit", [
    ("Link 1 mass, kg (Table 1).", "kg"),
    ("Per-joint limit of the primary actuators, N m (> 0); none by default.", "N m"),
    ("A run whose |q| or |q̇| exceeds this (rad, rad/s) stops as diverged.", "rad, rad/s"),
    ("RMSE is also reported over the last late_window s.", "s"),
    ("Seed of every random draw of the run (sensor noise).", None),
    ("Faulty joint, numbered from 1 as in the paper.", None),
])
def test_unit_of(text, unit):
    assert docsgen.unit_of(text) == unit


def test_sources_of():
    assert docsgen.sources_of("paper_eq40: F(q̇) + τ_d of (40), entering as Δ") == ["(40)"]
    assert docsgen.sources_of("Overrides e2 = g / l1, 1/s² (Table 1: 9.81).") == ["Table 1"]
    assert docsgen.sources_of("Onset T_f, s (3).") == ["(3)"]
    assert docsgen.sources_of("the rigid arm (docs/paper.md, § Plant (Table 1)).") == ["docs/paper.md, § Plant (Table 1)"]
    assert docsgen.sources_of("regularised (docs/paper.md, § Errata, 2); (30)") == ["docs/paper.md, § Errata, 2", "(30)"]


def test_every_cited_section_of_paper_md_exists():
    import re
    from pathlib import Path

    paper = (Path(docsgen.DOC_PATH).parent / "paper.md").read_text(encoding="utf-8")
    headings = set(re.findall(r"^## (.+)$", paper, flags=re.M))
    errata = paper.split("\n## Errata\n", 1)[1].split("\n## ", 1)[0]
    texts = [f.description or "" for model in MODELS.values() for f in model.model_fields.values()]
    texts += [t for spec in builtins().values() for p in spec.params for t in (p.doc, p.source)]
    cites = [c for t in texts for c in docsgen.sources_of(t) if c.startswith("docs/paper.md")]
    assert len(cites) >= 7  # gravity, p, eps_s, eps_alpha, lambda_deadzone, lambda_per_joint, projection
    for cite in cites:
        m = re.fullmatch(r"docs/paper\.md, § (.+?)(?:, (\d+))?", cite)
        assert m and m.group(1) in headings, (cite, sorted(headings))
        if m.group(2):  # a numbered point of the section
            assert re.search(rf"^{m.group(2)}\. ", errata, flags=re.M), cite


def test_committed_signals_md_is_up_to_date():
    # docs/signals.md is generated from ftclab.sim.signals and the built-in laws' declarations
    assert docsgen.SIGNALS_DOC_PATH.read_text(encoding="utf-8") == docsgen.generate_signals(), \
        "docs/signals.md is stale: run `python -m ftclab.dev.docsgen` and commit the result"


def test_signals_md_lists_every_signal_with_its_unit():
    from ftclab.sim import signals as sg

    def row(text: str, name: str) -> list[str]:
        line = next(x for x in text.splitlines() if x.startswith(f"| `{name}` | "))
        return [c.strip() for c in line.strip("|").split(" | ")]

    text = docsgen.generate_signals()
    for s in sg.CORE:  # columns: signal, symbol, per step, unit, from, meaning
        assert row(text, s.name)[3] == (s.unit or "—"), s.name
    for spec in builtins().values():
        if spec.signal_names:
            section = text.split(f"### `{spec.name}`", 1)[1].split("\n### ", 1)[0]
            for r in spec.signal_records:
                assert row(section, r.name)[3] == r.unit, f"{spec.name}.{r.name}"
