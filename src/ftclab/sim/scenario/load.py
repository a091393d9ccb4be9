"""Scenario files in and out: read (bounded, :mod:`ftclab.sim.tomlinput`), ``--set`` overrides, validate
(:func:`ftclab.sim.scenario.validate.parse_scenario`), and the resolved scenario written back as TOML.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ftclab.errors import ScenarioError
from ftclab.sim.scenario.controllers import ControllerConfig
from ftclab.sim.scenario.document import Scenario
from ftclab.sim.scenario.settings import MAX_BUFFER_BYTES, MAX_STEPS_TEXT
from ftclab.sim.scenario.validate import parse_scenario
from ftclab.sim.tomlinput import (MAX_DEPTH, MAX_FILE_BYTES, NotRegular, TomlLimit, TooLarge, data_too_deep, loads,
                                  read_regular)


INPUT_LIMITS_DOC = (
    f"Limits: a scenario or sweep file is a regular file (not a FIFO, device or directory) of at most "
    f"{MAX_FILE_BYTES >> 20} MiB whose values nest at most {MAX_DEPTH} levels deep (each is reached by at most "
    f"{MAX_DEPTH} keys and indices: tables, arrays, inline tables and the parts of dotted keys add up), and a "
    f"`--set` key has at most {MAX_DEPTH} parts; `duration / step` is at most "
    f"{MAX_STEPS_TEXT} steps, as are `control_period / step` and `log_period / step`; the buffers a run "
    f"allocates up front (the logged signals and readings of the controller running and of the one before it, "
    f"the sensor noise, the actuators' delay line, the metrics' working arrays) take at most "
    f"{MAX_BUFFER_BYTES >> 30} GiB; an encoder resolution counts every reading in at most 2^52 quanta."
)
"""The input limits, as docs/scenarios.md states them."""


def read_input(path: str | Path, kind: str = "scenario file") -> bytes:
    """The bytes of a regular file of at most MAX_FILE_BYTES, read without blocking
    (:func:`ftclab.sim.tomlinput.read_regular`); ScenarioError naming the file otherwise."""
    file = str(path)
    try:
        return read_regular(path, MAX_FILE_BYTES)
    except (FileNotFoundError, NotADirectoryError):
        raise ScenarioError("no such file", file=file) from None
    except NotRegular as err:
        raise ScenarioError(f"is {err.what}, not a {kind}", file=file) from None
    except TooLarge as err:
        got = f"{'at least ' if err.at_least else ''}{err.size} bytes"
        raise ScenarioError(f"is larger than {MAX_FILE_BYTES >> 20} MiB ({got}), the most ftclab reads from a {kind}",
                            file=file) from None
    except OSError as err:
        raise ScenarioError(f"cannot read: {err.strerror}", file=file) from None


def parse_toml(raw: bytes, file: str) -> dict[str, Any]:
    """A TOML document read by :func:`read_input`: UTF-8, within the nesting limits, valid TOML.

    Syntax errors carry line and column.
    """
    if not raw.strip():
        raise ScenarioError("the file is empty", file=file)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError("is not UTF-8 text", file=file) from None
    try:
        data = _loads(text, file, lambda line, why: f"line {line}: {why}" if line is not None else why)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"TOML syntax error: {err}", file=file) from None
    if data_too_deep(data):
        raise ScenarioError(f"nests more than {MAX_DEPTH} levels deep (tables, arrays and dotted keys)",
                            file=file)
    return data


def _loads(text: str, file: str | None, word: Callable[[int | None, str], str]) -> dict[str, Any]:
    """:func:`ftclab.sim.tomlinput.loads`; ``word(line, why)`` is the message of a limit error.

    A TOMLDecodeError passes through.
    """
    try:
        return loads(text)
    except TomlLimit as err:
        raise ScenarioError(word(err.line, err.why), file=file) from None


def read_toml(path: str | Path, kind: str = "scenario file") -> dict[str, Any]:
    """Read a TOML file (see :func:`read_input` for the limits); syntax errors carry line and column."""
    return parse_toml(read_input(path, kind), str(path))


def _short(key: str, width: int = 200) -> str:
    """A key as an error names it: in full, unless absurdly long (the line stays readable)."""
    return key if len(key) <= width else key[: width - 1] + "…"


def set_override(data: dict[str, Any], assignment: str, file: str | None = None) -> None:
    """Apply one ``key.path=value`` override (value in TOML syntax; bare words are strings).

    List elements are addressed by their index from 0; a key has at most MAX_DEPTH parts.
    """
    if "=" not in assignment:
        raise ScenarioError(f"--set {_short(assignment)!r}: expected key=value", file=file)
    key, _, text = assignment.partition("=")
    key = key.strip()
    text = text.strip()
    if not key:
        raise ScenarioError(f"--set {_short(assignment)!r}: empty key", file=file)
    parts = key.split(".")
    if len(parts) > MAX_DEPTH:
        raise ScenarioError(f"--set {_short(key)}: a key has at most {MAX_DEPTH} parts, this one has {len(parts)}",
                            file=file)
    try:
        value = _loads(f"v = {text}", file, lambda _line, why: f"--set {_short(key)}: {why} in the value")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    if data_too_deep(value):  # inline tables with dotted keys nest deeper than their braces
        raise ScenarioError(f"--set {_short(key)}: nests more than {MAX_DEPTH} levels deep in the value", file=file)
    node: Any = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            index = _list_index(node, part, key, ".".join(parts[: i + 1]), file)
            if last:
                node[index] = value
            else:
                node = node[index]
            continue
        if last:
            node[part] = value
            return
        if part not in node or not isinstance(node[part], (dict, list)):
            node[part] = {}
        node = node[part]


def _list_index(node: list[Any], part: str, key: str, field: str, file: str | None) -> int:
    """The element ``part`` of a list in a ``--set`` key: a decimal index from 0 that exists."""
    if part.startswith("-") and part[1:].isascii() and part[1:].isdigit():
        # Python would count from the end; TOML keys have no such thing, so say it rather than edit the wrong one.
        raise ScenarioError(f"--set {_short(key)}: negative index {part}: list elements are addressed from 0",
                            file=file, field=field)
    # longer than any index of the list: refused before int(), which refuses more than 4300 digits
    digits = part.lstrip("0") or "0"
    if not (part.isascii() and part.isdigit()) or len(digits) > len(str(len(node))) or int(digits) >= len(node):
        raise ScenarioError(f"--set {_short(key)}: no element {_short(part)}", file=file, field=_short(field))
    return int(digits)


def load_scenario(
    path: str | Path, overrides: list[str] | None = None
) -> tuple[Scenario, list[ControllerConfig], dict[str, Any]]:
    """Read, override and validate a scenario file; returns the model, controllers and raw data."""
    data = read_toml(path)
    for ov in overrides or []:
        set_override(data, ov, file=str(path))
    sc, ctrls = parse_scenario(data, file=str(path))
    return sc, ctrls, data


def resolved_dict(sc: Scenario, ctrls: list[ControllerConfig]) -> dict[str, Any]:
    """The fully resolved scenario (every default written out), re-runnable as is."""
    d = sc.model_dump(mode="json", exclude_none=True)
    d["controllers"] = {c.label: {"type": c.type, **c.params} for c in ctrls}
    return d


def resolved_toml(sc: Scenario, ctrls: list[ControllerConfig]) -> str:
    return dump_toml(resolved_dict(sc, ctrls))


def dump_toml(data: dict[str, Any]) -> str:
    """The one TOML writer of scenario data (resolved scenarios, a campaign's base, ``--set`` values).

    Floats are written with ``repr``, so they read back bit for bit.
    """
    import tomli_w

    return tomli_w.dumps(data)


def toml_value(v: Any) -> str:
    """One value in TOML syntax, as the right-hand side of a ``--set key=value`` override."""
    return dump_toml({"v": v}).partition("=")[2].strip()
