"""Re-running a stored run exactly, and checking that it was: ``ftclab rerun REF [--verify]``.

:func:`plan_rerun` plans a new run of a stored run's resolved scenario (``scenario.toml``: every
value the run used, with only the controllers it ran), after loading the plugin files the run used
from the copies stored with it (``plugins/``, checked against the manifest's sha256), recording the original's ``--set``
overrides and ``--only`` selection in the new manifest as they were (they are already part of the
resolved scenario, so they are not applied again) and the original's id as ``rerun_of``.
:func:`provenance_changes` says what differs between the code and packages that made the two runs
(git commit, dirty flag, package and Python versions). :func:`verify` compares every logged signal
and every metric of the two runs.

Signals are compared through the per-channel digests (:mod:`ftclab.store.digest`): the new run's
were computed while it wrote its log, so its log is not decoded unless a signal differs (then both
are, to say by how much and when). The original's log is decoded once, to check it still holds what
its manifest's digests record (an edited log or manifest is a difference, not a reproduction); a run
written before digests existed is compared array by array.

Metrics are compared value for value (floats exactly), leaving out ``wall_time`` (how long the
simulation took, not what it computed).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from ftclab.errors import RunError
from ftclab.sim import signals as sg
from ftclab.store import runstore as rs
from ftclab.store.digest import DIGESTS_KEY, log_digests
from ftclab.store.reader import Run, load_log

__all__ = ["RERUN_OF_KEY", "SignalDifference", "MetricDifference", "Verification", "load_stored_plugins",
           "plan_rerun", "provenance_changes", "verify"]

RERUN_OF_KEY = "rerun_of"
"""The manifest key of a rerun: the id of the run it re-ran."""

#: Metric keys that measure the computer, not the result: left out of the comparison.
TIMING_KEYS = frozenset({"wall_time"})

_FAULTS = sg.FAULTS_ACTIVE.name


def load_stored_plugins(original: Run) -> list[str]:
    """Load the plugin files the original run used, from the copies stored with it (``plugins/``),
    each checked against the sha256 its manifest records; returns the controller types they define.

    Raises RunError (a copy missing or edited, or none stored because the file changed while the run
    was made) or PluginError (the copy fails to load).
    """
    import hashlib

    from ftclab.sim.registry import load_file

    info = original.info
    types: list[str] = []
    for entry in info.manifest.get("plugins") or []:
        stored, want = entry.get("file"), entry.get("sha256")
        if not stored:
            raise RunError(f"plugins: the code of {entry.get('source')} was not stored with the run (the file "
                           "changed while the run was made): the run cannot be re-run exactly", run=info.run_id)
        path = info.path / stored
        try:
            text = rs.read_file(path, 4 << 20)
        except FileNotFoundError:
            raise RunError("missing: the run's copy of a plugin file it used", file=str(path)) from None
        if hashlib.sha256(text).hexdigest() != want:
            raise RunError(f"does not match the manifest's sha256 ({str(want)[:12]}…): the plugin copy was edited "
                           "after the run", file=str(path))
        types += load_file(path).controllers
    return types


def plan_rerun(original: Run) -> Any:
    """The :class:`~ftclab.store.runner.Plan` of a new run of ``original``'s resolved scenario, its
    stored plugin files loaded first (:func:`load_stored_plugins`).

    Raises ScenarioError (the stored scenario no longer validates, e.g. a controller type this
    ftclab lacks), RunError or PluginError.
    """
    from ftclab.store.runner import plan_run

    load_stored_plugins(original)
    info = original.info
    path = info.path / rs.SCENARIO_FILE
    copy = stored_urdf(original)
    if copy is None:
        plan = plan_run(path)
    else:  # the arm read from the run's copy of its URDF; the scenario still names the original file
        import hashlib

        from ftclab.sim.scenario import resolved_dict, resolved_toml, toml_value

        plan = plan_run(path, overrides=[f"plant.urdf={toml_value(str(copy[0]))}"])
        plan.scenario.plant.urdf = copy[1]
        text = resolved_toml(plan.scenario, plan.controllers)
        plan = dataclasses.replace(plan, resolved=resolved_dict(plan.scenario, plan.controllers), resolved_toml=text,
                                   scenario_hash=f"sha256:{hashlib.sha256(text.encode('utf-8')).hexdigest()}")
    sc = info.manifest.get("scenario") or {}
    # the original's --set and --only are in its resolved scenario already: recorded, not applied again
    return dataclasses.replace(plan, overrides=list(sc.get("overrides") or []), only=list(sc.get("only") or []))


def stored_urdf(original: Run) -> tuple[Any, str] | None:
    """(the run's copy of the user's URDF its plant was read from, the path its scenario names), checked
    against the sha256 its manifest records; None for a run with no URDF of its own (a shipped robot, a
    planar arm, or a run made before copies were kept). Raises RunError when the copy is missing or edited."""
    import hashlib

    info = original.info
    entries = info.manifest.get("urdf") or []
    if not entries:
        return None
    entry = entries[0]
    path = info.path / str(entry.get("file"))
    try:
        text = rs.read_file(path, 64 << 20)
    except FileNotFoundError:
        raise RunError("missing: the run's copy of the URDF file its plant was read from", file=str(path)) from None
    if hashlib.sha256(text).hexdigest() != entry.get("sha256"):
        raise RunError(f"does not match the manifest's sha256 ({str(entry.get('sha256'))[:12]}…): the URDF copy "
                       "was edited after the run", file=str(path))
    from ftclab.sim.scenario import read_toml

    named = (read_toml(info.path / rs.SCENARIO_FILE).get("plant") or {}).get("urdf")
    return path.resolve(), str(named if named is not None else entry.get("source"))


# ----------------------------------------------------------------------------- provenance


def _commit(git: Any) -> str:
    if not isinstance(git, Mapping):
        return "no git repository"
    c = git.get("commit")
    return str(c)[:12] if c else "no commit"


def _dirty(git: Any) -> str:
    if not isinstance(git, Mapping) or git.get("dirty") is None:
        return "unknown"
    return "dirty" if git["dirty"] else "clean"


def provenance_changes(original: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """One line per difference in what made the runs: git commit, dirty flag (of the working
    directory's repository, and of ftclab's own when it is another), package versions with Python's.
    Empty when both runs were made by the same code and packages (as far as the manifests tell)."""
    lines = []
    for key, what in (("git", "git"), ("ftclab_git", "ftclab's git")):
        a, b = original.get(key), new.get(key)
        if a is None and b is None:
            continue
        if _commit(a) != _commit(b):
            lines.append(f"{what} commit differs: the original was made at {_commit(a)}, this run at {_commit(b)}")
        if _dirty(a) != _dirty(b):
            lines.append(f"{what} dirty flag differs: the original's work tree was {_dirty(a)}, this run's is {_dirty(b)}")
    va = dict(original.get("versions") or {})
    vb = dict(new.get("versions") or {})
    va["python"] = (original.get("python") or {}).get("version")
    vb["python"] = (new.get("python") or {}).get("version")
    changed = [f"{k} {va.get(k) or 'absent'} → {vb.get(k) or 'absent'}" for k in dict.fromkeys([*va, *vb])
               if va.get(k) != vb.get(k)]
    if changed:
        lines.append(f"package versions differ (original → this run): {', '.join(changed)}")
    return lines


# ----------------------------------------------------------------------------- verification


@dataclass(frozen=True)
class SignalDifference:
    """The first logged signal of two runs that differs."""

    label: str  # the controller
    signal: str  # "t", "q", ..., "faults_active"
    reason: str  # what differs, one sentence
    max_abs: float | None = None  # max |rerun - original| over the common steps (inf: a NaN on one side)
    t: float | None = None  # the original's time of that maximum [s]
    column: int | None = None  # its column (joint, or fault, from 0)
    t_first: float | None = None  # the original's time of the first differing step [s]

    def line(self) -> str:
        where = f"{self.label}.{self.signal}" + ("" if self.column is None else f"[{self.column}]")
        if self.max_abs is None:
            return f"{where}: {self.reason}"
        return (f"{where}: {self.reason}: max |Δ| = {self.max_abs:.3g} at t = {self.t:.6g} s"
                f" (first differs at t = {self.t_first:.6g} s)")


@dataclass(frozen=True)
class MetricDifference:
    """The first metric of two runs that differs: its dotted path in metrics.json and both values."""

    path: str  # "inftsmc.overall.rmse_late"
    original: Any
    rerun: Any

    def line(self) -> str:
        a, b = self.original, self.rerun
        if _is_num(a) and _is_num(b):
            return f"metric {self.path}: original {a!r}, rerun {b!r} (Δ = {b - a:.3g})"
        return f"metric {self.path}: original {a!r}, rerun {b!r}"  # _ABSENT shows as "absent"


@dataclass(frozen=True)
class Verification:
    """What :func:`verify` found: exact, or the first signal and the first metric that differ."""

    signals: int  # (controller, signal) pairs compared
    metrics: int  # metric values compared
    method: str  # "digests" (the original's manifest has them) or "logs" (both logs decoded)
    signal: SignalDifference | None
    metric: MetricDifference | None

    @property
    def exact(self) -> bool:
        return self.signal is None and self.metric is None

    def lines(self) -> list[str]:
        """"reproduced exactly: …", else one line per first difference (the signal's, the metric's)."""
        if self.exact:
            how = "per-channel digests" if self.method == "digests" else "the decoded logs (the original has no digests)"
            return [f"reproduced exactly: {self.signals} logged signals (by {how}) and {self.metrics} metrics equal"]
        out = []
        if self.signal is not None:
            out.append(f"differs: first signal {self.signal.line()}")
        if self.metric is not None:
            out.append(f"differs: first {self.metric.line()}")
        return out

    def as_dict(self) -> dict[str, Any]:
        return {"exact": self.exact, "signals": self.signals, "metrics": self.metrics, "method": self.method,
                "signal": None if self.signal is None else dataclasses.asdict(self.signal),
                "metric": None if self.metric is None else {"path": self.metric.path,
                                                            "original": _jsonable(self.metric.original),
                                                            "rerun": _jsonable(self.metric.rerun)}}


def _signal_order(names: Any) -> list[str]:
    from ftclab.store.mcaplog import SIGNALS

    order = [sg.T.name, *SIGNALS, _FAULTS]
    names = set(names)
    return [n for n in order if n in names] + sorted(names - set(order))


def verify(original: Run, new: Run) -> Verification:
    """Compare every logged signal and metric of ``new`` (a rerun) with ``original``.

    Signals in scenario order of the controllers, then log order (t, q, …, faults_active); the
    first that differs is reported with its largest absolute difference and when. Raises LogError
    when a log cannot be read.
    """
    recorded = original.info.manifest.get(DIGESTS_KEY)
    fresh = new.info.manifest.get(DIGESTS_KEY)
    orig_log = load_log(original)
    stored = log_digests(orig_log.controllers)  # what the original's log holds now
    if not isinstance(fresh, Mapping):  # a rerun is written by this code: it has digests, unless edited
        fresh = log_digests(load_log(new).controllers)
    method = "digests" if isinstance(recorded, Mapping) else "logs"
    labels = list(dict.fromkeys([*original.labels, *stored, *fresh]))
    checked = 0
    first: SignalDifference | None = None
    for label in labels:
        a_d, b_d = stored.get(label), fresh.get(label)
        r_d = recorded.get(label) if isinstance(recorded, Mapping) else None
        if a_d is None or b_d is None:
            first = SignalDifference(label, sg.T.name, f"logged by the {'rerun' if a_d is None else 'original'} only")
            break
        for name in _signal_order([*a_d, *b_d, *(r_d or {})]):
            checked += 1
            a, b = a_d.get(name), b_d.get(name)
            r = (r_d or {}).get(name) if r_d is not None else a
            if a is not None and a == b and r == a:
                continue
            first = _locate(label, name, original, new, a, b, r)
            break
        if first is not None:
            break
    mdiff, mcount = _first_metric_difference(original.metrics, new.metrics)
    return Verification(signals=checked, metrics=mcount, method=method, signal=first, metric=mdiff)


def _locate(label: str, name: str, original: Run, new: Run, stored: str | None, fresh: str | None,
            recorded: str | None) -> SignalDifference:
    """How a signal whose digests differ differs: decode the rerun's log and compare the arrays."""
    import numpy as np

    if recorded is None and stored is not None and isinstance(original.info.manifest.get(DIGESTS_KEY), Mapping):
        return SignalDifference(label, name, "the original's log holds it, its manifest has no digest of it "
                                             "(the manifest was edited after the run)")
    if stored is None or fresh is None:
        if stored is None and recorded is not None:
            return SignalDifference(label, name, "in the original's manifest digests but not in its log "
                                                 "(the log was replaced after the run)")
        return SignalDifference(label, name, f"logged by the {'rerun' if stored is None else 'original'} only")
    a = original.log.controllers[label][name] if original.log is not None else None
    b = load_log(new).controllers[label][name]
    tampered = "" if recorded == stored else \
        "the original's log no longer matches its manifest's digest (edited after the run); "
    if a is None:  # pragma: no cover - load_log(original) ran in verify
        return SignalDifference(label, name, tampered + "differs")
    a2 = a.reshape(a.shape[0], -1).astype(np.float64)
    b2 = b.reshape(b.shape[0], -1).astype(np.float64)
    if a2.shape[1] != b2.shape[1]:
        return SignalDifference(label, name, f"{tampered}{a2.shape[1]} columns in the original, "
                                             f"{b2.shape[1]} in the rerun")
    steps = "" if a2.shape[0] == b2.shape[0] else \
        f"{a2.shape[0]} steps in the original, {b2.shape[0]} in the rerun; over the first {min(len(a2), len(b2))}"
    k = min(a2.shape[0], b2.shape[0])
    x, y = a2[:k], b2[:k]
    with np.errstate(invalid="ignore"):
        d = np.abs(y - x)
    nan_a, nan_b = np.isnan(x), np.isnan(y)
    d[nan_a & nan_b] = 0.0
    d[nan_a ^ nan_b] = np.inf
    t_orig = original.log.controllers[label][sg.T.name] if original.log is not None else np.arange(k, dtype=float)
    if k == 0 or not np.any(d > 0):
        if steps:
            return SignalDifference(label, name, f"{tampered}{steps} steps the values are equal")
        if recorded != stored and stored == fresh:
            return SignalDifference(label, name, "the original manifest's digest does not match its log, "
                                                 "which the rerun reproduces exactly (the manifest was edited)")
        return SignalDifference(label, name, f"{tampered}the values are equal but not their bits (±0, NaN payloads)")
    row, col = np.unravel_index(int(np.argmax(d)), d.shape)
    first_row = int(np.argmax(np.any(d > 0, axis=1)))
    reason = tampered + (steps or "values differ")
    return SignalDifference(label, name, reason, max_abs=float(d[row, col]), t=float(t_orig[row]),
                            column=int(col) if a.ndim == 2 else None, t_first=float(t_orig[first_row]))


class _Absent:
    def __repr__(self) -> str:
        return "absent"


_ABSENT: Any = _Absent()


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _leaves(data: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted path, value) of every value of a metrics mapping, lists element by element."""
    if isinstance(data, Mapping):
        for k, v in data.items():
            if k in TIMING_KEYS:
                continue
            yield from _leaves(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _leaves(v, f"{prefix}.{i}")
    else:
        yield prefix, data


def _same(a: Any, b: Any) -> bool:
    if _is_num(a) and _is_num(b):
        return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))
    return type(a) is type(b) and a == b


def _first_metric_difference(original: Mapping[str, Any], new: Mapping[str, Any]) -> tuple[MetricDifference | None, int]:
    a = dict(_leaves(original))
    b = dict(_leaves(new))
    first: MetricDifference | None = None
    for path in dict.fromkeys([*a, *b]):
        x, y = a.get(path, _ABSENT), b.get(path, _ABSENT)
        if first is None and (x is _ABSENT or y is _ABSENT or not _same(x, y)):
            first = MetricDifference(path, x, y)
    return first, len(set(a) | set(b))


def _jsonable(v: Any) -> Any:
    return None if v is _ABSENT else v

