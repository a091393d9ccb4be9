"""The modern baselines beyond the paper (docs/controllers.md, § Modern baselines), each by its defining property.

- super-twisting (``sta``): the Moreno–Osorio gain condition makes their Lyapunov function decrease
  (checked against a brute-force evaluation of V̇); under a Lipschitz perturbation s and ṡ reach 0
  (to the integrator's resolution), where a first-order SMC with a boundary layer only reaches the layer;
- adaptive super-twisting (``asta``): α grows at ω1 √(γ1/2) while |s| > μ, falls at the same rate
  once |s| < μ, and ends far below the gain the reaching phase needed and the fixed gain the
  Lyapunov condition asks for;
- fixed-time NTSM (``fixed_time_ntsm``): from initial errors 10× apart the times to a small band
  differ by less than the stated bound and stay below the fixed-time bound T_max;
- all three run stably on a planar 3-link arm, continuous and sampled (three links: the joint count of
  tests/sim/test_engine.py's planar arm, so no kernel of its own is compiled).

The plant of the first two is one planar link (m = 1 kg, l = 1 m, centre of mass 0.5 m, I = 1/12 kg m²),
so M = I + m c² = 1/3 kg m² and a disturbance torque A sin(ω t) enters as Δ = −3 A sin(ω t) rad/s²:
|Δ| ≤ 3A and |Δ̇| ≤ L = 3Aω, known exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftclab.sim.controllers import fixedtime, supertwisting as st
from ftclab.sim.law import Param, controller, defaults
from ftclab.sim.registry import laws
from helpers import minimal, run_data

LINK = {"model": "planar", "masses": [1.0], "lengths": [1.0], "com": [0.5], "inertias": [1 / 12]}
M_LINK = 1 / 12 + 0.25  # kg m²
STEP = 1e-4  # s, the scenarios' RK4 step (helpers.minimal keeps the default)


def _link_run(ctrls: dict, amplitude: float, omega: float, duration: float = 4.0, log_period: float = 1e-3):
    data = minimal(plant=LINK, reference={"kind": "setpoint", "position": [0.3]},
                   sim={"duration": duration, "log_period": log_period},
                   disturbance={"kind": "expression", "torque": [f"{amplitude}*sin({omega}*t)"]}, controllers=ctrls)
    return run_data(data)


# ----------------------------------------------------------------------------- super-twisting


def test_moreno_osorio_condition_makes_their_lyapunov_function_decrease():
    rng = np.random.default_rng(0)
    th = np.linspace(-math.pi / 2, math.pi / 2, 4001)
    z = np.stack([np.cos(th), np.sin(th)])
    for k1, L in zip(rng.uniform(0.5, 30, 40), rng.uniform(0.1, 50, 40)):
        k2 = st.moreno_osorio_k2(k1, L) * 1.001
        bound = st.lyapunov_rate_max(k1, k2, L)
        assert bound < 0, (k1, L)
        # Brute force: |ζ1| V̇ = 2ζᵀP(Aζ + Bρ|ζ1|) on the unit circle, ρ = ±L (V̇ is linear in ρ).
        P = 0.5 * np.array([[4 * k2 + k1 * k1, -k1], [-k1, 2.0]])
        A = np.array([[-k1 / 2, 0.5], [-k2, 0.0]])
        Pz = P @ z
        worst = max((2 * np.sum(Pz * (A @ z), axis=0) + 2 * Pz[1] * rho * np.abs(z[0])).max() for rho in (L, -L))
        # numpy's eigenvalues of S± = AᵀP + PA ± L (PBC + CᵀBᵀP) give the same maximum …
        B, C = np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])
        eig = [np.linalg.eigvalsh(A.T @ P + P @ A + sg * L * (P @ B @ C + C.T @ B.T @ P)) for sg in (1.0, -1.0)]
        assert max(e.max() for e in eig) == pytest.approx(bound, rel=1e-9)
        # … which is the maximum of |ζ1| V̇ on the circle, to the grid's resolution (Δθ² × eigenvalue spread)
        spread = max(e.max() - e.min() for e in eig)
        assert bound - (th[1] - th[0]) ** 2 * spread <= worst <= bound + 1e-9 * spread
    # Far below the condition V does not decrease: k2 = 5 < 3·20 for |Δ̇| ≤ 20.
    assert st.lyapunov_rate_max(6.4, 5.0, 20.0) > 0


def test_default_gains_meet_the_condition_on_the_papers_fault_case():
    p = defaults(laws()["sta"], 2)
    L = st.PERTURBATION_RATE
    assert p["k2"] > st.moreno_osorio_k2(p["k1"], L)  # joint 1
    b = st.INPUT_GAIN_JOINT2  # joint 2 sees b k1, b k2 under φ2 = −0.2 u2 of (41)
    assert b * p["k2"] > st.moreno_osorio_k2(b * p["k1"], L)
    assert b == pytest.approx(1 - 0.2 * 3.4)  # a2 = Ie + me lce² = 2/5 + 3 = 3.4 (docs/paper.md, § Plant)


@pytest.fixture(scope="module")
def first_order_smc():
    """A first-order SMC on the same surface through the same model, with the boundary layer that
    ftclab's first-order laws use (sat(s/φ), φ = 0.05 as the paper's baselines): v = −K sat(s/φ)."""
    from ftclab.sim.controllers.common import model_torque, sat

    @controller("test_first_order_smc",
                params={"lam": Param(10.0, gt=0.0), "K": Param(20.0, gt=0.0), "phi": Param(0.05, gt=0.0)},
                signals={"s": "n"}, work=1)
    def first_order(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, work):  # pragma: no cover - jitted
        a = work[0]
        for i in range(q.shape[0]):
            ed = qd[i] - qdr[i]
            s = ed + p[0] * (q[i] - qr[i])
            a[i] = qddr[i] - p[0] * ed - p[1] * sat(s / p[2])
            out[i] = s
        model_torque(M, h, a, u)

    return "test_first_order_smc"


def test_super_twisting_reaches_the_second_order_sliding_mode(first_order_smc):
    A, w = 1.0, 5.0  # N m, rad/s: |Δ| ≤ 3 rad/s², |Δ̇| ≤ L = 15 rad/s³
    L, dmax = A * w / M_LINK, A / M_LINK
    sta = defaults(laws()["sta"], 1)
    assert sta["k2"] > st.moreno_osorio_k2(sta["k1"], L)
    K = 2 * dmax  # twice the perturbation: enough to hold the layer
    res = _link_run({"sta": {}, first_order_smc: {"K": K}}, A, w, log_period=STEP)
    r, _ = res["sta"]
    assert r.status == "ok"
    t, s = r.t, r.signals["s"][:, 0]
    late = t >= 2.0  # measured: |s| is at its floor from ≈ 0.5 s; the Lyapunov bound (~500 s) is far too loose
    # s → 0: the floor is the sign's chattering at the RK4 step, |s| = O(k2 h²) = 2.5e-6 rad/s (measured 8e-7)
    assert np.abs(s[late]).max() < 10 * sta["k2"] * STEP**2
    # ṡ → 0 too (second-order sliding): ṡ = v + Δ switches by O(k2 h) = 0.025 rad/s²
    sd = np.gradient(s, t)
    assert np.abs(sd[late]).max() < 10 * sta["k2"] * STEP
    # … while Δ itself keeps moving by 3 rad/s² and w follows it, w = −Δ(t) = 3 sin(5t), to the ±k2 h
    # w moves by in one step (measured 0.015 rad/s² against 2 k2 h = 0.05)
    w_ = r.signals["w"][:, 0]
    assert np.abs(w_[late] - dmax * np.sin(w * t[late])).max() < 2 * sta["k2"] * STEP
    # The first-order SMC with a gain twice the perturbation stays in its layer: s ≈ −φΔ/K, |s| up to φ/2.
    r1, _ = res[first_order_smc]
    s1 = r1.signals["s"][:, 0]
    predicted = 0.05 * dmax / K
    assert np.abs(s1[late]).max() == pytest.approx(predicted, rel=0.05)
    assert np.abs(s1[late]).max() > 1e3 * np.abs(s[late]).max()


# ----------------------------------------------------------------------------- adaptive super-twisting


def test_adaptive_gain_grows_outside_the_band_and_falls_inside():
    A, w = 1.0, 5.0
    L = A * w / M_LINK
    p = defaults(laws()["asta"], 1)
    rate = p["omega1"] * math.sqrt(p["gamma1"] / 2)
    log = 1e-3
    res = _link_run({"asta": {}}, A, w, log_period=log)
    r, _ = res["asta"]
    assert r.status == "ok"
    t, s, alpha = r.t, r.signals["s"][:, 0], r.signals["alpha"][:, 0]
    da = np.diff(alpha) / log
    outside = (np.abs(s[:-1]) > p["mu"]) & (np.abs(s[1:]) > p["mu"]) & (alpha[:-1] > p["alpha_m"])
    inside = (np.abs(s[:-1]) < p["mu"]) & (np.abs(s[1:]) < p["mu"]) & (alpha[1:] > p["alpha_m"])
    assert outside.sum() > 100 and inside.sum() > 100  # both phases happen
    assert np.allclose(da[outside], rate, rtol=1e-6)  # α̇ = +ω1 √(γ1/2) while |s| > μ
    assert np.allclose(da[inside], -rate, rtol=1e-6)  # α̇ = −ω1 √(γ1/2) once |s| < μ
    # α peaks when |s| enters the band for good (to one log sample; s crosses it earlier on its way)
    t_in = t[np.flatnonzero(np.abs(s) >= p["mu"])[-1] + 1]
    assert abs(t[np.argmax(alpha)] - t_in) <= log
    # … and comes back to α_m (within one step of the η growth), far below its peak:
    late = t >= 2.0
    assert np.abs(s[late]).max() < p["mu"]
    assert alpha[late].max() <= p["alpha_m"] + rate * STEP
    assert alpha[-1] < 0.1 * alpha.max()
    # … and far below the fixed pair Moreno–Osorio's condition asks for with k1 = α(T): the law holds
    # the band with β(T) = 2εα + λ_β + 4ε² where the fixed-gain certificate needs k2 > 3L + 2L²/α².
    beta = 2 * p["epsilon"] * alpha[-1] + p["lam_beta"] + 4 * p["epsilon"] ** 2
    assert beta < 0.1 * st.moreno_osorio_k2(alpha[-1], L)


def test_adaptive_gain_rises_with_the_perturbation():
    # A smaller ε (β's floor 4ε² = 4 rad/s³ instead of 36) leaves the perturbation to α: three times the
    # disturbance keeps α higher on average over the late window (measured 4.4 against 15.5).
    lows, highs = _link_run({"asta": {"epsilon": 1.0}}, 1.0, 5.0), _link_run({"asta": {"epsilon": 1.0}}, 3.0, 5.0)
    (rl, _), (rh, _) = lows["asta"], highs["asta"]
    late = rl.t >= 2.0
    assert rl.status == rh.status == "ok"
    assert rh.signals["alpha"][late, 0].mean() > 2 * rl.signals["alpha"][late, 0].mean()


# ----------------------------------------------------------------------------- fixed-time NTSM


def _time_to_band(law: str, e0: float, band: float) -> tuple[float | None, float]:
    ref = [0.3, 0.4]
    data = minimal(plant={"model": "two_link_tool", "q0": [ref[0] + e0, ref[1] - e0]},
                   reference={"kind": "setpoint", "position": ref}, sim={"duration": 3.0, "log_period": STEP},
                   metrics={"settle_band": band, "late_window": 0.5}, controllers={law: {}})
    r, m = run_data(data)[law]
    assert r.status == "ok"
    return m["overall"]["settling_time"], m["overall"]["peak_u"]


def test_fixed_time_settling_does_not_depend_on_the_initial_error():
    p = defaults(laws()["fixed_time_ntsm"], 2)
    bounds = fixedtime.settling_bound(p)
    band = 1e-3  # rad: above the continuation's ε = 1e-3 rad, where the bound T_e holds
    e_small, e_big = 0.2, 2.0
    t_small, _ = _time_to_band("fixed_time_ntsm", e_small, band)
    t_big, _ = _time_to_band("fixed_time_ntsm", e_big, band)
    assert t_small is not None and t_big is not None
    assert t_small < t_big < bounds["total"]  # T_max = 2.3 s with the defaults (measured 0.20 s, 0.53 s)
    # The 10× larger error costs at most the surface transit from 2 rad to 0.2 rad (0.29 s) plus one
    # reaching phase (T_σ = 1.4 s); measured 0.33 s.
    extra = fixedtime.surface_time(e_big, e_small, p["a"], p["m"], p["b"], p["r"]) + bounds["reaching"]
    assert t_big - t_small < extra
    # A finite-time law (NFTSMC, the paper's baseline) pays more for the same 10× (measured 0.96 s).
    n_small, _ = _time_to_band("nftsmc", e_small, band)
    n_big, _ = _time_to_band("nftsmc", e_big, band)
    assert n_big - n_small > t_big - t_small


def test_settling_bound_and_surface_time_against_hand_computed_values():
    # T_σ = 1/(1·1) + 1/(5·0.5) = 1.4 s, T_e = 1/(2·1) + 1/(5·0.5) = 0.9 s with the defaults
    b = fixedtime.settling_bound(defaults(laws()["fixed_time_ntsm"], 2))
    assert b == pytest.approx({"reaching": 1.4, "surface": 0.9, "total": 2.3})
    # ė = −e² (a = 1, m = 2, b → 0): from 2 to 0.5 takes 1/0.5 − 1/2 = 1.5 s
    assert fixedtime.surface_time(2.0, 0.5, 1.0, 2.0, 1e-12, 0.5) == pytest.approx(1.5, rel=1e-6)
    # ė = −√e (b = 1, r = ½, a → 0): from 1 to 0.25 takes 2(1 − 0.5) = 1 s
    assert fixedtime.surface_time(1.0, 0.25, 1e-12, 2.0, 1.0, 0.5) == pytest.approx(1.0, rel=1e-6)


# ----------------------------------------------------------------------------- a larger arm


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_baselines_are_stable_on_a_planar_three_link_arm(mode):
    arm = {"model": "planar", "masses": [2.0, 1.5, 1.0], "lengths": [0.8, 0.6, 0.5], "com": [0.4, 0.3, 0.25],
           "inertias": [0.1, 0.05, 0.02]}
    ref = {"kind": "sinusoid", "offset": [0.3, 0.2, 0.1], "amplitude": [0.1] * 3, "omega": [2.0] * 3,
           "phase": [0.0] * 3}
    # a disturbance of time, of a velocity and of a position, each on its own joint
    dist = {"kind": "expression", "torque": ["0.5*sin(3*t)", "0.3*qd2", "0.2*sin(q3)"]}
    data = minimal(plant=arm, reference=ref, sim={"duration": 4.0, "mode": mode}, metrics={"late_window": 2.0},
                   disturbance=dist, controllers={c: {} for c in ("sta", "asta", "fixed_time_ntsm")})
    for label, (r, m) in run_data(data).items():
        assert r.status == "ok", label
        # stable and tracking: a tenth of the default settle band (1e-2 rad) over the last 2 s
        # (measured at most 4.7e-5 rad, the adaptive law sampled at 1 kHz)
        assert max(m["per_joint"]["rmse_late"]) < 1e-3, (label, m["per_joint"]["rmse_late"])
