"""A hand-written compiled loop of the paper's fault scenario under INFTSMC, for ``make bench``.

Everything is specialised: two joints, Table 1 with the paper's gravity, (39), (40), (41) read
literally, the default INFTSMC gains, RK4 at h, logging e at 1 kHz. No dispatch, no interpreter,
no generic loops. It is the yardstick the engine's speed is compared with, and a second,
independent implementation of the same closed loop that the tests compare the engine with.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import ftclab.sim.jit  # noqa: F401  (cache location)

A1 = 1 / 12 + 0.25 + 0.4 + 3.0 + 3.0
A2 = 0.4 + 3.0
A3 = 3.0
E1 = -7.0 / 12.0
E2 = 9.81
K1, K2, P, ZETA, BETA, GAM, VS, DELTA, OMEGA, EPS_S, EPS_A = 1.0, 0.8, 9 / 7, 180.0, 60.0, 0.6, 0.15, 0.5, 0.15, 1e-3, 1e-2


@njit(cache=True, error_model="numpy", inline="always")
def _sp(x, a):  # pragma: no cover - jitted
    return math.copysign(abs(x) ** a, x) if x != 0.0 else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _control(t, q1, q2, w1, w2, s11, s12, lam):  # pragma: no cover - jitted
    """INFTSMC (24): returns u1, u2 and the derivatives of σ1 (2) and Λ̂."""
    a1 = 0.54 + 3.0 * t
    a2 = 2.1108 + 3.0 * t
    r1 = 0.33 + 0.1 * math.sin(a1)
    r2 = 0.41 + 0.1 * math.sin(a2)
    rd1 = 0.3 * math.cos(a1)
    rd2 = 0.3 * math.cos(a2)
    rdd1 = -0.9 * math.sin(a1)
    rdd2 = -0.9 * math.sin(a2)
    m11, m12, m22, h1, h2 = _model(q1, q2, w1, w2)
    acc1, sg1, n1 = _joint(q1 - r1, w1 - rd1, s11, rdd1, lam)
    acc2, sg2, n2 = _joint(q2 - r2, w2 - rd2, s12, rdd2, lam)
    return (m11 * acc1 + m12 * acc2 + h1, m12 * acc1 + m22 * acc2 + h2, sg1, sg2, (n1 + n2) / DELTA)


@njit(cache=True, error_model="numpy", inline="always")
def _model(q1, q2, w1, w2):  # pragma: no cover - jitted
    """M (m11, m12, m22) and h = C q̇ + G of Table 1 with the paper's gravity."""
    c2 = math.cos(q2)
    s2 = math.sin(q2)
    hh = A3 * s2
    c1 = math.cos(q1)
    c12 = c1 * c2 - math.sin(q1) * s2
    g2 = A3 * E2 * c12
    g1 = g2 + (A1 - A2 + E1) * E2 * c1
    h1 = -hh * w2 * w1 - hh * (w1 + w2) * w2 + g1
    h2 = hh * w1 * w1 + g2
    return A1 + 2 * A3 * c2, A2 + A3 * c2, A2, h1, h2


@njit(cache=True, error_model="numpy", inline="always")
def _joint(e, ed, sig1, qdd, lam):  # pragma: no cover - jitted
    s = ed + K1 * e
    sig2 = _sp(s, P) + K2 * e
    t2 = sig2 + ZETA * sig1 + BETA * _sp(sig1, GAM)
    da = -ZETA * sig2 - GAM * BETA * max(abs(sig1), EPS_A) ** (GAM - 1.0) * sig2
    xi = P * max(abs(s), EPS_S) ** (P - 1.0)
    sat = min(max(t2 / OMEGA, -1.0), 1.0)
    v = -K2 * ed + da - sig1 - ZETA * t2 - sat * (lam + VS) - BETA * _sp(t2, GAM)
    return qdd - K1 * ed + v / xi, sig2, abs(t2)


