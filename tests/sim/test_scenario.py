"""Scenario files: every error class names the file, the field and (for ranges) the valid range."""

from __future__ import annotations

import copy

import pytest

from ftclab.errors import ScenarioError
from ftclab.sim.scenario import load_scenario, parse_scenario, resolved_dict, resolved_toml
from helpers import SCENARIOS, minimal


def fault_text() -> str:
    return (SCENARIOS / "fault.toml").read_text()


def write(tmp_path, text: str, name: str = "s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def edit(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


CASES = [
    # (description, edit of fault.toml (old, new), expected substrings of the message)
    ("unknown top-level key", ("[sim]", "colour = 1\n[sim]"), ["colour", "unknown key"]),
    ("unknown sim key", ("seed = 0", "seed = 0\nsteps = 3"), ["sim.steps", "unknown key", "did you mean 'step'"]),
    ("wrong type", ("duration = 10.0", 'duration = "long"'), ["sim.duration"]),
    ("negative duration", ("duration = 10.0", "duration = -1.0"), ["sim.duration", "> 0"]),
    ("gain p = 9 (the paper's literal)", ("[controllers.inftsmc]", "[controllers.inftsmc]\np = 9"),
     ["controllers.inftsmc.p", "(1, 2)", "p = 9"]),
    ("gamma out of (0.5, 1)", ("[controllers.inftsmc]", "[controllers.inftsmc]\ngamma = 0.5"),
     ["controllers.inftsmc.gamma", "(0.5, 1)"]),
    ("negative zeta", ("[controllers.inftsmc]", "[controllers.inftsmc]\nzeta = -1"),
     ["controllers.inftsmc.zeta", "(0, inf)"]),
    ("unknown gain", ("[controllers.inftsmc]", "[controllers.inftsmc]\nzetta = 3"),
     ["controllers.inftsmc.zetta", "did you mean 'zeta'"]),
    ("unknown controller", ("[controllers.ntsmc]", "[controllers.nstmc]"),
     ["controllers.nstmc", "unknown controller 'nstmc'", "did you mean 'ntsmc'"]),
    ("unknown type", ("[controllers.ntsmc]", '[controllers.b]\ntype = "pid"'), ["controllers.b.type", "'pid'"]),
    ("joint the plant lacks", ("joint = 2", "joint = 3"), ["faults.1.joint", "joints 1..2"]),
    ("q0 of the wrong length", ("q0 = [0.0, 0.0]", "q0 = [0.0, 0.0, 0.0]"), ["plant.q0", "3 entries", "2 joints"]),
    ("reference of the wrong length", ("omega = [3.0, 3.0]", "omega = [3.0]"), ["reference.omega"]),
    ("bad expression name", ('expression = "-0.2*u2"', 'expression = "-0.2*x2"'), ["faults.1.expression", "'x2'"]),
    ("code in an expression", ('expression = "-0.2*u2"', "expression = \"__import__('os').system('ls')\""),
     ["faults.1.expression", "is not allowed"]),
    ("nan in a list", ("q0 = [0.0, 0.0]", "q0 = [nan, 0.0]"), ["plant.q0"]),
    ("infinite gain", ("[controllers.inftsmc]", "[controllers.inftsmc]\nzeta = inf"),
     ["controllers.inftsmc.zeta", "(0, inf)"]),
    ("effectiveness out of [0, 1]", ('kind = "additive_acceleration"\nexpression = "-0.2*u2"',
                                     'kind = "effectiveness"\neffectiveness = 1.5'), ["faults.1.effectiveness", "1"]),
    ("field of another fault kind", ('expression = "-0.2*u2"', 'expression = "-0.2*u2"\neffectiveness = 0.5'),
     ["faults.1", "effectiveness is only valid"]),
    ("unknown plant model", ('model = "two_link_tool"', 'model = "scara"'), ["plant.model", "'scara'"]),
    ("log period not a multiple of step", ("log_period = 1e-3", "log_period = 1.5e-4"), ["sim.log_period", "multiple of step"]),
    ("bad mode", ('mode = "continuous"', 'mode = "fast"'), ["sim.mode", "'fast'"]),
    ("gamma1 below gamma2", ("[controllers.nftsmc]", "[controllers.nftsmc]\ngamma1 = 1.5"),
     ["controllers.nftsmc.gamma1", "gamma2"]),
]


@pytest.mark.parametrize("desc,change,expected", CASES, ids=[c[0] for c in CASES])
def test_bad_scenarios_name_the_file_and_field(tmp_path, desc, change, expected):
    p = write(tmp_path, edit(fault_text(), *change))
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(p)), msg
    for part in expected:
        assert part in msg, (part, msg)


