"""Small dense linear algebra for the kernel and the laws: jitted, allocation-free."""

from __future__ import annotations

import math

from numba import njit

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)


@njit(cache=True, error_model="numpy", inline="always")
def chol_solve(M, b, L, out):  # pragma: no cover - jitted
    """Solve M x = b for SPD M: (n, n) by Cholesky into L: (n, n) workspace; x into out: (n,)."""
    chol_solve_n(b.shape[0], M, b, L, out)


@njit(cache=True, error_model="numpy", inline="always")
def solve2(m00, m01, m10, m11, b0, b1):  # pragma: no cover - jitted
    """x = M⁻¹ b for a 2 × 2 symmetric positive definite M = [[m00, m01], [m10, m11]], as a pair (the
    closed form; nan, nan where M is not positive definite). The kernel's two-joint path calls it with
    values it holds in registers, :func:`chol_solve_n` with arrays: one formula, the same bits."""
    det = m00 * m11 - m01 * m10
    if not (det > 0.0 and m00 > 0.0):
        return math.nan, math.nan
    return (m11 * b0 - m01 * b1) / det, (m00 * b1 - m10 * b0) / det


@njit(cache=True, error_model="numpy", inline="always")
def chol_solve_n(n, M, b, L, out):  # pragma: no cover - jitted
    """:func:`chol_solve` of the first n rows, n given: inlined where n is a compile-time constant (the
    kernel's joint count), its loops unroll (n = 7: 0.17 µs a solve instead of 0.25).

    L's diagonal holds 1 / l_ii, so that each row costs one division, not one per entry (0.13 µs at n = 7).
    """
    if n == 2:  # closed form for the paper's arm: the generic loops cost more than the solve
        out[0], out[1] = solve2(M[0, 0], M[0, 1], M[1, 0], M[1, 1], b[0], b[1])
        return
    for i in range(n):
        for j in range(i + 1):
            acc = M[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = 1.0 / math.sqrt(acc) if acc > 0.0 else math.nan
            else:
                L[i, j] = acc * L[j, j]
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * out[k]
        out[i] = acc * L[i, i]
    for i in range(n - 1, -1, -1):
        acc = out[i]
        for k in range(i + 1, n):
            acc -= L[k, i] * out[k]
        out[i] = acc * L[i, i]
