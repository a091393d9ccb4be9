"""Safe arithmetic expressions for scenario files (fault and disturbance formulas).

Scenario files contain formulas such as ``"15*sin(q1*q2) + 3*cos(qd1*q2) + 0.3*cos(qd2)"``.
They are **never** ``eval``'d: the text is parsed with :func:`ast.parse` in ``"eval"`` mode,
every node is checked against a small whitelist, sub-expressions without variables are
constant-folded in float64, and the rest is compiled to a flat postfix program. The simulation
kernel runs it as native code generated from that program (:mod:`ftclab.sim.exprgen`); the
allocation-free numba stack interpreter :func:`ftclab.sim.exprvm.eval_expr` is the reference it is
tested against. The opcodes are listed in :mod:`ftclab.sim.opcodes`.

Variables vector (float64, length ``1 + 3n`` for ``n`` joints)::

    vars = [t, q1..qn, qd1..qdn, u1..un]      # s, rad, rad/s, N m

Program layout: ``code`` is an int64 ``(m, 2)`` array of ``(opcode, argument)`` rows. The
argument is an index into ``consts`` (``PUSH_CONST`` and the ``*_C`` opcodes), into ``vars``
(``PUSH_VAR`` and the ``*_V`` opcodes), and 0 otherwise. The ``*_V``/``*_C`` opcodes combine
the top of the stack with an operand in one step (``MUL_C``: ``top * consts[arg]``;
``RSUB_C``: ``consts[arg] - top``), which halves the dispatch count of typical formulas and
computes exactly the same IEEE operations. Expression ``j`` is ``code[starts[j]:starts[j + 1]]``
and needs at most ``stack_size`` stack slots.

Calling the interpreter from another jitted function::

    from ftclab.sim.exprvm import eval_expr
    stack = np.empty(prog.stack_size)          # once, outside the hot loop
    ...
    f = eval_expr(code, consts, starts[j], starts[j + 1], vars, stack)

Semantics follow IEEE float64 (``error_model="numpy"``): ``x/0`` is ``±inf``, ``0/0``,
``sqrt(-1)`` and ``log(-1)`` are ``nan``; ``sign(0) = 0``; ``min``/``max``/``sat`` propagate
``nan``; ``sat(x) = clip(x, -1, 1)``. Constant sub-expressions must fold to finite numbers.
"""

from __future__ import annotations

import ast
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ftclab.errors import ScenarioError
from ftclab.sim.opcodes import (
    ABS, ACOS, ADD, ADD_C, ADD_V, ASIN, ATAN, ATAN2, CEIL, CONST_OPERAND, COS, COSH, DIV, DIV_C, DIV_V, EXP,
    FLOOR, LOG, LOG10, MAX, MIN, MUL, MUL_C, MUL_V, NEG, OPCODE_NAMES, POW, POW_C, POW_V, PUSH_CONST, PUSH_VAR,
    RDIV_C, RDIV_V, RPOW_C, RPOW_V, RSUB_C, RSUB_V, SAT, SIGN, SIN, SINH, SQR, SQRT, STACK_EFFECT, SUB, SUB_C,
    SUB_V, TAN, TANH, VAR_OPERAND,
)

__all__ = [
    "MAX_DEPTH",
    "MAX_INSTRUCTIONS",
    "MAX_TEXT_LENGTH",
    "Program",
    "compile_expressions",
    "evaluate",
]

#: Longest accepted expression text, in characters.
MAX_TEXT_LENGTH = 2000
#: Deepest accepted nesting of sub-expressions (operators, calls, unary signs).
MAX_DEPTH = 100
#: Most instructions accepted for one expression (after constant folding).
MAX_INSTRUCTIONS = 1000

