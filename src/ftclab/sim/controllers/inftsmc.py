"""The paper's laws: the integral nonsingular fast terminal SMC (INFTSMC) and its redundant version.

Li, Yang, Chen, Lai 2022, eqs. (7), (16), (19), (23), (24), (29), (30) and (32)-(37), with the
readings of docs/paper.md. State z: ``z[0:n] = σ1`` (rad s), ``z[n:2n] = Λ̂`` (``z[n]`` alone unless
Λ̂ is per joint) and, for the redundant law, ``z[2n:3n] = ρ̂``. Logged: ``theta1``, ``theta2`` (ϑ1, ϑ2)
from ``out``, ``lambda_hat`` and ``rho_hat`` from z.
"""

from __future__ import annotations

import math

from numba import njit

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)
from ftclab.sim.controllers.common import chol_solve, model_torque, sat, spow
from ftclab.sim.law import Param, controller
from ftclab.sim.signals import LAMBDA_HAT, RHO_HAT, THETA1, THETA2

_POS = dict(gt=0.0)
_NONNEG = dict(ge=0.0)

PARAMS: dict[str, Param] = {
    "k1": Param(1.0, "1/s", "gain of s = ė + k1 e", "(7)", **_POS),
    "k2": Param(0.8, "(rad/s)^p / rad", "gain of σ2 = s^[p] + k2 e", "(7)", **_POS),
    "p": Param(9 / 7, "1", "exponent of s^[p]; the paper's '9' is read as 9/7 (docs/paper.md, § Gains)", "(7)",
               gt=1.0, lt=2.0),
    "zeta": Param(180.0, "1/s", "ζ, linear gain of the virtual control α1 and of ϑ2", "(16), (19)", **_POS),
    "beta": Param(60.0, "1", "β, gain of the fractional-power terms", "(16), (19)", **_POS),
    "gamma": Param(0.6, "1", "γ, exponent of ϑ^[γ] (also the paper's r)", "(16), (30)", gt=0.5, lt=1.0),
    "varsigma": Param(0.15, "1", "ς, small constant added to Λ̂ (the paper's η)", "(19), (24)", **_NONNEG),
    "delta": Param(0.5, "1", "δ, adaptation law Λ̂̇ = ‖ϑ2‖₁ / δ", "(23)", **_POS),
    "omega": Param(0.15, "1", "ω, boundary layer of sat(ϑ2)", "(29)", **_POS),
    "eps_s": Param(1e-3, "rad/s", "ε_s, Ξ_i = p max(|s_i|, ε_s)^(p-1) (regularises Ξ⁻¹)",
                   "docs/paper.md, § Errata, 2", **_POS),
    "eps_alpha": Param(1e-2, "rad s", "ε_α, floor of |ϑ1| in |ϑ1|^(γ-1) of α̇1",
                       "(30), docs/paper.md, § Errata, 3", **_POS),
    "lambda0": Param(0.0, "1", "Λ̂(0)", "(23)", **_NONNEG),
    "lambda_deadzone": Param(0.0, "1", "Λ̂ is frozen while ‖ϑ2‖₁ is below this (0: the paper's law)",
                             "docs/paper.md, § Errata, 6", **_NONNEG),
    "lambda_per_joint": Param(False, "", "one Λ̂_i per joint driven by |ϑ2_i| instead of one Λ̂",
                              "docs/paper.md, § Errata, 6"),
}

REDUNDANT_PARAMS: dict[str, Param] = PARAMS | {
    "rho_gain": Param(1.0, "1", "adaptation gain of ρ̂̇_i = gain (M⁻ᵀ Ξ ϑ2)_i u_ci", "(36)-(37)", **_NONNEG),
    "rho0": Param(1.0, "1", "ρ̂(0), initial effectiveness estimate", "(34)", ge=0.0, le=1.0),
    "projection": Param(True, "", "project ρ̂ onto [0, 1] (the literal law diverges: docs/paper.md, "
                        "§ Redundant controller)", "docs/paper.md, § Redundant controller"),
}

def _constants(params) -> dict[str, float]:
    """ε_α^(γ-1) and ε_s^(p-1): the floors of the two fractional powers, once per run."""
    return {"floor_alpha": params["eps_alpha"] ** (params["gamma"] - 1.0),
            "floor_s": params["eps_s"] ** (params["p"] - 1.0)}


def _initial(n, params) -> list[float]:
    z = [0.0] * n + [params["lambda0"]] * n
    if "rho0" in params:
        z += [params["rho0"]] * n
    return z


def _bounds(n, params):
    """ρ̂ stays in [0, 1] when projection is on (the only bounded part of z)."""
    inf = math.inf
    lo = [-inf] * (2 * n) + [0.0 if params["projection"] else -inf] * n
    hi = [inf] * (2 * n) + [1.0 if params["projection"] else inf] * n
    return lo, hi


