"""The query language of ``ftclab runs --where``, ``--sort`` and ``--columns`` (and ``rm --where``).

A hand-written tokenizer and recursive-descent parser (nothing is evaluated as Python)::

    expr    := or
    or      := and ("or" and)*
    and     := not ("and" not)*
    not     := "not" not | "(" expr ")" | test
    test    := KEY op value | KEY ["not"] "in" list | KEY "has" value
    op      := "==" | "!=" | "<" | "<=" | ">" | ">="
    value   := NUMBER | STRING | true | false | null | list
    list    := "[" [value ("," value)*] "]"

Strings are quoted with ``"`` or ``'`` (backslash escapes ``\\" \\' \\\\ \\n \\t``). A key is a dotted
name: ``scenario.<key>`` (the resolved scenario, e.g. ``scenario.controllers.inftsmc.zeta``),
``metrics.<controller>.<metric>[.<joint>]`` (the names of :data:`ftclab.sim.metrics.METRICS`), or one
of :data:`TOP_KEYS`. Light: the standard library only (``ftclab runs`` starts fast). The keys and their meaning are documented in ``docs/runs.md``.

Semantics: a run without the key (or with null) fails every comparison but ``!=`` (``a != b`` is
``not (a == b)``) and ``== null``; numbers compare as numbers, strings as strings (ISO times sort as
times), a number and a string are never equal nor ordered; ``has`` is membership in a list (tags,
overrides, controllers) or a substring of a string (note).

Errors are one line pointing at the column (1-based) of the option's text: ``QueryError``.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from ftclab.errors import FtclabError

#: The keys that are not under ``scenario.`` or ``metrics.``: what each means is in docs/runs.md.
TOP_KEYS: dict[str, str] = {
    "id": "the run id",
    "name": "the run's name (annotations.toml)",
    "tags": "the run's tags, a list (annotations.toml)",
    "note": "the run's note (annotations.toml)",
    "status": "complete, interrupted, damaged, modified or unreadable",
    "started": "the start time, ISO 8601 local time (compare with a string: \"2026-12-01\")",
    "campaign": "the campaign id of a campaign's run, else null",
    "overrides": "the --set assignments the run was made with, a list of \"key=value\" strings",
    "controllers": "the controller labels, a list",
    "wall": "the run's wall time, s",
}

COMPARISONS = ("==", "!=", "<=", ">=", "<", ">")


class QueryError(FtclabError):
    """A malformed ``--where``/``--sort``/``--columns`` text or an unknown key; says the column."""


# ----------------------------------------------------------------------------- tokens


@dataclass(frozen=True)
class Token:
    kind: str  # "key" | "num" | "str" | "op" | "word" | "(" | ")" | "[" | "]" | "," | "end"
    value: Any
    col: int  # 1-based column of its first character


_WORDS = {"and", "or", "not", "in", "has", "true", "false", "null"}

MAX_CHARS = 131072
"""The longest text of a --where, --sort or --columns: the longest single argument Linux passes to a
program (MAX_ARG_STRLEN), so no command line is refused; it bounds what the Python API is given."""
MAX_DEPTH = 32
"""How deep parentheses and ``not`` nest, like the nesting of a scenario file: a query is read by
recursion, and a thousand levels would end in Python's RecursionError."""


def _bare(c: str) -> bool:
    """A character of a bare key segment: a letter or digit (Unicode, as str.isalnum: a controller
    label may be ``métrique``) or ``_``."""
    return c == "_" or c.isalnum()


