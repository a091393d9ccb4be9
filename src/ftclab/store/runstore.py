"""Runs on disk: ids, the temporary directory of a run in progress, the manifest, resolving RUN.

Layout of a runs directory (``./runs`` by default, ``$FTCLAB_RUNS_DIR``, or ``--runs-dir``)::

    runs/
      20261212-153000-fault-3f9a/     a finished run (complete or interrupted)
        scenario.toml                 the fully resolved scenario, re-runnable as is
        manifest.json                 versions, git, hash, seed, command line, times, statuses
        metrics.json                  {controller label: metrics}
        signals.mcap                  every signal of every controller (ftclab.store.mcaplog)
      .tmp-20261212-153001-fault-a01c/  a run in progress (or one whose process was killed)

A run is written under ``.tmp-<id>`` and renamed to ``<id>`` when it is finalised, so a
directory without the ``.tmp-`` prefix is always a finished run. The id is reserved by creating
the temporary directory (``mkdir`` is atomic), so concurrent runs get distinct ids.

This module is light (standard library only) so that ``ftclab runs`` and ``ftclab show`` start
fast.
"""

from __future__ import annotations

import datetime as _dt
import difflib
import json
import os
import re
import secrets
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from ftclab.errors import RunError

ENV_RUNS_DIR = "FTCLAB_RUNS_DIR"
DEFAULT_RUNS_DIR = "runs"
TMP_PREFIX = ".tmp-"

SCENARIO_FILE = "scenario.toml"
MANIFEST_FILE = "manifest.json"
METRICS_FILE = "metrics.json"
SIGNALS_FILE = "signals.mcap"

MANIFEST_FORMAT = 1

_ID_RE = re.compile(r"^(\d{8})-(\d{6})-(.+)-([0-9a-f]{4,})$")
_LATEST_RE = re.compile(r"^latest(?:~(\d+))?$")


def runs_dir(option: str | os.PathLike[str] | None = None) -> Path:
    """The runs directory: the option, else ``$FTCLAB_RUNS_DIR``, else ``./runs``."""
    if option:
        return Path(option)
    env = os.environ.get(ENV_RUNS_DIR)
    return Path(env) if env else Path(DEFAULT_RUNS_DIR)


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


def _fsync_dir(path: Path) -> None:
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


