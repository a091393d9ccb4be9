"""Native code for compiled expressions: one numba ``cfunc`` per program structure.

The stack interpreter (:mod:`ftclab.sim.exprvm`) costs a dispatch per instruction; at every RK4 stage
that was about a fifth of a sampled-mode run of the paper's fault scenario. Here a validated
:class:`~ftclab.sim.expr.Program` is translated, instruction by instruction, into straight-line
Python that numba compiles once and caches on disk.

Safety: the generated text is built from the program's integer opcodes and indices only, through
the fixed templates below. No character of the scenario file reaches it: names, numbers and
operators all come from this module, and every constant is read from ``consts`` at run time.

Semantics: each instruction becomes the same IEEE operation the interpreter performs, in the same
order, so both give bit-identical results (tested).

Sharing: the source depends on the opcodes, the variable indices and the constant *indices*, not on
the constant values, so a sweep over the coefficients of one formula compiles once. Functions are
kept per process and on disk under numba's cache directory (which :mod:`ftclab.sim.jit` keys by the
numeric sources), so a change of this generator never meets a stale compiled file.

Calling convention (:data:`SIGNATURE`)::

    evaluate_all(vars: float64*, consts: float64*, out: float64*) -> None
    # out[j] = expression j at vars = [t, q1..qn, qd1..qdn, u1..un]
    # with_paper_eq40: then out[n_expr + i] = the paper's disturbance (40) on joint i (n = 2), N m

The paper's disturbance (40) goes into the same function when the scenario has additive faults
(:func:`native`'s ``with_paper_eq40``; :func:`ftclab.sim.engine.simulate` uses it once the first of
them can act): compiled together, LLVM fuses its sin(q̇2) with a fault's cos(q̇2) into one sincos,
which it cannot across the kernel and this separately compiled function (with the single read of the
inputs below: the paper's fault case, sampled mode, 3 % faster). It calls
:func:`ftclab.sim.plants.paper_disturbance`, as the kernel's branch ``DIST_PAPER_EQ40`` does: one
formula, so the values are bit-identical.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import numba
from numba import types
from numba.extending import intrinsic

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)
from ftclab.sim import opcodes as E
from ftclab.sim.expr import Program

SIGNATURE = types.void(types.CPointer(types.float64), types.CPointer(types.float64), types.CPointer(types.float64))
"""``(vars, consts, out)``, all float64 pointers; see the module docstring."""

@intrinsic
def data_ptr(typingctx, arr):  # pragma: no cover - jitted
    """The data pointer of a contiguous array, to pass it to a native expression function."""
    sig = types.CPointer(arr.dtype)(arr)

    def codegen(context, builder, signature, args):
        return context.make_array(arr)(context, builder, value=args[0]).data

    return sig, codegen


_BINARY = {E.ADD: "+", E.SUB: "-", E.MUL: "*", E.DIV: "/", E.POW: "**"}
_WITH_VAR = {E.ADD_V: "+", E.SUB_V: "-", E.MUL_V: "*", E.DIV_V: "/", E.POW_V: "**"}
_WITH_CONST = {E.ADD_C: "+", E.SUB_C: "-", E.MUL_C: "*", E.DIV_C: "/", E.POW_C: "**"}
_VAR_WITH = {E.RSUB_V: "-", E.RDIV_V: "/", E.RPOW_V: "**"}
_CONST_WITH = {E.RSUB_C: "-", E.RDIV_C: "/", E.RPOW_C: "**"}
# The same callables as the interpreter, so that the results are bit-identical.
_UNARY = {
    E.SIN: "math.sin", E.COS: "math.cos", E.TAN: "math.tan", E.ASIN: "math.asin", E.ACOS: "math.acos",
    E.ATAN: "math.atan", E.SINH: "math.sinh", E.COSH: "math.cosh", E.TANH: "math.tanh", E.EXP: "math.exp",
    E.LOG: "np.log", E.LOG10: "np.log10", E.SQRT: "np.sqrt", E.FLOOR: "np.floor", E.CEIL: "np.ceil",
}


def _lines(code, start: int, stop: int) -> list[str]:
    """Straight-line statements for ``code[start:stop]``; the result is left in ``s1``."""
    out: list[str] = []
    d = 0  # stack depth; slot s<d> holds the top
    for op, arg in code[start:stop]:
        op = int(op)
        arg = int(arg)
        top = f"s{d}"
        if op == E.PUSH_VAR:
            d += 1
            out.append(f"s{d} = v{arg}")
        elif op == E.PUSH_CONST:
            d += 1
            out.append(f"s{d} = c{arg}")
        elif op in _BINARY:
            d -= 1
            out.append(f"s{d} = s{d} {_BINARY[op]} {top}")
        elif op in _WITH_VAR:
            out.append(f"{top} = {top} {_WITH_VAR[op]} v{arg}")
        elif op in _WITH_CONST:
            out.append(f"{top} = {top} {_WITH_CONST[op]} c{arg}")
        elif op in _VAR_WITH:
            out.append(f"{top} = v{arg} {_VAR_WITH[op]} {top}")
        elif op in _CONST_WITH:
            out.append(f"{top} = c{arg} {_CONST_WITH[op]} {top}")
        elif op == E.NEG:
            out.append(f"{top} = -{top}")
        elif op == E.SQR:
            out.append(f"{top} = {top} * {top}")
        elif op in _UNARY:
            out.append(f"{top} = {_UNARY[op]}({top})")
        elif op == E.ABS:
            out.append(f"{top} = abs({top})")
        elif op == E.SIGN:  # nan stays nan
            out.append(f"{top} = 1.0 if {top} > 0.0 else (-1.0 if {top} < 0.0 else (0.0 if {top} == 0.0 else {top}))")
        elif op == E.SAT:  # |x| <= 1 and nan stay
            out.append(f"{top} = 1.0 if {top} > 1.0 else (-1.0 if {top} < -1.0 else {top})")
        elif op == E.ATAN2:
            d -= 1
            out.append(f"s{d} = math.atan2(s{d}, {top})")
        elif op in (E.MIN, E.MAX):
            d -= 1
            a = f"s{d}"
            cmp = "<=" if op == E.MIN else ">="
            out.append(f"{a} = {a} if ({a} {cmp} {top} or {a} != {a}) else {top}")
        else:  # the compiler emits no other opcode
            raise ValueError(f"unknown opcode {op}")
    if d != 1:
        raise ValueError(f"malformed program: stack depth {d} at the end")
    return out


PAPER_EQ40_JOINTS = 2
"""The joint count of the paper's disturbance (40)."""


