"""Exporting tracked runs to an MLflow tracking store: ``ftclab export RUN… --format mlflow --tracking-uri URI``.

Each ftclab run becomes one MLflow run (named after the run id, or the run's name) holding one
nested run per controller (tag ``mlflow.parentRunId``)::

    parent   params     the resolved scenario flattened to dotted keys (``sim.duration``,
                        ``controllers.inftsmc.zeta``, ``faults.0.start``; a list of numbers is its JSON text)
             tags       ftclab.run_id, ftclab.git_commit, ftclab.git_dirty, ftclab.status, ftclab.scenario,
                        ftclab.name, ftclab.tags (annotations.toml), mlflow.source.git.commit
             artifacts  scenario.toml, manifest.json, metrics.json, signals.mcap (and annotations.toml)
             times      the run's start and end (manifest); status FINISHED, or KILLED when interrupted
    child    params     the scenario without the other controllers' tables
             metrics    the controller's metrics, named like the columns of the run table
                        (ftclab.views.table.metric_columns: ``rmse_late``, ``rmse_late.j1``, ``t_stop``, …)
             series     with ``series``: the error signals ``e.jN`` [rad] and ``e_dot.jN`` [rad/s] and the
                        time ``t`` [s], downsampled to at most ``series_points`` values, logged with
                        ``step`` = the index of the logged step
             tags       ftclab.run_id, ftclab.controller, ftclab.type, ftclab.status (ok, diverged, …)

Idempotent: before a run is exported the store is searched for a parent run tagged with its
``ftclab.run_id`` and ``ftclab.export = complete`` (the last tag an export sets). Found: the run is
skipped, nothing is created. A parent left incomplete by an export that failed half-way is deleted
(with its children) and exported again.

The ``mlflow`` package (``pip install 'ftclab[mlflow]'``: mlflow-skinny with SQLAlchemy and alembic
for ``sqlite:///`` stores) is imported only here, when an export to MLflow runs.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ftclab.errors import FtclabError
from ftclab.sim import signals as sg
from ftclab.store import runstore as rs
from ftclab.store.annotations import ANNOTATIONS_FILE, read_annotations
from ftclab.store.reader import Run, load_log
from ftclab.views.export import check_exportable
from ftclab.views.table import metric_columns

__all__ = ["DEFAULT_EXPERIMENT", "SERIES_POINTS", "MlflowExport", "export_mlflow", "flatten_params",
           "check_tracking_uri"]

DEFAULT_EXPERIMENT = "ftclab"
SERIES_POINTS = 500
"""Most values of one signal's series (downsampled by taking every k-th logged step, the last kept)."""

TAG_RUN_ID = "ftclab.run_id"
TAG_EXPORT = "ftclab.export"
TAG_ROLE = "ftclab.role"  # "run" (the parent) or "controller"
INSTALL = "pip install 'ftclab[mlflow]'"
_BATCH = 1000  # metrics per log_batch call (MLflow's limit)
_PARAMS_BATCH = 100  # params per log_batch call (MLflow's limit)
_ARTIFACTS = (rs.SCENARIO_FILE, rs.MANIFEST_FILE, rs.METRICS_FILE, rs.SIGNALS_FILE, ANNOTATIONS_FILE)


@dataclass
class MlflowExport:
    """What an export did: the ftclab runs exported (MLflow parent run ids) and those already there."""

    experiment_id: str
    created: dict[str, str] = field(default_factory=dict)  # ftclab run id -> MLflow parent run id
    existing: dict[str, str] = field(default_factory=dict)
    mlflow_runs: int = 0  # MLflow runs created, parents and children


def _mlflow() -> Any:
    try:
        import mlflow  # noqa: F401
        from mlflow.tracking import MlflowClient
    except ImportError:
        raise FtclabError(f"--format mlflow needs the mlflow client: {INSTALL}") from None
    for name in ("mlflow", "alembic"):  # the store's schema migrations log at INFO on every new store
        logging.getLogger(name).setLevel(logging.WARNING)
    return MlflowClient


