"""A campaign directory on disk: its files, finding it, reading its manifest and point records, its lock.

Layout of a campaign directory, ``runs/<campaign_id>/`` (the id: ``<date>-<time>-<name>-<4 hex>``)::

    campaign.json        the campaign's manifest: sweep file and hash, axes, controllers, counts,
                         status, one entry per session (executor, times), versions, git
    sweep.toml           the sweep file as given
    base.toml            the base scenario with --set and [set] applied (before the axes)
    points.jsonl         one JSON line per finished point: hash, overrides, status, metrics, run id,
                         simulation and task times (append-only: the record --resume reads)
    campaign.parquet     one row per point × controller (campaign.csv without pyarrow)
    summary.md           paired statistics against the reference controller, tables by axis
    plots/<axis>.png     the summary metrics against each axis
    .lock                the pid of the process running the campaign
    <run_id>/            log = "full": an ordinary tracked run per point (ftclab.store.runner); list them
                         with  ftclab runs --runs-dir runs/<campaign_id>

A campaign directory has no ``manifest.json``, so ``ftclab runs`` does not list it as a run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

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
    if p.is_dir() and is_campaign(p):
        return p
    if text == "campaign:latest" or (latest and text == "latest"):
        found = list_campaigns(root)
        return found[-1] if found else None
    if os.sep in text or text.startswith("."):
        return None
    if (root / text).is_dir() and is_campaign(root / text):
        return root / text
    matches = [c for c in list_campaigns(root) if c.name.startswith(text)]
    if len(matches) != 1:
        return None
    if any(r.run_id.startswith(text) for r in rs.list_runs(root)):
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
    """One process at a time per campaign directory (a pid file; a dead owner's lock is taken over)."""

    def __init__(self, cdir: Path) -> None:
        self.path = cdir / LOCK_FILE
        self.held = False

    def acquire(self) -> None:
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and rs.pid_alive(pid):
                    raise RunError(f"the campaign is in progress in another process (pid {pid})",
                                   file=str(self.path.parent))
                try:
                    self.path.unlink()
                except FileNotFoundError:
                    pass
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            self.held = True
            return
        raise RunError("cannot lock the campaign", file=str(self.path.parent))  # pragma: no cover

    def release(self) -> None:
        if self.held:
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
            self.held = False
