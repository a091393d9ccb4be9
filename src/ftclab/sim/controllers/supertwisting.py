"""Super-twisting sliding mode (Levant 1993) and its adaptive-gain version (Shtessel, Taleb, Plestan 2012).

Both act on the per-joint surface s = ė + λe (e = q − q_d) through the model, like the paper's laws:

    τ = M (q̈_d − λ ė + v) + C q̇ + G,   so that   ṡ = v + Δ

with Δ (n,) rad/s² the acceleration-level perturbation (disturbance (40), faults (41), model error).
v is the super-twisting input, per joint:

    v = −k1 |s|^½ sign(s) + w,   ẇ = −k2 sign(s)

Writing x2 = w + Δ, the loop is the perturbed super-twisting algorithm ṡ = −k1 |s|^½ sign(s) + x2,
ẋ2 = −k2 sign(s) + Δ̇. If Δ is Lipschitz in time, |Δ̇| ≤ L (rad/s³), s and ṡ reach 0 in finite time
(a second-order sliding mode) under the Lyapunov condition of Moreno & Osorio (2012, IEEE TAC 57(4):1035-1040,
with their δ1 = 0, δ2 = L):

    k1 > 0,   k2 > 3 L + 2 L² / k1²

(:func:`moreno_osorio_k2`). Their quadratic form V = ζᵀPζ, ζ = (|s|^½ sign(s), x2),
P = ½ [[4 k2 + k1², −k1], [−k1, 2]], decreases along every trajectory when it holds;
:func:`lyapunov_rate_max` evaluates V̇ so a test can check the condition against the function itself.

The adaptive law (Shtessel, Taleb, Plestan 2012, Automatica 48(5):759-769) replaces
k1, k2 by α(t), β(t):

    α̇ = ω1 √(γ1/2) sign(|s| − μ)   if α > α_m,   α̇ = η   otherwise;   β = 2 ε α + λ_β + 4 ε²

so α grows while the sliding variable is outside the band μ and decreases once it is inside: the
gain settles near the smallest value that holds the perturbation, not at a worst-case bound.

State z: ``sta``: w (n) rad/s²; ``asta``: w (n) then α (n). Logged: ``s`` (n) rad/s from ``out``,
``w`` (n) from z, and for ``asta`` the adapted gain ``alpha`` (n).
"""

from __future__ import annotations

import math

from ftclab.sim.controllers.common import model_torque
from ftclab.sim.law import Param, Signal, controller

#: The logged signals of both laws (declared once, with their units).
SURFACE = Signal("s", "n", "rad/s", "the sliding variable s = ė + λe", symbol="s")
INTEGRAL = Signal("w", "n", "rad/s²", "w, the super-twisting integral term (ẇ = −k2 sign(s), or −β sign(s))",
                  symbol="w")
GAIN = Signal("alpha", "n", "rad^½/s^(3/2)", "α, the adapted gain of the adaptive super-twisting law", symbol="α")

__all__ = ["moreno_osorio_k2", "lyapunov_rate_max", "convergence_time_bound", "PERTURBATION_RATE", "INPUT_GAIN_JOINT2"]

#: L, rad/s³: the bound on |Δ̇| the default gains of ``sta`` are chosen for. The paper's fault case
#: (scenarios/fault.toml), Δ evaluated from its formulas (faults (41), disturbance (40)) along an STA
#: run after the step at 1 s: max |Δ̇| ≈ 9.2 rad/s³ at joint 1 and ≈ 16 at joint 2 (with the coupling
#: of joint 1's perturbation through φ2 = −0.2 u2), rounded up to 20 (docs/controllers.md, § Modern baselines).
PERTURBATION_RATE = 20.0
#: b2 = 1 − 0.2 M22 = 1 − 0.2 a2 = 0.32: the literal φ2 = −0.2 u2 of (41) takes 68 % of joint 2's
#: input (M22 = a2 = 3.4 kg m² is constant), so joint 2 sees the gains b2 k1, b2 k2.
INPUT_GAIN_JOINT2 = 0.32


def moreno_osorio_k2(k1: float, L: float) -> float:
    """The smallest k2 (rad/s³) of Moreno & Osorio's condition k2 > 3L + 2L²/k1² (δ1 = 0, |Δ̇| ≤ L)."""
    if k1 <= 0 or L < 0:
        raise ValueError("need k1 > 0 and L ≥ 0")
    return 3.0 * L + 2.0 * L * L / (k1 * k1)