# ---------------------------------------------------------------------------------------------
# Program
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Program:
    """Compiled expressions, ready for :func:`ftclab.sim.exprvm.eval_expr`. Treat the arrays as read-only."""

    code: np.ndarray
    """int64 ``(m, 2)``: ``(opcode, argument)`` rows of all expressions, concatenated."""
    consts: np.ndarray
    """float64 ``(k,)``: constants referenced by the constant-operand opcodes (length >= 1)."""
    starts: np.ndarray
    """int64 ``(n_expr + 1,)``: expression ``j`` is ``code[starts[j]:starts[j + 1]]``."""
    stack_size: int
    """Stack slots needed by the deepest expression (>= 1)."""
    uses_u: np.ndarray
    """bool ``(n_expr,)``: expression ``j`` reads at least one torque ``u_i``."""
    texts: tuple[str, ...]
    """The source texts, one per expression."""
    n_joints: int = 0
    """Joints of the robot the program was compiled for: ``vars`` has ``1 + 3 n_joints`` entries."""

    @property
    def n_expr(self) -> int:
        """Number of compiled expressions."""
        return len(self.starts) - 1

    def disassemble(self, j: int) -> list[str]:
        """Human-readable listing of expression ``j`` (for debugging)."""
        out = []
        for op, arg in self.code[self.starts[j] : self.starts[j + 1]]:
            name = OPCODE_NAMES.get(int(op), f"?{int(op)}")
            if op in CONST_OPERAND:
                out.append(f"{name} {float(self.consts[arg])!r}")
            elif op in VAR_OPERAND:
                out.append(f"{name} vars[{int(arg)}]")
            else:
                out.append(name)
        return out


def evaluate(program: Program, j: int, vars: np.ndarray) -> float:  # noqa: A002
    """Evaluate expression ``j`` of ``program`` at ``vars = [t, q, qd, u]`` (from Python).

    Allocates a fresh stack on every call; inside jitted code call
    :func:`ftclab.sim.exprvm.eval_expr` directly.
    Raises ``IndexError``/``ValueError`` (programming errors) for a bad ``j`` or ``vars``.
    """
    if not 0 <= j < program.n_expr:
        raise IndexError(f"expression index {j} out of range for {program.n_expr} expressions")
    v = np.ascontiguousarray(vars, dtype=np.float64)
    if v.ndim != 1:
        raise ValueError(f"vars must be one-dimensional, got shape {v.shape}")
    start, stop = int(program.starts[j]), int(program.starts[j + 1])
    seg = program.code[start:stop]
    used = [int(arg) for op, arg in seg if int(op) in VAR_OPERAND]
    if used and max(used) >= v.shape[0]:
        raise ValueError(f"vars has length {v.shape[0]}, expression {j} reads vars[{max(used)}]")
    from ftclab.sim.exprvm import eval_expr  # here, so that validating a scenario does not import numba

    stack = np.empty(program.stack_size, dtype=np.float64)
    return float(eval_expr(program.code, program.consts, start, stop, v, stack))


# ---------------------------------------------------------------------------------------------
# Compiler
# ---------------------------------------------------------------------------------------------
def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _sat(x: float) -> float:
    return 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)


def _min(a: float, b: float) -> float:
    return a if a <= b else b


def _max(a: float, b: float) -> float:
    return a if a >= b else b


# name -> (opcode, arity, float implementation used for constant folding)
_FUNCTIONS: dict[str, tuple[int, int, Callable[..., float]]] = {
    "sin": (SIN, 1, math.sin),
    "cos": (COS, 1, math.cos),
    "tan": (TAN, 1, math.tan),
    "asin": (ASIN, 1, math.asin),
    "acos": (ACOS, 1, math.acos),
    "atan": (ATAN, 1, math.atan),
    "sinh": (SINH, 1, math.sinh),
    "cosh": (COSH, 1, math.cosh),
    "tanh": (TANH, 1, math.tanh),
    "exp": (EXP, 1, math.exp),
    "log": (LOG, 1, math.log),
    "log10": (LOG10, 1, math.log10),
    "sqrt": (SQRT, 1, math.sqrt),
    "abs": (ABS, 1, abs),
    "sign": (SIGN, 1, _sign),
    "floor": (FLOOR, 1, lambda x: float(math.floor(x))),
    "ceil": (CEIL, 1, lambda x: float(math.ceil(x))),
    "sat": (SAT, 1, _sat),
    "atan2": (ATAN2, 2, math.atan2),
    "min": (MIN, 2, _min),
    "max": (MAX, 2, _max),
}

