"""ftclab tune (docs/tune.md): gain tuning with Optuna, checked against cases whose answer is known.

The law of these tests is a plugin written here: computed torque minus a constant offset c per
joint. On an exact model with the arm starting at a setpoint and a constant bias torque b on joint
1, the command cancels the bias exactly when c1 = b: the arm then never moves (RMSE 0), and any
other c1 leaves a steady error. So the tuned optimum is known exactly, independently of Optuna.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from ftclab.cli import main
from helpers import cli_subprocess, minimal_toml, single_error

PLUGIN = '''
from ftclab import Param, controller


@controller("offset_ct", params={
    "kp": Param(100.0, unit="1/s^2", doc="proportional gain", gt=0.0),
    "kd": Param(20.0, unit="1/s", doc="derivative gain", gt=0.0),
    "c": Param(0.0, unit="N m", doc="torque offset subtracted from the command", per_joint=True),
}, doc="Computed torque minus a constant offset per joint (a test law).")
def offset_ct(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
    n = q.shape[0]
    for i in range(n):
        acc = h[i] - p.c[i]
        for j in range(n):
            acc += M[i, j] * (qddr[j] - p.kd * (qd[j] - qdr[j]) - p.kp * (q[j] - qr[j]))
        u[i] = acc
'''

BIAS = 1.5  # N m on joint 1: a multiple of the 0.25 step below, so the grid holds the exact answer

# The arm held at a setpoint it starts at, a bias torque from t = 0; 0.5 s is enough for an
# uncancelled bias to show (the error grows from 0 at once).
BASE = f'''
name = "bias"
[sim]
duration = 0.5
[plant]
model = "two_link_tool"
q0 = [0.3, 0.4]
[reference]
kind = "setpoint"
position = [0.3, 0.4]
[[faults]]
joint = 1
kind = "bias"
torque = {BIAS}
start = 0.0
[controllers.oc]
type = "offset_ct"
[controllers.pd]
type = "computed_torque"
'''

# The paper's sinusoid from rest away from it: every metric is non-trivial (for exact comparisons).
TRACK = minimal_toml(name="track", sim={"duration": 0.3},
                     faults=[{"joint": 1, "kind": "bias", "torque": 1.5, "start": 0.1}],
                     controllers={"oc": {"type": "offset_ct"}})


@pytest.fixture(scope="module")
def plugin(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One plugin file for the module: a law's name is registered once per process."""
    p = tmp_path_factory.mktemp("plugin") / "offset_ct.py"
    p.write_text(PLUGIN)
    return p


def _tune_file(tmp_path: Path, body: str, base: str = BASE, name: str = "t.toml") -> Path:
    (tmp_path / "base.toml").write_text(base)
    f = tmp_path / name
    f.write_text(body)
    return f


def _tune(capsys: pytest.CaptureFixture[str], f: Path, plugin: Path, runs: Path, *args: str) -> tuple[int, dict]:
    code = main(["tune", str(f), "--plugin", str(plugin), "--runs-dir", str(runs), "--json", *args])
    out, err = capsys.readouterr()
    assert code == 0, err
    return code, json.loads(out)


