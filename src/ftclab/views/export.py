"""Exporting tracked runs as a table: ``ftclab export RUN… --format csv|parquet|json -o FILE``.

One row per run × controller in the schema of campaign tables (:mod:`ftclab.views.table`), so that
the rows of ad-hoc runs and a campaign's ``campaign.parquet`` concatenate: a run's scenario key
columns are the keys of its ``--set`` overrides with the values they set (a campaign point's are
those of its overrides too: --set, [set], axes), ``point_id`` and ``hash`` are of its resolved scenario as
for a point, ``campaign`` is the campaign id of a run inside a campaign's directory, ``point`` and
``sample`` are null (they number a campaign's points). The scenario key columns of all the runs
exported come in the order first seen; a run without one has null there.

``--format foxglove`` exports one run as an MCAP file for Foxglove and Lichtblick instead
(:func:`export_foxglove_run`, the file described in :mod:`ftclab.views.foxglove`).

Runs are read with the one run reader (:mod:`ftclab.store.reader`); a damaged run (a file cut or
missing) is refused, a modified one (a file edited after the run) exported with a warning.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

from ftclab.errors import RunError
from ftclab.store import runstore as rs
from ftclab.store.annotations import read_annotations
from ftclab.store.output import Output, check_output
from ftclab.store.reader import Run
from ftclab.views.table import scenario_keys, table_row, table_writer

__all__ = ["campaign_of", "run_rows", "table_rows", "export_table", "check_exportable", "export_foxglove_run"]


def campaign_of(run_dir: Path) -> str | None:
    """The id of the campaign whose directory holds the run, else None."""
    parent = run_dir.resolve().parent
    return parent.name if (parent / rs.CAMPAIGN_MARK).is_file() else None


def check_exportable(rd: Run) -> None:
    """RunError when a run cannot be exported: a file of it is damaged (cut, missing, not a file)."""
    damaged = [p for p in rd.info.problems if p.kind == "damaged"]
    if damaged:
        raise RunError(f"damaged ({'; '.join(p.short for p in damaged)}): not exported", run=rd.run_id)


def run_rows(rd: Run, keys: Sequence[str] = ()) -> list[dict[str, Any]]:
    """The rows of one run, one per controller in scenario order; ``keys``: the scenario key columns
    of the whole table (those the run has no value for are null)."""
    m = rd.info.manifest
    sc = m.get("scenario") or {}
    overrides = list(sc.get("overrides") or [])
    own = scenario_keys(overrides)
    cols = {k: own.get(k) for k in keys} if keys else own
    for k, v in own.items():
        cols.setdefault(k, v)
    ann = read_annotations(rd.info.path)
    scenario_hash = sc.get("hash")
    point_id = scenario_hash.split(":", 1)[-1][:12] if isinstance(scenario_hash, str) else None
    n_joints = len(((rd.resolved.get("plant") or {}).get("q0")) or [])
    ctrls = rd.recorded_controllers
    campaign = campaign_of(rd.info.path)
    rows = []
    for label in rd.labels:
        entry = ctrls.get(label) or {}
        met = rd.metrics.get(label)
        status = (met or {}).get("status") or entry.get("status") or "?"
        ctype = entry.get("type") or ((rd.resolved.get("controllers") or {}).get(label) or {}).get("type")
        rows.append(table_row(
            campaign=campaign, point=None, point_id=point_id, sample=None, scenario=sc.get("name"),
            controller=label, type=ctype, keys=cols, status=status, run_id=rd.run_id, metrics=met,
            n_joints=n_joints, error=None, hash=scenario_hash, overrides=overrides, name=ann.name,
            tags=ann.tags))
    return rows


def table_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """The rows of several runs (in the order given), with the union of their scenario key columns."""
    keys: dict[str, None] = {}
    for rd in runs:
        keys.update(dict.fromkeys(scenario_keys((rd.info.manifest.get("scenario") or {}).get("overrides") or [])))
    out: list[dict[str, Any]] = []
    for rd in runs:
        out += run_rows(rd, list(keys))
    return out


def export_table(runs: Sequence[Run], path: Path | Output, fmt: str, *,
                 warn: Callable[[str], None] | None = None) -> int:
    """Write the rows of ``runs`` to ``path`` (``csv``, ``parquet``, ``json``); returns the number of rows.

    Refuses a damaged run (RunError) before anything is written. ``path`` is an output as
    :func:`ftclab.store.output.check_output` checks it (a path is checked here): a file is written
    through a temporary file and a rename, so a failure leaves no partial file; a FIFO, /dev/null or
    /dev/stdout gets the table as a stream once it is whole; a device, a run's directory are refused.
    """
    out = path if isinstance(path, Output) else check_output(path)
    for rd in runs:
        check_exportable(rd)
    if warn is not None:
        for rd in runs:
            for w in rd.warnings:
                warn(w)
    rows = table_rows(runs)
    out.write(table_writer(rows, fmt, out.path))
    return len(rows)


def export_foxglove_run(rd: Run, path: Path | Output, *, warn: Callable[[str], None] | None = None) -> Any:
    """Write one run as a Foxglove MCAP (:func:`ftclab.views.foxglove.export_foxglove`) to ``path``
    (an output as for :func:`export_table`); refuses a damaged run first. Returns its FoxgloveExport."""
    from ftclab.views.foxglove import export_foxglove

    out = path if isinstance(path, Output) else check_output(path)
    check_exportable(rd)
    return export_foxglove(rd, out, warn=warn)