def _key(text: str, i: int, option: str) -> tuple[str, int]:
    """The key starting at ``text[i]`` and the index after it: segments joined by ``.``, each bare
    (:func:`_bare`) or, after the first, quoted (``metrics."fast-1".rmse_late``, any character but
    ``.``; the backslash escapes of strings). QueryError at the column of what fits no key."""
    parts: list[str] = []
    n = len(text)
    while True:
        seg_start = i
        if parts and i < n and text[i] in "\"'":
            seg, i = _string(text, i, option)
            if not seg or "." in seg:
                raise QueryError(f"{option}: at column {seg_start + 1}: a quoted key segment holds one name, "
                                 f"not {'nothing' if not seg else repr(seg)} (no '.' in it)")
        elif i < n and _bare(text[i]):
            j = i
            while j < n and _bare(text[j]):
                j += 1
            seg, i = text[i:j], j
        else:
            found = "the end" if i >= n else repr(text[i])
            raise QueryError(f"{option}: at column {i + 1}: expected a key segment after '.', found {found}")
        parts.append(seg)
        if i < n and text[i] == "-" and i + 1 < n and _bare(text[i + 1]):
            j = i
            while j < n and (_bare(text[j]) or text[j] == "-"):
                j += 1
            raise QueryError(f"{option}: at column {i + 1}: '-' in a key: quote that segment, "
                             f'"{text[seg_start:j]}" (e.g. metrics."fast-1".rmse_late)')
        if i < n and text[i] == ".":
            i += 1
            continue
        return ".".join(parts), i


def _bounded(text: str, option: str) -> None:
    if len(text) > MAX_CHARS:
        raise QueryError(f"{option}: {len(text)} characters, more than the {MAX_CHARS} a query may have")


def tokenize(text: str, option: str = "--where") -> list[Token]:
    """The tokens of ``text``; QueryError at the column of the first character that fits none.

    Every token takes at least one character, so there are at most ``len(text) + 1`` of them."""
    _bounded(text, option)
    out: list[Token] = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        col = i + 1
        if c.isspace():
            i += 1
        elif c in "()[],":
            out.append(Token(c, c, col))
            i += 1
        elif text.startswith(("==", "!=", "<=", ">="), i):
            out.append(Token("op", text[i:i + 2], col))
            i += 2
        elif c in "<>":
            out.append(Token("op", c, col))
            i += 1
        elif c == "=":
            raise QueryError(f"{option}: at column {col}: '=' is not an operator (did you mean '=='?)")
        elif c in "\"'":
            s, i = _string(text, i, option)
            out.append(Token("str", s, col))
        elif c in _DIGITS or (c in "+-." and i + 1 < n and (text[i + 1] in _DIGITS or text[i + 1] == ".")):
            j = i + 1
            while j < n and ((text[j].isascii() and text[j].isalnum()) or text[j] in ".+-_") and not (
                    text[j] in "+-" and text[j - 1] not in "eE"):
                j += 1
            word = text[i:j]
            try:
                num: Any = int(word.replace("_", "")) if word.lstrip("+-").replace("_", "").isdigit() else float(word)
            except ValueError:
                raise QueryError(f"{option}: at column {col}: {word!r} is not a number") from None
            if isinstance(num, float) and not math.isfinite(num):
                raise QueryError(f"{option}: at column {col}: {word!r} is not a finite number")
            out.append(Token("num", num, col))
            i = j
        elif c.isalpha() or c == "_":
            word, i = _key(text, i, option)
            out.append(Token("word", word, col) if word in _WORDS else Token("key", word, col))
        else:
            raise QueryError(f"{option}: at column {col}: unexpected character {c!r}")
    out.append(Token("end", None, n + 1))
    return out


_DIGITS = "0123456789"  # ASCII: str.isdigit() holds for '²' and '٣', which int() and float() refuse or read


def _string(text: str, i: int, option: str) -> tuple[str, int]:
    quote = text[i]
    j = i + 1
    buf: list[str] = []
    escapes = {"n": "\n", "t": "\t", "\\": "\\", '"': '"', "'": "'"}
    while j < len(text):
        c = text[j]
        if c == "\\" and j + 1 < len(text):
            nxt = text[j + 1]
            if nxt not in escapes:
                raise QueryError(f"{option}: at column {j + 1}: unknown escape '\\{nxt}' in a string")
            buf.append(escapes[nxt])
            j += 2
        elif c == quote:
            return "".join(buf), j + 1
        else:
            buf.append(c)
            j += 1
    raise QueryError(f"{option}: at column {i + 1}: the string is not closed (a {quote} is missing)")


# ----------------------------------------------------------------------------- the tree


