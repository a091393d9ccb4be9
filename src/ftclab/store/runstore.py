"""Runs on disk: ids, the temporary directory of a run in progress, the manifest, the checks of a run's files.

Layout of a runs directory (``./runs`` by default, ``$FTCLAB_RUNS_DIR``, or ``--runs-dir``)::

    runs/
      20261212-153000-fault-3f9a/     a finished run (complete or interrupted)
        scenario.toml                 the fully resolved scenario, re-runnable as is
        manifest.json                 versions, git, hash, seed, command line, times, statuses,
                                      sizes of the log and scenario, checksum of the metrics
        metrics.json                  {controller label: metrics}
        signals.mcap                  every signal of every controller (ftclab.store.mcaplog)
        record.json                   what the index keeps of the run, written last (write_record)
      .tmp-20261212-153001-fault-a01c/  a run in progress (or one whose process was killed)

A run is written under ``.tmp-<id>`` and renamed to ``<id>`` when it is finalised, so a
directory without the ``.tmp-`` prefix is always a finished run. The id is reserved by creating
the temporary directory (``mkdir`` is atomic), so concurrent runs get distinct ids. The writer
holds an exclusive ``flock`` on that directory until it is finalised (the kernel drops it when the
writer dies, kill -9 included): :func:`pending_alive` tells a run in progress from a dead one's
leftovers by it, and ``ftclab tag``, ``rm`` and ``gc`` take the same lock (:func:`locked_dir`)
before they change a run, so they never touch a run another process is writing.

A stored run is read through :class:`ftclab.store.reader.Run` (the one reference to it), found
from what a user types by :func:`ftclab.store.resolve.resolve_run`.

This module is light (standard library and :mod:`ftclab.sim.tomlinput` only) so that ``ftclab runs`` and ``ftclab show`` start
fast.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import hashlib
import json
import os
import re
import secrets
import shutil
import stat
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from ftclab.errors import RunError
from ftclab.sim.tomlinput import NotRegular, Refused, file_type, open_regular, read_regular
from ftclab.store.schema import MANIFEST_SPEC, METRICS_SPEC, check_types

ENV_RUNS_DIR = "FTCLAB_RUNS_DIR"
DEFAULT_RUNS_DIR = "runs"
TMP_PREFIX = ".tmp-"

SCENARIO_FILE = "scenario.toml"
MANIFEST_FILE = "manifest.json"
METRICS_FILE = "metrics.json"
SIGNALS_FILE = "signals.mcap"
RECORD_FILE = "record.json"
"""The run's compact record (:func:`write_record`): what the index keeps of it, written when the run ends."""

MANIFEST_FORMAT = 1

_ID_RE = re.compile(r"^(\d{8})-(\d{6})-(.+)-([0-9a-f]{4,})$")


def runs_dir(option: str | os.PathLike[str] | None = None) -> Path:
    """The runs directory: the option, else ``$FTCLAB_RUNS_DIR``, else ``./runs``.

    Checked once here: a path the system refuses (a name too long, a loop of links, no permission)
    is a RunError naming it; a missing one is fine (``run`` creates it, the readers find no runs).
    """
    env = os.environ.get(ENV_RUNS_DIR)
    root = Path(option) if option else Path(env) if env else Path(DEFAULT_RUNS_DIR)
    try:
        os.stat(root)
    except (FileNotFoundError, NotADirectoryError):
        pass
    except OSError as err:
        raise RunError(f"cannot use the runs directory: {os_cause(err)}", file=str(root)) from None
    try:
        where = root.resolve()
    except (OSError, RuntimeError):
        return root
    for d in (where, *where.parents):  # new runs would land among a run's own files, which its checks own
        if is_run_dir(d):
            raise RunError(f"cannot use the runs directory: it is inside the run {d.name} ({d}); a run's "
                           "directory holds only that run's files", file=str(root))
    return root


