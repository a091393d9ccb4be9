"""One reference to a stored run (ftclab.store.reader.Run) and one resolver of what a user types
(ftclab.store.resolve.resolve_run), through the real command line and the Python API.

Every command that takes a RUN must accept the same forms and refuse the same refs with the same
one line (exit 2): checked command by command on one store. Which run a ref names is computed
here from the files themselves (the directory listing, the manifests' ``started_at``, the
annotations files), not by ftclab's index or listing. The store: two short real runs, a copy of
one under another id with a corrupt manifest, and a killed run's ``.tmp-`` leftovers.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import pytest

import ftclab
from ftclab.cli.root import main
from ftclab.errors import RunError
from ftclab.store import runstore as rs
from helpers import run_cli as cli, single_error

ROOT = Path(__file__).resolve().parents[2]
FAULT = ROOT / "scenarios" / "fault.toml"
SHORT = ["--set", "sim.duration=0.05", "--only", "inftsmc", "-q"]  # 51 samples: the shortest useful run
# sorts before every real run (made now) by its id's date, and has no started_at to sort by
BROKEN = "20000101-000000-fault-beef"
KILLED = "20000101-000001-fault-dead"


def _dead_pid() -> int:
    pid = 999_999  # above the default pid_max (32768 / 4194304 is the cap): no process has it
    while rs.pid_alive(pid):
        pid += 1
    return pid


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    runs = tmp_path_factory.mktemp("runref") / "runs"
    assert main(["run", str(FAULT), *SHORT, "--name", "first", "--tag", "both", "--runs-dir", str(runs)]) == 0
    assert main(["run", str(FAULT), *SHORT, "--tag", "both", "--tag", "second", "--runs-dir", str(runs)]) == 0
    a, b = sorted(p for p in runs.iterdir() if p.is_dir())
    broken = runs / BROKEN
    shutil.copytree(a, broken)
    (broken / rs.MANIFEST_FILE).write_text("{\n")
    (broken / "annotations.toml").unlink()  # not a second "first"
    killed = runs / f"{rs.TMP_PREFIX}{KILLED}"
    shutil.copytree(b, killed)
    (killed / "annotations.toml").unlink()
    man = json.loads((killed / rs.MANIFEST_FILE).read_text())
    man.update(run_id=KILLED, status="running", pid=_dead_pid())
    (killed / rs.MANIFEST_FILE).write_text(json.dumps(man))
    os.utime(killed, (0, 0))  # old: not a run whose writer has just started
    return runs


def _real(store: Path) -> list[str]:
    """The ids of the readable runs, oldest first, by their manifests' started_at (read here)."""
    found = []
    for p in store.iterdir():
        try:
            m = json.loads((p / rs.MANIFEST_FILE).read_text())
        except (OSError, ValueError):
            continue
        if not p.name.startswith("."):
            found.append((m["started_at"], p.name))
    return [i for _, i in sorted(found)]


def _tree(d: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(d)): (None if p.is_dir() else p.read_bytes()) for p in sorted(d.rglob("*"))
            if not p.name.startswith(".index")}


# every command that takes a RUN, with arguments that would otherwise succeed or change nothing
COMMANDS = {
    "show": lambda ref, tmp: ["show", ref],
    "compare": lambda ref, tmp: ["compare", ref],
    "replay": lambda ref, tmp: ["replay", ref, "-o", tmp / "r.rrd"],
    "tag": lambda ref, tmp: ["tag", ref, "+x"],
    "note": lambda ref, tmp: ["note", ref, "a note"],
    "rm": lambda ref, tmp: ["rm", ref, "--dry-run"],
    "rerun": lambda ref, tmp: ["rerun", ref, "-q"],
    "export": lambda ref, tmp: ["export", ref, "-o", tmp / "t.csv"],
}