@dataclass(frozen=True)
class Test:
    """``key op value``; op one of COMPARISONS, "in", "not in", "has"."""

    key: str
    op: str
    value: Any
    col: int  # the key's column


@dataclass(frozen=True)
class Not:
    arg: Any


@dataclass(frozen=True)
class BoolOp:
    op: str  # "and" | "or"
    args: tuple[Any, ...]


class _Parser:
    def __init__(self, text: str, option: str) -> None:
        self.toks = tokenize(text, option)
        self.i = 0
        self.option = option
        self.depth = 0  # of parentheses and 'not' around the current position (at most MAX_DEPTH)

    def peek(self) -> Token:
        return self.toks[self.i]

    def take(self) -> Token:
        t = self.toks[self.i]
        self.i += 1
        return t

    def fail(self, t: Token, what: str) -> QueryError:
        got = "the end" if t.kind == "end" else repr(str(t.value) if t.kind != "str" else t.value)
        return QueryError(f"{self.option}: at column {t.col}: expected {what}, found {got}")

    def is_word(self, w: str) -> bool:
        t = self.peek()
        return t.kind == "word" and t.value == w

    def parse(self) -> Any:
        if self.peek().kind == "end":
            raise QueryError(f"{self.option}: the expression is empty")
        node = self.or_()
        t = self.peek()
        if t.kind != "end":
            raise self.fail(t, "'and', 'or' or the end")
        return node

    def or_(self) -> Any:
        args = [self.and_()]
        while self.is_word("or"):
            self.take()
            args.append(self.and_())
        return args[0] if len(args) == 1 else BoolOp("or", tuple(args))

    def and_(self) -> Any:
        args = [self.not_()]
        while self.is_word("and"):
            self.take()
            args.append(self.not_())
        return args[0] if len(args) == 1 else BoolOp("and", tuple(args))

    def not_(self) -> Any:
        t = self.peek()
        if (t.kind == "word" and t.value == "not") or t.kind == "(":
            if self.depth >= MAX_DEPTH:
                raise QueryError(f"{self.option}: at column {t.col}: nested deeper than {MAX_DEPTH} levels "
                                 "of parentheses and 'not'")
            self.depth += 1
            try:
                return self._nested(t)
            finally:
                self.depth -= 1
        return self.test()

    def _nested(self, t: Token) -> Any:
        self.take()
        if t.kind != "(":
            return Not(self.not_())
        node = self.or_()
        close = self.peek()
        if close.kind != ")":
            raise self.fail(close, f"')' to close the '(' of column {t.col}")
        self.take()
        return node

    def test(self) -> Test:
        t = self.take()
        if t.kind != "key":
            raise self.fail(t, "a key (e.g. status, scenario.sim.mode, metrics.inftsmc.rmse_late)")
        op = self.peek()
        if op.kind == "op":
            self.take()
            return Test(t.value, op.value, self.value(), t.col)
        if op.kind == "word" and op.value in ("in", "has"):
            self.take()
            if op.value == "in":
                return Test(t.value, "in", self.list_(), t.col)
            return Test(t.value, "has", self.value(), t.col)
        if op.kind == "word" and op.value == "not":
            self.take()
            nxt = self.peek()
            if not (nxt.kind == "word" and nxt.value == "in"):
                raise self.fail(nxt, "'in' after 'not'")
            self.take()
            return Test(t.value, "not in", self.list_(), t.col)
        raise self.fail(op, f"an operator after {t.value!r} (== != < <= > >= in has)")

    def value(self) -> Any:
        t = self.peek()
        if t.kind in ("num", "str"):
            self.take()
            return t.value
        if t.kind == "word" and t.value in ("true", "false", "null"):
            self.take()
            return {"true": True, "false": False, "null": None}[t.value]
        if t.kind == "[":
            return self.list_()
        if t.kind == "key":
            raise QueryError(f"{self.option}: at column {t.col}: expected a value, found {t.value!r} "
                             f"(quote strings: \"{t.value}\")")
        raise self.fail(t, "a value (a number, a quoted string, true, false, null or a [list])")

    def list_(self) -> list[Any]:
        t = self.take()
        if t.kind != "[":
            raise self.fail(t, "a list '[...]'")
        items: list[Any] = []
        if self.peek().kind == "]":
            self.take()
            return items
        while True:
            items.append(self.value())
            sep = self.take()
            if sep.kind == "]":
                return items
            if sep.kind != ",":
                raise self.fail(sep, f"',' or ']' to close the '[' of column {t.col}")


