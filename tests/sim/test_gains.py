"""Gains by name (ftclab.sim.gains): ``p.kp``, ``p.lam[i]``, a switch, named constants, and still ``p[0]``.

Checked against the flat vector ftclab.sim.law.parameter_vector lays out (an independent statement
of where each gain sits), and by running one law written in both forms: the flat plugins users
already have must give the same numbers, to the bit.
"""

from __future__ import annotations

import ctypes
import textwrap
from pathlib import Path

import numpy as np
import pytest
from numba import carray, cfunc, njit, types

import ftclab
from ftclab.errors import PluginError
from ftclab.sim.gains import layout_of, view
from ftclab.sim.law import Param, gain_fields, make_spec, parameter_vector
from helpers import minimal, run_data

_PTR = types.CPointer(types.float64)


def _read_all(fields: tuple, vector: np.ndarray, law) -> np.ndarray:  # noqa: ANN001
    """Run ``law(p, out)`` on the vector viewed as gains, through a cfunc as lawgen's wrappers do."""
    as_gains = view(layout_of(fields))
    k = vector.shape[0]
    inner = njit(law)

    @cfunc(types.void(_PTR, _PTR))
    def wrapper(p_, out_):  # pragma: no cover - jitted
        inner(as_gains(carray(p_, (k,))), carray(out_, (16,)))

    out = np.full(16, np.nan)
    ptr = ctypes.POINTER(ctypes.c_double)
    wrapper.ctypes(vector.ctypes.data_as(ptr), out.ctypes.data_as(ptr))
    return out


def _law(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):  # noqa: ANN001 - a law's signature
    pass


def test_each_name_reads_where_the_flat_vector_holds_it() -> None:
    spec = make_spec("gains_probe", _law, params={
        "kp": Param(2.5), "lam": Param(1.0, per_joint=True), "on": Param(True), "off": Param(False),
        "kd": Param(7.0)}, state_size=0, doc="", signals={}, state_signals={}, backup=False, work=0,
        initial_state=None, state_bounds=None, constants=lambda prm: {"twice": 2.0 * prm["kd"], "half": 0.5},
        checks=())
    params = {"kp": 2.5, "lam": [3.0, 4.0, 5.0], "on": True, "off": False, "kd": 7.0}
    vec = parameter_vector(spec, params, 3)
    # The flat layout the docs promise: kp, lam_1..lam_3, on, off, kd, then the constants in order.
    assert vec.tolist() == [2.5, 3.0, 4.0, 5.0, 1.0, 0.0, 7.0, 14.0, 0.5]
    fields = gain_fields(spec, params, 3)

    def probe(p, out):  # pragma: no cover - jitted
        out[0] = p.kp
        for i in range(3):
            out[1 + i] = p.lam[i]
        out[4] = 1.0 if p.on else -1.0
        out[5] = 1.0 if p.off else -1.0
        out[6] = p.kd
        out[7] = p.twice
        out[8] = p.half
        out[9] = p[6]  # the flat form, in the same law
        out[10] = p.shape[0]
        out[11] = len(p)
        out[12] = p.lam.shape[0]

    got = _read_all(fields, vec, probe)
    assert got[:13].tolist() == [2.5, 3.0, 4.0, 5.0, 1.0, -1.0, 7.0, 14.0, 0.5, 7.0, 9.0, 9.0, 3.0]


def test_constants_given_as_a_sequence_read_as_one_array() -> None:
    spec = make_spec("gains_seq", _law, params={"a": Param(1.0)}, state_size=0, doc="", signals={},
                     state_signals={}, backup=False, work=0, initial_state=None, state_bounds=None,
                     constants=lambda prm: [10.0, 20.0], checks=())
    fields = gain_fields(spec, {"a": 1.0}, 2)
    assert fields == (("a", "scalar", 1), ("constants", "array", 2))

    def probe(p, out):  # pragma: no cover - jitted
        out[0] = p.constants[1]
        out[1] = p[2]

    assert _read_all(fields, parameter_vector(spec, {"a": 1.0}, 2), probe)[:2].tolist() == [20.0, 20.0]


