"""Reference laws: computed torque on the model, and no torque at all."""

from __future__ import annotations

from ftclab.sim.controllers.common import model_torque
from ftclab.sim.law import Param, controller


@controller(
    "computed_torque",
    params={
        "kp": Param(100.0, "1/s²", "proportional gain", "", gt=0.0),
        "kd": Param(20.0, "1/s", "derivative gain", "", gt=0.0),
    },
    doc="Computed torque on the model: τ = M (q̈_d - kd ė - kp e) + C q̇ + G.",
    work=1,
)
def computed_torque(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, work):  # pragma: no cover - jitted
    kp = p.kp
    kd = p.kd
    a = work[0]
    for i in range(q.shape[0]):
        a[i] = qddr[i] - kd * (qd[i] - qdr[i]) - kp * (q[i] - qr[i])
    model_torque(M, h, a, u)


@controller("zero", doc="No torque (free arm), for model checks.")
def zero(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):  # pragma: no cover - jitted
    for i in range(q.shape[0]):
        u[i] = 0.0
