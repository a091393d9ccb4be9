"""Where a command writes a file the user named: the one check and the one writer of every output path.

``export -o``, ``compare --plot``, ``replay -o``, the files of ``reproduce --out`` and the file of a
``sqlite:///`` MLflow store all go through :func:`check_output` (before any work) and
:meth:`Output.write` (at the end), so that no output destroys what is not its own::

    the path is                          what happens
    a new name, or a regular file        written through a temporary file renamed onto it (a failure
                                         leaves the old file as it was and no temporary file)
    a symbolic link                      the link itself is replaced by the file; its target is never
                                         written (it may be anywhere: another run, /dev/sda)
    a FIFO, the null device, a terminal  written as a stream (opened, the whole output written, closed),
    of this process, or a link to one    never replaced: ``-o /dev/stdout``, ``-o /dev/null``, a FIFO read
                                         by another program; only where the command says a stream makes
                                         sense (``streams=True``), else refused
    any other device, a socket, a        refused, one line: ``FILE: is not a regular file (a character
    directory                            device)``
    under /proc, /sys or /dev            refused unless it is a stream above (/dev/shm holds files)
    inside a run's or a campaign's       refused: a run's directory holds only that run's files (rerun
    directory, or a dot-name of the      --verify and the digests would see the new file as damage), a
    runs directory                       campaign's only what ftclab sweep writes, the runs directory's
                                         dot-names are the store's (.index.sqlite, .trash/); the real
                                         location is checked (``..`` and symbolic links resolved); the runs
                                         directory itself and its other directories are fine

A stream gets the output only when it is complete: it is first written to a temporary file, so a
failure half-way sends nothing. Errors are :class:`~ftclab.errors.RunError` naming the path (and
the option, ``field``), exit 2.

Standard library only, like :mod:`ftclab.store.runstore`.
"""

from __future__ import annotations

import os
import shutil
import stat
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ftclab.errors import RunError
from ftclab.store import runstore as rs

__all__ = ["Output", "check_output", "check_output_dir", "write_output", "store_location", "SPECIAL_ROOTS"]

SPECIAL_ROOTS = (Path("/proc"), Path("/sys"), Path("/dev"))
"""File systems of the kernel and of devices: no place for a file of ftclab's."""
_FILE_ROOTS = (Path("/dev/shm"),)  # a tmpfs for files, under /dev

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _own_streams() -> dict[int, os.stat_result]:
    """What this process's stdin, stdout and stderr are (those open), by descriptor."""
    out = {}
    for fd in (0, 1, 2):
        try:
            out[fd] = os.fstat(fd)
        except OSError:
            pass
    return out


def _same(a: os.stat_result, b: os.stat_result) -> bool:
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _stream_ok(st: os.stat_result, linked: bool) -> bool:
    """Whether the file ``st`` (what the path names, links followed) is a stream ftclab writes to.

    A FIFO; the null device; a terminal of this process (its stdin, stdout or stderr, /dev/tty); and,
    through a link (/dev/stdout, /dev/fd/1), this process's own stdout or stderr whatever it is (a
    file the shell opened with ``>``, a socket). Any other device is refused without being opened:
    opening some starts them (a watchdog) or rewinds them (a tape).
    """
    if stat.S_ISFIFO(st.st_mode):
        return True
    own = _own_streams()
    if linked and any(_same(st, own[fd]) for fd in (1, 2) if fd in own):
        return True
    if stat.S_ISCHR(st.st_mode):
        allowed = {o.st_rdev for o in own.values() if stat.S_ISCHR(o.st_mode)}
        for name in (os.devnull, "/dev/tty"):
            try:
                allowed.add(os.stat(name).st_rdev)
            except OSError:
                pass
        return st.st_rdev in allowed
    return False


def _under(path: Path, roots: tuple[Path, ...]) -> Path | None:
    return next((r for r in roots if path == r or r in path.parents), None)


def _store_owner(where: Path, own_run: Path | None, runs_root: Path | None) -> Path | None:
    """The run or campaign directory holding the (resolved) directory ``where``, None if none does;
    ``own_run`` (and what is above it) counts as no one's."""
    own = own_run.resolve() if own_run is not None else None
    root = runs_root.resolve() if runs_root is not None else None
    for d in (where, *where.parents):
        if own is not None and d == own:
            return None
        if rs.is_run_dir(d, root) or (d / rs.CAMPAIGN_MARK).is_file():
            return d
    return None


