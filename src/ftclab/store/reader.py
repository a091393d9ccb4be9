"""Reading a stored run back: its resolved scenario, manifest, metrics and signal log.

This is the one reader of run directories: ``ftclab compare`` and ``ftclab show`` work on
:class:`RunData`, notebooks and scripts on :class:`Run` (``ftclab.open_run``), which wraps it.
Signals are read from ``signals.mcap`` through :func:`ftclab.store.mcaplog.read_log` (never from
in-memory state); metrics come from ``metrics.json`` and are recomputed from the log when that
file is missing (e.g. a run whose process was killed).

Light at import (standard library and :mod:`ftclab.sim.tomlinput`, no pydantic): numpy and the
MCAP reader are loaded with the first log.
"""

from __future__ import annotations

import os
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping

from ftclab.errors import LogError, RunError
from ftclab.sim import signals as sg
from ftclab.sim.tomlinput import Refused, TomlLimit, file_type, read_toml_file
from ftclab.store import runstore as rs

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from ftclab.store.mcaplog import LogData


@dataclass
class RunData:
    """A run as read from disk."""

    info: rs.RunInfo
    resolved: dict[str, Any]
    metrics: dict[str, Any]
    log: "LogData | None" = None  # read by load_log
    warnings: list[str] = field(default_factory=list)
    recomputed: bool = False

    @property
    def run_id(self) -> str:
        return self.info.run_id

    @property
    def labels(self) -> list[str]:
        order = list((self.resolved.get("controllers") or {}).keys())
        return order or list(self.metrics)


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


def load_run(info: rs.RunInfo, *, signals: bool = True) -> RunData:
    """Read a run's scenario, metrics and (with ``signals``) its log; recompute missing metrics."""
    resolved = read_scenario(info.path)
    metrics = rs.read_metrics(info.path)
    rd = RunData(info, resolved, metrics or {})
    # files edited or cut since the run: said first (a cut log is refused below when it is read)
    rd.warnings.extend(p.warning(info.path) for p in rs.check_run(info))
    if signals or metrics is None:
        load_log(rd)
    if metrics is None:
        rd.metrics = recompute_metrics(rd)
        rd.recomputed = True
        rd.warnings.append(f"{info.path / rs.METRICS_FILE}: missing; metrics recomputed from the log")
    return rd


def load_log(rd: RunData) -> "LogData":
    """The run's signal log, read once (then kept in ``rd.log``); a truncated log adds a warning.

    Raises LogError when the log is unreadable, or has no footer although the run was finalised.
    """
    if rd.log is not None:
        return rd.log
    from ftclab.store.mcaplog import read_log

    info = rd.info
    path = info.path / rs.SIGNALS_FILE
    try:  # read_log would block on a FIFO: refuse a special file first (read_log says the rest)
        mode = os.stat(path).st_mode
    except OSError:
        mode = stat.S_IFREG
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise LogError(f"signal log is not a regular file ({file_type(mode)})", file=str(path))
    log = read_log(path)
    if log.truncated and not info.unfinished:
        # a finalised run always closes its log: a missing footer means the file was damaged
        raise LogError(
            f"truncated: the log has no footer, but run {info.run_id} was finalised (the file is damaged)",
            file=str(log.path),
        )
    if log.truncated:
        ends = ", ".join(f"{k} t ≤ {v[sg.T.name][-1]:g} s" if v[sg.T.name].size else f"{k} empty"
                         for k, v in log.controllers.items())
        rd.warnings.append(
            f"{log.path}: the log has no footer (its writer was killed); "
            f"read up to the last complete chunk: {ends or 'no messages'}"
        )
    rd.log = log
    return log


def recompute_metrics(rd: RunData) -> dict[str, Any]:
    """Metrics of every controller of a run from its log (ftclab.sim.metrics.compute_metrics)."""
    from ftclab.sim.metrics import compute_metrics

    log = load_log(rd)
    sc = rd.resolved
    sim = sc.get("sim") or {}
    met = sc.get("metrics") or {}
    starts = tuple(float(f.get("start", 0.0)) for f in sc.get("faults") or [])
    duration = float(sim.get("duration", 0.0))
    ctrl_status = rd.info.manifest.get("controllers") or {}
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


# ----------------------------------------------------------------------------- the public face


