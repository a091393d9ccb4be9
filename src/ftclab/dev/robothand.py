"""A hand-written compiled loop of scenarios/panda_fault.toml under INFTSMC, the yardstick of the robot bench.

The same plant (the RNEA and CRBA of :mod:`ftclab.sim.rigidbody` over the Panda's arrays, as the native
function the engine calls: by default the one generated for the Panda's frames, :mod:`ftclab.sim.rigidgen`,
or :func:`ftclab.sim.rigidgen.general`, the general code) and the same
law (INFTSMC (24) with the scenario's gains, Ξ and |ϑ1| floored as in ftclab.sim.controllers), the
scenario's reference, disturbance and faults written out as code, RK4 at h, e logged at 1 kHz: no
dispatch, no expression functions, no generic fault tables. ``python -m ftclab.dev.robotbench``
compares the engine with it; the tests compare their trajectories (a second implementation).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import ftclab.sim.jit  # noqa: F401  (cache location)

from ftclab.sim import rigidgen
from ftclab.sim.exprgen import data_ptr
from ftclab.sim.linalg import chol_solve_n
from ftclab.sim.rigidbody import PW_ROWS

# scenarios/panda_fault.toml, written out (the test checks they agree); INFTSMC with ζ = 60, β = 20 as there.
HOME = np.array([0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398])
AMP = np.array([0.2, 0.15, 0.2, 0.2, 0.3, 0.2, 0.3])
OMEGA_REF = np.array([1.0, 1.5, 1.2, 1.5, 2.0, 1.8, 2.5])
EFFORT = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
DIST_SCALE = 0.3
K1, K2, P, ZETA, BETA, GAM, VS, DELTA, OMEGA, EPS_S, EPS_A = 1.0, 0.8, 9 / 7, 60.0, 20.0, 0.6, 0.15, 0.5, 0.15, 1e-3, 1e-2


FLOOR_A = EPS_A ** (GAM - 1.0)  # |ϑ1|^(γ-1) below ε_α
FLOOR_S = EPS_S ** (P - 1.0)  # |s|^(p-1) below ε_s


@njit(cache=True, error_model="numpy", inline="always")
def _pow(ax, a):  # pragma: no cover - jitted
    """|x|^a from ax = |x| ≥ 0 (0 at 0)."""
    return ax**a if ax > 0.0 else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _inftsmc(n, t, x, z, M, h, u, dz):  # pragma: no cover - jitted
    """u = M a + h of INFTSMC (24) at state x (2n,), controller state z = [σ1 (n), Λ̂]; fills dz.

    Three powers per joint, as a fast hand-written law would: |x|^(a-1) is |x|^a / |x| above the floor.
    """
    lam = z[n]
    norm1 = 0.0
    for i in range(n):
        arg = OMEGA_REF[i] * t
        sn = math.sin(arg)
        qr = HOME[i] + AMP[i] * sn
        qdr = AMP[i] * OMEGA_REF[i] * math.cos(arg)
        qddr = -AMP[i] * OMEGA_REF[i] * OMEGA_REF[i] * sn
        e = x[i] - qr
        ed = x[n + i] - qdr
        s = ed + K1 * e
        abs_s = abs(s)
        sp = _pow(abs_s, P)
        sig2 = math.copysign(sp, s) + K2 * e
        sig1 = z[i]
        abs1 = abs(sig1)
        g1 = _pow(abs1, GAM)
        t2 = sig2 + ZETA * sig1 + BETA * math.copysign(g1, sig1)
        da = -ZETA * sig2 - GAM * BETA * (g1 / abs1 if abs1 >= EPS_A else FLOOR_A) * sig2
        xi = P * (sp / abs_s if abs_s >= EPS_S else FLOOR_S)
        sat = min(max(t2 / OMEGA, -1.0), 1.0)
        v = -K2 * ed + da - sig1 - ZETA * t2 - sat * (lam + VS) - BETA * math.copysign(_pow(abs(t2), GAM), t2)
        dz[i] = sig2
        norm1 += abs(t2)
        u[n + i] = qddr - K1 * ed + v / xi  # the acceleration a, kept beside u
    dz[n] = norm1 / DELTA
    for i in range(n):
        acc = h[i]
        for j in range(n):
            acc += M[i, j] * u[n + j]
        u[i] = acc


@njit(cache=True, error_model="numpy", inline="always")
def _accel(n, t, x, u, M, h, L, b, qdd):  # pragma: no cover - jitted
    """q̈ of the Panda under the clamped torque, the scaled (40) on joints 2 and 4, and (41) from 1 s."""
    for i in range(n):
        b[i] = min(max(u[i], -EFFORT[i]), EFFORT[i]) - h[i]
    w2 = x[n + 1]
    w4 = x[n + 3]
    b[1] -= DIST_SCALE * (0.5 * w2 + math.sin(3.0 * x[1]) + 0.3 * math.sin(w2))
    b[3] -= DIST_SCALE * (1.3 * w4 + 1.1 * math.sin(2.0 * x[3]) + 0.8 * math.sin(w4))
    chol_solve_n(7, M, b, L, qdd)  # the engine's solve, its size a constant as in the kernel
    if t >= 1.0:
        qdd[1] += 15.0 * math.sin(x[1] * x[3]) + 3.0 * math.cos(x[n + 1] * x[3]) + 0.3 * math.cos(x[n + 3])
        qdd[3] += -0.2 * u[3]  # u: the commanded torque, as the scenario's expressions read it


@njit(cache=True, error_model="numpy")
def panda_fault(dyn, pp, n_steps, hstep, sampled, ctrl_every, log_every, e_log):  # pragma: no cover - jitted
    """Run the scenario from the home pose at rest; fills e_log (n_steps // log_every + 1, 7) rad; returns Λ̂.

    dyn: M and h as a native function of pp (:data:`ftclab.sim.rigidgen.SIGNATURE`)."""
    n = 7
    x = np.zeros(2 * n)
    for i in range(n):
        x[i] = HOME[i]
    z = np.zeros(n + 1)
    xs = np.empty(2 * n)
    zs = np.empty(n + 1)
    kx = np.empty((4, 2 * n))
    kz = np.empty((4, n + 1))
    M = np.empty((n, n))
    L = np.empty((n, n))
    h = np.empty(n)
    pw = np.empty((PW_ROWS, n))
    u = np.zeros(2 * n)
    b = np.empty(n)
    qdd = np.empty(n)
    dz = np.empty(n + 1)
    for k in range(n_steps + 1):
        t = k * hstep
        if k % log_every == 0:
            for i in range(n):
                e_log[k // log_every, i] = x[i] - (HOME[i] + AMP[i] * math.sin(OMEGA_REF[i] * t))
        if k == n_steps:
            break
        if sampled and k % ctrl_every == 0:
            dyn(data_ptr(pp), data_ptr(x), data_ptr(x[n:]), data_ptr(M), data_ptr(h), data_ptr(pw))
            _inftsmc(n, t, x, z, M, h, u, dz)
            for i in range(n + 1):
                z[i] += ctrl_every * hstep * dz[i]
        for st in range(4):
            c = 0.0 if st == 0 else (hstep if st == 3 else 0.5 * hstep)
            for i in range(2 * n):
                xs[i] = x[i] + (c * kx[st - 1, i] if st > 0 else 0.0)
            dyn(data_ptr(pp), data_ptr(xs), data_ptr(xs[n:]), data_ptr(M), data_ptr(h), data_ptr(pw))
            if not sampled:
                for i in range(n + 1):
                    zs[i] = z[i] + (c * kz[st - 1, i] if st > 0 else 0.0)
                _inftsmc(n, t + c, xs, zs, M, h, u, dz)
                for i in range(n + 1):
                    kz[st, i] = dz[i]
            _accel(n, t + c, xs, u, M, h, L, b, qdd)
            for i in range(n):
                kx[st, i] = xs[n + i]
                kx[st, n + i] = qdd[i]
        for i in range(2 * n):
            x[i] += hstep / 6.0 * (kx[0, i] + 2.0 * kx[1, i] + 2.0 * kx[2, i] + kx[3, i])
        if not sampled:
            for i in range(n + 1):
                z[i] += hstep / 6.0 * (kz[0, i] + 2.0 * kz[1, i] + 2.0 * kz[2, i] + kz[3, i])
    return z[n]


def run(pp: np.ndarray, duration: float = 10.0, h: float = 1e-4, sampled: bool = False,
        dynamics: object = None) -> tuple[np.ndarray, float]:
    """e: (k, 7) rad at 1 kHz and the final Λ̂; pp: the Panda's rigid-body array (ftclab.sim.urdf);
    dynamics: its M and h as a native function (default: generated for pp, :func:`ftclab.sim.rigidgen.native`)."""
    steps = int(round(duration / h))
    every = int(round(1e-3 / h))
    e = np.zeros((steps // every + 1, 7))
    dyn = rigidgen.native(pp) if dynamics is None else dynamics
    lam = panda_fault(dyn, pp, steps, h, sampled, every, every, e)
    return e, float(lam)
