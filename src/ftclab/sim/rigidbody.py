"""Rigid-body algorithms of a serial or branched arm of revolute joints: RNEA, CRBA, kinematics, energy.

The model is one flat float64 array ``pp`` (so that the kernel's plant arguments keep their types),
built once by :mod:`ftclab.sim.urdf` from a Pinocchio model. Every joint frame is turned so that its
axis is the local +z: the joint's motion subspace is then S = [e_z; 0] and its rotation Rz(q).

Layout of ``pp`` (n joints, parents before children as Pinocchio orders them):

- ``pp[0:3]``: the base's spatial acceleration a₀ = -g, m/s² (gravity enters the RNEA as a base
  accelerating upward, Featherstone's trick); ``pp[3]``: n.
- joint i at ``o = HEAD + i * STRIDE``: ``pp[o]`` parent index (-1: the base); ``pp[o+1:o+10]`` the
  rotation R₀ of the joint frame at q = 0 in its parent's frame, row-major; ``pp[o+10:o+13]`` its
  origin t in the parent's frame, m; ``pp[o+13]`` the link's mass m, kg; ``pp[o+14:o+17]`` its first
  moment m c, kg m (c: centre of mass in the joint frame); ``pp[o+17:o+23]`` its rotational inertia
  about the joint origin [xx, yy, zz, xy, xz, yz], kg m²; ``pp[o+23]`` viscous damping d, N m s.

Spatial vectors are [angular; linear] in the link's frame, at its origin (Featherstone, *Rigid Body
Dynamics Algorithms*, 2008, ch. 2). The workspace ``pw`` is (PW_ROWS, n): per-joint columns.

The bias h returned by :func:`rnea_crba` is C(q, q̇)q̇ + G(q) + D q̇: the joint damping is part of
the plant's model, so that M q̈ + h = τ is the whole plant (docs/robots.md).
"""

from __future__ import annotations

import math

from numba import njit

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)

HEAD = 4
STRIDE = 24
PW_ROWS = 40
"""Rows of the workspace: R (9), ω (3), v (3), α (3), a (3), f (6) for the RNEA, the composite
inertia (10) for the CRBA."""

# Workspace rows.
_R = 0
_W = 9
_V = 12
_AL = 15
_A = 18
_FN = 21
_FF = 24
_CM = 27
_CH = 28
_CI = 31


