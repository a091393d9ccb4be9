"""Native rigid-body dynamics generated per robot: :func:`ftclab.sim.rigidbody.rnea_crba` with the
joint frames' zeros and ones folded in, one numba ``cfunc`` per frame structure.

The general ``rnea_crba`` reads every joint frame's rotation R₀ and origin t from ``pp`` at run time
and multiplies through them; the Panda's and the UR5's frames are ±90° turns about x with many zero
offsets, so about half of those products are by 0 or ±1. Here the same algorithm is run once in
Python on symbolic values (:class:`_Sym`), joint by joint (unrolled: the generator knows n and
every parent), and each operation either folds (a product by an exact 0 is dropped, by 1 is its
other factor, by -1 a negation; a sum with an exact 0 is its other term) or is written out, in the
reference's order, as a line of straight Python that numba compiles once and caches on disk.

Exactness: for finite values, x + 0 = x, 1·x = x and -1·x = -x in IEEE arithmetic, and every
operation that remains is the reference's, on the same operands, in the same order; so the results
are those of ``rnea_crba``, bit for bit (tested on random states), up to the sign of a zero.

What is folded: the structure of the frames, i.e. which entries of R₀, t and the base acceleration
a₀ = -g are exactly 0, 1 or -1, and every parent. Every other number (the other entries of R₀ and
t, gravity, the masses, first moments, inertias and dampings) is read from ``pp`` at run time. So
the source depends on the pattern of the frames only: a controllers' model with other masses or a
payload shares the plant's function, and so do arms of the same shape and other lengths. A model of
other geometry gets its own function (:func:`native` of its own ``pp``). :func:`ftclab.sim.urdf.load_arm`
snaps the frames' entries that are within rounding (1e-14) of 0 or ±1 (the Panda's rpy = -π/2 in
double gives entries of 2e-16), which is what makes them exact.

Calling convention (:data:`SIGNATURE`)::

    dynamics(pp, q, qd, M, h, pw: float64*) -> None
    # M (n, n) kg m² row-major (every entry written), h (n,) N m: as rnea_crba; pw (PW_ROWS, n):
    # workspace (the generated code keeps everything in locals and ignores it; :func:`general` uses it)

:func:`general` is ``rnea_crba`` itself behind the same signature (n read from pp[3]): the
reference. A kernel whose plant is not a URDF arm is handed :func:`absent`, which does nothing (the
kernel never calls it; compiling ``general`` for it would add ~3 s to that arm's first run).
"""

from __future__ import annotations

import hashlib

import numpy as np
from numba import carray, cfunc, types

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)
from ftclab.sim.exprgen import load_generated
from ftclab.sim.rigidbody import HEAD, PW_ROWS, STRIDE, rnea_crba

_PTR = types.CPointer(types.float64)
SIGNATURE = types.void(_PTR, _PTR, _PTR, _PTR, _PTR, _PTR)
"""``(pp, q, qd, M, h, pw)``, all float64 pointers; see the module docstring."""


def _general(ppp, qp, qdp, Mp, hp, pwp):  # pragma: no cover - jitted
    n = int(ppp[3])
    rnea_crba(carray(ppp, (HEAD + STRIDE * n,)), carray(qp, (n,)), carray(qdp, (n,)), carray(Mp, (n, n)),
              carray(hp, (n,)), carray(pwp, (PW_ROWS, n)))


_general_fn: list = []


def general():
    """:func:`ftclab.sim.rigidbody.rnea_crba` through :data:`SIGNATURE`, for any arm (n = pp[3]): a numba
    CFunc, compiled (or loaded from the disk cache) on first use."""
    if not _general_fn:
        _general_fn.append(cfunc(SIGNATURE, cache=True, error_model="numpy")(_general))
    return _general_fn[0]


def _absent(ppp, qp, qdp, Mp, hp, pwp):  # pragma: no cover - jitted
    return


_absent_fn: list = []


def absent():
    """A function of :data:`SIGNATURE` that does nothing, for the record of a plant that is not a urdf
    arm (its kernel has no call to it): typed like the others, it keeps one kernel type per arm kind."""
    if not _absent_fn:
        _absent_fn.append(cfunc(SIGNATURE, cache=True)(_absent))
    return _absent_fn[0]