def write_text_atomic(path: Path, text: str, *, fsync: bool = True) -> None:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace`` (see :func:`write_atomic`)."""
    write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), fsync=fsync)


def write_json_atomic(path: Path, data: Any, *, fsync: bool = True) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n", fsync=fsync)


@dataclass
class PendingRun:
    """A run being written: lives in ``root/.tmp-<id>`` until :meth:`commit`."""

    root: Path
    run_id: str
    tmp_dir: Path
    created_root: bool = False
    committed: bool = False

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
        _fsync_dir(self.tmp_dir)
        if self.final_dir.exists():  # cannot happen: the id was reserved
            raise RunError("a run with this id already exists", run=self.run_id)
        try:
            os.rename(self.tmp_dir, self.final_dir)
        except OSError as err:
            raise RunError(f"cannot finalise the run: {os_cause(err)}", file=str(self.tmp_dir)) from None
        _fsync_dir(self.root)
        self.committed = True
        return self.final_dir

    def discard(self) -> None:
        """Remove the temporary directory (and the runs directory if this run created it)."""
        if self.committed:
            return
        shutil.rmtree(self.tmp_dir, ignore_errors=True)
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
        return PendingRun(root=root, run_id=run_id, tmp_dir=tmp, created_root=created_root)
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


@dataclass
class RunInfo:
    """A finished run found on disk (its manifest read, or the reason it could not be)."""

    run_id: str
    path: Path
    manifest: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    unfinished: bool = False  # a .tmp- directory whose process is gone (read only by path)

    @property
    def started(self) -> str:
        return str(self.manifest.get("started_at") or "")

    @property
    def scenario_name(self) -> str:
        sc = self.manifest.get("scenario") or {}
        if isinstance(sc, dict) and sc.get("name"):
            return str(sc["name"])
        m = _ID_RE.match(self.run_id)
        return m.group(3) if m else "?"

    @property
    def status(self) -> str:
        if self.error:
            return "unreadable"
        return str(self.manifest.get("status") or "?")

    def controllers(self) -> dict[str, dict[str, Any]]:
        c = self.manifest.get("controllers") or {}
        return c if isinstance(c, dict) else {}

    def sort_key(self) -> tuple[str, str]:
        m = _ID_RE.match(self.run_id)
        stamp = f"{m.group(1)}-{m.group(2)}" if m else ""
        return (self.started or stamp, self.run_id)


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object from a file of the store (a manifest, metrics, a campaign's manifest);
    FileNotFoundError passes through, the rest is RunError."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError) as err:
        raise RunError(f"cannot read: {err}", file=str(path)) from None
    except json.JSONDecodeError as err:
        raise RunError(f"corrupt JSON at line {err.lineno}, column {err.colno}: {err.msg}", file=str(path)) from None
    if not isinstance(data, dict):
        raise RunError("corrupt: not a JSON object", file=str(path))
    return data


def read_manifest(run_dir: Path) -> dict[str, Any]:
    """manifest.json of a run directory."""
    try:
        return read_json(run_dir / MANIFEST_FILE)
    except FileNotFoundError:
        raise RunError("has no manifest.json: not a run directory", file=str(run_dir)) from None


def read_metrics(run_dir: Path) -> dict[str, Any] | None:
    """metrics.json of a run, or None when it is missing."""
    try:
        return read_json(run_dir / METRICS_FILE)
    except FileNotFoundError:
        return None


def list_runs(root: Path) -> list[RunInfo]:
    """The finished runs under ``root``, oldest first (by start time, then id)."""
    if not root.is_dir():
        return []
    out = []
    for entry in os.scandir(root):
        if entry.name.startswith(".") or not entry.is_dir():
            continue
        path = Path(entry.path)
        if not (path / MANIFEST_FILE).exists():
            continue
        info = RunInfo(entry.name, path)
        try:
            info.manifest = read_manifest(path)
        except RunError as err:
            info.error = err.message
        out.append(info)
    out.sort(key=RunInfo.sort_key)
    return out


@dataclass
class PendingInfo:
    """A ``.tmp-`` run directory: a run in progress, or one whose process died."""

    run_id: str
    path: Path
    pid: int | None
    alive: bool


def list_pending(root: Path) -> list[PendingInfo]:
    if not root.is_dir():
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
        out.append(PendingInfo(entry.name[len(TMP_PREFIX):], path, pid, pid is not None and pid_alive(pid)))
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


def _close_ids(text: str, ids: list[str]) -> str:
    near = difflib.get_close_matches(text, ids, n=3, cutoff=0.5)
    if not near:
        # ids are long: also try matching against the part after the timestamp
        tails = {i.split("-", 2)[-1]: i for i in ids}
        near = [tails[t] for t in difflib.get_close_matches(text, list(tails), n=3, cutoff=0.5)]
    return f" (did you mean {', '.join(near)}?)" if near else ""


def resolve_run(spec: str, root: Path) -> RunInfo:
    """A RUN argument: a run id, a unique prefix of one, a path to a run directory, ``latest``
    (or ``latest~N``, the N-th before the latest)."""
    text = spec.strip()
    if not text:
        raise RunError("empty run id")
    m = _LATEST_RE.match(text)
    if m:
        runs = list_runs(root)
        back = int(m.group(1) or 0)
        if not runs:
            raise RunError(f"no runs yet in {root}/ (start one with: ftclab run SCENARIO.toml)", run=text)
        if back >= len(runs):
            raise RunError(f"only {len(runs)} run(s) in {root}/", run=text)
        return _checked(runs[-1 - back])
    p = Path(text)
    looks_like_path = os.sep in text or text.startswith(".") or (os.altsep and os.altsep in text)
    if looks_like_path or (p.is_dir() and not (root / text).is_dir()):
        if not p.exists():
            raise RunError("no such run directory", file=text)
        if not p.is_dir():
            raise RunError("is not a run directory", file=text)
        name = p.resolve().name
        info = RunInfo(name, p)
        info.manifest = read_manifest(p)
        if name.startswith(TMP_PREFIX):
            pid = info.manifest.get("pid")
            if isinstance(pid, int) and pid_alive(pid) and pid != os.getpid():
                raise RunError(f"is a run still in progress (pid {pid})", file=text)
            info.run_id = name[len(TMP_PREFIX):]
            info.unfinished = True
        return info
    if text.startswith(TMP_PREFIX) or (root / f"{TMP_PREFIX}{text}").is_dir():
        raise RunError(_UNFINISHED.format(path=root / (text if text.startswith(TMP_PREFIX) else TMP_PREFIX + text)),
                       run=text)
    runs = list_runs(root)
    ids = [r.run_id for r in runs]
    exact = [r for r in runs if r.run_id == text]
    if exact:
        return _checked(exact[0])
    matches = [r for r in runs if r.run_id.startswith(text)]
    if len(matches) == 1:
        return _checked(matches[0])
    if len(matches) > 1:
        shown = ", ".join(r.run_id for r in matches[:5]) + (", ..." if len(matches) > 5 else "")
        raise RunError(f"ambiguous: {len(matches)} runs start with it: {shown}", run=text)
    pending = [p for p in list_pending(root) if p.run_id.startswith(text)]
    if pending:
        raise RunError(_UNFINISHED.format(path=pending[0].path), run=pending[0].run_id)
    if not root.is_dir():
        raise RunError(f"no such run: {root}/ does not exist (set --runs-dir or ${ENV_RUNS_DIR})", run=text)
    raise RunError(f"no such run in {root}/{_close_ids(text, ids) or ' (ftclab runs lists them)'}", run=text)


_UNFINISHED = ("is unfinished (still running, or its process was killed); "
               "to read what it logged, pass its directory: {path}")


def _checked(info: RunInfo) -> RunInfo:
    if info.error:
        raise RunError(info.error, file=str(info.path / MANIFEST_FILE))
    return info