# NRT off: the function allocates nothing, and with it on each call increfs and decrefs its six arrays
# (atomic operations, 0.07 µs of the Panda's 0.7 µs a call).
@njit(cache=True, error_model="numpy", _nrt=False)
def rnea_crba(pp, q, qd, M, h, pw):  # pragma: no cover - jitted
    """Fill M: (n, n) kg m² (CRBA) and h = C q̇ + G + D q̇: (n,) N m (RNEA at q̈ = 0); q, qd: (n,).

    pw: (PW_ROWS, n) workspace. Allocation-free, so the kernel can run it without numba's NRT.
    """
    n = q.shape[0]
    # M[i, j] of two joints on different branches is 0 and the CRBA's walks to the root never write it:
    # a branched tree zeroes M first (a serial chain, parent i - 1 for every i, has no such pair).
    for i in range(n):
        if int(pp[HEAD + i * STRIDE]) != i - 1:
            for r in range(n):
                for c in range(n):
                    M[r, c] = 0.0
            break
    g0x = pp[0]
    g0y = pp[1]
    g0z = pp[2]
    # Forward pass: rotations, velocities, bias accelerations, and the link forces they need.
    for i in range(n):
        o = HEAD + i * STRIDE
        p = int(pp[o])
        c = math.cos(q[i])
        s = math.sin(q[i])
        # R = R0 Rz(q): the first two columns turn, the third (the axis) stays.
        r00 = c * pp[o + 1] + s * pp[o + 2]
        r01 = -s * pp[o + 1] + c * pp[o + 2]
        r02 = pp[o + 3]
        r10 = c * pp[o + 4] + s * pp[o + 5]
        r11 = -s * pp[o + 4] + c * pp[o + 5]
        r12 = pp[o + 6]
        r20 = c * pp[o + 7] + s * pp[o + 8]
        r21 = -s * pp[o + 7] + c * pp[o + 8]
        r22 = pp[o + 9]
        pw[_R + 0, i] = r00
        pw[_R + 1, i] = r01
        pw[_R + 2, i] = r02
        pw[_R + 3, i] = r10
        pw[_R + 4, i] = r11
        pw[_R + 5, i] = r12
        pw[_R + 6, i] = r20
        pw[_R + 7, i] = r21
        pw[_R + 8, i] = r22
        tx = pp[o + 10]
        ty = pp[o + 11]
        tz = pp[o + 12]
        if p < 0:
            wx = 0.0
            wy = 0.0
            wz = 0.0
            vx = 0.0
            vy = 0.0
            vz = 0.0
            alx = 0.0
            aly = 0.0
            alz = 0.0
            ax = g0x
            ay = g0y
            az = g0z
        else:
            wx = pw[_W, p]
            wy = pw[_W + 1, p]
            wz = pw[_W + 2, p]
            vx = pw[_V, p]
            vy = pw[_V + 1, p]
            vz = pw[_V + 2, p]
            alx = pw[_AL, p]
            aly = pw[_AL + 1, p]
            alz = pw[_AL + 2, p]
            ax = pw[_A, p]
            ay = pw[_A + 1, p]
            az = pw[_A + 2, p]
        # Motion transform to the child: v' = Rᵀ(v + ω × t), ω' = Rᵀω (then + q̇ e_z).
        ux = vx + wy * tz - wz * ty
        uy = vy + wz * tx - wx * tz
        uz = vz + wx * ty - wy * tx
        qdi = qd[i]
        w0 = r00 * wx + r10 * wy + r20 * wz
        w1 = r01 * wx + r11 * wy + r21 * wz
        w2 = r02 * wx + r12 * wy + r22 * wz + qdi
        v0 = r00 * ux + r10 * uy + r20 * uz
        v1 = r01 * ux + r11 * uy + r21 * uz
        v2 = r02 * ux + r12 * uy + r22 * uz
        ux = ax + aly * tz - alz * ty
        uy = ay + alz * tx - alx * tz
        uz = az + alx * ty - aly * tx
        # a = X a_p + v × (S q̇): [ω × q̇ e_z; v × q̇ e_z].
        al0 = r00 * alx + r10 * aly + r20 * alz + w1 * qdi
        al1 = r01 * alx + r11 * aly + r21 * alz - w0 * qdi
        al2 = r02 * alx + r12 * aly + r22 * alz
        a0 = r00 * ux + r10 * uy + r20 * uz + v1 * qdi
        a1 = r01 * ux + r11 * uy + r21 * uz - v0 * qdi
        a2 = r02 * ux + r12 * uy + r22 * uz
        pw[_W, i] = w0
        pw[_W + 1, i] = w1
        pw[_W + 2, i] = w2
        pw[_V, i] = v0
        pw[_V + 1, i] = v1
        pw[_V + 2, i] = v2
        pw[_AL, i] = al0
        pw[_AL + 1, i] = al1
        pw[_AL + 2, i] = al2
        pw[_A, i] = a0
        pw[_A + 1, i] = a1
        pw[_A + 2, i] = a2
        m = pp[o + 13]
        hx = pp[o + 14]
        hy = pp[o + 15]
        hz = pp[o + 16]
        ixx = pp[o + 17]
        iyy = pp[o + 18]
        izz = pp[o + 19]
        ixy = pp[o + 20]
        ixz = pp[o + 21]
        iyz = pp[o + 22]
        # f = I a + v ×* (I v), with I [ω; v] = [I_O ω + h × v; m v - h × ω].
        fn0 = ixx * al0 + ixy * al1 + ixz * al2 + hy * a2 - hz * a1
        fn1 = ixy * al0 + iyy * al1 + iyz * al2 + hz * a0 - hx * a2
        fn2 = ixz * al0 + iyz * al1 + izz * al2 + hx * a1 - hy * a0
        ff0 = m * a0 - (hy * al2 - hz * al1)
        ff1 = m * a1 - (hz * al0 - hx * al2)
        ff2 = m * a2 - (hx * al1 - hy * al0)
        # Momentum of the link: [k; l] = I v.
        k0 = ixx * w0 + ixy * w1 + ixz * w2 + hy * v2 - hz * v1
        k1 = ixy * w0 + iyy * w1 + iyz * w2 + hz * v0 - hx * v2
        k2 = ixz * w0 + iyz * w1 + izz * w2 + hx * v1 - hy * v0
        l0 = m * v0 - (hy * w2 - hz * w1)
        l1 = m * v1 - (hz * w0 - hx * w2)
        l2 = m * v2 - (hx * w1 - hy * w0)
        # [ω; v] ×* [k; l] = [ω × k + v × l; ω × l].
        pw[_FN, i] = fn0 + (w1 * k2 - w2 * k1) + (v1 * l2 - v2 * l1)
        pw[_FN + 1, i] = fn1 + (w2 * k0 - w0 * k2) + (v2 * l0 - v0 * l2)
        pw[_FN + 2, i] = fn2 + (w0 * k1 - w1 * k0) + (v0 * l1 - v1 * l0)
        pw[_FF, i] = ff0 + (w1 * l2 - w2 * l1)
        pw[_FF + 1, i] = ff1 + (w2 * l0 - w0 * l2)
        pw[_FF + 2, i] = ff2 + (w0 * l1 - w1 * l0)
        # The composite inertia starts as the link's own.
        pw[_CM, i] = m
        pw[_CH, i] = hx
        pw[_CH + 1, i] = hy
        pw[_CH + 2, i] = hz
        pw[_CI, i] = ixx
        pw[_CI + 1, i] = iyy
        pw[_CI + 2, i] = izz
        pw[_CI + 3, i] = ixy
        pw[_CI + 4, i] = ixz
        pw[_CI + 5, i] = iyz
    # Backward pass: joint torques, and the forces and composite inertias handed to the parents.
    for i in range(n - 1, -1, -1):
        o = HEAD + i * STRIDE
        p = int(pp[o])
        h[i] = pw[_FN + 2, i] + pp[o + 23] * qd[i]
        cxz = pw[_CI + 4, i]
        cyz = pw[_CI + 5, i]
        czz = pw[_CI + 2, i]
        M[i, i] = czz
        # F = I_c S = [I_O e_z; -h × e_z], carried up the chain: M[i, j] = S_jᵀ X* F.
        Fn0 = cxz
        Fn1 = cyz
        Fn2 = czz
        Ff0 = -pw[_CH + 1, i]
        Ff1 = pw[_CH, i]
        Ff2 = 0.0
        j = i
        while True:
            oj = HEAD + j * STRIDE
            pj = int(pp[oj])
            if pj < 0:
                break
            r00 = pw[_R + 0, j]
            r01 = pw[_R + 1, j]
            r02 = pw[_R + 2, j]
            r10 = pw[_R + 3, j]
            r11 = pw[_R + 4, j]
            r12 = pw[_R + 5, j]
            r20 = pw[_R + 6, j]
            r21 = pw[_R + 7, j]
            r22 = pw[_R + 8, j]
            tx = pp[oj + 10]
            ty = pp[oj + 11]
            tz = pp[oj + 12]
            # Force transform to the parent: f' = R f, n' = R n + t × f'.
            g0 = r00 * Ff0 + r01 * Ff1 + r02 * Ff2
            g1 = r10 * Ff0 + r11 * Ff1 + r12 * Ff2
            g2 = r20 * Ff0 + r21 * Ff1 + r22 * Ff2
            e0 = r00 * Fn0 + r01 * Fn1 + r02 * Fn2 + ty * g2 - tz * g1
            e1 = r10 * Fn0 + r11 * Fn1 + r12 * Fn2 + tz * g0 - tx * g2
            e2 = r20 * Fn0 + r21 * Fn1 + r22 * Fn2 + tx * g1 - ty * g0
            Fn0 = e0
            Fn1 = e1
            Fn2 = e2
            Ff0 = g0
            Ff1 = g1
            Ff2 = g2
            j = pj
            M[i, j] = Fn2
            M[j, i] = Fn2
        if p < 0:
            continue
        r00 = pw[_R + 0, i]
        r01 = pw[_R + 1, i]
        r02 = pw[_R + 2, i]
        r10 = pw[_R + 3, i]
        r11 = pw[_R + 4, i]
        r12 = pw[_R + 5, i]
        r20 = pw[_R + 6, i]
        r21 = pw[_R + 7, i]
        r22 = pw[_R + 8, i]
        tx = pp[o + 10]
        ty = pp[o + 11]
        tz = pp[o + 12]
        # The RNEA's force to the parent.
        f0 = pw[_FF, i]
        f1 = pw[_FF + 1, i]
        f2 = pw[_FF + 2, i]
        n0 = pw[_FN, i]
        n1 = pw[_FN + 1, i]
        n2 = pw[_FN + 2, i]
        g0 = r00 * f0 + r01 * f1 + r02 * f2
        g1 = r10 * f0 + r11 * f1 + r12 * f2
        g2 = r20 * f0 + r21 * f1 + r22 * f2
        pw[_FF, p] += g0
        pw[_FF + 1, p] += g1
        pw[_FF + 2, p] += g2
        pw[_FN, p] += r00 * n0 + r01 * n1 + r02 * n2 + ty * g2 - tz * g1
        pw[_FN + 1, p] += r10 * n0 + r11 * n1 + r12 * n2 + tz * g0 - tx * g2
        pw[_FN + 2, p] += r20 * n0 + r21 * n1 + r22 * n2 + tx * g1 - ty * g0
        # The composite inertia in the parent's frame: h' = R h + m t,
        # I' = R I Rᵀ + (2 (R h)·t + m |t|²) 1 - ((R h) tᵀ + t (R h)ᵀ + m t tᵀ).
        m = pw[_CM, i]
        hx = pw[_CH, i]
        hy = pw[_CH + 1, i]
        hz = pw[_CH + 2, i]
        ixx = pw[_CI, i]
        iyy = pw[_CI + 1, i]
        izz = czz
        ixy = pw[_CI + 3, i]
        ixz = cxz
        iyz = cyz
        b0 = r00 * hx + r01 * hy + r02 * hz
        b1 = r10 * hx + r11 * hy + r12 * hz
        b2 = r20 * hx + r21 * hy + r22 * hz
        # A = R I (rows), then J = A Rᵀ (upper triangle).
        a00 = r00 * ixx + r01 * ixy + r02 * ixz
        a01 = r00 * ixy + r01 * iyy + r02 * iyz
        a02 = r00 * ixz + r01 * iyz + r02 * izz
        a10 = r10 * ixx + r11 * ixy + r12 * ixz
        a11 = r10 * ixy + r11 * iyy + r12 * iyz
        a12 = r10 * ixz + r11 * iyz + r12 * izz
        a20 = r20 * ixx + r21 * ixy + r22 * ixz
        a21 = r20 * ixy + r21 * iyy + r22 * iyz
        a22 = r20 * ixz + r21 * iyz + r22 * izz
        jxx = a00 * r00 + a01 * r01 + a02 * r02
        jyy = a10 * r10 + a11 * r11 + a12 * r12
        jzz = a20 * r20 + a21 * r21 + a22 * r22
        jxy = a00 * r10 + a01 * r11 + a02 * r12
        jxz = a00 * r20 + a01 * r21 + a02 * r22
        jyz = a10 * r20 + a11 * r21 + a12 * r22
        d = 2.0 * (b0 * tx + b1 * ty + b2 * tz) + m * (tx * tx + ty * ty + tz * tz)
        pw[_CM, p] += m
        pw[_CH, p] += b0 + m * tx
        pw[_CH + 1, p] += b1 + m * ty
        pw[_CH + 2, p] += b2 + m * tz
        pw[_CI, p] += jxx + d - 2.0 * b0 * tx - m * tx * tx
        pw[_CI + 1, p] += jyy + d - 2.0 * b1 * ty - m * ty * ty
        pw[_CI + 2, p] += jzz + d - 2.0 * b2 * tz - m * tz * tz
        pw[_CI + 3, p] += jxy - (b0 * ty + tx * b1 + m * tx * ty)
        pw[_CI + 4, p] += jxz - (b0 * tz + tx * b2 + m * tx * tz)
        pw[_CI + 5, p] += jyz - (b1 * tz + ty * b2 + m * ty * tz)