class _Sym:
    """A value of the generated code: an exact constant (``const``), or ``expr`` (a name, a load or a
    parenthesised operation) negated when ``neg``. Arithmetic on it folds or writes the operation.

    The sign is carried, not written: (-a)·b = -(a·b), a + (-b) = a - b, (-a) + b = b - a and
    (-a) + (-b) = -(a + b) hold exactly in IEEE arithmetic (up to the sign of a zero), so a negation
    costs an operation only where a negated value is stored."""

    __slots__ = ("const", "expr", "neg")

    def __init__(self, const: float | None = None, expr: str = "", neg: bool = False) -> None:
        self.const = const
        self.expr = expr if const is None else repr(float(const))
        self.neg = neg and const is None

    @property
    def text(self) -> str:
        """The value as an expression, its sign written."""
        return f"(-{self.expr})" if self.neg else self.expr

    def __add__(self, other: "_Sym | float") -> "_Sym":
        b = _sym(other)
        if self.const is not None and b.const is not None:
            return _Sym(self.const + b.const)
        if self.const == 0.0:
            return b
        if b.const == 0.0:
            return self
        x, y = self.expr, b.expr  # a constant's sign is in its text, an expression's in neg
        if self.neg and b.neg:
            return _Sym(expr=f"({x} + {y})", neg=True)
        if self.neg:
            return _Sym(expr=f"({y} - {x})")
        if b.neg:
            return _Sym(expr=f"({x} - {y})")
        return _Sym(expr=f"({x} + {y})")

    def __radd__(self, other: float) -> "_Sym":
        return _sym(other) + self

    def __sub__(self, other: "_Sym | float") -> "_Sym":
        return self + (-_sym(other))

    def __rsub__(self, other: float) -> "_Sym":
        return _sym(other) - self

    def __mul__(self, other: "_Sym | float") -> "_Sym":
        b = _sym(other)
        if self.const is not None and b.const is not None:
            return _Sym(self.const * b.const)
        for x, y in ((self, b), (b, self)):
            if x.const == 0.0:
                return _Sym(0.0)
            if x.const == 1.0:
                return y
            if x.const == -1.0:
                return -y
        if self.const is not None:  # a constant factor other than 0 and ±1 (2.0 * ...): its sign is its own
            return _Sym(expr=f"({self.expr} * {b.expr})", neg=b.neg)
        if b.const is not None:
            return _Sym(expr=f"({self.expr} * {b.expr})", neg=self.neg)
        return _Sym(expr=f"({self.expr} * {b.expr})", neg=self.neg != b.neg)

    def __rmul__(self, other: float) -> "_Sym":
        return _sym(other) * self

    def __neg__(self) -> "_Sym":
        if self.const is not None:
            return _Sym(-self.const)
        return _Sym(expr=self.expr, neg=not self.neg)


def _sym(x: "_Sym | float") -> _Sym:
    return x if isinstance(x, _Sym) else _Sym(float(x))


class _Writer:
    """The lines of the generated body and the names they bind."""

    def __init__(self, pp: np.ndarray) -> None:
        self.pp = pp
        self.lines: list[str] = []

    def let(self, name: str, value: _Sym) -> _Sym:
        """``value`` bound to ``name`` (a constant or a bare name needs no line); the sign stays carried."""
        if value.const is not None or value.expr.isidentifier():
            return value
        self.lines.append(f"{name} = {value.expr}")
        return _Sym(expr=name, neg=value.neg)

    def geometry(self, k: int) -> _Sym:
        """pp[k] of the frames' structure: folded when exactly 0 or ±1, else read at run time."""
        v = float(self.pp[k])
        return _Sym(v) if v in (0.0, 1.0, -1.0) else self.value(k)

    def value(self, k: int) -> _Sym:
        """pp[k] read at run time."""
        return self.let(f"p{k}", _Sym(expr=f"pp[{k}]"))

    def store(self, target: str, value: _Sym) -> None:
        self.lines.append(f"{target} = {value.text}")


