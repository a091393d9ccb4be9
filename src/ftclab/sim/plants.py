"""Manipulator dynamics: M(q), C(q, q̇)q̇ + G(q), and planar forward kinematics.

Three models share one numeric interface so that the simulation kernel can dispatch on an integer:

- ``two_link_tool`` (kind 0): the paper's two-link arm holding a tool (Table 1, Slotine & Li 1987),
  in the ``a1..a4, e1, e2`` parametrisation of docs/paper.md, § Plant (Table 1).
  ``pp = [a1, a2, a3, a4, e1, e2, l1, l2]``.
- ``planar`` (kind 1): an n-link planar arm with revolute joints, relative angles, q measured from +x,
  gravity along -y. Written in absolute link angles θ = T q (T lower-triangular ones), where the
  kinetic energy is ½ ωᵀ D(θ) ω with D_jk = A_jk cos(θ_j - θ_k) and A constant, so that
  M = Tᵀ D T, C q̇ = Tᵀ (S ω²) with S_jk = A_jk sin(θ_j - θ_k), G_k = Tᵀ (g_k cos θ_k).
  ``pA = A`` (n, n), ``pg = g_k`` (n,), ``pp[6 + i]`` unused; link lengths in ``pl`` (n,).
- ``urdf`` (kind 2): a 3D arm of revolute joints read from URDF (:mod:`ftclab.sim.urdf`), M by the
  CRBA and h by the RNEA of :mod:`ftclab.sim.rigidbody` over ``pp`` (its layout is there);
  ``pA``, ``pg`` unused; h includes the joints' viscous damping D q̇.

Every function here is numba-jitted, allocation-free where it sits on the hot path, and also
callable from Python (tests, replay).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)

from ftclab.sim import rigidbody

if TYPE_CHECKING:
    from ftclab.sim.urdf import UrdfArm

TWO_LINK_TOOL = 0
PLANAR = 1
URDF = 2
#: The kind of each scenario ``[plant] model``.
KINDS = {"two_link_tool": TWO_LINK_TOOL, "planar": PLANAR, "urdf": URDF}

PW_ROWS = max(4, rigidbody.PW_ROWS)
"""Rows of the plant workspace ``pw`` (PW_ROWS, n) of :func:`mass_and_bias` (planar: 4; urdf: the RNEA's)."""


@dataclass(frozen=True)
class PlantModel:
    """A built plant, ready for the kernel.

    kind: TWO_LINK_TOOL, PLANAR or URDF; n: joints; pp: (8,) two-link coefficients, or the urdf
    arm's rigid-body array; pA: (n, n) planar inertia coefficients kg m²; pg: (n,) planar gravity
    coefficients N m; lengths: (n,) m, used for drawing and kinematics of the planar arms (urdf: 0);
    arm: the URDF arm (names, limits, files) of a urdf plant, else None.
    """

    kind: int
    n: int
    pp: np.ndarray
    pA: np.ndarray
    pg: np.ndarray
    lengths: np.ndarray
    arm: "UrdfArm | None" = None

    def _model(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        M = np.empty((self.n, self.n))
        h = np.empty(self.n)
        mass_and_bias(self.kind, self.pp, self.pA, self.pg, np.asarray(q, float), np.asarray(qd, float), M, h,
                      np.empty((PW_ROWS, self.n)))
        return M, h

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q): (n, n) kg m², for q: (n,) rad."""
        return self._model(q, np.zeros(self.n))[0]

    def bias(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, q̇)q̇ + G(q): (n,) N m (urdf: + D q̇, the joints' damping)."""
        return self._model(q, qd)[1]

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """G(q): (n,) N m."""
        return self.bias(q, np.zeros(self.n))

    def coriolis_matrix(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, q̇): (n, n) N m s, the Christoffel-consistent factorisation (Ṁ - 2C skew).

        The two-link and planar arms only: no control law uses C, and a urdf arm gives C q̇ in bias().
        """
        if self.kind == URDF:
            raise NotImplementedError("coriolis_matrix: a urdf plant gives C(q, q̇)q̇ through bias()")
        C = np.empty((self.n, self.n))
        coriolis_matrix(self.kind, self.pp, self.pA, q, qd, C)
        return C

    def potential(self, q: np.ndarray) -> float:
        """Potential energy whose gradient is G(q): J."""
        if self.kind == URDF:
            return float(rigidbody.potential(self.pp, np.asarray(q, float), np.empty((self.n, 3, 3)),
                                             np.empty((self.n, 3))))
        return float(potential(self.kind, self.pp, self.pg, q))

    def frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """urdf: world rotations (n, 3, 3) and origins (n, 3) m of the joint frames (axis +z) at q: (n,) rad."""
        Rw = np.empty((self.n, 3, 3))
        pos = np.empty((self.n, 3))
        rigidbody.frames(self.pp, np.asarray(q, float), Rw, pos)
        return Rw, pos

    def end_effector(self, q: np.ndarray) -> np.ndarray:
        """urdf: the end-effector frame's origin (arm.ee_frame) in the world at q: (n,) rad, (3,) m."""
        assert self.arm is not None
        Rw, pos = self.frames(q)
        return pos[-1] + Rw[-1] @ self.arm.ee_offset

    def kinetic(self, q: np.ndarray, qd: np.ndarray) -> float:
        """½ q̇ᵀ M(q) q̇: J."""
        return float(0.5 * qd @ self.mass_matrix(q) @ qd)

    def joint_positions(self, q: np.ndarray) -> np.ndarray:
        """Joint and tip positions in the plane: (n + 1, 2) m, base first; q: (n,) rad."""
        out = np.empty((self.n + 1, 2))
        forward_kinematics(self.lengths, q, out)
        return out


def two_link_tool(
    *,
    m1: float,
    l1: float,
    lc1: float,
    I1: float,
    me: float,
    lce: float,
    Ie: float,
    de: float,
    e1: float,
    e2: float,
    tool_length: float,
) -> PlantModel:
    """The paper's arm from the Table 1 parameters (docs/paper.md, § Plant (Table 1) gives a1..a4)."""
    a1 = I1 + m1 * lc1**2 + Ie + me * lce**2 + me * l1**2
    a2 = Ie + me * lce**2
    a3 = me * l1 * lce * math.cos(de)
    a4 = me * l1 * lce * math.sin(de)
    pp = np.array([a1, a2, a3, a4, e1, e2, l1, tool_length], dtype=np.float64)
    return PlantModel(
        kind=TWO_LINK_TOOL,
        n=2,
        pp=pp,
        pA=np.zeros((2, 2)),
        pg=np.zeros(2),
        lengths=np.array([l1, tool_length], dtype=np.float64),
    )


def planar(
    *,
    masses: np.ndarray,
    lengths: np.ndarray,
    com: np.ndarray,
    inertias: np.ndarray,
    g: float,
) -> PlantModel:
    """An n-link planar arm. All inputs (n,): kg, m, m (from the joint along the link), kg m²."""
    m = np.asarray(masses, dtype=np.float64)
    ln = np.asarray(lengths, dtype=np.float64)
    c = np.asarray(com, dtype=np.float64)
    inertia = np.asarray(inertias, dtype=np.float64)
    n = m.size
    # r[i, j]: lever of link j's angle on link i's centre of mass.
    r = np.zeros((n, n))
    for i in range(n):
        r[i, :i] = ln[:i]
        r[i, i] = c[i]
    A = np.einsum("i,ij,ik->jk", m, r, r) + np.diag(inertia)
    pg = g * (m @ r)
    return PlantModel(kind=PLANAR, n=n, pp=np.zeros(8), pA=A, pg=pg, lengths=ln.copy())


def urdf(arm: "UrdfArm") -> PlantModel:
    """A 3D arm read from URDF by :func:`ftclab.sim.urdf.load_arm`."""
    return PlantModel(kind=URDF, n=arm.n, pp=arm.pp, pA=np.zeros((1, 1)), pg=np.zeros(1), lengths=np.zeros(arm.n),
                      arm=arm)


def scaled(plant: PlantModel, x: float) -> PlantModel:
    """The plant with every mass and inertia × x: M, C q̇ and G scale by x (a urdf arm's damping does not)."""
    import dataclasses

    pp, pA, pg = plant.pp.copy(), plant.pA * x, plant.pg * x
    if plant.kind == TWO_LINK_TOOL:
        pp[:5] *= x  # a1..a4 and e1 (e2 = g / l1 is not a mass)
    elif plant.kind == URDF:
        for i in range(plant.n):
            o = rigidbody.HEAD + i * rigidbody.STRIDE
            pp[o + 13:o + 23] *= x  # mass, first moment, rotational inertia
    return dataclasses.replace(plant, pp=pp, pA=pA, pg=pg)


@njit(cache=True, error_model="numpy", inline="always")
def mass_and_bias(kind, pp, pA, pg, q, qd, M, h, pw):  # pragma: no cover - jitted
    """Fill M: (n, n) kg m² and h = C(q, q̇)q̇ + G(q): (n,) N m. pw: (PW_ROWS, n) workspace (planar, urdf)."""
    if kind == URDF:
        # Not inlined: the RNEA compiles once for every joint count and keeps the kernel's compile short.
        rigidbody.rnea_crba(pp, q, qd, M, h, pw)
    elif kind == TWO_LINK_TOOL:
        two_link_mass_and_bias(pp, q, qd, M, h)
    else:
        planar_mass_and_bias(pA, pg, q, qd, M, h, pw)


# One function per kind, so that a kernel compiled for one plant kind inlines that plant alone
# (ftclab.sim.kernel: a third of the code to type and lower).
@njit(cache=True, error_model="numpy", inline="always")
def paper_disturbance(q0, q1, w0, w1):  # pragma: no cover - jitted
    """F(q̇) + τ_d of the paper's (40) on the two-link arm at q = (q0, q1) rad, q̇ = (w0, w1) rad/s: the
    pair (joint 1, joint 2) N m. The kernel's branch and the expressions' function that folds it in
    (:mod:`ftclab.sim.exprgen`) both call it: one formula, the same bits."""
    return (0.5 * w0 + math.sin(3.0 * q0) + 0.3 * math.sin(w0),
            1.3 * w1 + 1.1 * math.sin(2.0 * q1) + 0.8 * math.sin(w1))


@njit(cache=True, error_model="numpy", inline="always")
def two_link_mass_and_bias(pp, q, qd, M, h):  # pragma: no cover - jitted
    """mass_and_bias of the two-link arm (kind TWO_LINK_TOOL)."""
    two_link_mass_and_bias_at(pp, q[0], q[1], qd[0], qd[1], M, h)


@njit(cache=True, error_model="numpy", inline="always")
def two_link_mass_and_bias_at(pp, q0, q1, w0, w1, M, h):  # pragma: no cover - jitted
    """:func:`two_link_mass_and_bias` at q = (q0, q1) rad, q̇ = (w0, w1) rad/s given as numbers (the
    kernel's stage state is in registers)."""
    a1 = pp[0]
    a2 = pp[1]
    a3 = pp[2]
    a4 = pp[3]
    e1 = pp[4]
    e2 = pp[5]
    c1 = math.cos(q0)
    s1 = math.sin(q0)
    c2 = math.cos(q1)
    s2 = math.sin(q1)
    m12 = a2 + a3 * c2 + a4 * s2
    M[0, 0] = a1 + 2.0 * a3 * c2 + 2.0 * a4 * s2
    M[0, 1] = m12
    M[1, 0] = m12
    M[1, 1] = a2
    hh = a3 * s2 - a4 * c2
    # cos/sin(q1 + q2) by the addition formulas: four trig calls instead of five.
    c12 = c1 * c2 - s1 * s2
    s12 = s1 * c2 + c1 * s2
    g2 = a3 * e2 * c12 + a4 * e2 * s12
    g1 = g2 + (a1 - a2 + e1) * e2 * c1
    h[0] = -hh * w1 * w0 - hh * (w0 + w1) * w1 + g1
    h[1] = hh * w0 * w0 + g2


@njit(cache=True, error_model="numpy", inline="always")
def planar_mass_and_bias(pA, pg, q, qd, M, h, pw):  # pragma: no cover - jitted
    """mass_and_bias of the n-link planar arm (kind PLANAR)."""
    n = q.shape[0]
    # Planar: absolute angles and rates by prefix sums.
    th = 0.0
    om = 0.0
    ct = pw[0]
    st = pw[1]
    w = pw[2]
    v = pw[3]
    for j in range(n):
        th += q[j]
        om += qd[j]
        ct[j] = math.cos(th)
        st[j] = math.sin(th)
        w[j] = om
    # D_jk = A_jk cos(θj-θk); v_j = Σ_k A_jk sin(θj-θk) ω_k²; M = Tᵀ D T via suffix sums.
    for j in range(n):
        acc = 0.0
        for k in range(n):
            sjk = st[j] * ct[k] - ct[j] * st[k]
            acc += pA[j, k] * sjk * w[k] * w[k]
        v[j] = acc + pg[j] * ct[j]
    for j in range(n):
        run = 0.0
        for k in range(n - 1, -1, -1):
            run += pA[j, k] * (ct[j] * ct[k] + st[j] * st[k])
            M[j, k] = run
    for k in range(n):
        run = 0.0
        for j in range(n - 1, -1, -1):
            run += M[j, k]
            M[j, k] = run
    run = 0.0
    for j in range(n - 1, -1, -1):
        run += v[j]
        h[j] = run


@njit(cache=True, error_model="numpy")
def coriolis_matrix(kind, pp, pA, q, qd, C):  # pragma: no cover - jitted
    """Fill C(q, q̇): (n, n) N m s such that Ṁ - 2C is skew-symmetric."""
    n = q.shape[0]
    if kind == TWO_LINK_TOOL:
        hh = pp[2] * math.sin(q[1]) - pp[3] * math.cos(q[1])
        C[0, 0] = -hh * qd[1]
        C[0, 1] = -hh * (qd[0] + qd[1])
        C[1, 0] = hh * qd[0]
        C[1, 1] = 0.0
        return
    th = np.cumsum(q)
    w = np.cumsum(qd)
    Cabs = np.empty((n, n))
    for j in range(n):
        for k in range(n):
            Cabs[j, k] = pA[j, k] * math.sin(th[j] - th[k]) * w[k]
    # C = Tᵀ Cabs T: suffix sums over rows and columns.
    for j in range(n):
        run = 0.0
        for k in range(n - 1, -1, -1):
            run += Cabs[j, k]
            C[j, k] = run
    for k in range(n):
        run = 0.0
        for j in range(n - 1, -1, -1):
            run += C[j, k]
            C[j, k] = run


@njit(cache=True, error_model="numpy")
def potential(kind, pp, pg, q):  # pragma: no cover - jitted
    """Potential energy V(q) with ∇V = G(q): J."""
    if kind == TWO_LINK_TOOL:
        a1, a2, a3, a4, e1, e2 = pp[0], pp[1], pp[2], pp[3], pp[4], pp[5]
        q12 = q[0] + q[1]
        return a3 * e2 * math.sin(q12) - a4 * e2 * math.cos(q12) + (a1 - a2 + e1) * e2 * math.sin(q[0])
    th = 0.0
    V = 0.0
    for k in range(q.shape[0]):
        th += q[k]
        V += pg[k] * math.sin(th)
    return V


@njit(cache=True, error_model="numpy")
def forward_kinematics(lengths, q, out):  # pragma: no cover - jitted
    """Fill out: (n + 1, 2) m with the base, each joint and the tip; q: (n,) rad, from +x."""
    x = 0.0
    y = 0.0
    th = 0.0
    out[0, 0] = 0.0
    out[0, 1] = 0.0
    for i in range(q.shape[0]):
        th += q[i]
        x += lengths[i] * math.cos(th)
        y += lengths[i] * math.sin(th)
        out[i + 1, 0] = x
        out[i + 1, 1] = y


def forward_kinematics_batch(lengths: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Joint positions for a trajectory: q (k, n) rad -> (k, n + 1, 2) m."""
    th = np.cumsum(q, axis=1)
    seg = np.stack([lengths * np.cos(th), lengths * np.sin(th)], axis=-1)
    out = np.zeros((q.shape[0], q.shape[1] + 1, 2))
    out[:, 1:, :] = np.cumsum(seg, axis=1)
    return out