def parse(text: str, option: str = "--where") -> Any:
    """The tree of a ``--where`` expression (QueryError when malformed)."""
    return _Parser(text, option).parse()


def tests(node: Any) -> list[Test]:
    """Every comparison of a tree, in the order written."""
    if isinstance(node, Test):
        return [node]
    if isinstance(node, Not):
        return tests(node.arg)
    return [t for a in node.args for t in tests(a)]


# ----------------------------------------------------------------------------- evaluation


def _num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def equal(a: Any, b: Any) -> bool:
    """Equality of a run's value and a literal: numbers by value, true/false only with themselves."""
    if _num(a) and _num(b):
        return a == b
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a == b
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and a == b


def _order(a: Any, b: Any, op: str) -> bool:
    if not ((_num(a) and _num(b)) or (isinstance(a, str) and isinstance(b, str))):
        return False
    if _num(a) and (a != a or b != b):  # NaN orders with nothing
        return False
    return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b}[op]


def evaluate(node: Any, get: Callable[[str], Any]) -> bool:
    """Whether a run fits the tree; ``get(key)`` gives the run's value (None when it has none)."""
    if isinstance(node, BoolOp):
        if node.op == "and":
            return all(evaluate(a, get) for a in node.args)
        return any(evaluate(a, get) for a in node.args)
    if isinstance(node, Not):
        return not evaluate(node.arg, get)
    v = get(node.key)
    op = node.op
    if op == "==":
        return v is None if node.value is None else v is not None and equal(v, node.value)
    if op == "!=":
        return not (v is None if node.value is None else v is not None and equal(v, node.value))
    if op in ("in", "not in"):
        found = v is not None and any(equal(v, x) for x in node.value)
        return found if op == "in" else not found
    if op == "has":
        if isinstance(v, list):
            return any(equal(x, node.value) for x in v)
        if isinstance(v, str) and isinstance(node.value, str):
            return node.value in v
        return False
    if v is None or node.value is None:
        return False
    return _order(v, node.value, op)


def compile_tree(node: Any) -> Callable[[Callable[[str], Any]], bool]:
    """:func:`evaluate` of one tree as a function of ``get`` (closures, no dispatch per run: what
    a query over 10,000 runs calls). Same semantics, tested against :func:`evaluate`."""
    if isinstance(node, BoolOp):
        parts = [compile_tree(a) for a in node.args]
        if node.op == "and":
            return lambda get: all(p(get) for p in parts)
        return lambda get: any(p(get) for p in parts)
    if isinstance(node, Not):
        inner = compile_tree(node.arg)
        return lambda get: not inner(get)
    return _leaf(node)


_ORDER = {"<": lambda a, b: a < b, "<=": lambda a, b: a <= b, ">": lambda a, b: a > b, ">=": lambda a, b: a >= b}
_NUMS = (int, float)  # exact types: bool (a subclass of int) is not a number here


def _leaf(node: Test) -> Callable[[Callable[[str], Any]], bool]:
    """A comparison as a closure: the common cases (a number or a string literal) specialised, with
    :func:`evaluate`'s semantics (tested against it); the others through :func:`evaluate`."""
    key, op, c = node.key, node.op, node.value
    num = type(c) in _NUMS
    if op in _ORDER and (num or type(c) is str):
        cmp = _ORDER[op]
        want = _NUMS if num else (str,)
        return lambda get: type(v := get(key)) in want and cmp(v, c)
    if op in ("==", "!=") and (num or type(c) is str):
        if num:
            def eq(get: Callable[[str], Any]) -> bool:
                v = get(key)
                return type(v) in _NUMS and v == c
        else:
            def eq(get: Callable[[str], Any]) -> bool:
                return get(key) == c
        return eq if op == "==" else (lambda get: not eq(get))
    if op == "has" and type(c) is str:
        return lambda get: type(v := get(key)) in (list, str) and c in v
    return lambda get: evaluate(node, get)


