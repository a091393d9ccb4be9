"""Bounded input: a regular file read without blocking and within a size, TOML parsed within limits.

Standard library only (no pydantic): the scenario loader (:mod:`ftclab.sim.scenario`) and the run
reader (:mod:`ftclab.store.reader`) both read through it, and ``ftclab show`` stays light. Errors are
the small exceptions below (an OSError passes through); each caller turns them into its own
one-line error naming the file.
"""

from __future__ import annotations

import os
import re
import stat
import sys
import tomllib
from pathlib import Path
from typing import Any

MAX_FILE_BYTES = 1 << 20
"""Most bytes read from a scenario or sweep file (a scenario of the paper is about 2 kB)."""
MAX_DEPTH = 32
"""Most levels a TOML text nests: every value is at most 32 keys and indices deep (a ``--set`` key of at
most 32 parts reaches it); a scenario needs 4. tomllib recurses per bracket and a dotted key costs it
parts² memory, so brackets and key parts are counted before it parses, the rest after."""

FILE_TYPES = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


class Refused(Exception):
    """A file or text not read: :attr:`reason` is the end of a one-line error."""

    reason = "refused"


class NotRegular(Refused):
    """Not a regular file; ``what`` is "a FIFO", "a directory", ... ("a special file" otherwise)."""

    def __init__(self, what: str) -> None:
        super().__init__(what)
        self.what = what
        self.reason = f"not a regular file ({what})"


class TooLarge(Refused):
    def __init__(self, size: int, limit: int, at_least: bool = False) -> None:
        super().__init__(size)
        self.size, self.limit, self.at_least = size, limit, at_least
        self.reason = f"is larger than {limit} bytes ({'at least ' if at_least else ''}{size} bytes)"


class TomlLimit(Refused):
    """A TOML text beyond a limit of the reader; ``line`` where found (None if unknown)."""

    def __init__(self, line: int | None, why: str) -> None:
        super().__init__(why)
        self.line, self.why = line, why
        self.reason = f"line {line}: {why}" if line is not None else why


def file_type(mode: int) -> str | None:
    """What a file of this mode is ("a FIFO", ...), None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    return next((what for test, what in FILE_TYPES if test(mode)), "a special file")


def open_regular(path: str | os.PathLike[str]) -> int:
    """A read-only descriptor of a regular file, opened without blocking.

    Stat first, so a FIFO, a device or a socket is refused unopened (opening a FIFO with no writer
    blocks, reading /dev/zero never ends); O_NONBLOCK and a second stat on the open descriptor cover
    a file swapped in between. Raises NotRegular; an OSError passes through.
    """
    what = file_type(os.stat(path).st_mode)
    if what is not None:
        raise NotRegular(what)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | getattr(os, "O_NOCTTY", 0))
    try:
        what = file_type(os.fstat(fd).st_mode)
        if what is not None:
            raise NotRegular(what)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_regular(path: str | os.PathLike[str], limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (:func:`open_regular`).

    Raises NotRegular, TooLarge; an OSError (FileNotFoundError, ...) passes through.
    """
    fd = open_regular(path)
    try:
        size = os.fstat(fd).st_size
        if size > limit:
            raise TooLarge(size, limit)
        chunks: list[bytes] = []
        total = 0
        while True:  # each pass reads ≥ 1 byte of at most limit + 1
            chunk = os.read(fd, limit + 1 - total)
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:  # the file grew after the stat
                raise TooLarge(total, limit, at_least=True)
    finally:
        os.close(fd)
    return b"".join(chunks)


