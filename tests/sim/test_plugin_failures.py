"""A plugin that fails, as a user meets it: through the CLI (a real process) or the Python API.

Each failure is one line naming the plugin's file (and its line), exit 2 (130/143 for a signal), and
nothing stored is changed or left behind: no run kept as complete, no half-written directory.
The laws here fail on purpose; the scenarios are short (0.3 s) to keep the processes quick.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import textwrap
import time
from pathlib import Path

import pytest

import ftclab
from ftclab.errors import PluginError
from helpers import ftclab_popen, ftclab_process as _cli, minimal_toml, single_error

ROOT = Path(__file__).resolve().parents[2]

def _scenario(name: str) -> str:
    return minimal_toml(name="failing", sim={"duration": 0.3}, controllers={name: {}})


def _plugin(tmp_path: Path, name: str, body: str, *, params: str = "") -> tuple[Path, Path]:
    """A plugin file defining the law ``name`` with ``body`` (indented as the law's body) and a scenario
    running it alone; the law's lines start at line 5 of the file."""
    plugin = tmp_path / f"{name}.py"
    plugin.write_text("from ftclab import Param, controller\n\n"
                      f"@controller({name!r}{params})\n"
                      f"def {name}(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):\n"
                      + textwrap.indent(textwrap.dedent(body).strip("\n"), "    ") + "\n", encoding="utf-8")
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text(_scenario(name), encoding="utf-8")
    return plugin, scenario


# ----------------------------------------------------------------------------- a law that raises


RAISES = """
for i in range(q.shape[0]):
    u[i] = -10.0 * (q[i] - qr[i])
if t > 0.1:
    raise ValueError("gain schedule ran out")
"""
# line 5 is the first line of the body: the raise is line 8


def test_a_law_that_raises_fails_the_run_once_with_its_message_and_line(tmp_path: Path) -> None:
    # Before: numba printed the exception at every one of the ~8,000 calls after t = 0.1 s and the run
    # was stored "complete", exit 0.
    plugin, scenario = _plugin(tmp_path, "raiser", RAISES)
    p = _cli("run", scenario, "--plugin", plugin, "--runs-dir", tmp_path / "runs", "-q", cwd=tmp_path)
    # the first call after t = 0.1 s: the RK4 stage at t = 0.1 + h/2 (h = 1e-4 s, the default step)
    single_error(p.returncode, p.stderr, str(plugin), "controller 'raiser' (raiser) raised at t = 0.10005 s",
                 "(line 8): ValueError: gain schedule ran out")
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert not (tmp_path / "runs").exists()


def test_a_law_that_raises_in_sampled_mode_fails_through_the_api(tmp_path: Path) -> None:
    # The sampled controller is called at its own instants (1 ms): the first after 0.1 s is t = 0.101 s.
    plugin, scenario = _plugin(tmp_path, "raiser_s", RAISES)
    ftclab.load_plugin(plugin)
    runs = tmp_path / "runs"
    with pytest.raises(PluginError) as info:
        ftclab.run_scenario(scenario, overrides=["sim.mode=sampled"], runs_dir=runs)
    (line,) = info.value.lines()
    assert line == (f"{plugin.resolve()}: controller 'raiser_s' (raiser_s) raised at t = 0.101 s (line 8): "
                    "ValueError: gain schedule ran out")
    assert not runs.exists() or not any(runs.iterdir())


def test_an_index_out_of_bounds_is_caught_before_it_writes_over_the_kernel(tmp_path: Path) -> None:
    # u has n = 2 entries: u[5] wrote, unchecked, into whatever array followed u in memory.
    plugin, scenario = _plugin(tmp_path, "oob", """
        for i in range(q.shape[0]):
            u[i] = 0.0
        u[5] = 1.0
        """)
    p = _cli("run", scenario, "--plugin", plugin, "--runs-dir", tmp_path / "runs", "-q", cwd=tmp_path)
    single_error(p.returncode, p.stderr, str(plugin), "controller 'oob' (oob) raised at t = 0 s (line 7): IndexError",
                 "index 5 is out of bounds for axis 0 with size 2")
    assert not (tmp_path / "runs").exists()


# ----------------------------------------------------------------------------- a law that never returns


STUCK = """
for i in range(q.shape[0]):
    u[i] = -10.0 * (q[i] - qr[i])
if t > 0.15:
    while True:
        pass
"""


def _stuck_run(tmp_path: Path, signals: tuple[signal.Signals, ...], *extra: str) -> tuple[int, str, str, Path]:
    """Start ``ftclab run`` of a law that loops for ever after t = 0.15 s, wait until it is stuck (its first
    0.1 s of signals are streamed to the log), send ``signals`` 1.2 s apart (past the stopper's 1 s grace),
    and return the exit code, stdout, stderr and the runs directory."""
    plugin, scenario = _plugin(tmp_path, "stuck", STUCK)
    runs = tmp_path / "runs"
    proc = ftclab_popen("run", scenario, "--plugin", plugin, "--runs-dir", runs, "-q", *extra, cwd=tmp_path)
    deadline = time.monotonic() + 120  # the law compiles first (a few seconds; more on a loaded machine)
    while time.monotonic() < deadline:
        logs = list(runs.glob(".tmp-*/signals.mcap")) if runs.exists() else []
        if logs and logs[0].stat().st_size > 10_000:  # the first chunk is flushed: the law is looping
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    else:
        proc.kill()
        raise AssertionError("the run never started")
    time.sleep(0.3)
    for i, s in enumerate(signals):
        if i:
            time.sleep(1.2)
        proc.send_signal(s)
    try:
        # The promise is 2 s after the last signal; 15 s leave room for a loaded machine. Before the
        # fix the process never ended (the kernel never returned to poll the flag).
        out, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise AssertionError("a stuck law kept the process alive after the signals") from None
    return proc.returncode, out, err, runs


@pytest.mark.parametrize("signals, code, json_out", [((signal.SIGINT, signal.SIGINT), 130, False),
                                                     ((signal.SIGTERM,), 143, True)], ids=["two-ctrl-c", "sigterm-json"])
def test_a_law_stuck_in_a_call_ends_on_a_second_ctrl_c_and_keeps_the_run_interrupted(
        tmp_path: Path, signals: tuple[signal.Signals, ...], code: int, json_out: bool) -> None:
    rc, out, err, runs = _stuck_run(tmp_path, signals, *(["--json"] if json_out else []))
    assert rc == code, err
    name = signals[0].name
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"{name}: the law of stuck did not return from a call"), repr(err)
    assert "Traceback" not in err
    (run_dir,) = list(runs.iterdir())  # one run, finalised (no .tmp- left)
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["status"] == "interrupted"
    assert manifest["interrupted_by"] == f"{name} (the law of stuck did not return from a call)"
    assert manifest["controllers"]["stuck"]["status"] == "interrupted"
    # what was streamed is kept and reads back whole: the first chunk, 0.1 s at the 1 ms log period
    run = ftclab.open_run(run_dir)
    t = run.signals("stuck")["t"]
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.099) and t[-1] == manifest["controllers"]["stuck"]["t_stop"]
    assert json.loads((run_dir / "metrics.json").read_text())["stuck"]["status"] == "interrupted"
    if json_out:  # --json still reports the run it kept
        got = json.loads(out)
        assert (got["run_id"], got["status"]) == (run_dir.name, "interrupted")
    else:
        assert out == ""