def sort_key(value: Any) -> tuple[int, Any]:
    """Orders values of mixed types: numbers, then strings, then the rest (as text); missing last."""
    if value is None or (isinstance(value, float) and value != value):
        return (3, 0)
    if _num(value):
        return (0, value)
    if isinstance(value, str):
        return (1, value)
    return (2, str(value))


# ----------------------------------------------------------------------------- keys


class KnownKeys:
    """What the runs of a store have: to refuse a key no run has, with the near ones.

    ``scenario``: every ``scenario.…`` key of the indexed runs; ``controllers``: every controller
    label; ``metrics``: the metric names (:data:`ftclab.sim.metrics.METRICS`, recorded by the index
    so that a query needs no numpy), or a function giving them, called the first time they are
    needed (an index in memory: ``ftclab runs`` on an empty store imports no numpy). An empty store
    knows no run key: nothing is refused then but names that cannot be keys.
    """

    __slots__ = ("scenario", "controllers", "_metrics", "runs")

    def __init__(self, scenario: frozenset[str], controllers: frozenset[str],
                 metrics: tuple[str, ...] | Callable[[], tuple[str, ...]], runs: int) -> None:
        self.scenario = scenario
        self.controllers = controllers
        self._metrics = metrics
        self.runs = runs

    @property
    def metrics(self) -> tuple[str, ...]:
        if callable(self._metrics):
            self._metrics = tuple(self._metrics())
        return self._metrics

    def tables(self) -> set[str]:
        out = set()
        for k in self.scenario:
            parts = k.split(".")
            out.update(".".join(parts[:i]) for i in range(2, len(parts)))
        return out


def _near(word: str, options: Iterable[str], n: int = 3) -> str:
    near = difflib.get_close_matches(word, list(options), n=n, cutoff=0.6)
    return f" (did you mean {', '.join(near)}?)" if near else ""


def check_key(key: str, col: int, known: KnownKeys, option: str = "--where") -> None:
    """QueryError (at ``col``) unless ``key`` is a key of the language that some run may have."""
    where = f"{option}: at column {col}"
    if key in TOP_KEYS:
        return
    head, _, rest = key.partition(".")
    if head == "scenario" and rest:
        if known.runs == 0 or key in known.scenario:
            return
        if key in known.tables():
            below = sorted(k[len(key) + 1:] for k in known.scenario if k.startswith(key + "."))
            shown = ", ".join(below[:8]) + (", ..." if len(below) > 8 else "")
            raise QueryError(f"{where}: {key!r} is a table, not a value; its keys: {shown}")
        raise QueryError(f"{where}: unknown key {key!r}: no run has it{_near(key, known.scenario)}")
    if head == "metrics" and rest:
        parts = rest.split(".")
        label = parts[0]
        metric = parts[1] if len(parts) > 1 else ""
        if len(parts) < 2 or len(parts) > 3 or metric not in known.metrics:
            hint = _near(metric, known.metrics) if metric else ""
            raise QueryError(f"{where}: unknown key {key!r}{hint}; a metric key is metrics.<controller>.<metric>"
                             f"[.<joint>]; known metrics: {', '.join(known.metrics)}")
        if len(parts) == 3 and not (parts[2] and all(c in _DIGITS for c in parts[2])):
            raise QueryError(f"{where}: unknown key {key!r}: a joint is a number from 0 ({key.rsplit('.', 1)[0]}.0)")
        if known.runs and label not in known.controllers:
            raise QueryError(f"{where}: unknown key {key!r}: no run has a controller {label!r}"
                             f"{_near(label, known.controllers)}; known controllers: "
                             f"{', '.join(sorted(known.controllers))}")
        return
    hint = _near(key, list(TOP_KEYS) + ["scenario.", "metrics."])
    raise QueryError(f"{where}: unknown key {key!r}{hint}; keys: {', '.join(TOP_KEYS)}, "
                     "scenario.<key>, metrics.<controller>.<metric>")


