"""The closed loop: invariants, analytic cases, RK4 order, modes, faults, determinism, divergence."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from ftclab.sim.build import build
from ftclab.sim.engine import simulate
from ftclab.sim.scenario import parse_scenario
from helpers import minimal, run_data, run_file, scenario_data

PLANAR3 = {"model": "planar", "masses": [1.0, 2.0, 1.5], "lengths": [1.0, 0.8, 0.6], "com": [0.5, 0.4, 0.3],
           "inertias": [0.1, 0.2, 0.05]}


def one(data, **kw):
    sc, ctrls = parse_scenario(copy.deepcopy(data))
    spec = build(sc, ctrls)[0]
    return spec, simulate(spec, **kw)


@pytest.mark.parametrize("plant", [{"model": "two_link_tool", "q0": [0.5, 0.3]},
                                   dict(PLANAR3, q0=[0.5, 0.3, 0.3])])
def test_free_arm_conserves_energy(plant):
    # RK4's global error is O((ω h)^4) per unit time; with ω ≈ 10 rad/s, h = 1e-4 s and 10 s that is
    # ~1e-10 of the energy scale, plus ~1e-11 of rounding over 1e5 steps. Measured: 1.4e-11 and 5e-12.
    n = len(plant["q0"])
    data = minimal(plant=dict(plant, qd0=[0.0] * n), sim={"duration": 10.0, "log_period": 1e-2},
                   reference={"kind": "setpoint", "position": [0.0] * n}, controllers={"zero": {}})
    spec, r = one(data)
    P = spec.plant
    q, qd = r.signals["q"], r.signals["q_dot"]
    E = np.array([P.kinetic(a, b) + P.potential(a) for a, b in zip(q, qd)])
    KE = max(P.kinetic(a, b) for a, b in zip(q, qd))
    assert KE > 10.0  # the arm really swings
    assert np.abs(E - E[0]).max() / KE < 1e-9


def _pendulum(h):
    data = minimal(plant={"model": "planar", "masses": [1.0], "lengths": [1.0], "com": [0.5],
                          "inertias": [0.1], "q0": [-1.2]},
                   sim={"duration": 2.0, "step": h, "log_period": 0.1, "control_period": h},
                   reference={"kind": "setpoint", "position": [0.0]}, controllers={"zero": {}})
    _, r = one(data)
    return np.concatenate([r.signals["q"], r.signals["q_dot"]], axis=1)


def test_rk4_is_fourth_order_and_matches_an_independent_rk4():
    # Free pendulum (planar n = 1, 0.37 rad from hanging, ω ≈ 3.7 rad/s), 2 s, error against
    # h/64. Halving h must divide the error by 2^4 = 16 (measured 16.3 and 16.1 at these steps);
    # 14.5-17.5 leaves room for the next term of the series and nothing for a 3rd-order method (8).
    ref = _pendulum(0.05 / 64)
    errs = [np.abs(_pendulum(h) - ref).max() for h in (0.05, 0.025, 0.0125)]
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(14.5 < r < 17.5 for r in ratios), ratios

    # A plain numpy RK4 of q̈ = -m g c cos q / (I + m c²) takes the same steps: rounding only.
    inertia, k = 0.1 + 0.25, 9.81 * 0.5
    f = lambda x: np.array([x[1], -k * np.cos(x[0]) / inertia])  # noqa: E731
    x, out, h = np.array([-1.2, 0.0]), [np.array([-1.2, 0.0])], 0.0125
    for i in range(160):
        k1 = f(x); k2 = f(x + h / 2 * k1); k3 = f(x + h / 2 * k2); k4 = f(x + h * k3)  # noqa: E702
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if (i + 1) % 8 == 0:
            out.append(x)
    assert np.abs(_pendulum(0.0125) - np.array(out)).max() < 1e-12


def test_computed_torque_matches_the_analytic_error_dynamics():
    # With the exact model, computed torque gives ë + kd ė + kp e = 0. kp = 100, kd = 20 is a double
    # root at -10: e(t) = (e0 + (ė0 + 10 e0) t) exp(-10 t). RK4 at h = 1e-4 is accurate to ~1e-12 here.
    e0 = np.array([0.2, -0.15])
    data = minimal(plant={"model": "two_link_tool", "q0": list(np.array([0.33, 0.41]) + e0)},
                   reference={"kind": "setpoint", "position": [0.33, 0.41]}, sim={"duration": 2.0},
                   controllers={"computed_torque": {"kp": 100.0, "kd": 20.0}})
    _, r = one(data)
    t = r.t[:, None]
    e_exact = (e0 + 10 * e0 * t) * np.exp(-10 * t)
    assert np.abs(r.signals["e"] - e_exact).max() < 1e-10


def test_computed_torque_tracks_the_paper_trajectory_to_machine_precision():
    # Starting on the reference, the exact-model loop has no error to correct: what remains is RK4
    # truncation of the reference (~(3 h)^4 ≈ 1e-14) and rounding.
    data = minimal(plant={"model": "two_link_tool", "q0": [0.33 + 0.1 * np.sin(0.54), 0.41 + 0.1 * np.sin(2.1108)],
                          "qd0": [0.3 * np.cos(0.54), 0.3 * np.cos(2.1108)]}, sim={"duration": 5.0})
    _, r = one(data)
    assert np.abs(r.signals["e"]).max() < 1e-11


def test_same_scenario_and_seed_give_identical_arrays_and_chunks_do_not_matter():
    data = scenario_data("fault", "sim.duration=1.5", "sensor.noise_q=1e-4", "sensor.noise_qd=1e-3")
    a = run_data(data)
    b = run_data(data, chunk_time=0.7)
    for label in a:
        for name, arr in a[label][0].signals.items():
            assert np.array_equal(arr, b[label][0].signals[name]), (label, name)
    c = run_data(scenario_data("fault", "sim.duration=1.5", "sensor.noise_q=1e-4", "sensor.noise_qd=1e-3",
                               "sim.seed=1"))
    assert not np.array_equal(a["inftsmc"][0].signals["e"], c["inftsmc"][0].signals["e"])


def test_sampled_mode_holds_the_torque_between_control_instants():
    data = minimal(sim={"duration": 0.05, "mode": "sampled", "control_period": 1e-3, "log_period": 1e-4},
                   controllers={"ntsmc": {}})
    _, r = one(data)
    u = r.signals["u"]
    # 10 log rows per control period; a row holds the torque of the step before it, so rows 1-10 hold the
    # command of t = 0 (row 0 its sample), rows 11-20 that of t = 1 ms, and so on
    assert np.array_equal(u[1:11], np.repeat(u[:1], 10, axis=0))
    blocks = u[1:501].reshape(50, 10, 2)
    assert np.all(blocks == blocks[:, :1, :])
    assert not np.all(blocks[1:, 0] == blocks[:-1, 0])  # and it does change at the control instants


def _rk4_mean(f, t, h, every):
    """The mean over each logging interval [t_{j-1}, t_j] (rows j >= 1 of t) of f at the RK4 stage times
    as the kernel forms them (t = k h, then + h/2 and + h), weighted 1/6, 1/3, 1/3, 1/6: what the logged
    τ averages; and whether f is one value at all of them."""
    ts = (np.arange(every * (t.size - 1)) * h).reshape(t.size - 1, every)
    f0, fm, f1 = f(ts), f(ts + 0.5 * h), f(ts + h)
    mean = ((f0 + f1 + 4 * fm) / 6.0).mean(axis=1)
    stages = np.concatenate([f0, fm, f1], axis=1)
    return mean, np.all(stages == stages[:, :1], axis=1)


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_effectiveness_bias_and_profiles_act_on_the_applied_torque(mode):
    faults = [
        {"joint": 1, "kind": "effectiveness", "effectiveness": 0.25, "start": 0.1, "end": 0.3},
        {"joint": 2, "kind": "effectiveness", "effectiveness": 0.5, "start": 0.2, "profile": "incipient", "rate": 20.0},
        {"joint": 2, "kind": "bias", "torque": 3.0, "start": 0.4},
    ]
    data = minimal(faults=faults, controllers={"computed_torque": {}}, sim={"duration": 0.5, "mode": mode})
    spec, r = one(data)
    t, u, tau = r.t, r.signals["u"], r.signals["tau"]

    def rho1(s):
        return np.where((s >= 0.1) & (s < 0.3), 0.25, 1.0)

    def rho2(s):
        return 1 - np.where(s >= 0.2, 1 - np.exp(-20 * (s - 0.2)), 0.0) * 0.5

    def bias2(s):
        return np.where(s >= 0.4, 3.0, 0.0)

    # A row of τ is the mean of ρ(t) u(t) + bias(t) over its interval (t = 0: the sample).
    assert tau[0, 0] == u[0, 0] and tau[0, 1] == u[0, 1]
    (r1, const1), (r2, const2), (b2, constb) = (_rk4_mean(f, t, spec.h, spec.log_every) for f in (rho1, rho2, bias2))
    if mode == "sampled":
        # u is held over each 1 ms interval (control period = log period): τ's mean is ρ's mean times it,
        # whatever ρ does inside, up to rounding
        assert np.allclose(tau[1:, 0], r1 * u[1:, 0], rtol=1e-12, atol=1e-9)
        assert np.allclose(tau[1:, 1], r2 * u[1:, 1] + b2, rtol=1e-12, atol=1e-9)
        assert not np.allclose(tau[1:, 1], rho2(t[1:]) * u[1:, 1] + bias2(t[1:]), rtol=1e-6)  # ρ at t_k is not it
    else:
        # u varies inside an interval: where ρ and the bias do not, τ = ρ u + bias row by row (the stage
        # values of u are not logged, so where ρ varies, here ρ2 from 0.2 s on, the sampled case is the check)
        assert const1.sum() == 500 - 2  # all but the intervals whose last stage is at a switch (0.1 s, 0.3 s)
        assert np.allclose(tau[1:, 0][const1], r1[const1] * u[1:, 0][const1], rtol=1e-12, atol=1e-9)
        c2 = const2 & constb
        assert c2.sum() == 200  # up to 0.2 s (where the incipient fault is still 0)
        assert np.allclose(tau[1:, 1][c2], r2[c2] * u[1:, 1][c2] + b2[c2], rtol=1e-12, atol=1e-9)
        assert not np.allclose(tau[1:, 0], u[1:, 0], rtol=1e-3)  # the fault is there
    fa = r.faults_active
    assert fa[:, 0].tolist() == ((t >= 0.1) & (t < 0.3)).tolist()
    assert fa[:, 2].tolist() == (t >= 0.4).tolist()


def test_faults_switching_inside_a_step_and_slicing_without_callbacks_change_nothing():
    # Starts and ends off the 1e-4 s step grid, so that a switch falls between a step's stages (the kernel
    # then scans the faults at every stage; elsewhere it reads the levels it cached for the span between
    # switches); an additive fault whose expression is not evaluated before it starts.
    faults = [
        {"joint": 1, "kind": "effectiveness", "effectiveness": 0.25, "start": 0.10005, "end": 0.20005},
        {"joint": 2, "kind": "additive_acceleration", "expression": "-0.2*u2 + sin(q1)", "start": 0.15005},
        {"joint": 2, "kind": "bias", "torque": 2.0, "start": 0.25005, "profile": "incipient", "rate": 30.0},
    ]
    data = minimal(faults=faults, controllers={"inftsmc": {}}, sim={"duration": 0.3, "mode": "sampled"})
    spec, whole = one(data)  # no callback: slices sized by wall time alone
    seen = []
    _, chunked = one(data, chunk_time=0.0037, on_chunk=lambda *a: seen.append(a[3]))
    assert len(seen) > 50  # 0.3 s in 3.7 ms chunks: the cadence the callback asked for
    for name, arr in whole.signals.items():
        assert np.array_equal(arr, chunked.signals[name]), name
    # Independent of how the kernel found the level: the command is held over each 1 ms logging interval,
    # so where the effectiveness 0.25 (exact in binary) holds over all of an interval, τ = 0.25 u exactly.
    t, u, tau = whole.t, whole.signals["u"], whole.signals["tau"]
    inside = (t - 1e-3 >= 0.10005) & (t < 0.20005)
    assert inside.sum() == 99  # rows 0.102 ... 0.200 s: the interval that holds the start is mixed
    assert np.array_equal(tau[inside, 0], 0.25 * u[inside, 0])
    before = t < 0.10005
    assert np.array_equal(tau[before], u[before])  # no fault yet: τ is the command


def test_torque_limit_clips_the_applied_torque():
    data = minimal(actuators={"torque_limit": [50.0, 20.0]}, controllers={"inftsmc": {}})
    _, r = one(data)
    assert np.abs(r.signals["u"]).max() > 1000  # the command spikes (docs/paper.md, § Errata, 7)
    assert np.abs(r.signals["tau"][:, 0]).max() <= 50.0
    assert np.abs(r.signals["tau"][:, 1]).max() <= 20.0


def test_expression_disturbance_equals_the_builtin_eq40():
    expr = ["0.5*qd1 + sin(3*q1) + 0.3*sin(qd1)", "1.3*qd2 + 1.1*sin(2*q2) + 0.8*sin(qd2)"]
    a = run_data(scenario_data("fault", "sim.duration=2"))
    d = scenario_data("fault", "sim.duration=2")
    d["disturbance"] = {"kind": "expression", "torque": expr}
    b = run_data(d)
    for label in a:
        # Same formula, different evaluation order: rounding-level differences, amplified by the
        # high-gain loop, stay far below the tracking error itself.
        assert np.allclose(a[label][0].signals["q"], b[label][0].signals["q"], rtol=0, atol=1e-9)


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_paper_disturbance_folded_into_the_expressions_changes_no_bit(mode, monkeypatch):
    from ftclab.sim import engine

    # 1.2 s: past the faults' start at 1 s, where the expressions run at every stage either way
    data = scenario_data("fault", "sim.duration=1.2", f"sim.mode={mode}")
    spec, folded = one(data)
    monkeypatch.setattr(engine, "FOLD_PAPER_EQ40", False)  # the kernel's own branch of (40)
    own = simulate(spec)
    for name, a in folded.signals.items():
        assert np.array_equal(a, own.signals[name]), name


def test_signals_a_controller_does_not_have_are_absent():
    res = run_data(scenario_data("tloe", "sim.duration=0.2"))
    assert {"theta1", "theta2", "lambda_hat"} <= set(res["inftsmc"][0].signals)
    assert "rho_hat" not in res["inftsmc"][0].signals
    assert "rho_hat" in res["inftsmc_redundant"][0].signals
    base = run_data(scenario_data("normal", "sim.duration=0.2"))["ntsmc"][0].signals
    assert not ({"theta1", "theta2", "lambda_hat", "rho_hat"} & set(base))


def test_divergence_is_a_result_and_the_other_controllers_still_run():
    res = run_file("tloe")
    r, m = res["inftsmc"]
    assert r.status == "diverged" and 1.2 < r.t_stop < 3.0  # measured 1.68 s; see test_paper_claims
    assert m["status"] == "diverged"
    assert np.all(np.isfinite(r.signals["q"]))
    assert res["inftsmc_redundant"][0].status == "ok"


def test_should_stop_interrupts_between_chunks():
    data = minimal(sim={"duration": 2.0})
    calls = []
    spec, r = one(data, should_stop=lambda: len(calls) >= 3, on_chunk=lambda *a: calls.append(a[2:]))
    assert r.status == "interrupted"
    assert 0.2 < r.t_stop < 0.5 and r.t[-1] <= r.t_stop
    assert calls[0] == (0, 100)  # 0.1 s chunks at 1 kHz logging: rows [0, 100) first


def test_planar_arm_runs_every_controller():
    ref = {"kind": "sinusoid", "offset": [0.3, 0.2, 0.1], "amplitude": [0.1] * 3, "omega": [2.0] * 3,
           "phase": [0.0] * 3}
    data = minimal(plant=PLANAR3, reference=ref, sim={"duration": 6.0}, metrics={"late_window": 2.0},
                   controllers={c: {} for c in ("inftsmc", "nftsmc", "ntsmc", "computed_torque")})
    res = run_data(data)
    for label, (r, m) in res.items():
        assert r.status == "ok", label
        assert m["overall"]["rmse_late"] < 1e-2, label


def test_engine_equals_a_hand_written_loop_of_the_fault_scenario():
    # ftclab.dev.handloop writes the paper's fault case out by hand (no dispatch, no interpreter, the
    # faults and (40) inline). Over the first 2 s, through the torque spike and the faults at 1 s,
    # the two agree to rounding (measured 1e-13 rad); later the high-gain loop amplifies rounding
    # differences (pow rewritten as |x|^a/|x|) to ~1e-6 rad, so the comparison stops at 2 s.
    from ftclab.dev import handloop

    e_hand, lam_hand = handloop.run(2.0)
    res = run_data(scenario_data("fault", "sim.duration=2", "controllers={}", "controllers.inftsmc.type=inftsmc"))
    r = res["inftsmc"][0]
    assert np.abs(e_hand - r.signals["e"]).max() < 1e-11
    assert lam_hand == pytest.approx(r.signals["lambda_hat"][-1, 0], rel=1e-9)


def test_first_run_of_each_joint_count_is_told_apart(tmp_path, monkeypatch):
    # The CLI says "compiling" when kernel_cached(n) is False: true until a kernel for n has run.
    import numba

    from ftclab.sim import engine

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(engine, "_RAN", set())
    assert not engine.kernel_cached(2)
    one(minimal(sim={"duration": 0.01}))
    assert engine.kernel_cached(2) and not engine.kernel_cached(3)
