"""The index of a runs directory: a cache of every run's queryable values, in ``runs/.index.sqlite``.

A cache only: the run directories stay the source of truth, and the index is brought up to date
with them at every use (:func:`open_index`). At every query each run directory is checked by its
inode and mtime (which every atomic write, new, renamed or removed file changes) and by its
annotations.toml (the file edited by hand, perhaps in place): 2 stats a run
(:func:`quick_fingerprint`); a run new or changed so is read again, a run gone leaves the index.
The runs a query returns are then checked file by file (inode, size, mtime, ctime of
manifest.json, scenario.toml, metrics.json, annotations.toml, signals.mcap: :func:`fingerprint`)
and read again if one was edited in place: what ``ftclab runs`` shows is always what the files
say; only the choice of runs can miss an in-place edit (not a rename) of a run it does not show,
until that run's directory changes or it is shown once. A missing, corrupt or other-format index
is rebuilt from the run directories; one that cannot be written (a read-only store) is built in
memory for the command.

A run is read from its record (``record.json``, written when the run ended:
:func:`ftclab.store.runstore.write_record`) when the record's digest checks and the files it
describes are those it was written with (or, copied, pass the run's checks with the manifest it
was made with); else from its files, as runs of an older ftclab are (:func:`record`).

Layout (SQLite, the standard library's ``sqlite3``): one row per run (its path relative to the
runs directory, its fingerprint, its sort stamp) and one row per (run, key, value), keys being
those of :mod:`ftclab.store.query` (``status``, ``scenario.sim.mode``, ``metrics.inftsmc.rmse``, …)
plus display-only keys starting with ``_``. A query reads only the keys it names, then the shown
runs' values.

Concurrency: ``ftclab run`` never touches the index (concurrent runs cannot corrupt it); readers
update it in SQLite transactions (with a busy timeout), holding a shared ``flock`` on
``.index.lock``; replacing a corrupt index takes that lock exclusively, so no writer is inside
the old file (or its journal) when it is replaced. Two readers updating the same run write the
same rows; the stored fingerprint always belongs to data read after it, so a race only makes the
next query read that run again.

Campaign runs (``runs/<campaign>/<run_id>/``) are indexed with their campaign's id.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import sqlite3
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

from ftclab.errors import RunError
from ftclab.store import runstore as rs
from ftclab.store.annotations import ANNOTATIONS_FILE, read_annotations
from ftclab.store.query import KnownKeys
from ftclab.store.reader import Run

INDEX_FILE = ".index.sqlite"
LOCK_FILE = ".index.lock"
INDEX_FORMAT = "5"
"""Bumped when :func:`record` changes what it stores: an index of another format is rebuilt."""

FINGERPRINT_FILES = (rs.MANIFEST_FILE, rs.SCENARIO_FILE, rs.METRICS_FILE, ANNOTATIONS_FILE, rs.SIGNALS_FILE,
                     rs.RECORD_FILE)

#: Runs read by worker processes when at least this many must be (re)read (a rebuild).
PARALLEL_AT = 400
BUSY_TIMEOUT_S = 30.0


# ----------------------------------------------------------------------------- scanning


def _stats(path: str) -> dict[str, tuple[int, int, int, int] | None]:
    """name -> (inode, size, mtime_ns, ctime_ns) of each of :data:`FINGERPRINT_FILES` (None: missing)."""
    out: dict[str, tuple[int, int, int, int] | None] = {}
    stat = os.stat
    for name in FINGERPRINT_FILES:
        try:
            st = stat(f"{path}/{name}")
        except OSError:
            out[name] = None
            continue
        out[name] = (st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    return out


def _fingerprint(stats: dict[str, tuple[int, int, int, int] | None]) -> int:
    parts: list[int] = []
    for name in FINGERPRINT_FILES:
        st = stats[name]
        if st is None:
            parts.append(-1)
        else:
            parts += st
    return hash(tuple(parts))


def fingerprint(path: str) -> tuple[int, bool]:
    """(the fingerprint of a run directory's files, whether it holds any of them).

    The hash of their inodes, sizes, mtimes and ctimes (-1 for a missing file): Python's hash of a
    tuple of ints is the same in every process (only str and bytes hashes are salted), 64 bits.
    """
    stats = _stats(path)
    return _fingerprint(stats), any(v is not None for v in stats.values())


def quick_fingerprint(path: str) -> int:
    """What is checked of every run at every query: the directory (its inode and mtime: any file
    written atomically, created, renamed or removed in it changes them) and annotations.toml, the
    file meant to be edited by hand (in place, too). 2 stats, not 5: :meth:`Index.verify` checks the
    shown runs' files one by one (:func:`fingerprint`)."""
    d = os.stat(path)
    try:
        a = os.stat(path + "/" + ANNOTATIONS_FILE)
        ann: tuple[int, ...] = (a.st_ino, a.st_size, a.st_mtime_ns, a.st_ctime_ns)
    except OSError:
        ann = (-1,)
    return hash((d.st_ino, d.st_mtime_ns, *ann))


Kinds = dict[str, tuple[int, str]]
"""rel -> (quick fingerprint, "run" | "campaign" | "other") of the directories scanned last time."""


def _kind(path: str, name: str, campaign: str | None) -> str:
    if any(os.path.lexists(f"{path}/{f}") for f in (rs.MANIFEST_FILE, rs.SCENARIO_FILE, rs.METRICS_FILE,
                                                     rs.SIGNALS_FILE)):
        return "run" if rs.looks_like_run_id(name) or rs.is_run_dir(Path(path)) else "other"
    if campaign is None and os.path.isfile(f"{path}/{rs.CAMPAIGN_MARK}"):
        return "campaign"
    return "other"


def scan(root: Path, kinds: Kinds | None = None) -> tuple[list[Run], Kinds]:
    """Every finished run under ``root`` and in its campaigns' directories (``list_runs``' rule),
    and what each directory is; a directory whose quick fingerprint is the one in ``kinds`` is
    not looked into again (what it is cannot have changed). Each run a :class:`Run` of which
    nothing is read yet, its ``rel``, ``campaign`` and ``fp`` (the quick fingerprint) set."""
    out: list[Run] = []
    seen: Kinds = {}
    _scan_dir(root, None, out, kinds or {}, seen)
    return out, seen


def _scan_dir(d: Path, campaign: str | None, out: list[Run], kinds: Kinds, seen: Kinds) -> None:
    try:
        it = os.scandir(d)
    except OSError:
        return
    base = str(d)
    with it:
        for e in it:
            name = e.name
            if name.startswith("."):
                continue
            try:
                if not e.is_dir():
                    continue
                path = f"{base}/{name}"
                qfp = quick_fingerprint(path)
            except OSError:
                continue
            rel = name if campaign is None else f"{campaign}/{name}"
            prev = kinds.get(rel)
            kind = prev[1] if prev is not None and prev[0] == qfp else _kind(path, name, campaign)
            seen[rel] = (qfp, kind)
            if kind == "run":
                out.append(Run(name, path, rel=rel, campaign=campaign, fp=qfp))
            elif kind == "campaign":
                _scan_dir(Path(path), name, out, kinds, seen)


# ----------------------------------------------------------------------------- one run's record


def flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    """Dotted keys of a TOML/JSON value: tables by key, lists of tables by index, other lists whole."""
    if isinstance(value, dict):
        for k, v in value.items():
            flatten(f"{prefix}.{k}", v, out)
    elif isinstance(value, list) and any(isinstance(x, (dict, list)) for x in value):
        for i, v in enumerate(value):
            flatten(f"{prefix}.{i}", v, out)
    else:
        out[prefix] = value


def metric_values(metrics: dict[str, Any], out: dict[str, Any]) -> None:
    """``metrics.<label>.<metric>`` (overall or top-level values, :data:`ftclab.sim.metrics.METRICS`)
    and ``metrics.<label>.<metric>.<joint>`` (per-joint values and per-joint lists)."""
    from ftclab.sim.metrics import METRICS

    for label, m in metrics.items():
        if not isinstance(m, dict):
            continue
        overall = m.get("overall") if isinstance(m.get("overall"), dict) else {}
        per_joint = m.get("per_joint") if isinstance(m.get("per_joint"), dict) else {}
        for name, info in METRICS.items():
            v = m.get(name) if info.scope == "top" else overall.get(name)
            if v is None:
                continue
            if isinstance(v, (dict, str)) and name != "status":
                continue  # not a metric's value (a hand-edited file): the status says modified
            out[f"metrics.{label}.{name}"] = v
            if isinstance(v, list):
                for j, x in enumerate(v):
                    out[f"metrics.{label}.{name}.{j}"] = x
        for name, values in per_joint.items():
            if name in METRICS and isinstance(values, list):
                for j, x in enumerate(values):
                    out[f"metrics.{label}.{name}.{j}"] = x


def run_values(run_id: str, manifest: dict[str, Any], scenario: dict[str, Any] | None,
               metrics: dict[str, Any] | None) -> dict[str, Any]:
    """What the index keeps of a run that its files say (the rest, :func:`record` adds: where it
    is, its annotations, what the checks found): the top keys from the manifest, ``scenario.…``
    from the resolved scenario, ``metrics.…`` from metrics.json. One definition for both ways a
    run is read: from its record (written with these at the run's end) and from its files."""
    ctrls = manifest.get("controllers") if isinstance(manifest.get("controllers"), dict) else {}
    sc = manifest.get("scenario") if isinstance(manifest.get("scenario"), dict) else {}
    out: dict[str, Any] = {
        "id": run_id,
        "status": str(manifest.get("status") or "?"),
        "started": manifest.get("started_at"),
        "wall": manifest.get("wall_time"),
        "controllers": list(ctrls),
        "overrides": list(sc.get("overrides") or []),
        "_scenario": rs.scenario_name(run_id, manifest),
        "_ctrl": {k: v.get("status") for k, v in ctrls.items()},
        "_ended": manifest.get("ended_at"),
    }
    if scenario is not None:
        flatten("scenario", scenario, out)
    if metrics:
        metric_values(metrics, out)
    return out


def record(entry: Run, stats: dict[str, Any] | None = None) -> dict[str, Any]:
    """What the index keeps of one run: the query keys and the display-only ``_`` keys.

    Read from the run's record (``record.json``, written when the run ended) when its digest checks
    and the files it describes are the ones it was written with (``stats``: :func:`_stats` of the
    run, taken by the caller before), else from the run's files (a run of an older ftclab, a copied
    run whose checks pass, a record cut or edited, a run whose files were changed: then the checks
    say damaged or modified, as ``ftclab runs`` always did). Never raises for a damaged run: what
    cannot be read is said in ``_error`` / ``_warnings``.
    """
    out = _from_record(entry, _stats(entry.where) if stats is None else stats)
    if out is None:
        out = _from_files(entry)
    out["campaign"] = entry.campaign
    out["_path"] = entry.where
    try:
        a = read_annotations(entry.path)
        out.update(name=a.name, tags=list(a.tags), note=a.note)
    except RunError as err:
        out["_warnings"] = [str(err)]
    return out


def _from_record(entry: Run, stats: dict[str, Any]) -> dict[str, Any] | None:
    rec = rs.read_record(entry.path)
    if rec is None or rec.values.get("id") != entry.id:  # none, damaged, or another run's copied here
        return None
    if any(rec.files.get(name) != (list(stats[name]) if stats[name] else None) for name in rs.RECORDED_FILES):
        # not the files the record was written with (a copy: new inodes; or an edit): the checks
        # decide, and the manifest must be the one it was made with
        run = Run(entry.id, entry.where)
        if run.failure is not None or run.problems:
            return None
        try:
            if rs.sha256_bytes(rs.read_file(entry.path / rs.MANIFEST_FILE)) != rec.manifest:
                return None
        except (OSError, RunError):
            return None
    return {**rec.values, "_error": None, "_error_short": None, "_problems": []}


def _from_files(entry: Run) -> dict[str, Any]:
    # read through a Run of its own: the index's Run stays a reference (10,000 of them hold no files)
    from ftclab.sim.tomlinput import read_toml_file

    run = Run(entry.id, entry.where)
    path = run.path
    scenario: dict[str, Any] | None = None
    metrics: dict[str, Any] | None = None
    if run.failure is None:
        m = run.manifest
        sc = m.get("scenario") if isinstance(m.get("scenario"), dict) else {}
        sc_problem = any(p.file == rs.SCENARIO_FILE for p in run.problems)
        try:
            if not sc_problem and isinstance(sc.get("hash"), str):
                # the bytes ftclab wrote (the checks matched their hash): no need for the limits' pre-scan
                scenario = tomllib.loads(rs.read_file(path / rs.SCENARIO_FILE).decode("utf-8"))
            else:
                scenario = read_toml_file(path / rs.SCENARIO_FILE, rs.MAX_RUN_FILE_BYTES)
        except Exception:  # noqa: BLE001 - damaged or missing: the checks said so in the status
            pass
        try:
            metrics = rs.read_json(path / rs.METRICS_FILE)  # types checked where used (metric_values)
        except (OSError, RunError):  # the checks put it in the status (damaged), as ftclab runs showed it
            metrics = None
    out = run_values(run.id, run.manifest, scenario, metrics)
    out.update(status=run.status, _error=run.error, _error_short=run.error_short,
               _problems=[p.short for p in run.problems])
    return out


def _sort_stamp(entry: Run, rec: dict[str, Any]) -> str:
    started, rid = rs.sort_key(entry.id, str(rec.get("started") or ""))
    return f"{started}\x00{rid}\x00{entry.rel}"


Encoded = tuple[str, int, dict[str, Any]]
"""A run's record as stored: its sort stamp, its files' fingerprint and its values by key (:func:`_encode`)."""


def encoded(entry: Run) -> Encoded:
    stats = _stats(entry.where)  # before the files are read: a change meanwhile shows next time
    full = _fingerprint(stats)
    rec = record(entry, stats)
    return _sort_stamp(entry, rec), full, {k: _encode(v) for k, v in rec.items() if v is not None}


def _records(entries: Sequence[Run]) -> list[Encoded]:
    if len(entries) < PARALLEL_AT or (os.cpu_count() or 1) < 2:
        return [encoded(e) for e in entries]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    try:
        ctx = mp.get_context("fork")
    except ValueError:  # pragma: no cover - no fork: read them here
        return [encoded(e) for e in entries]
    import ftclab.sim.metrics  # noqa: F401  (imported once, before the fork)
    import ftclab.sim.tomlinput  # noqa: F401

    workers = min(os.cpu_count() or 2, 8)
    with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        return list(pool.map(encoded, entries, chunksize=max(16, len(entries) // (workers * 8))))


# ----------------------------------------------------------------------------- the database


_SCHEMA = """
CREATE TABLE meta (k TEXT PRIMARY KEY, v TEXT NOT NULL);
CREATE TABLE runs (rid INTEGER PRIMARY KEY AUTOINCREMENT, rel TEXT UNIQUE NOT NULL, fp INTEGER NOT NULL,
                   full INTEGER NOT NULL, sort TEXT NOT NULL);
CREATE TABLE dirs (rel TEXT PRIMARY KEY, fp INTEGER NOT NULL, kind TEXT NOT NULL);
CREATE TABLE keys (kid INTEGER PRIMARY KEY, name TEXT UNIQUE NOT NULL);
CREATE TABLE vals (rid INTEGER PRIMARY KEY);
"""
# vals: one row per run, one column c<kid> per key (added as keys appear: SQLite allows 2000): a
# query reads the columns it names from 10,000 rows; a rebuild inserts 10,000 rows, not 1.6 million
MAX_COLUMNS = 1990


def _encode(v: Any) -> Any:
    """A value as stored: numbers and strings as themselves, the rest (lists, true/false, big
    integers, inf/nan) as the UTF-8 bytes of its JSON (a BLOB: told apart from strings on reading)."""
    t = type(v)
    if t is str or (t is float and v - v == 0.0) or (t is int and -(1 << 63) <= v < (1 << 63)):
        return v  # the common cases first: ~160 values a run
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        return json.dumps(v, allow_nan=True).encode()
    if isinstance(v, int) and not -(1 << 63) <= v < (1 << 63):
        return json.dumps(v).encode()
    if isinstance(v, float) and not math.isfinite(v):
        return json.dumps(v, allow_nan=True).encode()
    return v


def _decode(v: Any) -> Any:
    return json.loads(v) if isinstance(v, bytes) else v


class _Corrupt(Exception):
    """The index file cannot be used: rebuild it."""


def _connect(path: str) -> sqlite3.Connection:
    con = sqlite3.connect(path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False)
    con.execute("PRAGMA synchronous = NORMAL")
    return con


def _code_stamp() -> str:
    """What the stored records depend on besides the runs: this module and the metric names
    (ftclab/sim/metrics.py), by size and mtime (a stat each: no numpy import to check it). An
    index made by other code is rebuilt, so a new metric is indexed for the runs that have it."""
    here = Path(__file__)
    parts = [INDEX_FORMAT]
    for p in (here, here.parent.parent / "sim" / "metrics.py"):
        try:
            st = p.stat()
            parts.append(f"{st.st_size}:{st.st_mtime_ns}")
        except OSError:
            parts.append("-")
    return "/".join(parts)


def metric_names() -> tuple[str, ...]:
    """The metric names (:data:`ftclab.sim.metrics.METRICS`; that module imports numpy)."""
    from ftclab.sim.metrics import METRICS

    return tuple(METRICS)


def _create(con: sqlite3.Connection, *, metrics: bool = True) -> None:
    """The tables, and the metric names (a query needs no numpy); ``metrics=False``: an index in
    memory, for one command, which looks the names up only if a query names a metric."""
    con.executescript(_SCHEMA)
    con.executemany("INSERT INTO meta VALUES (?, ?)", [
        ("format", _code_stamp()), ("metrics", json.dumps(list(metric_names()) if metrics else None)),
        ("created", rs.now_iso())])


@dataclass
class Index:
    """The index of one runs directory, up to date with its run directories at :func:`open_index`.

    ``entries``: every finished run (oldest first). Values are read with :meth:`values`.
    """

    root: Path
    con: sqlite3.Connection
    entries: list[Run]
    rids: dict[str, int]  # rel -> rid of the runs whose stored fingerprint is the scanned one
    local: dict[str, dict[str, Any]] = field(default_factory=dict)  # rel -> record read by this process
    persistent: bool = True
    updated: int = 0  # runs (re)read by open_index
    _kids: dict[str, int] | None = None
    _metrics: tuple[str, ...] | None = None  # None: looked up when a query names a metric
    _full: dict[str, int] = field(default_factory=dict)

    def verify(self, entries: Sequence[Run]) -> list[Run]:
        """Check these runs' files one by one (:func:`fingerprint`) and read again those changed in
        place since they were indexed (an edit that kept the directory as it was); returns them.

        ``ftclab runs`` verifies the runs it shows: what it prints is always what the files say.
        """
        stale = [e for e in entries if e.rel not in self.local and self._full.get(e.rel) != fingerprint(e.where)[0]]
        for e in stale:
            self.local[e.rel] = record(e)
        if stale and self.persistent:  # write them back for the next query (a cache: best effort)
            lock = _lock(self.root, exclusive=False)  # as open_index: no rebuild replaces the file meanwhile
            try:
                self.con.execute("COMMIT")
                _write(self.con, stale, _records(stale), ())
            except sqlite3.Error:
                pass
            finally:
                if lock is not None:
                    os.close(lock)
                if not self.con.in_transaction:
                    self.con.execute("BEGIN")
        return stale

    def kids(self) -> dict[str, int]:
        if self._kids is None:
            self._kids = dict(self.con.execute("SELECT name, kid FROM keys"))
        return self._kids

    def known(self) -> KnownKeys:
        names = self.kids()
        for rec in self.local.values():
            names = {**names, **{k: -1 for k in rec}}
        scenario = frozenset(k for k in names if k.startswith("scenario."))
        ctrls = frozenset(k.split(".")[1] for k in names if k.startswith("metrics.") and k.count(".") >= 2)
        return KnownKeys(scenario, ctrls, self._metrics if self._metrics is not None else metric_names,
                         len(self.entries))

    def values(self, keys: Iterable[str], entries: Sequence[Run] | None = None) -> dict[str, dict[str, Any]]:
        """rel -> {key: value} for ``keys``, of ``entries`` (default: every run); keys a run lacks are absent."""
        keys = list(dict.fromkeys(keys))
        wanted = self.entries if entries is None else entries
        out: dict[str, dict[str, Any]] = {e.rel: {} for e in wanted}
        kids = self.kids()
        present = [k for k in keys if k in kids]
        by_rid = {self.rids[e.rel]: e.rel for e in wanted if e.rel in self.rids}
        if present and by_rid:
            cols = ", ".join(f"c{kids[k]}" for k in present)
            if entries is None:
                rows: Iterable[Any] = self.con.execute(f"SELECT rid, {cols} FROM vals")
            else:
                rows = self._rows(f"SELECT rid, {cols} FROM vals WHERE rid IN ", list(by_rid))
            decoded: dict[bytes, Any] = {}  # the same few lists (tags: [], ["a"]) over and over
            for row in rows:
                rel = by_rid.get(row[0])
                if rel is None:
                    continue
                d = out[rel]
                for k, v in zip(present, row[1:]):
                    if v is None:
                        continue
                    if type(v) is bytes:
                        if v not in decoded:
                            decoded[v] = json.loads(v.decode())
                        v = decoded[v]  # shared between runs: the values are read, never changed
                    d[k] = v
        for e in wanted:
            rec = self.local.get(e.rel)
            if rec is not None:
                out[e.rel] = {k: rec[k] for k in keys if k in rec}
        return out

    def all_values(self, entries: Sequence[Run]) -> dict[str, dict[str, Any]]:
        """rel -> every stored key and value of these runs."""
        names = {f"c{v}": k for k, v in self.kids().items()}
        out: dict[str, dict[str, Any]] = {e.rel: {} for e in entries}
        by_rid = {self.rids[e.rel]: e.rel for e in entries if e.rel in self.rids}
        if by_rid:
            cur = self.con.execute("SELECT * FROM vals LIMIT 0")
            cols = [d[0] for d in cur.description]
            for row in self._rows("SELECT * FROM vals WHERE rid IN ", list(by_rid)):
                d = out[by_rid[row[0]]]
                for c, v in zip(cols[1:], row[1:]):
                    if v is not None and c in names:
                        d[names[c]] = _decode(v)
        for e in entries:
            if e.rel in self.local:
                out[e.rel] = dict(self.local[e.rel])
        return out

    def _rows(self, sql: str, rids: list[int]) -> Iterable[Any]:
        for i in range(0, len(rids), 500):
            part = rids[i:i + 500]
            yield from self.con.execute(f"{sql}({','.join('?' * len(part))})", part)

    def close(self) -> None:
        try:
            if self.con.in_transaction:
                self.con.execute("COMMIT")
        finally:
            self.con.close()

    def __enter__(self) -> "Index":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def open_index(root: Path, *, rebuild: bool = False) -> Index:
    """The index of ``root``, brought up to date with the run directories (see the module's doc).

    The returned index holds a read transaction until :meth:`Index.close`: the runs and values it
    gives belong together even while another process updates the file.
    """
    path = root / INDEX_FILE
    if rs.is_dir(root) and os.access(root, os.W_OK):
        for _ in range(3):
            try:
                if rebuild or not path.exists():
                    _rebuild(root)
                    rebuild = False
                lock = _lock(root, exclusive=False)  # no rebuild replaces the file while we write it
                try:
                    return _update(root, _connect(str(path)), persistent=True)
                finally:
                    if lock is not None:
                        os.close(lock)
            except (sqlite3.DatabaseError, _Corrupt, ValueError, KeyError, TypeError) as err:
                if isinstance(err, sqlite3.OperationalError) and _not_corruption(err):
                    break  # locked for BUSY_TIMEOUT_S, no space: the command goes on in memory
                rebuild = True  # corrupt, truncated, another format: build it again from the runs
            except OSError:
                break
    con = _connect(":memory:")
    _create(con, metrics=False)
    return _update(root, con, persistent=False)


def _not_corruption(err: sqlite3.OperationalError) -> bool:
    text = str(err).lower()
    return any(w in text for w in ("locked", "disk is full", "readonly", "read-only", "unable to open", "disk i/o"))


def _check_format(con: sqlite3.Connection) -> tuple[str, ...] | None:
    try:
        meta = dict(con.execute("SELECT k, v FROM meta"))
    except sqlite3.OperationalError as err:
        if _not_corruption(err):
            raise
        raise _Corrupt(str(err)) from None
    if meta.get("format") != _code_stamp():
        raise _Corrupt(f"format {meta.get('format')!r}")
    names = json.loads(meta["metrics"])
    return None if names is None else tuple(names)


def _update(root: Path, con: sqlite3.Connection, *, persistent: bool) -> Index:
    try:
        metrics = _check_format(con)
        con.execute("BEGIN")  # held until Index.close: the rows and values read belong together
        kinds = {rel: (fp, kind) for rel, fp, kind in con.execute("SELECT rel, fp, kind FROM dirs")}
        entries, seen = scan(root, kinds)
        now = {rel: (rid, fp, full, sort)
               for rid, rel, fp, full, sort in con.execute("SELECT rid, rel, fp, full, sort FROM runs")}
        scanned = {e.rel for e in entries}
        changed = [e for e in entries if e.rel not in now or now[e.rel][1] != e.fp]
        gone = [rel for rel in now if rel not in scanned]
        updated = len(changed)
        if changed or gone or seen != kinds:
            con.execute("COMMIT")  # no read lock while the runs are read: other writers go on
            _write(con, changed, _records(changed), gone, seen)
            con.execute("BEGIN")
            now = {rel: (rid, fp, full, sort)
                   for rid, rel, fp, full, sort in con.execute("SELECT rid, rel, fp, full, sort FROM runs")}
        rids = {e.rel: now[e.rel][0] for e in entries if e.rel in now and now[e.rel][1] == e.fp}
        local = {e.rel: record(e) for e in entries if e.rel not in rids}  # another process raced us
        sorts = {rel: v[3] for rel, v in now.items()}
        for e in entries:
            if e.rel in local:
                sorts[e.rel] = _sort_stamp(e, local[e.rel])
        entries = sorted(entries, key=lambda e: sorts.get(e.rel, ""))
        idx = Index(root, con, entries, rids, local, persistent, updated)
        idx._metrics = metrics
        idx._full = {rel: v[2] for rel, v in now.items()}
        idx.kids()
        return idx
    except BaseException:
        con.close()
        raise


def _write(con: sqlite3.Connection, changed: Sequence[Run], records: Sequence[Encoded],
           gone: Sequence[str], kinds: Kinds | None = None) -> None:
    con.execute("BEGIN IMMEDIATE")
    try:
        if kinds is not None:
            con.execute("DELETE FROM dirs")
            con.executemany("INSERT INTO dirs VALUES (?, ?, ?)", [(r, f, k) for r, (f, k) in kinds.items()])
        kids = dict(con.execute("SELECT name, kid FROM keys"))
        rels = [*gone, *(e.rel for e in changed)]
        for i in range(0, len(rels), 500):
            part = rels[i:i + 500]
            marks = ",".join("?" * len(part))
            con.execute(f"DELETE FROM vals WHERE rid IN (SELECT rid FROM runs WHERE rel IN ({marks}))", part)
            con.execute(f"DELETE FROM runs WHERE rel IN ({marks})", part)
        for _, _, values in records:  # a new key is a new column (and a key no other run had)
            for k in values:
                if k not in kids:
                    if len(kids) >= MAX_COLUMNS:
                        raise _Corrupt("too many keys for one table")  # pragma: no cover - rebuilt, then memory
                    kid = con.execute("INSERT INTO keys (name) VALUES (?)", (k,)).lastrowid
                    con.execute(f"ALTER TABLE vals ADD COLUMN c{kid}")
                    kids[k] = kid
        # one INSERT per set of keys (runs of one kind share theirs): no NULL-padding of the others
        groups: dict[tuple[str, ...], list[tuple[Any, ...]]] = {}
        for e, (sort, full, values) in zip(changed, records):
            rid = con.execute("INSERT INTO runs (rel, fp, full, sort) VALUES (?, ?, ?, ?)",
                              (e.rel, e.fp, full, sort)).lastrowid
            groups.setdefault(tuple(values), []).append((rid, *values.values()))
        for keys, rows in groups.items():
            cols = ", ".join(["rid", *(f"c{kids[k]}" for k in keys)])
            con.executemany(f"INSERT INTO vals ({cols}) VALUES ({','.join('?' * (len(keys) + 1))})", rows)
        con.execute("COMMIT")
    except BaseException:
        if con.in_transaction:
            con.execute("ROLLBACK")
        raise


def _lock(root: Path, *, exclusive: bool) -> int | None:
    """A flock on ``.index.lock`` (shared: updating the index; exclusive: replacing it), or None
    where it cannot be made (the index is then still safe from all but a replace)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover
        return None
    try:
        fd = os.open(root / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
    except OSError:
        pass
    return fd


def _rebuild(root: Path) -> None:
    """Build a new index file from the run directories and put it in place of the old one."""
    path = root / INDEX_FILE
    tmp = root / f"{INDEX_FILE}.{os.getpid()}.{secrets.token_hex(3)}.tmp"
    try:
        con = _connect(str(tmp))
        try:
            con.execute("PRAGMA journal_mode = OFF")  # a new file: on a failure it is thrown away
            con.execute("PRAGMA synchronous = OFF")  # fsync'ed once, below, before it replaces the old
            _create(con)
            entries, kinds = scan(root)
            _write(con, entries, _records(entries), (), kinds)
            con.execute("PRAGMA synchronous = NORMAL")
        finally:
            con.close()
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        lock = _lock(root, exclusive=True)  # no writer is inside the old file or its journal now
        try:
            for suffix in ("-journal", "-wal", "-shm"):
                try:
                    os.unlink(f"{path}{suffix}")
                except FileNotFoundError:
                    pass
            os.replace(tmp, path)
        finally:
            if lock is not None:
                os.close(lock)
    finally:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass


def rebuild_time(root: Path) -> float:
    """Seconds to rebuild the index of ``root`` from scratch (the bench)."""
    t0 = time.perf_counter()
    open_index(root, rebuild=True).close()
    return time.perf_counter() - t0


Entry = Run
"""Deprecated alias of :class:`ftclab.store.reader.Run`, for one release: the index's entries are
Runs (``Entry(rel, where, fp, campaign)`` is ``Run(id, where, rel=rel, fp=fp, campaign=campaign)``)."""

__all__ = ["INDEX_FILE", "Index", "Entry", "open_index", "scan", "record", "run_values", "flatten", "fingerprint"]


def select_runs(idx: Index, *, where: str | None = None, sort: str | None = None, limit: int | None = None,
                campaign: str | None = None) -> list[Run]:
    """The runs of an index that fit ``where`` (the query language, :mod:`ftclab.store.query`),
    in the order of ``sort`` (``KEY[:desc]``; default oldest first), at most ``limit`` of them (the
    most recent without ``sort``, the first with it), of the campaign ``campaign`` only if given.
    The runs returned are verified file by file (:meth:`Index.verify`).

    QueryError (one line, with the column) for a malformed expression or an unknown key.
    """
    from ftclab.store import query as q

    known = idx.known()
    tree = q.parse(where) if where is not None else None
    if tree is not None:
        q.check(tree, known)
    spec = q.parse_sort(sort, known) if sort is not None else None
    entries = [e for e in idx.entries if campaign is None or e.campaign == campaign]
    keys = [t.key for t in q.tests(tree)] if tree is not None else []
    if spec is not None:
        keys.append(spec.key)
    keys = [k for k in dict.fromkeys(keys) if k != "campaign"]
    for _ in range(3):  # the runs chosen are verified file by file; chosen again if one had changed
        values = idx.values(keys, None if len(entries) == len(idx.entries) else entries) if keys else {}

        def get(e: Run, key: str) -> Any:
            if key == "campaign":
                return e.campaign
            return values[e.rel].get(key)

        chosen = q.select(entries, get, where=tree, sort=spec, limit=limit)
        if not idx.verify(chosen):
            break
    return chosen


__all__ += ["select_runs"]
