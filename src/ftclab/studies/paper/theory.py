"""The paper's finite-time bounds as pure functions, to set beside the measured times.

Li, Yang, Chen, Lai (2022) prove two finite times, both from Lemma 2 (for V̇ ≤ -a V - b V^c with
a, b > 0, 0 < c < 1, V reaches 0 by t0 + ln((a V(t0)^(1-c) + b) / b) / (a (1 - c))):

* the reaching time t_r of the backstepping variables ϑ1 = σ1, ϑ2 = σ2 - α1, bound (22), with the
  corrected (21) of docs/paper.md, § Errata, 5: V̇2 ≤ -2ζ V2 - 2^((1+γ)/2) β V2^((1+γ)/2), where
  V2 = ½(‖ϑ1‖² + ‖ϑ2‖²). It holds from the moment t0 at which Λ̂ + ς exceeds the true bound Λ of
  ‖Ξ Δ‖ (Theorem 1), so t0 is not necessarily 0;
* the convergence time t_c on the sliding surface σ2 = 0, bound (13) as re-derived in docs/paper.md,
  § Errata, 5: there ė = -k1 e - k2^(1/p) e^[1/p], and with W = ‖e‖² Lemma 1 gives
  Ẇ ≤ -2 k1 W - 2 k2^(1/p) W^((1+1/p)/2).

:func:`surface_time` is the exact time of that surface dynamics for one joint (a scalar ODE with a
closed form), a sharper reference than (13) for comparing with a measured convergence time.

Everything here is plain Python on floats: no numpy, no ftclab imports.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

__all__ = [
    "lemma2_time",
    "v2",
    "reaching_time_bound",
    "convergence_time_bound",
    "surface_time",
]


def lemma2_time(a: float, b: float, c: float, v0: float) -> float:
    """Time for V to reach 0 under V̇ ≤ -a V - b V^c (Lemma 2, eq. 12), from V(t0) = v0.

    Returns ``ln((a v0^(1-c) + b) / b) / (a (1 - c))`` (the bound minus t0).
    Needs a > 0, b > 0 (the paper's "β < 0" is a typo: docs/paper.md, § Errata, 5), 0 < c < 1, v0 ≥ 0.
    """
    if not (a > 0 and b > 0 and 0 < c < 1 and v0 >= 0):
        raise ValueError(f"Lemma 2 needs a > 0, b > 0, 0 < c < 1, V(t0) ≥ 0; got a={a}, b={b}, c={c}, V={v0}")
    return math.log((a * v0 ** (1.0 - c) + b) / b) / (a * (1.0 - c))


def v2(theta1: Iterable[float], theta2: Iterable[float]) -> float:
    """V2 = ½(‖ϑ1‖² + ‖ϑ2‖²), the Lyapunov function of the reaching phase (Section 3)."""
    return 0.5 * (sum(x * x for x in theta1) + sum(x * x for x in theta2))


def reaching_time_bound(v2_t0: float, zeta: float, beta: float, gamma: float, t0: float = 0.0) -> float:
    """Upper bound of the reaching time t_r, eq. (22) with the corrected (21) (docs/paper.md, § Errata, 5).

        t_r ≤ t0 + ln((2ζ V2(t0)^((1-γ)/2) + 2^((1+γ)/2) β) / (2^((1+γ)/2) β)) / (ζ (1 - γ))

    v2_t0: V2 at t0 (see :func:`v2`; ϑ mixes the units of s^[p] and e, as in the paper); zeta: ζ,
    1/s; beta: β > 0; gamma: γ in (0, 1); t0: s, the time from which Λ̂ + ς ≥ Λ holds. Returns s.
    """
    if not 0 < gamma < 1:
        raise ValueError(f"γ must be in (0, 1), got {gamma}")
    c = 0.5 * (1.0 + gamma)
    return t0 + lemma2_time(2.0 * zeta, 2.0**c * beta, c, v2_t0)


def convergence_time_bound(e_tr: Sequence[float], k1: float, k2: float, p: float) -> float:
    """Upper bound of the time from t_r to e = 0 on the surface σ2 = 0, eq. (13) re-derived.

        t_c ≤ p / (k1 (p - 1)) · ln((k1 S + k2^(1/p)) / k2^(1/p)),  S = (Σ e_i(t_r)²)^((1 - 1/p)/2)

    (the paper prints the factor as "p k1 (p - 1)"; docs/paper.md, § Errata, 5). e_tr: e(t_r) per joint,
    rad; k1: 1/s; k2 > 0; p in (1, 2). Returns s.
    """
    if not 1 < p < 2:
        raise ValueError(f"p must be in (1, 2), got {p}")
    if not (k1 > 0 and k2 > 0):
        raise ValueError(f"k1 and k2 must be > 0, got k1={k1}, k2={k2}")
    w = sum(x * x for x in e_tr)
    # Lemma 2 on W = ‖e‖²: a = 2 k1, b = 2 k2^(1/p), c = (1 + 1/p)/2.
    return lemma2_time(2.0 * k1, 2.0 * k2 ** (1.0 / p), 0.5 * (1.0 + 1.0 / p), w)


def surface_time(e0: float, k1: float, k2: float, p: float, to: float = 0.0) -> float:
    """Exact time for one joint on σ2 = 0 (ė = -k1 e - k2^(1/p) e^[1/p]) to go from |e0| to ``to``.

    With y = |e|^(1 - 1/p), ẏ = -(1 - 1/p)(k1 y + k2^(1/p)), so

        t = p / (k1 (p - 1)) · ln((k1 |e0|^(1-1/p) + k2^(1/p)) / (k1 to^(1-1/p) + k2^(1/p))).

    e0, to: rad (0 ≤ to); returns s (0 when |e0| ≤ to). With one joint and ``to = 0`` this equals
    :func:`convergence_time_bound`; with several joints the bound is larger than every joint's time.
    """
    if not 1 < p < 2:
        raise ValueError(f"p must be in (1, 2), got {p}")
    if not (k1 > 0 and k2 > 0) or to < 0:
        raise ValueError(f"need k1 > 0, k2 > 0, to ≥ 0; got k1={k1}, k2={k2}, to={to}")
    x0 = abs(e0)
    if x0 <= to:
        return 0.0
    r = 1.0 - 1.0 / p
    c = k2 ** (1.0 / p)
    return math.log((k1 * x0**r + c) / (k1 * to**r + c)) / (k1 * r)
