"""ftclab export: runs as a table with the columns of a campaign table (CSV, Parquet, JSON), and to MLflow.

Checked against independent readers: the campaign's own table (what ``ftclab sweep`` wrote for the
same runs), pyarrow's concatenation of the two files, the csv module, each run's metrics.json and
signals.mcap, and MLflow's own client reading a real sqlite store.
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest

from ftclab.cli import main
from ftclab.store import runstore as rs
from ftclab.store.mcaplog import read_log
from ftclab.studies.campaign import report as cr
from helpers import run_cli, single_error, sweep_text

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

ROOT = Path(__file__).resolve().parents[2]
FAULT = ROOT / "scenarios" / "fault.toml"
#: the tiny sweep (4 points) with full logs
SWEEP = sweep_text(head='log = "full"')
#: the scenario keys the sweep's points set ([set], then the axes): the --set keys an ad-hoc run needs to
#: get the same columns
AXES = ["sim.duration=0.3", "faults.0.start=0.15", "faults.1.start=0.15", "plant.q0=[0.01, -0.02]"]


def cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, list[str]]:
    code, out, err = run_cli(capsys, *args)
    return code, out, err.strip().splitlines()


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A runs directory with a campaign (4 points × 3 controllers, full logs) and two ad-hoc runs."""
    d = tmp_path_factory.mktemp("export")
    (d / "s.toml").write_text(SWEEP)
    runs = d / "runs"
    assert main(["sweep", str(d / "s.toml"), "--runs-dir", str(runs), "--workers", "1", "-q", "--json"]) == 0
    (cdir,) = [p for p in runs.iterdir() if (p / "campaign.json").is_file()]
    sets = [a for ov in AXES for a in ("--set", ov)]
    assert main(["run", str(FAULT), *sets, "--runs-dir", str(runs), "-q", "--json"]) == 0
    assert main(["run", str(FAULT), "--set", "sim.duration=0.3", "--set", "controllers.inftsmc.zeta=90",
                 "--only", "inftsmc", "--runs-dir", str(runs), "-q", "--json"]) == 0
    adhoc = [p for p in runs.iterdir() if p != cdir and not p.name.startswith(".")]
    (axes,) = [p for p in adhoc if rs.read_manifest(p)["scenario"]["overrides"] == AXES]
    (other,) = [p for p in adhoc if p != axes]
    return {"root": runs, "campaign": cdir, "axes_run": axes, "other_run": other}


def campaign_runs(cdir: Path) -> list[str]:
    return [str(p) for p in sorted(cdir.iterdir()) if rs.looks_like_run_id(p.name)]


def test_export_of_a_campaigns_runs_has_the_campaign_tables_columns_and_values(
        capsys: pytest.CaptureFixture[str], store: dict[str, Path], tmp_path: Path) -> None:
    cdir = store["campaign"]
    out = tmp_path / "runs.parquet"
    code, text, err = cli(capsys, "export", *campaign_runs(cdir), "--format", "parquet", "-o", str(out),
                          "--runs-dir", str(store["root"]))
    assert code == 0, err
    assert "wrote 12 row(s)" in text
    mine, theirs = pq.read_table(out), pq.read_table(cdir / "campaign.parquet")
    assert mine.column_names == theirs.column_names
    # the same values, row for row, but for what only a campaign knows (its point numbers) and what
    # annotations say (a run's tags, which a campaign's table does not read)
    by_key = {(r["run_id"], r["controller"]): r for r in theirs.to_pylist()}
    rows = mine.to_pylist()
    assert len(rows) == len(by_key) == 12
    for r in rows:
        c = by_key[(r["run_id"], r["controller"])]
        for k in mine.column_names:
            if k not in ("point", "sample", "name", "tags"):
                assert r[k] == c[k], (k, r[k], c[k])
        assert r["campaign"] == cdir.name and r["point"] is None
    # and the two files are one table
    both = pa.concat_tables([theirs, mine], promote_options="default")
    assert both.num_rows == 24