def _lambda_width(n, params) -> int:
    return n if params["lambda_per_joint"] else 1


@njit(cache=True, error_model="numpy", inline="always")
def _core(q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, work):  # pragma: no cover - jitted
    """The INFTSMC command u (24) with α̇1 of Remark 3, sat (29) and the adaptation (23).

    Leaves Ξ in work[1] and ϑ2 in out[n:2n] for the redundant law.
    """
    n = q.shape[0]
    k1 = p.k1
    k2 = p.k2
    pw = p.p
    zeta = p.zeta
    beta = p.beta
    gam = p.gamma
    vs = p.varsigma
    delta = p.delta
    omega = p.omega
    eps_s = p.eps_s
    eps_a = p.eps_alpha
    deadzone = p.lambda_deadzone
    per_joint = p.lambda_per_joint
    floor_a = p.floor_alpha
    floor_s = p.floor_s
    a = work[0]
    xi = work[1]
    norm1 = 0.0
    for i in range(n):
        e = q[i] - qr[i]
        ed = qd[i] - qdr[i]
        s = ed + k1 * e
        # |x|^(a-1) is taken as |x|^a / |x| to save a pow on the hot path.
        abs_s = abs(s)
        sp = abs_s**pw if abs_s > 0.0 else 0.0
        sig2 = math.copysign(sp, s) + k2 * e
        sig1 = z[i]
        abs1 = abs(sig1)
        g1 = abs1**gam if abs1 > 0.0 else 0.0
        alpha1 = -zeta * sig1 - beta * math.copysign(g1, sig1)
        t2 = sig2 - alpha1
        # Remark 3 with |ϑ1| floored at ε_α (docs/paper.md, § Errata, 3); ϑ̇1 = σ2 is known exactly.
        fl = g1 / abs1 if abs1 >= eps_a else floor_a
        dalpha1 = -zeta * sig2 - gam * beta * fl * sig2
        # Ξ_i = p max(|s_i|, ε_s)^(p-1) (docs/paper.md, § Errata, 2).
        xi[i] = pw * (sp / abs_s if abs_s >= eps_s else floor_s)
        lam = z[n + i] if per_joint else z[n]
        v = (
            -k2 * ed
            + dalpha1
            - sig1
            - zeta * t2
            - sat(t2 / omega) * (lam + vs)
            - beta * spow(t2, gam)
        )
        a[i] = qddr[i] - k1 * ed + v / xi[i]
        out[i] = sig1
        out[n + i] = t2
        dz[i] = sig2
        norm1 += abs(t2)
        if per_joint:
            dz[n + i] = abs(t2) / delta if abs(t2) > deadzone else 0.0
    if not per_joint:
        dz[n] = norm1 / delta if norm1 > deadzone else 0.0
    model_torque(M, h, a, u)


_SIGNALS = {THETA1: "n", THETA2: "n"}


@controller(
    "inftsmc",
    params=PARAMS,
    state_size="2n",
    doc="The paper's integral nonsingular fast terminal SMC with adaptive Λ̂: (24) with α̇1 of "
        "Remark 3, sat (29) and the adaptation (23).",
    signals=_SIGNALS,
    state_signals={LAMBDA_HAT: ("n", _lambda_width)},
    work=2,
    initial_state=_initial,
    constants=_constants,
)
def inftsmc(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, work):  # pragma: no cover - jitted
    _core(q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, work)


@controller(
    "inftsmc_redundant",
    params=REDUNDANT_PARAMS,
    state_size="3n",
    doc="The redundant controller (32)-(37): the INFTSMC command u_c plus u_b = (1 - ρ̂) u_c "
        "delivered by the backup actuator, with ρ̂ estimated online.",
    signals=_SIGNALS,
    state_signals={LAMBDA_HAT: ("n", _lambda_width), RHO_HAT: ("2n", "n")},
    backup=True,
    work=lambda n, params: 4 + n,
    initial_state=_initial,
    state_bounds=_bounds,
    constants=_constants,
)
def inftsmc_redundant(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, ub, work):  # pragma: no cover - jitted
    _core(q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, work)
    n = q.shape[0]
    gain = p.rho_gain
    project = p.projection
    xi = work[1]
    b = work[2]
    y = work[3]
    L = work[4:]
    for i in range(n):
        b[i] = xi[i] * out[n + i]
    chol_solve(M, b, L, y)  # M is symmetric, so M⁻ᵀ Ξ ϑ2 = M⁻¹ Ξ ϑ2
    for i in range(n):
        rho = z[2 * n + i]
        ub[i] = (1.0 - rho) * u[i]
        d = gain * y[i] * u[i]
        if project and ((rho <= 0.0 and d < 0.0) or (rho >= 1.0 and d > 0.0)):
            d = 0.0
        dz[2 * n + i] = d
