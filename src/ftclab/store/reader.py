"""Reading a stored run back: :class:`Run`, the one reference to a stored run, and its files.

A :class:`Run` is what every part of ftclab holds for a stored run: the index lists them (one a
run directory, nothing read yet), :func:`ftclab.store.resolve.resolve_run` returns one for what a
user types, ``ftclab.open_run`` / ``find_runs`` / ``run_scenario`` return them, ``ftclab show``,
``compare``, ``export`` and ``rerun`` work on them. Its files are read on first use, once each:
the manifest, scenario.toml, metrics.json, annotations.toml, the checks of the files against the
manifest, and the signal log. Signals are read from ``signals.mcap`` through
:func:`ftclab.store.mcaplog.read_log` (never from in-memory state); metrics come from
``metrics.json`` and are recomputed from the log when that file is missing (e.g. a run whose
process was killed).

Light at import (standard library and :mod:`ftclab.sim.tomlinput`, no pydantic): numpy and the
MCAP reader are loaded with the first log.
"""

from __future__ import annotations

import os
import stat
import tomllib
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping

from ftclab.errors import LogError, RunError
from ftclab.sim import signals as sg
from ftclab.sim.tomlinput import Refused, TomlLimit, file_type, read_toml_file
from ftclab.store import runstore as rs
from ftclab.store.annotations import Annotations, read_annotations

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from ftclab.store.mcaplog import LogData


def read_scenario(run_dir: Path) -> dict[str, Any]:
    """A run's scenario.toml, read like a scenario file (never blocking, bounded in size and
    nesting: a tampered file is a RunError naming it, not a hang or a RecursionError)."""
    path = run_dir / rs.SCENARIO_FILE
    try:
        return read_toml_file(path, rs.MAX_RUN_FILE_BYTES)
    except FileNotFoundError:
        raise RunError("missing: the run is incomplete", file=str(path)) from None
    except OSError as err:
        raise RunError(f"cannot read: {rs.os_cause(err)}", file=str(path)) from None
    except UnicodeDecodeError:
        raise RunError("corrupt: not UTF-8 text", file=str(path)) from None
    except tomllib.TOMLDecodeError as err:
        raise RunError(f"corrupt TOML: {err}", file=str(path)) from None
    except TomlLimit as err:
        raise RunError(f"corrupt TOML: {err.reason}", file=str(path)) from None
    except Refused as err:  # not a regular file, too large
        raise RunError(err.reason, file=str(path)) from None


def load_run(run: "Run", *, signals: bool = True) -> "Run":
    """``run.load(signals=signals)``: kept for one release, use :meth:`Run.load`."""
    return run.load(signals=signals)


def load_log(run: "Run") -> "LogData":
    """``run.log``: the run's signal log, read once (see :attr:`Run.log`)."""
    return run.log


def _read_log(run: "Run") -> "LogData":
    """The run's signal log; a truncated log adds a warning.

    Raises LogError when the log is unreadable, or has no footer although the run was finalised.
    """
    from ftclab.store.mcaplog import read_log

    path = run.path / rs.SIGNALS_FILE
    try:  # read_log would block on a FIFO: refuse a special file first (read_log says the rest)
        mode = os.stat(path).st_mode
    except OSError:
        mode = stat.S_IFREG
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise LogError(f"signal log is not a regular file ({file_type(mode)})", file=str(path))
    log = read_log(path)
    if log.truncated and not run.unfinished:
        # a finalised run always closes its log: a missing footer means the file was damaged
        raise LogError(
            f"truncated: the log has no footer, but run {run.id} was finalised (the file is damaged)",
            file=str(log.path),
        )
    if log.truncated:
        ends = ", ".join(f"{k} t ≤ {v[sg.T.name][-1]:g} s" if v[sg.T.name].size else f"{k} empty"
                         for k, v in log.controllers.items())
        run.warnings.append(
            f"{log.path}: the log has no footer (its writer was killed); "
            f"read up to the last complete chunk: {ends or 'no messages'}"
        )
    return log