def test_ad_hoc_runs_and_a_campaign_table_concatenate(capsys: pytest.CaptureFixture[str], store: dict[str, Path],
                                                      tmp_path: Path) -> None:
    """A run made with --set of the sweep's keys has exactly the campaign table's columns, in CSV and
    Parquet; the metrics in its rows are those of its metrics.json."""
    cdir, run = store["campaign"], store["axes_run"]
    for fmt in ("parquet", "csv"):
        out = tmp_path / f"adhoc.{fmt}"
        code, _, err = cli(capsys, "export", str(run), "-f", fmt, "-o", str(out))
        assert code == 0, err
        if fmt == "parquet":
            mine, theirs = pq.read_table(out), pq.read_table(cdir / "campaign.parquet")
            assert mine.column_names == theirs.column_names
            both = pa.concat_tables([theirs, mine], promote_options="default")
            assert both.num_rows == 12 + 3
            rows = mine.to_pylist()
        else:
            copy = tmp_path / "csvcampaign"
            copy.mkdir()
            cr.write_table(cr.load_table(cdir), copy, parquet=False)
            with open(out, newline="") as f, open(copy / "campaign.csv", newline="") as g:
                assert next(csv.reader(f)) == next(csv.reader(g))
            with open(out, newline="") as f:
                rows = list(csv.DictReader(f))
    metrics = json.loads((run / "metrics.json").read_text())
    assert [r["controller"] for r in rows] == list(metrics)
    for r in rows:
        assert float(r["rmse_late"]) == metrics[r["controller"]]["overall"]["rmse_late"]
        assert float(r["rmse.j2"]) == metrics[r["controller"]]["per_joint"]["rmse"][1]
        assert float(r["plant.q0.1"]) == -0.02 and float(r["faults.0.start"]) == 0.15


def test_json_holds_every_column_in_every_row(capsys: pytest.CaptureFixture[str], store: dict[str, Path],
                                               tmp_path: Path) -> None:
    out = tmp_path / "t.json"
    code, _, err = cli(capsys, "export", str(store["axes_run"]), str(store["other_run"]), "-f", "json",
                       "-o", str(out))
    assert code == 0, err
    rows = json.loads(out.read_text())
    assert len(rows) == 3 + 1 and len({tuple(r) for r in rows}) == 1  # one column set, in one order
    other = [r for r in rows if r["run_id"] == store["other_run"].name]
    assert other[0]["controllers.inftsmc.zeta"] == 90 and other[0]["sim.duration"] == 0.3
    assert all(r["controllers.inftsmc.zeta"] is None for r in rows if r is not other[0])
    assert other[0]["overrides"] == "--set sim.duration=0.3 --set controllers.inftsmc.zeta=90"


