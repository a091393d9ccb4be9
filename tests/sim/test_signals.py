"""One signal table: every logged signal is declared once (ftclab.sim.signals, or beside its law) and the
rest of ftclab takes its name from there.

The scan parses every module of src/ftclab (not imported) and counts the files in which a signal's name
is a string literal in code; docstrings, comments and the literal text of f-strings do not count. The
on-disk layout is pinned against the field numbers of files already written, so the table cannot
reorder what the logger writes.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from ftclab.errors import PluginError
from ftclab.sim import engine, kernel
from ftclab.sim import signals as sg
from ftclab.sim.law import Param, Signal, make_spec
from ftclab.sim.registry import builtins
from ftclab.store import mcaplog

PKG = Path(__file__).resolve().parents[2] / "src" / "ftclab"

#: At most this many files may spell a signal's name: its declaration, and one consumer that cannot
#: take it from the table without touching code another change owns (engine._views: q_meas, q_dot_meas).
MAX_FILES = 2

#: Files where a signal's one-letter name is a literal of another vocabulary, not the signal.
OTHER_MEANING: dict[str, dict[str, str]] = {
    "t": {
        "sim/law.py": "BASE_ARGS: the law function's argument t (a public API, users' plugins take it)",
        "sim/lawgen.py": "the same argument names, in the law's native wrapper",
        "sim/expr.py": "the formula variable t of fault and disturbance expressions",
        "store/query.py": "the escape \\t of the --where language's strings",
        "sim/metrics.py": "the time of a position-limit event, a field of metrics.json",
        "cli/common.py": "prints that event's time",
        "studies/paper/theory_cases.py": "the time of V2's peak in the theory's numbers (report.json)",
    },
    "q": {
        "sim/law.py": "BASE_ARGS: the law function's argument q",
        "sim/lawgen.py": "the same argument names, in the law's native wrapper",
        "sim/expr.py": "the formula variables q1, q2, ... of expressions",
    },
    "u": {
        "sim/law.py": "BASE_ARGS: the law function's argument u",
        "sim/lawgen.py": "the same argument names, in the law's native wrapper",
        "sim/expr.py": "the formula variables u1, u2, ... of expressions",
    },
    "e": {"sim/expr.py": "the constant e = 2.718... of expressions"},
}

#: Law signals a literal scan cannot judge: "s" is also the unit second and "w" a file mode, in many files.
#: Their laws declare them once (ftclab.sim.controllers.supertwisting SURFACE, INTEGRAL) like the others.
UNSCANNABLE = {"s", "w"}


def literal_files(root: Path, names: set[str]) -> dict[str, set[str]]:
    """name -> the files under ``root`` (relative paths) in which it is a string literal in code."""
    found: dict[str, set[str]] = {name: set() for name in names}
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        text_parts = set()  # the literal text of f-strings, and docstrings: prose, not names
        for node in ast.walk(tree):
            if isinstance(node, ast.JoinedStr):
                text_parts.update(id(v) for v in node.values if isinstance(v, ast.Constant))
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
                first = node.body[0]
                if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                    text_parts.add(id(first.value))
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in found
                    and id(node) not in text_parts):
                found[node.value].add(path.relative_to(root).as_posix())
    return found


def declared_names() -> set[str]:
    """Every signal ftclab declares: the table's and the built-in laws' own."""
    names = {s.name for s in (*sg.CORE, *sg.STEP_LAW)}
    for spec in builtins().values():
        names.update(spec.signal_names)
    return names


def test_the_scan_sees_names_in_code_and_not_in_prose(tmp_path: Path) -> None:
    # the scan itself, on a module written for it: a subscript, a tuple and an f-string's expression
    # count; a docstring, a comment and an f-string's text or format spec do not
    (tmp_path / "a.py").write_text('"""rho_hat"""\nx = d["rho_hat"]\ny = ("tau", 1)  # "e"\n'
                                   'z = f"{v:.{p}e} rho_hat {d[\'theta1\']}"\n', encoding="utf-8")
    (tmp_path / "b.py").write_text("def f():\n    'tau'\n    return 1\n", encoding="utf-8")
    found = literal_files(tmp_path, {"rho_hat", "tau", "e", "theta1"})
    assert found == {"rho_hat": {"a.py"}, "tau": {"a.py"}, "e": set(), "theta1": {"a.py"}}


def test_a_signal_name_is_a_literal_in_at_most_two_files() -> None:
    names = declared_names() - UNSCANNABLE
    found = literal_files(PKG, names)
    too_many = {}
    for name, files in found.items():
        files = files - set(OTHER_MEANING.get(name, {}))
        if len(files) > MAX_FILES:
            too_many[name] = sorted(files)
    assert not too_many, f"signal names spelled in more than {MAX_FILES} files (take them from ftclab.sim.signals): " \
                         f"{too_many}"
    for name, files in OTHER_MEANING.items():  # an exemption that no longer applies goes too
        stale = sorted(set(files) - found[name])
        assert not stale, f"{name}: {stale} no longer spell it: drop the exemption"


def test_the_table_keeps_the_layout_of_files_already_written() -> None:
    # The kernel's rows and ftclab.Step's fields 2..13 as every existing signals.mcap has them (docs/mcap.md);
    # a change here would change every logged digest and break old logs.
    assert kernel.SIGNAL_NAMES == ("q", "q_dot", "q_ref", "q_dot_ref", "e", "e_dot", "u", "tau", "tau_energy")
    assert (kernel.Q, kernel.E, kernel.U, kernel.TAU_ENERGY, kernel.N_SIGNALS) == (0, 4, 6, 8, 9)
    assert mcaplog.SIGNALS == ("q", "q_dot", "q_ref", "q_dot_ref", "e", "e_dot", "theta1", "theta2", "lambda_hat",
                               "rho_hat", "u", "tau")
    assert (mcaplog.TIME, mcaplog.FAULTS) == ("t", "faults_active")  # fields 1 and 14
    assert engine.READING == ("q_meas", "q_dot_meas")
    assert engine.ALWAYS == kernel.SIGNAL_NAMES
    # the table's log order is the engine's: state and error, reading, (law), torques
    core = [s.name for s in sg.CORE]
    assert core == ["t", *engine.ALWAYS[:6], *engine.READING, *engine.ALWAYS[6:], "faults_active"]


def test_every_declared_signal_has_a_unit_a_meaning_and_one_record() -> None:
    for s in sg.CORE + sg.STEP_LAW:
        assert s.meaning and s.shape, s.name
        assert s.unit or s is sg.FAULTS_ACTIVE, s.name  # flags have no unit
    for spec in builtins().values():
        assert tuple(r.name for r in spec.signal_records) == spec.signal_names, spec.name
        for r in spec.signal_records:
            assert r.unit and r.meaning, f"{spec.name}.{r.name}: declare it with a Signal (unit, meaning)"
    # the same name means the same thing in every law that logs it
    seen: dict[str, Signal] = {}
    for spec in builtins().values():
        for r in spec.signal_records:
            assert seen.setdefault(r.name, r) == r, r.name


def _law(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out):  # a plugin-style law with its own signals
    pass


def _stateful(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
    pass


def test_a_law_declares_signals_by_plain_name_or_by_signal_record() -> None:
    k_hat = Signal("k_hat", "n", "N m", "an adapted gain")
    spec = make_spec("plain_and_record", _law, params={"k": Param(1.0)}, state_size="n", doc="",
                     signals={"s": "n", k_hat: 1}, state_signals={"z_part": (0, "n")}, backup=False, work=0,
                     initial_state=None, state_bounds=None, constants=None, checks=())
    assert spec.signals == (("s", "n"), ("k_hat", 1))  # keyed by name for the kernel, as before
    assert spec.state_signals == (("z_part", 0, "n"),)
    assert spec.signal_names == ("s", "k_hat", "z_part")
    rec = dict((r.name, r) for r in spec.signal_records)
    assert rec["k_hat"] is k_hat
    assert (rec["s"].unit, rec["s"].shape, rec["z_part"].shape) == ("", "n", "n")  # a plain name: no unit known


@pytest.mark.parametrize("signal", [sg.TAU, Signal("Bad", "n", "", "")])
def test_a_signal_record_obeys_the_name_rules(signal: Signal) -> None:
    with pytest.raises(PluginError, match="signal name"):
        make_spec("bad_signal", _stateful, params={}, state_size="n", doc="", signals={},
                  state_signals={signal: (0, "n")}, backup=False, work=0, initial_state=None, state_bounds=None,
                  constants=None, checks=())
