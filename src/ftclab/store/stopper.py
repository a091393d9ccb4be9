"""SIGINT/SIGTERM as a flag that long work polls (runs between chunks, campaigns between points).

The flag only works if the work comes back to poll it. A control law stuck in one call (an endless
loop in a plugin) never does: the kernel runs in native code, Python's own signal handlers wait for
it, and Ctrl-C did nothing. :meth:`Stopper.guard` covers that case. While it is active, the C-level
signal handler also writes each signal's number into a socket (``signal.set_wakeup_fd``) that a
watchdog thread reads; the kernel releases the GIL, so the thread runs while the law is stuck. When
the work has not honoured the first signal within :data:`GRACE` s, a second signal (or a SIGTERM,
which nobody repeats by hand) makes the watchdog call the work's ``abandon()``, which keeps what is
safe to keep (the runner: the run, marked interrupted, with the signals streamed so far), and end the
process with 128 + the first signal's number.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import sys
import threading
import time
from typing import Any, Callable, Iterator

#: How long the work has to honour a signal before a second one ends the process, s.
GRACE = 1.0


class Stopper:
    """Installs handlers that record the first signal and count them; ``restore`` puts back the old ones."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.count = 0
        self._old: dict[int, Any] = {}
        self._first_at: float | None = None
        self.abandoned: Any = None
        """What the abandoned work kept (the runner: its :class:`~ftclab.store.runner.Outcome`), for ``on_abandoned``."""
        self.on_abandoned: Callable[[Any], None] | None = None
        """Called with :attr:`abandoned` just before the process ends (the command line's --json output)."""

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum
            self._first_at = time.monotonic()
        self.count += 1

    def install(self) -> None:
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[s] = signal.signal(s, self._handler)
            except (ValueError, OSError):  # not the main thread
                pass

    def restore(self) -> None:
        for s, h in self._old.items():
            try:
                signal.signal(s, h)
            except (ValueError, OSError):
                pass
        self._old.clear()

    @property
    def name(self) -> str:
        """The first signal's name (``SIGINT``), or "" when none came."""
        return signal.Signals(self.signum).name if self.signum else ""

    @property
    def exit_code(self) -> int:
        """128 + the signal number: 130 for SIGINT, 143 for SIGTERM."""
        return 128 + int(self.signum or 0)

    @contextlib.contextmanager
    def guard(self, abandon: Callable[[str], str | None]) -> Iterator[None]:
        """While the body runs, a signal the work does not honour within :data:`GRACE` s, followed by a
        second one (or a SIGTERM alone), calls ``abandon(signal name)`` from a watchdog thread and ends
        the process: exit 128 + the first signal's number, after printing the line abandon returns.
        abandon returns None when the work is honouring the signal after all (it then goes on).

        Only in the main thread with the handlers installed; elsewhere the body just runs.
        """
        if not self._old or threading.current_thread() is not threading.main_thread():
            yield
            return
        r, w = socket.socketpair()
        r.setblocking(False)
        w.setblocking(False)
        try:
            old_fd = signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
        except (ValueError, OSError):
            r.close()
            w.close()
            yield
            return
        done = threading.Event()
        watch = threading.Thread(target=self._watch, args=(r, done, abandon), name="ftclab-stopper", daemon=True)
        watch.start()
        try:
            yield
        finally:
            done.set()
            try:
                signal.set_wakeup_fd(old_fd)
            except (ValueError, OSError):
                pass
            try:  # wake the watchdog from its select at once (it reads no signal in a 0 byte)
                w.send(b"\0")
            except OSError:
                pass
            watch.join(timeout=1.0)
            r.close()
            w.close()

    def _watch(self, r: socket.socket, done: threading.Event, abandon: Callable[[str], str | None]) -> None:
        first: int | None = self.signum
        first_at = self._first_at
        count = self.count
        told = False
        while not done.is_set():
            try:
                ready, _, _ = select.select([r], [], [], 0.1)
            except (OSError, ValueError):
                return
            if ready:
                try:
                    got = r.recv(64)
                except (BlockingIOError, InterruptedError):
                    got = b""
                except OSError:
                    return
                for b in got:
                    if b not in (signal.SIGINT, signal.SIGTERM):
                        continue
                    count += 1
                    if first is None:
                        first, first_at = b, time.monotonic()
            if first is None or first_at is None or done.is_set():
                continue
            waited = time.monotonic() - first_at
            if waited < GRACE:
                continue
            if count < 2 and first != signal.SIGTERM:
                if not told:
                    told = True
                    _say(f"{signal.Signals(first).name}: the simulation has not stopped within {GRACE:g} s (a control "
                         "law stuck in a call?): press Ctrl-C again to end now, keeping what was simulated")
                continue
            line = abandon(signal.Signals(first).name)
            if line is None:  # the work is stopping by itself after all
                continue
            _say(line)
            if self.on_abandoned is not None:
                try:
                    self.on_abandoned(self.abandoned)
                    sys.stdout.flush()
                except Exception:  # noqa: BLE001 - ending now matters more than the report
                    pass
            os._exit(128 + int(first))


def _say(line: str) -> None:
    try:
        sys.stderr.write(line + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