def _uri_error(uri: str, err: BaseException) -> FtclabError:
    text = " ".join(str(err).split()) or type(err).__name__
    if isinstance(err, ImportError):  # e.g. a sqlite:// store without SQLAlchemy
        text = f"{text} ({INSTALL})"
    return FtclabError(f"cannot use the tracking store: {text[:300]}", field="--tracking-uri", file=uri)


_MEMORY = "it is in memory: what is exported vanishes when ftclab exits; give a file, e.g. sqlite:///mlflow.db"


def check_tracking_uri(uri: str, *, runs_root: Path | None = None) -> None:
    """FtclabError (naming the URI and ``--tracking-uri``) for a store that keeps nothing or lands where
    it must not, before any run is read: an empty URI (MLflow would pick ./mlruns unasked), an
    in-memory SQLite database (``sqlite://``, ``sqlite:///``, ``sqlite:///:memory:``, a ``file:`` URI
    with ``mode=memory`` or ``:memory:``), a database or a file store on a device, a FIFO, a special
    file system or inside a run's or campaign's directory (:mod:`ftclab.store.output`). Other schemes
    (http, postgresql, databricks, …) are left to MLflow."""
    from urllib.parse import unquote, urlsplit

    from ftclab.errors import RunError
    from ftclab.store.output import check_output_dir, store_location

    def refuse(message: str) -> FtclabError:
        return FtclabError(f"cannot use the tracking store: {message}", file=uri, field="--tracking-uri")

    text = uri.strip()
    if not text:
        raise refuse("the URI is empty; give one, e.g. sqlite:///mlflow.db")
    scheme, sep, rest = text.partition(":")
    scheme = scheme.lower()
    try:
        if scheme == "sqlite" and sep:
            if rest in ("", "/", "//", "///"):
                raise refuse(_MEMORY)
            if not rest.startswith("///"):
                return  # sqlite://host/…: MLflow says what is wrong with it
            path, _, query = rest[3:].partition("?")
            params = query.replace("&", " ").split()
            if path.startswith("file:"):  # an SQLite URI filename
                path = unquote(urlsplit(path).path)
            if path in ("", ":memory:") or ":memory:" in path or "mode=memory" in params:
                raise refuse(_MEMORY)
            real = store_location(path, runs_root=runs_root)
            check_output_dir(real.parent / "mlartifacts", runs_root=runs_root)  # its artifacts go beside it
        elif scheme == "file" and sep:
            path = unquote(urlsplit(text).path)
            if not path:
                raise refuse("the URI names no directory; give one, e.g. file:///tmp/mlruns")
            check_output_dir(path, runs_root=runs_root)
        elif not sep or len(scheme) == 1 or "/" in scheme:  # a plain path (C: on Windows): a file store
            check_output_dir(text, runs_root=runs_root)
    except RunError as err:
        raise refuse(f"{err.file}: {err.message}") from None