def _paper_eq40(first: int) -> list[str]:
    """(40) at vars into o[first], o[first + 1]: :func:`ftclab.sim.plants.paper_disturbance`, which the
    kernel's ``DIST_PAPER_EQ40`` branch calls too, inlined here (v1..v4 = q1, q2, q̇1, q̇2). Its source is
    one of those that key the numba cache directory (:mod:`ftclab.sim.jit`), where this module is kept."""
    return ["# the paper's disturbance (40)", f"o[{first}], o[{first + 1}] = paper_disturbance(v1, v2, v3, v4)"]


def n_outputs(program: Program, with_paper_eq40: bool = False) -> int:
    """The values the native function of ``program`` writes: its expressions, then (40)'s two."""
    return program.n_expr + (PAPER_EQ40_JOINTS if with_paper_eq40 else 0)


def source(program: Program, with_paper_eq40: bool = False) -> str:
    """The Python source of the native function for ``program``'s structure; with ``with_paper_eq40``
    (two joints only) it also writes the paper's disturbance (40) after the expressions."""
    if program.n_joints < 1:
        raise ValueError("program has no joint count")
    if with_paper_eq40 and program.n_joints != PAPER_EQ40_JOINTS:
        raise ValueError(f"the paper's disturbance (40) is for {PAPER_EQ40_JOINTS} joints, not {program.n_joints}")
    n_vars = 1 + 3 * program.n_joints
    body: list[str] = [
        f"v = carray(vp, ({n_vars},))",
        f"c = carray(cp, ({max(program.consts.shape[0], 1)},))",
        f"o = carray(op, ({max(n_outputs(program, with_paper_eq40), 1)},))",
    ]
    # Every input read once, before any store: the stores to o may alias v and c for all LLVM knows, so
    # a read after one is a second load, a new value, and sin(x) and cos(x) of two loads of x are not
    # fused into one sincos (LLVM fuses them only for one value). Unused reads are dropped by LLVM.
    body += [f"v{i} = v[{i}]" for i in range(n_vars)]
    body += [f"c{i} = c[{i}]" for i in range(program.consts.shape[0])]
    for j in range(program.n_expr):
        body.append(f"# expression {j}")
        body += _lines(program.code, int(program.starts[j]), int(program.starts[j + 1]))
        body.append(f"o[{j}] = s1")
    if with_paper_eq40:
        body += _paper_eq40(program.n_expr)
    text = "\n".join(f"    {line}" for line in body)
    return (
        "# Generated by ftclab.sim.exprgen from a validated expression program.\n"
        "import math\n\nimport numpy as np\nfrom numba import carray, cfunc\n\n"
        "from ftclab.sim.exprgen import SIGNATURE\n"
        + ("from ftclab.sim.plants import paper_disturbance\n" if with_paper_eq40 else "") + "\n\n"
        '@cfunc(SIGNATURE, cache=True, error_model="numpy")\n'
        "def evaluate_all(vp, cp, op):\n"
        f"{text}\n"
    )


