"""Open-loop torques of known integral: the logged-torque tests (tests/sim/test_logged_torque.py)."""

import math

from ftclab import Param, controller


@controller("sine_cubic_u", params={"a": Param(0.1, unit="N m"), "w": Param(50.0, unit="rad/s"),
                                    "c0": Param(0.05, unit="N m"), "c1": Param(-0.2, unit="N m/s"),
                                    "c3": Param(0.4, unit="N m/s³")})
def sine_cubic_u(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
    """u1 = a sin(w t); u2 = c0 + c1 t + c3 t³ (a cubic: RK4's quadrature, Simpson's rule, is exact on it)."""
    u[0] = p[0] * math.sin(p[1] * t)
    u[1] = p[2] + p[3] * t + p[4] * t * t * t