def test_toml_syntax_error_has_line_and_column(tmp_path):
    p = write(tmp_path, edit(fault_text(), "seed = 0", "seed = = 0"))
    with pytest.raises(ScenarioError, match=r"line 11, column \d+"):
        load_scenario(p)


@pytest.mark.parametrize("text,expected", [("", "empty"), ("   \n", "empty")])
def test_empty_file(tmp_path, text, expected):
    with pytest.raises(ScenarioError, match=expected):
        load_scenario(write(tmp_path, text))


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.toml")


def test_overrides_are_validated_like_the_file():
    with pytest.raises(ScenarioError, match=r"controllers\.inftsmc\.p.*\(1, 2\)"):
        load_scenario(SCENARIOS / "fault.toml", ["controllers.inftsmc.p=2.5"])
    sc, ctrls, _ = load_scenario(SCENARIOS / "fault.toml", ["sim.duration=2", "controllers.inftsmc.zeta=90"])
    assert sc.sim.duration == 2.0
    assert ctrls[0].params["zeta"] == 90.0


def test_resolved_scenario_is_complete_and_rerunnable(tmp_path):
    sc, ctrls, _ = load_scenario(SCENARIOS / "fault.toml")
    text = resolved_toml(sc, ctrls)
    assert "eps_s" in text and "rigid_body" not in text  # every default written out
    sc2, ctrls2, _ = load_scenario(write(tmp_path, text))
    assert resolved_dict(sc2, ctrls2) == resolved_dict(sc, ctrls)


def test_a_table_name_is_a_label_and_type_selects_the_law():
    data = minimal(controllers={"soft": {"type": "inftsmc", "zeta": 50.0}, "stiff": {"type": "inftsmc"}})
    _, ctrls = parse_scenario(copy.deepcopy(data))
    assert [(c.label, c.type, c.params["zeta"]) for c in ctrls] == [("soft", "inftsmc", 50.0),
                                                                     ("stiff", "inftsmc", 180.0)]


def test_no_controllers_is_an_error():
    with pytest.raises(ScenarioError, match="controllers"):
        parse_scenario(minimal(controllers={}))


def test_shipped_scenarios_are_valid():
    names = []
    for p in sorted(SCENARIOS.glob("*.toml")):
        sc, ctrls, _ = load_scenario(p)
        names.append((sc.name, [c.label for c in ctrls]))
    assert names == [("fault", ["inftsmc", "nftsmc", "ntsmc"]),
                     ("fault_baselines", ["inftsmc", "nftsmc", "ntsmc", "sta", "asta", "fixed_time_ntsm"]),
                     ("normal", ["inftsmc", "nftsmc", "ntsmc"]),
                     ("panda_fault", ["inftsmc", "nftsmc", "ntsmc"]),
                     ("panda_fault_baselines", ["inftsmc", "nftsmc", "ntsmc", "sta", "asta", "fixed_time_ntsm"]),
                     ("panda_tloe", ["inftsmc", "inftsmc_redundant"]),
                     ("tloe", ["inftsmc", "inftsmc_redundant"]), ("ur5_fault", ["inftsmc", "nftsmc", "ntsmc"])]


# --- several errors at once: each reported as it would be alone, one line each ---------------------

# Independent mistakes, one per check: the schema (pydantic), the cross-field shapes, a controller
# gain and an expression. All are reported in one pass, the schema's first (in its field order, unknown
# keys after the fields), then the checks' in ftclab.sim.scenario.CHECKS order.
SCHEMA_EDITS = [("duration = 10.0", "duration = -1.0"), ('mode = "continuous"', 'mode = "fast"'),
                ("seed = 0", "seed = 0\nsteps = 3")]