class Run:
    """A stored run (``ftclab.open_run``, ``ftclab.run_scenario``): files read on demand.

    The scenario, manifest and metrics are read when the Run is made; the signal log with the
    first :meth:`signals` call, once. The underlying :class:`RunData` (what ``ftclab compare``
    works on) is :attr:`data`.
    """

    __slots__ = ("data",)

    def __init__(self, data: RunData) -> None:
        self.data = data

    @property
    def id(self) -> str:
        """The run id, ``YYYYMMDD-HHMMSS-<scenario>-<hex>``."""
        return self.data.run_id

    @property
    def path(self) -> Path:
        """The run directory."""
        return self.data.info.path

    @property
    def info(self) -> rs.RunInfo:
        return self.data.info

    @property
    def scenario(self) -> dict[str, Any]:
        """The resolved scenario (scenario.toml): every value the run used, re-runnable as is."""
        return self.data.resolved

    @property
    def manifest(self) -> dict[str, Any]:
        """manifest.json: versions, git, hash, seed, command line, times, statuses."""
        return self.data.info.manifest

    @property
    def metrics(self) -> dict[str, Any]:
        """metrics.json: controller label → metrics (recomputed from the log if the file is missing)."""
        return self.data.metrics

    @property
    def status(self) -> str:
        """``complete`` or ``interrupted`` (``unfinished`` for a killed run read by its path)."""
        if self.data.info.unfinished:
            return "unfinished"
        return str(self.data.info.manifest.get("status") or "?")  # as recorded; damage is in warnings

    @property
    def controllers(self) -> list[str]:
        """The controller labels, in scenario order."""
        return self.data.labels

    @property
    def warnings(self) -> list[str]:
        """What reading noticed: files edited or cut since the run, metrics recomputed, a log without footer."""
        return self.data.warnings

    @property
    def recomputed(self) -> bool:
        """True when metrics.json was missing and :attr:`metrics` were recomputed from the log."""
        return self.data.recomputed

    @property
    def log(self) -> "LogData":
        """The whole signal log (read on first use, once)."""
        return load_log(self.data)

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
        name = self.data.resolved.get("name") or self.data.info.scenario_name
        return (f"Run({self.id!r}, scenario={name!r}, status={self.status!r}, "
                f"controllers={self.controllers!r}, path={str(self.path)!r})")


# ----------------------------------------------------------------------------- RUN arguments


def resolve_run(spec: str, root: Path) -> rs.RunInfo:
    """A RUN argument, for every command: what :func:`ftclab.store.runstore.resolve_run` accepts
    (an id, a unique prefix, ``latest``, ``latest~N``, a run directory), ``name:N`` and ``tag:T``
    (the one run with that name or tag), and the id (or a unique prefix) of a campaign's run.

    RunError when nothing or more than one run fits (the matches listed).
    """
    text = spec.strip()
    for prefix, key in (("name:", "name"), ("tag:", "tags")):
        if text.startswith(prefix):
            return _by_annotation(text[len(prefix):], key, root, spec)
    try:
        info = rs.resolve_run(text, root)
    except RunError as err:
        if not err.message.startswith("no such run in"):
            raise
        found = _campaign_run(text, root)
        if found is None:
            raise
        return found
    if text != info.run_id and not text.startswith("latest") and os.sep not in text and not os.path.isdir(text):
        # a prefix of a top-level run: campaign runs that share it make it ambiguous too
        others = _campaign_hits(text, root)
        if others:
            raise RunError(f"ambiguous: {1 + len(others)} runs start with it: "
                           f"{_shown([info.run_id] + [f'{h.parent.name}/{h.name}' for h in others])}", run=text)
    return info


def _shown(ids: list[str]) -> str:
    return ", ".join(ids[:5]) + (f", ... ({len(ids)} in all)" if len(ids) > 5 else "")