_CONSTANTS = {"pi": math.pi, "e": math.e}

# AST operator -> (stack opcode, top-op-var, top-op-const, var-op-top, const-op-top, fold)
# For the commutative + and * the "reversed" forms are the plain ones (IEEE + and * commute).
_BINOPS: dict[type, tuple[int, int, int, int, int, Callable[[float, float], float]]] = {
    ast.Add: (ADD, ADD_V, ADD_C, ADD_V, ADD_C, lambda a, b: a + b),
    ast.Sub: (SUB, SUB_V, SUB_C, RSUB_V, RSUB_C, lambda a, b: a - b),
    ast.Mult: (MUL, MUL_V, MUL_C, MUL_V, MUL_C, lambda a, b: a * b),
    ast.Div: (DIV, DIV_V, DIV_C, RDIV_V, RDIV_C, lambda a, b: a / b),
    ast.Pow: (POW, POW_V, POW_C, RPOW_V, RPOW_C, math.pow),
}

_BAD_BINOPS = {
    ast.BitXor: "'^' is not allowed (use '**' for powers)",
    ast.Mod: "operator '%' is not allowed",
    ast.FloorDiv: "operator '//' is not allowed (use floor(a / b))",
    ast.MatMult: "operator '@' is not allowed",
    ast.LShift: "operator '<<' is not allowed",
    ast.RShift: "operator '>>' is not allowed",
    ast.BitOr: "operator '|' is not allowed",
    ast.BitAnd: "operator '&' is not allowed",
}

_BAD_NODES: dict[type, str] = {
    ast.Attribute: "attribute access ('.') is not allowed",
    ast.Subscript: "indexing ('[...]') is not allowed",
    ast.Compare: "comparisons are not allowed",
    ast.BoolOp: "boolean operators ('and', 'or') are not allowed",
    ast.IfExp: "conditional expressions ('a if c else b') are not allowed",
    ast.Lambda: "lambda is not allowed",
    ast.ListComp: "comprehensions are not allowed",
    ast.SetComp: "comprehensions are not allowed",
    ast.DictComp: "comprehensions are not allowed",
    ast.GeneratorExp: "generator expressions are not allowed",
    ast.List: "lists are not allowed",
    ast.Tuple: "tuples are not allowed",
    ast.Set: "sets are not allowed",
    ast.Dict: "dicts are not allowed",
    ast.Starred: "'*' unpacking is not allowed",
    ast.JoinedStr: "f-strings are not allowed",
    ast.FormattedValue: "f-strings are not allowed",
    ast.NamedExpr: "assignment expressions (':=') are not allowed",
    ast.Await: "'await' is not allowed",
    ast.Yield: "'yield' is not allowed",
    ast.YieldFrom: "'yield' is not allowed",
    ast.Slice: "slices are not allowed",
}

_VAR_RE = re.compile(r"(q|qd|u)([1-9][0-9]{0,3})\Z")

_FUNC_LIST = (
    " ".join(n for n, (_, arity, _) in _FUNCTIONS.items() if arity == 1)
    + " (1 argument), "
    + " ".join(n for n, (_, arity, _) in _FUNCTIONS.items() if arity == 2)
    + " (2 arguments)"
)

_FINITE = "constant parts must evaluate to finite numbers"

Rows = list[tuple[int, int]]


class _Reject(Exception):
    """Internal: a user error in one expression; turned into ScenarioError with file/field."""


def _range_names(prefix: str, n: int) -> str:
    return f"{prefix}1" if n == 1 else f"{prefix}1..{prefix}{n}"


def _snippet(node: ast.AST) -> str:
    try:
        s = ast.unparse(node)
    except Exception:  # pragma: no cover - unparse of a checked tree should not fail
        s = "?"
    return s if len(s) <= 40 else s[:37] + "..."