def _slug(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-.") or "run"
    return s[:40]


def new_run_id(scenario_name: str, when: float | None = None) -> str:
    """``YYYYMMDD-HHMMSS-<scenario>-<4 hex>`` in local time; sorts by time to the second."""
    when = time.time() if when is None else when
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(when))
    return f"{stamp}-{_slug(scenario_name)}-{secrets.token_hex(2)}"


def looks_like_run_id(name: str) -> bool:
    """Whether ``name`` has the form of a run id (:func:`new_run_id`)."""
    return _ID_RE.match(name) is not None


def now_iso() -> str:
    """The current local time, ISO 8601 with offset and microseconds."""
    return _dt.datetime.now().astimezone().isoformat(timespec="microseconds")


# ----------------------------------------------------------------------------- writing


def fsync_dir(path: Path) -> None:
    """Flush a directory's entries (a rename or a new file in it) to disk; best effort."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def os_cause(err: OSError) -> str:
    """What an OSError says, as the end of a one-line error: "no space left on device",
    "read-only file system", "permission denied"."""
    text = err.strerror or str(err) or type(err).__name__
    return text[:1].lower() + text[1:]


def write_atomic(path: Path, write: Callable[[Path], None], *, what: str = "", fsync: bool = True) -> None:
    """``write(tmp)`` to a temporary file beside ``path``, then ``os.replace`` it onto ``path``.

    On failure the temporary file is removed and ``path`` is left as it was; an OSError (a full
    disk, a read-only file system) becomes a one-line RunError naming ``path`` and the cause:
    "cannot write{what}: no space left on device".
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(3)}.tmp")
    try:
        write(tmp)
        if fsync:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    except OSError as err:
        _unlink_quietly(tmp)
        raise RunError(f"cannot write{what}: {os_cause(err)}", file=str(path)) from None
    except BaseException:
        _unlink_quietly(tmp)
        raise