def lyapunov_rate_max(k1: float, k2: float, L: float) -> float:
    """The largest eigenvalue of the two matrices that bound |ζ1| V̇ for V = ζᵀPζ (Moreno & Osorio).

    With ζ̇ = (A ζ + B ρ |ζ1|) / |ζ1|, A = [[−k1/2, ½], [−k2, 0]], B = (0, 1)ᵀ, C = (1, 0), |ρ| ≤ L:
    |ζ1| V̇ = ζᵀ(AᵀP + PA)ζ + 2 (ζᵀPB) ρ |Cζ| ≤ max over ± of ζᵀ S± ζ, S± = AᵀP + PA ± L (PBC + CᵀBᵀP).
    Negative: both S± are negative definite, V decreases everywhere off the origin, and s, ṡ reach 0
    in finite time. P = ½ [[4 k2 + k1², −k1], [−k1, 2]].
    """
    p11, p12, p22 = 0.5 * (4 * k2 + k1 * k1), -0.5 * k1, 1.0
    a11, a12, a21 = -0.5 * k1, 0.5, -k2
    # AᵀP + PA for A = [[a11, a12], [a21, 0]]
    q11 = 2 * (a11 * p11 + a21 * p12)
    q12 = a12 * p11 + a11 * p12 + a21 * p22
    q22 = 2 * a12 * p12
    worst = -math.inf
    for sign in (1.0, -1.0):
        # PBC + CᵀBᵀP = [[2 p12, p22], [p22, 0]]
        s11, s12, s22 = q11 + sign * L * 2 * p12, q12 + sign * L * p22, q22
        half = 0.5 * (s11 + s22)
        det = s11 * s22 - s12 * s12
        worst = max(worst, half + math.sqrt(max(half * half - det, 0.0)))
    return worst


def convergence_time_bound(k1: float, k2: float, L: float, s0: float, x20: float) -> float:
    """Moreno & Osorio's bound on the time for s and ṡ to reach 0 from s(0) = s0, x2(0) = w(0) + Δ(0) = x20, s.

    |ζ1| V̇ ≤ −q ‖ζ‖² with q = −:func:`lyapunov_rate_max` > 0; since |ζ1| ≤ ‖ζ‖ and V ≤ λmax(P) ‖ζ‖²,
    d(V^½)/dt ≤ −q / (2 λmax(P)^½), so T ≤ 2 (λmax(P) V(0))^½ / q. Raises ValueError when the gains
    do not satisfy the condition (q ≤ 0).
    """
    q = -lyapunov_rate_max(k1, k2, L)
    if q <= 0:
        raise ValueError(f"k1 = {k1:g}, k2 = {k2:g} do not make V decrease for |Δ̇| ≤ {L:g}")
    p11, p12, p22 = 0.5 * (4 * k2 + k1 * k1), -0.5 * k1, 1.0
    lmax = 0.5 * (p11 + p22) + math.sqrt(0.25 * (p11 - p22) ** 2 + p12 * p12)
    z1 = math.copysign(math.sqrt(abs(s0)), s0)
    v0 = p11 * z1 * z1 + 2 * p12 * z1 * x20 + p22 * x20 * x20
    return 2.0 * math.sqrt(lmax * v0) / q


_LAM = Param(10.0, "1/s", "λ, slope of the surface s = ė + λe (the error decays as e^(−λt) on s = 0)",
             "Levant 1993; docs/controllers.md, § Modern baselines", gt=0.0)


