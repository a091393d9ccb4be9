"""A campaign directory on disk: its files, finding it, reading its manifest and point records, its lock.

Layout of a campaign directory, ``runs/<campaign_id>/`` (the id: ``<date>-<time>-<name>-<4 hex>``)::

    campaign.json        the campaign's manifest: sweep file and hash, axes, controllers, counts,
                         status, one entry per session (executor, times), versions, git
    sweep.toml           the sweep file as it was read (the bytes campaign.json's sweep hash is of)
    base.toml            the base scenario with --set and [set] applied (before the axes)
    points.jsonl         one JSON line per finished point: hash, overrides, status, metrics, run id,
                         simulation and task times (append-only: the record --resume reads)
    campaign.parquet     one row per point × controller (campaign.csv without pyarrow)
    summary.md           paired statistics against the reference controller, tables by axis
    plots/<axis>.png     the summary metrics against each axis
    .lock                flock'ed by the process running the campaign: its pid and host
    <run_id>/            log = "full": an ordinary tracked run per point (ftclab.store.runner); list them
                         with  ftclab runs --runs-dir runs/<campaign_id>

A campaign directory has no ``manifest.json``, so ``ftclab runs`` does not list it as a run.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import time
from pathlib import Path
from typing import Any, Callable

from ftclab.errors import RunError
from ftclab.store import runstore as rs

CAMPAIGN_FILE = "campaign.json"
POINTS_FILE = "points.jsonl"
SWEEP_COPY = "sweep.toml"
BASE_COPY = "base.toml"
TABLE_PARQUET = "campaign.parquet"
TABLE_CSV = "campaign.csv"
SUMMARY_FILE = "summary.md"
PLOTS_DIR = "plots"
LOCK_FILE = ".lock"
CAMPAIGN_FORMAT = 1


# ----------------------------------------------------------------------------- finding campaigns


def is_campaign(path: Path) -> bool:
    return (path / CAMPAIGN_FILE).is_file()


def list_campaigns(root: Path) -> list[Path]:
    """Campaign directories under ``root``, oldest first (by id: ids start with the time)."""
    if not root.is_dir():
        return []
    return sorted((Path(e.path) for e in os.scandir(root) if e.is_dir() and not e.name.startswith(".")
                   and (Path(e.path) / CAMPAIGN_FILE).is_file()), key=lambda p: p.name)


def find_campaign(spec: str, root: Path, *, latest: bool = False) -> Path | None:
    """The campaign directory ``spec`` names, else None (never raises).

    ``spec``: a path to a campaign directory, a campaign id in ``root``, or a unique prefix of one
    that is no run's prefix (runs win: ``ftclab compare`` asks this first, then falls back to runs);
    with ``latest``, also 'latest' (the newest campaign). 'campaign:latest' always works.
    """
    text = spec.strip()
    if not text:
        return None
    p = Path(text)
    if rs.is_dir(p) and is_campaign(p):
        return p
    if text == "campaign:latest" or (latest and text == "latest"):
        found = list_campaigns(root)
        return found[-1] if found else None
    if os.sep in text or text.startswith("."):
        return None
    if rs.is_dir(root / text) and is_campaign(root / text):
        return root / text
    matches = [c for c in list_campaigns(root) if c.name.startswith(text)]
    if len(matches) != 1:
        return None
    from ftclab.store.reader import list_runs

    if any(r.id.startswith(text) for r in list_runs(root)):
        return None
    return matches[0]


def resolve_campaign(spec: str, root: Path) -> Path:
    """Like :func:`find_campaign` (with 'latest') but raises a one-line RunError saying what is wrong."""
    found = find_campaign(spec, root, latest=True)
    if found is not None:
        return found
    p = Path(spec)
    if p.is_dir():
        raise RunError(f"is not a campaign directory (no {CAMPAIGN_FILE})", file=spec)
    if os.sep in spec or spec.startswith("."):
        raise RunError("no such campaign directory", file=spec)
    camps = list_campaigns(root)
    matches = [c.name for c in camps if c.name.startswith(spec)]
    if len(matches) == 1:  # a run that shares the prefix is not what a campaign argument means
        return next(c for c in camps if c.name == matches[0])
    if len(matches) > 1:
        raise RunError(f"ambiguous: {len(matches)} campaigns start with it: {', '.join(matches[:5])}", run=spec)
    if not camps:
        raise RunError(f"no campaigns in {root}/ (start one with: ftclab sweep SWEEP.toml)", run=spec)
    import difflib

    near = difflib.get_close_matches(spec, [c.name for c in camps], n=3, cutoff=0.5)
    hint = f" (did you mean {', '.join(near)}?)" if near else f"; campaigns: {', '.join(c.name for c in camps[-5:])}"
    raise RunError(f"no such campaign in {root}/{hint}", run=spec)


# ----------------------------------------------------------------------------- reading


def read_campaign(cdir: Path) -> dict[str, Any]:
    """campaign.json of a campaign directory (RunError naming the file when it cannot be read)."""
    path = cdir / CAMPAIGN_FILE
    try:
        return rs.read_json(path)
    except FileNotFoundError as err:
        raise RunError(f"cannot read: {err}", file=str(path)) from None


def read_records(cdir: Path) -> dict[str, dict[str, Any]]:
    """hash -> the last record of each point in points.jsonl (a torn last line is ignored)."""
    out: dict[str, dict[str, Any]] = {}
    path = cdir / POINTS_FILE
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(rec, dict) and isinstance(rec.get("hash"), str):
                    prev = out.get(rec["hash"])
                    if prev is None or prev.get("status") != "complete" or rec.get("status") == "complete":
                        out[rec["hash"]] = rec
    except FileNotFoundError:
        pass
    return out


# ----------------------------------------------------------------------------- the lock


class CampaignLock:
    """One process at a time per campaign directory: an exclusive ``flock`` on ``.lock``.

    The kernel holds the flock for the holder's life and drops it when the holder dies (kill -9
    included), so taking it is atomic and a dead holder needs no guess. The file records
    ``<pid> <host>`` for the messages, and as a second check: a lock whose recorded process is
    alive on this host (a holder that does not flock: an older ftclab, a file system without
    flock, or a reused pid: the message says to delete the file then) or that names another host
    (a shared file system) is refused even when the flock is free; a free lock whose file is
    empty, garbled or names a dead pid of this host is taken over, with a notice (none for an
    empty file under FRESH_LOCK_S old: its creator is about to flock it, and is refused).
    """

    def __init__(self, cdir: Path) -> None:
        self.path = cdir / LOCK_FILE
        self.held = False
        self._fd: int | None = None

    def acquire(self, notice: Callable[[str], None] | None = None) -> None:
        """Take the lock or raise RunError naming the holder; ``notice(text)`` hears of a takeover."""
        for _ in range(20):  # a retry per file released (unlinked) between our open and our flock
            fd, created = self._open()
            if fd is None:
                continue
            try:
                locked = _flock(fd)
                text = _read_all(fd)
                if not locked:
                    raise RunError(f"the campaign is in progress in another process ({_holder(text)})",
                                   file=str(self.path.parent))
                if not _same_file(fd, self.path):  # its holder released it meanwhile: lock the new file
                    os.close(fd)
                    continue
                said = None if created else self._check_stale(text, os.fstat(fd).st_mtime)
                data = f"{os.getpid()} {_HOST}\n".encode()
                os.ftruncate(fd, 0)
                os.pwrite(fd, data, 0)
            except OSError as err:
                os.close(fd)
                raise RunError(f"cannot lock the campaign: {rs.os_cause(err)}", file=str(self.path)) from None
            except BaseException:
                os.close(fd)
                raise
            self._fd = fd
            self.held = True
            if said and notice is not None:
                notice(said)
            return
        raise RunError("cannot lock the campaign (its lock file keeps being replaced)",
                       file=str(self.path))  # pragma: no cover

    def _open(self) -> tuple[int | None, bool]:
        """(fd, created by us); fd None when the file went away between two tries."""
        try:
            try:
                return os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644), True
            except FileExistsError:
                return os.open(self.path, os.O_RDWR), False
        except FileNotFoundError:
            return None, False
        except OSError as err:
            raise RunError(f"cannot lock the campaign: {rs.os_cause(err)}", file=str(self.path)) from None

    def _check_stale(self, text: str, mtime: float) -> str | None:
        """The flock was free: the notice of taking over the file's holder, or RunError if it may live."""
        where = f"{self.path}"
        if not text.strip():
            if time.time() - mtime < FRESH_LOCK_S:  # just created by a process we beat to its flock
                return None
            return f"{where}: an empty lock file that no process holds: taken over"
        pid, host = _parse(text)
        if pid is None:
            return f"{where}: a garbled lock file that no process holds: taken over"
        if host is not None and host != _HOST:
            raise RunError(f"the campaign is locked by pid {pid} on host {host}; if that process is gone, "
                           f"delete {self.path}", file=str(self.path.parent))
        if pid == os.getpid():
            return None  # this process's own earlier lock, since released (its flock is free)
        if rs.pid_alive(pid):  # an ftclab without flock, or the pid reused since its holder died
            raise RunError(f"the campaign is in progress in another process (pid {pid}); if pid {pid} "
                           f"is not an ftclab process, delete {self.path}", file=str(self.path.parent))
        return f"{where}: the lock of pid {pid}, which is no longer running: taken over"

    def release(self) -> None:
        if self.held and self._fd is not None:
            try:
                if _same_file(self._fd, self.path):  # never remove a lock file that another holds
                    self.path.unlink()
            except OSError:
                pass
            os.close(self._fd)  # drops the flock
            self._fd = None
        self.held = False


