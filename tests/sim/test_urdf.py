"""URDF arms against Pinocchio, the independent implementation: RNEA, CRBA, kinematics, a falling arm, energy.

Pinocchio (``pin``) and example-robot-data are in the dev extra; without them these tests skip.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from numba import njit  # noqa: E402

from ftclab.errors import ScenarioError  # noqa: E402
from ftclab.sim.plants import PW_ROWS, urdf  # noqa: E402
from ftclab.sim.rigidbody import rnea_crba  # noqa: E402
from ftclab.sim.urdf import ROBOTS, load_arm, pinocchio_q, reduced_model, robots_root  # noqa: E402

TILTED = Path(__file__).resolve().parents[1] / "data" / "tilted_arm.urdf"
ARMS = {"panda": dict(robot="panda"), "ur5": dict(robot="ur5"), "tilted": dict(urdf=TILTED)}


def arm_and_model(key: str, **kw):
    arm = load_arm(**ARMS[key], **kw)
    return arm, reduced_model(arm, pin)


def pin_dynamics(arm, model, data, q, qd):
    """Pinocchio's M (full) and h = rnea(q, q̇, 0) + D q̇ at joint angles q."""
    pq = pinocchio_q(arm, model, q)
    M = pin.crba(model, data, pq)
    M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle
    return M, pin.rnea(model, data, pq, qd, np.zeros(arm.n)) + arm.damping * qd


@pytest.mark.parametrize("key", list(ARMS))
def test_rnea_and_crba_match_pinocchio(key):
    # Both compute the same sums of products in another order: rounding differences are ~1e-14 of
    # the largest terms (M ≈ 1 kg m², G ≈ 100 N m); 1e-10 leaves room and still fails any wrong term.
    arm, model = arm_and_model(key)
    data = model.createData()
    rng = np.random.default_rng(3)
    M = np.empty((arm.n, arm.n))
    h = np.empty(arm.n)
    pw = np.empty((PW_ROWS, arm.n))
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, arm.n)
        qd = rng.uniform(-4.0, 4.0, arm.n)
        rnea_crba(arm.pp, q, qd, M, h, pw)
        Mp, hp = pin_dynamics(arm, model, data, q, qd)
        assert np.abs(M - Mp).max() <= 1e-10
        assert np.abs(h - hp).max() <= 1e-10


@pytest.mark.parametrize("key", list(ARMS))
def test_frames_match_pinocchio_placements(key):
    arm, model = arm_and_model(key)
    data = model.createData()
    plant = urdf(arm)
    ee = model.getFrameId(arm.ee_frame)
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, arm.n)
        pin.framesForwardKinematics(model, data, pinocchio_q(arm, model, q))
        Rw, pos = plant.frames(q)
        for i in range(arm.n):
            assert np.abs(pos[i] - data.oMi[i + 1].translation).max() <= 1e-12
            # our joint frame i is Pinocchio's turned so that its axis is +z
            assert np.abs(Rw[i] - data.oMi[i + 1].rotation @ arm.axis_turn[i]).max() <= 1e-12
        assert np.abs(plant.end_effector(q) - data.oMf[ee].translation).max() <= 1e-12


def test_end_effector_frames_of_the_shipped_arms():
    assert load_arm(robot="panda").ee_frame == "panda_hand_tcp"
    assert load_arm(robot="ur5").ee_frame == "tool0"


@njit(cache=True)
def _rk4_passive(pp, q0, qd0, h, steps):  # pragma: no cover - jitted
    """ftclab's side: M q̈ + h(q, q̇) = 0 by RK4; returns q at the end."""
    n = q0.shape[0]
    x = np.concatenate((q0, qd0))
    M = np.empty((n, n))
    hb = np.empty(n)
    pw = np.empty((40, n))
    k = np.empty((4, 2 * n))
    for _ in range(steps):
        for st in range(4):
            c = 0.0 if st == 0 else (h if st == 3 else 0.5 * h)
            xs = x + c * k[st - 1] if st > 0 else x.copy()
            rnea_crba(pp, xs[:n].copy(), xs[n:].copy(), M, hb, pw)
            k[st, :n] = xs[n:]
            k[st, n:] = np.linalg.solve(M, -hb)
        x = x + h / 6.0 * (k[0] + 2.0 * k[1] + 2.0 * k[2] + k[3])
    return x[:n]


def _pin_rk4_passive(arm, model, q0, qd0, h, steps):
    """Pinocchio's side: q̈ = aba(q, q̇, -D q̇), RK4 in the same step (joint angles as in ftclab)."""
    data = model.createData()
    n = arm.n

    def f(x):
        q, qd = x[:n], x[n:]
        return np.concatenate([qd, pin.aba(model, data, pinocchio_q(arm, model, q), qd, -arm.damping * qd)])

    x = np.concatenate([q0, qd0])
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x[:n]


