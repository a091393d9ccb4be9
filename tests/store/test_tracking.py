"""Run tracking through the real command line: the query (runs --where/--sort/--columns/--limit), the
index behind it, names/tags/notes and the refs name:/tag:, rm/restore/gc, campaigns, completion.

The query's answers are checked against the run files read independently here (json, tomllib);
the store is made of real runs (a few short ones) and of synthetic copies made by the store bench's
generator (ftclab.dev.storebench.generate: one real run's small files with varied values), so the
filters have something to tell apart. Commands run in-process through ``ftclab.cli.root.main``
(the console entry point) or, for concurrency, as ``python -m ftclab`` processes.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any, Callable

import pytest

from ftclab.cli.root import main
from ftclab.store import runstore as rs
from ftclab.store.index import INDEX_FILE
from helpers import cli_env, ftclab_popen, run_cli as cli, single_error

ROOT = Path(__file__).resolve().parents[2]
FAULT = ROOT / "scenarios" / "fault.toml"
NORMAL = ROOT / "scenarios" / "normal.toml"
SHORT = ["--set", "sim.duration=0.05", "--only", "inftsmc", "-q"]




def _env() -> dict[str, str]:
    return cli_env(COLUMNS="200")


def proc(*args: str | os.PathLike[str]) -> subprocess.Popen[str]:
    return ftclab_popen(*args, env={"COLUMNS": "200"})


def tree(d: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(d)): (None if p.is_dir() else p.read_bytes()) for p in sorted(d.rglob("*"))}


def run_files(d: Path) -> dict[str, bytes]:
    """A run directory's files (what must come back unchanged from the trash)."""
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def ids(out: str) -> list[str]:
    return [r["id"] for r in json.loads(out)]


# ----------------------------------------------------------------------------- stores


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A runs directory of three real runs: two fault runs told apart by one --set, one normal run."""
    runs = tmp_path_factory.mktemp("real") / "runs"
    for args in (["--set", "controllers.inftsmc.zeta=90", "--name", "base", "--tag", "a", "--note", "first"],
                 ["--set", "controllers.inftsmc.zeta=120", "--tag", "a", "--tag", "b"]):
        assert main(["run", str(FAULT), *SHORT, *args, "--runs-dir", str(runs)]) == 0
    assert main(["run", str(NORMAL), *SHORT, "--runs-dir", str(runs)]) == 0
    return runs


def _copy_store(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, symlinks=True)
    (dst / INDEX_FILE).unlink(missing_ok=True)
    return dst


@pytest.fixture
def runs(real: Path, tmp_path: Path) -> Path:
    """A copy of the real store the test may change."""
    return _copy_store(real, tmp_path / "runs")


@pytest.fixture(scope="module")
def synthetic(real: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """60 runs made by the store bench's generator from a real run (a tenth in 4 campaigns)."""
    from ftclab.dev.storebench import generate

    root = tmp_path_factory.mktemp("synthetic") / "runs"
    seed = next(p for p in sorted(real.iterdir()) if p.is_dir() and "fault" in p.name)
    generate(root, seed, 60)
    return root


def on_disk(root: Path) -> list[dict[str, Any]]:
    """Every run of a store read here, without ftclab's index: id, campaign, scenario, metrics, tags."""
    out = []
    for d in sorted(root.rglob(rs.MANIFEST_FILE)):
        run = d.parent
        if ".trash" in run.parts or run.name.startswith("."):
            continue
        notes = tomllib.loads((run / "annotations.toml").read_text()) if (run / "annotations.toml").exists() else {}
        out.append({"id": run.name, "campaign": run.parent.name if run.parent != root else None,
                    "scenario": tomllib.loads((run / rs.SCENARIO_FILE).read_text()),
                    "metrics": json.loads((run / rs.METRICS_FILE).read_text()),
                    "manifest": json.loads(d.read_text()), "tags": notes.get("tags", []), "name": notes.get("name")})
    return out


# ----------------------------------------------------------------------------- the query


QUERIES: list[tuple[str, Callable[[dict[str, Any]], bool]]] = [
    ('metrics.inftsmc.rmse_late < 0.3',
     lambda r: r["metrics"]["inftsmc"]["overall"]["rmse_late"] < 0.3),
    ('scenario.sim.mode == "sampled" and scenario.controllers.inftsmc.zeta >= 150',
     lambda r: r["scenario"]["sim"]["mode"] == "sampled" and r["scenario"]["controllers"]["inftsmc"]["zeta"] >= 150),
    ('tags has "slow" or (campaign != null and not scenario.sim.mode in ["sampled"])',
     lambda r: "slow" in r["tags"] or (r["campaign"] is not None and r["scenario"]["sim"]["mode"] != "sampled")),
    ("not (metrics.inftsmc.peak_u > 8000 or name == 'run0') and scenario.faults.0.start <= 2.5",
     lambda r: not (r["metrics"]["inftsmc"]["overall"]["peak_u"] > 8000 or r["name"] == "run0")
     and r["scenario"]["faults"][0]["start"] <= 2.5),
    ('metrics.inftsmc.rmse.1 > metrics.inftsmc.rmse.0', None),  # a key is no value: refused below
    ('status == "complete" and started >= "2026-01-01T00:00:30"',
     lambda r: r["manifest"]["started_at"] >= "2026-01-01T00:00:30"),
    ('controllers has "inftsmc" and tags not in [["bench"]] and note == null',
     lambda r: r["tags"] != ["bench"]),
]


