"""URDF input hardening (issue "Hardening", items 14 and 15): a URDF that is not a physical arm, and a
locked joint named twice, are refused by ``ftclab run`` with exit 2 and one line per problem naming the
scenario file, the field, the URDF and the link or joint, and nothing is stored.

Pinocchio took all of these: a negative mass, an inertia with a negative principal moment, lower > upper
limits, a zero axis (M = 0: the run divides by it), a negative damping; it refused a negative effort
with a line that named no joint, and its parser's reasons went to stderr as extra lines.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("pinocchio")

from ftclab.cli import main  # noqa: E402

TILTED = Path(__file__).resolve().parents[1] / "data" / "tilted_arm.urdf"

# One moving link, each number a placeholder; its values below are those of a 1 kg rod-like body,
# 0.2 m from a vertical axis, inside its limits, with positive moments that satisfy the triangle inequality.
URDF = """<?xml version="1.0"?>
<robot name="r">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="{com}"/><mass value="{m}"/>
    <inertia ixx="{ixx}" ixy="{ixy}" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial></link>
  <link name="tool"><inertial><mass value="0"/>
    <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="{parent}"/><child link="l1"/>
    <axis xyz="{axis}"/><limit lower="{lo}" upper="{hi}" effort="{effort}" velocity="1"/>
    <dynamics damping="{damping}"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="l1"/><child link="tool"/></joint>
</robot>
"""
GOOD = dict(com="0.2 0 0", m="1", ixx="0.01", ixy="0", iyy="0.01", izz="0.015", axis="0 0 1", lo="-1", hi="1",
            effort="10", damping="0.1", parent="base")

SCENARIO = """name = "u"
[sim]
duration = 0.01
[plant]
model = "urdf"
urdf = "arm.urdf"
[reference]
kind = "setpoint"
position = [0.0]
[controllers.computed_torque]
"""


def _files(tmp_path: Path, **change: str) -> tuple[Path, Path]:
    (tmp_path / "arm.urdf").write_text(URDF.format(**{**GOOD, **change}))
    scenario = tmp_path / "s.toml"
    scenario.write_text(SCENARIO)
    return scenario, tmp_path / "arm.urdf"


def _refused(capfd: pytest.CaptureFixture[str], scenario: Path, runs: Path) -> list[str]:
    """``ftclab run``: exit 2, only ``error:`` lines on the process's stderr (fd 2), no run stored."""
    code = main(["run", str(scenario), "--runs-dir", str(runs)])
    err = capfd.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert err and all(line.startswith("error: ") for line in err), err
    assert not runs.exists() or not any(runs.iterdir())
    return err


CASES = [
    ("negative mass", dict(m="-1"), "link 'l1': mass -1 kg is negative"),
    ("mass 0 with an inertia", dict(m="0"), "link 'l1': mass 0 kg with a non-zero inertia"),
    ("a negative principal moment", dict(ixx="-0.01"),
     "link 'l1': inertia has a negative principal moment: its principal moments are -0.01, 0.01, 0.015 kg m²"),
    # 0.01 + 0.01 < 0.05: no mass distribution has these moments
    ("triangle inequality", dict(izz="0.05"), "link 'l1': inertia's principal moments 0.01, 0.01, 0.05 kg m² break "
     "the triangle inequality"),
    # off-diagonal 0.02 > the diagonal 0.01: moments 0.01 ± 0.02, one negative
    ("products of inertia too large", dict(ixy="0.02"), "link 'l1': inertia has a negative principal moment"),
    ("lower above upper", dict(lo="1", hi="-1"), "joint 'j1': lower limit 1 rad is above its upper limit -1 rad"),
    ("zero axis", dict(axis="0 0 0"), "joint 'j1': axis 0 0 0 has no direction"),
    # 1e-200 squared underflows to 0 in float64: Pinocchio would normalise it to nan
    ("axis that underflows", dict(axis="0 0 1e-200"), "joint 'j1': axis 0 0 1e-200 has no direction"),
    ("negative effort", dict(effort="-5"), "joint 'j1': effort limit -5 N m is negative"),
    ("negative damping", dict(damping="-0.1"), "joint 'j1': damping -0.1 N m s is negative"),
    ("nan mass", dict(m="nan"), "link 'l1': mass 'nan' is not finite"),
    ("inf limit", dict(hi="inf"), "joint 'j1': limit upper 'inf' is not finite"),
    ("a word for a number", dict(izz="heavy"), "link 'l1': inertia izz 'heavy' is not a number"),
    # a point mass (no inertia of its own) on the joint's axis: M = 0, the acceleration undefined
    ("moves no inertia", dict(com="0 0 0.2", ixx="0", iyy="0", izz="0"),
     "joint 'j1' moves no inertia: the links after it have no mass off its axis"),
]


