"""Progress on stderr: rich bars on a terminal, plain lines in logs and pipes.

The library reports through two small interfaces, :class:`ftclab.store.runner.Reporter` (a run)
and :class:`ftclab.studies.campaign.reporter.Reporter` (a campaign), whose methods are no-ops;
the classes here are the command line's implementations of them. They share how they are chosen
(:func:`progress_style`), the bars' console and notices (:class:`_Bars`) and the line writer
(:class:`_Lines`).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from ftclab.cli.common import isatty  # noqa: F401  (also imported from here)
from ftclab.store.runner import Reporter as RunReporter
from ftclab.studies.campaign.reporter import Reporter as CampaignReporter

if TYPE_CHECKING:  # pragma: no cover
    from rich.console import Console

    from ftclab.store.runner import Plan
    from ftclab.studies.paper.jobs import Job




def progress_style(quiet: bool) -> str:
    """"quiet" (--quiet), "bars" (stderr is a terminal that can draw them) or "lines"."""
    if quiet:
        return "quiet"
    if isatty(sys.stderr) and os.environ.get("TERM") != "dumb":
        return "bars"
    return "lines"


def run_reporter(quiet: bool, console: "Console") -> RunReporter:
    """The progress of ``ftclab run``: bars on a terminal, lines otherwise, nothing with --quiet."""
    style = progress_style(quiet)
    if style == "quiet":
        return RunReporter()
    return RunBars(console) if style == "bars" else RunLines()


def campaign_reporter(quiet: bool, console: "Console | None" = None) -> CampaignReporter:
    """The progress of ``ftclab sweep``: bars on a terminal, lines otherwise, nothing with --quiet.

    ``console``: where the bars are drawn (default: a console on stderr)."""
    style = progress_style(quiet)
    if style == "quiet":
        return CampaignReporter()
    if style == "lines":
        return CampaignLines()
    if console is None:
        from rich.console import Console

        console = Console(file=sys.stderr, highlight=False)
    return CampaignBars(console)


class _Bars:
    """What the bar reporters share: a rich Progress on a console, notices printed above it."""

    def __init__(self, console: "Console", progress: Any) -> None:
        self.console = console
        self.progress = progress

    def notice(self, text: str) -> None:
        from rich.markup import escape

        self.console.print(f"[yellow]{escape(text)}[/]")

    def close(self) -> None:
        self.progress.stop()


class _Lines:
    """What the line reporters share: one flushed line on stderr at a time, notices prefixed ftclab:."""

    def _out(self, text: str) -> None:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def notice(self, text: str) -> None:
        self._out(f"ftclab: {text}")

    def close(self) -> None:
        pass


class RunBars(_Bars, RunReporter):
    """rich progress bars on stderr, one per controller, over simulated time."""

    def __init__(self, console: "Console") -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        super().__init__(console, Progress(
            TextColumn("{task.fields[label]}", style="bold"),
            BarColumn(bar_width=28),
            TextColumn("{task.fields[t]}"),
            TimeElapsedColumn(),
            TextColumn("eta"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[status]}"),
            console=console,
            transient=True,
        ))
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
        style = {"ok": "green", "diverged": "red", "limit": "red", "interrupted": "yellow"}.get(status, "")
        self.progress.update(self.tasks[label], status=f"[{style}]{status}[/]" if style else status)
        self.progress.stop_task(self.tasks[label])

    def controller_skipped(self, label: str) -> None:
        self.progress.update(self.tasks[label], status="[dim]not run")


class RunLines(_Lines, RunReporter):
    """Plain progress lines on stderr when it is not a terminal (logs, CI, pipes)."""

    every = 2.0  # s of wall time between progress lines

    def __init__(self) -> None:
        self.n = 0
        self.index: dict[str, int] = {}
        self.last = 0.0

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


class CampaignBars(_Bars, CampaignReporter):
    """A rich progress bar on stderr over a campaign's points: done / failed / remaining, elapsed and ETA."""

    def __init__(self, console: "Console") -> None:
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        super().__init__(console, Progress(
            TextColumn("[bold]{task.description}"), BarColumn(bar_width=30), MofNCompleteColumn(),
            TextColumn("[green]done {task.fields[done]}[/] · [red]failed {task.fields[failed]}[/] · "
                       "remaining {task.fields[remaining]}"),
            TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
            console=console, transient=False,
        ))
        self.task: Any = None
        self.done = self.failed = self.total = 0

    def started(self, campaign_id: str, cdir: Path, total: int, todo: int, skipped: int, executor: str) -> None:
        self.total = todo
        self.console.print(f"[dim]campaign[/] [bold cyan]{campaign_id}[/]: {total} points, {todo} to run"
                           + (f", {skipped} done before" if skipped else "") + f", on {executor}")
        # the bar's name: the campaign's name, without the id's time stamp and random tail
        self.task = self.progress.add_task(campaign_id.split("-", 2)[-1].rsplit("-", 1)[0], total=todo, done=0,
                                           failed=0, remaining=todo)
        self.progress.start()

    def point_done(self, ok: bool) -> None:
        if ok:
            self.done += 1
        else:
            self.failed += 1
        self.progress.update(self.task, advance=1, done=self.done, failed=self.failed,
                             remaining=self.total - self.done - self.failed)


class CampaignLines(_Lines, CampaignReporter):
    """Plain progress lines over a campaign's points when stderr is not a terminal (logs, CI)."""

    every = 5.0  # s of wall time between progress lines

    def __init__(self) -> None:
        self.done = self.failed = self.total = 0
        self.t0 = self.last = time.monotonic()

    def started(self, campaign_id: str, cdir: Path, total: int, todo: int, skipped: int, executor: str) -> None:
        self.total = todo
        self.t0 = self.last = time.monotonic()
        self._out(f"ftclab: campaign {campaign_id}: {total} points, {todo} to run"
                  + (f", {skipped} done before" if skipped else "") + f", on {executor}")

    def point_done(self, ok: bool) -> None:
        if ok:
            self.done += 1
        else:
            self.failed += 1
        now = time.monotonic()
        n = self.done + self.failed
        if now - self.last >= self.every or n == self.total:
            self.last = now
            rate = n / max(now - self.t0, 1e-9)
            eta = (self.total - n) / rate if rate > 0 else float("nan")
            self._out(f"  {n}/{self.total}: done {self.done}, failed {self.failed}, remaining {self.total - n}, "
                      f"elapsed {now - self.t0:.0f} s, eta {eta:.0f} s")


class JobLines(RunReporter):
    """Progress lines of one job of ``ftclab reproduce``: one per run and per controller.

    ``write`` takes one line without its newline.
    """

    def __init__(self, index: int, total: int, job: "Job", write: Callable[[str], None]) -> None:
        self.index, self.total, self.job, self.write = index, total, job, write

    def run_started(self, run_id: str, run_dir: Path, plan: Any) -> None:
        sim = plan.scenario.sim
        self.write(f"[{self.index}/{self.total}] {self.job.key}: {self.job.purpose} "
                   f"({sim.mode}, {sim.duration:g} s) -> run {run_id}")

    def controller_finished(self, label: str, status: str, t_stop: float, wall_time: float) -> None:
        extra = "" if status == "ok" else f" at t = {t_stop:.3g} s"
        self.write(f"      {label}: {status}{extra} ({wall_time:.2f} s)")

    def controller_skipped(self, label: str) -> None:
        self.write(f"      {label}: not run")