def recompute_metrics(run: "Run") -> dict[str, Any]:
    """Metrics of every controller of a run from its log (ftclab.sim.metrics.compute_metrics)."""
    from ftclab.sim.metrics import compute_metrics

    log = run.log
    sc = run.scenario
    sim = sc.get("sim") or {}
    met = sc.get("metrics") or {}
    starts = tuple(float(f.get("start", 0.0)) for f in sc.get("faults") or [])
    duration = float(sim.get("duration", 0.0))
    ctrl_status = run.manifest.get("controllers") or {}
    out: dict[str, Any] = {}
    for label, sig in log.controllers.items():
        t = sig[sg.T.name]
        status = (ctrl_status.get(label) or {}).get("status", "?")
        if status in ("pending", "running", "?"):
            status = "interrupted"
        if sg.E.name not in sig:
            out[label] = {"status": "not run" if t.size == 0 else status, "t_stop": 0.0, "duration": duration,
                          "samples": int(t.size)}
            continue
        signals = {k: v for k, v in sig.items() if k not in (sg.T.name, sg.FAULTS_ACTIVE.name)}
        m = compute_metrics(
            t, signals, status=status, t_stop=float(t[-1]) if t.size else 0.0, duration=duration,
            fault_starts=starts, late_window=float(met.get("late_window", 5.0)),
            settle_band=float(met.get("settle_band", 1e-2)),
        )
        m["wall_time"] = (ctrl_status.get(label) or {}).get("wall_time")
        out[label] = m
    return out


# ----------------------------------------------------------------------------- the one reference


