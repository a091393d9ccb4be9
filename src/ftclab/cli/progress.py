"""Progress on stderr: rich bars on a terminal, plain lines in logs and pipes.

The library reports through small reporter interfaces (``ftclab.store.runner.Reporter``); these are
the command line's implementations of them.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from rich.console import Console

    from ftclab.store.runner import Plan


def isatty(stream: Any) -> bool:
    """Whether ``stream`` is a terminal (False for closed or fake streams)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def run_reporter(quiet: bool, console: "Console") -> Any:
    """The progress of ``ftclab run``: bars on a terminal, lines otherwise, nothing with --quiet."""
    from ftclab.store.runner import Reporter

    if quiet:
        return Reporter()
    if isatty(sys.stderr) and os.environ.get("TERM") != "dumb":
        return RunBars(console)
    return RunLines()


class RunBars:
    """rich progress bars on stderr, one per controller, over simulated time."""

    def __init__(self, console: "Console") -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.console = console
        self.progress = Progress(
            TextColumn("{task.fields[label]}", style="bold"),
            BarColumn(bar_width=28),
            TextColumn("{task.fields[t]}"),
            TimeElapsedColumn(),
            TextColumn("eta"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[status]}"),
            console=console,
            transient=True,
        )
        self.tasks: dict[str, Any] = {}
        self.width = 12

    def run_started(self, run_id: str, run_dir: Path, plan: "Plan") -> None:
        self.width = max(12, *(len(x) for x in plan.labels))
        d = plan.scenario.sim.duration
        for lab in plan.labels:
            self.tasks[lab] = self.progress.add_task(
                lab, total=d, start=False, label=lab.ljust(self.width), t=f"{0:>7.2f}/{d:g} s", status="[dim]waiting"
            )
        self.progress.start()

    def controller_started(self, label: str, index: int, total: int, duration: float) -> None:
        self.progress.start_task(self.tasks[label])
        self.progress.update(self.tasks[label], status="")

    def controller_progress(self, label: str, t: float, duration: float) -> None:
        self.progress.update(self.tasks[label], completed=t, t=f"{t:>7.2f}/{duration:g} s")

    def controller_finished(self, label: str, status: str, t_stop: float, wall_time: float) -> None:
        style = {"ok": "green", "diverged": "red", "interrupted": "yellow"}.get(status, "")
        self.progress.update(self.tasks[label], status=f"[{style}]{status}[/]" if style else status)
        self.progress.stop_task(self.tasks[label])

    def controller_skipped(self, label: str) -> None:
        self.progress.update(self.tasks[label], status="[dim]not run")

    def notice(self, text: str) -> None:
        self.console.print(f"[yellow]{text}[/]")

    def close(self) -> None:
        self.progress.stop()


class RunLines:
    """Plain progress lines on stderr when it is not a terminal (logs, CI, pipes)."""

    every = 2.0  # s of wall time between progress lines

    def __init__(self) -> None:
        self.n = 0
        self.index: dict[str, int] = {}
        self.last = 0.0

    def _out(self, text: str) -> None:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def run_started(self, run_id: str, run_dir: Path, plan: "Plan") -> None:
        self.n = len(plan.labels)
        self.index = {lab: i + 1 for i, lab in enumerate(plan.labels)}
        self._out(f"ftclab: run {run_id}: {self.n} controller(s), {plan.scenario.sim.duration:g} s simulated each")

    def controller_started(self, label: str, index: int, total: int, duration: float) -> None:
        self._out(f"  [{index + 1}/{total}] {label}: running")
        self.last = 0.0

    def controller_progress(self, label: str, t: float, duration: float) -> None:
        now = time.monotonic()
        if now - self.last >= self.every:
            self.last = now
            self._out(f"  [{self.index[label]}/{self.n}] {label}: t = {t:.1f} / {duration:g} s")

    def controller_finished(self, label: str, status: str, t_stop: float, wall_time: float) -> None:
        self._out(f"  [{self.index[label]}/{self.n}] {label}: {status}, {t_stop:g} s simulated in {wall_time:.2f} s")

    def controller_skipped(self, label: str) -> None:
        self._out(f"  [{self.index[label]}/{self.n}] {label}: not run")

    def notice(self, text: str) -> None:
        self._out(f"ftclab: {text}")

    def close(self) -> None:
        pass