@njit(cache=True, error_model="numpy", inline="always")
def _plant(t, q1, q2, w1, w2, u1, u2):  # pragma: no cover - jitted
    """q̈ under (40) and (41) (joint 2's fault at acceleration level, as (1) reads)."""
    m11, m12, m22, h1, h2 = _model(q1, q2, w1, w2)
    b1 = u1 - h1 - (0.5 * w1 + math.sin(3 * q1) + 0.3 * math.sin(w1))
    b2 = u2 - h2 - (1.3 * w2 + 1.1 * math.sin(2 * q2) + 0.8 * math.sin(w2))
    det = m11 * m22 - m12 * m12
    a1 = (m22 * b1 - m12 * b2) / det
    a2 = (m11 * b2 - m12 * b1) / det
    if t >= 1.0:
        a1 += 15 * math.sin(q1 * q2) + 3 * math.cos(w1 * q2) + 0.3 * math.cos(w2)
        a2 += -0.2 * u2
    return a1, a2


@njit(cache=True, error_model="numpy")
def fault_inftsmc(n_steps, h, sampled, ctrl_every, log_every, e_log):  # pragma: no cover - jitted
    """Run the fault scenario; fills e_log: (n_steps // log_every + 1, 2) rad. Returns Λ̂(end)."""
    x = np.zeros(4)
    z = np.zeros(3)  # σ1 (2), Λ̂
    kx = np.empty((4, 4))
    kz = np.empty((4, 3))
    u1 = 0.0
    u2 = 0.0
    for k in range(n_steps + 1):
        t = k * h
        if k % log_every == 0:
            r1 = 0.33 + 0.1 * math.sin(0.54 + 3.0 * t)
            r2 = 0.41 + 0.1 * math.sin(2.1108 + 3.0 * t)
            e_log[k // log_every, 0] = x[0] - r1
            e_log[k // log_every, 1] = x[1] - r2
        if k == n_steps:
            break
        if sampled and k % ctrl_every == 0:
            c = _control(t, x[0], x[1], x[2], x[3], z[0], z[1], z[2])
            u1 = c[0]
            u2 = c[1]
            dt = ctrl_every * h
            z[0] += dt * c[2]
            z[1] += dt * c[3]
            z[2] += dt * c[4]
        for st in range(4):
            cst = 0.0 if st == 0 else (h if st == 3 else 0.5 * h)
            xs0 = x[0] + (cst * kx[st - 1, 0] if st > 0 else 0.0)
            xs1 = x[1] + (cst * kx[st - 1, 1] if st > 0 else 0.0)
            xs2 = x[2] + (cst * kx[st - 1, 2] if st > 0 else 0.0)
            xs3 = x[3] + (cst * kx[st - 1, 3] if st > 0 else 0.0)
            if not sampled:
                zs0 = z[0] + (cst * kz[st - 1, 0] if st > 0 else 0.0)
                zs1 = z[1] + (cst * kz[st - 1, 1] if st > 0 else 0.0)
                zs2 = z[2] + (cst * kz[st - 1, 2] if st > 0 else 0.0)
                c = _control(t + cst, xs0, xs1, xs2, xs3, zs0, zs1, zs2)
                u1 = c[0]
                u2 = c[1]
                kz[st, 0] = c[2]
                kz[st, 1] = c[3]
                kz[st, 2] = c[4]
            a1, a2 = _plant(t + cst, xs0, xs1, xs2, xs3, u1, u2)
            kx[st, 0] = xs2
            kx[st, 1] = xs3
            kx[st, 2] = a1
            kx[st, 3] = a2
        for i in range(4):
            x[i] += h / 6 * (kx[0, i] + 2 * kx[1, i] + 2 * kx[2, i] + kx[3, i])
        if not sampled:
            for i in range(3):
                z[i] += h / 6 * (kz[0, i] + 2 * kz[1, i] + 2 * kz[2, i] + kz[3, i])
    return z[2]


def run(duration: float = 10.0, h: float = 1e-4, sampled: bool = False) -> tuple[np.ndarray, float]:
    """e: (k, 2) rad at 1 kHz and the final Λ̂."""
    n = int(round(duration / h))
    e = np.zeros((n // 10 + 1, 2))
    lam = fault_inftsmc(n, h, sampled, 10, 10, e)
    return e, float(lam)