def _refusals(store: Path) -> dict[str, tuple[str, list[str]]]:
    """ref -> the parts its one error line must hold (the same for every command)."""
    a, b = _real(store)
    prefix = os.path.commonprefix([a, b])
    assert len(prefix) >= 9 and not BROKEN.startswith(prefix)  # the date at least: runs made now
    return {
        "ambiguous": (prefix, [f"run {prefix}", "ambiguous: 2 runs start with it", a, b]),
        "missing": ("nosuchrun", ["run nosuchrun", f"no such run in {store}/"]),
        "close": (b[:-1] + "x", ["no such run in", "did you mean", b]),
        "damaged": (BROKEN, [str(store / BROKEN / rs.MANIFEST_FILE), "corrupt JSON at line 2"]),
        "unfinished": (KILLED, ["is unfinished", str(store / f"{rs.TMP_PREFIX}{KILLED}")]),
        "empty": ("", ["empty run id"]),
        "bad name": ("name:frist", ["no run has the name 'frist'", "did you mean first"]),
        "ambiguous tag": ("tag:both", ["ambiguous: 2 runs have the tag 'both'", a, b]),
        "no directory": ("./nowhere", ["./nowhere", "no such run directory"]),
    }


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_refuses_the_same_refs_in_one_line(store: Path, command: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    before = _tree(store)
    for what, (ref, parts) in _refusals(store).items():
        code, _, err = cli(capsys, *COMMANDS[command](ref, tmp_path), "--runs-dir", store)
        line = single_error(code, err, *parts)
        assert "Traceback" not in err, (what, line)
    assert _tree(store) == before  # nothing changed, moved or written
    assert list(tmp_path.iterdir()) == []


def test_every_form_names_the_same_run_in_the_cli_and_the_api(store: Path, capsys: pytest.CaptureFixture[str],
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    a, b = _real(store)
    k = next(i for i in range(1, len(b) + 1) if not a.startswith(b[:i]))  # b's shortest unique prefix
    monkeypatch.chdir(store.parent)
    refs = {
        a: a, b[:k]: b, "latest": b, "latest~1": a, " latest ": b,
        "name:first": a, "tag:second": b,
        str(store / a): a, f"{store.name}/{b}": b, f"./{store.name}/{a}": a,
    }
    for ref, want in refs.items():
        code, out, err = cli(capsys, "show", ref, "--json", "--runs-dir", store)
        assert code == 0, (ref, err)
        assert json.loads(out)["run_id"] == want, ref
        run = ftclab.open_run(ref, runs_dir=store)
        assert run.id == want and run.path.resolve() == (store / want).resolve(), ref
    # latest~2 is the broken run: its id's date sorts it first, and it is refused as unreadable
    code, _, err = cli(capsys, "show", "latest~2", "--runs-dir", store)
    single_error(code, err, "corrupt JSON")
    code, _, err = cli(capsys, "show", "latest~3", "--runs-dir", store)
    single_error(code, err, f"only 3 run(s) in {store}/")


def test_a_killed_run_is_read_by_its_directory(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = store / f"{rs.TMP_PREFIX}{KILLED}"
    code, out, err = cli(capsys, "show", d, "--json", "--runs-dir", store)
    assert code == 0, err
    assert json.loads(out)["run_id"] == KILLED
    run = ftclab.open_run(d)
    assert (run.id, run.unfinished, run.status) == (KILLED, True, "unfinished")


def _listed_status(capsys: pytest.CaptureFixture[str], root: Path) -> dict[str, str]:
    code, out, err = cli(capsys, "runs", "--json", "--runs-dir", root)
    assert code == 0, err
    return {r["id"]: r["status"] for r in json.loads(out)}


def test_the_api_status_is_the_one_ftclab_runs_shows(store: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "runs"
    shutil.copytree(store, root)
    a, b = _real(root)
    with open(root / a / rs.SCENARIO_FILE, "a") as f:
        f.write("\n# edited\n")  # valid TOML, not the bytes the run wrote
    log = root / b / rs.SIGNALS_FILE
    log.write_bytes(log.read_bytes()[:-8])  # the footer's magic cut off
    listed = _listed_status(capsys, root)
    assert listed == {a: "modified", b: "damaged", BROKEN: "unreadable"}
    for rid in (a, b):
        run = ftclab.open_run(rid, runs_dir=root)
        assert run.status == listed[rid]
        assert [w.split(": ")[0] for w in run.warnings] == [str(root / rid / (rs.SCENARIO_FILE if rid == a
                                                                                else rs.SIGNALS_FILE))]
    code, _, err = cli(capsys, "compare", b, "--runs-dir", root)  # its log is needed: refused, one line
    single_error(code, err, "truncated", str(log))
    assert [r.status for r in ftclab.find_runs(runs_dir=root, where='status != "unreadable"')] == ["modified",
                                                                                                   "damaged"]


def test_the_index_lists_references_that_read_nothing_until_asked(store: Path, tmp_path: Path) -> None:
    from ftclab.store.index import open_index

    root = tmp_path / "runs"
    shutil.copytree(store, root)
    real = _real(root)
    with open_index(root) as idx:
        runs = {r.id: r for r in idx.entries}
    assert sorted(runs) == sorted([*real, BROKEN])
    broken = runs[BROKEN]
    assert repr(broken) == f"Run({BROKEN!r}, path={str(root / BROKEN)!r})"  # nothing read: repr reads nothing
    # read on first use: the manifest as it is now, not as it was when the index listed it
    (root / BROKEN / rs.MANIFEST_FILE).write_text("[]")
    assert broken.failure is not None and broken.failure.message == "corrupt: not a JSON object"
    assert broken.status == "unreadable" and broken.manifest == {}
    with pytest.raises(RunError, match="not a JSON object"):
        broken.load()
    # a pickled copy (what the index's worker processes get) carries the reference only
    a = runs[real[0]]
    assert a.manifest["status"] == "complete"
    copy = pickle.loads(pickle.dumps(a))
    (root / a.id / rs.MANIFEST_FILE).unlink()
    assert (copy.id, copy.path, copy.rel, copy.campaign) == (a.id, a.path, a.id, None)
    assert copy.status == "unreadable" and a.status == "complete"  # the copy reads the files anew


def test_the_old_names_are_aliases_for_one_release(store: Path) -> None:
    from ftclab.store import index, reader

    assert reader.RunInfo is reader.Run and reader.RunData is reader.Run and index.Entry is reader.Run
    assert ftclab.Run is reader.Run
    a = _real(store)[0]
    run = ftclab.open_run(a, runs_dir=store)
    assert (run.run_id, run.resolved, run.labels, run.info, run.data) == (run.id, run.scenario, run.controllers,
                                                                          run, run)
    assert reader.load_run(run) is run and reader.load_log(run) is run.log
    assert run.annotations.name == "first" and run.annotations.tags == ["both"]
