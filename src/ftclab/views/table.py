"""The table of runs: one row per run (or campaign point) × controller, written as CSV, Parquet or JSON.

One schema for campaign tables (``campaign.parquet``, :mod:`ftclab.studies.campaign.report`) and
exports of tracked runs (``ftclab export``, :mod:`ftclab.views.export`), so that the two concatenate::

    campaign, point, point_id, sample, scenario, controller, type,   who: campaign id and point (null for
                                                                      a run outside a campaign's table), the
                                                                      point id = the first 12 hex digits of
                                                                      the resolved scenario's hash
    <scenario keys>                                                   the values of the overrides that make the
                                                                      row's scenario from its file: a run's
                                                                      --set, a campaign point's --set, [set]
                                                                      and axes (a list of numbers: key.0, key.1, …)
    status, run_id,                                                   the controller's status (ok, diverged,
                                                                      interrupted, not run, failed)
    t_stop, wall_time, <overall metrics>, <metric>.jN, lambda_hat_final.i, rho_hat_final.i
                                                                      metrics.json (names: ftclab.sim.metrics)
    error, hash, overrides, name, tags                                a point's error, the resolved scenario's
                                                                      hash, the --set overrides as a command
                                                                      line, the run's name and tags (space-
                                                                      separated) from annotations.toml

Values are numbers, strings or null; every row holds every column (null where it has no value).
"""

from __future__ import annotations

import csv
import functools
import json
import math
import shlex
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ftclab.errors import FtclabError, ScenarioError
from ftclab.sim.metrics import OVERALL_METRICS, PER_JOINT
from ftclab.store import runstore as rs

__all__ = ["HEAD", "TAIL", "FORMATS", "value_columns", "override_values", "scenario_keys", "metric_columns",
           "table_row", "columns", "write_rows", "table_writer", "parquet_available"]

HEAD = ("campaign", "point", "point_id", "sample", "scenario", "controller", "type")
"""The first columns of every row."""
TAIL = ("error", "hash", "overrides", "name", "tags")
"""The last columns of every row."""
FORMATS = ("csv", "parquet", "json")

TEXT_COLUMNS = ("campaign", "point_id", "scenario", "run_id", "hash", "overrides", "name", "tags")
"""Columns that are text even when a value looks like a number (read back from CSV as strings)."""


def value_columns(values: Mapping[str, Any]) -> dict[str, Any]:
    """Scenario values as columns: a list of numbers is one column per element (``key.0``, ``key.1``);
    another list or a table is its TOML text."""
    from ftclab.sim.scenario import toml_value

    out: dict[str, Any] = {}
    for k, v in values.items():
        if isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            for i, x in enumerate(v):
                out[f"{k}.{i}"] = x
        elif isinstance(v, (list, dict)):
            out[k] = toml_value(v)
        else:
            out[k] = v
    return out


@functools.lru_cache(maxsize=4096)  # a campaign's --set and [set] overrides are the same at every point
def _override_value(assignment: str) -> Any:
    from ftclab.sim.scenario import set_override

    key, _, text = assignment.partition("=")
    holder: dict[str, Any] = {}
    try:
        set_override(holder, assignment)  # on an empty table: every part of the key becomes a table key
    except ScenarioError:
        return text.strip()
    node: Any = holder
    for part in key.strip().split("."):
        node = node[part]
    return node


