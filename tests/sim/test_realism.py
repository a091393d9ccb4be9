"""Beyond a perfect robot: the controllers' nominal model, actuator dynamics and sensors.

Each feature against an analytic case: a lag's step response is 1 - exp(-t/T); a delayed actuator
delivers the command of d seconds before; a rate-limited one ramps at the limit; a biased reading
moves the true error to -b under a law that zeroes the measured one; a stuck reading holds; an
encoder's readings are multiples of its resolution; a drift grows linearly. A [model] equal to the
plant changes nothing, bit for bit.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

import ftclab
from ftclab.errors import ScenarioError
from ftclab.sim.build import build
from ftclab.sim.scenario import parse_scenario
from helpers import minimal, run_data, scenario_data

ROOT = Path(__file__).resolve().parents[2]
# An arm without gravity: under computed torque its measured error obeys ë + kd ė + kp e = 0 exactly
# whatever the reading, so the steady state of the true error is set by the sensor alone. The paper's arm
# with its gravity terms e1 = e2 = 0 (Table 1's inertias): the kernel the suite compiles first, where a
# planar arm would compile one of its own (~15 s of CPU on a fresh clone) for the same property.
ARM = {"model": "two_link_tool", "e1": 0.0, "e2": 0.0}
PLANAR = {"model": "planar", "masses": [1.0, 1.0], "lengths": [1.0, 1.0], "com": [0.5, 0.5],
          "inertias": [0.1, 0.1], "g": 0.0}
SETPOINT = {"kind": "setpoint", "position": [0.3, -0.2]}


def _planar(**extra) -> dict:
    """A gravity-free planar arm at the setpoint's reference (its [model] keys are a planar plant's)."""
    return minimal(plant=copy.deepcopy(PLANAR), reference=dict(SETPOINT), **extra)


def _arm(**extra) -> dict:
    """The gravity-free arm (:data:`ARM`) tracking the setpoint."""
    return minimal(plant=copy.deepcopy(ARM), reference=dict(SETPOINT), **extra)


# ----------------------------------------------------------------------------- the nominal model


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_a_model_equal_to_the_plant_is_bit_identical_to_none(mode: str) -> None:
    data = scenario_data("fault", "sim.duration=1.5", f"sim.mode={mode}")
    plain = run_data(data)
    same = copy.deepcopy(data)
    same["model"] = {"m1": 1.0, "l1": 1.0, "lc1": 0.5, "I1": 1 / 12, "me": 3.0, "lce": 1.0, "Ie": 2 / 5,
                     "gravity": "paper", "scale": 1.0}
    again = run_data(same)
    for label, (res, _) in plain.items():
        for key, arr in res.signals.items():
            assert np.array_equal(arr, again[label][0].signals[key]), (label, key)
    # and a real mismatch does change the run (the feature is not a no-op)
    wrong = copy.deepcopy(data)
    wrong["model"] = {"me": 3.6}
    off = run_data(wrong)
    assert not np.array_equal(off["inftsmc"][0].signals["u"], plain["inftsmc"][0].signals["u"])


def test_model_scale_multiplies_mass_matrix_and_bias() -> None:
    for plant in (PLANAR | {"g": 9.81}, {"model": "two_link_tool"}):
        d = minimal(plant=copy.deepcopy(plant), model={"scale": 1.3})
        sc, ctrls = parse_scenario(d)
        spec = build(sc, ctrls)[0]
        q, qd = np.array([0.4, -0.7]), np.array([0.5, 1.1])
        assert np.allclose(spec.nominal.mass_matrix(q), 1.3 * spec.plant.mass_matrix(q), rtol=1e-14, atol=0)
        assert np.allclose(spec.nominal.bias(q, qd), 1.3 * spec.plant.bias(q, qd), rtol=1e-13, atol=1e-15)


def test_model_keys_are_validated_like_the_plant(tmp_path: Path) -> None:
    cases = [({"foo": 1.0}, "model.foo", "not a key of the model of a planar plant"),
             ({"q0": [0.0, 0.0]}, "model.q0", "not a key"),
             ({"scale": 0.0}, "model.scale", "must be a number > 0"),
             ({"masses": [-1.0, 1.0]}, "model", "masses and lengths must be > 0"),
             ({"masses": [1.0, 1.0, 1.0]}, "model", "entries")]
    for table, field, text in cases:
        with pytest.raises(ScenarioError) as info:
            parse_scenario(_planar(model=table), file="s.toml")
        assert info.value.field == field and text in info.value.message, (table, info.value)


# ----------------------------------------------------------------------------- actuators


def test_a_lag_answers_a_step_with_one_minus_exp() -> None:
    ftclab.load_plugin(ROOT / "tests" / "data" / "plugins" / "constant.py")
    for mode in ("continuous", "sampled"):
        d = _arm(sim={"duration": 0.2, "mode": mode}, actuators={"time_constant": 0.02},
                    controllers={"constant_u": {}})
        res, _ = run_data(d)["constant_u"]
        # a logged τ is the mean over the log interval before it (row 0: the sample, 0): of 1 - exp(-t/T),
        # 1 - T (exp(-t0/T) - exp(-t1/T)) / (t1 - t0). RK4 at h = T / 200 follows it to ~1e-11 (the tight
        # bound: tests/sim/test_logged_torque.py); the issue asks 1e-6
        t, tau = res.t, res.signals["tau"][:, 0]
        mean = 1 - 0.02 * (np.exp(-t[:-1] / 0.02) - np.exp(-t[1:] / 0.02)) / np.diff(t)
        assert tau[0] == 0.0 and np.max(np.abs(tau[1:] - mean)) < 1e-6
        assert np.array_equal(res.signals["u"][:, 0], np.ones(res.t.size))  # the command is the step


def test_a_rate_limit_ramps_at_the_limit() -> None:
    ftclab.load_plugin(ROOT / "tests" / "data" / "plugins" / "constant.py")
    R, h = 20.0, 1e-4
    d = _arm(sim={"duration": 0.2}, actuators={"rate_limit": R}, controllers={"constant_u": {}})
    res, _ = run_data(d)["constant_u"]
    tau = res.signals["tau"][:, 0]
    assert np.all(np.diff(tau) <= R * 1e-3 * (1 + 1e-12))  # never faster than R over a 1 ms log interval
    # a ramp at R while it binds; then the one-step lag closes the rest within R h. A logged τ is the mean
    # over the interval before it (row 0: the sample), so it is compared with the mean of min(R t, 1):
    # ∫ min(R s, 1) ds = R s²/2 up to s = 1/R, then s - 1/(2R)
    t = res.t

    def ramp_integral(s):
        return np.where(s <= 1 / R, R * s * s / 2, s - 1 / (2 * R))

    mean = (ramp_integral(t[1:]) - ramp_integral(t[:-1])) / np.diff(t)
    assert tau[0] == 0.0 and np.max(np.abs(tau[1:] - mean)) <= R * h


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_a_delay_delivers_the_command_of_d_seconds_before(mode: str) -> None:
    d = _arm(sim={"duration": 0.5, "mode": mode}, actuators={"delay": 0.005}, controllers={"computed_torque": {}})
    res, _ = run_data(d)["computed_torque"]
    u, tau = res.signals["u"], res.signals["tau"]
    # 5 ms = 5 log rows; ρ = 1, no bias: τ is the delayed u exactly. A row holds the mean over the interval
    # before it (row 0: the sample), so τ's interval ending at t + 5 ms is u's ending at t: rows 6... of τ
    # are rows 1... of u, and τ's rows 1-5 are the first 5 ms, when nothing was delivered yet
    assert np.array_equal(tau[6:], u[1:-5])
    assert not np.any(tau[:6]) and np.any(u[:6])


def test_actuator_settings_are_checked() -> None:
    for act, part in (({"delay": 0.00015}, "whole multiple of step"), ({"rate_limit": 0.0}, "must be > 0"),
                      ({"time_constant": [0.1, 0.1, 0.1]}, "3 entries, the plant has 2 joints"),
                      ({"delay": 100.0}, "longer than the run"),
                      # RK4 at the plant's step integrates a lag stably only for T > step / 2.785
                      ({"time_constant": 3e-5}, "must be 0 \\(no lag\\) or at least sim.step")):
        with pytest.raises(ScenarioError, match=part) as info:
            parse_scenario(_planar(actuators=act))
        assert info.value.field.startswith("actuators."), info.value


# ----------------------------------------------------------------------------- sensors


def test_a_biased_reading_moves_the_true_error_to_minus_b() -> None:
    b = 0.01
    d = _arm(sim={"duration": 3.0}, faults=[{"joint": 1, "kind": "sensor_bias", "bias": b, "start": 0.2}],
                controllers={"computed_torque": {}})
    res, _ = run_data(d)["computed_torque"]
    assert np.allclose(res.signals["q_meas"][-1] - res.signals["q"][-1], [b, 0.0], atol=1e-15)
    # kp = 100, kd = 20: a double pole at -10, so 2.8 s after the onset what is left is ~1e-9
    assert abs(res.signals["e"][-1, 0] + b) < 1e-6 and abs(res.signals["e"][-1, 1]) < 1e-6


def test_a_stuck_reading_holds_and_its_rate_reads_zero() -> None:
    d = _arm(sim={"duration": 1.0}, faults=[{"joint": 2, "kind": "sensor_stuck", "start": 0.3, "end": 0.6}],
                controllers={"computed_torque": {}})
    res, _ = run_data(d)["computed_torque"]
    on = (res.t >= 0.3) & (res.t < 0.6)
    assert np.ptp(res.signals["q_meas"][on, 1]) == 0.0 and not np.any(res.signals["q_dot_meas"][on, 1])
    assert np.ptp(res.signals["q"][on, 1]) > 1e-3  # the joint itself moved meanwhile
    after = res.t >= 0.6
    assert np.array_equal(res.signals["q_meas"][after], res.signals["q"][after])


def test_encoder_readings_are_multiples_of_its_resolution_and_a_drift_is_linear() -> None:
    res_q = 2 * np.pi / 2**12
    d = _arm(sim={"duration": 0.5}, sensor={"resolution_q": res_q}, controllers={"computed_torque": {}})
    res, _ = run_data(d)["computed_torque"]
    counts = res.signals["q_meas"] / res_q
    assert np.max(np.abs(counts - np.round(counts))) < 1e-9
    assert np.max(np.abs(res.signals["q_meas"] - res.signals["q"])) <= res_q / 2 * (1 + 1e-9)
    d = _arm(sim={"duration": 0.5}, faults=[{"joint": 1, "kind": "sensor_drift", "drift": 0.02, "start": 0.1}],
                controllers={"computed_torque": {}})
    res, _ = run_data(d)["computed_torque"]
    off = res.signals["q_meas"][:, 0] - res.signals["q"][:, 0]
    assert np.allclose(off, np.where(res.t >= 0.1, 0.02 * (res.t - 0.1), 0.0), rtol=0, atol=1e-15)


def test_without_sensor_effects_the_reading_is_not_logged() -> None:
    res, _ = run_data(_arm(sim={"duration": 0.1}))["computed_torque"]
    assert "q_meas" not in res.signals and "q_dot_meas" not in res.signals


def test_a_stored_run_keeps_the_reading(tmp_path: Path) -> None:
    # through the runner and the MCAP log: q_meas / q_dot_meas are extra fields of the channel
    text = (ROOT / "scenarios" / "fault.toml").read_text().replace(
        "[disturbance]", "[sensor]\nresolution_q = 0.0015\nnoise_q = 1e-4\n\n[disturbance]")
    (tmp_path / "s.toml").write_text(text, encoding="utf-8")
    run = ftclab.run_scenario(tmp_path / "s.toml", overrides=["sim.duration=0.2"], only=["ntsmc"],
                              runs_dir=tmp_path / "runs")
    sig = run.signals("ntsmc")
    counts = sig["q_meas"] / 0.0015
    assert np.max(np.abs(counts - np.round(counts))) < 1e-9 and sig["q_dot_meas"].shape == sig["q"].shape
    assert not np.array_equal(sig["q_meas"], sig["q"])
