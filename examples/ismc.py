"""An ftclab controller plugin: integral sliding-mode control with a boundary layer (ISMC).

Load it with ``ftclab run examples/ismc.toml --plugin examples/ismc.py`` (docs/controllers.md).

Per joint i, with e = q - q_d and the integral of the error z_i = ∫ e_i dt as the law's state:

    s_i  = ė_i + 2 λ_i e_i + λ_i² z_i                          sliding variable, rad/s
    a_i  = q̈_d,i - 2 λ_i ė_i - λ_i² e_i - K sat(s_i / φ)       desired acceleration, rad/s²
    τ    = M(q) a + C(q, q̇) q̇ + G(q)                           on the controller's model

On an exact model ṡ = -K sat(s/φ): s reaches the layer |s| ≤ φ within (|s(0)| - φ) / K seconds and
then decays as exp(-K t / φ); on s = 0 the error obeys ë + 2λė + λ²e = 0 (critically damped, a double
pole at -λ). The integral term removes the steady error a constant bias torque would leave.
"""

from ftclab import Param, controller
from ftclab.sim.law import Signal

# Keyed by a Signal record, a signal gets its unit and meaning (ftclab controllers and the docs show them).
S = Signal("s", "n", "rad/s", "the sliding variable s = ė + 2λe + λ²∫e dt")
E_INT = Signal("e_int", "n", "rad s", "the integral of the tracking error ∫e dt, the law's state")


@controller(
    "ismc",
    params={
        "lam": Param(5.0, unit="1/s", doc="bandwidth λ of the error dynamics", gt=0.0, per_joint=True),
        "K": Param(30.0, unit="rad/s²", doc="reaching gain", gt=0.0),
        "phi": Param(0.05, unit="rad/s", doc="boundary layer of sat(s/φ)", gt=0.0),
    },
    state_size="n",
    signals={S: "n"},
    state_signals={E_INT: (0, "n")},
    work=1,
    doc="Integral sliding-mode control with a boundary layer (an example plugin).",
)
def ismc(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, work):
    n = q.shape[0]
    K = p.K
    phi = p.phi
    a = work[0]
    for i in range(n):
        lam = p.lam[i]  # a per-joint gain reads as an (n,) array
        e = q[i] - qr[i]
        ed = qd[i] - qdr[i]
        s = ed + 2.0 * lam * e + lam * lam * z[i]
        sat = max(-1.0, min(1.0, s / phi))
        a[i] = qddr[i] - 2.0 * lam * ed - lam * lam * e - K * sat
        out[i] = s
        dz[i] = e
    for i in range(n):
        acc = h[i]
        for j in range(n):
            acc += M[i, j] * a[j]
        u[i] = acc
