"""Control laws, jitted, generic in the number of joints n.

Every law reads the tracking state and the model (M, h = C q̇ + G at the measured state) and writes
the commanded torque u_c: (n,) N m, the backup torque u_b: (n,) N m (redundant controller only),
the time derivative of its internal state z, and its internal signals ϑ1, ϑ2.

Controller state layout, the same for every law (unused parts stay 0):
``z[0:n] = σ1`` (rad s), ``z[n:2n] = Λ̂`` (``z[n]`` alone unless Λ̂ is per joint),
``z[2n:3n] = ρ̂``. Parameter vectors follow :mod:`ftclab.sim.registry`'s order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)

from ftclab.sim.registry import (
    COMPUTED_TORQUE,
    INFTSMC,
    INFTSMC_REDUNDANT,
    NFTSMC,
    NTSMC,
    ZERO,
)


@njit(cache=True, inline="always")
def spow(x, a):  # pragma: no cover - jitted
    """x^[a] = sign(x) |x|^a (eq. 6)."""
    if x == 0.0:
        return 0.0
    return math.copysign(abs(x) ** a, x)


@njit(cache=True, inline="always")
def sat(x):  # pragma: no cover - jitted
    """Unit saturation (29) with its boundary layer folded into x."""
    if x > 1.0:
        return 1.0
    if x < -1.0:
        return -1.0
    return x


@njit(cache=True, error_model="numpy", inline="always")
def chol_solve(M, b, L, out):  # pragma: no cover - jitted
    """Solve M x = b for SPD M: (n, n) by Cholesky into L: (n, n) workspace; x into out: (n,)."""
    n = b.shape[0]
    if n == 2:  # closed form for the paper's arm: the generic loops cost more than the solve
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        if not (det > 0.0 and M[0, 0] > 0.0):
            out[0] = math.nan
            out[1] = math.nan
            return
        x0 = (M[1, 1] * b[0] - M[0, 1] * b[1]) / det
        out[1] = (M[0, 0] * b[1] - M[1, 0] * b[0]) / det
        out[0] = x0
        return
    for i in range(n):
        for j in range(i + 1):
            acc = M[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(acc) if acc > 0.0 else math.nan
            else:
                L[i, j] = acc / L[j, j]
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * out[k]
        out[i] = acc / L[i, i]
    for i in range(n - 1, -1, -1):
        acc = out[i]
        for k in range(i + 1, n):
            acc -= L[k, i] * out[k]
        out[i] = acc / L[i, i]


def _control(kind, n, cp, q, qd, qr, qdr, qddr, M, h, z, u, ub, dz, th1, th2, w, L):  # pragma: no cover
    """Evaluate one control law for n joints.

    q, qd: measured (n,) rad, rad/s; qr, qdr, qddr: reference (n,) rad, rad/s, rad/s²;
    M: (n, n), h: (n,) the model at (q, q̇); z: (3n,) state; outputs u, ub: (n,) N m, dz: (3n,),
    th1, th2: (n,) ϑ1, ϑ2; w: (6, n) and L: (n, n) workspace.
    """
    for i in range(n):
        ub[i] = 0.0
    for i in range(dz.shape[0]):
        dz[i] = 0.0
    a = w[0]
    if kind == ZERO:
        for i in range(n):
            u[i] = 0.0
        return
    if kind == COMPUTED_TORQUE:
        kp = cp[0]
        kd = cp[1]
        for i in range(n):
            a[i] = qddr[i] - kd * (qd[i] - qdr[i]) - kp * (q[i] - qr[i])
    elif kind == NTSMC:
        beta = cp[0]
        pq = cp[1]
        K = cp[2]
        phi = cp[3]
        for i in range(n):
            e = q[i] - qr[i]
            ed = qd[i] - qdr[i]
            # ė^[2-p/q] = ė |ė| / |ė|^(p/q): one pow instead of two.
            ad = abs(ed)
            pw_ = ad**pq if ad > 0.0 else 0.0
            s = e + math.copysign(pw_, ed) / beta
            tail = ed * ad / pw_ if ad > 0.0 else 0.0
            a[i] = qddr[i] - beta / pq * tail - K * sat(s / phi)
    elif kind == NFTSMC:
        k1 = cp[0]
        k2 = cp[1]
        g1 = cp[2]
        g2 = cp[3]
        K = cp[4]
        ks = cp[5]
        phi = cp[6]
        for i in range(n):
            e = q[i] - qr[i]
            ed = qd[i] - qdr[i]
            # |x|^(a-1) = |x|^a / |x| and ė^[2-γ2] = ė |ė| / |ė|^γ2: two pows instead of four.
            ae = abs(e)
            ad = abs(ed)
            pe = ae**g1 if ae > 0.0 else 0.0
            pd = ad**g2 if ad > 0.0 else 0.0
            s = e + k1 * math.copysign(pe, e) + k2 * math.copysign(pd, ed)
            tail = ed * ad / pd if ad > 0.0 else 0.0
            de = pe / ae if ae > 0.0 else (1.0 if g1 == 1.0 else 0.0)
            a[i] = qddr[i] - tail * (1.0 + k1 * g1 * de) / (k2 * g2) - K * sat(s / phi) - ks * s
    else:  # INFTSMC or INFTSMC_REDUNDANT
        k1 = cp[0]
        k2 = cp[1]
        p = cp[2]
        zeta = cp[3]
        beta = cp[4]
        gam = cp[5]
        vs = cp[6]
        delta = cp[7]
        omega = cp[8]
        eps_s = cp[9]
        eps_a = cp[10]
        deadzone = cp[12]
        per_joint = cp[13] != 0.0
        # ε_α^(γ-1) and ε_s^(p-1), precomputed by derived_params (the last two entries).
        floor_a = cp[cp.shape[0] - 2]
        floor_s = cp[cp.shape[0] - 1]
        xi = w[1]
        norm1 = 0.0
        for i in range(n):
            e = q[i] - qr[i]
            ed = qd[i] - qdr[i]
            s = ed + k1 * e
            # |x|^(a-1) is taken as |x|^a / |x| to save a pow on the hot path.
            abs_s = abs(s)
            sp = abs_s**p if abs_s > 0.0 else 0.0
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
            xi[i] = p * (sp / abs_s if abs_s >= eps_s else floor_s)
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
            th1[i] = sig1
            th2[i] = t2
            dz[i] = sig2
            norm1 += abs(t2)
            if per_joint:
                dz[n + i] = abs(t2) / delta if abs(t2) > deadzone else 0.0
        if not per_joint:
            dz[n] = norm1 / delta if norm1 > deadzone else 0.0
    for i in range(n):
        acc = h[i]
        for j in range(n):
            acc += M[i, j] * a[j]
        u[i] = acc
    if kind == INFTSMC_REDUNDANT:
        gain = cp[14]
        project = cp[16] != 0.0
        xi = w[1]
        b = w[2]
        y = w[3]
        for i in range(n):
            b[i] = xi[i] * th2[i]
        chol_solve(M, b, L, y)  # M is symmetric, so M⁻ᵀ Ξ ϑ2 = M⁻¹ Ξ ϑ2
        for i in range(n):
            rho = z[2 * n + i]
            ub[i] = (1.0 - rho) * u[i]
            d = gain * y[i] * u[i]
            if project and ((rho <= 0.0 and d < 0.0) or (rho >= 1.0 and d > 0.0)):
                d = 0.0
            dz[2 * n + i] = d


# One law, two compilations: inlined where it runs at every RK4 stage (continuous mode), called
# where it runs once per control period (sampled mode), to bound the kernel's compile time.
control = njit(cache=True, error_model="numpy", _nrt=False)(_control)
control_inline = njit(cache=True, error_model="numpy", inline="always")(_control)


@njit(cache=True, error_model="numpy", _nrt=False)
def project_state(kind, cp, z, n):  # pragma: no cover - jitted
    """Clip ρ̂ to [0, 1] after an integration step when projection is on."""
    if kind == INFTSMC_REDUNDANT and cp[16] != 0.0:
        for i in range(n):
            r = z[2 * n + i]
            if r < 0.0:
                z[2 * n + i] = 0.0
            elif r > 1.0:
                z[2 * n + i] = 1.0


def derived_params(kind: int, cp: np.ndarray) -> np.ndarray:
    """The kernel's parameter vector: the registry's parameters, then constants derived from them."""
    if kind in (INFTSMC, INFTSMC_REDUNDANT):
        p, gam, eps_s, eps_a = cp[2], cp[5], cp[9], cp[10]
        return np.concatenate([cp, [eps_a ** (gam - 1.0), eps_s ** (p - 1.0)]])
    return cp


def initial_state(kind: int, cp: np.ndarray, n: int) -> np.ndarray:
    """z(0): (3n,) — σ1 = 0, Λ̂ = Λ̂(0), ρ̂ = ρ̂(0)."""
    z = np.zeros(3 * n)
    if kind in (INFTSMC, INFTSMC_REDUNDANT):
        z[n : 2 * n] = cp[11]
    if kind == INFTSMC_REDUNDANT:
        z[2 * n :] = cp[15]
    return z