def test_errors_are_one_line_and_leave_no_file(capsys: pytest.CaptureFixture[str], store: dict[str, Path],
                                               tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run = str(store["axes_run"])
    out = tmp_path / "t.csv"
    code, _, err = cli(capsys, "export", "20990101-000000-nope-beef", "-o", str(out), "--runs-dir",
                       str(store["root"]))
    single_error(code, err, "no such run")
    code, _, err = cli(capsys, "export", run, "-o", str(tmp_path / "no" / "t.csv"))
    single_error(code, err, "t.csv", "directory does not exist")
    (tmp_path / "afile").write_text("")
    code, _, err = cli(capsys, "export", run, "-o", str(tmp_path / "afile" / "t.csv"))
    single_error(code, err, "afile")
    code, _, err = cli(capsys, "export", run, "-o", str(tmp_path))
    single_error(code, err, "is a directory")
    code, _, err = cli(capsys, "export", run, "-f", "xlsx", "-o", str(out))
    single_error(code, err, "--format", "xlsx")
    code, _, err = cli(capsys, "export", run, "-f", "mlflow")
    single_error(code, err, "--tracking-uri")
    # a damaged run (its log cut) is refused before anything is written
    bad = tmp_path / "bad" / store["axes_run"].name
    shutil.copytree(store["axes_run"], bad)
    log = bad / rs.SIGNALS_FILE
    log.write_bytes(log.read_bytes()[:-100])
    code, _, err = cli(capsys, "export", str(bad), "-o", str(out))
    single_error(code, err, "damaged", "signals.mcap")
    assert not out.exists()
    # a write that fails half-way (a full disk) leaves the old file and no temporary one
    out.write_text("old\n")

    def half(table: Any, where: Any, *a: Any, **k: Any) -> None:
        Path(where).write_bytes(b"PAR1 half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pq, "write_table", half)
    code, _, err = cli(capsys, "export", run, "-f", "parquet", "-o", str(out))
    single_error(code, err, "t.csv", "no space left on device")
    assert out.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_a_missing_optional_package_says_what_to_install(capsys: pytest.CaptureFixture[str],
                                                          store: dict[str, Path], tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    monkeypatch.setitem(sys.modules, "mlflow", None)
    code, _, err = cli(capsys, "export", str(store["axes_run"]), "-f", "parquet", "-o", str(tmp_path / "t.pq"))
    single_error(code, err, "pip install 'ftclab[parquet]'")
    code, _, err = cli(capsys, "export", str(store["axes_run"]), "-f", "mlflow", "--tracking-uri",
                       f"sqlite:///{tmp_path / 'm.db'}")
    single_error(code, err, "pip install 'ftclab[mlflow]'")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- MLflow


def test_mlflow_export_read_back_with_mlflows_client(capsys: pytest.CaptureFixture[str], store: dict[str, Path],
                                                     tmp_path: Path) -> None:
    pytest.importorskip("mlflow")
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    runs = [store["axes_run"], store["other_run"]]
    args = ["export", *map(str, runs), "-f", "mlflow", "--tracking-uri", uri, "--series", "--series-points", "40"]
    code, text, err = cli(capsys, *args)
    assert code == 0, err
    assert "2 run(s) exported (6 MLflow runs" in text
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("ftclab")
    every = client.search_runs([exp.experiment_id])
    assert len(every) == 2 + 3 + 1
    for run_dir in runs:
        manifest = json.loads((run_dir / "manifest.json").read_text())
        metrics = json.loads((run_dir / "metrics.json").read_text())
        (parent,) = [r for r in every if r.data.tags.get("ftclab.run_id") == run_dir.name
                     and "mlflow.parentRunId" not in r.data.tags]
        assert parent.data.tags["ftclab.status"] == "complete" and parent.info.status == "FINISHED"
        assert parent.data.tags["ftclab.git_commit"] == str((manifest.get("git") or {}).get("commit") or "")
        resolved = tomllib.loads((run_dir / "scenario.toml").read_text())
        assert parent.data.params["sim.duration"] == str(resolved["sim"]["duration"])
        assert parent.data.params["plant.q0"] == json.dumps(resolved["plant"]["q0"])
        arts = {a.path for a in client.list_artifacts(parent.info.run_id)}
        assert {"scenario.toml", "manifest.json", "metrics.json", "signals.mcap"} <= arts
        got = Path(client.download_artifacts(parent.info.run_id, "signals.mcap", str(tmp_path / run_dir.name)))
        assert got.read_bytes() == (run_dir / "signals.mcap").read_bytes()
        children = [r for r in every if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
        assert sorted(c.data.tags["ftclab.controller"] for c in children) == sorted(metrics)
        log = read_log(run_dir / "signals.mcap")
        for c in children:
            label = c.data.tags["ftclab.controller"]
            assert c.data.metrics["rmse_late"] == metrics[label]["overall"]["rmse_late"]
            assert c.data.metrics["peak_u.j2"] == metrics[label]["per_joint"]["peak_u"][1]
            assert c.data.params[f"controllers.{label}.type"] == label
            assert not [k for k in c.data.params if k.startswith("controllers.") and
                        not k.startswith(f"controllers.{label}.")]
            hist = client.get_metric_history(c.info.run_id, "e.j1")
            e = log.controllers[label]["e"]
            assert 2 <= len(hist) <= 41 and hist[-1].step == e.shape[0] - 1  # the last step is kept
            for h in hist:
                assert h.value == e[h.step, 0]
    # idempotent: a second export creates nothing
    code, text, err = cli(capsys, *args)
    assert code == 0, err
    assert "0 run(s) exported" in text and "2 already there" in text
    assert len(client.search_runs([exp.experiment_id])) == len(every)


def test_a_bad_tracking_uri_is_one_line(capsys: pytest.CaptureFixture[str], store: dict[str, Path],
                                        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("mlflow")
    (tmp_path / "afile").write_text("")
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")  # port 9 of the loopback: refused at once
    for uri in ("nonsense://x", f"sqlite:///{tmp_path / 'afile' / 'm.db'}", "http://127.0.0.1:9"):
        code, _, err = cli(capsys, "export", str(store["other_run"]), "-f", "mlflow", "--tracking-uri", uri)
        single_error(code, err, uri, "--tracking-uri", "cannot use the tracking store")
    assert [p.name for p in tmp_path.iterdir()] == ["afile"]


def test_where_and_every_run_select_through_the_index(capsys: pytest.CaptureFixture[str], store: dict[str, Path],
                                                      tmp_path: Path) -> None:
    root = str(store["root"])
    out = tmp_path / "w.json"
    code, _, err = cli(capsys, "export", "--where", "scenario.controllers.inftsmc.zeta == 90", "-f", "json",
                       "-o", str(out), "--runs-dir", root)
    assert code == 0, err
    assert {r["run_id"] for r in json.loads(out.read_text())} == {store["other_run"].name}
    # no RUN and no --where: every run, the campaign's included (4 points × 3 + 3 + 1 controllers)
    code, _, err = cli(capsys, "export", "-f", "json", "-o", str(out), "--runs-dir", root)
    assert code == 0, err
    rows = json.loads(out.read_text())
    assert len(rows) == 16 and sum(r["campaign"] == store["campaign"].name for r in rows) == 12
    code, _, err = cli(capsys, "export", "--where", "metrics.inftsmc.rmse <", "-o", str(out), "--runs-dir", root)
    single_error(code, err, "--where", "column")
    code, _, err = cli(capsys, "export", str(store["other_run"]), "--where", "status == 'complete'", "-o",
                       str(out), "--runs-dir", root)
    single_error(code, err, "not both")


def test_a_tracking_store_that_keeps_nothing_is_refused(capsys: pytest.CaptureFixture[str],
                                                         store: dict[str, Path], tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Was: sqlite:/// exported into an in-memory database that vanished at exit (and its artifacts
    into ../mlartifacts). Refused before anything is read or written: the stores in memory, on the
    null device, in a run's directory, and an empty URI (MLflow would pick ./mlruns unasked)."""
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    run = store["other_run"]
    before = sorted((p.relative_to(store["root"]), p.stat().st_mtime_ns) for p in store["root"].rglob("*")
                    if not p.name.startswith(".index"))
    memory = "it is in memory"
    for uri, part in (("sqlite:///", memory), ("sqlite://", memory), ("sqlite:///:memory:", memory),
                      ("sqlite:///file::memory:?cache=shared&uri=true", memory),
                      ("sqlite:///file:m.db?mode=memory&uri=true", memory),
                      ("sqlite:////dev/null", "not a regular file (a character device)"),
                      (f"sqlite:///{run / 'm.db'}", f"a run ({run.name})"),
                      (f"file://{run / 'mlruns'}", f"a run ({run.name})"), ("", "the URI is empty")):
        code, _, err = cli(capsys, "export", str(run), "-f", "mlflow", "--tracking-uri", uri)
        single_error(code, err, "--tracking-uri", "cannot use the tracking store", part)
    assert list(tmp_path.iterdir()) == [work] and list(work.iterdir()) == []
    after = sorted((p.relative_to(store["root"]), p.stat().st_mtime_ns) for p in store["root"].rglob("*")
                   if not p.name.startswith(".index"))
    assert after == before
