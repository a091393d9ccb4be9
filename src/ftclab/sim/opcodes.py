"""The instruction set of compiled expressions: opcode numbers and their stack effects.

Shared by the compiler (:mod:`ftclab.sim.expr`), the interpreter (:mod:`ftclab.sim.exprvm`) and the
native code generator (:mod:`ftclab.sim.exprgen`); it imports nothing, so none of them depends on
another for the table. The interpreter reads these module-level ints as globals, which numba
freezes into the compiled code as constants (LLVM turns its if/elif chain into a jump table).

An instruction is an ``(opcode, argument)`` row; see :mod:`ftclab.sim.expr` for the program layout.
"""

from __future__ import annotations

PUSH_VAR = 0  # push vars[arg]
PUSH_CONST = 1  # push consts[arg]
# binary on the two top entries: a b -> a op b
ADD = 2
SUB = 3
MUL = 4
DIV = 5
POW = 6
# top op vars[arg]
ADD_V = 7
SUB_V = 8
MUL_V = 9
DIV_V = 10
POW_V = 11
# top op consts[arg]
ADD_C = 12
SUB_C = 13
MUL_C = 14
DIV_C = 15
POW_C = 16
# vars[arg] op top / consts[arg] op top (non-commutative operators only)
RSUB_V = 17
RDIV_V = 18
RPOW_V = 19
RSUB_C = 20
RDIV_C = 21
RPOW_C = 22
# unary on top
NEG = 23
SQR = 24  # x**2 computed as x*x (bit-identical to pow(x, 2))
SIN = 30
COS = 31
TAN = 32
ASIN = 33
ACOS = 34
ATAN = 35
SINH = 36
COSH = 37
TANH = 38
EXP = 39
LOG = 40
LOG10 = 41
SQRT = 42
ABS = 43
SIGN = 44
FLOOR = 45
CEIL = 46
SAT = 47
# two-argument functions on the two top entries: a b -> f(a, b)
ATAN2 = 50
MIN = 51
MAX = 52

OPCODE_NAMES: dict[int, str] = {
    value: name for name, value in dict(globals()).items() if name.isupper() and type(value) is int
}
"""Opcode number -> name, for listings and debugging."""

VAR_OPERAND = frozenset({PUSH_VAR, ADD_V, SUB_V, MUL_V, DIV_V, POW_V, RSUB_V, RDIV_V, RPOW_V})
"""Opcodes whose argument indexes ``vars``."""
CONST_OPERAND = frozenset({PUSH_CONST, ADD_C, SUB_C, MUL_C, DIV_C, POW_C, RSUB_C, RDIV_C, RPOW_C})
"""Opcodes whose argument indexes ``consts``."""
STACK_EFFECT: dict[int, int] = {
    PUSH_VAR: 1, PUSH_CONST: 1, ADD: -1, SUB: -1, MUL: -1, DIV: -1, POW: -1, ATAN2: -1, MIN: -1, MAX: -1,
}
"""Net change of the stack depth of each opcode (0 when absent)."""
