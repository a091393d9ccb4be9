"""The two null distributions of a campaign's paired statistics: Student's t and Wilcoxon's signed rank.

They give what ``scipy.stats.t.ppf`` and ``scipy.stats.wilcoxon`` (two-sided, zeros dropped, no
continuity correction, ``method="auto"``) give, to rounding, without importing ``scipy.stats``:
its import takes 1-2 s on a 2-core machine, more than the rest of a campaign's report together.

- :func:`t_quantile`: the ``p`` quantile of Student's t with ``df`` degrees of freedom, by
  bisection of its CDF (the regularized incomplete beta function, by its continued fraction): to
  ~1e-11 relative in the tails, coarser only within 1e-3 of the median (no interval uses it there);
- :func:`wilcoxon_p`: the two-sided p-value of the signed-rank test on paired differences, chosen
  as scipy chooses: the exact null distribution for at most 50 differences without ties or zeros;
  with ties or zeros, every sign pattern enumerated (at most 13 differences), else the normal
  approximation with the tie correction.
"""

from __future__ import annotations

import math
from typing import Sequence

#: Differences up to which the p-value comes from the exact distribution (scipy's ``method="auto"``).
EXACT_MAX = 50
#: Differences with ties or zeros up to which every one of the 2^n sign patterns is counted.
ENUMERATE_MAX = 13


def _beta_cf(a: float, b: float, x: float) -> float:
    """The continued fraction of the incomplete beta function (modified Lentz; Numerical Recipes 6.4)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 400):
        m2 = 2 * m
        for aa in (m * (b - m) * x / ((qam + m2) * (a + m2)), -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))):
            d = 1.0 + aa * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + aa / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < 1e-16:
            break
    return h


def _beta_inc(a: float, b: float, x: float) -> float:
    """The regularized incomplete beta function I_x(a, b), 0 <= x <= 1."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _beta_cf(a, b, x) / a
    return 1.0 - front * _beta_cf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with ``df`` > 0 degrees of freedom."""
    tail = 0.5 * _beta_inc(0.5 * df, 0.5, df / (df + t * t))
    return 1.0 - tail if t > 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The ``p`` quantile (0 < p < 1) of Student's t with ``df`` > 0 degrees of freedom."""
    if p == 0.5:
        return 0.0
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:  # the upper bracket: heavy tails at df = 1 need a few doublings
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _ranks(x: Sequence[float]) -> tuple[list[float], list[int]]:
    """Average ranks (1-based) of ``x`` and the sizes of its groups of tied values."""
    order = sorted(range(len(x)), key=lambda i: x[i])
    ranks = [0.0] * len(x)
    ties = []
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and x[order[j + 1]] == x[order[i]]:
            j += 1
        for k in range(i, j + 1):
            ranks[order[k]] = 0.5 * (i + j) + 1.0
        ties.append(j - i + 1)
        i = j + 1
    return ranks, ties


def _exact_counts(n: int) -> list[float]:
    """The null probabilities of the rank sum of positive differences, 0 .. n (n + 1) / 2, no ties."""
    c = [1.0]
    for k in range(1, n + 1):
        nxt = [0.0] * (k * (k + 1) // 2 + 1)
        for s, v in enumerate(c):
            nxt[s] += 0.5 * v  # rank k negative
            nxt[s + k] += 0.5 * v  # rank k positive
        c = nxt
    return c


def wilcoxon_p(d: Sequence[float]) -> float:
    """Two-sided p-value of the Wilcoxon signed-rank test of the paired differences ``d`` (zeros dropped).

    nan when no difference is non-zero.
    """
    n_all = len(d)
    nz = [float(v) for v in d if v != 0]
    n = len(nz)
    if n == 0:
        return math.nan
    ranks, ties = _ranks([abs(v) for v in nz])
    r_plus = sum(r for r, v in zip(ranks, nz) if v > 0)
    has_ties = any(t > 1 for t in ties)
    if n_all <= EXACT_MAX and not has_ties and n == n_all:
        pmf = _exact_counts(n)
        lo, hi = math.ceil(r_plus), math.floor(r_plus)
        return min(1.0, 2.0 * min(sum(pmf[hi:]), sum(pmf[:lo + 1])))
    if n_all <= ENUMERATE_MAX:
        # every sign pattern of the non-zero differences (a zero's sign changes nothing): the
        # distribution of r_plus given these ranks, ties included; compared with scipy's tolerance
        gamma = abs(100 * 2.220446049250313e-16 * r_plus)
        le = ge = 0
        total = 1 << n
        for mask in range(total):
            s = sum(ranks[i] for i in range(n) if mask >> i & 1)
            le += s <= r_plus + gamma
            ge += s >= r_plus - gamma
        return min(1.0, 2.0 * min(le, ge) / total)
    mean = n * (n + 1) / 4.0
    var = (n * (n + 1) * (2 * n + 1) - sum(t ** 3 - t for t in ties) / 2.0) / 24.0
    z = (r_plus - mean) / math.sqrt(var)
    return min(1.0, math.erfc(abs(z) / math.sqrt(2.0)))
