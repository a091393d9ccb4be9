"""The interface a campaign reports its progress through (kept light: the command line imports it at start-up)."""

from __future__ import annotations

from pathlib import Path


class Reporter:
    """Progress of a campaign; the methods are no-ops here (the command line draws it: ftclab.cli.progress)."""

    def started(self, campaign_id: str, cdir: Path, total: int, todo: int, skipped: int, executor: str) -> None: ...

    def point_done(self, ok: bool) -> None: ...

    def notice(self, text: str) -> None: ...

    def close(self) -> None: ...
