"""Fixed-time nonsingular terminal sliding mode (``fixed_time_ntsm``): a settling bound that does not
depend on the initial error.

The design has the structure of Zuo 2015 (IET Control Theory Appl. 9(4):545-552): a surface and a
reaching law each with a high power (> 1) and a low power (< 1). It is ftclab's variant of that
structure, not Zuo's exact surface: the surface is Polyakov's fixed-time ODE in e, made nonsingular
by a continuation (below); docs/controllers.md, § Modern baselines says what was and was not checked against
the paper.

Per joint, e = q − q_d, through the model like the paper's laws:

    σ = ė + φ(e),          φ(e) = a e^[m] + b ψ(e)                     (surface)
    τ = M (q̈_d − φ'(e) ė + v) + C q̇ + G,   so that σ̇ = v + Δ
    v = −c1 σ^[p] − c2 σ^[g] − K sat(σ/φ_b)                             (reaching law)

with m, p > 1 and 0 < r, g < 1. On σ = 0 the error obeys ė = −a e^[m] − b e^[r], and σ obeys
σ̇ ≤ −c1 |σ|^p − c2 |σ|^g outside the boundary layer while K ≥ |Δ|. By the fixed-time lemma
(Polyakov 2012, IEEE TAC 57(8); used by Zuo 2015) each reaches its target within

    T_σ ≤ 1/(c1 (p − 1)) + 1/(c2 (1 − g)),     T_e ≤ 1/(a (m − 1)) + 1/(b (1 − r)),

whatever the initial error: T_max = T_σ + T_e (:func:`settling_bound`). The high power dominates far
from the target (so a 10× larger error costs little time), the low power near it.

*Nonsingular.* φ'(e) = a m |e|^(m−1) + b r |e|^(r−1) is unbounded at e = 0, and it multiplies ė in
the equivalent control. ftclab removes the singularity as Feng, Yu, Han 2013 (Automatica 49(6)) do:
ψ(e) = e^[r] is continued inside |e| < ε by l1 e + l2 e|e|, l1 = (2 − r) ε^(r−1), l2 = (r − 1) ε^(r−2): ψ and ψ'
are continuous at |e| = ε and ψ' ≤ l1 is bounded. The bound T_e then holds down to |e| = ε; inside,
the error decays exponentially at rate ≈ b l1. The discontinuous sign of Zuo's reaching law is
replaced by sat(σ/φ_b), as in the paper's NTSMC and NFTSMC baselines (docs/paper.md, § Baseline
controllers), so the loop settles in a band, not at 0.

Logged: ``sigma`` (n) rad/s.
"""

from __future__ import annotations

import math

from ftclab.sim.controllers.common import model_torque, sat
from ftclab.sim.law import Param, Signal, controller

#: The logged surface (declared once, with its unit).
SURFACE = Signal("sigma", "n", "rad/s", "the fixed-time surface σ = ė + φ(e)", symbol="σ")

__all__ = ["settling_bound", "surface_time"]


def settling_bound(params: dict) -> dict[str, float]:
    """The fixed-time bounds of ``fixed_time_ntsm``, s: reaching (T_σ), surface (T_e) and T_max."""
    t_sigma = 1.0 / (params["c1"] * (params["p"] - 1.0)) + 1.0 / (params["c2"] * (1.0 - params["g"]))
    t_e = 1.0 / (params["a"] * (params["m"] - 1.0)) + 1.0 / (params["b"] * (1.0 - params["r"]))
    return {"reaching": t_sigma, "surface": t_e, "total": t_sigma + t_e}


def surface_time(e0: float, e1: float, a: float, m: float, b: float, r: float, steps: int = 20000) -> float:
    """Time for ė = −a e^[m] − b e^[r] to go from |e0| down to |e1| (0 < e1 ≤ |e0|), s (the exact integral
    ∫ de / (a e^m + b e^r), by the midpoint rule on a log grid)."""
    lo, hi = e1, abs(e0)
    if not 0 < lo <= hi:
        raise ValueError("need 0 < e1 <= |e0|")
    x0, x1 = math.log(lo), math.log(hi)
    dx = (x1 - x0) / steps
    total = 0.0
    for k in range(steps):
        e = math.exp(x0 + (k + 0.5) * dx)
        total += e * dx / (a * e**m + b * e**r)
    return total


