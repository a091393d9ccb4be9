"""The public Python API (``import ftclab``, docs/api.md) against independent readers.

A run made by ``ftclab.run_scenario`` is compared with one made by the CLI (``ftclab run``, same
scenario and overrides): same files, same manifest keys, same resolved scenario, the same metrics
bit for bit. ``Run.signals`` is compared with the log decoded by the official ``mcap`` reader and
the generic protobuf decoder of mcap-protobuf-support. The python block of docs/api.md is run.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ftclab
from ftclab.errors import FtclabError, LogError, RunError, ScenarioError

ROOT = Path(__file__).resolve().parents[1]
FAULT = ROOT / "scenarios" / "fault.toml"
SHORT = ["sim.duration=0.3"]  # 301 log samples at log_period 1 ms: short, and past no fault (t = 1 s)
LABELS = ["inftsmc", "nftsmc", "ntsmc"]  # scenarios/fault.toml, in file order


def test_all_is_pinned() -> None:
    assert ftclab.__all__ == [
        "__version__",
        "load_scenario",
        "run_scenario",
        "open_run",
        "find_runs",
        "Plan",
        "Run",
        "controller",
        "Param",
        "load_plugin",
        "FtclabError",
        "ScenarioError",
        "RunError",
        "LogError",
        "SweepError",
        "PluginError",
        "TuneError",
    ]
    for name in ftclab.__all__:
        assert getattr(ftclab, name) is not None, name
    assert dir(ftclab) == sorted(ftclab.__all__)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        ftclab.nope  # noqa: B018


def test_exceptions_are_one_tree() -> None:
    from ftclab.studies.sweep import SweepError

    assert (ftclab.FtclabError, ftclab.ScenarioError, ftclab.RunError, ftclab.LogError) == (
        FtclabError, ScenarioError, RunError, LogError)
    assert ftclab.SweepError is SweepError
    for cls in (ScenarioError, RunError, LogError, SweepError, ftclab.PluginError, ftclab.TuneError):
        assert cls.__mro__[1] is FtclabError, cls


def test_import_is_light() -> None:
    # every CLI start imports ftclab: the numeric stack must load only when a run needs it
    heavy = ("numpy", "pydantic", "numba", "rich", "mcap", "matplotlib")
    code = ("import sys, ftclab; ftclab.Run, ftclab.open_run, ftclab.FtclabError, ftclab.__version__; "
            f"print(','.join(m for m in {heavy!r} if m in sys.modules))")
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == ""


# ----------------------------------------------------------------------------- one run, two ways


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ftclab.Run, Path]:
    """(runs dir, the API's run, the CLI's run directory): the CLI run is the later, ``latest``."""
    from ftclab.cli import main as cli_main

    root = tmp_path_factory.mktemp("api") / "runs"
    run = ftclab.run_scenario(FAULT, overrides=SHORT, runs_dir=root)
    before = {p.name for p in root.iterdir()}
    assert cli_main(["run", str(FAULT), "--set", SHORT[0], "--runs-dir", str(root), "--quiet", "--json"]) == 0
    (cli_dir,) = [p for p in root.iterdir() if p.name not in before]
    return root, run, cli_dir


def test_run_is_stored_like_a_cli_run(runs: tuple[Path, ftclab.Run, Path]) -> None:
    root, run, cli_dir = runs
    assert run.path == root / run.id and run.path.is_dir()
    assert sorted(p.name for p in run.path.iterdir()) == sorted(p.name for p in cli_dir.iterdir()) == [
        "manifest.json", "metrics.json", "record.json", "scenario.toml", "signals.mcap"]
    assert not list(root.glob(".tmp-*"))
    assert (run.path / "scenario.toml").read_text() == (cli_dir / "scenario.toml").read_text()

    api_man = json.loads((run.path / "manifest.json").read_text())
    cli_man = json.loads((cli_dir / "manifest.json").read_text())
    assert set(api_man) == set(cli_man)
    assert api_man["status"] == "complete" and api_man["run_id"] == run.id
    assert api_man["scenario"]["hash"] == cli_man["scenario"]["hash"]
    assert api_man["scenario"]["overrides"] == SHORT and api_man["scenario"]["only"] == []
    assert list(api_man["controllers"]) == LABELS

    # the same runner on the same resolved scenario: bit-identical metrics (wall times aside)
    def numbers(d: dict) -> dict:
        return {lab: {k: v for k, v in m.items() if k != "wall_time"} for lab, m in d.items()}

    api_met = json.loads((run.path / "metrics.json").read_text())
    cli_met = json.loads((cli_dir / "metrics.json").read_text())
    assert numbers(api_met) == numbers(cli_met)


def test_run_exposes_the_files(runs: tuple[Path, ftclab.Run, Path]) -> None:
    _, run, _ = runs
    assert run.metrics == json.loads((run.path / "metrics.json").read_text())
    assert run.manifest == json.loads((run.path / "manifest.json").read_text())
    import tomllib

    assert run.scenario == tomllib.loads((run.path / "scenario.toml").read_text())
    assert run.scenario["sim"]["duration"] == 0.3
    assert run.controllers == LABELS
    assert run.status == "complete" and run.warnings == [] and not run.recomputed
    assert repr(run) == (f"Run({run.id!r}, scenario='fault', status='complete', "
                         f"controllers={LABELS!r}, path={str(run.path)!r})")


def test_open_run_by_every_kind_of_ref(runs: tuple[Path, ftclab.Run, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    root, run, cli_dir = runs
    other = cli_dir.name
    # the shortest prefix of run.id that the other run's id does not share
    k = next(i for i in range(1, len(run.id) + 1) if not other.startswith(run.id[:i]))
    monkeypatch.chdir(root.parent)
    monkeypatch.setenv("FTCLAB_RUNS_DIR", str(root))  # the default runs_dir, like the CLI's
    refs = [run.id, run.id[:k], "latest~1", str(run.path), run.path, Path("runs") / run.id, f"runs/{run.id}"]
    for ref in refs:
        got = ftclab.open_run(ref) if isinstance(ref, Path) else ftclab.open_run(ref, runs_dir=root)
        assert got.id == run.id, ref
        assert got.path.resolve() == run.path.resolve(), ref
        assert (got.manifest, got.metrics, got.scenario) == (run.manifest, run.metrics, run.scenario), ref
    assert ftclab.open_run("latest").id == other
    monkeypatch.delenv("FTCLAB_RUNS_DIR")
    assert ftclab.open_run("latest").id == other  # ./runs


def test_signals_equal_the_official_mcap_reader(runs: tuple[Path, ftclab.Run, Path]) -> None:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    _, run, _ = runs
    fields = ("q", "q_dot", "q_ref", "q_dot_ref", "e", "e_dot", "theta1", "theta2", "lambda_hat", "rho_hat",
              "u", "tau", "faults_active", "tau_energy")  # tau_energy: an extra field every run's channel has
    want: dict[str, dict[str, list]] = {}
    with open(run.path / "signals.mcap", "rb") as f:
        for _schema, channel, _message, msg in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages():
            rows = want.setdefault(channel.topic.split("/")[1], {})
            rows.setdefault("t", []).append(msg.t)
            for name in fields:
                v = list(getattr(msg, name))
                if v:  # a signal the controller does not produce is empty in every message
                    rows.setdefault(name, []).append(v)
    assert list(want) == LABELS
    n = len(run.scenario["plant"]["q0"])
    for label in LABELS:
        sig = run.signals(label)
        assert set(sig) == set(want[label]), label
        assert sig["t"].shape == (301,) and np.array_equal(sig["t"], np.array(want[label]["t"]))
        for name, rows in want[label].items():
            if name == "t":
                continue
            arr = sig[name]
            assert arr.shape == (301, len(rows[0])), (label, name)
            assert np.array_equal(arr, np.array(rows)), (label, name)
        for name in ("q", "e", "e_dot", "u", "tau"):
            assert sig[name].shape == (301, n), (label, name)
        assert np.array_equal(sig["e"][:, 1], np.array([r[1] for r in want[label]["e"]]))
    assert run.log is run.log and run.signals("ntsmc")["e"] is run.signals("ntsmc")["e"]  # read once
    with pytest.raises(TypeError):
        run.signals("inftsmc")["e"] = None  # type: ignore[index]


def test_unknown_ref_and_label(runs: tuple[Path, ftclab.Run, Path], tmp_path: Path) -> None:
    root, run, _ = runs
    with pytest.raises(RunError, match=r"^run nope: no such run in "):
        ftclab.open_run("nope", runs_dir=root)
    with pytest.raises(RunError, match="no such run directory"):
        ftclab.open_run(tmp_path / "missing")
    with pytest.raises(RunError, match="no runs yet"):
        ftclab.open_run("latest", runs_dir=tmp_path / "empty")
    with pytest.raises(RunError) as err:
        run.signals("inftsmcc")
    assert err.value.run == run.id
    assert str(err.value) == f"run {run.id}: no controller 'inftsmcc'; its controllers: inftsmc, nftsmc, ntsmc"


def test_a_damaged_log_is_a_log_error(runs: tuple[Path, ftclab.Run, Path], tmp_path: Path) -> None:
    _, run, _ = runs
    copy = tmp_path / run.id
    shutil.copytree(run.path, copy)
    data = (copy / "signals.mcap").read_bytes()
    (copy / "signals.mcap").write_bytes(data[: len(data) // 2])  # no footer, though the run was finalised
    damaged = ftclab.open_run(copy)  # scenario, manifest, metrics: fine
    assert damaged.metrics == run.metrics
    with pytest.raises(LogError, match="truncated"):
        damaged.signals("inftsmc")


def test_missing_metrics_are_recomputed_from_the_log(runs: tuple[Path, ftclab.Run, Path], tmp_path: Path) -> None:
    _, run, _ = runs
    copy = tmp_path / run.id
    shutil.copytree(run.path, copy)
    (copy / "metrics.json").unlink()
    again = ftclab.open_run(copy)
    assert again.recomputed and again.warnings == [f"{copy / 'metrics.json'}: missing; metrics recomputed from the log"]
    # the same compute_metrics on the logged signals: the stored numbers exactly
    assert again.metrics["inftsmc"]["overall"] == run.metrics["inftsmc"]["overall"]


# ----------------------------------------------------------------------------- plans


def test_load_scenario_then_run_only_one(tmp_path: Path) -> None:
    plan = ftclab.load_scenario(FAULT, overrides=SHORT)
    assert isinstance(plan, ftclab.Plan)
    assert plan.labels == LABELS and plan.resolved["sim"]["duration"] == 0.3 and plan.path == str(FAULT)
    run = ftclab.run_scenario(plan, only=["nftsmc"], overrides=["sim.seed=3"], runs_dir=tmp_path)
    assert run.controllers == ["nftsmc"] and list(run.metrics) == ["nftsmc"]
    assert run.manifest["scenario"]["overrides"] == [*SHORT, "sim.seed=3"]
    assert run.manifest["scenario"]["only"] == ["nftsmc"] and run.manifest["seed"] == 3
    assert run.signals("nftsmc")["t"].shape == (301,)


def test_bad_scenario_input_names_file_and_field(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError) as err:
        ftclab.load_scenario(FAULT, overrides=["sim.duration=-1"])
    assert err.value.file == str(FAULT) and err.value.field == "sim.duration"
    with pytest.raises(ScenarioError, match="--only nope: no controller 'nope'"):
        ftclab.run_scenario(FAULT, only=["nope"], runs_dir=tmp_path / "runs")
    assert not (tmp_path / "runs").exists()  # refused before anything was written


# ----------------------------------------------------------------------------- the doc


def test_the_example_of_docs_api_md_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1 and len(blocks[0].strip().splitlines()) == 5
    (tmp_path / "scenarios").mkdir()
    shutil.copy(FAULT, tmp_path / "scenarios" / "fault.toml")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("FTCLAB_RUNS_DIR", raising=False)
    import matplotlib.pyplot as plt

    try:
        exec(compile(blocks[0], "docs/api.md", "exec"), {})
    finally:
        plt.close("all")
    assert (tmp_path / "e.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert ftclab.open_run("latest").scenario["sim"]["duration"] == 2
    assert run_dir.name == ftclab.open_run("latest").id