# Outside strings and comments, the characters that open or close a level or end a key. Every string
# pattern also matches an unterminated string (to the end of its line or of the text): no pattern
# fails after scanning far, so the scan is linear on any input (tomllib reports the syntax error).
_STRINGS = (
    r'"""(?:\\.|[^\\]|\\\Z)*?(?:"""(?!")|\Z)'  # multi-line basic string (up to two quotes before the end)
    r"|'''.*?(?:'''(?!')|\Z)"  # multi-line literal string
    r'|"(?:\\.|[^"\\\n])*"?'  # basic string
    r"|'[^'\n]*'?"  # literal string
    r"|#[^\n]*"  # comment
)
_TOML_TOKEN = re.compile(_STRINGS + r"|[\[\]{}=,\n.]", re.S)
_TOML_DIGITS = re.compile(_STRINGS + r"|[0-9][0-9_]*", re.S)


def toml_limit_error(text: str) -> tuple[int, str] | None:
    """Where (line) and why ``text`` nests too deeply for tomllib (brackets, a dotted key's parts), or None.

    A linear scan before parsing: tomllib recurses once per bracket and a dotted key of n parts
    costs it n² memory. Dots are counted between separators (``=``, ``,``, brackets, newlines):
    there a value holds at most one (``1.5``), a key one less than its parts.
    """
    depth = 0
    dots = 0
    for m in _TOML_TOKEN.finditer(text):
        c = m.group()
        if c == ".":
            dots += 1
            if dots >= MAX_DEPTH:
                return line_of(text, m.start()), f"a dotted key of more than {MAX_DEPTH} parts"
            continue
        if c in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                return line_of(text, m.start()), f"nests more than {MAX_DEPTH} levels deep"
        elif c in "]}":
            depth -= 1
        elif c not in "=,\n":
            continue  # a string or a comment
        dots = 0
    return None


def line_of(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def data_too_deep(data: Any) -> bool:
    """Whether a value of parsed TOML is more than MAX_DEPTH keys and indices deep."""
    todo: list[tuple[Any, int]] = [(data, 0)]
    while todo:  # iterative: the data may be deeper than the recursion limit allows
        node, depth = todo.pop()
        if depth > MAX_DEPTH:
            return True
        if isinstance(node, dict):
            todo += [(v, depth + 1) for v in node.values()]
        elif isinstance(node, list):
            todo += [(v, depth + 1) for v in node]
    return False


def _huge_int_line(text: str, limit: int) -> int | None:
    """The line of the first integer outside strings and comments of more than ``limit`` digits."""
    for m in _TOML_DIGITS.finditer(text):
        s = m.group()
        if s[0].isdigit() and len(s) - s.count("_") > limit:
            return line_of(text, m.start())
    return None


def loads(text: str) -> dict[str, Any]:
    """tomllib.loads within the limits: TomlLimit for text beyond them (too deep, an integer of
    more digits than Python converts); a TOMLDecodeError (a syntax error) passes through."""
    found = toml_limit_error(text)
    if found is not None:
        raise TomlLimit(*found)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        raise
    except RecursionError:  # the scan should have caught it; never let one escape
        raise TomlLimit(None, "nests too deeply for the TOML reader") from None
    except ValueError as err:  # int(): "Exceeds the limit (4300 digits) for integer string conversion"
        limit = sys.get_int_max_str_digits()
        if "integer string conversion" not in str(err) or not limit:
            raise TomlLimit(None, f"cannot be read as TOML: {err}") from None
        raise TomlLimit(_huge_int_line(text, limit), f"an integer of more than {limit} digits") from None


def read_toml_file(path: str | Path, limit: int = MAX_FILE_BYTES) -> dict[str, Any]:
    """A TOML file read by :func:`read_regular` and parsed by :func:`loads`, at most MAX_DEPTH deep.

    Raises Refused (NotRegular, TooLarge, TomlLimit), UnicodeDecodeError, tomllib.TOMLDecodeError;
    an OSError passes through.
    """
    data = loads(read_regular(path, limit).decode("utf-8"))
    if data_too_deep(data):
        raise TomlLimit(None, f"nests more than {MAX_DEPTH} levels deep (tables, arrays and dotted keys)")
    return data