CHECK_EDITS = [("q0 = [0.0, 0.0]", "q0 = [0.0, 0.0, 0.0]"),
               ("[controllers.inftsmc]", "[controllers.inftsmc]\nzeta = -1\np = 9"),
               ('expression = "-0.2*u2"', 'expression = "-0.2*x2"')]


def _alone(tmp_path, change, name: str) -> list[str]:
    """The error lines of fault.toml with this one change only."""
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, edit(fault_text(), *change), name))
    return info.value.lines()


@pytest.mark.parametrize("edits", [SCHEMA_EDITS, CHECK_EDITS, SCHEMA_EDITS + CHECK_EDITS],
                         ids=["schema", "checks", "schema_and_checks"])
def test_every_error_is_reported_as_it_would_be_alone(tmp_path, edits):
    text = fault_text()
    for change in edits:
        text = edit(text, *change)
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    # The same path for every file, so that the lines of the single-error files compare as they are.
    expected = [line for change in edits for line in _alone(tmp_path, change, "s.toml")]
    assert info.value.lines() == expected
    assert str(info.value) == "\n".join(expected)
    assert len(info.value.errors) == len(expected) >= len(edits)  # zeta and p: two errors in one table
    assert (info.value.file, info.value.field) == (str(p), info.value.errors[0].field)


def test_a_single_error_is_one_line_as_before(tmp_path):
    p = write(tmp_path, edit(fault_text(), "duration = 10.0", "duration = -1.0"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    assert info.value.errors == (info.value,)
    assert info.value.lines() == [str(info.value)] == [f"{p}: sim.duration: -1.0 is outside its valid range: must be > 0.0"]


def test_many_errors_are_cut_after_ten(tmp_path):
    # 15 tables with an out-of-range gain: 15 errors, all of the same kind.
    tables = "\n".join(f"[controllers.c{i:02d}]\ntype = \"inftsmc\"\nzeta = -{i + 1}" for i in range(15))
    text = fault_text().split("[controllers.inftsmc]")[0] + tables + "\n"
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    lines = info.value.lines()
    assert len(info.value.errors) == 15
    assert len(lines) == ScenarioError.MAX_LINES + 1 == 11
    assert lines[0].startswith(f"{p}: controllers.c00.zeta: zeta = -1 is outside")
    assert lines[9].startswith(f"{p}: controllers.c09.zeta: zeta = -10 is outside")
    assert lines[10] == f"{p}: and 5 more errors"


def test_the_cli_prints_one_error_line_per_error(tmp_path, capsys):
    from ftclab.cli.root import main

    text = fault_text()
    for change in CHECK_EDITS:
        text = edit(text, *change)
    p = write(tmp_path, text)
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 4  # q0, zeta, p, the expression
    assert all(line.startswith(f"error: {p}: ") for line in err), err


def test_a_bad_sim_value_a_bad_gain_and_an_unknown_key_are_one_error(tmp_path):
    """Once staged (the schema's errors hid the gains'): all three now, each on its own line naming the field."""
    text = fault_text()
    for change in [("duration = 10.0", "duration = -1.0"), ("[controllers.inftsmc]", "[controllers.inftsmc]\nzeta = -1"),
                   ("[sim]", "colour = 1\n[sim]")]:
        text = edit(text, *change)
    p = write(tmp_path, text, "fault.toml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    valid = ("name, description, sim, plant, actuators, sensor, reference, disturbance, faults, metrics, controllers, "
             "model")
    assert info.value.lines() == [
        f"{p}: sim.duration: -1.0 is outside its valid range: must be > 0.0",
        f"{p}: colour: unknown key 'colour'; valid keys: {valid}",
        f"{p}: controllers.inftsmc.zeta: zeta = -1 is outside its valid range (0, inf); source: (16), (19)",
    ]


def test_the_cli_prints_the_three_and_exits_2(tmp_path, capsys):
    from ftclab.cli.root import main

    text = edit(edit(fault_text(), "duration = 10.0", "duration = -1.0"), "[controllers.ntsmc]", "[controllers.nstmc]")
    p = write(tmp_path, edit(text, "seed = 0", "seed = 0\nsteps = 3"))
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert [line.split(": ")[2] for line in err] == ["sim.duration", "sim.steps", "controllers.nstmc"], err
    assert "unknown controller 'nstmc'" in err[2]


def test_a_check_that_needs_an_invalid_section_is_skipped_and_only_it():
    # A planar plant whose lengths do not match its masses: no joint count, so q0's and the reference's
    # lengths and the expressions go unchecked; the gains are still checked (but for per-joint lengths).
    data = minimal(plant={"model": "planar", "masses": [1.0, 1.0], "lengths": [1.0], "com": [0.5, 0.5],
                          "inertias": [0.1, 0.1], "q0": [0.0, 0.0, 0.0]},
                   controllers={"inftsmc": {"zeta": -1.0}})
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, file="f.toml")
    fields = [e.field for e in info.value.errors]
    assert fields == ["plant", "controllers.inftsmc.zeta"], info.value.lines()
    # The same plant valid: the three-entry q0 is an error too (2 joints).
    data["plant"]["lengths"] = [1.0, 1.0]
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, file="f.toml")
    assert [e.field for e in info.value.errors] == ["plant.q0", "controllers.inftsmc.zeta"]