@dataclass(frozen=True)
class Output:
    """A checked output path (:func:`check_output`): how it will be written."""

    path: Path
    kind: str
    """"new" (no such file yet), "file" (a regular file, replaced), "link" (a symbolic link, replaced
    by the file, its target untouched) or "stream" (written to, never replaced)."""
    streams: bool = True
    runs_root: Path | None = None
    own_run: Path | None = None
    field: str | None = None
    link_to: str | None = None  # the text of the link ("link")
    to_stdout: bool = False  # a stream that is this process's stdout: say what was done on stderr

    @property
    def stream(self) -> bool:
        return self.kind == "stream"

    def notice(self) -> str | None:
        """What writing it replaces, to tell the user: None for a new file or a stream."""
        if self.kind == "link":
            return (f"replacing the symbolic link {self.path} (to {self.link_to}) with the file; "
                    "its target is left as it is")
        if self.kind == "file":
            return f"replacing {self.path}"
        return None

    def write(self, write: Callable[[Path], None], *, what: str = "") -> None:
        """``write(tmp)`` writes the whole output to the path ``tmp``; then it lands on the output:
        renamed onto it (a file, a link, a new name) or copied into it (a stream). Checked again
        first (the path may have changed since). RunError naming the path: "cannot write{what}: cause"."""
        now = check_output(self.path, streams=self.streams, runs_root=self.runs_root, own_run=self.own_run,
                           field=self.field)
        if not now.stream:
            rs.write_atomic(self.path, write, what=what, fsync=False)
            return
        with tempfile.TemporaryDirectory(prefix="ftclab-out-") as d:
            tmp = Path(d) / (self.path.name or "output")
            try:
                write(tmp)
            except OSError as err:
                raise RunError(f"cannot write{what}: {rs.os_cause(err)}", file=str(self.path),
                               field=self.field) from None
            _send(tmp, self.path, what, self.field)


