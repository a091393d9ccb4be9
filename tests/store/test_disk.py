"""Full disks, read-only file systems and output paths: one-line errors (exit 2), nothing half-written.

Disks are real: a small tmpfs (mounted here, so these tests need root; they skip with the reason
otherwise) sized so that it fills at the intended moment, or a read-only bind mount. Where the
moment is too narrow to hit with sizes (the end of a run), the writer is patched to fail with
ENOSPC there. Sizes (measured): a 0.02 s one-controller run of fault.toml takes 6 pages of tmpfs
(~24 kB), a 0.2 s run of its 3 controllers logs ~140 kB, a 0.2 s one-controller replay is ~250 kB.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Callable, Iterator

import pytest

from ftclab.cli.root import main
from ftclab.errors import RunError
from helpers import run_cli as cli

ROOT = Path(__file__).resolve().parents[2]
FAULT = ROOT / "scenarios" / "fault.toml"
TINY = ["--set", "sim.duration=0.02", "--only", "inftsmc"]  # ~24 kB on tmpfs
SMALL = ["--set", "sim.duration=0.2"]  # its log alone is ~140 kB
NOSPC = "no space left on device"
ROFS = "read-only file system"


def _mount(args: list[str], where: Path) -> None:
    where.mkdir(parents=True, exist_ok=True)
    p = subprocess.run(["mount", *args, str(where)], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount here ({p.stderr.strip() or 'not permitted'}): these tests need root")


@pytest.fixture
def mounts() -> Iterator[list[Path]]:
    made: list[Path] = []
    yield made
    for m in reversed(made):
        subprocess.run(["umount", "-l", str(m)], capture_output=True)


@pytest.fixture
def tmpfs(tmp_path: Path, mounts: list[Path]) -> Callable[[str], Path]:
    """tmpfs("64k"): a new tmpfs of that size (unmounted after the test)."""
    def make(size: str) -> Path:
        d = tmp_path / f"tmpfs{len(mounts)}"
        _mount(["-t", "tmpfs", "-o", f"size={size}", "tmpfs"], d)
        mounts.append(d)
        return d
    return make


@pytest.fixture
def read_only(tmp_path: Path, mounts: list[Path]) -> Callable[[Path], Path]:
    """read_only(dir): dir seen through a read-only bind mount."""
    def make(src: Path) -> Path:
        d = tmp_path / f"ro{len(mounts)}"
        _mount(["-o", "bind", str(src)], d)
        mounts.append(d)
        subprocess.run(["mount", "-o", "remount,bind,ro", str(d)], check=True)
        return d
    return make


def _fill(disk: Path, leave: int) -> None:
    """Fill a disk until only about ``leave`` bytes are free."""
    free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
    (disk / "filler").write_bytes(b"\0" * max(0, free - leave))




def _one_error(err: str, *needles: str) -> str:
    """The stderr of a user error: one line 'error: ...' holding every needle, no traceback."""
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err and "internal error" not in err, err
    for s in needles:
        assert s in lines[0], lines[0]
    return lines[0]


def tree(d: Path) -> dict[str, bytes | None]:
    """Every path under d with its content (None for a directory): what 'unchanged' compares."""
    return {str(p.relative_to(d)): (None if p.is_dir() else p.read_bytes()) for p in sorted(d.rglob("*"))
            if p.name != "filler"}


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(runs dir, run dir) of one 0.2 s run of inftsmc on an ordinary disk."""
    runs = tmp_path_factory.mktemp("stored") / "runs"
    assert main(["run", str(FAULT), "--set", "sim.duration=0.2", "--only", "inftsmc", "-q",
                 "--runs-dir", str(runs)]) == 0
    (run,) = [p for p in runs.iterdir() if not p.name.startswith(".")]
    return runs, run


# ----------------------------------------------------------------------------- item 1: ftclab run


