"""End-to-end tests of the ftclab CLI: runs, signals and kills through real subprocesses (``python -m ftclab``),
help and bad input in this process (``cli``: what main prints and returns is what a process prints and exits with).

Covers: a run's files and manifest; its MCAP log read back with the official ``mcap`` reader and
the generic protobuf decoder of mcap-protobuf-support equals the engine's arrays; SIGINT/SIGTERM
keep a valid interrupted run (exit 130/143); a killed run leaves a readable unfinished log; a
table of bad inputs exits 2 with one-line messages and leaves runs/ unchanged; compare on runs
differing in one gain shows exactly that key; concurrent runs; internal errors exit 1.

Durations are short (``--set sim.duration=0.5``): the numba kernel is compiled once (cached on
disk) by the session fixture ``warm``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from helpers import CliResult

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
FAULT = SCENARIOS / "fault.toml"
SHORT = ["--set", "sim.duration=0.5"]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("FTCLAB_RUNS_DIR", None)
    env.pop("FTCLAB_DEBUG", None)
    env["COLUMNS"] = "100"
    env["PYTHONUNBUFFERED"] = "1"
    src = str(ROOT / "src")
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "") if env.get("PYTHONPATH") else src
    return env


def ftclab(*args: str | os.PathLike[str], cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "ftclab", *map(str, args)],
        cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout,
    )


def popen(*args: str | os.PathLike[str], cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "ftclab", *map(str, args)],
        cwd=cwd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def run_json(*args: str | os.PathLike[str], cwd: Path) -> dict:
    p = ftclab("run", *args, "--json", cwd=cwd)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def snapshot(d: Path) -> list[tuple[str, int, int]] | None:
    """Every file and directory under d with size and mtime (None if d does not exist)."""
    if not d.exists():
        return None
    out = []
    for p in sorted(d.rglob("*")):
        st = p.stat()
        out.append((str(p.relative_to(d)), st.st_size if p.is_file() else -1, st.st_mtime_ns))
    return out


def run_dirs(runs: Path) -> list[Path]:
    return sorted(p for p in runs.iterdir() if p.is_dir() and not p.name.startswith(".")) if runs.exists() else []


@pytest.fixture(scope="session")
def warm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Compile (or load) the numba kernel once; the on-disk cache serves every later process."""
    d = tmp_path_factory.mktemp("warm")
    p = ftclab("run", FAULT, "--set", "sim.duration=0.01", "--runs-dir", d / "runs", "-q", cwd=d, timeout=600)
    assert p.returncode == 0, p.stderr
    return d


