"""A run's record (issue 23, item 4): written when the run ends, read by the index instead of the run's
files, and never believed over the files.

Each test copies the suite's one real run (``fault_run``, scenarios/fault.toml at 0.3 s) into a fresh
runs directory. The index's values are checked against the run's files read here (json, tomllib) and
against the index's own reading of the files (``_from_files``, the way runs without a record are
read): two readings that must agree. Whether the record or the files were read is seen by counting
the calls of ``_from_files``.
"""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path
from typing import Any, Callable

import pytest

from ftclab.store import index as ix
from ftclab.store import runstore as rs
from helpers import run_cli


def rerecord(run_dir: Path) -> None:
    """Write the copied run's record again, as its run would have written it here (the stats of these files)."""
    rec = rs.read_record(run_dir)
    assert rec is not None
    rs.write_record(run_dir, rec.values, (run_dir / rs.MANIFEST_FILE).read_bytes())


@pytest.fixture()
def run(fault_run: Path, tmp_path: Path) -> Path:
    d = tmp_path / "runs" / fault_run.name
    shutil.copytree(fault_run, d)
    rerecord(d)
    return d


@pytest.fixture()
def file_reads(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The ids of the runs the index read from their files (not from their record)."""
    calls: list[str] = []
    real = ix._from_files

    def counted(entry: Any) -> dict[str, Any]:
        calls.append(entry.id)
        return real(entry)

    monkeypatch.setattr(ix, "_from_files", counted)
    return calls


def indexed(run_dir: Path) -> dict[str, Any]:
    """Every value the index holds for the one run of its runs directory, the index made anew."""
    with ix.open_index(run_dir.parent, rebuild=True) as idx:
        (entry,) = idx.entries
        return idx.all_values([entry])[entry.rel]


def from_files(run_dir: Path) -> dict[str, Any]:
    """The same values, the run read from its files (as a run without a record is)."""
    (entry,), _ = ix.scan(run_dir.parent)
    values = ix._from_files(entry)
    values.update(campaign=None, _path=entry.where, name=None, tags=[], note=None)
    return {k: v for k, v in values.items() if v is not None}


def what_the_files_say(run_dir: Path) -> dict[str, Any]:
    """A few values read straight from the files, not through the index's code."""
    manifest = json.loads((run_dir / rs.MANIFEST_FILE).read_text())
    scenario = tomllib.loads((run_dir / rs.SCENARIO_FILE).read_text())
    metrics = json.loads((run_dir / rs.METRICS_FILE).read_text())
    return {"status": manifest["status"], "started": manifest["started_at"], "wall": manifest["wall_time"],
            "scenario.controllers.inftsmc.zeta": scenario["controllers"]["inftsmc"]["zeta"],
            "scenario.sim.duration": scenario["sim"]["duration"],
            "metrics.inftsmc.rmse_late": metrics["inftsmc"]["overall"]["rmse_late"],
            "metrics.ntsmc.status": metrics["ntsmc"]["status"]}


def test_a_run_ends_with_a_record_the_index_reads_instead_of_its_files(run: Path, file_reads: list[str]) -> None:
    assert (run / rs.RECORD_FILE).exists()
    values = indexed(run)
    assert file_reads == []  # the record was read, not scenario.toml and metrics.json
    assert values == from_files(run)  # and it says what the files say, key for key
    assert file_reads == [run.name]
    for key, want in what_the_files_say(run).items():
        assert values[key] == want, key


def _edit_value(d: Path) -> None:  # a value changed, the digest left as it was
    data = json.loads((d / rs.RECORD_FILE).read_text())
    data["record"]["values"]["metrics.inftsmc.rmse_late"] = 123.0
    (d / rs.RECORD_FILE).write_text(json.dumps(data))


def _cut(d: Path) -> None:
    raw = (d / rs.RECORD_FILE).read_bytes()
    (d / rs.RECORD_FILE).write_bytes(raw[:len(raw) // 2])


def _other_run(d: Path) -> None:  # another run's record, its digest intact (copied over)
    values = rs.read_record(d).values
    rs.write_record(d, {**values, "id": "20261215-120000-fault-0001"}, (d / rs.MANIFEST_FILE).read_bytes())


def _removed(d: Path) -> None:  # a run of an older ftclab
    (d / rs.RECORD_FILE).unlink()


@pytest.mark.parametrize("damage", [_edit_value, _cut, _other_run, _removed],
                         ids=["edited", "cut", "another run's", "none"])
def test_a_record_edited_cut_or_missing_is_not_believed(run: Path, file_reads: list[str],
                                                       damage: Callable[[Path], None],
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    damage(run)
    values = indexed(run)
    assert file_reads == [run.name]  # read from its files
    assert values["status"] == "complete"  # the run is sound: only its cache was hurt
    for key, want in what_the_files_say(run).items():
        assert values[key] == want, key
    code, out, err = run_cli(capsys, "runs", "--runs-dir", run.parent, "--json", "--where",
                             "metrics.inftsmc.rmse_late == 123")  # the edited record's value
    assert (code, json.loads(out)) == (0, []), err


def _edit_scenario(d: Path) -> dict[str, Any]:
    path = d / rs.SCENARIO_FILE
    text = path.read_text()
    zeta = tomllib.loads(text)["controllers"]["inftsmc"]["zeta"]
    path.write_text(text.replace(f"zeta = {zeta!r}", "zeta = 77.5", 1))
    return {"status": "modified", "scenario.controllers.inftsmc.zeta": 77.5}


def _edit_metrics(d: Path) -> dict[str, Any]:
    path = d / rs.METRICS_FILE
    data = json.loads(path.read_text())
    data["inftsmc"]["overall"]["rmse_late"] = 0.25
    path.write_text(json.dumps(data, indent=2))
    return {"status": "modified", "metrics.inftsmc.rmse_late": 0.25}


def _cut_log(d: Path) -> dict[str, Any]:
    path = d / rs.SIGNALS_FILE
    raw = path.read_bytes()
    path.write_bytes(raw[:len(raw) // 2])
    return {"status": "damaged"}


def _edit_manifest(d: Path) -> dict[str, Any]:  # a valid manifest, not the one the record was made with
    path = d / rs.MANIFEST_FILE
    data = json.loads(path.read_text())
    data["wall_time"] = 9.5
    data["scenario"]["overrides"] = ["sim.duration=9"]
    path.write_text(json.dumps(data, indent=2))
    return {"status": "complete", "wall": 9.5, "overrides": ["sim.duration=9"]}


def _remove_manifest(d: Path) -> dict[str, Any]:
    (d / rs.MANIFEST_FILE).unlink()
    return {"status": "unreadable"}


@pytest.mark.parametrize("change", [_edit_scenario, _edit_metrics, _cut_log, _edit_manifest, _remove_manifest],
                         ids=["scenario edited", "metrics edited", "log cut", "manifest edited", "manifest gone"])
def test_files_changed_after_the_run_are_read_and_checked_as_before(run: Path, file_reads: list[str],
                                                                    change: Callable[[Path], dict[str, Any]]) -> None:
    """The record says what the run wrote; the files changed since: the checks' status and the files' values."""
    want = change(run)
    values = indexed(run)
    assert file_reads == [run.name]
    for key, value in want.items():
        assert values[key] == value, key
    assert values == from_files(run)


def test_a_copied_run_is_checked_then_read_from_its_record(fault_run: Path, tmp_path: Path,
                                                          file_reads: list[str]) -> None:
    """Copied files have new inodes (so the stats the record keeps differ): the checks run, they pass,
    the manifest is the record's, and the record is read."""
    d = tmp_path / "runs" / fault_run.name
    shutil.copytree(fault_run, d)
    values = indexed(d)
    assert file_reads == []
    assert values == from_files(d)


def test_a_rebuild_of_recorded_runs_reads_neither_scenario_nor_metrics(run: Path, monkeypatch) -> None:
    """What the record saves: the rebuild parses no TOML (scenario.toml) and no metrics.json."""
    for i in range(3):  # three runs of the same files, each with its own id and record
        d = run.parent / f"20261215-12000{i}-fault-000{i}"
        shutil.copytree(run, d)
        values = rs.read_record(d).values
        m = json.loads((d / rs.MANIFEST_FILE).read_text())
        m["run_id"] = d.name
        manifest = rs.json_bytes(m)
        (d / rs.MANIFEST_FILE).write_bytes(manifest)
        rs.write_record(d, {**values, "id": d.name}, manifest)

    def refused(*a: Any, **k: Any) -> None:
        raise AssertionError("a file was parsed")

    monkeypatch.setattr(ix.tomllib, "loads", refused)
    monkeypatch.setattr(ix, "metric_values", refused)
    with ix.open_index(run.parent, rebuild=True) as idx:
        assert len(idx.entries) == 4
        assert {v["status"] for v in idx.all_values(idx.entries).values()} == {"complete"}