def _by_annotation(value: str, key: str, root: Path, spec: str) -> rs.RunInfo:
    from ftclab.store.index import open_index

    what = "name" if key == "name" else "tag"
    if not value:
        raise RunError(f"empty {what} after '{what}:'", run=spec)
    with open_index(root) as idx:
        values = idx.values([key])
        entries = idx.entries
    hits = [e for e in entries
            if (values[e.rel].get(key) == value if key == "name" else value in (values[e.rel].get(key) or []))]
    if len(hits) == 1:
        return rs.resolve_run(str(hits[0].path), root)
    if hits:
        raise RunError(f"ambiguous: {len(hits)} runs have the {what} {value!r}: {_shown([e.rel for e in hits])}"
                       + (" (use a run id)" if key == "name" else " (use a run id, or --where 'tags has ...')"),
                       run=spec)
    import difflib

    known = sorted({v for e in entries for v in ([values[e.rel].get(key)] if key == "name"
                                                 else values[e.rel].get(key) or []) if isinstance(v, str)})
    near = difflib.get_close_matches(value, known, n=3, cutoff=0.6)
    hint = f" (did you mean {', '.join(near)}?)" if near else (
        f"; {what}s: {_shown(known)}" if known else f"; no run has a {what} yet")
    raise RunError(f"no run has the {what} {value!r} in {root}/{hint}", run=spec)


def _campaign_hits(text: str, root: Path) -> list[Path]:
    """The campaign runs whose id starts with ``text`` (campaign directories' listings only)."""
    if os.sep in text or not rs.is_dir(root):
        return []
    hits: list[Path] = []
    try:
        camps = [Path(e.path) for e in os.scandir(root)
                 if not e.name.startswith(".") and e.is_dir() and os.path.isfile(os.path.join(e.path, rs.CAMPAIGN_MARK))]
        for c in camps:
            hits += [Path(e.path) for e in os.scandir(c) if e.name.startswith(text) and rs.looks_like_run_id(e.name)
                     and e.is_dir()]
    except OSError:
        return []
    return hits


def _campaign_run(text: str, root: Path) -> rs.RunInfo | None:
    """The one campaign run whose id is ``text`` or starts with it (None when none or several).

    Reads the campaign directories' listings only (no index: a mistyped id changes nothing on disk).
    """
    if os.sep in text or not rs.is_dir(root):
        return None
    hits = _campaign_hits(text, root)
    exact = [h for h in hits if h.name == text]
    if len(exact) == 1 or len(hits) == 1:
        return rs.resolve_run(str((exact or hits)[0]), root)
    if hits:
        raise RunError(f"ambiguous: {len(hits)} campaign runs start with it: "
                       f"{_shown([f'{h.parent.name}/{h.name}' for h in hits])}", run=text)
    return None


def open_run(ref: str | os.PathLike[str], runs_dir: str | os.PathLike[str] | None = None) -> Run:
    """A stored run by id, unique id prefix, ``latest``, ``latest~N``, run directory path,
    ``name:N`` or ``tag:T`` (see :func:`resolve_run`).

    ``runs_dir``: where ids are looked up; default ``$FTCLAB_RUNS_DIR``, else ``./runs`` (like
    the CLI). A ``pathlib.Path`` is always taken as a run directory. Raises RunError (unknown,
    ambiguous or incomplete run) or LogError (its log is unreadable and metrics.json missing).
    """
    text = os.fspath(ref)
    if not isinstance(ref, str) and not os.path.dirname(text):
        text = os.path.join(os.curdir, text)  # a bare Path("name") is a directory, not an id
    info = resolve_run(text, rs.runs_dir(runs_dir))
    return Run(load_run(info, signals=False))


def find_runs(where: str | None = None, *, sort: str | None = None, limit: int | None = None,
              campaign: str | None = None, runs_dir: str | os.PathLike[str] | None = None) -> list[Run]:
    """The runs that fit a query, as ``ftclab runs --where/--sort/--limit/--campaign`` selects them
    (the language: docs/runs.md), campaigns' runs included; each a :class:`Run` (files read on demand).

    ``campaign``: a campaign's id (exact). Raises QueryError (a FtclabError) for a malformed
    expression or an unknown key, RunError for a run that cannot be read.
    """
    from ftclab.store.index import open_index, select_runs

    root = rs.runs_dir(runs_dir)
    with open_index(root) as idx:
        entries = select_runs(idx, where=where, sort=sort, limit=limit, campaign=campaign)
    return [Run(load_run(rs.resolve_run(str(e.path), root), signals=False)) for e in entries]


__all__ = ["RunData", "Run", "open_run", "find_runs", "resolve_run", "load_run", "load_log", "read_scenario", "recompute_metrics"]