def _send(tmp: Path, path: Path, what: str, field: str | None) -> None:
    """Copy the finished output into the stream ``path``: this process's own stdout or stderr is
    written through its descriptor (at the shell's offset, after what was printed); another stream
    is opened (a FIFO: that waits for its reader). A reader that goes away (EPIPE) raises
    BrokenPipeError, which the CLI ends quietly, as for its stdout."""
    for f in (sys.stdout, sys.stderr):  # what the command printed before comes first
        try:
            if f is not None:
                f.flush()
        except (OSError, ValueError):
            pass
    try:
        st = os.stat(path)
        own = next((fd for fd in (1, 2) if _is_fd(st, fd)), None)
        fd = os.dup(own) if own is not None else os.open(path, os.O_WRONLY | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as err:
        raise RunError(f"cannot write{what}: {rs.os_cause(err)}", file=str(path), field=field) from None
    with open(tmp, "rb") as src, os.fdopen(fd, "wb", buffering=0) as dst:
        if own is None and not _stream_ok(os.fstat(fd), True):  # changed since it was checked
            raise RunError("is not a stream any more: not written", file=str(path), field=field)
        try:
            shutil.copyfileobj(src, dst, 1 << 16)
        except BrokenPipeError:
            raise
        except OSError as err:
            raise RunError(f"cannot write{what}: {rs.os_cause(err)}", file=str(path), field=field) from None


def check_output(path: str | os.PathLike[str], *, streams: bool = True, runs_root: Path | None = None,
                 own_run: Path | None = None, field: str | None = None) -> Output:
    """How the output ``path`` would be written (see the module docstring), or RunError naming it.

    ``streams``: whether this output may go to a stream (a FIFO, /dev/null, /dev/stdout);
    ``runs_root``: the runs directory (its run-id-named directories count as runs even when empty);
    ``own_run``: the run whose directory may hold the output (a replay beside its log);
    ``field``: the option, named in the errors (``--plot``).
    """
    p = Path(path)

    def refuse(message: str) -> RunError:
        return RunError(message, file=str(path), field=field)

    try:
        return _check(p, streams, runs_root, own_run, field, refuse)
    except OSError as err:  # a name too long, a loop of links, a directory we may not search
        raise refuse(rs.os_cause(err)) from None


def _check(p: Path, streams: bool, runs_root: Path | None, own_run: Path | None, field: str | None,
           refuse: Callable[[str], RunError]) -> Output:
    if not p.name or p.name in (".", ".."):
        raise refuse("is a directory (give a file name)")
    try:
        lst: os.stat_result | None = os.lstat(p)
    except (FileNotFoundError, NotADirectoryError):
        lst = None
    linked = lst is not None and stat.S_ISLNK(lst.st_mode)
    st = lst
    if linked:
        try:
            st = os.stat(p)
        except (FileNotFoundError, NotADirectoryError):
            st = None  # a dangling link: replaced like any link
    if not rs.is_dir(p.parent):
        raise refuse("cannot write: its directory does not exist")
    real_parent = p.parent.resolve()
    refusal = _in_store(real_parent / p.name, own_run, runs_root)
    if refusal:
        raise refuse(refusal)
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise refuse("is a directory (give a file name)")
    if st is not None and (linked or not stat.S_ISREG(st.st_mode)) and _stream_ok(st, linked):
        if not streams:
            raise refuse(("is this process's standard output" if stat.S_ISREG(st.st_mode) else
                          f"is not a regular file ({_kind(st.st_mode)})") + ": this output is written to a file only")
        return Output(p, "stream", streams, runs_root, own_run, field, to_stdout=_is_fd(st, 1))
    if lst is not None and not linked and not stat.S_ISREG(lst.st_mode):
        raise refuse(f"is not a regular file ({_kind(lst.st_mode)}): not replaced"
                     + ("; ftclab writes to a file, a FIFO, the null device or a terminal" if streams else ""))
    special = _under(real_parent, SPECIAL_ROOTS)
    if special is not None and _under(real_parent, _FILE_ROOTS) is None:
        raise refuse(f"is on a special file system ({special}), not a place for a file")
    if linked:
        return Output(p, "link", streams, runs_root, own_run, field, link_to=os.readlink(p))
    if not os.access(p.parent, os.W_OK | os.X_OK):  # said before the work, not after it
        read_only = bool(os.statvfs(p.parent).f_flag & os.ST_RDONLY)
        raise refuse(f"cannot write: {'read-only file system' if read_only else 'permission denied'}")
    return Output(p, "file" if lst is not None else "new", streams, runs_root, own_run, field)


def _in_store(path: Path, own_run: Path | None, runs_root: Path | None) -> str | None:
    """Why the real path ``path`` (its directory resolved) belongs to the run store, None if it does
    not: inside a run's or a campaign's directory (but ``own_run``'s), or a dot-name of the runs
    directory (.index.sqlite, .trash/, .tmp-<id>/: what the store keeps for itself)."""
    owner = _store_owner(path.parent, own_run, runs_root)
    if owner is not None:
        who = ("a campaign" if (owner / rs.CAMPAIGN_MARK).is_file() else
               "another run" if own_run is not None else "a run")
        return f"is inside the directory of {who} ({owner.name}), which holds only its own files: write it elsewhere"
    if runs_root is None or (own_run is not None and own_run.resolve() in path.parents):
        return None
    root = runs_root.resolve()
    if root in path.parents and path.relative_to(root).parts[0].startswith("."):
        return "is the run store's own (its index, its trash, a run in progress): write it elsewhere"
    return None


def _is_fd(st: os.stat_result, fd: int) -> bool:
    """Whether ``st`` is the file open as ``fd`` in this process."""
    try:
        return _same(st, os.fstat(fd))
    except OSError:
        return False


def write_output(path: str | os.PathLike[str] | Output, write: Callable[[Path], None], *, what: str = "",
                 streams: bool = True, runs_root: Path | None = None, own_run: Path | None = None,
                 field: str | None = None) -> Output:
    """:func:`check_output` then :meth:`Output.write`; an :class:`Output` already checked keeps its
    own settings. Returns the Output written."""
    out = path if isinstance(path, Output) else check_output(path, streams=streams, runs_root=runs_root,
                                                               own_run=own_run, field=field)
    out.write(write, what=what)
    return out


def check_output_dir(path: str | os.PathLike[str], *, runs_root: Path | None = None,
                     field: str | None = None) -> Path:
    """A directory of outputs (``reproduce --out``, an MLflow file store): not inside a run's or a
    campaign's directory, not on a special file system, not an existing non-directory. Returns the
    path (not created). RunError naming it."""
    p = Path(path)
    try:
        if os.path.lexists(p) and not p.is_dir():
            raise RunError("is not a directory", file=str(path), field=field)
        real = Path(os.path.realpath(p))
        refusal = _in_store(real / "file", None, runs_root)  # what a file in it would be
        if refusal:
            raise RunError(refusal, file=str(path), field=field)
        special = _under(real, SPECIAL_ROOTS)
        if special is not None and _under(real, _FILE_ROOTS) is None:
            raise RunError(f"is on a special file system ({special}), not a place for files", file=str(path),
                           field=field)
    except OSError as err:
        raise RunError(rs.os_cause(err), file=str(path), field=field) from None
    return p


def store_location(path: str | os.PathLike[str], *, runs_root: Path | None = None,
                   field: str | None = None) -> Path:
    """A file another program updates in place (an MLflow store's sqlite database): a regular file or
    a new name, links followed (the file is the user's, not replaced), not in a run's or campaign's
    directory, not on a special file system. Returns its real path. RunError naming ``path``."""
    p = Path(path)
    try:
        real = Path(os.path.realpath(p))
        out = check_output(real, streams=False, runs_root=runs_root, field=field)
    except RunError as err:
        raise RunError(err.message, file=str(path), field=field) from None
    except OSError as err:
        raise RunError(rs.os_cause(err), file=str(path), field=field) from None
    return out.path