def check(node: Any, known: KnownKeys, option: str = "--where") -> None:
    """Every key of a tree checked (:func:`check_key`), and ``has`` used on what has members."""
    for t in tests(node):
        check_key(t.key, t.col, known, option)


@dataclass(frozen=True)
class SortSpec:
    key: str
    descending: bool


def _skip(text: str, i: int) -> int:
    while i < len(text) and text[i].isspace():
        i += 1
    return i


def _one_key(text: str, i: int, option: str, what: str) -> tuple[str, int]:
    """A key of ``--sort``/``--columns`` at ``text[i]`` (the syntax of --where's keys, :func:`_key`)."""
    if i >= len(text) or text[i] == ",":
        raise QueryError(f"{option}: at column {i + 1}: expected {what}")
    if not (text[i].isalpha() or text[i] == "_"):
        raise QueryError(f"{option}: at column {i + 1}: unexpected character {text[i]!r}")
    return _key(text, i, option)


def parse_sort(text: str, known: KnownKeys) -> SortSpec:
    """``KEY`` or ``KEY:desc`` / ``KEY:asc`` (QueryError at the column)."""
    _bounded(text, "--sort")
    start = _skip(text, 0)
    if start >= len(text):
        raise QueryError("--sort: at column 1: expected a key, e.g. --sort metrics.inftsmc.rmse_late:desc")
    key, i = _one_key(text, start, "--sort", "a key")
    order = ""
    if i < len(text) and text[i] == ":":
        order = text[i + 1:].strip()
        if order not in ("asc", "desc"):
            raise QueryError(f"--sort: at column {i + 2}: expected asc or desc after ':', found {order!r}")
    elif (j := _skip(text, i)) < len(text):
        raise QueryError(f"--sort: at column {j + 1}: unexpected character {text[j]!r}")
    check_key(key, start + 1, known, "--sort")
    return SortSpec(key, order == "desc")


def parse_columns(text: str, known: KnownKeys) -> list[str]:
    """``K1,K2,...`` (QueryError at the column of the first unknown key)."""
    _bounded(text, "--columns")
    out: list[str] = []
    i = 0
    while True:
        start = _skip(text, i)
        key, i = _one_key(text, start, "--columns", "a key between the commas")
        check_key(key, start + 1, known, "--columns")
        out.append(key)
        i = _skip(text, i)
        if i >= len(text):
            return out
        if text[i] != ",":
            raise QueryError(f"--columns: at column {i + 1}: unexpected character {text[i]!r}")
        i += 1


def select(rows: Sequence[Any], get: Callable[[Any, str], Any], *, where: Any = None,
           sort: SortSpec | None = None, limit: int | None = None) -> list[Any]:
    """Rows that fit ``where``, in the order asked, cut to ``limit``.

    ``rows`` come in the store's order (oldest first). Without ``sort`` they stay in it and
    ``limit`` keeps the N most recent; with ``sort``, ``limit`` keeps the first N of that order
    (runs without the key last, in either direction).
    """
    if where is not None:
        test = compile_tree(where)
        out = [r for r in rows if test(lambda k, r=r: get(r, k))]
    else:
        out = list(rows)
    if sort is not None:
        present = [r for r in out if sort_key(get(r, sort.key))[0] < 3]
        missing = [r for r in out if sort_key(get(r, sort.key))[0] == 3]
        present.sort(key=lambda r: sort_key(get(r, sort.key)), reverse=sort.descending)
        out = present + missing
        return out[:limit] if limit is not None else out
    if limit is not None:
        out = out[-limit:] if limit > 0 else []
    return out


__all__ = ["QueryError", "TOP_KEYS", "MAX_CHARS", "MAX_DEPTH", "Test", "Not", "BoolOp", "tokenize", "parse", "tests", "evaluate",
           "check", "check_key", "KnownKeys", "SortSpec", "parse_sort", "parse_columns", "select", "sort_key",
           "equal"]