def _csv(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


OPTIMUM = '''
[tune]
name = "offset"
base = "base.toml"
controller = "oc"
objectives = ["rmse:min"]
trials = 30
seed = 3
[space]
"controllers.oc.c[1]" = { uniform = [0.0, 4.0], step = 0.25 }
'''
STEPPED_OFFSET = '"controllers.oc.c[1]" = { uniform = [0.0, 4.0], step = 0.25 }'
#: OPTIMUM's space with a continuous offset and the gain too: two keys, for TPE's model-based proposals.
OFFSET_AND_GAIN = ('"controllers.oc.c[1]" = { uniform = [0.0, 4.0] }\n'
                   '"controllers.oc.kp" = { log_uniform = [20.0, 400.0] }')


def test_the_offset_that_cancels_the_bias_is_found(tmp_path: Path, plugin: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    # 30 TPE trials over the 17 values of [0, 4] by 0.25: the sampler's resolution is the step, and
    # the exact value lies on it; joint 1 ([1], counted from 1) is the biased one
    f = _tune_file(tmp_path, OPTIMUM)
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")
    (best,) = res["best"]
    assert best["params"]["controllers.oc.c[1]"] == BIAS
    # the bias cancelled exactly: the arm does not move (every other offset leaves an error)
    assert best["values"]["rmse"] < 1e-12  # float rounding of h - c + b only
    rows = _csv(Path(res["dir"]) / "trials.csv")
    others = [float(r["values.rmse"]) for r in rows if float(r["params.controllers.oc.c[1]"]) != BIAS]
    assert others and min(others) > 1e-6  # 0.25 N m off already moves the arm by far more
    # best.toml holds the tuned controller only, with joint 2's offset left at the base value
    text = (Path(res["dir"]) / "best.toml").read_text()
    assert "[controllers.oc]" in text and "[controllers.pd]" not in text
    assert "c = [\n    1.5,\n    0.0,\n]" in text


def test_start_from_base_makes_the_base_gains_the_first_trial(tmp_path: Path, plugin: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    # trial 0 is the base's own gains (c = 0 on joint 1, kp = 100: the plugin's defaults), so its value is
    # that of the base scenario run as it is, and the tune's best is never worse than it
    body = OPTIMUM.replace("trials = 30", "trials = 4\nstart_from_base = true").replace(STEPPED_OFFSET, OFFSET_AND_GAIN)
    f = _tune_file(tmp_path, body)
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")
    rows = _csv(Path(res["dir"]) / "trials.csv")
    assert rows[0]["params.controllers.oc.c[1]"] == "0.0" and rows[0]["params.controllers.oc.kp"] == "100.0"
    code = main(["run", str(tmp_path / "base.toml"), "--plugin", str(plugin), "--runs-dir", str(tmp_path / "runs"),
                 "--only", "oc", "--json", "-q"])
    out, err = capsys.readouterr()
    assert code == 0, err
    base_rmse = json.loads(out)["metrics"]["oc"]["overall"]["rmse"]
    assert float(rows[0]["values.rmse"]) == base_rmse  # the same simulation, the same float
    assert res["best"][0]["values"]["rmse"] <= base_rmse


def test_best_toml_reproduces_the_objective_exactly(tmp_path: Path, plugin: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    # random sampling of two gains on a tracking task: the best value is an ordinary float
    body = '''
[tune]
name = "repro"
base = "base.toml"
controller = "oc"
objectives = ["rmse_late:min"]
constraints = ["peak_u <= 1e6"]
trials = 4
seed = 2
sampler = "random"
[space]
"controllers.oc.kp" = { log_uniform = [10.0, 400.0] }
"controllers.oc.c[1]" = { uniform = [0.0, 3.0] }
'''
    f = _tune_file(tmp_path, body, base=TRACK)
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")
    (best,) = res["best"]
    value = best["values"]["rmse_late"]
    assert 0 < value < 1  # rad: a real tracking error
    code = main(["run", str(Path(res["dir"]) / "best.toml"), "--runs-dir", str(tmp_path / "runs2"), "--json",
                 "--plugin", str(plugin)])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert json.loads(out)["metrics"]["oc"]["overall"]["rmse_late"] == value  # the same float
    # the stored run the tune made of it says the same
    from ftclab import open_run

    run = open_run(best["run"], runs_dir=tmp_path / "runs")
    assert run.metrics["oc"]["overall"]["rmse_late"] == value


PARETO = '''
[tune]
name = "front"
base = "base.toml"
controller = "oc"
objectives = ["rmse:min", "peak_u:min"]
constraints = ["peak_u <= 600"]
trials = 14
seed = 5
sampler = "random"
[space]
"controllers.oc.kp" = { log_uniform = [5.0, 2000.0] }
"controllers.oc.kd" = { uniform = [2.0, 80.0] }
'''


def test_every_reported_point_is_feasible_and_non_dominated(tmp_path: Path, plugin: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    # stiffer gains track better and ask for more torque (the start 0.33 rad off): a real trade-off; peak_u <= 600 N m rules
    # some trials out (the gain range spans 400x)
    f = _tune_file(tmp_path, PARETO, base=TRACK)
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")
    rows = [r for r in _csv(Path(res["dir"]) / "trials.csv") if r["state"] == "COMPLETE"]
    feas = [r for r in rows if r["feasible"] == "true"]
    assert 0 < len(feas) < len(rows)  # the constraint bites both ways, or the test says nothing
    for r in rows:  # feasible exactly when the constraint holds (checked from the values themselves)
        assert (r["feasible"] == "true") == (float(r["values.peak_u"]) <= 600)
    pts = {int(r["number"]): (float(r["values.rmse"]), float(r["values.peak_u"])) for r in feas}

    def dominated(v: tuple[float, float]) -> bool:
        return any(w[0] <= v[0] and w[1] <= v[1] and w != v for w in pts.values())

    reported = {b["number"] for b in res["best"]}
    assert reported and reported <= set(pts)
    assert all(not dominated(pts[n]) for n in reported)
    # and nothing non-dominated is missing (up to equal value vectors)
    assert {pts[n] for n in pts if not dominated(pts[n])} == {pts[n] for n in reported}
    for n in reported:
        assert (Path(res["dir"]) / "pareto" / f"{n}.toml").is_file()
        assert res["best"][0]["run"]
    assert (Path(res["dir"]) / "pareto.png").is_file()
    assert "## Pareto front" in (Path(res["dir"]) / "report.md").read_text()


GOOD_HEAD = '''[tune]
name = "bad"
base = "base.toml"
controller = "oc"
objectives = ["rmse:min"]
trials = 3
'''
GOOD_SPACE = '''[space]
"controllers.oc.kp" = { uniform = [10.0, 100.0] }
'''


@pytest.mark.parametrize("body, field, words", [
    (GOOD_HEAD + "colour = 1\n" + GOOD_SPACE, "tune", "unknown key 'colour'"),
    (GOOD_HEAD + '[space]\n"controllers.oc.kp" = { uniform = [10.0, 10.0] }\n', 'space."controllers.oc.kp".uniform',
     "empty"),
    (GOOD_HEAD + '[space]\n"controllers.oc.kp" = { uniform = [100.0, 10.0] }\n', 'space."controllers.oc.kp".uniform',
     "reversed"),
    (GOOD_HEAD + '[space]\n"controllers.oc.kp" = { log_uniform = [0.0, 10.0] }\n',
     'space."controllers.oc.kp".log_uniform', "low > 0"),
    (GOOD_HEAD + '[space]\n"controllers.oc.kp" = { uniform = [-1.0, 10.0] }\n', 'space."controllers.oc.kp"',
     "outside kp's valid range (0, inf)"),
    (GOOD_HEAD + '[space]\n"controllers.oc.kq" = { uniform = [1.0, 10.0] }\n', 'space."controllers.oc.kq"',
     "no gain 'kq'"),
    (GOOD_HEAD + '[space]\n"controllers.oc.kp[1]" = { uniform = [1.0, 10.0] }\n', 'space."controllers.oc.kp[1]"',
     "not per joint"),
    (GOOD_HEAD + '[space]\n"controllers.oc.c[3]" = { uniform = [1.0, 10.0] }\n', 'space."controllers.oc.c[3]"',
     "2 joints"),
    (GOOD_HEAD + '[space]\n"plant.m9" = { uniform = [1.0, 10.0] }\n', 'space."plant.m9"', "no such field"),
    (GOOD_HEAD + '[space]\n"plant.m1" = { uniform = [-1.0, 10.0] }\n', 'space."plant.m1"', "at -1"),
    (GOOD_HEAD + '[space]\n"controllers.oc.kp" = { normal = [1.0, 10.0] }\n', 'space."controllers.oc.kp"',
     "unknown key 'normal'"),
    (GOOD_HEAD + "[space]\n", "space", "tunes nothing"),
    (GOOD_HEAD.replace('"rmse:min"', '"rmsx:min"') + GOOD_SPACE, "tune.objectives.0", "unknown metric 'rmsx'"),
    (GOOD_HEAD.replace('"rmse:min"', '"rmse:least"') + GOOD_SPACE, "tune.objectives.0", "unknown direction"),
    (GOOD_HEAD.replace('controller = "oc"', 'controller = "ocx"') + GOOD_SPACE, "tune.controller",
     "no controller 'ocx'"),
    (GOOD_HEAD + 'constraints = ["peak_u < = 3"]\n' + GOOD_SPACE, "tune.constraints.0", "a constraint is"),
    (GOOD_HEAD + 'constraints = ["peak_u <= lots"]\n' + GOOD_SPACE, "tune.constraints.0", "not a number"),
    (GOOD_HEAD + 'sampler = "annealing"\n' + GOOD_SPACE, "tune.sampler", "annealing"),
    (GOOD_HEAD + 'sampler = "grid"\n' + GOOD_SPACE, "tune.sampler", "continuous"),
    (GOOD_HEAD.replace('"rmse:min"', '"rmse:min", "peak_u:min"') + 'sampler = "cmaes"\n' + GOOD_SPACE, "tune.sampler",
     "one objective"),
    (GOOD_HEAD.replace('"rmse:min"', '"rmse:min", "rmse:max"') + GOOD_SPACE, "tune.objectives.1", "already"),
    (GOOD_HEAD + GOOD_SPACE + '[cases]\nvariants = [{ "plant.m1" = -2.0 }]\n', 'cases.variants.0', "m1"),
    (GOOD_HEAD + GOOD_SPACE + '[cases]\naggregate = "median"\nvariants = [{}]\n', "cases.aggregate", "median"),
    # kp's default, 100 1/s^2, lies outside [10, 50]
    (GOOD_HEAD + 'start_from_base = true\n[space]\n"controllers.oc.kp" = { uniform = [10.0, 50.0] }\n',
     'space."controllers.oc.kp"', "start_from_base: the base's value 100.0 is outside [10, 50]"),
])
def test_a_bad_tuning_file_is_one_line_exit_2_and_creates_nothing(tmp_path: Path, plugin: Path, body: str, field: str,
                                                                  words: str,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    f = _tune_file(tmp_path, body)
    runs = tmp_path / "runs"
    code = main(["tune", str(f), "--plugin", str(plugin), "--runs-dir", str(runs)])
    _, err = capsys.readouterr()
    single_error(code, err, str(f), field, words)
    assert not runs.exists()


def test_a_base_that_does_not_validate_names_the_base(tmp_path: Path, plugin: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    f = _tune_file(tmp_path, GOOD_HEAD + GOOD_SPACE, base=BASE.replace("duration = 0.5", "duration = -1"))
    runs = tmp_path / "runs"
    code = main(["tune", str(f), "--plugin", str(plugin), "--runs-dir", str(runs)])
    _, err = capsys.readouterr()
    single_error(code, err, str(tmp_path / "base.toml"), "sim.duration", "the base scenario does not validate")
    assert not runs.exists()


def _without_wall_time(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in _csv(path)]


def test_two_workers_give_the_same_trials_twice(tmp_path: Path, plugin: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    # TPE's first 10 trials are its random start-up: 12 trials reach its model-based proposals
    body = OPTIMUM.replace("trials = 30", "trials = 12").replace(STEPPED_OFFSET, OFFSET_AND_GAIN)
    f = _tune_file(tmp_path, body)
    _, a = _tune(capsys, f, plugin, tmp_path / "runs_a", "--workers", "2")
    _, b = _tune(capsys, f, plugin, tmp_path / "runs_b", "--workers", "2")
    ta, tb = _without_wall_time(Path(a["dir"]) / "trials.csv"), _without_wall_time(Path(b["dir"]) / "trials.csv")
    assert len(ta) == 12 and ta == tb
    assert [(x["number"], x["params"], x["values"]) for x in a["best"]] == \
        [(x["number"], x["params"], x["values"]) for x in b["best"]]


def test_a_dask_cluster_gives_the_trials_of_as_many_local_workers(tmp_path: Path, plugin: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    # --scheduler asks a batch of the cluster's threads (2 here) and tells it in trial order: the
    # trials are those of --workers 2 on local processes, whichever cluster worker ran which
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed")
    body = OPTIMUM.replace("trials = 30", "trials = 12").replace(STEPPED_OFFSET, OFFSET_AND_GAIN)
    f = _tune_file(tmp_path, body)
    _, local = _tune(capsys, f, plugin, tmp_path / "runs_local", "--workers", "2")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        _, dask = _tune(capsys, f, plugin, tmp_path / "runs_dask", "--scheduler", cluster.scheduler_address)
    tl, td = _without_wall_time(Path(local["dir"]) / "trials.csv"), _without_wall_time(Path(dask["dir"]) / "trials.csv")
    assert len(td) == 12 and tl == td  # every parameter and metric bit for bit (repr of the floats)
    assert [(x["number"], x["params"], x["values"]) for x in local["best"]] == \
        [(x["number"], x["params"], x["values"]) for x in dask["best"]]


def test_a_bad_scheduler_is_one_line_and_creates_nothing(tmp_path: Path, plugin: Path,
                                                         capsys: pytest.CaptureFixture[str],
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("distributed", reason="dask[distributed] is not installed")
    monkeypatch.setenv("FTCLAB_SCHEDULER_TIMEOUT", "1")  # s: nothing listens on the address below
    f = _tune_file(tmp_path, OPTIMUM)
    # port 9 (discard) on loopback: nothing of ours listens there
    code = main(["tune", str(f), "--plugin", str(plugin), "--runs-dir", str(tmp_path / "runs"),
                 "--scheduler", "tcp://127.0.0.1:9"])
    _, err = capsys.readouterr()
    assert code == 2 and "--scheduler tcp://127.0.0.1:9" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "runs" / "tunes").exists()


CMAES = '''
[tune]
name = "cmaes"
base = "base.toml"
controller = "oc"
objectives = ["rmse:min"]
trials = 40
seed = 2
sampler = "cmaes"
[space]
"controllers.oc.c[1]" = { uniform = [0.0, 4.0] }
'''


def test_cmaes_converges_on_the_offset_that_cancels_the_bias(tmp_path: Path, plugin: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    # A continuous range: no trial hits 1.5 N m exactly, but the error grows with |c1 - b| (the
    # uncancelled torque), so a converging CMA-ES ends near it, far closer than a random draw of
    # [0, 4] is on average (1 N m)
    pytest.importorskip("cmaes", reason="the cmaes package is not installed (pip install 'ftclab[tune]')")
    f = _tune_file(tmp_path, CMAES)
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")
    (best,) = res["best"]
    assert abs(best["params"]["controllers.oc.c[1]"] - BIAS) < 0.05  # N m: 1/80 of the range
    rows = _csv(Path(res["dir"]) / "trials.csv")
    assert len(rows) == 40 and all(r["state"] == "COMPLETE" for r in rows)
    # CMA-ES narrows its search: the last ten trials lie closer to the bias than the first ten
    spread = [sum(abs(float(r["params.controllers.oc.c[1]"]) - BIAS) for r in part) / 10
              for part in (rows[:10], rows[-10:])]
    assert spread[1] < spread[0] / 2


def test_resume_after_kill_9_finishes_the_trials_once_each(tmp_path: Path, plugin: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    import optuna

    from ftclab.studies.tune.study import JOURNAL, STUDY_NAME

    body = OPTIMUM.replace("trials = 30", "trials = 10").replace('sampler = "auto"', "")
    # 10 s simulated: a trial takes a few tenths of a second, so the kill lands during one mostly
    f = _tune_file(tmp_path, body, base=BASE.replace("duration = 0.5", "duration = 10.0"))
    runs = tmp_path / "runs"
    cmd, env = cli_subprocess(tmp_path)
    proc = subprocess.Popen([*cmd, "tune", str(f), "--plugin", str(plugin), "--runs-dir", str(runs)], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 120  # s: the law's first compilation in a fresh process included
    finished = 0
    journal = None
    while time.monotonic() < deadline and finished < 3 and proc.poll() is None:
        found = list(runs.glob(f"tunes/*/{JOURNAL}")) if runs.exists() else []
        if found:
            journal = found[0]
            try:
                st = optuna.load_study(study_name=STUDY_NAME, storage=optuna.storages.JournalStorage(
                    optuna.storages.journal.JournalFileBackend(str(journal))))
            except KeyError:  # the journal is there but its study's first record not yet
                st = None
            finished = sum(1 for t in st.get_trials(deepcopy=False) if t.state.is_finished()) if st else 0
        time.sleep(0.02)
    assert proc.poll() is None and journal is not None and finished >= 3, proc.communicate(timeout=30)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    tune_id = journal.parent.name
    assert not (journal.parent / "trials.csv").exists()  # killed: nothing was written at the end

    _, res = _tune(capsys, f, plugin, runs, "--resume", tune_id)
    assert res["id"] == tune_id and res["trials"] == 10
    rows = _csv(journal.parent / "trials.csv")
    numbers = [int(r["number"]) for r in rows]
    assert len(numbers) == len(set(numbers))
    assert sum(r["state"] == "COMPLETE" for r in rows) == 10  # as requested: each trial counted once
    # a trial the kill cut short is FAIL and marked interrupted, not counted, and its values redone
    for r in rows:
        if r["state"] == "FAIL":
            assert r["error"] == "interrupted"
            again = [s for s in rows if s["state"] == "COMPLETE"
                     and s["params.controllers.oc.c[1]"] == r["params.controllers.oc.c[1]"]]
            assert again


def test_a_diverged_run_never_looks_better(tmp_path: Path, plugin: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # maximising the error (an objective a diverged run would win at face value): an offset of
    # 3000 N m throws the arm past a divergence bound of 10 rad/s within the 0.5 s, the others do not
    # (2 N m leaves 0.5 N m of bias: a slow drift of a few mrad)
    body = OPTIMUM.replace('"rmse:min"', '"rmse:max"').replace("trials = 30", 'trials = 3\nsampler = "grid"').replace(
        '{ uniform = [0.0, 4.0], step = 0.25 }', "{ choice = [1.5, 2.0, 3000.0] }")
    f = _tune_file(tmp_path, body, base=BASE.replace("duration = 0.5", "duration = 0.5\ndivergence_bound = 10.0"))
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")
    rows = {float(r["params.controllers.oc.c[1]"]): r for r in _csv(Path(res["dir"]) / "trials.csv")}
    assert rows[3000.0]["state"] == "COMPLETE" and rows[3000.0]["values.rmse"] == "-inf"
    (best,) = res["best"]
    assert best["params"]["controllers.oc.c[1]"] == 2.0 and best["values"]["rmse"] > 0


def test_values_that_do_not_validate_together_fail_the_trial_with_the_message(
        tmp_path: Path, plugin: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # each end of each range is valid against the base (start 0, end 0.45), but start 0.3 with
    # end 0.1 is not: that trial fails, its message kept, and it counts (4 grid points, 4 trials)
    body = OPTIMUM.replace("trials = 30", 'trials = 4\nsampler = "grid"').replace(
        STEPPED_OFFSET, '"faults.0.start" = { choice = [0.0, 0.3] }\n"faults.0.end" = { choice = [0.1, 0.4] }')
    f = _tune_file(tmp_path, body, base=BASE.replace("start = 0.0", "start = 0.0\nend = 0.45"))
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")
    rows = _csv(Path(res["dir"]) / "trials.csv")
    assert res["trials"] == 4 and len(rows) == 4
    (bad,) = [r for r in rows if r["state"] == "FAIL"]
    assert (bad["params.faults.0.start"], bad["params.faults.0.end"]) == ("0.3", "0.1")
    assert "must be after start" in bad["error"] and "faults.0" in bad["error"]


def test_the_aggregates_of_the_cases() -> None:
    from ftclab.studies.tune.objective import aggregate

    losses = [1.0, 4.0, 2.0, 3.0]
    assert aggregate(losses, "max", 0.25) == 4.0
    assert aggregate(losses, "mean", 0.25) == 2.5
    assert aggregate(losses, "cvar", 0.25) == 4.0  # ceil(0.25 * 4) = 1 worst case
    assert aggregate(losses, "cvar", 0.5) == 3.5  # the worst 2: (4 + 3) / 2
    assert aggregate(losses, "cvar", 0.3) == 3.5  # ceil(1.2) = 2
    assert aggregate(losses, "cvar", 1.0) == 2.5  # all cases: the mean


def test_ctrl_c_stops_after_the_running_trials_and_resumes(tmp_path: Path, plugin: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    body = OPTIMUM.replace("trials = 30", "trials = 40")
    f = _tune_file(tmp_path, body, base=BASE.replace("duration = 0.5", "duration = 10.0"))
    runs = tmp_path / "runs"
    cmd, env = cli_subprocess(tmp_path)
    proc = subprocess.Popen([*cmd, "tune", str(f), "--plugin", str(plugin), "--runs-dir", str(runs), "--json"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120  # s: a fresh process compiles nothing new, but loads the kernel
    while time.monotonic() < deadline and not list(runs.glob("tunes/*/study.journal")):
        time.sleep(0.02)
    time.sleep(1.5)  # s: a few trials of a few tenths of a second each
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    res = json.loads(out)
    assert res["status"] == "interrupted" and 0 < res["trials"] < 40
    rows = _csv(Path(res["dir"]) / "trials.csv")
    assert all(r["state"] == "COMPLETE" for r in rows) and len(rows) == res["trials"]  # none cut short
    _, again = _tune(capsys, f, plugin, runs, "--resume", res["id"])
    assert again["trials"] == 40 and len(_csv(Path(res["dir"]) / "trials.csv")) == 40


def test_a_journal_cut_mid_line_and_a_stale_lock_are_repaired(tmp_path: Path) -> None:
    from ftclab.studies.tune.study import repair_journal

    j = tmp_path / "study.journal"
    j.write_bytes(b'{"a":1}\n{"b":2}\n{"c":')  # a kill in the middle of the third append
    (tmp_path / "study.journal.lock").symlink_to(tmp_path / "nowhere")
    repair_journal(j)
    assert j.read_bytes() == b'{"a":1}\n{"b":2}\n'
    assert not os.path.lexists(tmp_path / "study.journal.lock")
    repair_journal(j)  # a whole journal is left as it is
    assert j.read_bytes() == b'{"a":1}\n{"b":2}\n'


def test_space_keys_become_the_overrides_of_run_set() -> None:
    from ftclab.studies.tune.space import Dimension, overrides

    gain = Dimension("controllers.x.lam[2]", "uniform", 0.5, 20.0, target="controllers.x.lam", joint=1)
    other = Dimension("controllers.x.lam[1]", "uniform", 0.5, 20.0, target="controllers.x.lam", joint=0)
    count = Dimension("plant.q0.1", "int", 0, 6, 2, target="plant.q0.1")
    base = {"controllers.x.lam": [5.0, 5.0, 5.0]}  # a three-joint arm's per-joint gain
    import tomllib

    def read(ovs: list[str]) -> list[tuple[str, object]]:  # as set_override reads "key=value"
        return [(k, tomllib.loads(f"v = {v}")["v"]) for k, _, v in (o.partition("=") for o in ovs)]

    # joint 2 (from 1) is element 1 of the list; the third joint keeps its base value
    assert read(overrides([gain, count], {"controllers.x.lam[2]": 7.5, "plant.q0.1": 4}, base)) == \
        [("plant.q0.1", 4), ("controllers.x.lam", [5.0, 7.5, 5.0])]
    assert read(overrides([gain, other], {"controllers.x.lam[2]": 7.5, "controllers.x.lam[1]": 1.0}, base)) == \
        [("controllers.x.lam", [1.0, 7.5, 5.0])]
    assert base["controllers.x.lam"] == [5.0, 5.0, 5.0]  # not edited in place
    assert count.grid() == [0, 2, 4, 6]
    assert Dimension("k", "uniform", 0.0, 1.0, 0.25).grid() == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert Dimension("k", "log_uniform", 0.1, 1.0).grid() is None  # continuous: no grid


@pytest.mark.parametrize("how", ["max", "mean"])
def test_robust_tuning_combines_the_cases(tmp_path: Path, plugin: Path, how: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    # two biases, 1.5 and 2.5 N m: no one offset cancels both; the worst case picks the offset
    # between them (2.0: 0.5 N m off in both, where 1.5 and 2.5 leave 1 N m off in one); the mean is
    # close between all three, so it is checked against the cases' own values only
    body = OPTIMUM.replace("trials = 30", 'trials = 3\nsampler = "grid"').replace(
        '{ uniform = [0.0, 4.0], step = 0.25 }', "{ choice = [1.5, 2.0, 2.5] }") + \
        f'[cases]\naggregate = "{how}"\nvariants = [{{}}, {{ "faults.0.torque" = 2.5 }}]\n'
    f = _tune_file(tmp_path, body)
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")
    rows = _csv(Path(res["dir"]) / "trials.csv")
    for r in rows:
        cases = [float(r["cases.0.rmse"]), float(r["cases.1.rmse"])]
        want = max(cases) if how == "max" else (cases[0] + cases[1]) / 2
        assert float(r["values.rmse"]) == want
    (best,) = res["best"]
    assert best["number"] == int(min(rows, key=lambda r: float(r["values.rmse"]))["number"])
    if how == "max":
        assert best["params"]["controllers.oc.c[1]"] == 2.0
    # best.toml is the first case's scenario: the base's own bias
    assert "torque = 1.5" in (Path(res["dir"]) / "best.toml").read_text()


def test_resume_refuses_a_changed_tuning_file_or_base(tmp_path: Path, plugin: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    body = OPTIMUM.replace("trials = 30", "trials = 2")
    f = _tune_file(tmp_path, body)
    runs = tmp_path / "runs"
    _, res = _tune(capsys, f, plugin, runs)
    f.write_text(body.replace("seed = 3", "seed = 4"))
    code = main(["tune", str(f), "--plugin", str(plugin), "--runs-dir", str(runs), "--resume", res["id"]])
    single_error(code, capsys.readouterr().err, str(f), "differs from the tuning file")
    f.write_text(body)
    (tmp_path / "base.toml").write_text(BASE.replace("torque = 1.5", "torque = 1.75"))
    code = main(["tune", str(f), "--plugin", str(plugin), "--runs-dir", str(runs), "--resume", res["id"]])
    single_error(code, capsys.readouterr().err, str(tmp_path / "base.toml"), "differs from the base scenario")


FAST = '''
[tune]
name = "fast"
base = "base.toml"
controller = "oc"
objectives = ["rmse_late:min", "peak_u:min"]
trials = 3
seed = 4
[space]
"controllers.oc.kp" = { log_uniform = [10.0, 400.0] }
"controllers.oc.c[1]" = { uniform = [0.0, 3.0] }
[cases]
variants = [{ "faults.0.start" = 0.05 }, { "faults.0.start" = 0.2, "controllers.oc.kd" = 30.0 }]
'''


def test_a_gains_only_trial_gives_the_values_of_its_scenario_rebuilt(tmp_path: Path, plugin: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    # the tune's trials (gain keys only: each case's scenario validated and built once, the trial's
    # law arrays set on it) against the same trials' scenarios rebuilt from the TOML, validated and
    # built whole, as best.toml is: the same floats. The second case also sets a gain of the tuned
    # law (kd), which the fast path must take from the case, not from the base.
    from ftclab.sim.build import build
    from ftclab.sim.session import simulate_all
    from ftclab.studies.campaign.workers import METRICS_CHUNK
    from ftclab.studies.tune.objective import TrialScenarios, case_scenario, evaluate
    from ftclab.studies.tune.spec import load_tune
    from ftclab.studies.tune.study import open_study

    f = _tune_file(tmp_path, FAST, base=TRACK)
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")  # registers the plugin law in this process too
    spec = load_tune(f)
    scenarios = TrialScenarios(spec)
    trials = [t for t in open_study(Path(res["dir"]), spec).get_trials(deepcopy=False) if t.values]
    assert scenarios.gains_only and len(trials) == 3
    for t in trials:
        results = []
        for c in range(len(spec.cases)):
            fast = scenarios.case(t.params, c, build=True)
            assert fast.specs is not None  # the fast path was taken
            full = case_scenario(spec, t.params, c, resolve=False)
            assert fast.controllers == full.controllers  # the same validated gains (kd 30 in case 2)
            runs = [{o.label: o.metrics for o in simulate_all(specs, chunk_time=METRICS_CHUNK)}
                    for specs in (fast.specs, build(full.scenario, full.controllers))]
            for r in runs:
                assert r["oc"].pop("wall_time") > 0  # s of this machine's clock: the one that may differ
            assert runs[0] == runs[1]  # every metric, overall and per joint
            results.append({"status": "complete", "metrics": runs[1]})
        assert evaluate(spec, results).values == t.values  # what the tune told Optuna: exactly
    # a key outside the law's table (co-design) rebuilds every trial's scenario
    spec2 = load_tune(_tune_file(tmp_path, FAST.replace('"controllers.oc.kp" = { log_uniform = [10.0, 400.0] }',
                                                        '"faults.0.torque" = { uniform = [1.0, 2.0] }'),
                                 base=TRACK, name="t2.toml"))
    assert not TrialScenarios(spec2).gains_only
    rebuilt = TrialScenarios(spec2).case({"faults.0.torque": 1.25, "controllers.oc.c[1]": 1.0}, 0, build=True)
    assert rebuilt.specs is None and rebuilt.scenario.faults[0].torque == 1.25  # N m: the trial's


@pytest.mark.parametrize("workers", [1, 2])
def test_the_trials_are_those_of_optuna_on_its_own_storage(tmp_path: Path, plugin: Path, workers: int,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    # The tune keeps its study in memory and writes the journal's records itself (TuneJournal). A
    # second method: Optuna's TPE on Optuna's default storage, asked in the tune's batches and told
    # the values and constraints the tune's journal holds, read back by Optuna's own JournalStorage,
    # proposes the same parameters, float for float: the journal holds what was told, and the
    # sampler saw what it sees on Optuna's storage. 14 trials: TPE's 10 random start-up ones, then 4
    # from its model (with the batch of 2, two of them asked beside a running trial). The trials'
    # peak |u| is 46.7-48.3 N m (gravity at the setpoint, the bias, the offset): 47.5 splits them.
    import optuna

    from ftclab.studies.tune.space import distributions
    from ftclab.studies.tune.spec import load_tune
    from ftclab.studies.tune.study import open_study

    body = OPTIMUM.replace("trials = 30", "trials = 14").replace(
        'objectives = ["rmse:min"]', 'objectives = ["rmse:min"]\nconstraints = ["peak_u <= 47.5"]').replace(
        STEPPED_OFFSET, OFFSET_AND_GAIN)
    f = _tune_file(tmp_path, body)
    _, res = _tune(capsys, f, plugin, tmp_path / "runs", "--workers", str(workers))
    spec = load_tune(f)
    told = sorted(open_study(Path(res["dir"]), spec).get_trials(deepcopy=False), key=lambda t: t.number)
    assert len(told) == 14 and all(t.state.name == "COMPLETE" for t in told)
    feasible = [all(v <= 0 for v in t.constraints.values()) for t in told]
    assert any(feasible) and not all(feasible)  # the constraint splits the trials: TPE's split reads it

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    plain = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=spec.seed), directions=spec.directions)
    dists = distributions(spec.dims)
    for k in range(0, len(told), workers):
        batch = told[k:k + workers]
        asked = [plain.ask(dists) for _ in batch]
        assert [a.params for a in asked] == [t.params for t in batch]
        for a, t in zip(asked, batch):
            for key, c in t.constraints.items():
                a.set_constraint(key, c)
            plain.tell(a, t.values)


def test_reading_a_tune_writes_nothing_into_its_journal(tmp_path: Path, plugin: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    # open_study made the study with create_study(load_if_exists=True): on Optuna's JournalStorage that
    # appends a CREATE_STUDY record before it finds the name taken, so every reader of a finished tune
    # (the command's own outputs after its trials, --json's count after a stuck trial) wrote one
    from ftclab.studies.tune.spec import load_tune
    from ftclab.studies.tune.study import JOURNAL, open_study

    f = _tune_file(tmp_path, OPTIMUM.replace("trials = 30", "trials = 2"))
    _, res = _tune(capsys, f, plugin, tmp_path / "runs")
    journal = Path(res["dir"]) / JOURNAL
    before = journal.read_bytes()
    assert before.count(b'"op_code":0,') == 1  # CREATE_STUDY once: the tune's own outputs wrote none
    study = open_study(Path(res["dir"]), load_tune(f))
    assert len(study.get_trials(deepcopy=False)) == 2 and journal.read_bytes() == before
