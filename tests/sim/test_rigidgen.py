"""The rigid-body dynamics generated per robot (ftclab.sim.rigidgen) against the general rnea_crba, the
reference (itself checked against Pinocchio in test_urdf.py): bit for bit, for the plant, a model of
other masses and a model of other geometry, alone and in the closed loop.

Needs the extra ``robots`` (Pinocchio, example-robot-data) to build the arms: skipped without it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from numba import njit  # noqa: E402

from ftclab.sim import rigidgen  # noqa: E402
from ftclab.sim.exprgen import data_ptr  # noqa: E402
from ftclab.sim.plants import scaled, urdf  # noqa: E402
from ftclab.sim.rigidbody import HEAD, PW_ROWS, STRIDE, rnea_crba  # noqa: E402
from ftclab.sim.urdf import load_arm  # noqa: E402

TILTED = Path(__file__).resolve().parents[1] / "data" / "tilted_arm.urdf"
ARMS = {"panda": dict(robot="panda"), "ur5": dict(robot="ur5"), "tilted": dict(urdf=TILTED)}


@njit(cache=False)
def _call(fn, pp, q, qd, M, h, pw):  # pragma: no cover - jitted
    fn(data_ptr(pp), data_ptr(q), data_ptr(qd), data_ptr(M), data_ptr(h), data_ptr(pw))


def _same_as_reference(fn, pp: np.ndarray, states: int, seed: int) -> None:
    """fn's M and h equal rnea_crba's exactly at random states (angles over a full turn and beyond,
    rates up to 10 rad/s: every sign of every sine, cosine and product)."""
    n = int(pp[3])
    rng = np.random.default_rng(seed)
    pw = np.zeros((PW_ROWS, n))
    for _ in range(states):
        q = rng.uniform(-7.0, 7.0, n)
        qd = rng.uniform(-10.0, 10.0, n)
        M0, h0 = np.zeros((n, n)), np.zeros(n)
        rnea_crba(pp, q, qd, M0, h0, pw)
        M1, h1 = np.full((n, n), np.nan), np.full(n, np.nan)  # nan: an entry it does not write shows
        _call(fn, pp, q, qd, M1, h1, pw)
        np.testing.assert_array_equal(M1, M0)
        np.testing.assert_array_equal(h1, h0)


def _first_joints(pp: np.ndarray, n: int) -> np.ndarray:
    """The arm of pp's first n joints (parents come before children, so they are an arm of their own)."""
    out = pp[:HEAD + n * STRIDE].copy()
    out[3] = n
    return out


@pytest.mark.parametrize("key", list(ARMS))
def test_generated_dynamics_are_rnea_crba_bit_for_bit(key):
    # 300 states: a term dropped or reordered wrongly changes the last bit at almost every state.
    pp = load_arm(**ARMS[key]).pp
    _same_as_reference(rigidgen.native(pp), pp, 300, seed=11)
    _same_as_reference(rigidgen.general(), pp, 20, seed=12)


def test_a_model_of_other_masses_shares_the_function_and_reads_its_own():
    # model.scale and a payload change masses and inertias only: those are read from pp at run time,
    # so the plant's function serves the model, with the model's own numbers (checked against
    # rnea_crba on the model's pp, bit for bit).
    arm = load_arm(robot="panda")
    fn = rigidgen.native(arm.pp)
    heavier = scaled(urdf(arm), 1.3).pp
    payload = load_arm(robot="panda", payload_mass=2.0, payload_com=(0.0, 0.0, 0.1)).pp
    for pp in (heavier, payload):
        assert not np.array_equal(pp, arm.pp)
        assert rigidgen.native(pp) is fn
        _same_as_reference(fn, pp, 50, seed=13)


def test_a_model_of_other_geometry_gets_its_own_function():
    # An origin entry that was exactly 0 made 0.05 m: the plant's function would drop it, so the model
    # needs another, and that one must give the reference's result for the moved frame. (The tilted
    # arm's first 4 joints: a small function to compile.)
    plant = _first_joints(load_arm(**ARMS["tilted"]).pp, 4)
    n = 4
    pp = plant.copy()
    o = HEAD + 1 * STRIDE
    assert pp[o + 11] == 0.0
    pp[o + 11] = 0.05
    fn = rigidgen.native(pp)
    assert fn is not rigidgen.native(plant)
    _same_as_reference(fn, pp, 50, seed=14)
    M0, h0, M1, h1 = np.zeros((n, n)), np.zeros(n), np.zeros((n, n)), np.zeros(n)
    q, qd, pw = np.full(n, 0.3), np.full(n, 0.2), np.zeros((PW_ROWS, n))
    _call(rigidgen.native(plant), pp, q, qd, M0, h0, pw)  # the plant's function on the moved frame
    _call(fn, pp, q, qd, M1, h1, pw)
    assert np.abs(M1 - M0).max() > 1e-3  # the 5 cm change M by 0.06 kg m² here (measured): far above rounding


def test_a_branched_tree():
    # The tilted arm's first 4 joints with the last moved onto joint 1 (beside joint 2): joints 2 and 3 are
    # then on different branches, where M is 0 (S₂ᵀ I S₃: neither subtree holds the other's link), and both
    # codes must fill every entry (the kernel's M starts as np.empty: here nan) and agree bit for bit.
    pp = _first_joints(load_arm(**ARMS["tilted"]).pp, 4)
    pp[HEAD + 3 * STRIDE] = 1.0
    fn = rigidgen.native(pp)
    q, qd, pw = np.full(4, 0.4), np.full(4, -0.3), np.zeros((PW_ROWS, 4))
    M, h = np.full((4, 4), np.nan), np.full(4, np.nan)
    rnea_crba(pp, q, qd, M, h, pw)
    assert M[2, 3] == M[3, 2] == 0.0
    assert np.all(np.isfinite(M)) and np.all(np.linalg.eigvalsh(M) > 0.0)
    _same_as_reference(fn, pp, 50, seed=15)


def test_the_frames_turned_by_right_angles_are_exact():
    # The Panda's frames are turns of ±90° about x: URDF's rpy gives cos(π/2) = 6e-17, which load_arm
    # snaps, so that every rotation entry is exactly 0 or ±1 (the generator folds them all).
    pp = load_arm(robot="panda").pp
    for i in range(7):
        R0 = pp[HEAD + i * STRIDE + 1:HEAD + i * STRIDE + 10]
        assert set(R0.tolist()) <= {0.0, 1.0, -1.0}
        np.testing.assert_array_equal(R0.reshape(3, 3) @ R0.reshape(3, 3).T, np.eye(3))


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_the_closed_loop_logs_the_same_with_the_general_dynamics(mode, monkeypatch):
    # The kernel calls the plant's and the model's functions at three sites (sampled model, plant,
    # continuous model): with a model of other masses (model.scale) all three run, and the logs of a
    # run through the generated functions and through the general rnea_crba must be identical.
    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.sim.scenario import parse_scenario, read_toml
    from helpers import SCENARIOS

    data = read_toml(SCENARIOS / "panda_fault.toml")
    data["sim"].update(duration=0.2, mode=mode)
    data["controllers"] = {"inftsmc": data["controllers"]["inftsmc"]}
    data.setdefault("model", {})["scale"] = 1.1
    (spec,) = build(*parse_scenario(data))
    assert spec.model is not None
    generated = simulate(spec)
    monkeypatch.setattr(rigidgen, "native", lambda pp: rigidgen.general())
    reference = simulate(spec)
    assert generated.status == reference.status == "ok"
    for name in ("q", "q_dot", "u", "tau"):
        np.testing.assert_array_equal(generated.signals[name], reference.signals[name])