def _body(pp: np.ndarray) -> list[str]:
    """The statements of ``rnea_crba`` for the arm of ``pp``, transcribed from it operation by operation
    (the same names, each with the joint's index appended; the workspace's columns become locals)."""
    n = int(pp[3])
    w = _Writer(pp)
    G = w.geometry
    P = w.value
    parent = [int(pp[HEAD + i * STRIDE]) for i in range(n)]
    R: list[list[_Sym]] = []
    T: list[list[_Sym]] = []
    W, V, AL, A, FN, FF, CM, CH, CI = ([None] * n for _ in range(9))
    g0 = [G(0), G(1), G(2)]
    for i in range(n):
        o = HEAD + i * STRIDE
        p = parent[i]
        L = lambda name, value: w.let(f"{name}_{i}", value)  # noqa: E731
        w.lines.append(f"# joint {i}: forward pass")
        c = L("c", _Sym(expr=f"math.cos(q[{i}])"))
        s = L("s", _Sym(expr=f"math.sin(q[{i}])"))
        r00 = L("r00", c * G(o + 1) + s * G(o + 2))
        r01 = L("r01", -s * G(o + 1) + c * G(o + 2))
        r02 = G(o + 3)
        r10 = L("r10", c * G(o + 4) + s * G(o + 5))
        r11 = L("r11", -s * G(o + 4) + c * G(o + 5))
        r12 = G(o + 6)
        r20 = L("r20", c * G(o + 7) + s * G(o + 8))
        r21 = L("r21", -s * G(o + 7) + c * G(o + 8))
        r22 = G(o + 9)
        R.append([r00, r01, r02, r10, r11, r12, r20, r21, r22])
        tx, ty, tz = G(o + 10), G(o + 11), G(o + 12)
        T.append([tx, ty, tz])
        if p < 0:
            wx = wy = wz = vx = vy = vz = alx = aly = alz = _Sym(0.0)
            ax, ay, az = g0
        else:
            wx, wy, wz = W[p]
            vx, vy, vz = V[p]
            alx, aly, alz = AL[p]
            ax, ay, az = A[p]
        ux = L("ux", vx + wy * tz - wz * ty)
        uy = L("uy", vy + wz * tx - wx * tz)
        uz = L("uz", vz + wx * ty - wy * tx)
        qdi = L("qd", _Sym(expr=f"qd[{i}]"))
        w0 = L("w0", r00 * wx + r10 * wy + r20 * wz)
        w1 = L("w1", r01 * wx + r11 * wy + r21 * wz)
        w2 = L("w2", r02 * wx + r12 * wy + r22 * wz + qdi)
        v0 = L("v0", r00 * ux + r10 * uy + r20 * uz)
        v1 = L("v1", r01 * ux + r11 * uy + r21 * uz)
        v2 = L("v2", r02 * ux + r12 * uy + r22 * uz)
        ux = L("bx", ax + aly * tz - alz * ty)
        uy = L("by", ay + alz * tx - alx * tz)
        uz = L("bz", az + alx * ty - aly * tx)
        al0 = L("al0", r00 * alx + r10 * aly + r20 * alz + w1 * qdi)
        al1 = L("al1", r01 * alx + r11 * aly + r21 * alz - w0 * qdi)
        al2 = L("al2", r02 * alx + r12 * aly + r22 * alz)
        a0 = L("a0", r00 * ux + r10 * uy + r20 * uz + v1 * qdi)
        a1 = L("a1", r01 * ux + r11 * uy + r21 * uz - v0 * qdi)
        a2 = L("a2", r02 * ux + r12 * uy + r22 * uz)
        W[i], V[i], AL[i], A[i] = (w0, w1, w2), (v0, v1, v2), (al0, al1, al2), (a0, a1, a2)
        m = P(o + 13)
        hx, hy, hz = P(o + 14), P(o + 15), P(o + 16)
        ixx, iyy, izz, ixy, ixz, iyz = (P(o + k) for k in range(17, 23))
        fn0 = L("fn0", ixx * al0 + ixy * al1 + ixz * al2 + hy * a2 - hz * a1)
        fn1 = L("fn1", ixy * al0 + iyy * al1 + iyz * al2 + hz * a0 - hx * a2)
        fn2 = L("fn2", ixz * al0 + iyz * al1 + izz * al2 + hx * a1 - hy * a0)
        ff0 = L("ff0", m * a0 - (hy * al2 - hz * al1))
        ff1 = L("ff1", m * a1 - (hz * al0 - hx * al2))
        ff2 = L("ff2", m * a2 - (hx * al1 - hy * al0))
        k0 = L("k0", ixx * w0 + ixy * w1 + ixz * w2 + hy * v2 - hz * v1)
        k1 = L("k1", ixy * w0 + iyy * w1 + iyz * w2 + hz * v0 - hx * v2)
        k2 = L("k2", ixz * w0 + iyz * w1 + izz * w2 + hx * v1 - hy * v0)
        l0 = L("l0", m * v0 - (hy * w2 - hz * w1))
        l1 = L("l1", m * v1 - (hz * w0 - hx * w2))
        l2 = L("l2", m * v2 - (hx * w1 - hy * w0))
        FN[i] = [L("FN0", fn0 + (w1 * k2 - w2 * k1) + (v1 * l2 - v2 * l1)),
                 L("FN1", fn1 + (w2 * k0 - w0 * k2) + (v2 * l0 - v0 * l2)),
                 L("FN2", fn2 + (w0 * k1 - w1 * k0) + (v0 * l1 - v1 * l0))]
        FF[i] = [L("FF0", ff0 + (w1 * l2 - w2 * l1)),
                 L("FF1", ff1 + (w2 * l0 - w0 * l2)),
                 L("FF2", ff2 + (w0 * l1 - w1 * l0))]
        CM[i] = m
        CH[i] = [hx, hy, hz]
        CI[i] = [ixx, iyy, izz, ixy, ixz, iyz]
    version = [0] * n  # the accumulators' rebinding count, for fresh names

    def acc(i: int, name: str, value: _Sym) -> _Sym:
        version[i] += 1
        return w.let(f"{name}_{i}_{version[i]}", value)

    for i in range(n - 1, -1, -1):
        o = HEAD + i * STRIDE
        p = parent[i]
        w.lines.append(f"# joint {i}: backward pass")
        w.store(f"h[{i}]", FN[i][2] + P(o + 23) * _Sym(expr=f"qd[{i}]"))
        cxz, cyz, czz = CI[i][4], CI[i][5], CI[i][2]
        w.store(f"M[{i}, {i}]", czz)
        Fn0, Fn1, Fn2 = cxz, cyz, czz
        Ff0, Ff1, Ff2 = -CH[i][1], CH[i][0], _Sym(0.0)
        j = i
        step = 0
        while parent[j] >= 0:
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = R[j]
            tx, ty, tz = T[j]
            step += 1
            L = lambda name, value: w.let(f"{name}_{i}_{step}", value)  # noqa: E731
            g0_ = L("cg0", r00 * Ff0 + r01 * Ff1 + r02 * Ff2)
            g1_ = L("cg1", r10 * Ff0 + r11 * Ff1 + r12 * Ff2)
            g2_ = L("cg2", r20 * Ff0 + r21 * Ff1 + r22 * Ff2)
            e0 = L("ce0", r00 * Fn0 + r01 * Fn1 + r02 * Fn2 + ty * g2_ - tz * g1_)
            e1 = L("ce1", r10 * Fn0 + r11 * Fn1 + r12 * Fn2 + tz * g0_ - tx * g2_)
            e2 = L("ce2", r20 * Fn0 + r21 * Fn1 + r22 * Fn2 + tx * g1_ - ty * g0_)
            Fn0, Fn1, Fn2 = e0, e1, e2
            Ff0, Ff1, Ff2 = g0_, g1_, g2_
            j = parent[j]
            w.store(f"M[{i}, {j}]", Fn2)
            w.store(f"M[{j}, {i}]", Fn2)
        if p < 0:
            continue
        L = lambda name, value: w.let(f"{name}_{i}", value)  # noqa: E731
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R[i]
        tx, ty, tz = T[i]
        f0, f1, f2 = FF[i]
        n0, n1, n2 = FN[i]
        g0_ = L("g0", r00 * f0 + r01 * f1 + r02 * f2)
        g1_ = L("g1", r10 * f0 + r11 * f1 + r12 * f2)
        g2_ = L("g2", r20 * f0 + r21 * f1 + r22 * f2)
        FF[p] = [acc(p, "FF0", FF[p][0] + g0_), acc(p, "FF1", FF[p][1] + g1_), acc(p, "FF2", FF[p][2] + g2_)]
        FN[p] = [acc(p, "FN0", FN[p][0] + (r00 * n0 + r01 * n1 + r02 * n2 + ty * g2_ - tz * g1_)),
                 acc(p, "FN1", FN[p][1] + (r10 * n0 + r11 * n1 + r12 * n2 + tz * g0_ - tx * g2_)),
                 acc(p, "FN2", FN[p][2] + (r20 * n0 + r21 * n1 + r22 * n2 + tx * g1_ - ty * g0_))]
        m = CM[i]
        hx, hy, hz = CH[i]
        ixx, iyy, izz, ixy, ixz, iyz = CI[i]
        b0 = L("b0", r00 * hx + r01 * hy + r02 * hz)
        b1 = L("b1", r10 * hx + r11 * hy + r12 * hz)
        b2 = L("b2", r20 * hx + r21 * hy + r22 * hz)
        a00 = L("a00", r00 * ixx + r01 * ixy + r02 * ixz)
        a01 = L("a01", r00 * ixy + r01 * iyy + r02 * iyz)
        a02 = L("a02", r00 * ixz + r01 * iyz + r02 * izz)
        a10 = L("a10", r10 * ixx + r11 * ixy + r12 * ixz)
        a11 = L("a11", r10 * ixy + r11 * iyy + r12 * iyz)
        a12 = L("a12", r10 * ixz + r11 * iyz + r12 * izz)
        a20 = L("a20", r20 * ixx + r21 * ixy + r22 * ixz)
        a21 = L("a21", r20 * ixy + r21 * iyy + r22 * iyz)
        a22 = L("a22", r20 * ixz + r21 * iyz + r22 * izz)
        jxx = L("jxx", a00 * r00 + a01 * r01 + a02 * r02)
        jyy = L("jyy", a10 * r10 + a11 * r11 + a12 * r12)
        jzz = L("jzz", a20 * r20 + a21 * r21 + a22 * r22)
        jxy = L("jxy", a00 * r10 + a01 * r11 + a02 * r12)
        jxz = L("jxz", a00 * r20 + a01 * r21 + a02 * r22)
        jyz = L("jyz", a10 * r20 + a11 * r21 + a12 * r22)
        d = L("d", 2.0 * (b0 * tx + b1 * ty + b2 * tz) + m * (tx * tx + ty * ty + tz * tz))
        CM[p] = acc(p, "CM", CM[p] + m)
        CH[p] = [acc(p, "CH0", CH[p][0] + (b0 + m * tx)), acc(p, "CH1", CH[p][1] + (b1 + m * ty)),
                 acc(p, "CH2", CH[p][2] + (b2 + m * tz))]
        ci = CI[p]
        CI[p] = [acc(p, "CI0", ci[0] + (jxx + d - 2.0 * b0 * tx - m * tx * tx)),
                 acc(p, "CI1", ci[1] + (jyy + d - 2.0 * b1 * ty - m * ty * ty)),
                 acc(p, "CI2", ci[2] + (jzz + d - 2.0 * b2 * tz - m * tz * tz)),
                 acc(p, "CI3", ci[3] + (jxy - (b0 * ty + tx * b1 + m * tx * ty))),
                 acc(p, "CI4", ci[4] + (jxz - (b0 * tz + tx * b2 + m * tx * tz))),
                 acc(p, "CI5", ci[5] + (jyz - (b1 * tz + ty * b2 + m * ty * tz)))]
    for i in range(n):  # joints on different branches: M is 0 there (what rnea_crba zeroes first)
        above = set()
        j = parent[i]
        while j >= 0:
            above.add(j)
            j = parent[j]
        for j in range(i):
            if j not in above:
                w.lines += [f"M[{i}, {j}] = 0.0", f"M[{j}, {i}] = 0.0"]
    return w.lines


