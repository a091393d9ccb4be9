"""``ftclab export [RUN…] --format csv|parquet|json -o FILE``, ``--format mlflow --tracking-uri URI`` and
``ftclab export RUN --format foxglove -o FILE.mcap``."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ftclab.cli.app import app
from ftclab.cli.common import QuietOpt, RunsDir, complete_run, console, warn, whole_number
from ftclab.errors import FtclabError, RunError
from ftclab.store import runstore as rs
from ftclab.store.output import check_output

FORMATS = ("csv", "parquet", "json", "mlflow", "foxglove")


def _runs(refs: list[str], where: Optional[str], root: Path) -> list[Any]:
    """The runs selected (each a loaded Run): REFs (each must be readable and whole: else one error), or
    those --where selects, or every run (campaigns' too); of these, one unreadable or damaged is
    skipped with a warning."""
    from ftclab.store.index import open_index, select_runs
    from ftclab.store.resolve import open_run, resolve_run
    from ftclab.views.export import check_exportable

    if refs:
        out, seen = [], set()
        for ref in refs:
            rd = open_run(ref, root)
            if rd.run_id not in seen:
                seen.add(rd.run_id)
                out.append(rd)
        return out
    with open_index(root) as idx:
        dirs = [e.path for e in select_runs(idx, where=where)]
    out = []
    for d in dirs:
        try:
            rd = resolve_run(str(d), root).load()
            check_exportable(rd)
        except FtclabError as err:
            warn(f"{err.lines()[0]}: skipped")
            continue
        out.append(rd)
    if not out:
        what = "fits --where" if where is not None else f"is in {root}/"
        raise RunError(f"no run to export: none {what}")
    return out


@app.command("export")
def export_cmd(
    refs: Annotated[Optional[list[str]], typer.Argument(
        metavar="[RUN]...", autocompletion=complete_run, help="Runs to export (id, unique prefix, directory, latest, name:N, tag:T); "
        "default: every run, campaigns' runs included.",
        show_default=False)] = None,
    where: Annotated[Optional[str], typer.Option(
        "--where", "-w", metavar="EXPR", help="Export the runs this query selects (as for ftclab runs --where; "
        "campaigns' runs included).",
        show_default=False)] = None,
    fmt: Annotated[str, typer.Option(
        "--format", "-f", metavar="FORMAT", help="csv, parquet, json (a table: one row per run × controller, "
        "the columns of a campaign table), mlflow (an MLflow tracking store) or foxglove (one run as an MCAP "
        "file for Foxglove and Lichtblick: the arm in the 3D panel, every signal plottable).")] = "csv",
    out: Annotated[Optional[str], typer.Option(
        "--output", "-o", metavar="FILE", help="The file to write (the table of csv, parquet, json; the .mcap of foxglove).",
        show_default=False)] = None,
    tracking_uri: Annotated[Optional[str], typer.Option(
        "--tracking-uri", metavar="URI", help="The MLflow tracking store (--format mlflow), e.g. "
        "sqlite:///mlflow.db or http://localhost:5000.", show_default=False)] = None,
    experiment: Annotated[str, typer.Option(
        "--experiment", metavar="NAME", help="The MLflow experiment (created if missing).")] = "ftclab",
    series: Annotated[bool, typer.Option(
        "--series", help="MLflow: also log the error signals e, ė (downsampled) with their step.")] = False,
    series_points: Annotated[int, typer.Option(
        "--series-points", metavar="N", parser=whole_number,
        help="MLflow --series: at most N values per signal.")] = 500,
    runs_dir: RunsDir = None,
    quiet: QuietOpt = False,
) -> None:
    """Export runs as a table (CSV, Parquet, JSON), to an MLflow tracking store, or one run for Foxglove.

    A table has one row per run × controller with the columns of a campaign table (the --set keys, status, metrics, name and tags), so ad-hoc runs and campaign tables concatenate. The file is written whole or not at all. MLflow: one run per ftclab run with one nested run per controller; runs already exported are skipped. Foxglove: an MCAP file of one run for Foxglove and Lichtblick (docs/foxglove.md): the arm moving in the 3D panel (/tf, /arm) and every signal on /<controller>/step.
    """
    if fmt not in FORMATS:
        raise FtclabError(f"unknown format {fmt!r}; one of {', '.join(FORMATS)}", field="--format")
    if refs and where is not None:
        raise FtclabError("give runs or --where, not both", field="--where")
    if fmt == "mlflow":
        if tracking_uri is None:
            raise FtclabError("--format mlflow needs --tracking-uri URI (e.g. sqlite:///mlflow.db)",
                              field="--tracking-uri")
        if out is not None:
            raise FtclabError("--format mlflow writes to --tracking-uri, not to a file", field="--output")
        if series_points < 2:
            raise FtclabError(f"must be at least 2, not {series_points}", field="--series-points")
    else:
        if out is None:
            raise FtclabError(f"--format {fmt} needs --output FILE", field="--output")
        if tracking_uri is not None or series:
            raise FtclabError("--tracking-uri and --series are for --format mlflow", field="--format")
    root = rs.runs_dir(runs_dir)
    target = check_output(out, runs_root=root, field="--output") if out is not None else None
    if fmt == "mlflow":
        from ftclab.views.mlflow_export import check_tracking_uri

        assert tracking_uri is not None
        check_tracking_uri(tracking_uri, runs_root=root)
    if fmt == "foxglove":
        from ftclab.views.foxglove import FOXGLOVE_HINT, foxglove_available

        if not foxglove_available():
            raise FtclabError(f"--format foxglove needs the Foxglove schemas: {FOXGLOVE_HINT}", field="--format")
        if len(refs or []) != 1:
            raise FtclabError("--format foxglove exports one run: give its RUN (e.g. latest)", field="RUN")
    if fmt == "parquet":
        from ftclab.views.table import parquet_available

        if not parquet_available():
            raise FtclabError("--format parquet needs pyarrow: pip install 'ftclab[parquet]'", field="--format")
    runs = _runs(list(refs or []), where, root)
    con = console()
    if fmt == "mlflow":
        from ftclab.views.mlflow_export import export_mlflow

        assert tracking_uri is not None
        # a server that does not answer: MLflow's default (7 retries, doubling waits) takes minutes to say so
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "2")
        def told(run_id: str, what: str) -> None:  # an export of many runs takes a while: one line each
            if not quiet:
                sys.stderr.write(f"mlflow: {run_id}: {'exported' if what == 'created' else 'already there'}\n")

        res = export_mlflow(runs, tracking_uri, experiment=experiment, series=series, series_points=series_points,
                            progress=told)
        for rd in runs:
            for w in rd.warnings:
                warn(w)
        con.print(f"mlflow: {len(res.created)} run(s) exported ({res.mlflow_runs} MLflow runs with their "
                  f"controllers), {len(res.existing)} already there → experiment {experiment!r} "
                  f"({res.experiment_id}) at {tracking_uri}", soft_wrap=True, markup=False)
        return
    assert target is not None
    if fmt == "foxglove":
        from ftclab.views.export import export_foxglove_run

        if target.kind == "link":
            warn(str(target.notice()))
        res = export_foxglove_run(runs[0], target, warn=warn)
        n_tf = res.messages.get("/tf", 0)
        console(stderr=target.to_stdout).print(
            f"wrote {sum(res.messages.values())} message(s) ({n_tf} on /tf, {len(res.controllers)} controller(s)) "
            f"→ {target.path}", soft_wrap=True, markup=False)
        return
    from ftclab.views.export import export_table

    if target.kind == "link":
        warn(str(target.notice()))
    n = export_table(runs, target, fmt, warn=warn)
    # the table on stdout (-o /dev/stdout): what was done goes to stderr, not into the table
    console(stderr=target.to_stdout).print(f"wrote {n} row(s) ({len(runs)} run(s) × controllers) → {target.path}",
                                           soft_wrap=True, markup=False)