class Run:
    """A stored run: a reference to its directory whose files are read on first use, once each.

    ``Run(run_id, path)`` reads nothing (the index makes one for each of 10,000 runs at every
    query); ``rel`` and ``campaign`` say where the index found it (``<campaign>/<id>`` in a
    campaign's directory), ``fp`` the directory's fingerprint then. ``manifest``: the manifest
    already read (then it is not read again). ``unfinished``: a ``.tmp-`` directory whose writer
    is gone, read by its path. ``ftclab.open_run`` returns one :meth:`load`-ed (its scenario and
    metrics read, so a damaged run fails there, not at first use).
    """

    __slots__ = ("id", "where", "rel", "campaign", "fp", "unfinished", "_manifest", "_failure", "_problems",
                 "_warnings", "_scenario", "_metrics", "_recomputed", "_log", "_annotations")

    def __init__(self, run_id: str, path: str | os.PathLike[str], *, manifest: dict[str, Any] | None = None,
                 unfinished: bool = False, rel: str | None = None, campaign: str | None = None,
                 fp: int = 0) -> None:
        self.id = run_id
        # a str: 10,000 Paths cost a listing 0.1 s (made on demand: path); the index passes a str
        self.where = path if type(path) is str else os.fspath(path)
        self.rel = run_id if rel is None else rel
        self.campaign = campaign
        self.fp = fp
        self.unfinished = unfinished
        if manifest is not None:
            self._manifest, self._failure = manifest, None

    # what a pool's worker process gets (the index's rebuild): the reference, never what was read
    def __getstate__(self) -> tuple[str, str, str, str | None, int, bool]:
        return (self.id, self.where, self.rel, self.campaign, self.fp, self.unfinished)

    def __setstate__(self, state: tuple[str, str, str, str | None, int, bool]) -> None:
        self.id, self.where, self.rel, self.campaign, self.fp, self.unfinished = state

    @property
    def path(self) -> Path:
        """The run directory."""
        return Path(self.where)

    # ------------------------------------------------------------------ the manifest and the checks

    def _read_manifest(self) -> None:
        path = self.path
        self._manifest, self._failure = {}, None
        if not os.path.exists(self.where + "/" + rs.MANIFEST_FILE):
            self._failure = RunError("missing: the run directory has its files but no manifest",
                                     file=str(path / rs.MANIFEST_FILE))
            return
        try:
            self._manifest = rs.read_manifest(path)
        except RunError as err:
            self._failure = err

    @property
    def manifest(self) -> dict[str, Any]:
        """manifest.json: versions, git, hash, seed, command line, times, statuses ({} if unreadable: :attr:`failure`)."""
        try:
            return self._manifest
        except AttributeError:
            self._read_manifest()
            return self._manifest

    @property
    def failure(self) -> RunError | None:
        """Why the manifest cannot be used (the RunError names the file and field), else None."""
        try:
            return self._failure
        except AttributeError:
            self._read_manifest()
            return self._failure

    @property
    def error(self) -> str | None:
        """Why the manifest is unreadable ("started_at: must be a string, not a number"), else None."""
        f = self.failure
        if f is None:
            return None
        return f"{f.field}: {f.message}" if f.field else f.message

    @property
    def error_short(self) -> str | None:
        """The file and field of :attr:`error`: "manifest.json: started_at", "manifest.json missing"."""
        f = self.failure
        if f is None:
            return None
        name = Path(f.file).name if f.file else rs.MANIFEST_FILE
        if f.field:
            return f"{name}: {f.field}"
        return f"{name} missing" if f.message.startswith("missing") else f"{name}: {f.message.split(':')[0]}"

    @property
    def problems(self) -> list[rs.Problem]:
        """What the checks of the files against the manifest found (:func:`ftclab.store.runstore.check_files`):
        damaged or modified files. Reads scenario.toml and metrics.json (small) and the log's last 8 bytes."""
        try:
            return self._problems
        except AttributeError:
            pass
        self._problems = ([] if self.failure is not None
                          else rs.check_files(self.path, self.manifest, self.id, self.unfinished))
        return self._problems

    @property
    def warnings(self) -> list[str]:
        """What reading noticed: files edited or cut since the run (first), a log without footer, metrics recomputed."""
        try:
            return self._warnings
        except AttributeError:
            self._warnings = [p.warning(self.path) for p in self.problems]
            return self._warnings

    @property
    def status(self) -> str:
        """What ``ftclab runs`` shows and ``--where status`` tests: ``unreadable`` (the manifest),
        ``unfinished`` (a killed run read by its path), ``damaged`` or ``modified`` (see
        :attr:`problems`), else the manifest's (``complete``, ``interrupted``)."""
        if self.failure is not None:
            return "unreadable"
        if self.unfinished:
            return "unfinished"
        for kind in ("damaged", "modified"):
            if any(p.kind == kind for p in self.problems):
                return kind
        return str(self.manifest.get("status") or "?")

    @property
    def started(self) -> str:
        """The manifest's ``started_at`` (ISO 8601), "" when it has none."""
        return str(self.manifest.get("started_at") or "")

    @property
    def scenario_name(self) -> str:
        return rs.scenario_name(self.id, self.manifest)

    @property
    def recorded_controllers(self) -> dict[str, dict[str, Any]]:
        """The manifest's controllers: label → {type, status, wall_time}."""
        c = self.manifest.get("controllers") or {}
        return c if isinstance(c, dict) else {}

    def sort_key(self) -> tuple[str, str]:
        """Runs sort oldest first (:func:`ftclab.store.runstore.sort_key`)."""
        return rs.sort_key(self.id, self.started)

    # ------------------------------------------------------------------ the other files

    def load(self, *, signals: bool = False) -> "Run":
        """Read the scenario, the metrics (recomputed from the log if metrics.json is missing) and,
        with ``signals``, the log now; return the run. RunError for an unreadable manifest or
        scenario.toml, LogError for a log that cannot be read when it is needed."""
        if self.failure is not None:
            raise self.failure
        self.scenario  # noqa: B018 - read now: a damaged scenario.toml fails here
        if not hasattr(self, "_metrics"):
            stored = rs.read_metrics(self.path)
            if stored is not None:
                self._metrics, self._recomputed = stored, False
        self.warnings  # noqa: B018 - the checks' warnings come first
        if signals:
            self.log  # noqa: B018
        self.metrics  # noqa: B018
        return self

    @property
    def scenario(self) -> dict[str, Any]:
        """The resolved scenario (scenario.toml): every value the run used, re-runnable as is."""
        try:
            return self._scenario
        except AttributeError:
            self._scenario: dict[str, Any] = read_scenario(self.path)
            return self._scenario

    @property
    def metrics(self) -> dict[str, Any]:
        """metrics.json: controller label → metrics (recomputed from the log if the file is missing)."""
        try:
            return self._metrics
        except AttributeError:
            pass
        stored = rs.read_metrics(self.path)
        if stored is None:
            self.warnings  # noqa: B018 - the checks' warnings before the log's
            self._metrics, self._recomputed = recompute_metrics(self), True
            self.warnings.append(f"{self.path / rs.METRICS_FILE}: missing; metrics recomputed from the log")
        else:
            self._metrics, self._recomputed = stored, False
        return self._metrics

    @property
    def recomputed(self) -> bool:
        """True when metrics.json was missing and :attr:`metrics` were recomputed from the log."""
        self.metrics  # noqa: B018
        return self._recomputed

    @property
    def annotations(self) -> Annotations:
        """annotations.toml: ``.name``, ``.tags``, ``.note`` (empty when the file is missing; RunError when it is malformed)."""
        try:
            return self._annotations
        except AttributeError:
            self._annotations: Annotations = read_annotations(self.path)
            return self._annotations

    @property
    def controllers(self) -> list[str]:
        """The controller labels, in scenario order."""
        order = list((self.scenario.get("controllers") or {}).keys())
        return order or list(self.metrics)

    @property
    def log(self) -> "LogData":
        """The whole signal log (read on first use, once)."""
        try:
            return self._log
        except AttributeError:
            self._log: "LogData" = _read_log(self)
            return self._log

    def signals(self, label: str) -> Mapping[str, "np.ndarray"]:
        """One controller's logged signals: name → array (read-only mapping).

        ``t``: (T,) float64 [s]. Every signal the controller logged, (T, k) float64: ``q``,
        ``q_dot``, ``q_ref``, ``q_dot_ref``, ``e``, ``e_dot``, ``u``, ``tau`` with k = n joints
        (SI units: rad, rad/s, N m), and per law the estimates ``theta1``, ``theta2``,
        ``lambda_hat``, ``rho_hat`` (k as the law defines). ``faults_active``: (T, m) bool, one
        column per fault, when the scenario has faults. Raises RunError for a label the run
        does not have.
        """
        sig = self.log.controllers.get(label)
        if sig is None:
            raise RunError(f"no controller {label!r}; its controllers: {', '.join(self.log.controllers)}",
                           run=self.id)
        return MappingProxyType(sig)

    def __repr__(self) -> str:
        if not hasattr(self, "_scenario"):  # a reference nothing was read of: repr reads nothing
            return f"Run({self.id!r}, path={self.where!r})"
        name = self.scenario.get("name") or self.scenario_name
        return (f"Run({self.id!r}, scenario={name!r}, status={self.status!r}, "
                f"controllers={self.controllers!r}, path={str(self.path)!r})")

    # ------------------------------------------------------------------ the names of one release ago
    # RunInfo and RunData were this class's halves (and Run a wrapper of RunData): their
    # attribute names, kept for one release.

    @property
    def run_id(self) -> str:
        """Deprecated: :attr:`id`."""
        return self.id

    @property
    def resolved(self) -> dict[str, Any]:
        """Deprecated: :attr:`scenario`."""
        return self.scenario

    @property
    def labels(self) -> list[str]:
        """Deprecated: :attr:`controllers`."""
        return self.controllers

    @property
    def info(self) -> "Run":
        """Deprecated: the run itself (``RunData.info`` was its RunInfo)."""
        return self

    @property
    def data(self) -> "Run":
        """Deprecated: the run itself (``Run.data`` was its RunData)."""
        return self


