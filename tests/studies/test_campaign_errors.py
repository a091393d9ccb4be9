"""Campaign errors: a point that cannot write its files stops the campaign whatever the error's
wording; the sweep file copied as it was read; compare --plot with a path the system refuses.

The worker task (:func:`ftclab.studies.campaign.workers.run_batch`) runs here in a thread of the
test process (``_ThreadBackend``), so a writer patched to fail is the one the task calls.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import threading
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any, Sequence

import pytest

from ftclab.errors import RunError
from ftclab.store import runstore as rs
from ftclab.studies.campaign import run as cp
from ftclab.studies.campaign import workers as cw
from ftclab.studies.sweep import load_sweep
from helpers import run_cli as _cli

ROOT = Path(__file__).resolve().parents[2]
FAULT = ROOT / "scenarios" / "fault.toml"
NOSPC = os.strerror(errno.ENOSPC).lower()

SWEEP = f"""
[sweep]
name = "disk"
base = "{FAULT.as_posix()}"
only = ["inftsmc"]
log = "metrics"

[set]
"sim.duration" = 0.05

[grid]
"controllers.inftsmc.zeta" = [80, 81, 82, 83, 84, 85, 86, 87]
"""


class _ThreadBackend:
    """The campaign backend interface on one thread of this process (the LocalBackend's stop flag too)."""

    def __init__(self, *_: Any) -> None:
        self.workers = 1
        self.label = "1 test thread"
        self.pool = ThreadPoolExecutor(1)
        self.stop = threading.Event()
        cw._STOP = self.stop  # what run_batch polls in a local worker

    def submit(self, ctx: Any, batch: list[Any]) -> Any:
        return self.pool.submit(cw.run_batch, ctx, batch)

    def wait(self, futures: Sequence[Any], timeout: float) -> set[Any]:
        return set(wait(futures, timeout=timeout, return_when=FIRST_COMPLETED)[0])

    def request_stop(self) -> None:
        self.stop.set()

    def close(self, abandon: bool = False) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


@pytest.fixture
def in_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cw, "_STOP", None)  # restored after the test
    monkeypatch.setattr(cp, "_start_backend",
                        lambda todo, full, workers, scheduler: _ThreadBackend() if todo else None)


def _sweep(tmp_path: Path) -> Path:
    p = tmp_path / "disk.toml"
    p.write_text(SWEEP, encoding="utf-8")
    return p




def _records(cdir: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (cdir / "points.jsonl").read_text().splitlines() if x.strip()]


# ----------------------------------------------------------------------------- a full disk in a point


@pytest.mark.parametrize("log", ["metrics", "full"])
def test_an_unconverted_enospc_in_a_point_stops_the_campaign(
        tmp_path: Path, in_threads: None, monkeypatch: pytest.MonkeyPatch, log: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """An OSError nothing turned into an ftclab error ("[Errno 28] ...") was a failed point like any
    other: every later point failed too, exit 1, the campaign "incomplete"."""
    calls: list[str] = []

    def full_disk(where: str) -> Any:
        def fail(*_: Any, **__: Any) -> Any:
            calls.append(where)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), where)
        return fail

    if log == "full":  # the run's signal log: its writer raises the OSError itself
        from ftclab.store.mcaplog import LogWriter
        monkeypatch.setattr(LogWriter, "write", full_disk("signals.mcap"))
    else:  # metrics only: a cache file written on the way (the simulation raises it)
        import ftclab.sim.session
        monkeypatch.setattr(ftclab.sim.session, "simulate_all", full_disk("kernel.nbi"))
    sweep = _sweep(tmp_path)
    runs = tmp_path / "runs"
    code, _, err = _cli(capsys, "sweep", sweep, "--log", log, "-q", "--runs-dir", runs)
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert NOSPC in lines[0] and calls[0] in lines[0] and "--resume" in lines[0]
    (cdir,) = [d for d in runs.iterdir() if (d / "campaign.json").exists()]
    manifest = json.loads((cdir / "campaign.json").read_text())
    assert manifest["status"] == "interrupted" and manifest["interrupted_by"] == "error", manifest
    assert NOSPC in manifest["error"]
    assert 1 <= len(calls) < 8  # stopped: not every point tried its write
    assert {r["status"] for r in _records(cdir)} == {"failed"}
    assert [p.name for p in cdir.rglob(".*")] == []  # no .tmp- run, no temp file, the lock released

    monkeypatch.undo()  # the disk has room again
    monkeypatch.setattr(cw, "_STOP", None)
    monkeypatch.setattr(cp, "_start_backend",
                        lambda todo, full, workers, scheduler: _ThreadBackend() if todo else None)
    code, out, err = _cli(capsys, "sweep", sweep, "--log", log, "-q", "--runs-dir", runs, "--resume", cdir.name)
    assert code == 0, err
    manifest = json.loads((cdir / "campaign.json").read_text())
    assert manifest["status"] == "complete" and "error" not in manifest


def test_os_errno_finds_the_oserror_behind_a_store_error(tmp_path: Path) -> None:
    """The store raises its one-line errors ``from None``: the OSError stays their __context__."""
    def write(tmp: Path) -> None:
        raise OSError(errno.EDQUOT, os.strerror(errno.EDQUOT), str(tmp))

    with pytest.raises(RunError) as info:
        rs.write_atomic(tmp_path / "x.json", write)
    assert cw.os_errno(info.value) == errno.EDQUOT
    assert cw.os_errno(RunError("no OSError behind it")) is None


# ----------------------------------------------------------------------------- the sweep file's copy


def test_the_campaign_copies_the_sweep_file_as_it_was_read(tmp_path: Path, in_threads: None) -> None:
    """The copy was a second read of the path (unbounded, and a failure silently left no copy)."""
    sweep = _sweep(tmp_path)
    original = sweep.read_bytes()
    sw, points = load_sweep(sweep)
    sweep.write_text(SWEEP + "# edited after it was read\n", encoding="utf-8")
    out = cp.run_campaign(sw, points[:2], tmp_path / "runs")
    assert out.status == "complete"
    copy = (out.dir / "sweep.toml").read_bytes()
    assert copy == original
    manifest = json.loads((out.dir / "campaign.json").read_text())
    assert manifest["sweep"]["hash"] == "sha256:" + hashlib.sha256(copy).hexdigest()

    sw, points = load_sweep(sweep)
    sweep.unlink()  # gone before the campaign starts: the copy is still made
    out = cp.run_campaign(sw, points[:1], tmp_path / "runs")
    assert (out.dir / "sweep.toml").read_bytes() == original + b"# edited after it was read\n"


# ----------------------------------------------------------------------------- compare --plot


def test_compare_plot_under_a_name_too_long(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Was an internal error (exit 1): Path.exists() raised ENAMETOOLONG."""
    plot = tmp_path / ("d" * 300) / "x.png"
    code, out, err = _cli(capsys, "compare", "latest", "--plot", plot, "--runs-dir", tmp_path / "runs")
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(plot) in lines[0] and "--plot" in lines[0], err
    assert os.strerror(errno.ENAMETOOLONG).lower() in lines[0]
    assert not (tmp_path / "runs").exists()
