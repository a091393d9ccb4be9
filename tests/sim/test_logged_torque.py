"""The logged torque is what the plant received: u and τ as means over each logging interval, ∫u² dt.

The row at t_k (k ≥ 1) holds the mean over [t_{k-1}, t_k] of the RK4 quadrature of every step in it
(ftclab.sim.kernel.run_chunk), tau_energy the same quadrature of τ² from 0 (τ = u without faults, limits or actuators, as here). Checked against torques
whose integrals are known in closed form: a constant, a sine and a cubic (Simpson's rule, which
RK4's weights are, is exact on cubics), a first-order lag's step response, and a sine that
completes a period in every logging interval (its means vanish, its energy does not).
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

import ftclab
from ftclab.sim import engine
from helpers import minimal, run_data

ROOT = Path(__file__).resolve().parents[2]
PLUGINS = ROOT / "tests" / "data" / "plugins"
# An arm without gravity under small open-loop torques: it moves, slowly, and the torque it is given does
# not depend on where it goes. The paper's arm with its gravity terms e1 = e2 = 0: the kernel the suite
# compiles first, where a planar arm would compile one of its own (~15 s of CPU on a fresh clone).
ARM = {"model": "two_link_tool", "e1": 0.0, "e2": 0.0}
SETPOINT = {"kind": "setpoint", "position": [0.3, -0.2]}
H, LOG = 1e-4, 1e-3  # the defaults: RK4 step and log period, s (10 steps per logged row)


@pytest.fixture(autouse=True, scope="module")
def _plugins() -> None:
    ftclab.load_plugin(PLUGINS / "constant.py")
    ftclab.load_plugin(PLUGINS / "torque_laws.py")


def _arm(**extra) -> dict:
    return minimal(plant=copy.deepcopy(ARM), reference=dict(SETPOINT), **extra)


def _one(data: dict, **kw):
    (res, metrics), = run_data(data, **kw).values()
    assert res.status == "ok"
    return res, metrics


def _sine_mean(a: float, w: float, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
    return a * (np.cos(w * t0) - np.cos(w * t1)) / (w * (t1 - t0))


# ----------------------------------------------------------------------------- constant and held torques


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_energy_and_chattering_are_of_the_torque_the_plant_received(mode: str) -> None:
    # The command 0.7 N m held to 0.25 N m by the torque limit: the plant receives 0.25, so ∫τ² dt =
    # 0.0625 t per joint (the command's would be 0.49 t) and nothing varies; peak_u is the command's.
    d = _arm(sim={"duration": 0.2, "mode": mode}, controllers={"constant_u": {"u0": 0.7}},
                actuators={"torque_limit": [0.25, 0.25]})
    res, m = _one(d)
    assert np.array_equal(res.signals["tau"], np.full((res.t.size, 2), 0.25))
    # one rounding a step and a row, as for the unlimited constant above: 1e-12 is 10x that
    assert np.allclose(res.signals["tau_energy"], 0.0625 * res.t[:, None], rtol=1e-12, atol=0)
    assert m["overall"]["energy"] == pytest.approx(2 * 0.0625 * 0.2, rel=1e-12)
    assert m["overall"]["peak_u"] == 0.7 and m["overall"]["chattering"] == 0.0


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_a_constant_torque_is_logged_exactly(mode: str) -> None:
    # 0.7 is no sum of 1/6 and 1/3 multiples in binary: a plain weighted sum would round it; the kernel
    # sums the deviations from the interval's first value, which are 0 here
    d = _arm(sim={"duration": 0.2, "mode": mode}, controllers={"constant_u": {"u0": 0.7}})
    res, m = _one(d)
    assert np.array_equal(res.signals["u"], np.full((res.t.size, 2), 0.7))
    assert np.array_equal(res.signals["tau"], res.signals["u"])  # ρ = 1, no bias, no limit
    # ∫0.7² dt = 0.49 t; one rounding a step and a row (2000 steps, 200 rows): 1e-12 is 10x that
    assert np.allclose(res.signals["tau_energy"], 0.49 * res.t[:, None], rtol=1e-12, atol=0)
    assert m["overall"]["energy"] == pytest.approx(2 * 0.49 * 0.2, rel=1e-12)
    assert m["overall"]["peak_u"] == 0.7 and m["overall"]["chattering"] == 0.0


# ----------------------------------------------------------------------------- analytic torques


def test_an_analytic_torque_logs_its_interval_means() -> None:
    p = {"a": 0.1, "w": 50.0, "c0": 0.05, "c1": -0.2, "c3": 0.4}
    d = _arm(sim={"duration": 0.5}, controllers={"sine_cubic_u": p})
    res, _ = _one(d)
    t, u = res.t, res.signals["u"]
    assert np.array_equal(u[0], [0.0, p["c0"]])  # no interval before t = 0: the sample
    t0, t1 = t[:-1], t[1:]
    # RK4's weights are Simpson's rule on each step: on the sine it errs by up to (h/2)⁴/180 a w⁴ = 2.2e-14 N m
    # (measured 2.7e-14 with rounding); the cubic it integrates exactly, so only rounding of values ~0.05 N m
    # is left (measured 1e-17; the closed form is written without cancellation for it)
    sine = _sine_mean(p["a"], p["w"], t0, t1)
    assert np.max(np.abs(u[1:, 0] - sine)) < 1e-13
    cubic = p["c0"] + p["c1"] * (t0 + t1) / 2 + p["c3"] * (t0 + t1) * (t0 ** 2 + t1 ** 2) / 4
    assert np.max(np.abs(u[1:, 1] - cubic)) < 1e-15
    # a sample at the start of each interval would be off by up to a w Δ / 2 = 2.5e-3 N m (sine) and
    # c1 Δ / 2 = 1e-4 N m (cubic): far outside both tolerances
    assert np.max(np.abs(p["a"] * np.sin(p["w"] * t0) - sine)) > 1e-3
    # what was commanded acted: ρ = 1, no bias, no limit, no actuator model (the same sums, bit for bit)
    assert np.array_equal(res.signals["tau"], u)


def test_energy_is_the_integral_of_the_torque_squared() -> None:
    p = {"a": 0.1, "w": 50.0, "c0": 0.05, "c1": -0.2, "c3": 0.4}
    T = 0.5
    d = _arm(sim={"duration": T}, controllers={"sine_cubic_u": p})
    res, m = _one(d)
    t, E = res.t, res.signals["tau_energy"]
    a, w = p["a"], p["w"]
    sine = a * a * (t / 2 - np.sin(2 * w * t) / (4 * w))
    sq = (np.polynomial.Polynomial([p["c0"], p["c1"], 0.0, p["c3"]]) ** 2).integ()
    cubic = sq(t) - sq(0.0)
    # Simpson on sin²: |error| ≤ T (h/2)⁴/180 · 8 a² w⁴ = 8.7e-15 N² m² s (measured 1.7e-16) of 2.5e-3; on the
    # degree-6 square of the cubic ≤ T (h/2)⁴/180 · max|f⁗| (≈ 30) ≈ 5e-19, and rounding of 500 rows of
    # ~2e-4 adds ≤ 1e-17 (measured 3e-19). The trapezoid of the means would be off by 6e-7 (below).
    assert np.max(np.abs(E[:, 0] - sine)) < 1e-14
    assert np.max(np.abs(E[:, 1] - cubic)) < 1e-16
    assert m["overall"]["energy"] == pytest.approx(sine[-1] + cubic[-1], rel=1e-10)
    assert m["per_joint"]["energy"] == [E[-1, 0], E[-1, 1]]
    # the trapezoid of the logged means is off by ~(w Δ)²/12 = 2e-4 of the sine's energy (measured 2.6e-4)
    u = res.signals["u"]
    trap = np.sum(0.5 * (u[1:, 0] ** 2 + u[:-1, 0] ** 2) * np.diff(t))
    assert abs(trap / sine[-1] - 1) > 1e-4


def test_chattering_faster_than_the_log_keeps_its_energy() -> None:
    # one period of the sine in every 1 ms logging interval: each logged mean is ~0 (Simpson on 10
    # steps of a whole period: exact up to rounding), yet the plant received a² T / 2 of ∫u² dt
    a, T = 2.0, 0.1
    w = 2 * math.pi / LOG
    d = _arm(sim={"duration": T}, controllers={"sine_cubic_u": {"a": a, "w": w, "c0": 0.0, "c1": 0.0, "c3": 0.0}})
    res, m = _one(d)
    assert np.max(np.abs(res.signals["u"][:, 0])) < 1e-12 * a  # rounding of terms of size a
    # the sampled sin² of a whole period sums to exactly half its weights (discrete orthogonality), so the
    # quadrature is exact on it: only the rounding of 1000 steps remains, and of 2π/Δ itself (1e-16)
    assert m["per_joint"]["energy"][0] == pytest.approx(a * a * T / 2, rel=1e-12)
    # Σ ū² Δt of the logged means would have said ~0
    assert np.sum(res.signals["u"][1:, 0] ** 2 * np.diff(res.t)) < 1e-20


# ----------------------------------------------------------------------------- actuators and faults


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_a_lagging_actuator_logs_the_mean_of_its_step_response(mode: str) -> None:
    Tc = 0.02
    d = _arm(sim={"duration": 0.2, "mode": mode}, actuators={"time_constant": Tc},
                controllers={"constant_u": {}})
    res, _ = _one(d)
    t, tau = res.t, res.signals["tau"][:, 0]
    assert tau[0] == 0.0  # the lag starts at rest
    mean = 1.0 - Tc * (np.exp(-t[:-1] / Tc) - np.exp(-t[1:] / Tc)) / np.diff(t)
    # The quadrature's mean over a step is exactly u - T Δτ_a / h (ẋ_a = (u - τ_a)/T), so the row is
    # 1 - T (τ_a(t_k) - τ_a(t_{k-1}))/Δ: RK4's error on τ_a (~1e-13 at h = T/200) times T/Δ = 20. Measured
    # 5e-12; 1e-10 leaves room. (The sample at t_k is off by up to Δ/(2T) = 2.4e-2.)
    assert np.max(np.abs(tau[1:] - mean)) < 1e-10
    assert np.array_equal(res.signals["u"][:, 0], np.ones(t.size))  # the command is the step, exactly


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_a_fault_inside_an_interval_weighs_by_the_time_it_acted(mode: str) -> None:
    # effectiveness 0.25 from 0.10053 s, inside the step [0.1005, 0.1006] of the interval [0.100, 0.101]
    # (between stage times, so no rounding of t decides a stage): of that interval's 10 steps, 5 are
    # healthy, 4 faulty, and the one it starts in is faulty from its 2nd stage on (weights 1/3 + 1/3 + 1/6)
    faults = [{"joint": 1, "kind": "effectiveness", "effectiveness": 0.25, "start": 0.10053}]
    d = _arm(sim={"duration": 0.2, "mode": mode}, faults=faults, controllers={"constant_u": {}})
    res, _ = _one(d)
    tau = res.signals["tau"][:, 0]
    k = int(np.argmin(np.abs(res.t - 0.101)))
    expected = (5.0 + (1.0 / 6.0 + 5.0 / 6.0 * 0.25) + 4 * 0.25) / 10.0
    assert tau[k] == pytest.approx(expected, rel=1e-14)  # rounding only
    assert np.all(tau[:k] == 1.0) and np.all(tau[k + 1:] == 0.25)  # whole intervals either side: exact
    assert np.all(res.signals["u"][:, 0] == 1.0)


# ----------------------------------------------------------------------------- chunks and the log


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_slices_that_end_inside_a_logging_interval_change_nothing(mode: str, monkeypatch) -> None:
    # every kernel call one step long (so nearly every call ends inside an interval), against whole chunks;
    # the scenario uses every input of the logged torque: a law, a fault, a lag, a limit
    d = minimal(sim={"duration": 0.05, "mode": mode},
                faults=[{"joint": 1, "kind": "effectiveness", "effectiveness": 0.5, "start": 0.0205,
                         "profile": "incipient", "rate": 200.0}],
                actuators={"time_constant": 0.002, "torque_limit": [300.0, 200.0]}, controllers={"inftsmc": {}})
    whole, _ = _one(d)
    monkeypatch.setattr(engine, "FIRST_SLICE", 1)
    monkeypatch.setattr(engine, "SLICE_WALL", 0.0)
    sliced, _ = _one(d)
    for name, arr in whole.signals.items():
        assert np.array_equal(arr, sliced.signals[name]), name
    assert np.any(whole.signals["tau"] != whole.signals["u"])  # the lag and the limit do act


def test_metrics_recomputed_from_the_log_equal_the_run(tmp_path: Path) -> None:
    p = {"a": 0.1, "w": 50.0, "c0": 0.05, "c1": -0.2, "c3": 0.4}
    path = tmp_path / "s.toml"
    import tomli_w

    path.write_text(tomli_w.dumps(_arm(sim={"duration": 0.2}, controllers={"sine_cubic_u": p})))
    run = ftclab.run_scenario(path, runs_dir=tmp_path / "runs")
    sig = run.signals("sine_cubic_u")
    assert sig["tau_energy"].shape == sig["u"].shape  # logged in the MCAP file
    (tmp_path / "runs" / run.id / "metrics.json").unlink()
    again = ftclab.open_run(tmp_path / "runs" / run.id)
    assert again.recomputed
    stored = json.loads(json.dumps(run.metrics))["sine_cubic_u"]
    for key in ("peak_u", "energy", "chattering"):
        assert again.metrics["sine_cubic_u"]["overall"][key] == stored["overall"][key], key