def _stack_need(rows: Rows) -> int:
    """Stack slots used by ``rows`` in the interpreter (= the maximum logical depth)."""
    depth = deepest = 0
    for op, _ in rows:
        depth += STACK_EFFECT.get(op, 0)
        deepest = max(deepest, depth)
    return max(deepest, 1)


class _Compiler:
    """Compiles checked ASTs into rows; the constant pool is shared across expressions."""

    def __init__(self, n_joints: int) -> None:
        self.n = n_joints
        self.consts: list[float] = []
        self._const_index: dict[str, int] = {}
        names = ", ".join(
            ["t", _range_names("q", n_joints), _range_names("qd", n_joints), _range_names("u", n_joints), "pi", "e"]
        )
        self.allowed_names = f"allowed: {names}"
        self.allowed = f"allowed: numbers, {names}, + - * / **, parentheses and functions {_FUNC_LIST}"
        self.col_shift = 0  # leading whitespace stripped before parsing (columns match the text)

    # -- helpers -----------------------------------------------------------------------------
    def col(self, node: ast.AST) -> str:
        col = getattr(node, "col_offset", None)
        if col is None or getattr(node, "lineno", 1) != 1:
            return ""
        return f" (column {col + 1 + self.col_shift})"

    def reject(self, node: ast.AST, what: str) -> _Reject:
        return _Reject(f"{what}{self.col(node)}; {self.allowed}")

    def const_index(self, value: float) -> int:
        key = value.hex()  # distinguishes 0.0 from -0.0
        idx = self._const_index.get(key)
        if idx is None:
            idx = len(self.consts)
            self.consts.append(value)
            self._const_index[key] = idx
        return idx

    def fold(self, node: ast.AST, fn: Callable[..., float], *args: float) -> float:
        where = f"'{_snippet(node)}'{self.col(node)}"
        try:
            value = float(fn(*args))
        except ZeroDivisionError:
            raise _Reject(f"division by zero in constant sub-expression {where}; {_FINITE}") from None
        except OverflowError:
            value = math.inf
        except ValueError:
            raise _Reject(
                f"constant sub-expression {where} is outside the domain of the operation; {_FINITE}"
            ) from None
        if math.isnan(value):
            raise _Reject(f"constant sub-expression {where} is not a number (nan); {_FINITE}")
        if math.isinf(value):
            raise _Reject(f"constant sub-expression {where} overflows to inf; {_FINITE}")
        return value

    # -- main recursion (depth is bounded by MAX_DEPTH, checked before) ------------------------
    def compile(self, node: ast.AST) -> tuple[float | None, Rows]:
        """Return ``(value, rows)``: ``value`` is set (and ``rows`` empty) for a constant."""
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or v is None or v is Ellipsis:
                raise self.reject(node, f"the literal {v!r} is not allowed")
            if isinstance(v, complex):
                raise self.reject(node, f"complex number {v!r} is not allowed")
            if isinstance(v, (str, bytes)):
                raise self.reject(node, "strings are not allowed")
            if not isinstance(v, (int, float)):  # pragma: no cover - no other literal types
                raise self.reject(node, f"literal {v!r} is not allowed")
            try:
                value = float(v)
            except OverflowError:
                value = math.inf
            if not math.isfinite(value):
                raise self.reject(node, "number literal is too large for float64")
            return value, []

        if isinstance(node, ast.Name):
            name = node.id
            if name in _CONSTANTS:
                return _CONSTANTS[name], []
            if name == "t":
                return None, [(PUSH_VAR, 0)]
            m = _VAR_RE.match(name)
            if m and int(m.group(2)) <= self.n:
                offset = {"q": 0, "qd": self.n, "u": 2 * self.n}[m.group(1)]
                return None, [(PUSH_VAR, offset + int(m.group(2)))]
            if name in _FUNCTIONS:
                raise _Reject(
                    f"function '{name}' must be called, e.g. {name}(x){self.col(node)}; {self.allowed_names}"
                )
            raise _Reject(f"unknown name '{name}'{self.col(node)}; {self.allowed_names}")

        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.Not):
                raise self.reject(node, "'not' is not allowed")
            if isinstance(node.op, ast.Invert):
                raise self.reject(node, "operator '~' is not allowed")
            value, rows = self.compile(node.operand)
            if isinstance(node.op, ast.UAdd):
                return value, rows
            if value is not None:  # USub of a constant
                return -value, []
            return None, rows + [(NEG, 0)]

        if isinstance(node, ast.BinOp):
            op_type = type(node.op)
            if op_type not in _BINOPS:
                raise self.reject(node, _BAD_BINOPS.get(op_type, f"operator {op_type.__name__} is not allowed"))
            stack_op, op_v, op_c, rop_v, rop_c, fn = _BINOPS[op_type]
            lv, lrows = self.compile(node.left)
            rv, rrows = self.compile(node.right)
            if lv is not None and rv is not None:
                return self.fold(node, fn, lv, rv), []
            if rv is not None:  # x op c
                if stack_op == POW and rv == 2.0:
                    return None, lrows + [(SQR, 0)]
                return None, lrows + [(op_c, self.const_index(rv))]
            if lv is not None:  # c op x
                return None, rrows + [(rop_c, self.const_index(lv))]
            if len(rrows) == 1 and rrows[0][0] == PUSH_VAR:  # x op v
                return None, lrows + [(op_v, rrows[0][1])]
            if len(lrows) == 1 and lrows[0][0] == PUSH_VAR:  # v op x
                return None, rrows + [(rop_v, lrows[0][1])]
            return None, lrows + rrows + [(stack_op, 0)]

        if isinstance(node, ast.Call):
            func = node.func
            if not isinstance(func, ast.Name):
                raise self.reject(func, _BAD_NODES.get(type(func), "only calls of the named functions are allowed"))
            name = func.id
            if name not in _FUNCTIONS:
                raise _Reject(f"unknown function '{name}'{self.col(node)}; allowed functions: {_FUNC_LIST}")
            opcode, arity, fn = _FUNCTIONS[name]
            if node.keywords:
                raise self.reject(node, f"keyword arguments are not allowed in {name}()")
            for a in node.args:
                if isinstance(a, ast.Starred):
                    raise self.reject(a, "'*' unpacking is not allowed")
            if len(node.args) != arity:
                plural = "argument" if arity == 1 else "arguments"
                raise _Reject(
                    f"{name}() takes {arity} {plural}, got {len(node.args)}{self.col(node)}; "
                    f"allowed functions: {_FUNC_LIST}"
                )
            parts = [self.compile(a) for a in node.args]
            if all(value is not None for value, _ in parts):
                return self.fold(node, fn, *(value for value, _ in parts)), []
            rows: Rows = []
            for value, part_rows in parts:
                rows += part_rows if value is None else [(PUSH_CONST, self.const_index(value))]
            return None, rows + [(opcode, 0)]

        raise self.reject(node, _BAD_NODES.get(type(node), f"{type(node).__name__} is not allowed"))