def flatten_params(data: Any, prefix: str = "") -> dict[str, str]:
    """Dotted keys of a scenario mapping -> the value's text (MLflow params are strings): tables and
    lists of tables are walked (``faults.0.start``), a list of values is its JSON text."""
    out: dict[str, str] = {}
    if isinstance(data, Mapping):
        for k, v in data.items():
            out.update(flatten_params(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(data, list) and data and all(isinstance(x, Mapping) for x in data):
        for i, v in enumerate(data):
            out.update(flatten_params(v, f"{prefix}.{i}"))
    elif isinstance(data, list):
        out[prefix] = json.dumps(data)
    elif isinstance(data, bool):
        out[prefix] = "true" if data else "false"
    else:
        out[prefix] = str(data)
    return out


def _ms(iso: Any) -> int | None:
    if not isinstance(iso, str):
        return None
    try:
        return int(dt.datetime.fromisoformat(iso).timestamp() * 1000)
    except ValueError:
        return None


def _find(client: Any, experiment_id: str, run_id: str) -> list[Any]:
    """The parent runs of an ftclab run in the experiment (active ones)."""
    flt = f"tags.`{TAG_RUN_ID}` = '{run_id}' and tags.`{TAG_ROLE}` = 'run'"
    return list(client.search_runs([experiment_id], filter_string=flt, max_results=100))


def _experiment(client: Any, name: str, uri: str) -> str:
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        if exp.lifecycle_stage != "active":
            raise FtclabError(f"experiment {name!r} is deleted in this store (restore it, or choose another "
                              "with --experiment)", field="--tracking-uri", file=uri)
        return str(exp.experiment_id)
    location = None
    if uri.startswith("sqlite:///"):
        # a sqlite store's default artifact root is ./mlruns of the current directory: keep them beside the file
        db = Path(uri[len("sqlite:///"):])
        location = (db.resolve().parent / "mlartifacts").as_uri()
    return str(client.create_experiment(name, artifact_location=location))


def _series(rd: Run, label: str, points: int, metric: Callable[..., Any], now: int) -> list[Any]:
    """The metrics of a controller's error series, downsampled to at most ``points`` steps."""
    import numpy as np

    sig = load_log(rd).controllers.get(label) or {}
    t = sig.get(sg.T.name)
    if t is None or t.size == 0:
        return []
    stride = max(1, math.ceil(t.size / points))
    idx = np.arange(0, t.size, stride)
    if idx[-1] != t.size - 1:
        idx = np.append(idx, t.size - 1)
    out = [metric(sg.T.name, float(t[i]), now, int(i)) for i in idx]
    for name in (sg.E.name, sg.E_DOT.name):
        arr = sig.get(name)
        if arr is None:
            continue
        for j in range(arr.shape[1]):
            out += [metric(f"{name}.j{j + 1}", float(arr[i, j]), now, int(i)) for i in idx
                    if math.isfinite(float(arr[i, j]))]
    return out


def _export_one(client: Any, experiment_id: str, rd: Run, *, series: bool, series_points: int) -> tuple[str, int]:
    """Create the parent and child runs of one ftclab run; returns the parent's id and how many MLflow runs were made."""
    from mlflow.entities import Metric, RunTag

    m = rd.info.manifest
    ann = read_annotations(rd.info.path)
    git = m.get("git") if isinstance(m.get("git"), Mapping) else {}
    tags = {TAG_RUN_ID: rd.run_id, TAG_ROLE: "run", "ftclab.status": str(m.get("status") or "?"),
            "ftclab.scenario": str((m.get("scenario") or {}).get("name") or ""),
            "ftclab.git_commit": str(git.get("commit") or ""), "ftclab.git_dirty": str(git.get("dirty")),
            "ftclab.hash": str((m.get("scenario") or {}).get("hash") or "")}
    if git.get("commit"):
        tags["mlflow.source.git.commit"] = str(git["commit"])
    if ann.name:
        tags["ftclab.name"] = ann.name
    if ann.tags:
        tags["ftclab.tags"] = " ".join(ann.tags)
    edited = [p.short for p in rd.info.problems if p.kind == "modified"]
    if edited:  # exported as they are now, which is not what the run wrote
        tags["ftclab.modified"] = "; ".join(edited)
    start, end = _ms(m.get("started_at")), _ms(m.get("ended_at"))
    done = "FINISHED" if m.get("status") == "complete" else "KILLED"
    parent = client.create_run(experiment_id, start_time=start, tags=tags, run_name=ann.name or rd.run_id)
    pid = parent.info.run_id
    made = 1
    _log(client, pid, flatten_params(rd.resolved))
    for name in _ARTIFACTS:
        path = rd.info.path / name
        if path.is_file():
            client.log_artifact(pid, str(path))
    now = end or start or 0
    n_joints = len(((rd.resolved.get("plant") or {}).get("q0")) or [])
    ctrls = rd.recorded_controllers
    for label in rd.labels:
        met = rd.metrics.get(label)
        entry = ctrls.get(label) or {}
        cstatus = (met or {}).get("status") or entry.get("status") or "?"
        ctype = entry.get("type") or ""
        child = client.create_run(experiment_id, start_time=start, run_name=f"{rd.run_id}/{label}", tags={
            "mlflow.parentRunId": pid, TAG_RUN_ID: rd.run_id, TAG_ROLE: "controller", "ftclab.controller": label,
            "ftclab.type": str(ctype), "ftclab.status": str(cstatus)})
        cid = child.info.run_id
        made += 1
        own = {k: v for k, v in rd.resolved.items() if k != "controllers"}
        own["controllers"] = {label: (rd.resolved.get("controllers") or {}).get(label) or {}}
        values = [Metric(k, float(v), now, 0) for k, v in metric_columns(met, n_joints).items()
                  if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
        if series and cstatus != "not run":
            values += _series(rd, label, series_points, Metric, now)
        _log(client, cid, flatten_params(own), values)
        child_done = "KILLED" if cstatus in ("interrupted", "not run") else "FINISHED"
        client.set_terminated(cid, status=child_done, end_time=end)
    client.log_batch(pid, tags=[RunTag(TAG_EXPORT, "complete")])  # last: the export of this run is whole
    client.set_terminated(pid, status=done, end_time=end)
    return pid, made


def _log(client: Any, run_id: str, params: Mapping[str, str], metrics: Sequence[Any] = ()) -> None:
    """Params and metrics in as few log_batch calls as MLflow's limits allow (each call is one
    transaction of the store: a sqlite store syncs the file every time)."""
    from mlflow.entities import Param

    try:
        from mlflow.utils.validation import MAX_PARAM_VAL_LENGTH as limit
    except ImportError:  # pragma: no cover - older clients
        limit = 500
    ps = [Param(k, v if len(v) <= limit else v[: limit - 1] + "…") for k, v in params.items()]
    ms = list(metrics)
    while ps or ms:
        p_now = ps[:_PARAMS_BATCH]
        m_now = ms[: _BATCH - len(p_now)]  # at most 1000 entities a call
        client.log_batch(run_id, metrics=m_now, params=p_now)
        ps, ms = ps[len(p_now):], ms[len(m_now):]


def export_mlflow(runs: Sequence[Run], tracking_uri: str, *, experiment: str = DEFAULT_EXPERIMENT,
                  series: bool = False, series_points: int = SERIES_POINTS,
                  progress: Callable[[str, str], None] | None = None) -> MlflowExport:
    """Log each run to the MLflow store at ``tracking_uri`` (see the module docstring); skip those there.

    ``progress(run_id, what)`` is told "created" or "exists" per run. Raises FtclabError: the mlflow
    package is missing (what to install), the store cannot be used (the URI and the reason), a run is
    damaged (before anything is written).
    """
    check_tracking_uri(tracking_uri)
    for rd in runs:
        check_exportable(rd)
    client_class = _mlflow()
    from mlflow.exceptions import MlflowException

    try:
        client = client_class(tracking_uri=tracking_uri)
        experiment_id = _experiment(client, experiment, tracking_uri)
    except FtclabError:
        raise
    except (MlflowException, ImportError, OSError, ValueError) as err:
        raise _uri_error(tracking_uri, err) from None
    except Exception as err:  # the store's driver (SQLAlchemy, requests) has its own errors
        if type(err).__module__.split(".")[0] in ("sqlalchemy", "requests", "urllib3", "alembic"):
            raise _uri_error(tracking_uri, err) from None
        raise
    result = MlflowExport(experiment_id)
    for rd in runs:
        try:
            found = _find(client, experiment_id, rd.run_id)
            whole = [r for r in found if r.data.tags.get(TAG_EXPORT) == "complete"]
            if whole:
                result.existing[rd.run_id] = whole[0].info.run_id
                if progress is not None:
                    progress(rd.run_id, "exists")
                continue
            for r in found:  # a parent left by an export that stopped half-way: its children go too
                for c in client.search_runs([experiment_id], filter_string=f"tags.`mlflow.parentRunId` = "
                                                                           f"'{r.info.run_id}'"):
                    client.delete_run(c.info.run_id)
                client.delete_run(r.info.run_id)
            pid, made = _export_one(client, experiment_id, rd, series=series, series_points=series_points)
        except MlflowException as err:
            raise _uri_error(tracking_uri, err) from None
        result.mlflow_runs += made
        result.created[rd.run_id] = pid
        if progress is not None:
            progress(rd.run_id, "created")
    return result
