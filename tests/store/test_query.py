"""The query language's hardening (issue 24, items 3-5): every input ends in bounded time with an answer
or one QueryError line; Unicode keys work; nesting is bounded; quoted key segments (``metrics."fast-1"``).

The answers are checked against the runs' metrics.json read here; the bound on work is a step counter
(a trace function counting the lines the query module executes), not a clock.
"""

from __future__ import annotations

import json
import random
import sys
from pathlib import Path
from typing import Any

import pytest

from ftclab.cli.root import main
from ftclab.store import query as q
from helpers import minimal_toml, run_cli, single_error

ROOT = Path(__file__).resolve().parents[2]
# two controller labels a bare key cannot spell in the old language: a non-ASCII letter and a '-'
LABELS = ("métrique", "fast-1")
SCENARIO = minimal_toml(name="labels", sim={"duration": 0.2},
                        controllers={LABELS[0]: {"type": "inftsmc"}, LABELS[1]: {"type": "ntsmc"}})


def cli(capsys: pytest.CaptureFixture[str], *args: Any) -> tuple[int, str, list[str]]:
    code, out, err = run_cli(capsys, *args)
    return code, out, err.strip().splitlines()


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A runs directory with one run of the two labels."""
    d = tmp_path_factory.mktemp("query")
    (d / "labels.toml").write_text(SCENARIO, encoding="utf-8")
    runs = d / "runs"
    assert main(["run", str(d / "labels.toml"), "--runs-dir", str(runs), "-q", "--json"]) == 0
    return runs


def tree(d: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(d)): (None if p.is_dir() else p.read_bytes()) for p in sorted(d.rglob("*"))
            if not p.name.startswith(".index")}  # the index (a cache) and its lock, which a query may write


def rmse_late(runs: Path, label: str) -> float:
    (run,) = [p for p in runs.iterdir() if p.is_dir() and not p.name.startswith(".")]
    return json.loads((run / "metrics.json").read_text(encoding="utf-8"))[label]["overall"]["rmse_late"]


# ----------------------------------------------------------------------------- item 3: Unicode keys


def test_a_non_ascii_key_is_answered_not_looped_on(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Was an endless loop (15.6 GB in 10 min): 'é' is a letter, but the key scanner took none of it."""
    before = tree(store)
    code, _, err = cli(capsys, "runs", "--where", "métrique.x > 1", "--runs-dir", store)
    single_error(code, err, "--where", "at column 1", "unknown key 'métrique.x'")
    # a label in Unicode letters (the scenario allows any letter) is a key like any other
    value = rmse_late(store, "métrique")
    for op, found in (("<", 1), (">=", 0)):  # the run's own value bounds it from both sides
        code, out, err = cli(capsys, "runs", "--where", f"metrics.métrique.rmse_late {op} {value!r}", "--json",
                             "--runs-dir", store)
        assert code == 0, err
        assert len(json.loads(out)) == (0 if op == "<" else 1)
    assert tree(store) == before


# ----------------------------------------------------------------------------- item 5: quoted segments


