"""Outputs that must not destroy what is not theirs (issue 24, items 1, 2): every path a command writes
(export -o, compare --plot, replay -o, reproduce --out, an MLflow sqlite file) goes through
ftclab.store.output; a device, a FIFO, a symbolic link's target and the run store's directories are
never replaced; a FIFO, /dev/null and /dev/stdout get the output as a stream.

Nothing here touches the machine's own devices but /dev/null, after a private node of the null device
(os.mknod) took the same export: a regression would replace the private node and stop there.

Checked against the file system itself (os.stat before and after, the bytes of every run file) and
against what the same command writes to a regular file.
"""

from __future__ import annotations

import csv
import io
import os
import socket
import stat
import threading
from pathlib import Path
from typing import Any

import pytest

from ftclab.cli.root import main
from ftclab.errors import RunError
from helpers import run_cli, single_error

ROOT = Path(__file__).resolve().parents[2]
FAULT = ROOT / "scenarios" / "fault.toml"


def cli(capsys: pytest.CaptureFixture[str], *args: Any) -> tuple[int, str, list[str]]:
    code, out, err = run_cli(capsys, *args)
    return code, out, err.strip().splitlines()


def tree(d: Path) -> dict[str, Any]:
    """Every entry under ``d``: a file's bytes, a directory as None, a link as its text; the index
    (a cache a command may rewrite) left out."""
    out: dict[str, Any] = {}
    for p in sorted(d.rglob("*")):
        if p.name.startswith(".index"):
            continue
        out[str(p.relative_to(d))] = ("->" + os.readlink(p)) if p.is_symlink() else None if p.is_dir() \
            else p.read_bytes()
    return out


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A runs directory with one short run of one controller, and a copy of its table written to a
    regular file (what every stream must receive)."""
    d = tmp_path_factory.mktemp("outputs")
    runs = d / "runs"
    assert main(["run", str(FAULT), "--set", "sim.duration=0.2", "--only", "inftsmc", "--runs-dir", str(runs),
                 "-q", "--json"]) == 0
    (run,) = [p for p in runs.iterdir() if p.is_dir() and not p.name.startswith(".")]
    table = d / "table.csv"
    assert main(["export", "-o", str(table), "--runs-dir", str(runs)]) == 0
    return {"root": runs, "run": run, "table": table}


# ----------------------------------------------------------------------------- item 1: devices, FIFOs, links


def _node(path: Path, major: int, minor: int) -> Path:
    """A private character device node (as root only): what a regression would replace is then this
    node, not the machine's own device."""
    try:
        os.mknod(path, 0o600 | stat.S_IFCHR, os.makedev(major, minor))
    except PermissionError:
        pytest.skip("making a device node needs root")
    return path


def test_export_to_dev_null_leaves_the_device(store: dict[str, Path], tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """Was: run as root, the atomic rename replaced /dev/null with a regular file. Tried first on a
    private node of the null device (1, 3: its numbers on Linux), so that a regression does not break
    the machine's /dev/null; then on /dev/null itself, put back if it were replaced all the same."""
    runs = tree(store["root"])
    null = os.stat(os.devnull)
    assert stat.S_ISCHR(null.st_mode)
    mine = _node(tmp_path / "null", os.major(null.st_rdev), os.minor(null.st_rdev))
    for path in (mine, Path(os.devnull)):
        before = os.stat(path)
        try:
            for fmt in ("csv", "json", "parquet"):
                code, out, err = cli(capsys, "export", "-f", fmt, "-o", path, "--runs-dir", store["root"])
                assert code == 0, err
                after = os.stat(path)
                assert stat.S_ISCHR(after.st_mode) and (after.st_ino, after.st_rdev) == (before.st_ino, before.st_rdev)
        finally:
            if path != mine and not stat.S_ISCHR(os.stat(path).st_mode):  # the safety net: put it back
                os.unlink(path)
                os.mknod(path, 0o666 | stat.S_IFCHR, null.st_rdev)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["null"]  # no temporary file beside it
    assert tree(store["root"]) == runs


def _read_fifo(path: Path, got: list[bytes]) -> threading.Thread:
    def read() -> None:
        with open(path, "rb") as f:
            got.append(f.read())

    t = threading.Thread(target=read, daemon=True)
    t.start()
    return t


def _release(path: Path, t: threading.Thread) -> None:
    """Let a reader still waiting for a writer go (a command that refused never opened the FIFO)."""
    if t.is_alive():
        fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)  # succeeds: the reader has it open
        os.close(fd)
    t.join(10)
    assert not t.is_alive()