LOOPING = """
from ftclab import Param, controller


@controller("looping", params={"k": Param(15.0, gt=0.0)})
def looping(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
    for i in range(q.shape[0]):
        u[i] = -p.k * (q[i] - qr[i])
    if t > 0.15 and p.k > 11.0:
        while True:
            pass
"""
# the same law with its loop mended: what a user resumes with
MENDED = LOOPING.replace("    if t > 0.15 and p.k > 11.0:\n        while True:\n            pass\n", "")


def _ready(cmd: str, tmp: Path) -> bool:
    """Whether the command's work is under way: a tune has asked a trial (its journal holds one), a run of
    reproduce or a sweep's point has flushed its first 0.1 s of signals (the law is looping)."""
    if cmd.startswith("tune"):
        found = list(tmp.glob("runs/tunes/*/study.journal"))
        return bool(found) and b'"trial_id"' in found[0].read_bytes()
    return any(p.stat().st_size > 10_000 for p in tmp.glob("runs/**/.tmp-*/signals.mcap"))


def test_every_command_that_simulates_ends_a_law_stuck_in_a_call_on_a_second_ctrl_c(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``sweep``, ``tune`` (in this process and on workers) and ``reproduce``, each a real process started
    at once, Ctrl-C twice to its process group (1.2 s apart: past the 1 s grace). Before, ``tune`` and
    ``reproduce`` never ended (the law never returns to poll the flag); ``sweep`` did (its main process only
    waits for its workers)."""
    from ftclab.cli import main
    from helpers import cli_subprocess

    plugin = tmp_path / "looping.py"
    plugin.write_text(LOOPING, encoding="utf-8")
    scenario = minimal_toml(name="looping", sim={"duration": 0.3}, controllers={"looping": {}})
    tune = ('[tune]\nname = "loop"\nbase = "../s.toml"\ncontroller = "looping"\nobjectives = ["rmse:min"]\n'
            'trials = 2\nseed = 1\nsampler = "random"\n[space]\n"controllers.looping.k" = { uniform = [12.0, 20.0] }\n')
    # in this process: trial 0 the base's k = 6, which finishes; the later trials draw k from [5, 20] until
    # one above 11 gets stuck (a few trials of ~10 ms each), so --json has finished trials to count
    tune1 = (tune.replace('"../s.toml"', '"../s1.toml"').replace("trials = 2", "trials = 50\nstart_from_base = true")
             .replace("[12.0, 20.0]", "[5.0, 20.0]"))
    sweep = '[sweep]\nname = "loop"\nbase = "../s.toml"\nlog = "full"\n[grid]\n"controllers.looping.k" = [15.0, 20.0]\n'
    commands = {"tune1": ["tune", "t1.toml", "--workers", "1", "--json"], "tune2": ["tune", "t.toml", "--workers", "2"],
                "reproduce": ["reproduce", "--scenarios", "../sc", "--job", "normal", "--part", "paper", "--out", "rep"],
                "sweep": ["sweep", "w.toml", "--workers", "1"]}
    (tmp_path / "s.toml").write_text(scenario, encoding="utf-8")
    (tmp_path / "s1.toml").write_text(minimal_toml(name="looping", sim={"duration": 0.3},
                                                   controllers={"looping": {"k": 6.0}}), encoding="utf-8")
    (tmp_path / "sc").mkdir()
    for stem in ("normal", "fault", "tloe"):  # reproduce's scenarios: the paper's three, here the looping one
        (tmp_path / "sc" / f"{stem}.toml").write_text(scenario, encoding="utf-8")
    exe, env = cli_subprocess(tmp_path)
    procs = {}
    for key, args in commands.items():
        d = tmp_path / key
        d.mkdir()
        (d / "t.toml").write_text(tune, encoding="utf-8")
        (d / "t1.toml").write_text(tune1, encoding="utf-8")
        (d / "w.toml").write_text(sweep, encoding="utf-8")
        procs[key] = subprocess.Popen([*exe, *args, "--plugin", str(plugin), "--runs-dir", "runs"], cwd=d, env=env,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 180  # the law compiles in every process first (more on a loaded machine)
    waiting = set(procs)
    try:
        while waiting and time.monotonic() < deadline:
            for key in sorted(waiting):
                assert procs[key].poll() is None, (key, procs[key].communicate())
                if _ready(key, tmp_path / key):
                    waiting.discard(key)
            time.sleep(0.05)
        assert not waiting, f"never under way: {waiting}"
        time.sleep(0.3)  # into the loop
        for _ in range(2):
            for proc in procs.values():
                os.killpg(proc.pid, signal.SIGINT)
            time.sleep(1.2)
        got = {}
        for key, proc in procs.items():
            try:
                got[key] = (proc.wait(timeout=15), *proc.communicate())  # the promise: 2 s after the signal
            except subprocess.TimeoutExpired:
                raise AssertionError(f"{key}: a stuck law kept the process alive after two Ctrl-C") from None
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.communicate()
    for key, (rc, out, err) in got.items():
        assert rc == 130 and "Traceback" not in err, (key, err)
    # reproduce keeps its run as ftclab run does: interrupted, the streamed signals kept
    last = got["reproduce"][2].strip().splitlines()[-1]
    assert last.startswith("SIGINT: the law of looping did not return from a call"), last
    (run_dir,) = (tmp_path / "reproduce" / "runs").iterdir()
    assert json.loads((run_dir / "manifest.json").read_text())["status"] == "interrupted"
    # the sweep ended its worker and kept a campaign to resume, with no point done
    (cdir,) = (tmp_path / "sweep" / "runs").iterdir()
    assert json.loads((cdir / "campaign.json").read_text())["status"] == "interrupted"
    # the tune in this process ends at once, its journal as a kill would leave it; on workers the
    # trials are told interrupted and the outputs written
    assert got["tune1"][2].strip().splitlines()[-1].startswith("SIGINT: a trial did not return from a call"), got["tune1"][2]
    # --json counts the trials its journal holds as done (read back here with Optuna's own reader): at
    # least the base's k = 6, none of them the stuck one
    import optuna

    (journal,) = (tmp_path / "tune1" / "runs" / "tunes").glob("*/study.journal")
    study = optuna.load_study(study_name="tune", storage=optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(journal))))
    complete = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    assert json.loads(got["tune1"][1])["trials"] == len(complete) >= 1, got["tune1"][1]
    assert all(t.params["controllers.looping.k"] <= 11.0 for t in complete)
    assert "interrupted: 0/2 trials" in got["tune2"][1], got["tune2"][1]
    # both resume (the law mended) to the trials asked, each counted once: nothing written was corrupted
    plugin.write_text(MENDED, encoding="utf-8")
    for key, file, n in (("tune1", "t1.toml", 50), ("tune2", "t.toml", 2)):
        (tdir,) = (tmp_path / key / "runs" / "tunes").iterdir()
        capsys.readouterr()
        code = main(["tune", str(tmp_path / key / file), "--plugin", str(plugin), "--runs-dir",
                     str(tmp_path / key / "runs"), "--resume", tdir.name, "--json", "-q"])
        res = json.loads(capsys.readouterr().out)
        assert code == 0 and res["status"] == "complete" and res["trials"] == n, (key, res)
        states = [r.split(",")[1] for r in (tdir / "trials.csv").read_text().splitlines()[1:]]
        assert states.count("COMPLETE") == n and set(states) <= {"COMPLETE", "FAIL"}, (key, states)


# ----------------------------------------------------------------------------- a plugin's run, later


def _files(run_dir: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file()}


def test_a_plugin_run_replays_without_the_plugin(tmp_path: Path) -> None:
    # Before: replay validated the stored scenario's controllers, and a plugin's type is unknown to a
    # process that has not loaded it: "unknown controller", exit 2, for every plugin run.
    plugin = tmp_path / "ismc_copy.py"
    plugin.write_text((ROOT / "examples" / "ismc.py").read_text().replace('"ismc"', '"ismc_gone"'), encoding="utf-8")
    scenario = tmp_path / "s.toml"
    scenario.write_text((ROOT / "examples" / "ismc.toml").read_text().replace("[controllers.ismc]",
                                                                               "[controllers.ismc_gone]"))
    ftclab.load_plugin(plugin)
    runs = tmp_path / "runs"
    run = ftclab.run_scenario(scenario, overrides=["sim.duration=0.2"], runs_dir=runs)
    plugin.unlink()  # the replaying process has neither the file nor the law
    before = _files(run.path)
    p = _cli("replay", run.id, "--runs-dir", runs, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    after = _files(run.path)
    assert after.pop("replay.rrd")[:4] == b"RRF2"  # a Rerun recording (its file magic)
    assert after == before  # nothing else written or changed


def test_a_user_urdf_is_kept_with_the_run_so_an_edit_does_not_break_rerun_verify(tmp_path: Path) -> None:
    # Before: the run named the user's URDF by path only; after the file was edited, rerun --verify
    # simulated the edited arm: "differs", exit 1.
    pytest.importorskip("pinocchio", reason="a urdf plant needs Pinocchio (ftclab[robots])")
    urdf = tmp_path / "tilted_arm.urdf"
    urdf.write_bytes((ROOT / "tests" / "data" / "tilted_arm.urdf").read_bytes())
    original_text = urdf.read_bytes()
    scenario = tmp_path / "u.toml"
    # the tilted arm has 7 moving joints (its finger is locked): the Panda's kernel and computed_torque
    seven = str([0.1] * 7)
    scenario.write_text(f'name = "tilted"\n[sim]\nduration = 0.1\n[plant]\nmodel = "urdf"\nurdf = "tilted_arm.urdf"\n'
                        f'[reference]\nkind = "sinusoid"\noffset = {seven}\namplitude = {seven}\nomega = {seven}\n'
                        f'phase = {seven}\n[controllers.computed_torque]\n', encoding="utf-8")
    runs = tmp_path / "runs"
    run = ftclab.run_scenario(scenario, runs_dir=runs)
    manifest = json.loads((run.path / "manifest.json").read_text())
    (entry,) = manifest["urdf"]
    assert (run.path / entry["file"]).read_bytes() == original_text
    assert entry["source"] == str(urdf.resolve()) and entry["meshes"] == []  # the test arm has no meshes
    # a heavier first link: the arm the scenario names is no longer the one simulated
    urdf.write_bytes(original_text.replace(b'<mass value="2.5"/>', b'<mass value="2.9"/>', 1))
    assert urdf.read_bytes() != original_text
    before = _files(run.path)
    p = _cli("rerun", run.id, "--verify", "--runs-dir", runs, "-q", cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "reproduced exactly" in p.stdout
    assert _files(run.path) == before  # the original is left as it was
    # the stored copy is checked: an edited copy is refused, one line naming it, exit 2
    (run.path / entry["file"]).write_bytes(urdf.read_bytes())
    p = _cli("rerun", run.id, "--runs-dir", runs, "-q", cwd=tmp_path)
    single_error(p.returncode, p.stderr, str(run.path / entry["file"]), "does not match the manifest's sha256",
                 "the URDF copy was edited after the run")


# ----------------------------------------------------------------------------- the same class of defects


CALLBACKS = {
    # the functions a law declares run in Python when a run is built: before, their exceptions were
    # "internal error ... (this is a bug in ftclab)", exit 1
    "initial_state": ("def start(n, params):\n    return [1.0 / 0.0] * n\n",
                      'state_size="n", initial_state=start', "its initial_state raised (line 4): ZeroDivisionError"),
    "constants": ("def consts(params):\n    raise RuntimeError('no constants today')\n",
                  'params={"k": Param(1.0)}, constants=consts',
                  "its constants raised (line 4): RuntimeError: no constants today"),
    "state_bounds": ("def bounds(n, params):\n    return params['missing'], [1.0] * n\n",
                     'state_size="n", state_bounds=bounds', "its state_bounds raised (line 4): KeyError: 'missing'"),
}


@pytest.mark.parametrize("case", sorted(CALLBACKS))
def test_a_declared_function_that_raises_is_one_line_naming_its_line(tmp_path: Path, case: str) -> None:
    helper, kwargs, part = CALLBACKS[case]
    name = f"cb_{case}"
    plugin = tmp_path / f"{name}.py"
    plugin.write_text(f"from ftclab import Param, controller\n\n{helper}\n\n@controller({name!r}, {kwargs})\n"
                      f"def {name}(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):\n    u[0] = 0.0\n", encoding="utf-8")
    scenario = tmp_path / f"{name}.toml"
    scenario.write_text(_scenario(name), encoding="utf-8")
    ftclab.load_plugin(plugin)
    runs = tmp_path / "runs"
    with pytest.raises(PluginError) as info:
        ftclab.run_scenario(scenario, runs_dir=runs)
    (line,) = info.value.lines()
    assert line.startswith(f"{plugin.resolve()}: controller {name!r} ({name}): ") and part in line, line
    assert not runs.exists() or not any(runs.iterdir())


def test_a_law_that_writes_into_its_inputs_does_not_compile(tmp_path: Path) -> None:
    # M and h are the plant's own arrays when the controllers' model is exact: halving M[i, i] at every
    # call halved the simulated arm's inertia, and the run was stored "complete".
    plugin, scenario = _plugin(tmp_path, "writes_m", """
        for i in range(q.shape[0]):
            M[i, i] = 0.5 * M[i, i]
            u[i] = h[i] - 10.0 * (q[i] - qr[i])
        """)
    ftclab.load_plugin(plugin)
    runs = tmp_path / "runs"
    with pytest.raises(PluginError) as info:
        ftclab.run_scenario(scenario, runs_dir=runs)
    (line,) = info.value.lines()
    assert line == (f"{plugin.resolve()}: controller 'writes_m' (writes_m) writes into one of its inputs (line 6); "
                    "they are read-only (q, qd, qr, qdr, qddr, M, h, z: the kernel's own arrays, and the gains p): "
                    "keep scratch values in work rows (work=rows)")
    assert not runs.exists() or not any(runs.iterdir())


def test_what_a_law_prints_does_not_break_json_output(tmp_path: Path) -> None:
    # numba's print writes to sys.stdout: before, these lines came ahead of `ftclab run --json`'s JSON.
    plugin, scenario = _plugin(tmp_path, "chatty_law", """
        for i in range(q.shape[0]):
            u[i] = -10.0 * (q[i] - qr[i])
        if t == 0.0:
            print("law starts")
        """)
    p = _cli("run", scenario, "--plugin", plugin, "--runs-dir", tmp_path / "runs", "--json", "-q", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["status"] == "complete"
    # t = 0 is the first RK4 stage of step 0 only (in continuous mode the law runs at every stage)
    assert p.stderr.count("law starts") == 1