def test_a_label_with_a_dash_is_queried_with_a_quoted_segment(store: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    value = rmse_late(store, "fast-1")
    for key in ('metrics."fast-1".rmse_late', "metrics.'fast-1'.rmse_late"):
        code, out, err = cli(capsys, "runs", "--where", f"{key} == {value!r}", "--json", "--runs-dir", store)
        assert code == 0, err
        assert len(json.loads(out)) == 1
        code, out, err = cli(capsys, "runs", "--where", f"{key} != {value!r}", "--json", "--runs-dir", store)
        assert code == 0 and json.loads(out) == [], err
    code, out, err = cli(capsys, "runs", "--sort", 'metrics."fast-1".rmse_late:desc', "--columns",
                         'id, metrics."fast-1".rmse_late', "--json", "--runs-dir", store)
    assert code == 0, err
    assert json.loads(out)[0]["columns"]["metrics.fast-1.rmse_late"] == value
    # unquoted: one line saying how to write it (was "'-1.rmse_late' is not a number")
    code, _, err = cli(capsys, "runs", "--where", "metrics.fast-1.rmse_late < 1", "--runs-dir", store)
    single_error(code, err, "--where", "at column 13", "'-' in a key", '"fast-1"')


def test_a_quoted_segment_is_one_name() -> None:
    assert q.parse('scenario."sim".duration > 1').key == "scenario.sim.duration"
    for text, col in (('metrics."".rmse < 1', 9), ('metrics."a.b".rmse < 1', 9), ('metrics."x', 9)):
        with pytest.raises(q.QueryError, match=f"at column {col}:"):
            q.parse(text)


# ----------------------------------------------------------------------------- item 4: depth


@pytest.mark.parametrize("shape", ["parentheses", "not"])
def test_deep_nesting_is_one_line(store: Path, capsys: pytest.CaptureFixture[str], shape: str) -> None:
    """Was RecursionError, exit 1. 1,500 parentheses and 5,000 'not' are the issue's sizes."""
    deep = "(" * 1500 + "status == 'complete'" + ")" * 1500 if shape == "parentheses" else \
        "not " * 5000 + "status == 'complete'"
    code, _, err = cli(capsys, "runs", "--where", deep, "--runs-dir", store)
    # the 33rd level is refused: its column is 33 for '(' and 1 + 32 × len("not ") for 'not'
    single_error(code, err, "--where", f"at column {33 if shape == 'parentheses' else 129}",
                 f"deeper than {q.MAX_DEPTH} levels")
    # MAX_DEPTH levels are read (an even number of 'not' keeps the answer: the one complete run)
    ok = "(" * q.MAX_DEPTH + "status == 'complete'" + ")" * q.MAX_DEPTH if shape == "parentheses" else \
        "not " * q.MAX_DEPTH + "status == 'complete'"
    code, out, err = cli(capsys, "runs", "--where", ok, "--json", "--runs-dir", store)
    assert code == 0 and len(json.loads(out)) == 1, err


def test_a_query_longer_than_an_argument_can_be_is_refused() -> None:
    with pytest.raises(q.QueryError, match="more than the 131072"):
        q.parse("status == 'x' or " * 10000 + "status == 'y'")


# ----------------------------------------------------------------------------- the fuzz


class _OverBudget(Exception):
    pass


def _bounded(fn: Any, budget: int) -> Any:
    """``fn()`` while counting the lines the query module runs; _OverBudget past ``budget`` (an endless
    loop ends here instead of filling the memory)."""
    steps = 0
    here = q.__file__

    def local(frame: Any, event: str, arg: Any) -> Any:
        nonlocal steps
        if event == "line":
            steps += 1
            if steps > budget:
                raise _OverBudget(steps)
        return local

    def calls(frame: Any, event: str, arg: Any) -> Any:
        return local if frame.f_code.co_filename == here else None

    old = sys.gettrace()
    sys.settrace(calls)
    try:
        return fn()
    finally:
        sys.settrace(old)


FRAGMENTS = ["metrics", "scenario", "inftsmc", "rmse_late", "status", "tags", "sim", "mode", ".", "..", "(", ")",
             "[", "]", ",", " ", "  ", "\t", "and", "or", "not", "in", "has", "true", "false", "null", "==", "!=",
             "<", "<=", ">", ">=", "=", "!", ":", "desc", '"', "'", "\\", '\\"', "1", "0", "-2.5", "1e-3", "1e999",
             "nan", "+", "-", "_", "0x1f", "1_000", "é", "métrique", "ß", "²", "٣", "\u0301", "\u00a0", "\u2028",
             "\x00", "\udcff", "𝔵", "中", "fast-1", '"fast-1"', "'a.b'", '""']
VALID = ['metrics.inftsmc.rmse_late < 1e-3 and scenario.sim.mode == "continuous"', 'tags has "paper"',
         'not (status in ["complete", "modified"]) or wall >= 2', 'metrics."fast-1".rmse.0 != null']


def _inputs(rng: random.Random, n: int) -> list[str]:
    out = []
    for k in range(n):
        kind = k % 3
        if kind == 0:  # fragments of the language, in any order
            out.append("".join(rng.choice(FRAGMENTS) for _ in range(rng.randint(1, 16))))
        elif kind == 1:  # any characters: ASCII, Latin-1, the BMP, astral planes (surrogates included)
            hi = rng.choice([0x7F, 0xFF, 0xFFFF, 0x10FFFF])
            out.append("".join(chr(rng.randint(0, hi)) for _ in range(rng.randint(1, 24))))
        else:  # a valid query with a few characters replaced, inserted or removed
            s = list(rng.choice(VALID))
            for _ in range(rng.randint(1, 4)):
                i = rng.randrange(len(s) + 1)
                what = rng.random()
                c = rng.choice(FRAGMENTS)
                if what < 0.4 and i < len(s):
                    s[i] = c
                elif what < 0.8:
                    s.insert(i, c)
                elif s:
                    del s[min(i, len(s) - 1)]
            out.append("".join(s))
    return out


def test_fuzzed_queries_end_with_an_answer_or_a_query_error() -> None:
    """2,000 seeded inputs through the tokenizer, the parser, the key check, both evaluators, --sort and
    --columns: each returns or raises QueryError (nothing else), within a budget of lines linear in its
    length, with at most one token per character."""
    rng = random.Random(24)  # the number: any fixed seed makes the run the same every time
    known = q.KnownKeys(frozenset({"scenario.sim.mode", "scenario.sim.duration"}), frozenset({"inftsmc", "fast-1"}),
                        ("status", "rmse", "rmse_late"), 1)
    values = {"status": "complete", "tags": ["paper"], "wall": 2.5, "scenario.sim.mode": "continuous",
              "metrics.inftsmc.rmse_late": 1e-4}
    inputs = _inputs(rng, 2000)
    answered = 0
    for text in inputs:
        # 400 lines per character: the tokenizer runs ~10 per character, the parser and the checks a few
        # dozen per token; 2,000 more for the fixed costs. An endless loop passes any such bound.
        budget = 2000 + 400 * len(text)

        def work() -> bool:
            toks = q.tokenize(text)
            assert len(toks) <= len(text) + 1, (text, toks)
            tree = q.parse(text)
            q.check(tree, known)
            assert q.compile_tree(tree)(values.get) == q.evaluate(tree, values.get), text
            return True

        for fn in (work, lambda: q.parse_sort(text, known), lambda: q.parse_columns(text, known)):
            try:
                _bounded(fn, budget)
                answered += fn is work
            except q.QueryError as err:
                assert len(str(err).splitlines()) == 1, (text, str(err))
            except _OverBudget:
                pytest.fail(f"no end in sight for {text!r}")
    assert answered > 20, "the inputs must reach the evaluators too"
