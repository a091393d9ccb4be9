"""Damage is never silent: cut logs, manifests and metrics of the wrong JSON type, files edited
after the run, a deleted manifest and over-long run ids, each through the CLI.

One real run (scenarios/fault.toml, 0.3 s: the suite's fault_run) is made once; each test copies it into a fresh
runs directory beside an untouched copy, damages one file the way a user or a disk would, and
checks what ``runs``, ``show`` and ``compare`` say: the damaged run flagged with the file (and
field) named, exit 2 with one ``error:`` line where the run cannot be used, the other run as usual.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from helpers import ftclab_process, run_cli, single_error

ROOT = Path(__file__).resolve().parents[2]
GOOD = "20261215-120000-fault-0001"  # the untouched copy
BAD = "20261215-120100-fault-0002"  # the damaged one (started later: listed after GOOD)
MAGIC = b"\x89MCAP0\r\n"  # the MCAP magic (the spec's), which starts and ends a closed log


@pytest.fixture()
def runs(fault_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A runs directory holding GOOD and BAD, two copies of the made run (ids and start times set)."""
    monkeypatch.setenv("COLUMNS", "250")  # one table row per line
    root = tmp_path / "runs"
    for rid, started in ((GOOD, "2026-12-15T12:00:00.000000+00:00"), (BAD, "2026-12-15T12:01:00.000000+00:00")):
        shutil.copytree(fault_run, root / rid)
        m = json.loads((root / rid / "manifest.json").read_text())
        m.update(run_id=rid, started_at=started)
        (root / rid / "manifest.json").write_text(json.dumps(m, indent=2))
    return root


def cli(capsys: pytest.CaptureFixture[str], root: Path, *args: str) -> tuple[int, str, list[str]]:
    code, out, err = run_cli(capsys, *args, "--runs-dir", root)
    return code, out, err.splitlines()


def listing(capsys: pytest.CaptureFixture[str], root: Path) -> dict[str, dict[str, Any]]:
    code, out, err = cli(capsys, root, "runs", "--json")
    assert (code, err) == (0, [])
    return {r["id"]: r for r in json.loads(out)}


def table_row(capsys: pytest.CaptureFixture[str], root: Path, rid: str) -> str:
    code, out, err = cli(capsys, root, "runs")
    assert (code, err) == (0, [])
    (row,) = [line for line in out.splitlines() if line.startswith(rid)]
    return row


def edit_json(path: Path, change: Callable[[dict[str, Any]], None]) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, indent=2))


def one_error(code: int, err: list[str], *parts: str) -> None:
    single_error(code, err, *parts)