def source(pp: np.ndarray) -> str:
    """The Python source of the native dynamics of the arm of ``pp`` (:mod:`ftclab.sim.rigidbody`'s layout)."""
    n = int(pp[3])
    body = [f"pp = carray(ppp, ({HEAD + STRIDE * n},))", f"q = carray(qp, ({n},))", f"qd = carray(qdp, ({n},))",
            f"M = carray(Mp, ({n}, {n}))", f"h = carray(hp, ({n},))"] + _body(pp)
    text = "\n".join(f"    {line}" for line in body)
    return (
        f"# Generated by ftclab.sim.rigidgen: rnea_crba for an arm of {n} joints, its frames' zeros and ones folded.\n"
        "import math\n\nfrom numba import carray, cfunc\n\n"
        "from ftclab.sim.rigidgen import SIGNATURE\n\n\n"
        '@cfunc(SIGNATURE, cache=True, error_model="numpy")\n'
        "def dynamics(ppp, qp, qdp, Mp, hp, pwp):\n"
        f"{text}\n"
    )


_loaded: dict[str, object] = {}
_of_pp: dict[bytes, object] = {}


def native(pp: np.ndarray):
    """The compiled ``dynamics`` of the arm of ``pp`` (a numba CFunc, :data:`SIGNATURE`); the first call
    for a new frame structure compiles it (Panda: ~4 s) unless numba's disk cache holds it."""
    fn = _of_pp.get(pp.tobytes())
    if fn is None:  # writing the source takes a few ms: once per pp in a process (a sweep builds many runs)
        text = source(pp)
        key = hashlib.sha1(text.encode()).hexdigest()[:20]
        fn = _loaded.get(key)
        if fn is None:
            fn = _loaded[key] = _load(key, text)
        _of_pp[pp.tobytes()] = fn
    return fn


def _load(key: str, text: str):
    return load_generated("rigidgen", f"rigid_{key}", text).dynamics