@pytest.mark.parametrize("expr,want", [q for q in QUERIES if q[1] is not None], ids=lambda x: x[:40] if isinstance(x, str) else "")
def test_where_selects_what_the_files_say(synthetic: Path, capsys: pytest.CaptureFixture[str], expr: str,
                                          want: Callable[[dict[str, Any]], bool]) -> None:
    code, out, err = cli(capsys, "runs", "--where", expr, "--json", "--runs-dir", synthetic)
    assert code == 0, err
    expected = sorted(r["id"] for r in on_disk(synthetic) if want(r))
    assert 0 < len(expected) < 60, "the query must tell runs apart to test anything"
    assert sorted(ids(out)) == expected


def test_sort_and_limit_against_the_metrics_files(synthetic: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = on_disk(synthetic)
    by = sorted(files, key=lambda r: r["metrics"]["inftsmc"]["overall"]["rmse"], reverse=True)
    code, out, err = cli(capsys, "runs", "--sort", "metrics.inftsmc.rmse:desc", "--limit", "5",
                         "--columns", "metrics.inftsmc.rmse,campaign,tags", "--json", "--runs-dir", synthetic)
    assert code == 0, err
    got = json.loads(out)
    assert [r["id"] for r in got] == [r["id"] for r in by[:5]]
    for g, f in zip(got, by):
        assert g["columns"] == {"metrics.inftsmc.rmse": f["metrics"]["inftsmc"]["overall"]["rmse"],
                                "campaign": f["campaign"], "tags": f["tags"]}
    # without --sort: the N most recent, oldest first
    code, out, _ = cli(capsys, "runs", "--limit", "3", "--json", "--runs-dir", synthetic)
    recent = sorted(files, key=lambda r: r["manifest"]["started_at"])[-3:]
    assert ids(out) == [r["id"] for r in recent]


def test_default_columns_tell_variants_apart_and_show_names(real: Path, capsys: pytest.CaptureFixture[str],
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")  # a terminal wide enough for one row per run, whatever ran before
    code, out, err = cli(capsys, "runs", "--runs-dir", real)
    assert code == 0, err
    lines = [ln for ln in out.splitlines() if "fault" in ln]
    assert len(lines) >= 2
    assert "zeta=90" in out and "zeta=120" in out  # the --set keys: the two fault runs differ by them
    assert "base" in out and "a b" in out


def test_campaign_runs_are_listed_and_narrowed(synthetic: Path, capsys: pytest.CaptureFixture[str]) -> None:
    files = on_disk(synthetic)
    camps = sorted({r["campaign"] for r in files if r["campaign"]})
    assert len(camps) == 4
    code, out, err = cli(capsys, "runs", "--json", "--runs-dir", synthetic)
    assert code == 0, err
    assert sorted((r["id"], r["campaign"]) for r in json.loads(out)) == sorted((r["id"], r["campaign"]) for r in files)
    code, out, err = cli(capsys, "runs", "--campaign", camps[1], "--json", "--runs-dir", synthetic)
    assert code == 0, err
    assert sorted(ids(out)) == sorted(r["id"] for r in files if r["campaign"] == camps[1])
    code, out, _ = cli(capsys, "runs", "--runs-dir", synthetic, "--limit", "60")
    assert "campaign" in out.splitlines()[0]
    code, _, err = cli(capsys, "runs", "--campaign", "nope", "--runs-dir", synthetic)
    single_error(code, err, "nope", "no such campaign")


ERRORS = [
    ('status == "complete" and', "at column 25", "expected a key"),
    ("status = 'x'", "at column 8", "'=' is not an operator (did you mean '=='?)"),
    ("(status == 'x'", "at column 15", "')' to close the '(' of column 1"),
    ("status == complete", "at column 11", 'quote strings: "complete"'),
    ("status == 'x", "at column 11", "the string is not closed"),
    ('tags in ["a",', "at column 14", "expected a value"),
    ("wall > 1e999", "at column 8", "not a finite number"),
    ("status ~ 1", "at column 8", "unexpected character '~'"),
    ("metrics.inftsmc.rmse_lat < 1", "at column 1", "unknown key 'metrics.inftsmc.rmse_lat' (did you mean rmse_late"),
    ("status == 'ok' and metrics.inftsmc.rmsx < 1", "at column 20", "known metrics: status, t_stop, rmse"),
    ("metrics.pid.rmse < 1", "at column 1", "no run has a controller 'pid'"),
    ("scenario.sim.mod == 1", "at column 1", "did you mean scenario.sim.mode"),
    ("scenario.controllers == 1", "at column 1", "is a table, not a value"),
    ("stat == 1", "at column 1", "unknown key 'stat' (did you mean status"),
    ("", "", "the expression is empty"),
]


@pytest.mark.parametrize("expr,col,text", ERRORS, ids=[e[0] or "empty" for e in ERRORS])
def test_a_bad_where_is_one_line_pointing_at_the_column(synthetic: Path, capsys: pytest.CaptureFixture[str],
                                                        expr: str, col: str, text: str) -> None:
    code, out, err = cli(capsys, "runs", "--where", expr, "--runs-dir", synthetic)
    single_error(code, err, "--where:", col, text)
    assert out == ""


@pytest.mark.parametrize("args,parts", [
    (["--sort", "metrics.inftsmc.rmse:up"], ["--sort: at column 22", "expected asc or desc"]),
    (["--sort", "scenario.nope"], ["--sort: at column 1", "unknown key 'scenario.nope'"]),
    (["--columns", "name,,tags"], ["--columns: at column 6", "expected a key"]),
    (["--columns", "name,metrics.inftsmc.rms"], ["--columns: at column 6", "unknown key"]),
    (["--limit", "-1"], ["--limit -1: must be ≥ 0"]),
    (["--limit", "x"], ["'x' is not a whole number"]),
])
def test_bad_sort_columns_limit(synthetic: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                                parts: list[str]) -> None:
    code, _, err = cli(capsys, "runs", *args, "--runs-dir", synthetic)
    single_error(code, err, *parts)


# ----------------------------------------------------------------------------- the index


def _query(capsys: pytest.CaptureFixture[str], root: Path) -> list[dict[str, Any]]:
    code, out, err = cli(capsys, "runs", "--columns", "status,metrics.inftsmc.rmse,tags", "--json", "--runs-dir", root)
    assert code == 0, err
    return json.loads(out)


def test_the_index_is_a_cache_rebuilt_when_missing_corrupt_or_of_another_format(
        synthetic: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = _copy_store(synthetic, tmp_path / "runs")
    first = _query(capsys, root)
    assert (root / INDEX_FILE).exists()
    assert len(first) == len(on_disk(root))
    for damage in (lambda p: p.write_bytes(b"not a database at all" * 100),
                   lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 3]),
                   lambda p: p.unlink()):
        damage(root / INDEX_FILE)
        assert _query(capsys, root) == first
    con = sqlite3.connect(root / INDEX_FILE)
    con.execute("UPDATE meta SET v = '0' WHERE k = 'format'")
    con.execute("DELETE FROM vals")  # an index of another format is not read at all
    con.commit()
    con.close()
    assert _query(capsys, root) == first


def test_the_index_follows_the_files(runs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = {r["id"]: r for r in _query(capsys, runs)}
    run = next(p for p in sorted(runs.iterdir()) if p.is_dir() and "normal" in p.name)
    metrics = json.loads((run / rs.METRICS_FILE).read_text())
    metrics["inftsmc"]["overall"]["rmse"] = 123.0
    with open(run / rs.METRICS_FILE, "r+") as f:  # edited in place, same directory entry
        f.write(json.dumps(metrics))
        f.truncate()
    after = {r["id"]: r for r in _query(capsys, runs)}
    assert after[run.name]["columns"]["metrics.inftsmc.rmse"] == 123.0
    assert after[run.name]["status"] == "modified" and before[run.name]["status"] == "complete"
    gone = next(i for i in before if i != run.name)
    shutil.rmtree(runs / gone)
    assert gone not in {r["id"] for r in _query(capsys, runs)}


def test_concurrent_runs_and_queries_leave_a_sound_index(real: Path, tmp_path: Path) -> None:
    """4 ftclab runs at once, while 4 queries update the index: every run listed, the file intact."""
    root = _copy_store(real, tmp_path / "runs")
    writers = [proc("run", FAULT, *SHORT, "--set", f"controllers.inftsmc.zeta={60 + i}", "--tag", f"w{i}",
                    "--runs-dir", root) for i in range(4)]
    readers = [proc("runs", "--where", 'tags has "a" or status == "complete"', "--runs-dir", root)
               for _ in range(4)]
    for p in [*writers, *readers]:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    p = proc("runs", "--json", "--runs-dir", root)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    listed = sorted(r["id"] for r in json.loads(out))
    assert listed == sorted(r["id"] for r in on_disk(root)) and len(listed) == 7
    con = sqlite3.connect(root / INDEX_FILE)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    stored = sorted(r for (r,) in con.execute("SELECT rel FROM runs"))
    con.close()
    assert stored == listed
    for i in range(4):
        p = proc("show", f"tag:w{i}", "--json", "--runs-dir", root)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        assert json.loads(out)["annotations"]["tags"] == [f"w{i}"]


# ----------------------------------------------------------------------------- names, tags, notes


def test_run_names_tags_and_notes_live_beside_an_unchanged_manifest(real: Path, capsys) -> None:
    base = [p for p in real.iterdir() if (p / "annotations.toml").exists()
            and "base" in (p / "annotations.toml").read_text()]
    assert len(base) == 1
    notes = tomllib.loads((base[0] / "annotations.toml").read_text())
    assert notes == {"name": "base", "tags": ["a"], "note": "first"}
    manifest = json.loads((base[0] / rs.MANIFEST_FILE).read_text())
    assert "name" not in json.dumps(manifest.get("scenario")) or manifest["scenario"]["name"] == "fault"
    code, out, err = cli(capsys, "show", "name:base", "--json", "--runs-dir", real)
    assert code == 0 and err == "", err  # no file flagged as modified: the manifest's hashes hold
    assert json.loads(out)["run_id"] == base[0].name and json.loads(out)["annotations"] == notes


@pytest.mark.parametrize("args,parts", [
    (["--name", ""], ["--name: a name cannot be empty"]),
    (["--name", "x" * 201], ["at most 200 characters"]),
    (["--tag", "-bad"], ["--tag '-bad'", "a tag is letters"]),
    (["--tag", "has space"], ["a tag is letters"]),
])
def test_run_refuses_bad_names_and_tags_before_running(tmp_path: Path, capsys, args: list[str],
                                                      parts: list[str]) -> None:
    code, _, err = cli(capsys, "run", FAULT, *SHORT, *args, "--runs-dir", tmp_path / "runs")
    single_error(code, err, *parts)
    assert not (tmp_path / "runs").exists()


def test_tag_and_note(runs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = cli(capsys, "tag", "name:base", "+x", "y", "-a", "--runs-dir", runs)
    assert code == 0, err
    assert out.split(": ", 1)[1].split() == ["x", "y"]
    run = [p for p in runs.iterdir() if p.is_dir() and p.name == out.split(":")[0]][0]
    assert tomllib.loads((run / "annotations.toml").read_text())["tags"] == ["x", "y"]
    code, out, err = cli(capsys, "tag", "name:base", "-nothere", "--runs-dir", runs)
    assert code == 0 and "has no tag 'nothere'" in err
    code, out, _ = cli(capsys, "note", "tag:x", "the zeta of table 2", "--name", "renamed", "--runs-dir", runs)
    assert code == 0 and out.strip().endswith("(renamed): the zeta of table 2")
    code, out, _ = cli(capsys, "note", "name:renamed", "--runs-dir", runs)
    assert out.strip().endswith("the zeta of table 2")
    code, out, _ = cli(capsys, "note", "name:renamed", "", "--runs-dir", runs)
    assert "note" not in tomllib.loads((run / "annotations.toml").read_text())
    code, out, _ = cli(capsys, "runs", "--where", 'name == "renamed" and tags has "y"', "--json", "--runs-dir", runs)
    assert ids(out) == [run.name]


@pytest.mark.parametrize("args,parts", [
    (["tag", "tag:a", "+z"], ["run tag:a", "ambiguous: 2 runs have the tag 'a'"]),
    (["tag", "name:bsae", "+z"], ["run name:bsae", "no run has the name 'bsae'", "did you mean base"]),
    (["tag", "name:", "+z"], ["empty name after 'name:'"]),
    (["tag", "name:base", "+bad tag"], ["tag + 'bad tag'", "a tag is letters"]),
    (["tag", "name:base", "+q", "-q"], ["q both added and removed"]),
    (["note", "name:base", "x\x00y"], ["note: a note cannot hold a NUL"]),
    (["show", "tag:nope"], ["no run has the tag 'nope'"]),
    (["compare", "tag:a"], ["ambiguous"]),
    (["replay", "name:zzz"], ["no run has the name 'zzz'"]),
])
def test_ref_and_tag_errors(runs: Path, capsys: pytest.CaptureFixture[str], args: list[str], parts: list[str]) -> None:
    before = tree(runs)
    code, _, err = cli(capsys, *args, "--runs-dir", runs)
    single_error(code, err, *parts)
    assert {k: v for k, v in tree(runs).items() if INDEX_FILE not in k} == \
        {k: v for k, v in before.items() if INDEX_FILE not in k}


def test_refs_work_in_compare_and_list_the_ambiguous_matches(runs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tagged = sorted(p.name for p in runs.iterdir() if (p / "annotations.toml").exists())
    code, _, err = cli(capsys, "compare", "tag:a", "--runs-dir", runs)
    line = single_error(code, err)
    assert all(t in line for t in tagged)
    code, out, err = cli(capsys, "compare", "name:base", "tag:b", "--json", "--runs-dir", runs)
    assert code == 0, err
    assert sorted(r["id"] for r in json.loads(out)["runs"]) == tagged


def test_a_broken_annotations_file_is_one_line_and_the_runs_still_list(runs: Path, capsys) -> None:
    run = next(p for p in runs.iterdir() if p.is_dir() and "normal" in p.name)
    (run / "annotations.toml").write_text("tags = [unclosed\n")
    code, out, err = cli(capsys, "runs", "--json", "--runs-dir", runs)
    assert code == 0 and len(json.loads(out)) == 3
    assert "annotations.toml: corrupt TOML" in err
    code, _, err = cli(capsys, "tag", run.name, "+x", "--runs-dir", runs)
    single_error(code, err, "annotations.toml", "corrupt TOML")
    (run / "annotations.toml").write_text('tags = "one"\n')
    code, _, err = cli(capsys, "note", run.name, "x", "--runs-dir", runs)
    single_error(code, err, "annotations.toml: tags: must be a list of strings")


def test_concurrent_tags_lose_nothing(runs: Path) -> None:
    target = next(p for p in runs.iterdir() if p.is_dir() and "normal" in p.name)
    ps = [proc("tag", target.name, f"+t{i}", "--runs-dir", runs) for i in range(4)]
    for p in ps:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    assert sorted(tomllib.loads((target / "annotations.toml").read_text())["tags"]) == ["t0", "t1", "t2", "t3"]


# ----------------------------------------------------------------------------- rm, restore, gc


def test_rm_and_restore_move_whole_runs(runs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = next(p for p in runs.iterdir() if p.is_dir() and "normal" in p.name)
    files = run_files(run)
    code, out, err = cli(capsys, "rm", run.name, "--runs-dir", runs)
    assert code == 0, err
    assert not run.exists() and run_files(runs / ".trash" / run.name) == files
    code, out, _ = cli(capsys, "runs", "--json", "--runs-dir", runs)
    assert run.name not in ids(out)
    code, out, err = cli(capsys, "restore", run.name[:15], "--runs-dir", runs)
    assert code == 0, err
    assert run_files(run) == files and not (runs / ".trash" / run.name).exists()
    # --where, dry first
    code, out, err = cli(capsys, "rm", "--where", 'tags has "a"', "--dry-run", "--runs-dir", runs)
    assert code == 0 and out.count("would move") == 2
    assert len([p for p in runs.iterdir() if p.is_dir() and not p.name.startswith(".")]) == 3
    code, out, err = cli(capsys, "rm", "--where", 'tags has "a"', "--runs-dir", runs)
    assert code == 0 and "2 runs in the trash" in out
    code, out, _ = cli(capsys, "runs", "--json", "--runs-dir", runs)
    assert ids(out) == [run.name]
    code, out, err = cli(capsys, "restore", "name:base", "tag:b", "--runs-dir", runs)
    assert code == 0, err
    assert len(ids(cli(capsys, "runs", "--json", "--runs-dir", runs)[1])) == 3


def test_rm_restore_errors(runs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = next(p for p in runs.iterdir() if p.is_dir() and "normal" in p.name)
    for args, parts in [([], ["rm: which runs?"]), ([run.name, "--where", "status == 'x'"], ["not both"]),
                        (["nosuchrun"], ["run nosuchrun", "no such run"]),
                        (["--where", "nope == 1"], ["--where: at column 1: unknown key 'nope'"])]:
        code, _, err = cli(capsys, "rm", *args, "--runs-dir", runs)
        single_error(code, err, *parts)
    code, _, err = cli(capsys, "restore", "x", "--runs-dir", runs)
    single_error(code, err, "the trash of", "is empty")
    assert cli(capsys, "rm", run.name, "--runs-dir", runs)[0] == 0
    code, _, err = cli(capsys, "restore", "zzz", "--runs-dir", runs)
    single_error(code, err, "no such run in the trash", run.name)
    shutil.copytree(runs / ".trash" / run.name, run)  # a run with its id is back by other means
    code, _, err = cli(capsys, "restore", run.name, "--runs-dir", runs)
    single_error(code, err, "a run with this id is back already")
    code, _, err = cli(capsys, "rm", run.name, "--runs-dir", runs)
    single_error(code, err, "is in the trash already")
    pending = runs / f"{rs.TMP_PREFIX}20260101-000000-x-0000"
    pending.mkdir()
    (pending / rs.MANIFEST_FILE).write_text(json.dumps({"format": 1, "run_id": "x", "pid": 1 << 22}))
    code, _, err = cli(capsys, "rm", str(pending), "--runs-dir", runs)
    single_error(code, err, "is an unfinished run", "gc --unfinished")


def test_rm_waits_for_and_refuses_a_run_another_process_holds(runs: Path, capsys, monkeypatch) -> None:
    run = next(p for p in runs.iterdir() if p.is_dir() and "normal" in p.name)
    monkeypatch.setattr(rs, "LOCK_WAIT_S", 0.2)
    fd = rs.lock_dir(run)  # what a concurrent ftclab tag (or a run finishing) holds
    try:
        for args in (["rm", run.name], ["tag", run.name, "+x"]):
            code, _, err = cli(capsys, *args, "--runs-dir", runs)
            single_error(code, err, str(run), "being changed by another process")
    finally:
        os.close(fd)
    assert run.exists() and not (run / "annotations.toml").exists()


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_gc_removes_the_trash_dead_runs_and_replays_and_says_the_bytes(runs: Path, capsys) -> None:
    dirs = sorted(p for p in runs.iterdir() if p.is_dir() and not p.name.startswith("."))
    old, new, keep = dirs
    for d in (old, new):
        assert cli(capsys, "rm", d.name, "--runs-dir", runs)[0] == 0
    week = time.time() - 8 * 86400
    os.utime(runs / ".trash" / old.name, (week, week))
    (keep / "replay.rrd").write_bytes(b"RRF2" + b"\0" * 996)
    dead = runs / f"{rs.TMP_PREFIX}20260101-000000-dead-0001"
    dead.mkdir()
    (dead / rs.MANIFEST_FILE).write_text(json.dumps({"format": 1, "run_id": "d", "pid": _dead_pid()}))
    (dead / rs.SIGNALS_FILE).write_bytes(b"x" * 5000)
    live = runs / f"{rs.TMP_PREFIX}20260101-000000-live-0002"
    live.mkdir()
    (live / rs.MANIFEST_FILE).write_text(json.dumps({"format": 1, "run_id": "l", "pid": _dead_pid()}))
    fd = rs.lock_dir(live)  # a run in progress holds its directory's lock
    try:
        sizes = {p: sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
                 for p in (runs / ".trash" / old.name, runs / ".trash" / new.name, dead)}
        code, out, err = cli(capsys, "gc", "--older-than", "7d", "--dry-run", "--json", "--runs-dir", runs)
        assert code == 0, err
        assert [r["path"] for r in json.loads(out)["removed"]] == [str(runs / ".trash" / old.name)]
        assert (runs / ".trash" / old.name).exists()
        code, out, err = cli(capsys, "gc", "--older-than", "7d", "--runs-dir", runs)
        assert code == 0, err
        assert f"freed {sizes[runs / '.trash' / old.name]} " not in out  # the bytes are said with a unit...
        assert f"({sizes[runs / '.trash' / old.name]} bytes)" in out  # ...and exactly
        assert not (runs / ".trash" / old.name).exists() and (runs / ".trash" / new.name).exists()
        code, out, err = cli(capsys, "gc", "--unfinished", "--replays", "--json", "--runs-dir", runs)
        assert code == 0, err
        rep = json.loads(out)
        removed = {Path(r["path"]): r["bytes"] for r in rep["removed"]}
        assert removed == {runs / ".trash" / new.name: sizes[runs / ".trash" / new.name], dead: sizes[dead],
                           keep / "replay.rrd": 1000}
        assert rep["freed"] == sum(removed.values())
        assert [k["path"] for k in rep["kept"]] == [str(live)] and live.exists()
    finally:
        os.close(fd)
    assert run_files(keep).keys() == {"annotations.toml", "manifest.json", "metrics.json", "record.json",
                                      "scenario.toml", "signals.mcap"} - ({"annotations.toml"} if not (keep / "annotations.toml").exists()
                                                         else set())
    code, out, _ = cli(capsys, "gc", "--runs-dir", runs)
    assert code == 0 and "nothing to remove" in out
    code, _, err = cli(capsys, "gc", "--older-than", "3 days", "--runs-dir", runs)
    single_error(code, err, "--older-than '3 days'", "e.g. 30d")


def test_gc_keeps_what_a_campaign_cites_unless_forced(synthetic: Path, tmp_path: Path, capsys) -> None:
    root = _copy_store(synthetic, tmp_path / "runs")
    camp = next(p for p in sorted(root.iterdir()) if (p / "campaign.json").exists())
    cited, loose = sorted(p for p in camp.iterdir() if p.is_dir())[:2]
    (camp / "points.jsonl").write_text(json.dumps({"hash": "sha256:1", "status": "complete", "run_id": cited.name}) + "\n")
    code, out, err = cli(capsys, "rm", cited.name, loose.name, "--runs-dir", root)  # a campaign run by its id
    assert code == 0, err
    assert "cites it" in out.splitlines()[0] and "cites it" not in out.splitlines()[1]
    assert (root / ".trash" / camp.name / cited.name).is_dir()
    code, out, err = cli(capsys, "gc", "--json", "--runs-dir", root)
    rep = json.loads(out)
    assert [r["path"] for r in rep["removed"]] == [str(root / ".trash" / camp.name / loose.name)]
    assert rep["kept"] == [{"path": str(root / ".trash" / camp.name / cited.name),
                            "why": f"campaign {camp.name} cites it (--force removes it)"}]
    code, out, err = cli(capsys, "restore", cited.name, "--runs-dir", root)
    assert code == 0 and cited.is_dir()
    assert cli(capsys, "rm", cited.name, "--runs-dir", root)[0] == 0
    code, out, err = cli(capsys, "gc", "--force", "--json", "--runs-dir", root)
    assert [r["path"] for r in json.loads(out)["removed"]] == [str(root / ".trash" / camp.name / cited.name)]
    assert not (root / ".trash" / camp.name).exists()


def test_an_interrupted_gc_leaves_runs_whole(runs: Path, capsys, monkeypatch) -> None:
    """gc renames a run out of the trash before deleting it: cut midway, the run is either wholly in the
    trash or a .gc- leftover (no run), which the next gc removes."""
    import ftclab.store.trash as trash

    victims = sorted(p for p in runs.iterdir() if p.is_dir() and not p.name.startswith("."))[:2]
    files = {v.name: run_files(v) for v in victims}
    for v in victims:
        assert cli(capsys, "rm", v.name, "--runs-dir", runs)[0] == 0
    real_rmtree = shutil.rmtree
    calls = []

    def cut(path: Any, *a: Any, **k: Any) -> None:
        calls.append(path)
        for f in sorted(Path(path).iterdir())[:2]:  # half deleted, then the power goes
            f.unlink()
        raise KeyboardInterrupt

    monkeypatch.setattr(trash.shutil, "rmtree", cut)
    assert cli(capsys, "gc", "--runs-dir", runs)[0] == 130
    monkeypatch.setattr(trash.shutil, "rmtree", real_rmtree)
    left = [p for p in (runs / ".trash").iterdir() if p.name.startswith(".gc-")]
    assert len(left) == 1 and len(calls) == 1
    in_trash = [p.name for p in (runs / ".trash").iterdir() if not p.name.startswith(".")]
    assert len(in_trash) == 1 and run_files(runs / ".trash" / in_trash[0]) == files[in_trash[0]]
    code, out, err = cli(capsys, "gc", "--json", "--runs-dir", runs)
    kinds = sorted(r["kind"] for r in json.loads(out)["removed"])
    assert kinds == ["gc leftover", "trashed run"] and list((runs / ".trash").iterdir()) == []


# ----------------------------------------------------------------------------- campaigns, sweep, completion


def test_campaigns_and_sweep_tags(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = tmp_path / "runs"
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'[sweep]\nname = "tiny"\nbase = "{FAULT.as_posix()}"\nonly = ["inftsmc"]\nlog = "full"\n'
                     '[set]\n"sim.duration" = 0.05\n[grid]\n"controllers.inftsmc.zeta" = [80.0, 90.0]\n')
    code, out, err = cli(capsys, "sweep", sweep, "--workers", "1", "-q", "--runs-dir", runs)
    assert code == 0, err
    (camp,) = [p for p in runs.iterdir() if (p / "campaign.json").exists()]
    code, out, err = cli(capsys, "campaigns", "--json", "--runs-dir", runs)
    assert code == 0, err
    (row,) = json.loads(out)
    assert (row["id"], row["points"], row["done"], row["status"]) == (camp.name, 2, 2, "complete")
    code, out, _ = cli(capsys, "campaigns", "--runs-dir", runs)
    assert camp.name in out and "2/2" in out and "complete" in out
    code, out, err = cli(capsys, "runs", "--where", f'tags has "campaign:{camp.name}"', "--columns",
                         "campaign,scenario.controllers.inftsmc.zeta", "--json", "--runs-dir", runs)
    assert code == 0, err
    got = json.loads(out)
    assert sorted(r["columns"]["scenario.controllers.inftsmc.zeta"] for r in got) == [80.0, 90.0]
    assert {r["campaign"] for r in got} == {camp.name} and all("sweep" in r["tags"] for r in got)
    code, out, err = cli(capsys, "show", got[0]["id"], "--json", "--runs-dir", runs)  # a campaign run by its id
    assert code == 0 and json.loads(out)["path"] == got[0]["path"], err
    code, out, _ = cli(capsys, "campaigns", "--runs-dir", tmp_path / "none")
    assert "no campaigns" in out


def test_shell_completion_completes_ids_names_and_tags(real: Path) -> None:
    env = {**_env(), "_FTCLAB_COMPLETE": "complete_bash", "COMP_WORDS": "ftclab show ", "COMP_CWORD": "2",
           "FTCLAB_RUNS_DIR": str(real)}
    p = subprocess.run([sys.executable, "-m", "ftclab"], env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    words = set(p.stdout.split())
    assert {r.name for r in real.iterdir() if r.is_dir() and not r.name.startswith(".")} <= words
    assert {"latest", "name:base", "tag:a", "tag:b"} <= words
    env["COMP_WORDS"] = "ftclab compare na"
    p = subprocess.run([sys.executable, "-m", "ftclab"], env=env, capture_output=True, text=True, timeout=60)
    assert p.stdout.split() == ["name:base"]


def test_install_completion_writes_the_script(tmp_path: Path) -> None:
    # The shell named, not detected: typer finds it from the parent processes (shellingham), and a test
    # run from a background job or a worker has none ("Shell None is not supported", now and then).
    env = {**_env(), "HOME": str(tmp_path), "SHELL": "/bin/bash", "_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION": "1"}
    p = subprocess.run([sys.executable, "-m", "ftclab", "--install-completion", "bash"], env=env,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    script = (tmp_path / ".bash_completions" / "ftclab.sh").read_text()
    assert "_FTCLAB_COMPLETE" in script and "ftclab.sh" in (tmp_path / ".bashrc").read_text()


def test_docs_name_every_query_key_and_metric() -> None:
    from ftclab.sim.metrics import METRICS
    from ftclab.store.query import TOP_KEYS

    text = (ROOT / "docs" / "runs.md").read_text()
    for key in [*TOP_KEYS, *METRICS]:
        assert f"| `{key}` |" in text, f"{key} is not documented in docs/runs.md"


def test_the_compiled_query_is_the_evaluated_one() -> None:
    """select() runs compile_tree; evaluate() is the definition: they agree on every kind of value."""
    import itertools

    from ftclab.store import query as q

    values = [None, 0, 1, 2.5, float("nan"), "a", "b", True, False, [], ["a"], ["a", "b"], [1, 2]]
    exprs = ["x == 1", "x != 'a'", "x < 2", "x >= 'a'", "x in [1, 'a', true]", "x not in [[1, 2], null]",
             "x has 'a'", "x == null", "not (x > 0 and y <= 1) or y has 1", "(x == [1, 2]) or not y != false"]
    for expr in exprs:
        tree = q.parse(expr)
        fn = q.compile_tree(tree)
        for x, y in itertools.product(values, values):
            get = {"x": x, "y": y}.get
            assert fn(get) == q.evaluate(tree, get), (expr, x, y)


def test_reproduce_tags_its_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ftclab.studies.paper.reproduce import reproduce

    runs = tmp_path / "runs"
    rep = reproduce(tmp_path / "rep", runs, scenarios=ROOT / "scenarios", jobs=["normal", "fault_alt"],
                    overrides=["sim.duration=0.05"], figures=False)
    for key, job in rep.runs.items():
        notes = tomllib.loads((job.data.info.path / "annotations.toml").read_text())
        assert notes == {"tags": ["reproduce", f"reproduce:{key}"]}
    code, out, err = cli(capsys, "show", "tag:reproduce:fault_alt", "--json", "--runs-dir", runs)
    assert code == 0 and json.loads(out)["run_id"] == rep.runs["fault_alt"].id, err
    code, out, _ = cli(capsys, "runs", "--where", 'tags has "reproduce"', "--json", "--runs-dir", runs)
    overrides = {r["id"]: r["overrides"] for r in json.loads(out)}
    assert len(overrides) == 2 and len(set(map(tuple, overrides.values()))) == 2  # told apart by their --set


def test_find_runs_is_the_query_from_python(synthetic: Path) -> None:
    from ftclab.store.resolve import find_runs

    runs = find_runs('scenario.sim.mode == "sampled"', sort="metrics.inftsmc.rmse", limit=4, runs_dir=synthetic)
    want = sorted((r for r in on_disk(synthetic) if r["scenario"]["sim"]["mode"] == "sampled"),
                  key=lambda r: r["metrics"]["inftsmc"]["overall"]["rmse"])[:4]
    assert [r.id for r in runs] == [r["id"] for r in want]
    assert all(r.scenario["sim"]["mode"] == "sampled" for r in runs)
    from ftclab.store.query import QueryError

    with pytest.raises(QueryError, match="at column 1: unknown key 'nope'"):
        find_runs("nope == 1", runs_dir=synthetic)


def test_an_annotations_file_edited_in_place_is_seen_by_every_query(runs: Path, capsys) -> None:
    """annotations.toml is checked at every query (the file people edit, in place too); the other
    files of a run are checked when the run is shown (test_the_index_follows_the_files)."""
    assert _query(capsys, runs)
    run = next(p for p in runs.iterdir() if p.is_dir() and "normal" in p.name)
    with open(run / "annotations.toml", "a") as f:  # no rename: the directory's mtime stays
        f.write('tags = ["edited"]\n')
    code, out, err = cli(capsys, "runs", "--where", 'tags has "edited"', "--limit", "0", "--json", "--runs-dir", runs)
    assert code == 0 and ids(out) == [], err  # --limit 0 shows none...
    code, out, err = cli(capsys, "rm", "--where", 'tags has "edited"', "--dry-run", "--runs-dir", runs)
    assert code == 0 and out.count("would move") == 1 and run.name in out, err  # ...but the query found it


def test_a_prefix_shared_with_campaign_runs_is_ambiguous(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # one top-level run and a campaign's runs: a prefix of all their ids (at least the date) must not
    # pick the top-level one silently (rm would trash a run the user did not single out)
    runs = tmp_path / "runs"
    assert main(["run", str(FAULT), *SHORT, "--only", "inftsmc", "--runs-dir", str(runs), "-q"]) == 0
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'[sweep]\nname = "tiny"\nbase = "{FAULT.as_posix()}"\nonly = ["inftsmc"]\nlog = "full"\n'
                     '[set]\n"sim.duration" = 0.05\n[grid]\n"controllers.inftsmc.zeta" = [80.0, 90.0]\n')
    code, out, err = cli(capsys, "sweep", sweep, "--workers", "1", "-q", "--runs-dir", runs)
    assert code == 0, err
    (top,) = [p.name for p in runs.iterdir() if p.is_dir() and not p.name.startswith(".")
              and not (p / "campaign.json").exists()]
    (camp,) = [p for p in runs.iterdir() if (p / "campaign.json").exists()]
    inner = sorted(p.name for p in camp.iterdir() if p.is_dir() and p.name[:8].isdigit())  # its runs
    prefix = os.path.commonprefix([top, *inner])
    assert len(prefix) >= 9  # the date is common (a run made across midnight would not share it)
    code, out, err = cli(capsys, "rm", prefix, "--dry-run", "--runs-dir", runs)
    single_error(code, err, "ambiguous", top)
    assert cli(capsys, "show", top, "--runs-dir", runs)[0] == 0  # the whole id is not ambiguous
    # --campaign takes a unique campaign prefix even when a run shares it
    shared = os.path.commonprefix([top, camp.name])  # the date at least, as above
    code, out, err = cli(capsys, "runs", "--campaign", shared, "--json", "--runs-dir", runs)
    assert code == 0, err
    assert {r["campaign"] for r in json.loads(out)} == {camp.name} and len(json.loads(out)) == 2


def test_gc_says_what_it_kept(synthetic: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = _copy_store(synthetic, tmp_path / "runs")
    camp = next(p for p in sorted(root.iterdir()) if (p / "campaign.json").exists())
    cited = sorted(p for p in camp.iterdir() if p.is_dir())[0]
    (camp / "points.jsonl").write_text(json.dumps({"hash": "sha256:1", "status": "complete", "run_id": cited.name}) + "\n")
    assert cli(capsys, "rm", cited.name, "--runs-dir", root)[0] == 0
    code, out, err = cli(capsys, "gc", "--dry-run", "--runs-dir", root)
    assert code == 0, err
    assert "kept " in out and "nothing to remove (1 kept, see above)" in out and "trash is empty" not in out