def _max_depth(tree: ast.AST) -> int:
    """Nesting depth of expression nodes, computed without recursion (stops past MAX_DEPTH)."""
    deepest = 0
    todo = [(tree, 0)]
    while todo:
        node, d = todo.pop()
        if isinstance(node, ast.expr):
            d += 1
            if d > deepest:
                deepest = d
                if d > MAX_DEPTH:
                    return d
        todo.extend((child, d) for child in ast.iter_child_nodes(node))
    return deepest


def _compile_one(comp: _Compiler, text: object) -> Rows:
    if not isinstance(text, str):
        raise _Reject(f"expected an expression string, got {type(text).__name__} {text!r:.40}; e.g. \"0.5*sin(t)\"")
    if len(text) > MAX_TEXT_LENGTH:
        raise _Reject(f"expression is too long ({len(text)} characters); at most {MAX_TEXT_LENGTH} are allowed")
    for i, ch in enumerate(text):
        if not (ch.isascii() and (ch.isprintable() or ch in " \t\r\n")):
            raise _Reject(
                f"character {ch!r} at position {i + 1} is not allowed; use ASCII letters, digits, "
                "spaces and + - * / ** ( ) , ."
            )
    if not text.strip():
        raise _Reject('expression is empty; write a formula such as "0" or "0.5*sin(t)"')
    stripped = text.lstrip()
    comp.col_shift = len(text) - len(stripped)
    try:
        tree = ast.parse(stripped, mode="eval")
    except SyntaxError as ex:
        msg = " ".join(str(ex.msg).split())
        detail = "" if msg.lower() in ("invalid syntax", "") else f" ({msg})"
        where = f" at column {ex.offset + comp.col_shift}" if ex.offset and ex.lineno == 1 else ""
        raise _Reject(f"invalid syntax{where}{detail}; {comp.allowed}") from None
    except (ValueError, RecursionError, MemoryError) as ex:
        raise _Reject(f"cannot parse expression ({type(ex).__name__}); {comp.allowed}") from None
    if _max_depth(tree.body) > MAX_DEPTH:
        raise _Reject(f"expression is nested too deeply (more than {MAX_DEPTH} levels); simplify or split it")
    value, rows = comp.compile(tree.body)
    if value is not None:
        rows = [(PUSH_CONST, comp.const_index(value))]
    if len(rows) > MAX_INSTRUCTIONS:
        raise _Reject(f"expression is too long ({len(rows)} operations); at most {MAX_INSTRUCTIONS} are allowed")
    return rows