@controller(
    "sta",
    params={
        "lam": _LAM,
        "k1": Param(20.0, "rad^½/s^(3/2)", "k1 of −k1 |s|^½ sign(s)", "Levant 1993; Moreno & Osorio 2012",
                    gt=0.0),
        "k2": Param(250.0, "rad/s³", "k2 of ẇ = −k2 sign(s); needs k2 > 3L + 2L²/k1² for |Δ̇| ≤ L",
                    "Moreno & Osorio 2012", gt=0.0),
        "w0": Param(0.0, "rad/s²", "w(0), the integral term's initial value", "Levant 1993"),
    },
    state_size="n",
    doc="Super-twisting SMC (Levant 1993) on s = ė + λe with the model-based equivalent control: "
        "τ = M (q̈_d − λė + v) + C q̇ + G, v = −k1 |s|^½ sign(s) + w, ẇ = −k2 sign(s); "
        "gains after Moreno & Osorio 2012.",
    signals={SURFACE: "n"},
    state_signals={INTEGRAL: (0, "n")},
    work=1,
    initial_state=lambda n, params: [params["w0"]] * n,
)
def sta(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, work):  # pragma: no cover - jitted
    lam = p.lam
    k1 = p.k1
    k2 = p.k2
    a = work[0]
    for i in range(q.shape[0]):
        ed = qd[i] - qdr[i]
        s = ed + lam * (q[i] - qr[i])
        sg = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
        a[i] = qddr[i] - lam * ed - k1 * math.sqrt(abs(s)) * sg + z[i]
        dz[i] = -k2 * sg
        out[i] = s
    model_torque(M, h, a, u)


def _asta_initial(n, params):
    return [params["w0"]] * n + [params["alpha0"]] * n


@controller(
    "asta",
    params={
        "lam": _LAM,
        "alpha0": Param(1.0, "rad^½/s^(3/2)", "α(0), the initial gain", "Shtessel et al. 2012", gt=0.0),
        "alpha_m": Param(0.5, "rad^½/s^(3/2)", "α_m, the floor below which α only grows (at rate η)",
                         "Shtessel et al. 2012", gt=0.0),
        "omega1": Param(20.0, "rad^½/s^(5/2)", "ω1 of α̇ = ω1 √(γ1/2) sign(|s| − μ)", "Shtessel et al. 2012",
                        gt=0.0),
        "gamma1": Param(2.0, "1", "γ1 of α̇ = ω1 √(γ1/2) sign(|s| − μ)", "Shtessel et al. 2012", gt=0.0),
        "mu": Param(0.002, "rad/s", "μ, the band of |s| inside which α decreases", "Shtessel et al. 2012",
                    gt=0.0),
        "eta": Param(0.1, "rad^½/s^(5/2)", "η, the rate α grows at while α ≤ α_m", "Shtessel et al. 2012",
                     gt=0.0),
        "epsilon": Param(3.0, "rad^½/s^(3/2)", "ε of β = 2εα + λ_β + 4ε²", "Shtessel et al. 2012", gt=0.0),
        "lam_beta": Param(1.0, "rad/s³", "λ_β of β = 2εα + λ_β + 4ε² (the paper's λ)", "Shtessel et al. 2012",
                          gt=0.0),
        "w0": Param(0.0, "rad/s²", "w(0), the integral term's initial value", "Levant 1993"),
    },
    state_size="2n",
    doc="Adaptive-gain super-twisting SMC (Shtessel, Taleb, Plestan 2012) on s = ė + λe through the model: "
        "v = −α |s|^½ sign(s) + w, ẇ = −β sign(s), α̇ = ω1 √(γ1/2) sign(|s| − μ) (η while α ≤ α_m), "
        "β = 2εα + λ_β + 4ε².",
    signals={SURFACE: "n"},
    state_signals={INTEGRAL: (0, "n"), GAIN: ("n", "n")},
    work=1,
    initial_state=_asta_initial,
)
def asta(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, work):  # pragma: no cover - jitted
    n = q.shape[0]
    lam = p.lam
    alpha_m = p.alpha_m
    rate = p.omega1 * math.sqrt(0.5 * p.gamma1)
    mu = p.mu
    eta = p.eta
    eps = p.epsilon
    lam_b = p.lam_beta
    a = work[0]
    for i in range(n):
        ed = qd[i] - qdr[i]
        s = ed + lam * (q[i] - qr[i])
        sg = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
        alpha = z[n + i]
        beta = 2.0 * eps * alpha + lam_b + 4.0 * eps * eps
        a[i] = qddr[i] - lam * ed - alpha * math.sqrt(abs(s)) * sg + z[i]
        dz[i] = -beta * sg
        if alpha > alpha_m:
            d = abs(s) - mu
            dz[n + i] = rate if d > 0.0 else (-rate if d < 0.0 else 0.0)
        else:
            dz[n + i] = eta
        out[i] = s
    model_torque(M, h, a, u)