def test_run_fills_the_disk_while_logging(tmpfs: Callable[[str], Path],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    disk = tmpfs("64k")
    runs = disk / "runs"
    assert cli(capsys, "run", FAULT, *TINY, "-q", "--runs-dir", runs)[0] == 0  # fits: ~24 kB
    before = tree(runs)
    code, _, err = cli(capsys, "run", FAULT, *SMALL, "-q", "--runs-dir", runs)
    assert code == 2
    _one_error(err, "signals.mcap", NOSPC)
    assert tree(runs) == before  # no .tmp- directory, the earlier run untouched


def test_run_on_a_full_disk_writes_nothing(tmpfs: Callable[[str], Path],
                                           capsys: pytest.CaptureFixture[str]) -> None:
    disk = tmpfs("64k")
    (disk / "runs").mkdir()
    _fill(disk, 0)
    code, _, err = cli(capsys, "run", FAULT, *TINY, "-q", "--runs-dir", disk / "runs")
    assert code == 2  # was: internal error: OSError [Errno 28] at runstore.py (exit 1)
    _one_error(err, "scenario.toml", NOSPC)
    assert list((disk / "runs").iterdir()) == []


def test_run_disk_full_at_the_last_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """metrics.json is written after the log is closed: the disk fills there (half of it written)."""
    real = Path.write_bytes  # the store writes its files as bytes (what it hashes)

    def write_bytes(self: Path, data: bytes) -> int:
        if self.name.startswith(".metrics.json"):
            real(self, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", write_bytes)
    runs = tmp_path / "runs"
    code, _, err = cli(capsys, "run", FAULT, *TINY, "-q", "--runs-dir", runs)
    assert code == 2
    line = _one_error(err, NOSPC)
    assert line.split(": ")[1].endswith("/metrics.json"), line
    assert not runs.exists() or list(runs.iterdir()) == []  # the runs dir it made is gone too


def test_run_on_a_read_only_runs_dir(tmp_path: Path, read_only: Callable[[Path], Path],
                                     capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "src").mkdir()
    ro = read_only(tmp_path / "src")
    code, _, err = cli(capsys, "run", FAULT, *TINY, "-q", "--runs-dir", ro)
    assert code == 2
    _one_error(err, str(ro), ROFS)
    code, _, err = cli(capsys, "run", FAULT, *TINY, "-q", "--runs-dir", ro / "runs")
    assert code == 2
    _one_error(err, str(ro / "runs"), ROFS)


# ----------------------------------------------------------------------------- item 1: replay, compare


def test_replay_onto_a_full_disk(stored: tuple[Path, Path], tmpfs: Callable[[str], Path],
                                 capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    disk = tmpfs("64k")  # the recording is ~250 kB
    (disk / "old.rrd").write_bytes(b"old recording")
    for name in ("new.rrd", "old.rrd"):
        code, _, err = cli(capsys, "replay", run, "-o", disk / name, "--runs-dir", runs)
        assert code == 2  # was: RuntimeError: File-writer thread shut down prematurely (exit 1)
        _one_error(err, str(disk / name), NOSPC)
        assert sorted(p.name for p in disk.iterdir()) == ["old.rrd"]  # no partial file, no temp file
    assert (disk / "old.rrd").read_bytes() == b"old recording"


def test_replay_onto_a_read_only_disk(stored: tuple[Path, Path], tmp_path: Path,
                                      read_only: Callable[[Path], Path], capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    (tmp_path / "src").mkdir()
    ro = read_only(tmp_path / "src")
    code, _, err = cli(capsys, "replay", run, "-o", ro / "x.rrd", "--runs-dir", runs)
    assert code == 2
    _one_error(err, str(ro / "x.rrd"), ROFS)


def test_compare_plot_onto_a_full_disk(stored: tuple[Path, Path], tmpfs: Callable[[str], Path],
                                       capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    disk = tmpfs("64k")
    _fill(disk, 8192)  # the plot is larger than 8 kB
    code, _, err = cli(capsys, "compare", run, "--plot", disk / "cmp.png", "--runs-dir", runs)
    assert code == 2
    _one_error(err, str(disk / "cmp.png"), "cannot write the plot", NOSPC)
    assert sorted(p.name for p in disk.iterdir()) == ["filler"]


def test_paper_figure_onto_a_full_disk(tmpfs: Callable[[str], Path]) -> None:
    """ftclab reproduce writes its figures through the same helper (a run of it takes ~20 s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ftclab.studies.paper import figures

    disk = tmpfs("64k")
    _fill(disk, 4096)
    fig, ax = plt.subplots()
    ax.plot(range(100_000))
    with pytest.raises(RunError) as err:
        figures._save(fig, disk / "fig5.png")
    assert str(err.value) == f"{disk / 'fig5.png'}: cannot write: {NOSPC}"
    assert sorted(p.name for p in disk.iterdir()) == ["filler"]


# ----------------------------------------------------------------------------- item 1: sweep

SWEEP = f"""
[sweep]
name = "two"
base = "{FAULT}"
log = "metrics"
metrics = ["rmse_late", "rmse"]

[set]
"sim.duration" = 0.2

[grid]
"faults.0.start" = [0.05, 0.1]
"""


def test_sweep_fills_the_disk_and_resumes(tmp_path: Path, tmpfs: Callable[[str], Path],
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """64 kB hold the campaign's records and table (~36 kB of pages) but not its ~40 kB plot."""
    sweep = tmp_path / "two.toml"
    sweep.write_text(SWEEP, encoding="utf-8")
    disk = tmpfs("64k")
    code, _, err = cli(capsys, "sweep", sweep, "-w", "1", "-q", "--plots", "--runs-dir", disk)
    assert code == 2  # was: internal error from the PNG writer (exit 1), campaign.json left "running"
    line = _one_error(err, NOSPC, "--resume")
    (cdir,) = list(disk.iterdir())
    assert str(cdir / "plots") in line
    manifest = json.loads((cdir / "campaign.json").read_text())
    assert manifest["status"] == "interrupted" and NOSPC in manifest["error"] and "pid" not in manifest
    records = [json.loads(x) for x in (cdir / "points.jsonl").read_text().splitlines()]
    assert [r["status"] for r in records] == ["complete", "complete"]
    assert [p.name for p in cdir.rglob(".*")] == []  # no temp file, the lock released
    assert list((cdir / "plots").iterdir()) == []

    subprocess.run(["mount", "-o", "remount,size=512k", str(disk)], check=True)
    code, out, err = cli(capsys, "sweep", sweep, "-w", "1", "--plots", "--runs-dir", disk, "--resume", cdir.name)
    assert code == 0, err
    assert "complete: 2 points (0 run, 2 done before" in " ".join(out.split())
    manifest = json.loads((cdir / "campaign.json").read_text())
    assert manifest["status"] == "complete" and "error" not in manifest and "interrupted_by" not in manifest
    assert [p.name for p in (cdir / "plots").iterdir()] == ["faults.0.start.png"]


def test_sweep_with_full_logs_stops_at_the_first_run_it_cannot_write(
        tmp_path: Path, tmpfs: Callable[[str], Path], capsys: pytest.CaptureFixture[str]) -> None:
    """96 kB hold the campaign's start (~20 kB of pages) but no run (a 0.2 s run of 3 controllers
    takes more than 120 kB): was exit 1 with every point "failed" and the campaign "incomplete"."""
    sweep = tmp_path / "two.toml"
    sweep.write_text(SWEEP, encoding="utf-8")
    disk = tmpfs("96k")
    code, _, err = cli(capsys, "sweep", sweep, "--log", "full", "-w", "1", "-q", "--runs-dir", disk)
    assert code == 2
    _one_error(err, "signals.mcap", NOSPC, "--resume")
    (cdir,) = list(disk.iterdir())
    assert json.loads((cdir / "campaign.json").read_text())["status"] == "interrupted"
    assert [p.name for p in cdir.rglob(".*")] == []  # no .tmp- run, no temp file, the lock released
    subprocess.run(["mount", "-o", "remount,size=2m", str(disk)], check=True)
    code, out, err = cli(capsys, "sweep", sweep, "-w", "1", "--plots", "--runs-dir", disk, "--resume", cdir.name)
    assert code == 0, err
    assert json.loads((cdir / "campaign.json").read_text())["status"] == "complete"


def test_a_torn_points_line_does_not_swallow_the_next_record(tmp_path: Path) -> None:
    """A full disk can cut points.jsonl inside a line; the next session's first record starts a new one."""
    from ftclab.studies.campaign.run import _PointsFile
    from ftclab.studies.campaign.layout import read_records

    (tmp_path / "points.jsonl").write_text('{"hash": "a", "status": "complete"}\n{"hash": "b", "sta')
    with _PointsFile(tmp_path) as pf:
        pf.append({"hash": "c", "status": "complete"})
    assert sorted(read_records(tmp_path)) == ["a", "c"]


# ----------------------------------------------------------------------------- item 7: replay -o paths


def test_replay_refuses_another_runs_directory(stored: tuple[Path, Path], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    other = runs / "20260101-000000-other-abcd"
    (other / "sub").mkdir(parents=True)
    (runs / "notes").mkdir(exist_ok=True)
    before = tree(runs)
    for target in (other / "replay.rrd", other / "sub" / "x.rrd"):  # a run by its id, no manifest needed
        code, _, err = cli(capsys, "replay", run, "-o", target, "--runs-dir", runs)
        assert code == 2
        _one_error(err, str(target), "another run (20260101-000000-other-abcd)")
    # a run by its manifest (format and run_id), whatever its name
    (other / "manifest.json").write_text('{"format": 1, "run_id": "x"}')
    renamed = other.rename(tmp_path / "elsewhere")
    code, _, err = cli(capsys, "replay", run, "-o", renamed / "x.rrd", "--runs-dir", runs)
    assert code == 2
    _one_error(err, "another run (elsewhere)")
    renamed.rename(other)
    (other / "manifest.json").unlink()
    assert tree(runs) == before
    # its own directory and a plain directory of the runs dir are fine
    for target in (run / "mine.rrd", runs / "notes" / "x.rrd"):
        code, _, err = cli(capsys, "replay", run, "-o", target, "--runs-dir", runs)
        assert code == 0, err
        assert target.read_bytes()[:4] == b"RRF2"  # the rrd stream's magic
        target.unlink()


@pytest.mark.parametrize("case", ["directory", "fifo", "proc", "dev"])
def test_replay_refuses_special_outputs(stored: tuple[Path, Path], tmp_path: Path, case: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    target = {"directory": tmp_path / "d.rrd", "fifo": tmp_path / "f.rrd", "proc": Path("/proc/x.rrd"),
              "dev": Path("/dev/x.rrd")}[case]
    if case == "directory":
        target.mkdir()
    if case == "fifo":
        os.mkfifo(target)
    before = target.lstat() if target.exists() else None
    code, _, err = cli(capsys, "replay", run, "-o", target, "--runs-dir", runs)
    assert code == 2
    _one_error(err, str(target), {"directory": "is a directory", "fifo": "not a regular file",
                                  "proc": "special file system (/proc)", "dev": "special file system (/dev)"}[case])
    if case in ("directory", "fifo"):
        assert target.is_dir() if case == "directory" else target.is_fifo()
        assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]  # no temp file beside it
    else:  # not created (or, left by someone else, not touched)
        assert (target.lstat() if target.exists() else None) == before


def test_replay_says_it_replaces_a_file(stored: tuple[Path, Path], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    target = tmp_path / "x.rrd"
    code, _, err = cli(capsys, "replay", run, "-o", target, "--runs-dir", runs)
    assert code == 0 and "replacing" not in err
    target.write_bytes(b"old")
    code, _, err = cli(capsys, "replay", run, "-o", target, "--runs-dir", runs)
    assert code == 0
    assert f"replacing {target}" in err
    assert target.read_bytes()[:4] == b"RRF2" and sorted(p.name for p in tmp_path.iterdir()) == ["x.rrd"]


def test_replay_replaces_a_symlink_not_its_target(stored: tuple[Path, Path], tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    (tmp_path / "target.rrd").write_bytes(b"somebody's recording")
    link = tmp_path / "link.rrd"
    link.symlink_to("target.rrd")
    code, _, err = cli(capsys, "replay", run, "-o", link, "--runs-dir", runs)
    assert code == 0, err
    assert f"replacing the symbolic link {link} (to target.rrd)" in " ".join(err.split())
    assert not link.is_symlink() and link.read_bytes()[:4] == b"RRF2"
    assert (tmp_path / "target.rrd").read_bytes() == b"somebody's recording"


# ----------------------------------------------------------------------------- item 3: replay of a damaged log


def _copy_run(run: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(run, dest)
    (dest / "replay.rrd").unlink(missing_ok=True)
    return dest


@pytest.mark.parametrize("cut", ["half", "last 100 bytes"])
def test_replay_refuses_a_finalised_runs_truncated_log(stored: tuple[Path, Path], tmp_path: Path, cut: str,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    d = _copy_run(run, tmp_path / "runs" / run.name)
    log = d / "signals.mcap"
    data = log.read_bytes()
    log.write_bytes(data[: len(data) // 2] if cut == "half" else data[:-100])
    code, _, err = cli(capsys, "replay", d, "--runs-dir", tmp_path / "runs")
    assert code == 2  # was: exit 0 and a shorter recording
    _one_error(err, str(log), f"truncated: the log has no footer, but run {run.name} was finalised")
    assert not (d / "replay.rrd").exists()


def test_replay_of_an_unfinished_runs_log_warns(stored: tuple[Path, Path], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    d = _copy_run(run, tmp_path / "runs" / f".tmp-{run.name}")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    manifest = json.loads((d / "manifest.json").read_text())
    manifest.update(status="running", pid=int(dead.stdout))  # its writer was killed
    (d / "manifest.json").write_text(json.dumps(manifest))
    log = d / "signals.mcap"
    log.write_bytes(log.read_bytes()[:-100])
    code, out, err = cli(capsys, "replay", d, "--runs-dir", tmp_path / "runs")
    assert code == 0, err
    assert "warning:" in err and "no footer (its writer was killed)" in err
    assert (d / "replay.rrd").read_bytes()[:4] == b"RRF2"


# ----------------------------------------------------------------------------- names too long, other manifests


def test_replay_to_a_name_too_long(stored: tuple[Path, Path], tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    runs, run = stored
    long = "x" * 300  # longer than a file name may be (255 bytes)
    for target in (tmp_path / f"{long}.rrd", tmp_path / long / "x.rrd"):  # was: OSError, exit 1
        code, _, err = cli(capsys, "replay", run, "-o", target, "--runs-dir", runs)
        assert code == 2
        _one_error(err, str(target), "file name too long")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args", [["runs"], ["runs", "--json"], ["show", "latest"], ["compare", "latest"],
                                  ["compare", "campaign:latest"], ["replay", "latest"]])
def test_a_runs_dir_name_too_long(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str]) -> None:
    root = tmp_path / ("r" * 300)
    code, out, err = cli(capsys, *args, "--runs-dir", root)  # was: OSError in the listing, exit 1
    assert code == 2 and out == ""
    _one_error(err, f"{root}: cannot use the runs directory: file name too long")


def test_replay_into_a_directory_with_an_unrelated_manifest(stored: tuple[Path, Path], tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """A web project's manifest.json does not make its directory a run (runs and replay agree)."""
    runs, run = stored
    site = tmp_path / "site"
    (site / "assets").mkdir(parents=True)
    (site / "manifest.json").write_text('{"name": "my app", "icons": []}')
    for target in (site / "x.rrd", site / "assets" / "x.rrd"):
        code, _, err = cli(capsys, "replay", run, "-o", target, "--runs-dir", runs)
        assert code == 0, err  # was: "is inside the directory of another run (site)"
        assert target.read_bytes()[:4] == b"RRF2"
    (runs / "site").mkdir()
    (runs / "site" / "manifest.json").write_text('{"name": "my app"}')
    try:
        code, out, err = cli(capsys, "runs", "--json", "--runs-dir", runs)
        assert code == 0 and [r["id"] for r in json.loads(out)] == [run.name], err
    finally:
        (runs / "site" / "manifest.json").unlink()
        (runs / "site").rmdir()