@pytest.mark.parametrize("key", ["panda", "ur5"])
def test_falling_arm_matches_pinocchio_aba(key):
    # A falling arm is chaotic: rounding differences of 1e-16 grow; two independent implementations
    # agreed to 5e-10 rad over 2 s (the measurement; 1.5e-9 measured later), to 1.3e-12 rad over
    # the 1 s run here (measured: Panda; UR5 4e-15), so 1e-8 rad fails any modelling error (Pinocchio's
    # link 3 made 1% heavier: 0.66 rad apart after the 1 s on the Panda, 0.013 on the UR5) but not
    # rounding. 1 s, not 2: the arm falls as far (> 0.5 rad) and Pinocchio's side, a Python loop, costs
    # half (1 s of CPU an arm).
    arm, model = arm_and_model(key)
    rng = np.random.default_rng(5)
    q0 = np.clip(rng.uniform(-1.0, 1.0, arm.n), arm.lower + 0.1, arm.upper - 0.1)
    qd0 = rng.uniform(-0.5, 0.5, arm.n)
    h, steps = 1e-4, 10000  # 1 s at the kernel's default step
    ours = _rk4_passive(arm.pp, q0, qd0, h, steps)
    theirs = _pin_rk4_passive(arm, model, q0, qd0, h, steps)
    assert np.abs(ours - q0).max() > 0.5  # it really fell
    assert np.abs(ours - theirs).max() <= 1e-8