def _unlink_quietly(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass


def write_bytes_atomic(path: Path, data: bytes, *, fsync: bool = True) -> None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace`` (see :func:`write_atomic`)."""
    write_atomic(path, lambda tmp: tmp.write_bytes(data), fsync=fsync)


def write_text_atomic(path: Path, text: str, *, fsync: bool = True) -> None:
    """``text`` as its UTF-8 bytes (no newline translation: the bytes :func:`sha256_text` hashes)."""
    write_bytes_atomic(path, text.encode("utf-8"), fsync=fsync)


def json_bytes(data: Any) -> bytes:
    """The bytes of a JSON file of the store (indented, UTF-8, a final newline)."""
    return (json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n").encode("utf-8")


def write_json_atomic(path: Path, data: Any, *, fsync: bool = True) -> None:
    write_bytes_atomic(path, json_bytes(data), fsync=fsync)


# ----------------------------------------------------------------------------- the run's record


RECORD_FORMAT = 1
RECORDED_FILES = (MANIFEST_FILE, SCENARIO_FILE, METRICS_FILE, SIGNALS_FILE)
"""The files a record describes: their inode, size, mtime and ctime when it was written."""


def file_stats(run_dir: Path, names: tuple[str, ...] = RECORDED_FILES) -> dict[str, list[int] | None]:
    """name -> [inode, size, mtime_ns, ctime_ns] of each file of the run directory (None: missing)."""
    out: dict[str, list[int] | None] = {}
    for name in names:
        try:
            st = os.stat(f"{run_dir}/{name}")
        except OSError:
            out[name] = None
            continue
        out[name] = [st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns]
    return out


_RECORD_HEAD = b'{"format":%d,"digest":"sha256:' % RECORD_FORMAT
_RECORD_MID = b'","record":'
_DIGEST_AT = len(_RECORD_HEAD)
_BODY_AT = _DIGEST_AT + 64 + len(_RECORD_MID)


def write_record(run_dir: Path, values: dict[str, Any], manifest_bytes: bytes) -> None:
    """Write the run's record, the last of its files (atomically, as every file of the store).

    ``values``: what the index keeps of the run (:func:`ftclab.store.index.run_values`), made from
    the bytes just written; ``manifest_bytes``: the manifest as written. The record holds them, the
    stats of :data:`RECORDED_FILES` now and the manifest's sha256, under its own digest: one JSON
    object, ``{"format":1,"digest":"sha256:<hex>","record":{...}}``, the digest being of the bytes
    of ``{...}`` (checked without parsing them again: :func:`read_record`).
    """
    body = json.dumps({"files": file_stats(run_dir), "manifest": sha256_bytes(manifest_bytes), "values": values},
                      ensure_ascii=False, allow_nan=True, separators=(",", ":")).encode("utf-8")
    data = b"".join((_RECORD_HEAD, hashlib.sha256(body).hexdigest().encode(), _RECORD_MID, body, b"}\n"))
    write_bytes_atomic(run_dir / RECORD_FILE, data, fsync=False)


@dataclass(frozen=True)
class Record:
    """A run's record as read back, its digest checked: the index's values, the stats its files had
    when it was written (:func:`file_stats`), the sha256 of the manifest it was made with."""

    values: dict[str, Any]
    files: dict[str, Any]
    manifest: str


def read_record(run_dir: Path) -> Record | None:
    """The run's record, or None when it has none, or one that is unreadable, of another format, or
    whose digest is not that of its contents (cut or edited: the run is then read from its files)."""
    try:
        raw = read_file(run_dir / RECORD_FILE)
        body = raw[_BODY_AT:-2]
        if (not raw.startswith(_RECORD_HEAD) or raw[_BODY_AT - len(_RECORD_MID):_BODY_AT] != _RECORD_MID
                or not raw.endswith(b"}\n")
                or hashlib.sha256(body).hexdigest().encode() != raw[_DIGEST_AT:_DIGEST_AT + 64]):
            return None
        data = json.loads(body.decode("utf-8"))
        values, files, manifest = data["values"], data["files"], data["manifest"]
        if not (isinstance(values, dict) and isinstance(files, dict) and isinstance(manifest, str)):
            return None
    except (OSError, RunError, ValueError, KeyError, TypeError, RecursionError):  # ValueError: JSON, UTF-8
        return None
    return Record(values, files, manifest)


# ----------------------------------------------------------------------------- directory locks


def _flock(fd: int, wait: bool) -> bool:
    """An exclusive flock on ``fd``: False when another process holds it (and ``wait`` is False);
    True on a file system without flock (the pid recorded in the manifest is then the only check)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except BlockingIOError:
        return False
    except OSError as err:
        if err.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            return True
        raise
    return True


def lock_dir(path: Path, *, wait: bool = False) -> int | None:
    """An exclusive flock on the directory ``path``: its fd (close it to release), or None when
    another process holds it. OSError (no such directory, ...) passes through."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        if _flock(fd, wait):
            return fd
    except BaseException:
        os.close(fd)
        raise
    os.close(fd)
    return None


def same_inode(fd: int, path: Path) -> bool:
    """Whether ``path`` is still the file ``fd`` is open on (not renamed or replaced meanwhile)."""
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


#: How long ``locked_dir`` waits for another process's short hold (a tag, a check by gc), s.
LOCK_WAIT_S = 5.0


@contextlib.contextmanager
def locked_dir(path: Path, *, what: str = "run") -> Iterator[int]:
    """Hold the exclusive lock of a finished run's directory (or a trash entry) for a change.

    Waits up to :data:`LOCK_WAIT_S` for another ftclab's short hold; RunError when it is still
    held, or when the directory went away (moved to the trash, renamed) while we waited.
    """
    deadline = time.monotonic() + LOCK_WAIT_S
    while True:
        try:
            fd = lock_dir(path)
        except FileNotFoundError:
            raise RunError(f"no such {what} directory (removed meanwhile?)", file=str(path)) from None
        except OSError as err:
            raise RunError(f"cannot lock the {what}: {os_cause(err)}", file=str(path)) from None
        if fd is not None:
            break
        if time.monotonic() > deadline:
            raise RunError(f"the {what} is being changed by another process (its directory is locked)",
                           file=str(path))
        time.sleep(0.02)
    try:
        if not same_inode(fd, path):
            raise RunError(f"the {what} was moved by another process meanwhile", file=str(path))
        yield fd
    finally:
        os.close(fd)


#: A ``.tmp-`` directory younger than this (s, by its mtime) is kept even when nothing holds its
#: lock and it names no live process: its writer may be between ``mkdir`` and ``flock``, or an
#: older ftclab that did not lock (its pid is in the manifest it writes next).
FRESH_PENDING_S = 60.0


def pending_alive(path: Path, pid: int | None) -> bool:
    """Whether the ``.tmp-`` run directory ``path`` is a run in progress (not a dead one's leftovers).

    In progress: its lock is held, or its manifest's pid is a live process other than this one, or
    it is younger than :data:`FRESH_PENDING_S` without a pid. A directory that cannot be opened
    counts as alive (never removed on a guess).
    """
    try:
        fd = lock_dir(path)
    except FileNotFoundError:
        return False
    except OSError:
        return True
    if fd is None:
        return True
    os.close(fd)
    if pid is not None:
        return pid != os.getpid() and pid_alive(pid)
    try:
        return time.time() - path.stat().st_mtime < FRESH_PENDING_S
    except OSError:
        return False


@dataclass
class PendingRun:
    """A run being written: lives in ``root/.tmp-<id>`` until :meth:`commit`, locked by ``lock_fd``."""

    root: Path
    run_id: str
    tmp_dir: Path
    created_root: bool = False
    committed: bool = False
    lock_fd: int | None = None

    def release(self) -> None:
        """Drop the directory's lock (after the rename, or when the run is discarded)."""
        if self.lock_fd is not None:
            os.close(self.lock_fd)
            self.lock_fd = None

    @property
    def final_dir(self) -> Path:
        return self.root / self.run_id

    @property
    def dir(self) -> Path:
        """Where the files are right now."""
        return self.final_dir if self.committed else self.tmp_dir

    def path(self, name: str) -> Path:
        return self.dir / name

    def commit(self) -> Path:
        """fsync the files and the directory, then rename ``.tmp-<id>`` to ``<id>``."""
        for p in self.tmp_dir.iterdir():
            if p.is_file():
                try:
                    fd = os.open(p, os.O_RDONLY)
                    try:
                        os.fsync(fd)
                    finally:
                        os.close(fd)
                except OSError:
                    pass
        fsync_dir(self.tmp_dir)
        if self.final_dir.exists():  # cannot happen: the id was reserved
            raise RunError("a run with this id already exists", run=self.run_id)
        try:
            os.rename(self.tmp_dir, self.final_dir)
        except OSError as err:
            raise RunError(f"cannot finalise the run: {os_cause(err)}", file=str(self.tmp_dir)) from None
        fsync_dir(self.root)
        self.committed = True
        self.release()
        return self.final_dir

    def discard(self) -> None:
        """Remove the temporary directory (and the runs directory if this run created it)."""
        if self.committed:
            return
        shutil.rmtree(self.tmp_dir, ignore_errors=True)
        self.release()
        if self.created_root:
            try:
                self.root.rmdir()  # only if empty
            except OSError:
                pass


def reserve_run(root: Path, scenario_name: str, *, attempts: int = 64) -> PendingRun:
    """Create ``root/.tmp-<id>`` for a new run with an id no other run has or will get."""
    created_root = False
    if root.exists() and not root.is_dir():
        raise RunError("is not a directory", file=str(root))
    if not root.exists():
        try:
            root.mkdir(parents=True)
            created_root = True
        except FileExistsError:
            pass
        except OSError as err:
            raise RunError(f"cannot create the runs directory: {os_cause(err)}", file=str(root)) from None
    for _ in range(attempts):
        run_id = new_run_id(scenario_name)
        tmp = root / f"{TMP_PREFIX}{run_id}"
        try:
            tmp.mkdir()
        except FileExistsError:
            continue
        except OSError as err:
            if created_root:
                try:
                    root.rmdir()
                except OSError:
                    pass
            raise RunError(f"cannot create a run directory: {os_cause(err)}", file=str(root)) from None
        if (root / run_id).exists():  # an old run with this id: try another
            tmp.rmdir()
            continue
        try:  # waits only for a gc or a listing that is checking the new directory this instant
            fd = lock_dir(tmp, wait=True)
        except OSError:
            fd = None  # gone already (see below), or a file system without directory locks
        if fd is not None and not same_inode(fd, tmp):  # a gc took it in that instant: another id
            os.close(fd)
            continue
        return PendingRun(root=root, run_id=run_id, tmp_dir=tmp, created_root=created_root, lock_fd=fd)
    raise RunError("could not find a free run id", file=str(root))  # pragma: no cover


def reserve_dir(root: Path, name: str, *, kind: str = "run", attempts: int = 64) -> Path:
    """Create ``root/<new id>`` (see :func:`new_run_id`) and return it; ``mkdir`` is atomic, so
    concurrent callers get distinct ids. ``kind`` names the directory in errors ("campaign")."""
    for _ in range(attempts):
        d = root / new_run_id(name)
        try:
            d.mkdir()
        except FileExistsError:
            continue
        except OSError as err:
            raise RunError(f"cannot create the {kind} directory: {os_cause(err)}", file=str(root)) from None
        return d
    raise RunError(f"could not find a free {kind} id", file=str(root))  # pragma: no cover


# ----------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class Problem:
    """What a check of a finished run found wrong with one of its files."""

    file: str  # the file's name in the run directory
    kind: str  # "damaged" (cut or missing: readers refuse it) | "modified" (valid, but not what the run wrote)
    reason: str  # short: "missing", "no footer", "hash differs"
    message: str  # the whole sentence, for warnings

    @property
    def short(self) -> str:
        return f"{self.file} missing" if self.reason == "missing" else f"{self.file}: {self.reason}"

    def warning(self, run_dir: Path) -> str:
        return f"{run_dir / self.file}: {self.message}"


def sort_key(run_id: str, started: str) -> tuple[str, str]:
    """How runs are ordered (oldest first): by the manifest's ``started_at``, then by id; a run
    without one (unreadable) by the local time its id was made at, written like ``started_at``."""
    if started:
        return (started, run_id)
    m = _ID_RE.match(run_id)
    d, t = (m.group(1), m.group(2)) if m else ("", "")
    return (f"{d[:4]}-{d[4:6]}-{d[6:]}T{t[:2]}:{t[2:4]}:{t[4:]}" if m else "", run_id)


def scenario_name(run_id: str, manifest: dict[str, Any]) -> str:
    """A run's scenario name: the manifest's, else the one its id was made from, else "?"."""
    sc = manifest.get("scenario") or {}
    if isinstance(sc, dict) and sc.get("name"):
        return str(sc["name"])
    m = _ID_RE.match(run_id)
    return m.group(3) if m else "?"


MAX_RUN_FILE_BYTES = 16 << 20
"""Most bytes read from a run's scenario.toml, manifest.json or metrics.json (ftclab writes kilobytes)."""


def read_file(path: Path, limit: int = MAX_RUN_FILE_BYTES) -> bytes:
    """The bytes of a small file of the store: a regular file read without blocking (a FIFO named
    like a run file cannot hang ``runs`` or ``show``), at most ``limit`` bytes.

    FileNotFoundError passes through; the rest is RunError naming the file ("not a regular file (a FIFO)").
    """
    try:
        return read_regular(path, limit)
    except FileNotFoundError:
        raise
    except OSError as err:
        raise RunError(f"cannot read: {os_cause(err)}", file=str(path)) from None
    except Refused as err:
        raise RunError(err.reason, file=str(path)) from None


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object from a file of the store (a manifest, metrics, a campaign's manifest), read by
    :func:`read_file`; FileNotFoundError passes through, the rest is RunError."""
    raw = read_file(path)
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise RunError(f"cannot read: {err}", file=str(path)) from None
    except json.JSONDecodeError as err:
        raise RunError(f"corrupt JSON at line {err.lineno}, column {err.colno}: {err.msg}", file=str(path)) from None
    except RecursionError:
        raise RunError("corrupt JSON: nested too deeply", file=str(path)) from None
    except ValueError:  # int(): more digits than Python converts
        raise RunError(f"corrupt JSON: an integer of more than {sys.get_int_max_str_digits()} digits",
                       file=str(path)) from None
    if not isinstance(data, dict):
        raise RunError("corrupt: not a JSON object", file=str(path))
    return data


def read_manifest(run_dir: Path) -> dict[str, Any]:
    """manifest.json of a run directory, its types checked (RunError naming the file and field)."""
    path = run_dir / MANIFEST_FILE
    try:
        return check_types(read_json(path), MANIFEST_SPEC, path)
    except FileNotFoundError:
        raise RunError("has no manifest.json: not a run directory", file=str(run_dir)) from None


def read_metrics(run_dir: Path) -> dict[str, Any] | None:
    """metrics.json of a run, its types checked, or None when it is missing."""
    path = run_dir / METRICS_FILE
    try:
        return check_types(read_json(path), METRICS_SPEC, path)
    except FileNotFoundError:
        return None


_RUN_FILES = (SCENARIO_FILE, METRICS_FILE, SIGNALS_FILE)
CAMPAIGN_MARK = "campaign.json"  # what a campaign's directory, named like a run, holds instead


def is_run_dir(d: Path, runs_root: Path | None = None) -> bool:
    """Whether ``d`` is a run's directory: the one definition of ``runs`` and ``replay -o``.

    A directory named like a run id (or ``.tmp-<id>``) holding a manifest.json or a run file
    (scenario.toml, metrics.json, signals.mcap), or, directly in ``runs_root``, holding no
    campaign.json (its id is taken). Named otherwise (a run copied elsewhere): a manifest.json
    holding ``format`` and ``run_id``, or scenario.toml with signals.mcap.
    """
    name = d.name[len(TMP_PREFIX):] if d.name.startswith(TMP_PREFIX) else d.name
    if looks_like_run_id(name):
        if any(exists(d / f) for f in (MANIFEST_FILE, *_RUN_FILES)):
            return True
        return runs_root is not None and d.parent == runs_root and not exists(d / CAMPAIGN_MARK)
    if exists(d / SCENARIO_FILE) and exists(d / SIGNALS_FILE):
        return True
    try:
        manifest = read_json(d / MANIFEST_FILE)
    except (OSError, RunError):
        return False
    return "format" in manifest and "run_id" in manifest


_MCAP_MAGIC = b"\x89MCAP0\r\n"  # ftclab.store.mcaplog.MAGIC: an MCAP file starts and ends with it


def log_has_footer(path: Path) -> bool:
    """Whether an MCAP file ends with its magic (its writer closed it); reads 8 bytes, not the log.
    False for a file that is not regular (opened without blocking: a FIFO cannot hang it)."""
    try:
        fd = open_regular(path)
    except (OSError, NotRegular):
        return False
    try:
        size = os.fstat(fd).st_size
        if size < 2 * len(_MCAP_MAGIC):
            return False
        return os.pread(fd, len(_MCAP_MAGIC), size - len(_MCAP_MAGIC)) == _MCAP_MAGIC
    except OSError:
        return False
    finally:
        os.close(fd)


def sha256_bytes(data: bytes) -> str:
    """"sha256:<hex>" of bytes: the manifest's scenario.hash and checksums are of the files' bytes."""
    return "sha256:" + hashlib.sha256(data).hexdigest()


def sha256_text(text: str) -> str:
    """:func:`sha256_bytes` of a text's UTF-8 bytes (what :func:`write_text_atomic` writes)."""
    return sha256_bytes(text.encode("utf-8"))


def check_files(d: Path, m: dict[str, Any], run_id: str, unfinished: bool = False) -> list[Problem]:
    """Cheap checks of the files of the run ``run_id`` in ``d`` against its manifest ``m``
    (:attr:`ftclab.store.reader.Run.problems` keeps them). ``unfinished``: a ``.tmp-`` directory
    whose writer is gone, read by its path (its log is not checked: it has no footer).

    damaged: scenario.toml or signals.mcap missing, or the log without its footer although the
    run was finalised (it was cut). modified: scenario.toml no longer has the manifest's hash,
    metrics.json not its checksum (runs that recorded one), signals.mcap not its size. Reads
    scenario.toml and metrics.json (small) and the log's last 8 bytes, never the log.
    """
    problems: list[Problem] = []
    sizes = m.get("files") or {}
    scenario_hash = (m.get("scenario") or {}).get("hash")
    checksums = {SCENARIO_FILE: scenario_hash, **(m.get("checksums") or {})}
    for name in (SCENARIO_FILE, METRICS_FILE):
        want = checksums.get(name)
        if not isinstance(want, str):
            continue
        try:
            data = read_file(d / name)
        except FileNotFoundError:
            if name == SCENARIO_FILE:
                problems.append(Problem(name, "damaged", "missing", "missing: the run is incomplete"))
            continue  # metrics.json missing: the reader recomputes them from the log, and says so
        except RunError as err:
            reason = "not a regular file" if err.message.startswith("not a regular file") else "unreadable"
            problems.append(Problem(name, "damaged", reason, err.message))
            continue
        if sha256_bytes(data) != want:  # bytes: an edit of line ends only is an edit
            problems.append(Problem(
                name, "modified", "hash differs",
                f"does not match the manifest's hash ({want[:19]}…): the file was edited after the run"))
    log = d / SIGNALS_FILE
    if not unfinished:
        try:
            st: os.stat_result | None = log.stat()
        except OSError:
            st = None
        size = st.st_size if st is not None else None
        if st is None:
            problems.append(Problem(SIGNALS_FILE, "damaged", "missing", "missing: the run is incomplete"))
        elif not stat.S_ISREG(st.st_mode):
            problems.append(Problem(SIGNALS_FILE, "damaged", "not a regular file",
                                    f"not a regular file ({file_type(st.st_mode)})"))
        elif not log_has_footer(log):
            problems.append(Problem(
                SIGNALS_FILE, "damaged", "no footer",
                f"truncated: the log has no footer, but run {run_id} was finalised (the file is damaged)"))
        elif isinstance(sizes.get(SIGNALS_FILE), int) and sizes[SIGNALS_FILE] != size:
            problems.append(Problem(
                SIGNALS_FILE, "modified", "size differs",
                f"{size} bytes, but the run wrote {sizes[SIGNALS_FILE]}: the file was replaced after the run"))
    return problems


@dataclass
class PendingInfo:
    """A ``.tmp-`` run directory: a run in progress, or one whose process died."""

    run_id: str
    path: Path
    pid: int | None
    alive: bool


def list_pending(root: Path) -> list[PendingInfo]:
    if not is_dir(root):
        return []
    out = []
    for entry in os.scandir(root):
        if not entry.name.startswith(TMP_PREFIX) or not entry.is_dir():
            continue
        path = Path(entry.path)
        pid = None
        try:
            pid = int(read_json(path / MANIFEST_FILE).get("pid"))  # type: ignore[arg-type]
        except (OSError, RunError, ValueError, TypeError):
            pass
        out.append(PendingInfo(entry.name[len(TMP_PREFIX):], path, pid, pending_alive(path, pid)))
    out.sort(key=lambda p: p.run_id)
    return out


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (one of another user counts: it cannot be signalled but is there)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def is_dir(p: Path) -> bool:
    """``p.is_dir()`` that answers False instead of raising (a name too long, a path under a file)."""
    try:  # a name longer than the system allows (ENAMETOOLONG) is no directory either
        return p.is_dir()
    except OSError:
        return False


def exists(p: Path) -> bool:
    """``p.exists()`` that answers False instead of raising."""
    try:
        return p.exists()
    except OSError:
        return False