RunInfo = Run
"""Deprecated alias of :class:`Run` (a run found on disk, its manifest read), for one release."""
RunData = Run
"""Deprecated alias of :class:`Run` (a run as read from disk), for one release; its constructor
is :class:`Run`'s (``RunData(info, resolved, metrics)`` is ``Run(run_id, path).load()``)."""


def list_runs(root: Path) -> list[Run]:
    """The finished runs directly under ``root``, oldest first (by start time, then id), their manifests read.

    The directories :func:`ftclab.store.runstore.is_run_dir` counts as runs: one whose manifest is
    unreadable is listed with :attr:`Run.failure` set, and so is one named like a run id that
    holds run files but no manifest (a campaign directory, which holds none, is not a run).
    """
    if not rs.is_dir(root):
        return []
    out = []
    for entry in os.scandir(root):
        if entry.name.startswith(".") or not entry.is_dir():
            continue
        path = Path(entry.path)
        if not rs.is_run_dir(path):
            continue
        run = Run(entry.name, entry.path)
        run.manifest  # noqa: B018 - read now: the order needs it
        out.append(run)
    out.sort(key=Run.sort_key)
    return out


__all__ = ["Run", "list_runs", "load_run", "load_log", "read_scenario", "recompute_metrics", "RunData", "RunInfo"]