@njit(cache=True)
def _energy_run(pp, q0, h, steps, every):  # pragma: no cover - jitted
    """RK4 of the passive arm; returns (q, q̇) every ``every`` steps and ∫ q̇ᵀ D q̇ dt (trapezoid on steps)."""
    n = q0.shape[0]
    x = np.concatenate((q0, np.zeros(n)))
    M = np.empty((n, n))
    hb = np.empty(n)
    pw = np.empty((40, n))
    k = np.empty((4, 2 * n))
    rows = steps // every + 1
    out = np.empty((rows, 2 * n))
    d = np.array([pp[4 + 24 * i + 23] for i in range(n)])
    diss = 0.0
    out[0] = x
    for s in range(steps):
        p0 = np.sum(d * x[n:] ** 2)
        for st in range(4):
            c = 0.0 if st == 0 else (h if st == 3 else 0.5 * h)
            xs = x + c * k[st - 1] if st > 0 else x.copy()
            rnea_crba(pp, xs[:n].copy(), xs[n:].copy(), M, hb, pw)
            k[st, :n] = xs[n:]
            k[st, n:] = np.linalg.solve(M, -hb)
        x = x + h / 6.0 * (k[0] + 2.0 * k[1] + 2.0 * k[2] + k[3])
        diss += 0.5 * h * (p0 + np.sum(d * x[n:] ** 2))
        if (s + 1) % every == 0:
            out[(s + 1) // every] = x
    return out, diss


def _energies(plant, traj):
    n = plant.n
    return np.array([plant.kinetic(x[:n], x[n:]) + plant.potential(x[:n]) for x in traj])


@pytest.mark.parametrize("key", ["panda", "ur5"])
def test_passive_arm_without_damping_conserves_energy(key):
    # RK4's energy error is O(h⁴) per unit time; at h = 1e-4 s over 2 s of a falling arm (|q̇| up to
    # ~10 rad/s) it is ~1e-12 of the kinetic energy reached, plus rounding; 1e-9 of it fails a
    # potential inconsistent with the RNEA's gravity (a 1e-6 error in g alone drifts by 1e-6).
    arm = load_arm(**ARMS[key], joint_damping=False)
    plant = urdf(arm)
    q0 = np.clip(np.full(arm.n, 0.4), arm.lower + 0.1, arm.upper - 0.1)
    traj, _ = _energy_run(arm.pp, q0, 1e-4, 20000, 200)
    E = _energies(plant, traj)
    KE = max(plant.kinetic(x[: arm.n], x[arm.n :]) for x in traj)
    assert KE > 1.0  # it really swings
    assert np.abs(E - E[0]).max() / KE < 1e-9


def test_damping_dissipates_what_it_should():
    # With the URDF's damping D, E(t) + ∫ q̇ᵀ D q̇ dt stays E(0): the damping is exactly the viscous
    # friction τ_f = -D q̇. The trapezoid on 1e-4 s steps is exact to ~1e-9 of the dissipated energy.
    arm = load_arm(urdf=TILTED)
    plant = urdf(arm)
    traj, diss = _energy_run(arm.pp, np.array([0.3, 0.5, -0.4, 0.8, -0.6, 0.4, 0.7]), 1e-4, 20000, 20000)
    E = _energies(plant, traj)
    assert diss > 0.1  # the damping really acts (J)
    assert abs(E[-1] + diss - E[0]) < 1e-6 * diss


def test_payload_is_a_point_mass_on_the_last_link():
    # Pinocchio's model with the same point mass added to the last joint's body is the reference.
    com = (0.01, -0.02, 0.15)
    arm = load_arm(robot="panda", payload_mass=1.5, payload_com=com)
    model = reduced_model(arm, pin)
    last = model.njoints - 1
    model.inertias[last] = model.inertias[last] + pin.Inertia(1.5, np.array(com), np.zeros((3, 3)))
    bare = load_arm(robot="panda")
    data = model.createData()
    q = np.array([0.1, -0.3, 0.2, -1.5, 0.3, 1.2, -0.4])
    qd = np.array([0.2, -0.1, 0.3, 0.1, -0.2, 0.4, 0.1])
    Mp, hp = pin_dynamics(arm, model, data, q, qd)
    got = urdf(arm)
    assert np.abs(got.mass_matrix(q) - Mp).max() <= 1e-10
    assert np.abs(got.bias(q, qd) - hp).max() <= 1e-10
    assert np.abs(got.gravity(q) - urdf(bare).gravity(q)).max() > 1.0  # 1.5 kg at ~0.5 m: N m


def test_gravity_setting_and_locking():
    arm = load_arm(robot="panda", g=0.0, joint_damping=False)
    plant = urdf(arm)
    assert np.abs(plant.gravity(np.full(7, 0.3))).max() == 0.0
    assert [nm for nm, _ in arm.locked] == ["panda_finger_joint1", "panda_finger_joint2"]
    assert not arm.damping.any()
    # Locking a revolute joint too: 6 joints left, the locked one at 0 (inside its limits).
    six = load_arm(robot="panda", locked_joints=["panda_finger_joint1", "panda_finger_joint2", "panda_joint7"])
    assert six.n == 6 and six.locked[-1] == ("panda_joint7", 0.0)
    # Position limits at the URDF's values (panda_joint4: -3.0718 .. -0.0698 rad).
    assert (arm.lower[3], arm.upper[3]) == (-3.0718, -0.0698)
    assert list(arm.effort) == [87.0] * 4 + [12.0] * 3


def test_a_prismatic_joint_left_moving_is_one_clear_error():
    with pytest.raises(ScenarioError) as err:
        load_arm(robot="panda", locked_joints=["panda_finger_joint1"])
    assert "panda_finger_joint2" in str(err.value) and "revolute joints only" in str(err.value)
    assert err.value.field == "plant.locked_joints"
    with pytest.raises(ScenarioError, match="no joint 'nope'"):
        load_arm(robot="panda", locked_joints=["nope"])


def test_unknown_robot_and_missing_file():
    with pytest.raises(ScenarioError, match="did you mean 'panda'"):
        load_arm(robot="pandas")
    with pytest.raises(ScenarioError, match="no such URDF file"):
        load_arm(urdf=TILTED.with_name("missing.urdf"))


def test_without_pinocchio_a_urdf_plant_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "pinocchio", None)  # import pinocchio now raises ImportError
    with pytest.raises(ScenarioError) as err:
        load_arm(urdf=TILTED)
    assert "pip install 'ftclab[robots]'" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("robot", list(ROBOTS))
def test_every_listed_robot_builds(robot):
    assert robots_root() is not None
    arm = load_arm(robot=robot)
    M = urdf(arm).mass_matrix(np.zeros(arm.n))
    assert np.linalg.eigvalsh(M).min() > 0


def test_cli_robots_lists_the_arms_with_their_licences(capsys):
    from ftclab.cli import main

    assert main(["robots", "--json"]) == 0
    rows = {r["name"]: r for r in __import__("json").loads(capsys.readouterr().out)}
    assert set(rows) == set(ROBOTS)
    # The licences example-robot-data's READMEs state (docs/robots.md); Panda also ships its LICENSE file.
    assert rows["panda"]["licence"] == "Apache-2.0" and rows["ur5"]["licence"] == "BSD"
    assert (rows["panda"]["joints"], rows["ur5"]["joints"]) == (7, 6)
    assert rows["panda"]["locked"] == ["panda_finger_joint1", "panda_finger_joint2"]
    assert (Path(rows["panda"]["urdf"]).parents[1] / "LICENSE").read_text().lstrip().startswith("Apache License")
