"""The jitted stack interpreter of compiled expressions (see :mod:`ftclab.sim.expr` for the format).

Kept apart from the compiler so that parsing and validating scenarios never imports numba. It reads
the instruction set from :mod:`ftclab.sim.opcodes` and nothing from the compiler, so the compiler can
call it (:func:`ftclab.sim.expr.evaluate`) without an import circle.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)

# Module globals: numba freezes them into the compiled interpreter as constants.
from ftclab.sim.opcodes import (
    ABS, ACOS, ADD, ADD_C, ADD_V, ASIN, ATAN, ATAN2, CEIL, COS, COSH, DIV, DIV_C, DIV_V, EXP, FLOOR, LOG, LOG10,
    MAX, MIN, MUL, MUL_C, MUL_V, NEG, POW, POW_C, POW_V, PUSH_CONST, PUSH_VAR, RDIV_C, RDIV_V, RPOW_C, RPOW_V,
    RSUB_C, RSUB_V, SAT, SIGN, SIN, SINH, SQR, SQRT, SUB, SUB_C, SUB_V, TAN, TANH,
)


@njit(cache=True, error_model="numpy", nogil=True, _nrt=False)
def eval_expr(code, consts, start, stop, vars, stack):  # noqa: A002 - `vars` is the documented name
    """Run the program ``code[start:stop]`` and return its float64 result.

    ``code`` is int64 ``(m, 2)``, ``consts`` float64, ``vars`` float64 ``[t, q, qd, u]`` and
    ``stack`` a preallocated float64 scratch array of at least ``Program.stack_size`` slots.
    Nothing is allocated and nothing is bounds-checked: the compiler guarantees that indices
    and the stack depth are valid for a program built with the matching number of joints.
    The top of the stack lives in a register (``top``); ``stack`` holds the entries below it.
    Returns ``nan`` for an empty range.
    """
    top = np.nan
    sp = 0  # number of entries stored in `stack` (the first push stores the unused initial top)
    for i in range(start, stop):
        op = code[i, 0]
        if op == PUSH_VAR:
            stack[sp] = top
            sp += 1
            top = vars[code[i, 1]]
        elif op == PUSH_CONST:
            stack[sp] = top
            sp += 1
            top = consts[code[i, 1]]
        elif op == ADD:
            sp -= 1
            top = stack[sp] + top
        elif op == SUB:
            sp -= 1
            top = stack[sp] - top
        elif op == MUL:
            sp -= 1
            top = stack[sp] * top
        elif op == DIV:
            sp -= 1
            top = stack[sp] / top
        elif op == POW:
            sp -= 1
            top = stack[sp] ** top
        elif op == ADD_V:
            top = top + vars[code[i, 1]]
        elif op == SUB_V:
            top = top - vars[code[i, 1]]
        elif op == MUL_V:
            top = top * vars[code[i, 1]]
        elif op == DIV_V:
            top = top / vars[code[i, 1]]
        elif op == POW_V:
            top = top ** vars[code[i, 1]]
        elif op == ADD_C:
            top = top + consts[code[i, 1]]
        elif op == SUB_C:
            top = top - consts[code[i, 1]]
        elif op == MUL_C:
            top = top * consts[code[i, 1]]
        elif op == DIV_C:
            top = top / consts[code[i, 1]]
        elif op == POW_C:
            top = top ** consts[code[i, 1]]
        elif op == RSUB_V:
            top = vars[code[i, 1]] - top
        elif op == RDIV_V:
            top = vars[code[i, 1]] / top
        elif op == RPOW_V:
            top = vars[code[i, 1]] ** top
        elif op == RSUB_C:
            top = consts[code[i, 1]] - top
        elif op == RDIV_C:
            top = consts[code[i, 1]] / top
        elif op == RPOW_C:
            top = consts[code[i, 1]] ** top
        elif op == NEG:
            top = -top
        elif op == SQR:
            top = top * top
        elif op == SIN:
            top = math.sin(top)
        elif op == COS:
            top = math.cos(top)
        elif op == TAN:
            top = math.tan(top)
        elif op == ASIN:
            top = math.asin(top)
        elif op == ACOS:
            top = math.acos(top)
        elif op == ATAN:
            top = math.atan(top)
        elif op == SINH:
            top = math.sinh(top)
        elif op == COSH:
            top = math.cosh(top)
        elif op == TANH:
            top = math.tanh(top)
        elif op == EXP:
            top = math.exp(top)
        elif op == LOG:
            top = np.log(top)
        elif op == LOG10:
            top = np.log10(top)
        elif op == SQRT:
            top = np.sqrt(top)
        elif op == ABS:
            top = abs(top)
        elif op == SIGN:
            if top > 0.0:
                top = 1.0
            elif top < 0.0:
                top = -1.0
            elif top == 0.0:
                top = 0.0
            # nan stays nan
        elif op == FLOOR:
            top = np.floor(top)
        elif op == CEIL:
            top = np.ceil(top)
        elif op == SAT:
            if top > 1.0:
                top = 1.0
            elif top < -1.0:
                top = -1.0
            # |x| <= 1 and nan stay as they are
        elif op == ATAN2:
            sp -= 1
            top = math.atan2(stack[sp], top)
        elif op == MIN:
            sp -= 1
            a = stack[sp]
            if a <= top or a != a:
                top = a
        elif op == MAX:
            sp -= 1
            a = stack[sp]
            if a >= top or a != a:
                top = a
    return top