def _constants(params) -> dict[str, float]:
    """l1 = (2 − r) ε^(r−1) and l2 = (r − 1) ε^(r−2) of the continuation inside |e| < ε, once per run."""
    r, eps = params["r"], params["eps"]
    return {"l1": (2.0 - r) * eps ** (r - 1.0), "l2": (r - 1.0) * eps ** (r - 2.0)}


@controller(
    "fixed_time_ntsm",
    params={
        "a": Param(2.0, "1/(rad^(m−1) s)", "gain of the high-power term a e^[m] of the surface", "Zuo 2015",
                   gt=0.0),
        "m": Param(2.0, "1", "m > 1, the high power of the surface", "Zuo 2015", gt=1.0),
        "b": Param(5.0, "rad^(1−r)/s", "gain of the low-power term b e^[r] of the surface", "Zuo 2015", gt=0.0),
        "r": Param(0.5, "1", "0 < r < 1, the low power of the surface", "Zuo 2015", gt=0.0, lt=1.0),
        "eps": Param(1e-3, "rad", "ε, below which e^[r] is continued by l1 e + l2 e|e| (no singular φ')",
                     "Feng, Yu, Han 2013", gt=0.0),
        "c1": Param(1.0, "1/((rad/s)^(p−1) s)", "gain of −c1 σ^[p] of the reaching law", "Zuo 2015", gt=0.0),
        "p": Param(2.0, "1", "p > 1, the high power of the reaching law", "Zuo 2015", gt=1.0),
        "c2": Param(5.0, "(rad/s)^(1−g)/s", "gain of −c2 σ^[g] of the reaching law", "Zuo 2015", gt=0.0),
        "g": Param(0.5, "1", "0 < g < 1, the low power of the reaching law", "Zuo 2015", gt=0.0, lt=1.0),
        "K": Param(25.0, "rad/s²", "switching gain; K ≥ |Δ| keeps the bounds (docs/controllers.md, § Modern baselines)",
                   "Zuo 2015", ge=0.0),
        "phi": Param(0.05, "rad/s", "φ_b, boundary layer of sat(σ/φ_b) (0 < φ_b; Zuo: sign)",
                     "docs/paper.md, § Baseline controllers", gt=0.0),
    },
    doc="Fixed-time nonsingular terminal SMC (after Zuo 2015): σ = ė + a e^[m] + b e^[r] (e^[r] continued "
        "by l1 e + l2 e|e| inside |e| < ε), τ = M (q̈_d − φ'(e) ė + v) + C q̇ + G, "
        "v = −c1 σ^[p] − c2 σ^[g] − K sat(σ/φ_b); settling bound independent of the initial error.",
    signals={SURFACE: "n"},
    work=1,
    constants=_constants,
)
def fixed_time_ntsm(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, work):  # pragma: no cover - jitted
    a = p.a
    m = p.m
    b = p.b
    r = p.r
    eps = p.eps
    c1 = p.c1
    pp = p.p
    c2 = p.c2
    g = p.g
    K = p.K
    phi = p.phi
    l1 = p.l1
    l2 = p.l2
    acc = work[0]
    for i in range(q.shape[0]):
        e = q[i] - qr[i]
        ed = qd[i] - qdr[i]
        ae = abs(e)
        # |e|^m and |e|^(m−1) = |e|^m / |e|: one pow for each power.
        pm = ae**m if ae > 0.0 else 0.0
        dm = pm / ae if ae > 0.0 else (1.0 if m == 1.0 else 0.0)
        if ae >= eps:
            pr = ae**r
            psi = math.copysign(pr, e)
            dpsi = r * pr / ae
        else:
            psi = l1 * e + l2 * e * ae
            dpsi = l1 + 2.0 * l2 * ae
        sig = ed + a * math.copysign(pm, e) + b * psi
        dphi = a * m * dm + b * dpsi
        asig = abs(sig)
        reach = 0.0
        if asig > 0.0:
            reach = c1 * math.copysign(asig**pp, sig) + c2 * math.copysign(asig**g, sig)
        acc[i] = qddr[i] - dphi * ed - reach - K * sat(sig / phi)
        out[i] = sig
    model_torque(M, h, acc, u)
