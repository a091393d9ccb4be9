"""ftclab rerun [--verify]: a stored run run again, its signals and metrics compared with the original.

The checks are independent of the digests they exercise: "reproduced exactly" is confirmed by
comparing the two decoded logs array by array; a log altered by hand (one value moved by a known
amount at a known step) must be reported with that amount and that time.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from ftclab.cli import main
from ftclab.store import runstore as rs
from ftclab.store.mcaplog import LogWriter, read_log
from helpers import single_error

ROOT = Path(__file__).resolve().parents[2]
DELTA = 1e-3  # the change put into one logged value [rad]: far above any rounding, far below the signal's size


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("orig")
    # 0.3 s of the paper's fault scenario, with an override and a selection that the rerun must keep
    assert main(["run", str(ROOT / "scenarios" / "fault.toml"), "--set", "sim.duration=0.3",
                 "--set", "controllers.inftsmc.zeta=90", "--only", "inftsmc", "--only", "ntsmc",
                 "--runs-dir", str(root), "--quiet", "--json"]) == 0
    (run_dir,) = [p for p in root.iterdir() if not p.name.startswith(".")]
    return run_dir


@pytest.fixture()
def runs(made: Path, tmp_path: Path) -> Path:
    root = tmp_path / "runs"
    shutil.copytree(made, root / made.name)
    return root


def rerun(capsys: pytest.CaptureFixture[str], root: Path, *args: str) -> tuple[int, dict[str, Any], list[str]]:
    capsys.readouterr()
    code = main(["rerun", *args, "--runs-dir", str(root), "--quiet", "--json"])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if out.strip() else {}), err.strip().splitlines()


def edit_json(path: Path, change: Callable[[dict[str, Any]], None]) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data, indent=2))


def the_run(root: Path) -> Path:
    (d,) = [p for p in root.iterdir() if not p.name.startswith(".") and not (p / "manifest.json").read_text()
            .count('"rerun_of"')]
    return d


def test_a_fresh_run_is_reproduced_exactly(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    orig = the_run(runs)
    code, out, err = rerun(capsys, runs, orig.name, "--verify")
    assert code == 0, err
    assert out["verify"]["exact"] and out["verify"]["method"] == "digests"
    assert not [e for e in err if "differs" in e]  # the same code and packages: no provenance warning
    new = Path(out["run_dir"])
    m0, m1 = rs.read_manifest(orig), rs.read_manifest(new)
    assert m1["rerun_of"] == orig.name and new.parent == runs
    # the same resolved scenario (its hash), the original's --set and --only kept in the record
    assert m1["scenario"]["hash"] == m0["scenario"]["hash"]
    assert m1["scenario"]["overrides"] == m0["scenario"]["overrides"] == ["sim.duration=0.3",
                                                                          "controllers.inftsmc.zeta=90"]
    assert m1["scenario"]["only"] == ["inftsmc", "ntsmc"] and list(m1["controllers"]) == ["inftsmc", "ntsmc"]
    # independently of the digests: the two decoded logs hold the same arrays, bit for bit
    a, b = read_log(orig / rs.SIGNALS_FILE).controllers, read_log(new / rs.SIGNALS_FILE).controllers
    assert list(a) == list(b)
    for label in a:
        assert set(a[label]) == set(b[label])
        for name in a[label]:
            assert a[label][name].tobytes() == b[label][name].tobytes(), (label, name)
    # every logged signal counted: t + the signals of each controller (+ faults_active)
    assert out["verify"]["signals"] == sum(len(v) for v in a.values())


def test_the_text_output_says_reproduced_exactly(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    capsys.readouterr()
    assert main(["rerun", "latest", "--verify", "--runs-dir", str(runs), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "reproduced exactly" in out and "rerun of" in out


def _alter_log(run_dir: Path, label: str, name: str, step: int, column: int, delta: float) -> float:
    """Rewrite the run's signals.mcap with one value changed; returns the time of that step [s]."""
    path = run_dir / rs.SIGNALS_FILE
    log = read_log(path)
    meta = {k: v for k, v in log.metadata.items() if k != "ftclab"}
    with LogWriter(path, metadata=meta, fault_labels=log.fault_labels) as w:
        for lab, sig in log.controllers.items():
            w.add_channel(lab, extra=log.extra[lab])  # a run's channels have extras (tau_energy at least)
            signals = {k: v.copy() for k, v in sig.items() if k not in ("t", "faults_active")}
            if lab == label:
                signals[name][step, column] += delta
            w.write(lab, sig["t"], signals, faults_active=sig.get("faults_active"))
    return float(log.controllers[label]["t"][step])


def test_an_altered_log_is_reported_naming_the_signal_amount_and_time(capsys: pytest.CaptureFixture[str],
                                                                      runs: Path) -> None:
    orig = the_run(runs)
    t = _alter_log(orig, "ntsmc", "e", 123, 1, DELTA)
    code, out, err = rerun(capsys, runs, orig.name, "--verify")
    assert code == 1
    sig = out["verify"]["signal"]
    assert (sig["label"], sig["signal"], sig["column"]) == ("ntsmc", "e", 1)
    assert sig["max_abs"] == pytest.approx(DELTA, rel=1e-9) and sig["t"] == t and sig["t_first"] == t
    assert "no longer matches its manifest" in sig["reason"]
    # the text: the first signal that differs and by how much
    capsys.readouterr()
    assert main(["rerun", orig.name, "--verify", "--runs-dir", str(runs), "--quiet"]) == 1
    text = capsys.readouterr().out
    assert "differs: first signal ntsmc.e[1]" in text and "max |Δ| = 0.001 at t = " in text