@njit(cache=True, error_model="numpy")
def frames(pp, q, Rw, pos):  # pragma: no cover - jitted
    """World placement of every joint frame: Rw (n, 3, 3) rotations, pos (n, 3) origins, m; q: (n,) rad."""
    n = q.shape[0]
    for i in range(n):
        o = HEAD + i * STRIDE
        p = int(pp[o])
        c = math.cos(q[i])
        s = math.sin(q[i])
        if p < 0:
            for r in range(3):
                a = pp[o + 1 + 3 * r]
                b = pp[o + 2 + 3 * r]
                Rw[i, r, 0] = c * a + s * b
                Rw[i, r, 1] = -s * a + c * b
                Rw[i, r, 2] = pp[o + 3 + 3 * r]
                pos[i, r] = pp[o + 10 + r]
            continue
        # Rw_i = Rw_p R0 Rz(q), pos_i = pos_p + Rw_p t.
        for r in range(3):
            t_r = 0.0
            x0 = 0.0
            x1 = 0.0
            x2 = 0.0
            for k in range(3):
                wk = Rw[p, r, k]
                t_r += wk * pp[o + 10 + k]
                x0 += wk * pp[o + 1 + 3 * k]
                x1 += wk * pp[o + 2 + 3 * k]
                x2 += wk * pp[o + 3 + 3 * k]
            Rw[i, r, 0] = c * x0 + s * x1
            Rw[i, r, 1] = -s * x0 + c * x1
            Rw[i, r, 2] = x2
            pos[i, r] = pos[p, r] + t_r


@njit(cache=True, error_model="numpy")
def potential(pp, q, Rw, pos):  # pragma: no cover - jitted
    """Potential energy V(q) = Σ m_i a₀ · c_i (a₀ = -g), J; Rw: (n, 3, 3), pos: (n, 3) workspace."""
    frames(pp, q, Rw, pos)
    V = 0.0
    for i in range(q.shape[0]):
        o = HEAD + i * STRIDE
        for r in range(3):
            # m c_world = m pos + Rw (m c)
            mc = pp[o + 13] * pos[i, r]
            for k in range(3):
                mc += Rw[i, r, k] * pp[o + 14 + k]
            V += pp[r] * mc
    return V