@pytest.fixture(scope="module")
def two_runs(warm: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    """A directory with runs/ holding two runs of inftsmc that differ only in zeta."""
    d = tmp_path_factory.mktemp("two")
    a = run_json(FAULT, *SHORT, "--only", "inftsmc", cwd=d)
    b = run_json(FAULT, *SHORT, "--only", "inftsmc", "--set", "controllers.inftsmc.zeta=90", cwd=d)
    return d, a, b


# ----------------------------------------------------------------------------- basics


@pytest.fixture
def here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """tmp_path as the working directory of in-process commands, with none of the caller's FTCLAB_* settings
    (the commands below print and return what a process prints and exits with; a process costs ~0.6 s of CPU)."""
    monkeypatch.chdir(tmp_path)
    for name in ("FTCLAB_RUNS_DIR", "FTCLAB_DEBUG"):
        monkeypatch.delenv(name, raising=False)
    return tmp_path


def test_help_version_and_no_args(here: Path, cli: Callable[..., CliResult]) -> None:
    p = cli("--help")
    assert p.code == 0
    for cmd in ("run", "compare", "runs", "show", "validate"):
        assert cmd in p.out
    p = cli("--version")
    assert p.code == 0 and p.out.startswith("ftclab ")
    p = cli()
    assert p.code == 2 and "Usage" in p.out + p.err
    assert not (here / "runs").exists()


def test_runs_empty(here: Path, cli: Callable[..., CliResult]) -> None:
    p = cli("runs")
    assert p.code == 0 and "no runs" in p.out
    p = cli("runs", "--json")
    assert p.code == 0 and json.loads(p.out) == []
    assert not (here / "runs").exists()


def test_validate(here: Path, cli: Callable[..., CliResult]) -> None:
    p = cli("validate", FAULT)
    assert p.code == 0, p.err
    assert "fault" in p.out and "3 controller(s)" in p.out
    p = cli("validate", FAULT, "--print", "--set", "controllers.inftsmc.zeta=90")
    assert p.code == 0
    (here / "resolved.toml").write_text(p.out)
    p2 = cli("validate", here / "resolved.toml", "--print")
    assert p2.code == 0 and p2.out == p.out  # resolving is idempotent
    assert "zeta = 90.0" in p.out
    assert not (here / "runs").exists()


# ----------------------------------------------------------------------------- a run on disk


def test_run_files_manifest_and_log_equal_engine(warm: Path, tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    p = ftclab("run", FAULT, *SHORT, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    dirs = run_dirs(tmp_path / "runs")
    assert len(dirs) == 1
    run = dirs[0]
    rid = run.name
    assert rid in p.stdout and f"ftclab show {rid}" in p.stdout
    assert "inftsmc" in p.stdout and "RMSE" in p.stdout
    assert sorted(x.name for x in run.iterdir()) == ["manifest.json", "metrics.json", "record.json", "scenario.toml",
                                                       "signals.mcap"]
    assert not list((tmp_path / "runs").glob(".tmp-*"))

    # run id: sortable timestamp, scenario name, random suffix
    date, clock, name, suffix = rid.split("-")
    assert len(date) == 8 and len(clock) == 6 and name == "fault" and len(suffix) == 4

    man = json.loads((run / "manifest.json").read_text())
    assert man["status"] == "complete" and man["run_id"] == rid
    assert man["scenario"]["hash"] == "sha256:" + hashlib.sha256((run / "scenario.toml").read_bytes()).hexdigest()
    assert man["seed"] == 0
    assert man["command"].startswith("ftclab run ") and "sim.duration=0.5" in man["command"]
    assert man["versions"]["ftclab"] and man["versions"]["numpy"] and man["versions"]["numba"]
    assert man["python"]["version"] and man["platform"]["system"]
    assert man["started_at"] <= man["ended_at"] and man["wall_time"] > 0
    assert "git" in man and man["git"] is None  # tmp_path is not a git checkout
    if (ROOT / ".git").exists() and shutil.which("git"):
        assert man["ftclab_git"]["commit"] and isinstance(man["ftclab_git"]["dirty"], bool)
    assert "pid" not in man
    assert list(man["controllers"]) == ["inftsmc", "nftsmc", "ntsmc"]
    for c in man["controllers"].values():
        assert c["status"] == "ok" and c["t_stop"] == pytest.approx(0.5) and c["wall_time"] > 0

    metrics = json.loads((run / "metrics.json").read_text())
    assert list(metrics) == ["inftsmc", "nftsmc", "ntsmc"]
    assert metrics["inftsmc"]["overall"]["rmse"] > 0 and metrics["inftsmc"]["wall_time"] > 0

    # the resolved scenario is re-runnable as is, and reproduces the same numbers
    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.sim.scenario import load_scenario

    sc, ctrls, _ = load_scenario(run / "scenario.toml")
    results = {s.label: simulate(s) for s in build(sc, ctrls)}

    # the log, read with the official reader and the generic protobuf decoder
    got: dict[str, dict[str, list]] = {}
    with open(run / "signals.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        # schema 1 is ftclab.Step; every run's channel has the extra tau_energy (the paper's laws: no other), so
        # the channels are on one ftclab.Step_<h>
        from ftclab.store.mcaplog import extra_hash

        with_energy = f"ftclab.Step_{extra_hash(('tau_energy',))}"
        assert {s.name for s in summary.schemas.values()} == {"ftclab.Step", with_energy}
        assert {summary.schemas[ch.schema_id].name for ch in summary.channels.values()} == {with_energy}
        assert {s.encoding for s in summary.schemas.values()} == {"protobuf"}
        assert sorted(ch.topic for ch in summary.channels.values()) == ["/inftsmc/step", "/nftsmc/step", "/ntsmc/step"]
        for _schema, channel, message, msg in reader.iter_decoded_messages():
            label = channel.topic.split("/")[1]
            rows = got.setdefault(label, {})
            assert message.log_time == round(msg.t * 1e9)
            rows.setdefault("t", []).append(msg.t)
            for name in ("q", "q_dot", "q_ref", "q_dot_ref", "e", "e_dot", "theta1", "theta2", "lambda_hat",
                         "rho_hat", "u", "tau", "tau_energy"):
                v = list(getattr(msg, name))
                if v:
                    rows.setdefault(name, []).append(v)
            if list(msg.faults_active):
                rows.setdefault("faults_active", []).append(list(msg.faults_active))
        f.seek(0)
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert (run / "scenario.toml").read_text() == meta["scenario"]["toml"]
    assert json.loads(meta["manifest"]["json"])["status"] == "complete"
    assert set(got) == set(results)
    for label, res in results.items():
        rows = got[label]
        assert np.array_equal(np.array(rows["t"]), res.t), label
        assert set(rows) - {"t", "faults_active"} == set(res.signals), label
        for name, arr in res.signals.items():
            assert np.array_equal(np.array(rows[name]), arr), (label, name)
        assert np.array_equal(np.array(rows["faults_active"], dtype=bool), res.faults_active), label

    # ftclab's own reader, show, runs
    from ftclab.store.mcaplog import read_log

    log = read_log(run / "signals.mcap")
    assert not log.truncated
    assert np.array_equal(log.controllers["ntsmc"]["e"], results["ntsmc"].signals["e"])
    s = ftclab("show", rid[:17], cwd=tmp_path)
    assert s.returncode == 0 and rid in s.stdout and "complete" in s.stdout and "ntsmc" in s.stdout
    s = ftclab("show", "latest", "--json", cwd=tmp_path)
    assert s.returncode == 0 and json.loads(s.stdout)["manifest"]["run_id"] == rid
    s = ftclab("show", run, "--json", cwd=tmp_path / "runs")  # a path to the run directory
    assert s.returncode == 0 and json.loads(s.stdout)["run_id"] == rid
    r = ftclab("runs", "--json", cwd=tmp_path)
    assert [x["id"] for x in json.loads(r.stdout)] == [rid]
    r = ftclab("runs", cwd=tmp_path)
    assert rid in r.stdout and "complete" in r.stdout


def test_runs_dir_option_and_env(warm: Path, tmp_path: Path) -> None:
    out = run_json(FAULT, "--set", "sim.duration=0.1", "--only", "ntsmc", "--runs-dir", "elsewhere", cwd=tmp_path)
    assert Path(tmp_path / out["run_dir"]).parent.name == "elsewhere"
    assert not (tmp_path / "runs").exists()
    env = _env() | {"FTCLAB_RUNS_DIR": str(tmp_path / "elsewhere")}
    p = subprocess.run([sys.executable, "-m", "ftclab", "runs", "--json"], cwd=tmp_path, env=env,
                       capture_output=True, text=True)
    assert [x["id"] for x in json.loads(p.stdout)] == [out["run_id"]]


# ----------------------------------------------------------------------------- interruption


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_keeps_an_interrupted_run(warm: Path, tmp_path: Path, sig: int, code: int) -> None:
    from ftclab.store.mcaplog import read_log

    proc = popen("run", FAULT, "--set", "sim.duration=1000", cwd=tmp_path)
    assert proc.stderr is not None
    lines = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        lines.append(line)
        if " t = " in line or not line:  # the first progress report: signals are being logged
            break
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == code, "".join(lines) + err
    assert "Traceback" not in err
    dirs = run_dirs(tmp_path / "runs")
    assert len(dirs) == 1 and not list((tmp_path / "runs").glob(".tmp-*"))
    run = dirs[0]
    man = json.loads((run / "manifest.json").read_text())
    assert man["status"] == "interrupted"
    assert man["interrupted_by"] == signal.Signals(sig).name
    statuses = [c["status"] for c in man["controllers"].values()]
    assert statuses == ["interrupted", "not run", "not run"]
    log = read_log(run / "signals.mcap")
    assert not log.truncated
    t = log.controllers["inftsmc"]["t"]
    t_stop = man["controllers"]["inftsmc"]["t_stop"]
    assert 0 < t_stop < 1000 and t[-1] == pytest.approx(t_stop, abs=1.5e-3)
    assert np.allclose(np.diff(t), 1e-3)
    assert log.controllers["nftsmc"]["t"].size == 0
    assert json.loads(log.metadata["manifest"]["json"])["status"] == "interrupted"
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["inftsmc"]["status"] == "interrupted" and metrics["nftsmc"]["status"] == "not run"
    assert "interrupted" in out
    c = ftclab("compare", "latest", "--json", cwd=tmp_path)
    assert c.returncode == 0, c.stderr


def test_killed_run_leaves_a_readable_unfinished_log(warm: Path, tmp_path: Path) -> None:
    proc = popen("run", FAULT, "--set", "sim.duration=1000", "--only", "ntsmc", cwd=tmp_path)
    assert proc.stderr is not None
    reported = 0.0
    while reported < 1.0:  # wait for a progress line past 1 s of simulated time: no sleeping
        line = proc.stderr.readline()
        assert line, "the run ended before reporting progress"
        if " t = " in line:
            reported = float(line.split(" t = ")[1].split()[0])
    proc.kill()
    proc.communicate(timeout=30)
    assert run_dirs(tmp_path / "runs") == []  # never shown as a finished run
    tmp = list((tmp_path / "runs").glob(".tmp-*"))
    assert len(tmp) == 1
    r = ftclab("runs", cwd=tmp_path)
    assert r.returncode == 0 and "unfinished" in r.stdout
    r = ftclab("show", tmp[0].name[len(".tmp-"):], cwd=tmp_path)
    assert r.returncode == 2 and "unfinished" in r.stderr
    c = ftclab("compare", tmp[0], "--json", cwd=tmp_path)
    assert c.returncode == 0, c.stderr
    assert "no footer" in c.stderr and "last complete chunk" in c.stderr
    data = json.loads(c.stdout)
    assert data["runs"][0]["log_truncated"] and data["runs"][0]["metrics_recomputed"]
    t_stop = data["groups"][0]["metrics"]["simulated"]["values"][0] if "simulated" in data["groups"][0]["metrics"] \
        else data["groups"][0]["metrics"]["t_stop"]["values"][0]
    assert t_stop >= reported - 0.05  # reported after the flush; the line rounds t to 0.1 s
    # A killed writer loses at most the chunk in flight: every chunk spans < 0.1 s of simulated time.
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    spans = []
    with open(tmp[0] / "signals.mcap", "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    spans.append((rec.message_end_time - rec.message_start_time) * 1e-9)
        except Exception:  # the cut tail of the file
            pass
    assert len(spans) >= 10 and max(spans) < 0.1


# ----------------------------------------------------------------------------- bad input


BAD_TOML = "name = 'x'\n[sim\nduration = 1\n"
UNKNOWN_KEY = (FAULT.read_text().replace("duration = 10.0", "durration = 10.0"))
UNKNOWN_CTRL = FAULT.read_text() + "\n[controllers.inftsmcc]\n"


@pytest.fixture(scope="module")
def bad_dir(two_runs: tuple[Path, dict, dict], tmp_path_factory: pytest.TempPathFactory) -> Path:
    d, a, _ = two_runs
    (d / "bad.toml").write_text(BAD_TOML)
    (d / "unknown_key.toml").write_text(UNKNOWN_KEY)
    (d / "unknown_ctrl.toml").write_text(UNKNOWN_CTRL)
    (d / "empty.toml").write_text("")
    # corrupt logs live in their own runs directory: the good runs stay untouched
    for name, damage in (("cut", "truncate"), ("junk", "garbage")):
        dst = d / f"runs_{name}" / a["run_id"]
        shutil.copytree(d / a["run_dir"], dst)
        log = dst / "signals.mcap"
        raw = log.read_bytes()
        mid = len(raw) // 2  # inside a compressed chunk: fails its CRC or does not decompress
        log.write_bytes(raw[:40] if damage == "truncate" else raw[:mid] + bytes(x ^ 0x5A for x in raw[mid:mid + 64])
                        + raw[mid + 64:])
    return d


BAD_CASES = [
    # (id, args, expected fragments of the one-line message)
    ("toml-syntax", ["run", "bad.toml"], ["bad.toml", "TOML syntax error", "line 2, column"]),
    ("unknown-key", ["run", "unknown_key.toml"], ["unknown_key.toml", "sim.durration", "did you mean 'duration'"]),
    ("unknown-controller", ["run", "unknown_ctrl.toml"], ["controllers.inftsmcc", "did you mean 'inftsmc'"]),
    ("wrong-type", ["run", str(FAULT), "--set", "sim.duration='ten'"], ["fault.toml", "sim.duration", "number"]),
    ("out-of-range", ["run", str(FAULT), "--set", "sim.duration=-1"], ["sim.duration", "valid range", "> 0"]),
    ("gain-out-of-range", ["run", str(FAULT), "--set", "controllers.inftsmc.gamma=2"],
     ["controllers.inftsmc.gamma", "valid range (0.5, 1)"]),
    ("set-unknown-key", ["run", str(FAULT), "--set", "sim.dt=1e-3"], ["sim.dt", "unknown key"]),
    ("set-no-value", ["run", str(FAULT), "--set", "sim.duration"], ["expected key=value"]),
    ("only-unknown", ["run", str(FAULT), "--only", "inftsm"], ["--only inftsm", "did you mean 'inftsmc'"]),
    ("missing-file", ["run", "nope.toml"], ["nope.toml", "no such file"]),
    ("empty-file", ["run", "empty.toml"], ["empty.toml", "empty"]),
    ("validate-bad", ["validate", "unknown_key.toml"], ["sim.durration"]),
    ("missing-arg", ["run"], ["Missing argument"]),
    ("unknown-option", ["run", str(FAULT), "--bogus"], ["No such option"]),
    ("unknown-run", ["show", "20991231-000000-nope-0000"], ["no such run"]),
    ("close-run", ["compare", "@A_TYPO"], ["no such run", "did you mean @A"]),
    ("ambiguous-run", ["show", "20"], ["ambiguous", "2 runs"]),
    ("compare-unknown-only", ["compare", "latest", "--only", "ntsmc"], ["no controller 'ntsmc'"]),
    ("bad-plot-name", ["compare", "latest", "--plot", "e.txt"], ["e.txt", ".png"]),
    ("truncated-log", ["compare", "@A", "--runs-dir", "runs_cut"], ["signals.mcap"]),
    ("corrupt-log", ["compare", "@A", "--runs-dir", "runs_junk"], ["signals.mcap", "corrupt"]),
    ("runs-dir-is-file", ["run", str(FAULT), *SHORT, "--runs-dir", "bad.toml"], ["bad.toml", "not a directory"]),
]


@pytest.mark.parametrize("args, fragments", [c[1:] for c in BAD_CASES], ids=[c[0] for c in BAD_CASES])
def test_bad_input_exits_2_with_one_line(bad_dir: Path, two_runs: tuple[Path, dict, dict], args: list[str],
                                          fragments: list[str], cli: Callable[..., CliResult],
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    # in this process, from bad_dir (as the fixture ``here`` does for tmp_path)
    monkeypatch.chdir(bad_dir)
    for name in ("FTCLAB_RUNS_DIR", "FTCLAB_DEBUG"):
        monkeypatch.delenv(name, raising=False)
    _, a, _ = two_runs
    rid = a["run_id"]

    def sub(x: str) -> str:
        return x.replace("@A_TYPO", rid[:-1] + ("0" if rid[-1] != "0" else "1")).replace("@A", rid)

    args = [sub(x) for x in args]
    fragments = [sub(x) for x in fragments]
    before = {name: snapshot(bad_dir / name) for name in ("runs", "runs_cut", "runs_junk")}
    p = cli(*args)
    assert p.code == 2, p.err
    lines = p.err.strip().splitlines()
    assert len(lines) == 1, p.err
    assert lines[0].startswith("error: ")
    assert "Traceback" not in p.err
    for frag in fragments:
        assert frag in lines[0], lines[0]
    assert p.out == ""
    assert {name: snapshot(bad_dir / name) for name in before} == before
    assert not (bad_dir / "e.txt").exists()


def test_debug_flag_and_internal_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    from ftclab.cli import root as cli
    from ftclab.store import runner

    def boom(*a: object, **k: object) -> None:
        raise RuntimeError("kaput")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(runner, "execute", boom)
    assert cli.main(["run", str(FAULT), *SHORT]) == 1
    err = capsys.readouterr().err
    assert "internal error: RuntimeError: kaput" in err and "Traceback" not in err and "--debug" in err
    assert cli.main(["--debug", "run", str(FAULT), *SHORT]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err
    assert not (tmp_path / "runs").exists()


def test_failure_mid_run_writes_nothing(warm: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from ftclab.cli import root as cli
    from ftclab.sim import session

    calls = []

    def boom(*a: object, **k: object) -> None:
        calls.append(1)
        raise ValueError("metrics exploded")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(session, "result_metrics", boom)
    assert cli.main(["run", str(FAULT), "--set", "sim.duration=0.05", "-q"]) == 1
    assert calls and "metrics exploded" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()  # neither a run nor a leftover temporary directory
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "keep.txt").write_text("x")
    assert cli.main(["run", str(FAULT), "--set", "sim.duration=0.05", "-q"]) == 1
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["keep.txt"]


# ----------------------------------------------------------------------------- compare


def test_compare_two_runs_shows_exactly_the_changed_gain(two_runs: tuple[Path, dict, dict]) -> None:
    d, a, b = two_runs
    p = ftclab("compare", a["run_id"], b["run_id"], "--json", cwd=d)
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    assert data["scenario_diff"] == {"controllers.inftsmc.zeta": [180.0, 90.0]}
    assert [r["id"] for r in data["runs"]] == [a["run_id"], b["run_id"]]
    (group,) = data["groups"]
    rmse = group["metrics"]["rmse"]
    assert rmse["values"][0] == a["metrics"]["inftsmc"]["overall"]["rmse"]
    assert rmse["values"][1] == b["metrics"]["inftsmc"]["overall"]["rmse"]
    assert rmse["diff"][1] == pytest.approx(rmse["values"][1] - rmse["values"][0])

    # A unique prefix of a's id (both runs may start within the same second).
    k = next(i for i, (x, y) in enumerate(zip(a["run_id"], b["run_id"])) if x != y) + 1
    p = ftclab("compare", a["run_id"][: max(k, 18)], "latest", "--plot", "cmp.png", cwd=d)
    assert p.returncode == 0, p.stderr
    text = p.stdout
    assert "controllers.inftsmc.zeta" in text and "scenario keys that differ" in text
    diff_section = text.split("scenario keys that differ")[1]
    keys = [ln.split()[0] for ln in diff_section.splitlines() if ln.strip() and not set(ln.strip()) <= {"─"}]
    assert keys == ["key", "controllers.inftsmc.zeta", "plot"]  # header, the one key, the plot line
    assert (d / "cmp.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_compare_one_run_compares_its_controllers(warm: Path, tmp_path: Path) -> None:
    out = run_json(FAULT, *SHORT, cwd=tmp_path)
    p = ftclab("compare", "latest", "--json", "--plot", "one.png", "--log", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    (group,) = data["groups"]
    assert [c["controller"] for c in group["columns"]] == ["inftsmc", "nftsmc", "ntsmc"]
    assert group["metrics"]["rmse"]["values"] == [out["metrics"][k]["overall"]["rmse"] for k in
                                                  ("inftsmc", "nftsmc", "ntsmc")]
    assert data["scenario_diff"] == {}
    assert (tmp_path / "one.png").stat().st_size > 10_000
    # metrics.json missing: recomputed from the log, same numbers
    run = Path(tmp_path / out["run_dir"])
    (run / "metrics.json").unlink()
    p2 = ftclab("compare", out["run_id"], "--json", cwd=tmp_path)
    assert p2.returncode == 0 and "recomputed" in p2.stderr
    again = json.loads(p2.stdout)["groups"][0]["metrics"]["rmse"]["values"]
    assert again == pytest.approx(group["metrics"]["rmse"]["values"], rel=1e-12)


# ----------------------------------------------------------------------------- concurrency


def test_two_runs_at_once_both_complete(warm: Path, tmp_path: Path) -> None:
    procs = [popen("run", FAULT, "--set", "sim.duration=0.3", "--json", cwd=tmp_path) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    ids = {json.loads(out)["run_id"] for out, _ in outs}
    assert len(ids) == 2
    assert {p.name for p in run_dirs(tmp_path / "runs")} == ids
    assert not list((tmp_path / "runs").glob(".tmp-*"))


@pytest.mark.parametrize("command", [[], ["run"], ["replay"], ["validate"], ["runs"], ["show"], ["compare"],
                                     ["reproduce"], ["sweep"]])
def test_help_shows_no_value_placeholder_after_plain_flags(command: list[str], cli: Callable[..., CliResult],
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """typer's rich help would print ``--json <bool>`` as if the flag took a value."""
    monkeypatch.setenv("COLUMNS", "120")  # read by the console typer makes for each help
    p = cli(*command, "--help")
    assert p.code == 0, p.err
    assert "--help" in p.out and "<bool>" not in p.out
    if command in (["run"], ["runs"], ["compare"]):
        assert "--json" in p.out  # a plain flag is listed, only its placeholder is gone


@pytest.mark.parametrize("args", [["runs", "-n", "abc"], ["runs", "--limit", "1.5"],
                                  ["sweep", "scenarios/sweeps/fault_time.toml", "--workers", "x", "--dry-run"]])
def test_a_bad_whole_number_is_named_in_one_line(args: list[str], here: Path, cli: Callable[..., CliResult]) -> None:
    p = cli(*[str(ROOT / a) if a.endswith(".toml") else a for a in args], "--runs-dir", str(here))
    assert p.code == 2 and p.out == ""
    lines = p.err.strip().splitlines()
    assert len(lines) == 1 and f"{args[-2] if args[-1] == '--dry-run' else args[-1]!r} is not a whole number" in lines[0]


def test_view_and_connect_are_one_option_whose_help_names_what_each_command_streams() -> None:
    """``--view`` / ``--connect URL`` of run, replay and sweep: one definition (cli.common.live_options),
    the part that differs (what is streamed, how) given by each command."""
    import typer.main

    from ftclab.cli.app import app
    from ftclab.cli.root import load_commands
    from ftclab.views.live import VIEWER_PORT

    load_commands()
    group = typer.main.get_command(app)
    streams = {"run": "the run as it simulates", "replay": "the recording",
               "sweep": "each point as it is stored"}
    for name, what in streams.items():
        opts = {p.name: p for p in group.commands[name].params}  # type: ignore[attr-defined]
        view, connect = opts["view"], opts["connect"]
        assert view.is_flag and view.opts == ["--view"] and connect.opts == ["--connect"], name
        assert connect.metavar == "URL" and connect.default is None, name
        # the port a spawned viewer is looked for on: the one live_target uses
        assert view.help.startswith(f"Stream {what} to the Rerun viewer, opened for it (or the one already on "
                                    f"port {VIEWER_PORT})"), view.help
        assert connect.help.startswith(f"Stream {what} to a Rerun viewer or receiver already running at URL, e.g. "
                                       f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"), connect.help
    # the command's own part: replay writes no file when it streams; a sweep streams only full logs
    replay = {p.name: p.help for p in group.commands["replay"].params}  # type: ignore[attr-defined]
    sweep = {p.name: p.help for p in group.commands["sweep"].params}  # type: ignore[attr-defined]
    assert all(h.endswith("instead of writing a file.") for k, h in replay.items() if k in ("view", "connect"))
    assert all(h.endswith("(needs log = full).") for k, h in sweep.items() if k in ("view", "connect"))
