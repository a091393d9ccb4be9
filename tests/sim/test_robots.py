"""URDF arms in the closed loop: the shipped scenarios, the engine against Pinocchio and the hand loop,
position and effort limits, the schema's errors, every controller on the Panda.

Needs the extra ``robots`` (Pinocchio, example-robot-data): skipped without it.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from ftclab.errors import ScenarioError  # noqa: E402
from ftclab.sim.build import build  # noqa: E402
from ftclab.sim.engine import simulate  # noqa: E402
from ftclab.sim.metrics import result_metrics  # noqa: E402
from ftclab.sim.scenario import parse_scenario, read_toml, resolved_toml  # noqa: E402
from ftclab.sim.urdf import pinocchio_q, reduced_model  # noqa: E402
from helpers import SCENARIOS, single_error  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TILTED = Path(__file__).resolve().parents[1] / "data" / "tilted_arm.urdf"
HOME = [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]


def scenario(name: str, **sim) -> dict:
    data = read_toml(SCENARIOS / f"{name}.toml")
    data["sim"].update(sim)
    return data


def specs_of(data: dict, file: str | None = None):
    sc, ctrls = parse_scenario(copy.deepcopy(data), file=file)
    return build(sc, ctrls, file)


def passive(robot: str, q0: list[float], duration: float) -> dict:
    """The arm under zero torque, no disturbance or fault, logged at every step."""
    return {"name": "passive", "sim": {"duration": duration, "log_period": 1e-4, "control_period": 1e-4},
            "plant": {"model": "urdf", "robot": robot, "q0": q0},
            "reference": {"kind": "setpoint", "position": q0}, "controllers": {"zero": {}}}


@pytest.mark.parametrize("robot,q0", [("panda", [0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.0]),
                                      ("ur5", [0.3, -1.2, 1.0, -0.8, 0.5, 0.2])])
def test_the_engine_drops_an_arm_like_pinocchio_aba(robot, q0):
    # The kernel's RK4 on the plant against Pinocchio's aba in RK4 of the same step: a falling arm is
    # chaotic: from this pose the two agree to 2.7e-10 rad over 2 s (UR5: 3e-13; from the ready pose
    # the Panda amplifies rounding to 2.5e-9), so 1e-8 fails any modelling
    # error (a wrong term moves the arm by degrees) but not rounding.
    (spec,) = specs_of(passive(robot, q0, 2.0))
    r = simulate(spec)
    arm = spec.plant.arm
    model = reduced_model(arm, pin)
    data = model.createData()

    def f(x):
        q, qd = x[: arm.n], x[arm.n :]
        return np.concatenate([qd, pin.aba(model, data, pinocchio_q(arm, model, q), qd, -arm.damping * qd)])

    x = np.concatenate([q0, np.zeros(arm.n)])
    h = spec.h
    for _ in range(spec.n_steps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert r.status == "ok" and np.abs(r.signals["q"][-1] - q0).max() > 0.5  # it fell
    assert np.abs(r.signals["q"][-1] - x[: arm.n]).max() <= 1e-8


def test_the_engine_matches_the_hand_written_loop():
    # ftclab.dev.robothand writes panda_fault under INFTSMC out by hand (the same RNEA/CRBA and solve,
    # another controller and fault code). Continuous: they agree to rounding, 1.8e-9 rad over 2 s through
    # the fault (measured), so 1e-8 fails any difference of formula (a gain, a term, a fault's sign).
    # Sampled at 1 kHz the law chatters and amplifies rounding (4e-13 at 0.24 s, 3e-4 at 2 s): there
    # the first 0.2 s, where they agree to 2e-13, check the sample-and-hold timing (a step off: 1e-5).
    from ftclab.dev import robothand

    data = scenario("panda_fault", duration=2.0)
    data["controllers"] = {"inftsmc": data["controllers"]["inftsmc"]}
    (spec,) = specs_of(data)
    np.testing.assert_array_equal(spec.ref[0], robothand.HOME)
    np.testing.assert_array_equal(spec.ref[1], robothand.AMP)
    np.testing.assert_array_equal(spec.ref[2], robothand.OMEGA_REF)
    np.testing.assert_array_equal(spec.tau_lim, robothand.EFFORT)
    for sampled, until, bound in ((False, 2.0, 1e-8), (True, 0.2, 1e-10)):
        spec = specs_of({**data, "sim": {**data["sim"], "mode": "sampled" if sampled else "continuous"}})[0]
        r = simulate(spec)
        e_hand, _ = robothand.run(spec.plant.pp, 2.0, sampled=sampled)
        assert r.status == "ok"
        rows = r.t <= until + 1e-9
        assert np.abs(r.signals["e"][rows] - e_hand[rows]).max() <= bound


@pytest.mark.parametrize("name", ["panda_fault", "panda_tloe", "ur5_fault"])
def test_shipped_scenarios_track_through_the_fault(name):
    # 2 s: the faults start at 1 s. The shipped gains keep every controller within 0.05 rad of the
    # reference after the fault, except the plain INFTSMC of panda_tloe, whose elbow actuator is gone.
    for spec in specs_of(scenario(name, duration=2.0)):
        label = spec.label
        r = simulate(spec)
        m = result_metrics(r, spec)
        assert r.status == "ok", label
        lost = name == "panda_tloe" and label == "inftsmc"
        worst = m["overall"]["max_abs_e_after_fault"]
        assert (worst > 0.05) if lost else (worst < 0.05), (label, worst)
        assert m["limits"]["first"] is None or lost, (label, m["limits"])
        np.testing.assert_array_equal(spec.tau_lim, spec.plant.arm.effort)  # torque_limit = "urdf"
        if name != "panda_tloe":  # no backup torque: τ is the primary actuators', saturated at the effort limits
            assert (np.abs(r.signals["tau"]) <= spec.tau_lim).all(), label


def test_every_controller_is_stable_on_the_panda_in_both_modes():
    # Every built-in law and the example plugin with the gains panda_fault ships (INFTSMC ζ = 60,
    # β = 20, the others their defaults), 2 s through the fault, continuous and sampled at 1 kHz; 0.2 rad
    # bounds the worst of them (asta: 0.13 rad, measured) and fails any divergence.
    from ftclab.sim.registry import builtins, load_file

    load_file(ROOT / "examples" / "ismc.py")
    base = scenario("panda_fault", duration=2.0)
    base["controllers"] = {"inftsmc": {"zeta": 60.0, "beta": 20.0}, "inftsmc_redundant": {"zeta": 60.0, "beta": 20.0},
                           "nftsmc": {}, "ntsmc": {}, "computed_torque": {}, "sta": {}, "asta": {},
                           "fixed_time_ntsm": {}, "ismc": {}}
    assert set(builtins()) - {"zero"} <= {c.get("type", k) for k, c in base["controllers"].items()}  # none left out
    for mode in ("continuous", "sampled"):
        for spec in specs_of({**base, "sim": {**base["sim"], "mode": mode}}):
            r = simulate(spec)
            m = result_metrics(r, spec)
            assert r.status == "ok", (mode, spec.label)
            assert m["overall"]["max_abs_e_after_fault"] < 0.2, (mode, spec.label)


def test_leaving_the_position_limits_is_reported_and_can_stop_the_run():
    # The Panda without torque falls: joint 4 (limits -3.0718 .. -0.0698 rad) starts 0.05 rad inside
    # its upper limit and folds out past it. The report names the first sample beyond a limit; the
    # enforced run stops at the step its q crossed, which the logged trajectory (every step) shows.
    q0 = [0.0, 0.3, 0.0, -0.12, 0.0, 1.5, 0.0]
    data = passive("panda", q0, 1.0)
    (spec,) = specs_of(data)
    r = simulate(spec)
    m = result_metrics(r, spec)
    lo, hi = spec.qlo, spec.qhi
    q = r.signals["q"]
    beyond = np.maximum(q - hi, lo - q)
    i, j = np.argwhere(beyond > 0)[0]
    first = m["limits"]["first"]
    assert (first["t"], first["joint"], first["by"]) == (pytest.approx(r.t[i]), j + 1, pytest.approx(beyond[i, j]))
    assert m["limits"]["max"] == pytest.approx(beyond.max())
    assert m["per_joint"]["limit_violation"][j] > 0

    data["sim"]["enforce_position_limits"] = True
    (spec,) = specs_of(data)
    stopped = simulate(spec)
    ms = result_metrics(stopped, spec)
    assert stopped.status == "limit"
    assert stopped.t_stop == pytest.approx(r.t[i])  # the first step beyond the limit
    assert ms["limits"]["first"]["joint"] == j + 1 and ms["limits"]["first"]["by"] == pytest.approx(beyond[i, j])
    np.testing.assert_array_equal(stopped.signals["q"], q[: stopped.signals["q"].shape[0]])


def test_schema_errors_are_one_line_each():
    base = passive("panda", HOME, 0.1)
    cases = [
        ({"plant": {"model": "urdf", "q0": HOME}}, "plant", "exactly one of robot"),
        ({"plant": {"model": "urdf", "robot": "panda", "urdf": "x.urdf"}}, "plant", "exactly one of robot"),
        ({"plant": {"model": "urdf", "robot": "pandas"}}, "plant.robot", "did you mean 'panda'"),
        ({"plant": {"model": "urdf", "robot": "panda", "q0": [0.0] * 9}}, "plant.q0", "has 9 entries, the plant has 7"),
        ({"plant": {"model": "urdf", "robot": "panda", "payload": {"mass": 1.0, "com": [0, 0]}}}, "plant.payload.com",
         "has 2 entries"),
        ({"plant": {"model": "urdf", "robot": "panda", "locked_joints": ["panda_finger_joint1"]}},
         "plant.locked_joints", "revolute joints only"),
    ]
    for patch, field, text in cases:
        with pytest.raises(ScenarioError) as err:
            parse_scenario({**copy.deepcopy(base), **patch})
        lines = err.value.lines()
        assert len(lines) == 1 and field in lines[0] and text in lines[0], lines
    two_link = {"name": "t", "plant": {"model": "two_link_tool"}, "actuators": {"torque_limit": "urdf"},
                "sim": {"enforce_position_limits": True}, "reference": {"kind": "setpoint", "position": [0.0, 0.0]},
                "controllers": {"zero": {}}}
    with pytest.raises(ScenarioError) as err:
        parse_scenario(two_link)
    fields = [e.field for e in err.value.errors]
    assert fields == ["actuators.torque_limit", "sim.enforce_position_limits"]


def test_a_urdf_of_ones_own_relative_to_the_scenario(tmp_path):
    # plant.urdf is read relative to the scenario file and stored absolute in the resolved scenario.
    (tmp_path / "arms").mkdir()
    (tmp_path / "arms" / "tilted.urdf").write_bytes(TILTED.read_bytes())
    file = tmp_path / "s.toml"
    data = {"name": "own", "sim": {"duration": 0.2}, "plant": {"model": "urdf", "urdf": "arms/tilted.urdf"},
            "reference": {"kind": "setpoint", "position": [0.0] * 7}, "controllers": {"computed_torque": {}}}
    sc, ctrls = parse_scenario(data, file=str(file))
    assert sc.plant.urdf == str(tmp_path / "arms" / "tilted.urdf")
    assert f'urdf = "{tmp_path / "arms" / "tilted.urdf"}"' in resolved_toml(sc, ctrls)
    (spec,) = build(sc, ctrls)  # its run: tests/sim/test_urdf.py's checks of the same arrays
    assert spec.n == 7 and spec.plant.arm.joint_names == tuple(f"j{i}" for i in range(1, 8))


def test_cli_run_of_panda_fault_shows_the_limits(tmp_path):
    res = subprocess.run([sys.executable, "-m", "ftclab", "run", str(SCENARIOS / "panda_fault.toml"), "--set",
                          "sim.duration=0.3", "--only", "inftsmc", "--runs-dir", str(tmp_path), "--json"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    m = out["metrics"]["inftsmc"] if "metrics" in out else out
    assert m["limits"] == {"first": None, "worst": None, "max": 0.0}
    res = subprocess.run([sys.executable, "-m", "ftclab", "run", str(SCENARIOS / "panda_fault.toml"), "--set",
                          "sim.duration=0.3", "--only", "inftsmc", "--runs-dir", str(tmp_path)],
                         capture_output=True, text=True)
    assert res.returncode == 0 and "limits" in res.stdout and "within" in res.stdout, res.stdout
    res = subprocess.run([sys.executable, "-m", "ftclab", "validate", str(SCENARIOS / "panda_fault.toml"),
                          "--set", "plant.robot=pandas"], capture_output=True, text=True)
    single_error(res.returncode, res.stderr, "panda_fault.toml", "plant.robot", "did you mean 'panda'")