_HOST = socket.gethostname()

#: An empty lock file younger than this (s, by its mtime) is one being created, not a stale one.
FRESH_LOCK_S = 1.0


def _flock(fd: int) -> bool:
    """An exclusive flock without waiting: False when another holds it (True where flock is missing)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: the recorded pid is the only check
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError as err:
        if err.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            return True  # a file system without flock: the recorded pid is the only check
        raise
    return True


def _read_all(fd: int) -> str:
    return os.pread(fd, 4096, 0).decode("utf-8", "replace")


def _same_file(fd: int, path: Path) -> bool:
    try:
        a, b = os.fstat(fd), os.stat(path)
    except FileNotFoundError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _parse(text: str) -> tuple[int | None, str | None]:
    """(pid, host) of a lock file: ``<pid> <host>``, or an older ftclab's ``<pid>`` (host None)."""
    parts = text.split()
    if not 1 <= len(parts) <= 2 or not parts[0].isdigit() or int(parts[0]) <= 0:
        return None, None
    return int(parts[0]), parts[1] if len(parts) == 2 else None


def _holder(text: str) -> str:
    pid, host = _parse(text)
    if pid is None:
        return "its lock is held"
    return f"pid {pid}" if host in (None, _HOST) else f"pid {pid} on host {host}"