def compile_expressions(
    texts: Sequence[str],
    n_joints: int,
    *,
    file: str | None = None,
    fields: Sequence[str] | None = None,
) -> Program:
    """Check and compile expression texts for a robot with ``n_joints`` joints.

    ``fields[j]`` is the dotted path of expression ``j`` in the scenario (e.g.
    ``faults.0.expression``) and ``file`` the scenario path; both go into the error.
    Raises :class:`~ftclab.errors.ScenarioError` with a one-line message for each text that is
    not a whitelisted arithmetic formula, that is too long or too deep, or whose constant
    parts do not fold to finite numbers (one exception for all of them). An empty ``texts`` gives a program with no expressions.
    """
    texts = tuple(texts)
    if isinstance(n_joints, bool) or not isinstance(n_joints, (int, np.integer)) or n_joints < 1:
        raise ScenarioError(f"number of joints must be a positive integer, got {n_joints!r}", file=file)
    n_joints = int(n_joints)
    if fields is not None:
        fields = tuple(fields)
        if len(fields) != len(texts):
            raise ScenarioError(
                f"got {len(fields)} field names for {len(texts)} expressions; they must match", file=file
            )
    comp = _Compiler(n_joints)
    rows: Rows = []
    starts = [0]
    uses_u = []
    stack_size = 1
    first_u = 1 + 2 * n_joints
    errors: list[ScenarioError] = []
    for j, text in enumerate(texts):
        try:
            expr_rows = _compile_one(comp, text)
        except _Reject as ex:  # check the other texts too: all errors are reported at once
            errors.append(ScenarioError(str(ex), file=file, field=fields[j] if fields is not None else None))
            continue
        rows.extend(expr_rows)
        starts.append(len(rows))
        uses_u.append(any(op in VAR_OPERAND and arg >= first_u for op, arg in expr_rows))
        stack_size = max(stack_size, _stack_need(expr_rows))
    if errors:
        raise ScenarioError.of(errors)
    return Program(
        code=np.ascontiguousarray(np.array(rows, dtype=np.int64).reshape(-1, 2)),
        consts=np.array(comp.consts if comp.consts else [0.0], dtype=np.float64),
        starts=np.array(starts, dtype=np.int64),
        stack_size=int(stack_size),
        uses_u=np.array(uses_u, dtype=bool),
        texts=texts,
        n_joints=n_joints,
    )