def test_an_edited_manifest_digest_is_reported_naming_the_signal(capsys: pytest.CaptureFixture[str],
                                                                 runs: Path) -> None:
    orig = the_run(runs)
    edit_json(orig / rs.MANIFEST_FILE, lambda m: m["digests"]["inftsmc"].update(q="sha256:" + "0" * 64))
    code, out, _ = rerun(capsys, runs, orig.name, "--verify")
    assert code == 1
    sig = out["verify"]["signal"]
    assert (sig["label"], sig["signal"]) == ("inftsmc", "q") and "manifest was edited" in sig["reason"]


def test_a_run_without_digests_is_verified_from_both_logs(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    orig = the_run(runs)
    edit_json(orig / rs.MANIFEST_FILE, lambda m: m.pop("digests"))  # as runs written before digests
    code, out, err = rerun(capsys, runs, orig.name, "--verify")
    assert code == 0, err
    assert out["verify"]["method"] == "logs" and out["verify"]["exact"]
    # and then a changed value is still found, with its amount
    t = _alter_log(orig, "inftsmc", "u", 7, 0, 2.5)
    code, out, _ = rerun(capsys, runs, orig.name, "--verify")
    sig = out["verify"]["signal"]
    assert code == 1 and (sig["label"], sig["signal"], sig["column"], sig["t"]) == ("inftsmc", "u", 0, t)
    assert sig["max_abs"] == pytest.approx(2.5, rel=1e-12)


def test_a_changed_metric_is_reported(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    orig = the_run(runs)
    old = json.loads((orig / rs.METRICS_FILE).read_text())["ntsmc"]["overall"]["rmse"]
    edit_json(orig / rs.METRICS_FILE, lambda m: m["ntsmc"]["overall"].update(rmse=old * 7))
    code, out, err = rerun(capsys, runs, orig.name, "--verify")
    assert code == 1
    assert out["verify"]["signal"] is None  # the signals are reproduced
    assert out["verify"]["metric"] == {"path": "ntsmc.overall.rmse", "original": old * 7, "rerun": old}
    assert any("metrics.json" in e and "edited" in e for e in err)  # reading the original said so


def test_provenance_differences_are_one_warning_line_each(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    orig = the_run(runs)

    def older(m: dict[str, Any]) -> None:
        m["versions"]["numpy"] = "0.0.1"
        m["git"] = {"root": "/elsewhere", "commit": "deadbeef" * 5, "dirty": not bool((m.get("git") or {})
                                                                                       .get("dirty"))}

    edit_json(orig / rs.MANIFEST_FILE, older)
    code, out, err = rerun(capsys, runs, orig.name)
    assert code == 0 and out["verify"] is None
    warnings = [e for e in err if e.startswith("warning: ")]
    assert len([w for w in warnings if "git commit differs" in w and "deadbeefdead" in w]) == 1
    assert len([w for w in warnings if "git dirty flag differs" in w]) == 1
    (versions,) = [w for w in warnings if "package versions differ" in w]
    assert f"numpy 0.0.1 → {np.__version__}" in versions
    assert out["provenance"] == [w.removeprefix("warning: ") for w in warnings if "differ" in w]


def test_errors_are_one_line(capsys: pytest.CaptureFixture[str], runs: Path) -> None:
    code, _, err = rerun(capsys, runs, "20990101-000000-nope-beef", "--verify")
    single_error(code, err, "no such run")
    orig = the_run(runs)
    (orig / rs.SCENARIO_FILE).unlink()
    code, _, err = rerun(capsys, runs, orig.name)
    single_error(code, err, "scenario.toml", "missing")
    assert [p.name for p in runs.iterdir() if not p.name.startswith(".")] == [orig.name]  # no run written


PLUGIN = '''
from ftclab import Param, controller


@controller("pd_rerun_test", params={"kp": Param(80.0, "1/s²", "proportional gain", "", gt=0.0)},
            doc="PD on the tracking error, for the rerun tests.")
def pd_rerun_test(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
    for i in range(q.shape[0]):
        u[i] = -p[0] * (q[i] - qr[i]) - 15.0 * (qd[i] - qdr[i])
'''


def test_a_run_with_a_plugin_is_rerun_from_its_stored_copy(tmp_path: Path) -> None:
    """The rerun is a fresh process given no --plugin: the law can only come from the run's plugins/."""
    import subprocess
    import sys

    import tomli_w

    from helpers import minimal

    plugin = tmp_path / "src" / "pdlaw.py"
    plugin.parent.mkdir()
    plugin.write_text(PLUGIN)
    scenario = tmp_path / "pd.toml"
    scenario.write_text(tomli_w.dumps(minimal(controllers={"pd": {"type": "pd_rerun_test"}})))
    root = tmp_path / "runs"
    make = ("import sys, ftclab; ftclab.load_plugin(sys.argv[1]); "
            "print(ftclab.run_scenario(sys.argv[2], runs_dir=sys.argv[3]).id)")
    p = subprocess.run([sys.executable, "-c", make, str(plugin), str(scenario), str(root)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    run_id = p.stdout.strip().splitlines()[-1]
    manifest = rs.read_manifest(root / run_id)
    (entry,) = manifest["plugins"]
    plugin.unlink()  # the rerun cannot read the original file
    rerun_cmd = [sys.executable, "-m", "ftclab", "rerun", run_id, "--verify", "--runs-dir", str(root), "--quiet"]
    p = subprocess.run(rerun_cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "reproduced exactly" in p.stdout
    # a copy edited after the run is refused: one line, nothing run
    copy = root / run_id / entry["file"]
    copy.write_text(copy.read_text() + "# edited\n")
    before = sorted(root.iterdir())
    p = subprocess.run(rerun_cmd, capture_output=True, text=True, timeout=300)
    single_error(p.returncode, p.stderr, str(copy), "does not match the manifest's sha256")
    assert sorted(root.iterdir()) == before