_loaded: dict[str, object] = {}
_by_structure: dict[tuple[bytes, bytes, int, int, bool], object] = {}


def native(program: Program, with_paper_eq40: bool = False):
    """The compiled ``evaluate_all`` of ``program`` (a numba CFunc, :data:`SIGNATURE`), writing (40) too
    with ``with_paper_eq40`` (:func:`source`).

    The first call for a new structure compiles it (about 0.5 s) unless numba's cache holds it.
    """
    # What the source depends on, not the constants' values: found without writing the source again
    # (50 us, twice a run where (40) is folded in: 0.3 % of a 2-s tuning trial of the paper's arm).
    structure = (program.code.tobytes(), program.starts.tobytes(), program.n_joints, program.consts.shape[0],
                 with_paper_eq40)
    fn = _by_structure.get(structure)
    if fn is not None:
        return fn
    text = source(program, with_paper_eq40)
    key = hashlib.sha1(text.encode()).hexdigest()[:20]
    fn = _loaded.get(key)
    if fn is None:
        fn = _load(key, text)
        _loaded[key] = fn
    _by_structure[structure] = fn
    return fn


def _load(key: str, text: str):
    return load_generated("exprgen", f"expr_{key}", text).evaluate_all


def load_generated(folder: str, stem: str, text: str) -> ModuleType:
    """The module of generated source ``text``, written as ``<numba cache>/<folder>/<stem>.py`` (numba's
    disk cache of the functions in it is keyed by that path) and imported as ``ftclab_<folder>_<stem>``; a
    read-only cache: a private temporary folder instead (compiled, not kept). Expressions, laws and
    rigid-body dynamics are all made this way."""
    try:
        path = write_module(Path(numba.config.CACHE_DIR or tempfile.gettempdir()) / folder, stem, text)
    except OSError:  # a read-only cache: compile in a private folder instead (not kept)
        path = write_module(Path(tempfile.mkdtemp(prefix=f"ftclab-{folder}-")), stem, text)
    name = f"ftclab_{folder}_{stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return module


def write_module(folder: Path, stem: str, text: str) -> Path:
    """``folder/<stem>.py`` holding exactly ``text`` (rewritten if it holds anything else)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{stem}.py"
    if not path.exists() or path.read_text() != text:
        # Atomic: concurrent runs (a sweep's workers) may write the same file at once.
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    return path