def test_a_constant_may_not_take_a_parameter_name() -> None:
    spec = make_spec("gains_clash", _law, params={"a": Param(1.0)}, state_size=0, doc="", signals={},
                     state_signals={}, backup=False, work=0, initial_state=None, state_bounds=None,
                     constants=lambda prm: {"a": 2.0}, checks=())
    with pytest.raises(PluginError, match="constant 'a'"):
        gain_fields(spec, {"a": 1.0}, 2)


_BOTH = '''
import math
from ftclab import Param, controller

PARAMS = {"lam": Param(4.0, gt=0.0, per_joint=True), "K": Param(20.0, gt=0.0), "phi": Param(0.05, gt=0.0),
          "on": Param(True)}

def _c(params):
    return {"k2": params["K"] * params["K"]}

def _c_flat(params):
    return [params["K"] * params["K"]]

@controller("g_named", params=PARAMS, constants=_c, work=1)
def g_named(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, work):
    n = q.shape[0]
    a = work[0]
    for i in range(n):
        e = q[i] - qr[i]
        s = qd[i] - qdr[i] + p.lam[i] * e
        a[i] = qddr[i] - p.lam[i] * (qd[i] - qdr[i]) - p.K * math.tanh(s / p.phi) - 1e-3 * p.k2 * s
        if not p.on:
            a[i] = 0.0
    for i in range(n):
        acc = h[i]
        for j in range(n):
            acc += M[i, j] * a[j]
        u[i] = acc

@controller("g_flat", params=PARAMS, constants=_c_flat, work=1)
def g_flat(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, work):
    n = q.shape[0]
    K = p[n]
    phi = p[n + 1]
    on = p[n + 2] != 0.0
    k2 = p[p.shape[0] - 1]
    a = work[0]
    for i in range(n):
        lam = p[i]
        e = q[i] - qr[i]
        s = qd[i] - qdr[i] + lam * e
        a[i] = qddr[i] - lam * (qd[i] - qdr[i]) - K * math.tanh(s / phi) - 1e-3 * k2 * s
        if not on:
            a[i] = 0.0
    for i in range(n):
        acc = h[i]
        for j in range(n):
            acc += M[i, j] * a[j]
        u[i] = acc
'''


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_one_law_in_the_named_and_the_flat_form_gives_the_same_bits(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "both_forms.py"
    path.write_text(textwrap.dedent(_BOTH))
    ftclab.load_plugin(path)
    gains = {"lam": [3.0, 5.0], "K": 15.0}
    r = run_data(minimal(sim={"duration": 1.0, "mode": mode},
                         controllers={"g_named": dict(gains), "g_flat": dict(gains)}))
    a, b = r["g_named"][0], r["g_flat"][0]
    assert a.status == b.status == "ok"
    for key in a.signals:
        assert np.array_equal(a.signals[key], b.signals[key]), key
    # the law acts (a no-op would leave the initial error of ~0.4 rad): λ ≥ 3/s shrinks it 10x within 1 s
    assert np.abs(a.signals["e"][-1]).max() < 0.1 * np.abs(a.signals["e"][0]).max()


def test_reading_a_gain_the_law_does_not_declare_is_a_compile_error_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "typo.py"
    path.write_text(textwrap.dedent('''
        from ftclab import Param, controller

        @controller("g_typo", params={"kp": Param(1.0)})
        def g_typo(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            for i in range(q.shape[0]):
                u[i] = -p.kpp * (q[i] - qr[i])
    '''))
    ftclab.load_plugin(path)
    with pytest.raises(PluginError) as info:
        run_data(minimal(sim={"duration": 0.01}, controllers={"g_typo": {}}))
    assert "does not compile" in str(info.value) and "kpp" in str(info.value)


def test_a_law_cannot_write_its_gains(tmp_path: Path) -> None:
    # p.lam[i] = ... would change the gain every later call sees: refused when the law compiles
    path = tmp_path / "writes_gains.py"
    path.write_text(textwrap.dedent('''
        from ftclab import Param, controller

        @controller("g_writes", params={"lam": Param(1.0, per_joint=True)})
        def g_writes(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
            for i in range(q.shape[0]):
                p.lam[i] = 2.0
                u[i] = 0.0
    '''))
    ftclab.load_plugin(path)
    # the assignment is line 7 of the file
    with pytest.raises(PluginError, match=r"writes into one of its inputs \(line 7\).*the gains p"):
        run_data(minimal(sim={"duration": 0.01}, controllers={"g_writes": {}}))