@pytest.mark.parametrize("change, expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_urdf_that_is_not_a_physical_arm_is_refused(capfd, tmp_path, change, expected):
    scenario, urdf = _files(tmp_path, **change)
    err = _refused(capfd, scenario, tmp_path / "runs")
    assert len(err) == 1, err
    assert err[0].startswith(f"error: {scenario}: plant.urdf: {urdf}: {expected}"), err[0]


def test_physical_arms_pass(capfd, tmp_path):
    """The base arm, a point mass off the axis (no inertia of its own), a flat plate on its bound
    (I_zz = I_xx + I_yy) and a massless frame link (mass and inertia 0, as Panda's panda_link8)."""
    from ftclab.sim.urdf import urdf_problems

    for change in ({}, dict(ixx="0", iyy="0", izz="0"), dict(ixx="0.004", iyy="0.006", izz="0.01")):
        scenario, _ = _files(tmp_path, **change)
        assert main(["validate", str(scenario)]) == 0, (change, capfd.readouterr().err)
        capfd.readouterr()
    assert urdf_problems(TILTED) == []


def test_every_problem_of_a_file_is_reported(capfd, tmp_path):
    scenario, urdf = _files(tmp_path, m="-1", lo="2", hi="1", damping="-1")
    err = _refused(capfd, scenario, tmp_path / "runs")
    assert [line.split(f"{urdf}: ", 1)[1].split(":")[0] for line in err] == ["link 'l1'", "joint 'j1'", "joint 'j1'"]


def test_the_parser_s_reason_is_the_one_line(capfd, tmp_path):
    """urdfdom wrote its reason to fd 2 in lines of its own and the error said only "not a valid URDF model"."""
    scenario, urdf = _files(tmp_path, parent="nope")
    err = _refused(capfd, scenario, tmp_path / "runs")
    assert len(err) == 1 and err[0].startswith(f"error: {scenario}: plant.urdf: {urdf}: Pinocchio cannot read it: "
                                               "Failed to build tree: parent link [nope] of joint [j1] not found"), err


def test_a_urdf_effort_of_0_as_the_torque_limit_is_refused(capfd, tmp_path):
    scenario, _ = _files(tmp_path, effort="0")
    assert main(["validate", str(scenario)]) == 0  # a URDF may leave the effort out (0) ...
    capfd.readouterr()
    scenario.write_text(SCENARIO + '[actuators]\ntorque_limit = "urdf"\n')
    err = _refused(capfd, scenario, tmp_path / "runs")  # ... but not as the joint's torque limit
    assert err == [f"error: {scenario}: actuators.torque_limit: \"urdf\": the URDF's effort limit of joint 'j1' is "
                   "0 N m, it must be > 0: give the limits, N m"], err


def test_a_locked_joint_named_twice_is_one_line(capfd, tmp_path):
    """Pinocchio's buildReducedModel raised ValueError: exit 1, "internal error"."""
    scenario = tmp_path / "s.toml"
    scenario.write_text(SCENARIO.replace('"arm.urdf"', f'"{TILTED}"').replace("[0.0]", str([0.0] * 7))
                        .replace("[reference]", 'locked_joints = ["finger_joint", "finger_joint"]\n[reference]'))
    err = _refused(capfd, scenario, tmp_path / "runs")
    assert err == [f"error: {scenario}: plant.locked_joints: joint 'finger_joint' is named twice"], err
    assert main(["validate", str(scenario), "--set", 'plant.locked_joints=["finger_joint"]']) == 0


def test_a_moving_mimic_joint_is_refused(capfd, tmp_path):
    """Pinocchio reads <mimic> as an independent joint: a second revolute joint mimicking the first would be
    simulated as free, not what the URDF says. (Panda's finger_joint2 mimics finger_joint1, locked by default.)"""
    text = URDF.format(**GOOD).replace('<joint name="tool_joint" type="fixed"><parent link="l1"/><child link="tool"/>',
                                       '<joint name="j2" type="revolute"><parent link="l1"/><child link="tool"/>'
                                       '<origin xyz="0.3 0 0"/><axis xyz="0 0 1"/><mimic joint="j1"/>'
                                       '<limit lower="-1" upper="1" effort="10" velocity="1"/>')
    (tmp_path / "arm.urdf").write_text(text.replace('<mass value="0"/>\n    <inertia ixx="0" ixy="0" ixz="0" iyy="0" '
                                                    'iyz="0" izz="0"/>', '<mass value="0.5"/>\n    <inertia '
                                                    'ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>'))
    scenario = tmp_path / "s.toml"
    scenario.write_text(SCENARIO.replace("[0.0]", "[0.0, 0.0]"))
    err = _refused(capfd, scenario, tmp_path / "runs")
    assert err == [f"error: {scenario}: plant.locked_joints: joint 'j2' mimics 'j1' in arm.urdf: ftclab moves every "
                   "joint on its own; lock it with plant.locked_joints"], err
    assert main(["validate", str(scenario), "--set", 'plant.locked_joints=["j2"]', "--set",
                 "reference.position=[0.0]"]) == 0, capfd.readouterr().err