def test_a_bad_sim_leaves_the_actuators_against_the_step_unchecked_not_the_gains():
    # A delay of 1.5 steps is an error against a valid step; with the step itself invalid it cannot be judged.
    data = minimal(actuators={"delay": 1.5e-4}, controllers={"inftsmc": {"gamma": 2.0}})
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, file="f.toml")
    assert [e.field for e in info.value.errors] == ["actuators.delay", "controllers.inftsmc.gamma"]
    data["sim"]["step"] = -1.0
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, file="f.toml")
    assert [e.field for e in info.value.errors] == ["sim.step", "controllers.inftsmc.gamma"]


def test_every_name_of_the_module_is_still_exported():
    """ftclab.sim.scenario was one module: every name it defined or re-exported is still importable from it."""
    import ftclab.sim.scenario as S

    names = """ActuatorConfig ControllerConfig DisturbanceConfig FaultConfig FloatList INPUT_LIMITS_DOC LawSpec
    MAX_BUFFER_BYTES MAX_DEPTH MAX_FILE_BYTES MAX_STEPS MAX_STEPS_TEXT MetricsConfig NotRegular PayloadConfig
    PlanarPlant PlantConfig ReferenceConfig Scenario ScenarioError SensorConfig SetpointReference SimConfig
    SinusoidReference Strict TomlLimit TooLarge TwoLinkToolPlant UrdfPlant check_name data_too_deep dump_toml
    expression_fields how_to_load laws load_scenario loads parse_scenario parse_toml read_input read_regular
    read_toml resolve_controllers resolved_dict resolved_toml set_override toml_limit_error toml_value""".split()
    assert [n for n in names if not hasattr(S, n)] == []
    assert set(names) <= set(S.__all__)


def test_every_kind_of_error_at_once(tmp_path):
    """One of each: the schema's (an unknown top-level key), a shape (q0), [model]'s, a gain's and the memory's
    (1e5 s logged at 1 kHz: 1e8 rows, tests/sim/test_input_limits.py), in CHECKS order after the schema's."""
    text = fault_text()
    for change in [("[sim]", "colour = 1\n[sim]"), ("duration = 10.0", "duration = 1e5"),
                   ("q0 = [0.0, 0.0]", "q0 = [0.0, 0.0, 0.0]"),
                   ("[controllers.inftsmc]", "[model]\nmass = 2.0\n[controllers.inftsmc]\nzeta = -1")]:
        text = edit(text, *change)
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    assert [e.field for e in info.value.errors] == ["colour", "plant.q0", "model.mass", "controllers.inftsmc.zeta",
                                                    "sim.log_period"], info.value.lines()
    assert "GiB of buffers" in info.value.errors[-1].message