def override_values(overrides: Sequence[str], known: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``{key: value}`` of ``key=value`` overrides in their order, each value parsed as ``--set`` parses
    it (TOML, bare words as strings; a key set twice keeps its last value). ``known``: values already
    parsed (a campaign point's axis values), used for their keys; its other keys come last."""
    known = known or {}
    out: dict[str, Any] = {}
    for ov in overrides:
        key = ov.partition("=")[0].strip()
        out.pop(key, None)
        out[key] = known[key] if key in known else _override_value(ov)
    for k, v in known.items():
        out.setdefault(k, v)
    return out


def scenario_keys(overrides: Sequence[str], known: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The scenario key columns of a row: :func:`value_columns` of :func:`override_values`."""
    return value_columns(override_values(overrides, known))


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    if isinstance(v, (int, float)):
        return float(v) if math.isfinite(v) else None
    return None


def metric_columns(m: Mapping[str, Any] | None, n_joints: int) -> dict[str, Any]:
    """One controller's metrics (an entry of metrics.json, or None) as columns: t_stop, wall_time, each
    overall metric, each per-joint metric ``<name>.jN`` (N from 1, ``n_joints`` of them), the final
    estimates ``lambda_hat_final.i`` and ``rho_hat_final.i``. Non-finite values are null."""
    m = m or {}
    ov = m.get("overall") or {}
    row: dict[str, Any] = {"t_stop": m.get("t_stop"), "wall_time": m.get("wall_time")}
    for k in OVERALL_METRICS:
        row[k] = _num(ov.get(k))
    pj = m.get("per_joint") or {}
    for k in PER_JOINT:
        v = pj.get(k) or []
        for j in range(n_joints):
            row[f"{k}.j{j + 1}"] = _num(v[j]) if j < len(v) else None
    for k in ("lambda_hat_final", "rho_hat_final"):
        v = ov.get(k)
        if isinstance(v, list):
            for j, x in enumerate(v):
                row[f"{k}.{j}"] = _num(x)
    return row


def table_row(*, campaign: str | None, point: int | None, point_id: str | None, sample: int | None,
              scenario: str | None, controller: str, type: str | None, keys: Mapping[str, Any], status: str,
              run_id: str | None, metrics: Mapping[str, Any] | None, n_joints: int, error: str | None,
              hash: str | None, overrides: Sequence[str], name: str | None = None,
              tags: Sequence[str] = ()) -> dict[str, Any]:
    """One row of the table (see the module docstring); ``keys``: the scenario key columns (:func:`value_columns`)."""
    row: dict[str, Any] = {"campaign": campaign, "point": point, "point_id": point_id, "sample": sample,
                           "scenario": scenario, "controller": controller, "type": type}
    row.update(keys)
    row["status"] = status
    row["run_id"] = run_id
    row.update(metric_columns(metrics, n_joints))
    row["error"] = error
    row["hash"] = hash
    row["overrides"] = " ".join(f"--set {shlex.quote(o)}" for o in overrides)
    row["name"] = name
    row["tags"] = " ".join(tags) if tags else None
    return row


def columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Every column of the rows: :data:`HEAD`, then the others in the order first seen, then :data:`TAIL`."""
    seen: dict[str, None] = dict.fromkeys(HEAD)
    for r in rows:
        for k in r:
            seen[k] = None
    middle = [c for c in seen if c not in HEAD and c not in TAIL]
    return [*HEAD, *middle, *TAIL]


def _column_kind(values: list[Any]) -> str:
    kinds = {("num" if isinstance(v, (int, float)) and not isinstance(v, bool) else
              "bool" if isinstance(v, bool) else "str") for v in values if v is not None}
    if not kinds:
        return "null"
    if kinds == {"num"}:
        return "int" if all(isinstance(v, int) for v in values if v is not None) else "float"
    return kinds.pop() if len(kinds) == 1 else "str"


def _parquet_table(rows: Sequence[Mapping[str, Any]], cols: list[str]) -> Any:
    import pyarrow as pa

    arrays = []
    for c in cols:
        vals = [r.get(c) for r in rows]
        kind = "str" if c in TEXT_COLUMNS and _column_kind(vals) != "null" else _column_kind(vals)
        # null: a column without a value (e.g. point outside a campaign) takes the other table's type on concat
        typ = {"null": pa.null(), "int": pa.int64(), "float": pa.float64(), "bool": pa.bool_(),
               "str": pa.string()}[kind]
        if kind == "float":
            vals = [None if v is None else float(v) for v in vals]
        elif kind == "str":
            vals = [None if v is None else str(v) for v in vals]
        arrays.append(pa.array(vals, type=typ))
    return pa.Table.from_arrays(arrays, names=cols) if cols else pa.table({})


def parquet_available() -> bool:
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def write_rows(rows: Sequence[Mapping[str, Any]], path: Path, fmt: str) -> Path:
    """Write the rows to ``path`` as ``csv``, ``parquet`` or ``json``, through a temporary file renamed
    onto ``path`` (a failure leaves no partial file, and ``path`` as it was).

    CSV: a header, floats written with ``repr`` (they read back bit for bit), null as an empty cell.
    JSON: an array of objects, every column in every object. Raises FtclabError when pyarrow is missing
    for parquet, RunError when the file cannot be written (naming it and the cause).
    """
    rs.write_atomic(path, table_writer(rows, fmt, path), fsync=False)
    return path


def table_writer(rows: Sequence[Mapping[str, Any]], fmt: str, path: Path | None = None) -> Callable[[Path], None]:
    """What :func:`write_rows` writes, as a function of the file to write it to (for a writer that
    places the file itself: :mod:`ftclab.store.output`). ``path``: named in the errors."""
    cols = columns(rows)
    where = None if path is None else str(path)
    if fmt == "parquet":
        if not parquet_available():
            raise FtclabError("--format parquet needs pyarrow: pip install 'ftclab[parquet]'", file=where)
        import pyarrow.parquet as pq

        table = _parquet_table(rows, cols)
        return lambda tmp: pq.write_table(table, tmp)
    if fmt == "csv":
        def write_csv(tmp: Path) -> None:
            with open(tmp, "w", newline="", encoding="utf-8") as f:
                w = csv.DictWriter(f, fieldnames=cols)
                w.writeheader()
                for r in rows:
                    w.writerow({k: ("" if r.get(k) is None else repr(r[k]) if isinstance(r.get(k), float) else r[k])
                                for k in cols})

        return write_csv
    if fmt == "json":
        data = [{k: r.get(k) for k in cols} for r in rows]
        text = json.dumps(data, indent=1, ensure_ascii=False, allow_nan=False) + "\n"
        return lambda tmp: tmp.write_text(text, encoding="utf-8")
    raise FtclabError(f"unknown table format {fmt!r}; one of {', '.join(FORMATS)}")