def test_export_to_a_fifo_is_a_stream(store: dict[str, Path], tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "t.csv"
    os.mkfifo(fifo)
    got: list[bytes] = []
    t = _read_fifo(fifo, got)
    code, out, err = cli(capsys, "export", "-o", fifo, "--runs-dir", store["root"])
    _release(fifo, t)
    assert code == 0, err
    assert got == [store["table"].read_bytes()]  # the same bytes as a regular file gets
    rows = list(csv.DictReader(io.StringIO(got[0].decode())))
    assert [r["controller"] for r in rows] == ["inftsmc"]
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]


def test_a_symlink_is_replaced_not_written_through(store: dict[str, Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "theirs.csv"
    target.write_bytes(b"somebody else's table\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    code, out, err = cli(capsys, "export", "-o", link, "--runs-dir", store["root"])
    assert code == 0, err
    assert target.read_bytes() == b"somebody else's table\n"
    assert not link.is_symlink() and link.read_bytes() == store["table"].read_bytes()
    assert any(f"replacing the symbolic link {link}" in line for line in err), err
    # a link to a run's file: the link goes, the run's file stays
    runs = tree(store["root"])
    link.unlink()
    link.symlink_to(store["run"] / "metrics.json")
    code, _, err = cli(capsys, "export", "-o", link, "--runs-dir", store["root"])
    assert code == 0, err
    assert tree(store["root"]) == runs


def test_dev_stdout_is_a_stream_and_the_summary_goes_to_stderr(store: dict[str, Path], tmp_path: Path,
                                                               capfd: pytest.CaptureFixture[str]) -> None:
    """/dev/stdout is a link to /proc/self/fd/1, whatever fd 1 is (here pytest's capture file): written
    through fd 1, neither replaced nor reopened; "wrote N rows" is not mixed into the table. A link
    of this test's own to /proc/self/fd/1 stands for /dev/stdout, so that a regression replaces it,
    not the machine's /dev/stdout."""
    stdout = tmp_path / "stdout"
    stdout.symlink_to("/proc/self/fd/1")
    capfd.readouterr()
    code = main(["export", "-o", str(stdout), "--runs-dir", str(store["root"])])
    out, err = capfd.readouterr()
    assert code == 0, err
    assert out.encode() == store["table"].read_bytes()
    assert "wrote 1 row(s)" in err and stdout.is_symlink()


@pytest.mark.parametrize("case", ["socket", "zero", "fifo-replay"])
def test_other_special_files_are_refused_and_left(store: dict[str, Path], tmp_path: Path, case: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    if case == "socket":
        path = tmp_path / "s.csv"
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(str(path))
        args, part = ["export", "-o", path], "is not a regular file (a socket)"
    elif case == "zero":  # a device neither the null device nor a terminal (a private /dev/zero): not even opened
        path = _node(tmp_path / "zero", 1, 5)
        args, part = ["export", "-o", path], "is not a regular file (a character device)"
    else:  # a recording goes to a file only
        path = tmp_path / "r.rrd"
        os.mkfifo(path)
        args, part = ["replay", store["run"], "-o", path], "is not a regular file (a FIFO)"
    before = os.lstat(path)
    code, _, err = cli(capsys, *args, "--runs-dir", store["root"])
    single_error(code, err, str(path), part)
    after = os.lstat(path)
    assert (stat.S_IFMT(after.st_mode), after.st_ino) == (stat.S_IFMT(before.st_mode), before.st_ino)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


# ----------------------------------------------------------------------------- item 2: the run store


def test_outputs_inside_a_run_are_refused(store: dict[str, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """Was: export -o RUN/table.csv wrote into the run's directory, which rerun --verify and the
    digests then see as damage. Also through '..' and through a symbolic link to the directory."""
    root, run = store["root"], store["run"]
    (tmp_path / "via").symlink_to(run)
    campaign = root / "20260101-000000-camp-abcd"  # a campaign's directory: its campaign.json marks it
    campaign.mkdir()
    (campaign / "campaign.json").write_text("{}")
    (root / ".trash").mkdir(exist_ok=True)
    index = (root / ".index.sqlite").read_bytes()  # what tree() leaves out
    before = tree(root)
    cases = [
        (["export", "-o", run / "table.csv"], "--output", f"a run ({run.name})"),
        (["export", "-o", root / "x" / ".." / run.name / "t.json", "-f", "json"], "--output", f"a run ({run.name})"),
        (["export", "-o", tmp_path / "via" / "t.csv"], "--output", f"a run ({run.name})"),
        (["export", "-o", campaign / "campaign.parquet"], "--output", f"a campaign ({campaign.name})"),
        (["compare", run, "--plot", run / "e.png"], "--plot", f"a run ({run.name})"),
        (["compare", run, "--plot", tmp_path / "via" / "e.png"], "--plot", f"a run ({run.name})"),
        (["export", "-o", root / ".index.sqlite"], "--output", "the run store's own"),
        (["export", "-o", root / ".trash" / "t.csv"], "--output", "the run store's own"),
    ]
    (root / "x").mkdir()
    for args, option, part in cases:
        code, _, err = cli(capsys, *args, "--runs-dir", root)
        single_error(code, err, option, part)
    (root / "x").rmdir()
    assert tree(root) == before and (root / ".index.sqlite").read_bytes() == index
    # beside the runs, in the runs directory itself: fine
    code, _, err = cli(capsys, "export", "-o", root / "table.csv", "--runs-dir", root)
    assert code == 0, err
    (root / "table.csv").unlink()
    campaign.joinpath("campaign.json").unlink()
    campaign.rmdir()


def test_reproduce_refuses_an_out_inside_a_run_before_running(store: dict[str, Path],
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    root, run = store["root"], store["run"]
    before = tree(root)
    code, _, err = cli(capsys, "reproduce", "--out", run / "report", "--runs-dir", root, "--job", "normal", "-q")
    single_error(code, err, "--out", f"a run ({run.name})")
    assert tree(root) == before  # no run was made, nothing was written


def test_every_refusal_is_checked_before_the_work() -> None:
    """The Python API: check_output says what a path is without writing anything."""
    from ftclab.store.output import check_output

    assert check_output("/dev/null").stream
    assert check_output(os.devnull, streams=True).kind == "stream"
    with pytest.raises(RunError, match="this output is written to a file only"):
        check_output(os.devnull, streams=False)
    with pytest.raises(RunError, match="special file system"):
        check_output("/proc/x.csv")


def test_a_runs_directory_inside_a_run_is_refused(store: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    # the same class as an output inside a run: new runs there would be files the run's checks see as damage
    run_dir = store["run"]
    before = sorted(p.relative_to(run_dir) for p in run_dir.rglob("*"))
    for inside in (run_dir, run_dir / "sub", run_dir / ".." / run_dir.name / "deeper"):
        code, _, err = cli(capsys, "run", FAULT, "--set", "sim.duration=0.01", "--runs-dir", inside, "-q")
        single_error(code, err, "inside the run", run_dir.name)
    assert sorted(p.relative_to(run_dir) for p in run_dir.rglob("*")) == before
