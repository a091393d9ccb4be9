"""Tests for the safe expression compiler and the numba interpreter (ftclab.sim.expr)."""

from __future__ import annotations

import builtins
import math

import numpy as np
import pytest
from numba import njit

from ftclab.sim import expr as expr_mod
from ftclab.sim import opcodes
from ftclab.errors import ScenarioError
from ftclab.sim.expr import MAX_DEPTH, MAX_TEXT_LENGTH, Program, compile_expressions, evaluate
from ftclab.sim.exprvm import eval_expr

FILE = "scenarios/demo.toml"
FIELD = "faults.0.expression"

PAPER_1 = "15*sin(q1*q2) + 3*cos(qd1*q2) + 0.3*cos(qd2)"
PAPER_2 = "-0.2*u2"


@njit(error_model="numpy")
def _eval_batch(code, consts, starts, samples, stack):
    """Evaluate every expression at every sample row from jitted code, like the simulator."""
    n_expr = starts.shape[0] - 1
    out = np.empty((samples.shape[0], n_expr))
    for k in range(samples.shape[0]):
        for j in range(n_expr):
            out[k, j] = eval_expr(code, consts, starts[j], starts[j + 1], samples[k], stack)
    return out


def _samples(n_joints: int, count: int, seed: int) -> np.ndarray:
    """Random vars rows [t, q, qd, u]: q in [-0.9, 0.9] (asin/acos domain), qd in [0.1, 2]
    (positive, for log/sqrt/fractional powers), u in [-5, 5] (covers both sat clip sides)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 10.0, (count, 1))
    q = rng.uniform(-0.9, 0.9, (count, n_joints))
    qd = rng.uniform(0.1, 2.0, (count, n_joints))
    u = rng.uniform(-5.0, 5.0, (count, n_joints))
    return np.ascontiguousarray(np.hstack([t, q, qd, u]))


def _run(texts: list[str], samples: np.ndarray, n_joints: int) -> np.ndarray:
    prog = compile_expressions(texts, n_joints, file=FILE, fields=[f"e.{j}" for j in range(len(texts))])
    # One spare slot with a sentinel: the interpreter must never write past stack_size.
    stack = np.full(prog.stack_size + 1, 12345.0)
    out = _eval_batch(prog.code, prog.consts, prog.starts, samples, stack)
    assert stack[-1] == 12345.0
    return out


def _reject(text: str, n_joints: int = 2) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        compile_expressions([text], n_joints, file=FILE, fields=[FIELD])
    err = info.value
    assert err.file == FILE and err.field == FIELD
    assert FILE in str(err) and FIELD in str(err)
    assert "\n" not in str(err)  # one-line messages for the CLI
    return err


# (text, numpy reference over columns of vars V = [t, q1, q2, qd1, qd2, u1, u2])
REFERENCE = [
    (PAPER_1, lambda V: 15 * np.sin(V[1] * V[2]) + 3 * np.cos(V[3] * V[2]) + 0.3 * np.cos(V[4])),
    (PAPER_2, lambda V: -0.2 * V[6]),
    ("-q1**2", lambda V: -(V[1] ** 2)),
    ("-qd1**qd2", lambda V: -(V[3] ** V[4])),
    ("qd1**qd2**0.5", lambda V: V[3] ** (V[4] ** 0.5)),  # right-associative
    ("q1 - q2 - t", lambda V: (V[1] - V[2]) - V[0]),  # left-associative
    ("q1 / q2 * t", lambda V: (V[1] / V[2]) * V[0]),
    ("q1 + q2 * t ** 2", lambda V: V[1] + V[2] * V[0] ** 2),
    ("(q1 + q2) * (q1 - q2)", lambda V: (V[1] + V[2]) * (V[1] - V[2])),
    ("2 * -q1 - -q2", lambda V: 2 * -V[1] + V[2]),
    ("+q1 - +2", lambda V: V[1] - 2),
    ("1 - q1", lambda V: 1 - V[1]),
    ("3 / qd1", lambda V: 3 / V[3]),
    ("2 ** q1", lambda V: 2.0 ** V[1]),
    ("qd1 ** 3", lambda V: V[3] ** 3),
    ("q1 - sin(q2)", lambda V: V[1] - np.sin(V[2])),
    ("q1 / (q2 + 3)", lambda V: V[1] / (V[2] + 3)),
    ("qd1 ** (q2 + 1)", lambda V: V[3] ** (V[2] + 1)),
    ("2*pi*t + e", lambda V: 2 * np.pi * V[0] + np.e),
    ("sin(q1)", lambda V: np.sin(V[1])),
    ("cos(q1)", lambda V: np.cos(V[1])),
    ("tan(q1)", lambda V: np.tan(V[1])),
    ("asin(q1)", lambda V: np.arcsin(V[1])),
    ("acos(q2)", lambda V: np.arccos(V[2])),
    ("atan(u1)", lambda V: np.arctan(V[5])),
    ("sinh(u1)", lambda V: np.sinh(V[5])),
    ("cosh(u1)", lambda V: np.cosh(V[5])),
    ("tanh(u1)", lambda V: np.tanh(V[5])),
    ("exp(u1)", lambda V: np.exp(V[5])),
    ("log(qd1)", lambda V: np.log(V[3])),
    ("log10(qd2)", lambda V: np.log10(V[4])),
    ("sqrt(qd1)", lambda V: np.sqrt(V[3])),
    ("abs(u2)", lambda V: np.abs(V[6])),
    ("sign(u2)", lambda V: np.sign(V[6])),
    ("floor(u1)", lambda V: np.floor(V[5])),
    ("ceil(u1)", lambda V: np.ceil(V[5])),
    ("sat(u1)", lambda V: np.clip(V[5], -1, 1)),
    ("sat(q1)", lambda V: np.clip(V[1], -1, 1)),
    ("atan2(q1, q2)", lambda V: np.arctan2(V[1], V[2])),
    ("min(q1, q2)", lambda V: np.minimum(V[1], V[2])),
    ("max(q1, u1)", lambda V: np.maximum(V[1], V[5])),
    (
        "atan2(1, q2) + min(0.5, q1) + max(q2, -0.5)",
        lambda V: np.arctan2(1, V[2]) + np.minimum(0.5, V[1]) + np.maximum(V[2], -0.5),
    ),
    (
        "sat(0.5*u1 + 0.1*sin(3*t))*sqrt(abs(q1))",
        lambda V: np.clip(0.5 * V[5] + 0.1 * np.sin(3 * V[0]), -1, 1) * np.sqrt(np.abs(V[1])),
    ),
    (
        "q1*(q2+(t*(q1-(q2/(t+1+u1**2)))))",
        lambda V: V[1] * (V[2] + (V[0] * (V[1] - (V[2] / (V[0] + 1 + V[5] ** 2))))),
    ),
]


def test_matches_numpy_reference_for_random_inputs():
    samples = _samples(2, 200, seed=1)
    got = _run([text for text, _ in REFERENCE], samples, 2)
    for j, (text, ref) in enumerate(REFERENCE):
        np.testing.assert_allclose(got[:, j], ref(samples.T), rtol=1e-12, atol=1e-12, err_msg=text)


def test_paper_expressions_via_evaluate():
    prog = compile_expressions([PAPER_1, PAPER_2], 2)
    v = np.array([0.0, 0.5, 0.7, 0.1, 0.2, 3.0, 4.0])
    expected = 15 * math.sin(0.35) + 3 * math.cos(0.07) + 0.3 * math.cos(0.2)
    assert evaluate(prog, 0, v) == pytest.approx(expected, rel=1e-15)
    assert evaluate(prog, 1, v) == pytest.approx(-0.8, rel=1e-15)  # -0.2 * u2 with u2 = 4
    assert prog.uses_u.tolist() == [False, True]


def test_variable_layout_for_three_joints():
    # vars = [t, q1..q3, qd1..qd3, u1..u3] = 0..9, so each name reads its own index.
    texts = ["t", "q1", "q3", "qd1", "qd3", "u1", "u3"]
    got = _run(texts, np.arange(10.0)[None, :], 3)[0]
    assert got.tolist() == [0, 1, 3, 4, 6, 7, 9]


def test_precedence_and_associativity_exact_values():
    prog = compile_expressions(["-q1**2", "2**3**2", "-2**2", "(-2)**2", "2*3+4*5", "12/3/2"], 1)
    v = np.array([0.0, 3.0, 0.0, 0.0])
    # -q1**2 is -(q1**2) = -9; 2**3**2 = 2**9 = 512 (not 64); -2**2 = -4; (-2)**2 = 4; 26; 2.
    assert [evaluate(prog, j, v) for j in range(6)] == [-9.0, 512.0, -4.0, 4.0, 26.0, 2.0]


def test_special_values_of_functions():
    prog = compile_expressions(["sign(q1)", "sat(q1)", "min(q1, q2)", "max(q1, q2)", "floor(q1)", "ceil(q1)"], 2)

    def at(q1: float, q2: float = 0.0) -> list[float]:
        v = np.array([0.0, q1, q2, 0.0, 0.0, 0.0, 0.0])
        return [evaluate(prog, j, v) for j in range(6)]

    assert at(0.0)[0] == 0.0  # sign(0) = 0
    assert at(-0.0)[0] == 0.0
    assert at(-2.5)[:2] == [-1.0, -1.0]  # sign and sat clip at -1
    assert at(2.5)[:2] == [1.0, 1.0]
    assert at(-2.5)[4:] == [-3.0, -2.0]  # floor/ceil go towards -inf/+inf
    nan = float("nan")
    assert all(math.isnan(x) for x in at(nan))  # nan propagates through all of them
    assert math.isnan(at(1.0, nan)[2]) and math.isnan(at(1.0, nan)[3])  # also via the 2nd argument


def test_division_by_zero_gives_inf_from_jitted_interpreter():
    texts = ["1/q1", "-1/q1", "q1/q2", "log(q1)", "sqrt(q2 - 1)", "qd1 ** -1"]
    got = _run(texts, np.zeros((1, 7)), 2)[0]
    assert got[0] == math.inf and got[1] == -math.inf  # IEEE x/0, no ZeroDivisionError
    assert math.isnan(got[2])  # 0/0
    assert got[3] == -math.inf  # log(0)
    assert math.isnan(got[4])  # sqrt(-1)
    assert got[5] == math.inf  # 0 ** -1


def test_constant_folding():
    prog = compile_expressions(["2*pi*t", "sin(pi/2) + 2**0.5*sqrt(2)", "-0.2*u1", "-(3)", "max(1, 2) * q1"], 1)
    assert prog.disassemble(0) == ["PUSH_VAR vars[0]", f"MUL_C {2 * math.pi!r}"]  # 2*pi folded
    assert prog.disassemble(1) == ["PUSH_CONST 3.0000000000000004"]  # 1 + 2**0.5*sqrt(2), in float64
    assert prog.disassemble(2) == ["PUSH_VAR vars[3]", "MUL_C -0.2"]
    assert prog.disassemble(3) == ["PUSH_CONST -3.0"]
    assert prog.disassemble(4) == ["PUSH_VAR vars[1]", "MUL_C 2.0"]
    assert prog.consts.dtype == np.float64


@pytest.mark.parametrize(
    "text, needle",
    [
        ("9**9**9", "overflows to inf"),
        ("exp(1000)", "overflows to inf"),
        ("1e999", "too large"),
        ("1" + "0" * 400, "too large"),  # int literal beyond float64
        ("10**400 * q1", "overflows to inf"),
        ("1/0", "division by zero"),
        ("q1 + 0/0", "division by zero"),
        ("sqrt(-1)", "outside the domain"),
        ("log(0) + q1", "outside the domain"),
        ("acos(2)", "outside the domain"),
        ("(-8)**(1/3)", "outside the domain"),  # no complex results from folding
    ],
)
def test_folding_must_be_finite(text, needle):
    assert needle in str(_reject(text))


def test_huge_power_is_rejected_by_float_folding():
    # Python ints would try to build a number with ~10^8 digits; float folding overflows to inf
    # at once and is rejected (the test would hang, not fail, if folding used ints).
    assert "overflows to inf" in str(_reject("9**9**9**9"))


@pytest.mark.parametrize(
    "text, needle",
    [
        ("__import__('os').system('x')", "attribute"),
        ("().__class__", "attribute"),
        ("q1.real", "attribute"),
        ("open('f')", "unknown function 'open'"),
        ("__import__('os')", "unknown function '__import__'"),
        ("lambda: 1", "lambda"),
        ("q1 if t else q2", "conditional"),
        ("[q1][0]", "indexing"),
        ("[q1]", "lists"),
        ("(q1, q2)", "tuples"),
        ("{q1}", "sets"),
        ("{1: q1}", "dicts"),
        ("[q for q in (1, 2)]", "comprehensions"),
        ("sum(q for q in (1, 2))", "unknown function 'sum'"),
        ("q1 < q2", "comparisons"),
        ("q1 and q2", "boolean operators"),
        ("not q1", "'not'"),
        ("~q1", "'~'"),
        ("q1 ^ 2", "use '**'"),
        ("q1 % 2", "'%'"),
        ("q1 // 2", "'//'"),
        ("q1 @ q2", "'@'"),
        ("q1 << 2", "'<<'"),
        ("sin(x=q1)", "keyword arguments"),
        ("sin(*q1)", "unpacking"),
        ("f'{q1}'", "f-strings"),
        ("'abc'", "strings"),
        ("b'abc'", "strings"),
        ("True", "True"),
        ("None", "None"),
        ("...", "Ellipsis"),
        ("1j * q1", "complex"),
        ("(y := 2)", "':='"),
        ("x", "unknown name 'x'"),
        ("q3", "unknown name 'q3'"),
        ("q0", "unknown name 'q0'"),
        ("q01", "unknown name 'q01'"),
        ("sin", "must be called"),
        ("foo(q1)", "unknown function 'foo'"),
        ("q1(2)", "unknown function 'q1'"),
        ("sin(q1, q2)", "sin() takes 1 argument, got 2"),
        ("atan2(q1)", "atan2() takes 2 arguments, got 1"),
        ("max()", "max() takes 2 arguments, got 0"),
        ("q1 +", "invalid syntax"),
        ("q1 = 2", "invalid syntax"),
        ("import os", "invalid syntax"),
        ("q1; q2", "invalid syntax"),
        ("", "empty"),
        ("   ", "empty"),
        ("2·q1", "not allowed"),  # non-ASCII
        ("q1\x00", "not allowed"),
    ],
)
def test_rejections(text, needle):
    msg = str(_reject(text))
    assert needle in msg
    assert "allowed" in msg or needle == "empty"  # says what is allowed instead


def test_unknown_name_lists_valid_names():
    msg = str(_reject("q3"))
    assert "allowed: t, q1..q2, qd1..qd2, u1..u2, pi, e" in msg
    assert "allowed: t, q1, qd1, u1, pi, e" in str(_reject("q2", n_joints=1))


def test_caret_message_suggests_power():
    assert "'^' is not allowed (use '**' for powers)" in str(_reject("q1^2"))


def test_error_names_the_failing_expression_field():
    with pytest.raises(ScenarioError) as info:
        compile_expressions(["q1", "q9"], 2, file=FILE, fields=["disturbance.torque.0", "disturbance.torque.1"])
    assert info.value.field == "disturbance.torque.1"
    assert str(info.value).startswith(f"{FILE}: disturbance.torque.1: unknown name 'q9'")


def test_too_long_and_too_deep_are_rejected():
    assert "too long" in str(_reject("q1+" * 700 + "q1"))  # 2102 characters > 2000
    assert "nested too deeply" in str(_reject("-" * 1990 + "q1"))  # 1990 unary minus levels
    assert "nested too deeply" in str(_reject("sin(" * 150 + "q1" + ")" * 150))
    assert "nested too deeply" in str(_reject("+".join(["q1"] * (MAX_DEPTH + 5))))  # left-assoc chain
    assert "invalid syntax" in str(_reject("(" * 300 + "q1" + ")" * 300))  # parser's own limit
    # The limits themselves are usable.
    compile_expressions(["+".join(["q1"] * (MAX_DEPTH - 5))], 2)
    compile_expressions(["q1" + " " * (MAX_TEXT_LENGTH - 2)], 2)


def test_instruction_limit(monkeypatch):
    monkeypatch.setattr(expr_mod, "MAX_INSTRUCTIONS", 10)  # 2000 chars cannot exceed 1000 rows
    compile_expressions(["+".join(["q1"] * 10)], 2)  # PUSH_VAR + 9 ADD_V = 10 rows: at the limit
    assert "too long (11 operations)" in str(_reject("+".join(["q1"] * 11)))


def test_never_calls_eval_or_exec(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("eval/exec must not be used")

    monkeypatch.setattr(builtins, "eval", forbidden)
    monkeypatch.setattr(builtins, "exec", forbidden)
    prog = compile_expressions([PAPER_1, "2**0.5*q1"], 2)
    assert prog.n_expr == 2


def test_empty_program():
    prog = compile_expressions([], 3)
    assert isinstance(prog, Program)
    assert prog.code.shape == (0, 2) and prog.code.dtype == np.int64
    assert prog.starts.tolist() == [0] and prog.starts.dtype == np.int64
    assert prog.consts.shape[0] >= 1 and prog.stack_size >= 1
    assert prog.uses_u.shape == (0,) and prog.texts == ()
    assert _eval_batch(prog.code, prog.consts, prog.starts, np.zeros((2, 10)), np.empty(1)).shape == (2, 0)


def test_program_arrays_and_stack_size():
    texts = [PAPER_1, "t", "q1*(q2+(t*(q1-(q2/(t+1)))))", "max(1, min(q1, atan2(q2, sin(t))))"]
    prog = compile_expressions(texts, 2)
    assert prog.code.dtype == np.int64 and prog.code.ndim == 2 and prog.code.shape[1] == 2
    assert prog.code.flags.c_contiguous
    assert prog.starts.tolist()[0] == 0 and prog.starts[-1] == prog.code.shape[0]
    assert prog.texts == tuple(texts)
    assert prog.uses_u.dtype == bool and not prog.uses_u.any()
    # The deepest expression above keeps 4 values on the stack: 1, q1, q2, sin(t).
    assert prog.stack_size == 4
    assert compile_expressions(["t"], 2).stack_size == 1


def test_uses_u():
    prog = compile_expressions(["u1", "q1 - u2", "sin(t)*u1", "q1 + qd2", "0*u1"], 2)
    assert prog.uses_u.tolist() == [True, True, True, False, True]  # 0*u1 is not folded (0*inf = nan)


def test_bad_arguments():
    with pytest.raises(ScenarioError, match="expected an expression string"):
        compile_expressions([0.5], 2, file=FILE, fields=[FIELD])
    with pytest.raises(ScenarioError, match="positive integer"):
        compile_expressions(["t"], 0)
    with pytest.raises(ScenarioError, match="field names"):
        compile_expressions(["t", "q1"], 2, fields=["a"])
    prog = compile_expressions(["q2"], 2)
    with pytest.raises(IndexError):
        evaluate(prog, 1, np.zeros(7))
    with pytest.raises(ValueError):
        evaluate(prog, 0, np.zeros(2))  # vars shorter than the index q2 reads


def test_leading_whitespace_and_newlines_are_fine():
    prog = compile_expressions(["  q1 +\t1", "(q1 +\n q2)"], 2)
    v = np.array([0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0])
    assert evaluate(prog, 0, v) == 2.0 and evaluate(prog, 1, v) == 3.0
    assert "(column 8)" in str(_reject("  q1 + [2]"))  # '[' is character 8, counting the spaces



def test_every_bad_expression_is_reported_each_as_it_would_be_alone():
    texts = ["q1 +", "0.5*sin(t)", "x2", "1/0"]
    fields = ["disturbance.torque.0", "disturbance.torque.1", "faults.0.expression", "faults.1.expression"]
    with pytest.raises(ScenarioError) as info:
        compile_expressions(texts, 2, file=FILE, fields=fields)
    alone = []
    for text, field in zip(texts, fields):
        try:
            compile_expressions([text], 2, file=FILE, fields=[field])
        except ScenarioError as err:
            alone.append(str(err))
    assert len(alone) == 3  # the good formula in between is not an error
    assert info.value.lines() == alone
    assert [e.field for e in info.value.errors] == [fields[0], fields[2], fields[3]]

def test_compiling_needs_no_numba_and_the_interpreter_no_compiler():
    import subprocess
    import sys

    # Validation imports the compiler only; the interpreter depends on the opcode table, not on the
    # compiler, so the two are not an import circle.
    code = (
        "import sys, ftclab.sim.expr; assert 'numba' not in sys.modules, 'numba'\n"
        "del sys.modules['ftclab.sim.expr']\n"
        "import ftclab.sim.exprvm; assert 'ftclab.sim.expr' not in sys.modules, 'expr'"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr

# --- native code (ftclab.sim.exprgen): the kernel's path; the interpreter above is its reference ---


def _native_eval(prog: Program, samples: np.ndarray) -> np.ndarray:
    import ctypes

    from ftclab.sim.exprgen import native

    fn = native(prog).ctypes
    ptr = ctypes.POINTER(ctypes.c_double)
    out = np.full((samples.shape[0], max(prog.n_expr, 1)), 12345.0)
    for k in range(samples.shape[0]):
        row = np.ascontiguousarray(samples[k])
        fn(row.ctypes.data_as(ptr), prog.consts.ctypes.data_as(ptr), out[k].ctypes.data_as(ptr))
    return out[:, : prog.n_expr]


# Edge values for every variable: signed zeros, nan, infinities, domain edges, large magnitudes.
_EDGES = [0.0, -0.0, math.nan, math.inf, -math.inf, 1.0, -1.0, 0.5, -2.5, 1e300, -1e-300, 3.0]


def _edge_samples(n_joints: int) -> np.ndarray:
    rng = np.random.default_rng(7)
    width = 1 + 3 * n_joints
    rows = [np.full(width, v) for v in _EDGES]
    rows += [rng.choice(_EDGES, width) for _ in range(300)]
    return np.vstack([_samples(n_joints, 200, seed=3), *rows])


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    # equal including the sign of zero; any nan equals any nan (payloads are not part of the semantics)
    both_nan = np.isnan(a) & np.isnan(b)
    return bool(np.all(both_nan | (a.view(np.int64) == b.view(np.int64))))


def test_native_code_is_bit_identical_to_the_interpreter():
    texts = [text for text, _ in REFERENCE] + [
        "sign(q1) + sat(q2) + floor(qd1) + ceil(qd2)", "min(q1, q2) - max(qd1, u1)", "atan2(q2, q1)",
        "2 ** q1 - q1 ** 2.5 + qd1 ** q2 + 3 / q1 - q1 / 3 - (2 - q1)", "log(q1) + log10(q2) + sqrt(qd1)",
        "(q1 + q2) / (qd1 - t) + (qd1 + 1) ** (q2 * t)",
    ]
    prog = compile_expressions(texts, 2)
    samples = _edge_samples(2)
    stack = np.empty(prog.stack_size)
    interp = _eval_batch(prog.code, prog.consts, prog.starts, samples, stack)
    assert _same_bits(_native_eval(prog, samples), interp)
    # Every opcode the compiler knows took part, so every template of the generator was checked.
    assert set(prog.code[:, 0].tolist()) == set(opcodes.OPCODE_NAMES)


def test_native_code_is_shared_by_formulas_that_differ_in_constants_only():
    from ftclab.sim.exprgen import native

    a = compile_expressions([PAPER_1, "-0.2*u2"], 2)
    b = compile_expressions([PAPER_1.replace("15", "7.5"), "-0.35*u2"], 2)
    assert native(a) is native(b)  # one compiled function: a sweep over coefficients compiles once
    v = np.array([[0.0, 0.5, 0.7, 0.1, 0.2, 3.0, 4.0]])
    got_a, got_b = _native_eval(a, v)[0], _native_eval(b, v)[0]
    assert got_a[1] == -0.2 * 4.0 and got_b[1] == -0.35 * 4.0  # the constants are read at run time
    # φ1 differs by (15 - 7.5) sin(q1 q2); 1e-14: rounding of two sums of size ~16 around a 2.6 difference
    assert got_a[0] - got_b[0] == pytest.approx(7.5 * math.sin(0.35), rel=1e-14)
    assert native(compile_expressions(["-0.2*u1"], 2)) is not native(a)


def test_generated_source_is_built_from_opcodes_only():
    import re

    from ftclab.sim.exprgen import source

    texts = ["12345.678*sin(q1) + exp(-qd2/987.25)", "max(u1, 4242.5) ** 3.25", "pi*t"]
    text = source(compile_expressions(texts, 2))
    assert not re.search(r"12345|987|4242|3\.25|3\.14", text)  # no value of the scenario in the code
    names = set(re.findall(r"[A-Za-z_][A-Za-z_0-9]*", text))
    allowed = {
        "Generated", "by", "ftclab", "sim", "exprgen", "from", "a", "validated", "expression", "program",
        "import", "math", "numpy", "as", "np", "numba", "carray", "cfunc", "SIGNATURE", "cache", "True",
        "error_model", "def", "evaluate_all", "vp", "cp", "op", "v", "c", "o", "sin", "exp", "abs", "if", "else",
        "or",
    }
    assert {n for n in names if not re.fullmatch(r"[svc]\d+", n)} <= allowed


def test_native_code_writes_the_paper_disturbance_after_the_expressions():
    import ctypes

    from ftclab.sim.exprgen import native, n_outputs

    prog = compile_expressions([PAPER_1, "-0.2*u2"], 2)
    fn = native(prog, with_paper_eq40=True).ctypes
    ptr = ctypes.POINTER(ctypes.c_double)
    assert n_outputs(prog, True) == 4  # the two expressions, then (40) on joints 1 and 2
    stack = np.empty(prog.stack_size)
    samples = _samples(2, 50, seed=11)
    interp = _eval_batch(prog.code, prog.consts, prog.starts, samples, stack)
    for k, row in enumerate(np.ascontiguousarray(samples)):
        out = np.full(4, 12345.0)
        fn(row.ctypes.data_as(ptr), prog.consts.ctypes.data_as(ptr), out.ctypes.data_as(ptr))
        _, q1, q2, w1, w2, _, _ = row.tolist()
        # (40) as the paper writes it, in Python floats (the same IEEE operations as the kernel's branch):
        # bit-identical, so a run's signals do not depend on which of the two evaluates it
        assert out[2] == 0.5 * w1 + math.sin(3.0 * q1) + 0.3 * math.sin(w1)
        assert out[3] == 1.3 * w2 + 1.1 * math.sin(2.0 * q2) + 0.8 * math.sin(w2)
        assert _same_bits(out[:2], interp[k])  # the expressions are unchanged by it
    with pytest.raises(ValueError, match="2 joints"):
        native(compile_expressions(["q1"], 3), with_paper_eq40=True)


def test_native_code_compiles_where_the_cache_cannot_be_written(tmp_path, monkeypatch):
    import numba

    from ftclab.sim import exprgen

    blocked = tmp_path / "a-file"  # a cache "directory" that is a file: no folder can be made in it
    blocked.write_text("")
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(blocked))
    monkeypatch.setattr(exprgen, "_loaded", {})
    prog = compile_expressions(["q1 * 7 - qd2"], 2)
    got = _native_eval(prog, np.array([[0.0, 2.0, 0.0, 0.0, 1.5, 0.0, 0.0]]))
    assert got[0, 0] == 12.5