def test_the_made_run_is_clean(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    """The checks agree with what the runner wrote: its hash is sha256 of scenario.toml's text,
    and an untouched run is complete, without problems or warnings."""
    m = json.loads((runs / GOOD / "manifest.json").read_text())
    text = (runs / GOOD / "scenario.toml").read_text(encoding="utf-8")
    assert m["scenario"]["hash"] == "sha256:" + hashlib.sha256(text.encode()).hexdigest()
    assert (runs / GOOD / "signals.mcap").read_bytes()[-8:] == MAGIC
    got = listing(capsys, runs)
    assert [(r["status"], r["problems"], r["error"]) for r in got.values()] == [("complete", [], None)] * 2
    for cmd in ("show", "compare"):
        code, _, err = cli(capsys, runs, cmd, GOOD)
        assert (code, err) == (0, [])


# ----------------------------------------------------------------------------- 3. a cut log


@pytest.mark.parametrize("cut", ["half", "last 100 bytes"])
def test_a_cut_log_is_listed_damaged(capsys: pytest.CaptureFixture[str], runs: Path,
                                     monkeypatch: pytest.MonkeyPatch, cut: str) -> None:
    log = runs / BAD / "signals.mcap"
    data = log.read_bytes()
    log.write_bytes(data[: len(data) // 2] if cut == "half" else data[:-100])
    # runs looks at the log's end only: it works with the log reader broken
    import ftclab.store.mcaplog as mcaplog

    def no_read(path: Any) -> Any:
        raise AssertionError("ftclab runs read a whole log")

    monkeypatch.setattr(mcaplog, "read_log", no_read)
    got = listing(capsys, runs)
    assert got[BAD]["status"] == "damaged" and got[BAD]["problems"] == ["signals.mcap: no footer"]
    assert got[GOOD]["status"] == "complete"
    assert "damaged: signals.mcap: no footer" in table_row(capsys, runs, BAD)
    assert " complete " in table_row(capsys, runs, GOOD)
    monkeypatch.undo()
    # compare refuses it, as before; show (which does not read the log) says why
    code, _, err = cli(capsys, runs, "compare", BAD)
    one_error(code, err, str(log), "the file is damaged")
    code, out, err = cli(capsys, runs, "show", BAD)
    assert code == 0 and err == [f"warning: {log}: truncated: the log has no footer, but run {BAD} was "
                                 "finalised (the file is damaged)"]
    assert "(damaged: no footer)" in out and "writer killed" not in out


# ----------------------------------------------------------------------------- 4. wrong JSON types


def _set(*path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def change(d: dict[str, Any]) -> None:
        for k in path[:-1]:
            d = d[k]
        d[path[-1]] = value
    return change


MANIFEST_CASES = [  # (change, the field named)
    (_set("started_at", value=12345), "started_at"),
    (_set("wall_time", value="fast"), "wall_time"),
    (_set("controllers", "inftsmc", value="ok"), "controllers.inftsmc"),
    (_set("controllers", value=[1]), "controllers"),
    (_set("scenario", value="x"), "scenario"),
    (_set("controllers", "ntsmc", "wall_time", value=[]), "controllers.ntsmc.wall_time"),
    (_set("scenario", "overrides", value=["ok", 3]), "scenario.overrides.1"),
]


@pytest.mark.parametrize("change,field", MANIFEST_CASES, ids=[f for _, f in MANIFEST_CASES])
def test_a_manifest_of_wrong_types_is_one_unreadable_run(capsys: pytest.CaptureFixture[str], runs: Path,
                                                         change: Callable[[dict[str, Any]], None],
                                                         field: str) -> None:
    path = runs / BAD / "manifest.json"
    edit_json(path, change)
    got = listing(capsys, runs)
    assert got[BAD]["status"] == "unreadable" and got[BAD]["error"].startswith(f"{field}: must be ")
    assert got[GOOD]["status"] == "complete"
    assert f"unreadable: manifest.json: {field} " in table_row(capsys, runs, BAD) + " "
    assert " complete " in table_row(capsys, runs, GOOD)
    for cmd in ("show", "compare"):
        code, _, err = cli(capsys, runs, cmd, BAD)
        one_error(code, err, f"{path}: {field}: must be ")
    # by its path too (not through the listing)
    code, _, err = cli(capsys, runs, "show", str(runs / BAD))
    one_error(code, err, f"{path}: {field}: must be ")


METRICS_CASES = [
    (_set("inftsmc", "overall", value=3), "inftsmc.overall"),
    (_set("nftsmc", "overall", "rmse", value="small"), "nftsmc.overall.rmse"),
    (_set("ntsmc", value="ok"), "ntsmc"),
    (_set("inftsmc", "per_joint", "rmse", value=[0.1, "x"]), "inftsmc.per_joint.rmse.1"),
    (_set("inftsmc", "status", value=1), "inftsmc.status"),
]


@pytest.mark.parametrize("change,field", METRICS_CASES, ids=[f for _, f in METRICS_CASES])
def test_metrics_of_wrong_types_are_one_error(capsys: pytest.CaptureFixture[str], runs: Path,
                                              change: Callable[[dict[str, Any]], None], field: str) -> None:
    path = runs / BAD / "metrics.json"
    edit_json(path, change)
    for args in (("show", BAD), ("compare", BAD), ("compare", GOOD, BAD), ("show", "--json", BAD)):
        code, _, err = cli(capsys, runs, *args)
        one_error(code, err, f"{path}: {field}: must be ")


# ----------------------------------------------------------------------------- 10. tampering


def test_an_edited_scenario_is_marked_modified(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    path = runs / BAD / "scenario.toml"
    text = path.read_text()
    assert "zeta = " in text
    path.write_text(text.replace("zeta = ", "zeta = 9", 1))  # still valid: a bigger gain
    got = listing(capsys, runs)
    assert got[BAD]["status"] == "modified" and got[BAD]["problems"] == ["scenario.toml: hash differs"]
    assert got[GOOD]["status"] == "complete"
    assert "modified: scenario.toml: hash differs" in table_row(capsys, runs, BAD)
    warning = f"warning: {path}: does not match the manifest's hash"
    code, out, err = cli(capsys, runs, "show", BAD)
    assert code == 0 and len(err) == 1 and err[0].startswith(warning)
    assert "(modified: hash differs)" in out
    code, out, err = cli(capsys, runs, "compare", GOOD, BAD)
    assert code == 0 and len(err) == 1 and err[0].startswith(warning)
    assert "controllers.inftsmc.zeta" in out  # the edit itself shows in the scenario keys that differ
    code, out, _ = cli(capsys, runs, "compare", "--json", BAD)
    assert code == 0 and json.loads(out)["warnings"][0].startswith(warning[len("warning: "):])


def test_metrics_times_7_are_marked_modified(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    path = runs / BAD / "metrics.json"

    def times_7(m: dict[str, Any]) -> None:
        for ctrl in m.values():
            ctrl["overall"] = {k: v * 7 if isinstance(v, float) else v for k, v in ctrl["overall"].items()}

    edit_json(path, times_7)
    got = listing(capsys, runs)
    assert got[BAD]["status"] == "modified" and got[BAD]["problems"] == ["metrics.json: hash differs"]
    for args in (("show", BAD), ("compare", GOOD, BAD)):
        code, _, err = cli(capsys, runs, *args)
        assert code == 0 and len(err) == 1 and err[0].startswith(f"warning: {path}: does not match"), err


def test_a_run_without_checksums_is_not_modified(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    """Runs made before the manifest had checksums (the key is optional): metrics unchecked, no noise."""
    edit_json(runs / BAD / "manifest.json", lambda m: m.pop("checksums"))
    edit_json(runs / BAD / "metrics.json", lambda m: m["inftsmc"]["overall"].update(rmse=7.0))
    assert listing(capsys, runs)[BAD]["status"] == "complete"
    code, _, err = cli(capsys, runs, "show", BAD)
    assert (code, err) == (0, [])


def test_a_replaced_log_is_marked_modified(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    """A log that still ends in the magic but is not the size the run wrote (manifest "files")."""
    log = runs / BAD / "signals.mcap"
    log.write_bytes(log.read_bytes() + bytes(16) + MAGIC)
    got = listing(capsys, runs)
    assert got[BAD]["status"] == "modified" and got[BAD]["problems"] == ["signals.mcap: size differs"]


def test_a_run_without_manifest_is_listed_unreadable(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    (runs / BAD / "manifest.json").unlink()
    campaign = runs / "20261215-120200-fault_time-0003"  # a campaign: run-like name, no run files
    campaign.mkdir()
    (campaign / "campaign.json").write_text("{}")
    got = listing(capsys, runs)
    assert list(got) == [GOOD, BAD]  # still sorted by time (from the id), the campaign not a run
    assert got[BAD]["status"] == "unreadable"
    assert "unreadable: manifest.json missing" in table_row(capsys, runs, BAD)
    for cmd in ("show", "compare"):
        code, _, err = cli(capsys, runs, cmd, BAD)
        one_error(code, err, f"{runs / BAD / 'manifest.json'}: missing")


# ----------------------------------------------------------------------------- 6. long run ids


@pytest.mark.parametrize("n", [251, 256, 5000])
def test_a_very_long_run_id_is_no_such_run(capsys: pytest.CaptureFixture[str], runs: Path, n: int) -> None:
    """Longer than a file name may be (255 bytes on Linux), as an id and as a path."""
    for cmd in ("show", "compare", "replay"):  # compare looks for a campaign of that name first
        code, _, err = cli(capsys, runs, cmd, "2" * n)
        one_error(code, err, f"({n} characters): no such run in {runs}/")
    code, _, err = cli(capsys, runs, "show", "./" + "2" * n)
    one_error(code, err, ": no such run directory")


# ----------------------------------------------------------------------------- FIFOs, line ends, tampered TOML


def _cli_proc(root: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """``python -m ftclab ARGS --runs-dir ROOT`` in a subprocess with a timeout: a hang fails the test."""
    return ftclab_process(*args, "--runs-dir", root, env={"COLUMNS": "250"}, timeout=60)


@pytest.mark.parametrize("name", ["scenario.toml", "metrics.json", "signals.mcap", "manifest.json"])
def test_a_fifo_in_a_run_directory_does_not_hang(runs: Path, name: str) -> None:
    """runs, show and compare never open a FIFO for a blocking read (they hung forever)."""
    path = runs / BAD / name
    path.unlink()
    os.mkfifo(path)
    p = _cli_proc(runs, "runs", "--json")
    assert (p.returncode, p.stderr) == (0, ""), p.stderr
    got = {r["id"]: r for r in json.loads(p.stdout)}
    assert got[GOOD]["status"] == "complete"
    if name == "manifest.json":
        assert got[BAD]["status"] == "unreadable" and got[BAD]["error"] == "not a regular file (a FIFO)"
    else:
        assert got[BAD]["status"] == "damaged" and got[BAD]["problems"] == [f"{name}: not a regular file"]
    for cmd in ("show", "compare"):
        p = _cli_proc(runs, cmd, BAD)
        lines = p.stderr.splitlines()
        if cmd == "show" and name in ("scenario.toml", "signals.mcap"):  # show needs neither: it says so
            assert p.returncode == 0 and lines == [f"warning: {path}: not a regular file (a FIFO)"], p.stderr
        else:
            one_error(p.returncode, lines, str(path), "not a regular file (a FIFO)")


@pytest.mark.parametrize("name", ["scenario.toml", "metrics.json"])
def test_a_crlf_only_edit_is_marked_modified(capsys: pytest.CaptureFixture[str], runs: Path, name: str) -> None:
    """The hashes are of the files' bytes: line ends turned into CRLF are an edit (text reading hid it)."""
    path = runs / BAD / name
    path.write_bytes(path.read_bytes().replace(b"\n", b"\r\n"))
    got = listing(capsys, runs)
    assert got[BAD]["status"] == "modified" and got[BAD]["problems"] == [f"{name}: hash differs"]
    assert got[GOOD]["status"] == "complete"  # runs written before still verify


@pytest.mark.parametrize("text,why", [
    ("x = " + "[" * 100_000 + "]" * 100_000 + "\n", "line 1: nests more than 32 levels deep"),
    ("x = " + "{a = " * 5000 + "1" + "}" * 5000 + "\n", "line 1: nests more than 32 levels deep"),
    ("[sim]\nseed = " + "9" * 5000 + "\n", "line 2: an integer of more than 4300 digits"),
])
def test_a_tampered_scenario_toml_is_one_error(capsys: pytest.CaptureFixture[str], runs: Path, text: str,
                                                why: str) -> None:
    """A run's scenario.toml is read with the limits of a scenario file (was: RecursionError, exit 1)."""
    path = runs / BAD / "scenario.toml"
    path.write_text(text)
    code, _, err = cli(capsys, runs, "compare", GOOD, BAD)
    one_error(code, err, f"{path}: corrupt TOML: {why}")
    code, out, err = cli(capsys, runs, "show", BAD)  # show prints the rest, with the edit said
    assert code == 0 and len(err) == 1 and err[0].startswith(f"warning: {path}: does not match"), err
    # the reader stays light: reading a run loads no pydantic
    p = subprocess.run([sys.executable, "-c", "import sys, ftclab.store.reader; print('pydantic' in sys.modules)"],
                       capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT / "src")))
    assert p.stdout.strip() == "False", p.stderr
