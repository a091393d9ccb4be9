"""The paper's two baselines: nonsingular terminal SMC (NTSMC) and nonsingular fast terminal SMC (NFTSMC).

Both act through the model, τ = M a + C q̇ + G, with a per-joint sliding variable and a boundary layer.
"""

from __future__ import annotations

import math

from ftclab.sim.controllers.common import model_torque, sat
from ftclab.sim.law import Param, controller


@controller(
    "ntsmc",
    params={
        "beta": Param(1.0, "1", "β of the sliding variable", "Feng 2002", gt=0.0),
        "p_over_q": Param(5 / 3, "1", "p/q, ratio of odd integers", "Feng 2002", gt=1.0, lt=2.0),
        "K": Param(25.0, "rad/s²", "switching gain", "Feng 2002", gt=0.0),
        "phi": Param(0.05, "rad", "boundary layer of sat(s/φ)", "Feng 2002", gt=0.0),
    },
    doc="Nonsingular terminal SMC (Feng, Yu, Man 2002): s = e + β⁻¹ ė^[p/q], "
        "a = q̈_d - β (q/p) ė^[2-p/q] - K sat(s/φ), τ = M a + C q̇ + G.",
    work=1,
)
def ntsmc(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, work):  # pragma: no cover - jitted
    beta = p.beta
    pq = p.p_over_q
    K = p.K
    phi = p.phi
    a = work[0]
    for i in range(q.shape[0]):
        e = q[i] - qr[i]
        ed = qd[i] - qdr[i]
        # ė^[2-p/q] = ė |ė| / |ė|^(p/q): one pow instead of two.
        ad = abs(ed)
        pw_ = ad**pq if ad > 0.0 else 0.0
        s = e + math.copysign(pw_, ed) / beta
        tail = ed * ad / pw_ if ad > 0.0 else 0.0
        a[i] = qddr[i] - beta / pq * tail - K * sat(s / phi)
    model_torque(M, h, a, u)


@controller(
    "nftsmc",
    params={
        "k1": Param(1.0, "1", "gain of e^[γ1]", "Yang 2011", gt=0.0),
        "k2": Param(0.5, "1", "gain of ė^[γ2]", "Yang 2011", gt=0.0),
        "gamma1": Param(2.0, "1", "γ1 > γ2", "Yang 2011", gt=1.0),
        "gamma2": Param(5 / 3, "1", "γ2", "Yang 2011", gt=1.0, lt=2.0),
        "K": Param(25.0, "rad/s²", "switching gain", "Yang 2011", gt=0.0),
        "ks": Param(5.0, "1/s²", "linear reaching gain k_s", "Yang 2011", ge=0.0),
        "phi": Param(0.05, "rad", "boundary layer of sat(s/φ)", "Yang 2011", gt=0.0),
    },
    doc="Nonsingular fast terminal SMC (Yang & Yang 2011): s = e + k1 e^[γ1] + k2 ė^[γ2], "
        "a = q̈_d - (k2 γ2)⁻¹ ė^[2-γ2] (1 + k1 γ1 |e|^(γ1-1)) - K sat(s/φ) - k_s s.",
    work=1,
    checks=[("gamma1", ">", "gamma2")],
)
def nftsmc(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, work):  # pragma: no cover - jitted
    k1 = p.k1
    k2 = p.k2
    g1 = p.gamma1
    g2 = p.gamma2
    K = p.K
    ks = p.ks
    phi = p.phi
    a = work[0]
    for i in range(q.shape[0]):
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
    model_torque(M, h, a, u)
