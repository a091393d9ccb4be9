"""Sweeps and campaigns (ftclab.studies.sweep, ftclab.studies.campaign.run, ftclab.studies.campaign.report).

Covers: grid / zip / seeds expansion and the overrides each point gets; seeded random draws shared by
every controller and grid level (common random numbers); bad sweep files exit 2 with one line naming
the file and the field; a small campaign end to end on local worker processes (ordinary tracked runs
addressed by their scenario hash, campaign.parquet, summary.md, plots), its metrics equal to an
in-process simulation; --resume skips the points done (an interrupted campaign continues, an
extended sweep runs only its new points); SIGINT to the process group stops a campaign that resumes;
a Dask LocalCluster on 127.0.0.1 gives bit-identical metrics; the CSV fallback; compare_campaign.

Durations are short (sim.duration = 0.3 s); the kernel is loaded (or compiled) once by ``kernel``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ftclab.cli import main
from ftclab.store import runstore as rs
from ftclab.store.reader import list_runs
from ftclab.studies.campaign import run as cp
from ftclab.studies.campaign import layout as cl
from ftclab.studies.campaign import report as cr
from ftclab.studies.sweep import load_sweep
from helpers import TINY_SWEEP, cli_subprocess, sigint_after_points, write_sweep

ROOT = Path(__file__).resolve().parents[2]
FAULT = ROOT / "scenarios" / "fault.toml"

# metrics compared for identity (wall_time is a measurement, campaign/run ids differ)
VOLATILE = {"wall_time", "campaign", "run_id"}


@pytest.fixture(scope="module")
def kernel() -> None:
    """Load (or compile and cache) the kernel in this process, so workers find it on disk."""
    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.sim.scenario import load_scenario

    sc, ctrls, _ = load_scenario(FAULT, ["sim.duration=0.01"])
    simulate(build(sc, ctrls)[0])


def sweep_cli(*args: str | os.PathLike[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(["sweep", *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


def comparable(rows: list[dict]) -> list[dict]:
    """Rows without the volatile columns, every column present (a table fills absent ones with null)."""
    keys = {k for r in rows for k in r if k not in VOLATILE}
    return sorted(({k: r.get(k) for k in keys} for r in rows), key=lambda r: (r["point"], r["controller"]))


# ----------------------------------------------------------------------------- metric names


def test_metric_table_names_every_metric_a_run_computes() -> None:
    """The table of names covers exactly what compute_metrics returns (a fault, Λ̂ and ρ̂ logged: every
    optional metric present), and the sweep-able names are its scalar overall values."""
    from ftclab.sim.metrics import METRICS, OVERALL_METRICS, PER_JOINT, compute_metrics

    t = np.linspace(0.0, 2.0, 201)
    e = np.stack([0.1 * np.exp(-5 * t), -0.05 * np.exp(-5 * t)], axis=1)  # settles: a settling time too
    signals = {"e": e, "e_dot": np.gradient(e, t, axis=0), "u": 3.0 * e,
               "lambda_hat": np.ones((t.size, 2)), "rho_hat": np.ones((t.size, 2))}
    m = compute_metrics(t, signals, status="ok", t_stop=2.0, duration=2.0, fault_starts=(1.0,), late_window=1.0)
    assert set(m["overall"]) == {k for k, i in METRICS.items() if i.scope == "overall"}
    assert {k for k, i in METRICS.items() if i.scope == "top"} <= set(m) | {"wall_time"}  # wall_time: the engine's
    assert {k for k, v in m["overall"].items() if isinstance(v, float)} == set(OVERALL_METRICS)
    assert set(PER_JOINT) <= set(m["per_joint"])
    # the two names of the tail RMSE both stay: compare's row and the campaign reports'
    assert (METRICS["rmse_late"].label, METRICS["rmse_late"].campaign_label) == ("RMSE late", "tail RMSE")
    assert cr.metric_label("rmse_late.j2") == ("tail RMSE joint 2", "rad")


# ----------------------------------------------------------------------------- expansion


def test_grid_zip_seeds_expand_in_order_with_validated_overrides(tmp_path: Path) -> None:
    from ftclab.sim.scenario import load_scenario, resolved_toml

    f = write_sweep(tmp_path, """
[set]
"sim.duration" = 0.5
[grid]
faults.0.start = [1.0, 2.0]                       # a TOML dotted key: the same as "faults.0.start"
"controllers.inftsmc.zeta" = {linspace = [60, 120, 3]}
[zip.bias]
"faults.1.start" = [0.5, 0.6]
"faults.1.end" = [5.0, 6.0]
""", head="seeds = 2")
    sw, pts = load_sweep(f)
    assert [a.name for a in sw.axes] == ["faults.0.start", "controllers.inftsmc.zeta", "bias", "sim.seed"]
    assert len(pts) == sw.n_points == 2 * 3 * 2 * 2
    # the last axis varies fastest
    assert [p.values["sim.seed"] for p in pts[:4]] == [0, 1, 0, 1]
    assert [p.values["faults.1.start"] for p in pts[:4]] == [0.5, 0.5, 0.6, 0.6]
    assert [p.values["controllers.inftsmc.zeta"] for p in pts[::4][:3]] == [60.0, 90.0, 120.0]
    p = pts[-1]
    assert p.overrides == ["sim.duration=0.5", "faults.0.start=2.0", "controllers.inftsmc.zeta=120.0",
                           "faults.1.start=0.6", "faults.1.end=6.0", "sim.seed=1"]
    sc = p.scenario
    assert (sc.faults[0].start, sc.faults[1].start, sc.faults[1].end, sc.sim.seed) == (2.0, 0.6, 6.0, 1)
    assert dict(zip([c.label for c in p.controllers], [c.params.get("zeta") for c in p.controllers]))["inftsmc"] == 120
    # the overrides reproduce the point with ftclab run's --set: same resolved scenario, same hash
    sc2, ctrls2, _ = load_scenario(FAULT, p.overrides)
    assert resolved_toml(sc2, ctrls2) == p.resolved_toml
    assert len({q.hash for q in pts}) == len(pts)
    assert p.columns()["controllers.inftsmc.zeta"] == 120.0
    # identical points share their address (they run once)
    f2 = write_sweep(tmp_path, '[grid]\n"faults.0.start" = [1.0, 1.0, 2.0]\n', name="dup.toml")
    _, dup = load_sweep(f2)
    assert dup[0].hash == dup[1].hash != dup[2].hash


def test_random_draws_are_seeded_per_key_and_common_to_controllers_and_levels(tmp_path: Path) -> None:
    body = """
[grid]
"faults.0.start" = [1.0, 2.0]
[random]
samples = 200
seed = {seed}
"plant.q0" = {{uniform = [[-0.1, 0.1], [0.2, 0.3]]}}
g = {{normal = [1.0, 0.5], clip = [0.5, 1.5]}}
{extra}
[template]
"faults.1.expression" = "-{{g}}*u2"
"""
    def draws(seed: int = 3, extra: str = "", head: str = "") -> list:
        f = write_sweep(tmp_path, body.format(seed=seed, extra=extra), head=head, name=f"r{seed}{len(extra)}{len(head)}.toml")
        sw, pts = load_sweep(f)
        return pts

    a = draws()
    assert len(a) == 2 * 200
    q0 = np.array([p.values["plant.q0"] for p in a[:200]])
    g = np.array([p.values["g"] for p in a[:200]])
    assert np.all((q0[:, 0] >= -0.1) & (q0[:, 0] <= 0.1) & (q0[:, 1] >= 0.2) & (q0[:, 1] <= 0.3))
    assert abs(q0[:, 0].mean()) < 0.01 and q0[:, 0].std() > 0.05  # spread over the interval
    assert g.min() >= 0.5 and g.max() <= 1.5 and (g == 0.5).any() and (g == 1.5).any()  # clipped normal
    assert a[5].scenario.faults[1].expression == f"-{a[5].values['g']!r}*u2"
    assert list(a[5].scenario.plant.q0) == a[5].values["plant.q0"]
    # sample i has the same draws at every grid level (and so for every controller of the point)
    for i in (0, 17, 199):
        assert a[i].values["plant.q0"] == a[200 + i].values["plant.q0"]
        assert a[i].values["g"] == a[200 + i].values["g"]
        assert a[i].sample == a[200 + i].sample == i
    # seeded: the same seed gives the same draws, another seed others
    b = draws()
    assert [p.values for p in a] == [p.values for p in b]
    c = draws(seed=4)
    assert c[0].values["plant.q0"] != a[0].values["plant.q0"]
    # each key has its own stream: adding a key, or running fewer controllers, changes no draw
    d = draws(extra='"plant.qd0" = {uniform = [[0.0, 0.1], [0.0, 0.1]]}', head='only = ["inftsmc"]')
    assert [p.values["plant.q0"] for p in d] == [p.values["plant.q0"] for p in a]
    assert [p.values["g"] for p in d] == [p.values["g"] for p in a]
    assert [c.label for c in d[0].controllers] == ["inftsmc"]


# ----------------------------------------------------------------------------- errors


BAD = [
    # (sweep file text after [sweep] name/base, extra [sweep] lines, expected substrings)
    ("[grids]\n\"sim.seed\" = [1]", "", ["grids", "unknown table", "did you mean 'grid'"]),
    ("", "nmae = 1", ["sweep.nmae", "unknown key"]),
    ("", 'log = "everything"', ["sweep.log", "everything"]),
    ('[grid]\n"faults.0.start" = [1.0, -1.0]', "", ['grid."faults.0.start"', "≥ 0", "point 1", "-1.0"]),
    ('[grid]\n"plant.qq0" = [[0.0, 0.0]]', "", ['grid."plant.qq0"', "unknown key 'qq0'"]),
    ('[grid]\n"faults.5.start" = [1.0]', "", ['grid."faults.5.start"', "no element 5"]),
    ('[grid]\n"faults.0.start" = []', "", ['grid."faults.0.start"', "non-empty list"]),
    ('[grid]\n"faults.0.start" = {linspace = [1, 2]}', "", ['grid."faults.0.start"']),
    ('[random]\nsamples = 3\n"plant.q0" = {uniform = [1.0]}', "", ['random."plant.q0"']),
    ('[random]\nsamples = 3\n"plant.q0" = {uniform = [[0.2, 0.1], [0.0, 0.1]]}', "", ['random."plant.q0"', "low"]),
    ('[random]\nsamples = 0\n"plant.q0" = {uniform = [[0, 1], [0, 1]]}', "", ["random.samples"]),
    ('[random]\nsamples = 3\n"plant.q0" = {uniform = [[-0.1, 0.1], [-0.1, 0.1], [0, 1]]}', "",
     ['random."plant.q0"', "3 entries", "2 joints", "point 0"]),
    ('[zip.onset]\n"faults.0.start" = [1.0, 2.0]\n"faults.1.start" = [1.0]', "", ["zip.onset", "as many values"]),
    ('[template]\n"faults.0.expression" = "{amp}*q1"', "", ['template."faults.0.expression"', "unknown variable {amp}"]),
    ('[grid]\namp = [1.0]', "", ["grid.amp", "used by no [template]"]),
    ('[grid]\namp = [1.0]\n[template]\n"faults.0.expression" = "{amp}*x9"', "",
     ['template."faults.0.expression"', "'x9'"]),
    ('[grid]\n"faults.0.start" = [1.0]\n[random]\nsamples = 2\n"faults.0.start" = {uniform = [0, 1]}', "",
     ['random."faults.0.start"', "already set by grid"]),
    ("", 'only = ["inftsmc", "pid"]', ["sweep.only.1", "no controller 'pid'"]),
    ("", 'only = ["inftsmc"]\nreference = "ntsmc"', ["sweep.reference", "'ntsmc'"]),
    ("", "seeds = 0", ["sweep.seeds"]),
    ('[set]\n"sim.duration" = -1', "", ['set."sim.duration"', "> 0"]),
]


@pytest.mark.parametrize("body,head,expect", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_bad_sweep_files_exit_2_with_one_line_naming_file_and_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], body: str, head: str, expect: list[str]) -> None:
    f = write_sweep(tmp_path, body, head=head)
    runs = tmp_path / "runs"
    code, out, err = sweep_cli(f, "--runs-dir", runs, capsys=capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"error: {f}: "), err
    for s in expect:
        assert s in lines[0], (s, lines[0])
    assert not runs.exists()  # nothing written


def test_other_user_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    runs = tmp_path / "runs"
    cases = [
        (["nope.toml"], ["nope.toml", "no such file"]),
        ([write_sweep(tmp_path, "[grid\n", name="syntax.toml")], ["syntax.toml", "TOML syntax error"]),
        ([_text(tmp_path / "nobase.toml", '[sweep]\nname = "t"\nbase = "missing.toml"\n')],
         ["nobase.toml", "sweep.base", "no such scenario file"]),
        ([_text(tmp_path / "nohead.toml", '[grid]\n"sim.seed" = [1]\n')], ["nohead.toml", "sweep", "needs a [sweep]"]),
        ([write_sweep(tmp_path, "", name="ok.toml"), "--set", "sim.duration=-2"], ["sim.duration", "--set sim.duration=-2"]),
        ([write_sweep(tmp_path, "", name="ok2.toml"), "--resume", "nothing"], ["nothing", "no campaigns"]),
        ([write_sweep(tmp_path, "", name="ok3.toml"), "--workers", "0"], ["--workers 0"]),
        ([write_sweep(tmp_path, "", name="ok4.toml"), "--log", "all"], ["--log all"]),
    ]
    for args, expect in cases:
        code, out, err = sweep_cli(*args, "--runs-dir", runs, capsys=capsys)
        assert code == 2, (args, err)
        assert len(err.strip().splitlines()) == 1, err
        for s in expect:
            assert s in err, (s, err)
    assert not runs.exists()


def test_bad_scheduler_exits_2_and_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    runs = tmp_path / "runs"
    f = write_sweep(tmp_path, TINY_SWEEP)
    with monkeypatch.context() as m:  # dask not installed
        m.setitem(sys.modules, "distributed", None)
        code, out, err = sweep_cli(f, "--scheduler", "tcp://127.0.0.1:1", "--runs-dir", runs, capsys=capsys)
    assert code == 2 and "pip install 'ftclab[dask]'" in err and len(err.strip().splitlines()) == 1, err
    if importlib.util.find_spec("distributed") is not None:  # nothing listens on port 1 (loopback)
        monkeypatch.setenv("FTCLAB_SCHEDULER_TIMEOUT", "1")
        code, out, err = sweep_cli(f, "--scheduler", "tcp://127.0.0.1:1", "--runs-dir", runs, capsys=capsys)
        assert code == 2 and "--scheduler tcp://127.0.0.1:1: cannot connect" in err, err
        assert len(err.strip().splitlines()) == 1, err
    code, out, err = sweep_cli(f, "--scheduler", "tcp://127.0.0.1:1", "--workers", "2", capsys=capsys)
    assert code == 2 and "--workers is for local processes" in err
    assert not runs.exists()


def _text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- campaigns


@pytest.fixture(scope="module")
def full_campaign(kernel: None, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    """The tiny sweep (4 points × 3 controllers) with full logs on 2 local workers, through the CLI, plots drawn."""
    d = tmp_path_factory.mktemp("full")
    f = write_sweep(d, TINY_SWEEP, head='log = "full"\nmetrics = ["rmse_late", "max_abs_e_after_fault"]')
    code = main(["sweep", str(f), "--runs-dir", str(d / "runs"), "--workers", "2", "--json", "-q", "--plots"])
    assert code == 0
    dirs = [p for p in (d / "runs").iterdir()]
    assert len(dirs) == 1
    return f, dirs[0], json.loads((dirs[0] / cl.CAMPAIGN_FILE).read_text())


def test_campaign_end_to_end_tracked_runs_table_and_summary(full_campaign: tuple[Path, Path, dict]) -> None:
    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.sim.metrics import result_metrics

    f, cdir, man = full_campaign
    sw, pts = load_sweep(f)
    assert man["status"] == "complete" and man["points"] == 4 and man["counts"]["done"] == 4
    for name in (cl.CAMPAIGN_FILE, cl.POINTS_FILE, cl.SWEEP_COPY, cl.BASE_COPY, cl.TABLE_PARQUET, cl.SUMMARY_FILE):
        assert (cdir / name).is_file(), name
    # every point is an ordinary tracked run, addressed by the hash of its resolved scenario
    runs = list_runs(cdir)
    assert len(runs) == 4 and all(r.status == "complete" for r in runs)
    by_hash = {r.manifest["scenario"]["hash"]: r for r in runs}
    assert set(by_hash) == {p.hash for p in pts}
    for p in pts:
        r = by_hash[p.hash]
        assert r.manifest["scenario"]["overrides"] == p.overrides
        assert (r.path / rs.SCENARIO_FILE).read_text() == p.resolved_toml
        assert (r.path / rs.SIGNALS_FILE).stat().st_size > 0
    # the table: one row per point × controller, the axes' values, status, run id, metrics
    rows = cr.load_table(cdir)
    assert len(rows) == 4 * 3
    for col in ("point", "sample", "controller", "status", "run_id", "faults.0.start", "faults.1.start",
                "plant.q0.0", "plant.q0.1", "rmse", "rmse_late", "max_abs_e_after_fault", "rmse_late.j1", "hash"):
        assert col in rows[0], col
    assert {r["status"] for r in rows} == {"ok"}
    assert {r["controller"] for r in rows} == {"inftsmc", "nftsmc", "ntsmc"}
    # common random numbers: the controllers of a point share its scenario (values, hash, run)
    for p in pts:
        mine = [r for r in rows if r["point"] == p.index]
        assert len(mine) == 3
        assert len({(r["faults.0.start"], r["plant.q0.0"], r["plant.q0.1"], r["hash"], r["run_id"]) for r in mine}) == 1
        assert mine[0]["plant.q0.0"] == p.values["plant.q0"][0]
        metrics = rs.read_metrics(by_hash[p.hash].path)
        for r in mine:
            assert r["rmse"] == metrics[r["controller"]]["overall"]["rmse"]
            assert r["run_id"] == by_hash[p.hash].run_id
    # bit-identical to simulating the point in this process
    p = pts[3]
    for spec in build(p.scenario, p.controllers):
        m = result_metrics(simulate(spec), spec)
        row = next(r for r in rows if r["point"] == 3 and r["controller"] == spec.label)
        assert row["rmse"] == m["overall"]["rmse"] and row["peak_u"] == m["overall"]["peak_u"]
        assert row["rmse_late.j2"] == m["per_joint"]["rmse_late"][1]
    # summary.md: paired statistics against the reference (the first controller) and the plots
    text = (cdir / cl.SUMMARY_FILE).read_text()
    for s in ("## Paired statistics against inftsmc", "bootstrap", "t-interval", "Wilcoxon", "### tail RMSE",
              "| nftsmc |", "| ntsmc |", "## By axis", "### Against onset", "![onset](plots/onset.png)"):
        assert s in text, s
    assert (cdir / cl.PLOTS_DIR / "onset.png").stat().st_size > 10_000
    assert (cdir / cl.PLOTS_DIR / "plant.q0.0.png").is_file()
    # a campaign is not a run: ftclab runs does not list it
    assert list_runs(cdir.parent) == []


def test_paired_statistics_and_compare_campaign(full_campaign: tuple[Path, Path, dict], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    f, cdir, man = full_campaign
    rows = cr.load_table(cdir)
    out = cr.compare_campaign(cdir, show=False)
    st = out["statistics"]
    assert st["reference"] == "inftsmc" and st["points"] == 4
    e = st["metrics"]["rmse_late"]
    ref = np.array([r["rmse_late"] for r in sorted(rows, key=lambda r: r["point"]) if r["controller"] == "inftsmc"])
    for lab in ("nftsmc", "ntsmc"):
        c = np.array([r["rmse_late"] for r in sorted(rows, key=lambda r: r["point"]) if r["controller"] == lab])
        pr = e["paired"][lab]
        assert pr["n"] == 4
        assert pr["median_diff"] == pytest.approx(np.median(c - ref))
        assert pr["median_diff_ci"][0] <= pr["median_diff"] <= pr["median_diff_ci"][1]
        assert pr["mean_diff_ci"][0] < pr["mean_diff"] < pr["mean_diff_ci"][1]
        assert pr["ratio_median"] == pytest.approx(10 ** np.median(np.log10(c / ref)))
        assert pr["better"] == pytest.approx(np.mean(c < ref))
    assert e["per_controller"]["inftsmc"]["median"] == pytest.approx(np.median(ref))
    # printed: one table per metric; JSON on request; found by id for ftclab compare
    cr.compare_campaign(cdir)
    printed = capsys.readouterr().out
    assert "tail RMSE" in printed and "nftsmc" in printed and "reference" in printed
    cr.compare_campaign(cdir, json_out=True, metrics=["rmse"], controllers=["inftsmc", "ntsmc"])
    js = json.loads(capsys.readouterr().out)
    assert list(js["statistics"]["metrics"]) == ["rmse"] and js["statistics"]["controllers"] == ["inftsmc", "ntsmc"]
    assert cl.find_campaign(cdir.name, cdir.parent) == cdir
    assert cl.find_campaign(str(cdir), cdir.parent) == cdir
    assert cl.find_campaign(cdir.name[:17], cdir.parent) == cdir
    mixed = tmp_path / "mixed"  # a runs directory holding the campaign and a run with the same prefix
    mixed.mkdir()
    (mixed / cdir.name).symlink_to(cdir)
    (mixed / f"{cdir.name[:17]}run-0000").mkdir()
    (mixed / f"{cdir.name[:17]}run-0000" / rs.MANIFEST_FILE).write_text('{"status": "complete"}')
    assert cl.find_campaign(cdir.name[:17], mixed) is None  # ambiguous with a run: runs win
    assert cl.find_campaign(cdir.name, mixed) == mixed / cdir.name
    assert cl.find_campaign("latest", cdir.parent) is None  # 'latest' is a run for compare
    assert cl.resolve_campaign("latest", cdir.parent) == cdir  # ... and the campaign for --resume
    assert cl.find_campaign("20000101-000000-x-0000", cdir.parent) is None
    # exactly known statistics on made-up pairs: b = 2 a, c = a + 1
    rng = np.random.default_rng(0)
    a = rng.uniform(1, 2, 50)
    fake = [{"point": i, "controller": lab, "status": "ok", "m": v}
            for i in range(50) for lab, v in (("a", a[i]), ("b", 2 * a[i]), ("c", a[i] + 1))]
    s = cr.paired_statistics(fake, ["a", "b", "c"], "a", ["m"])["metrics"]["m"]["paired"]
    assert s["b"]["ratio_median"] == pytest.approx(2) and s["b"]["ratio_ci"] == pytest.approx([2, 2])
    assert s["b"]["better"] == 0 and s["b"]["worse"] == 1 and s["b"]["p_wilcoxon"] < 1e-6
    assert s["c"]["mean_diff"] == pytest.approx(1) and s["c"]["mean_diff_ci"] == pytest.approx([1, 1])
    assert s["c"]["median_diff_ci"] == pytest.approx([1, 1])


def test_t_quantile_and_wilcoxon_agree_with_scipy() -> None:
    """The report's own null distributions (no scipy.stats import) against scipy's, on the cases its
    method="auto" tells apart: exact (n <= 50, no ties or zeros), every sign pattern (ties or zeros,
    n <= 13), the normal approximation with the tie correction (else)."""
    from scipy import stats

    from ftclab.studies.campaign.distributions import t_quantile, wilcoxon_p

    for df in (1, 2, 3, 5, 9, 30, 199, 10_000):  # 1: Cauchy's heavy tails; 10,000: nearly normal
        for p in (0.975, 0.025, 0.9999):  # the interval's quantile, its mirror, a far tail
            assert t_quantile(p, df) == pytest.approx(stats.t.ppf(p, df), rel=1e-10), (p, df)
    rng = np.random.default_rng(3)
    kinds = 0
    for n in (2, 5, 13, 14, 30, 50, 51, 120):  # each side of 13 and of 50, where the method changes
        for kind in ("distinct", "ties", "zeros"):
            # scipy enumerates all 2^13 sign patterns of n = 13 with ties or zeros (~1.6 s a call): once there
            for _ in range(1 if n == 13 and kind != "distinct" else 3):
                d = rng.normal(0.4, 1.0, n)
                if kind == "ties":
                    d = np.round(d, 0)  # few distinct magnitudes: many ties
                if kind == "zeros":
                    d[: max(1, n // 4)] = 0.0
                if not np.any(d != 0):
                    continue
                kinds += 1
                assert wilcoxon_p(d.tolist()) == pytest.approx(stats.wilcoxon(d).pvalue, rel=1e-9, abs=1e-15), (n, kind)
    assert kinds > 60  # nearly every case ran (a rounded sample of 2 may be all zeros)
    # a case by hand: d = 1, 2, 3 all positive; r+ = 6 is the largest of 2^3 equally likely sums
    assert wilcoxon_p([1.0, 2.0, 3.0]) == pytest.approx(2 / 8)


def test_campaign_without_plots_imports_neither_matplotlib_nor_scipy_stats_and_draws_them_on_request(
        kernel: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The report is the table, statistics and summary.md; the plots are drawn with --plots, also later by
    resuming the finished campaign (which runs nothing again)."""
    f = write_sweep(tmp_path, '[set]\n"sim.duration" = 0.2\n[grid]\n"faults.0.start" = [0.05, 0.1, 0.15]',
                    head='log = "metrics"\nonly = ["inftsmc", "ntsmc"]')
    runs = tmp_path / "runs"
    probe = ("import json, sys\nfrom ftclab.cli import main\nif __name__ == '__main__':\n"
             f"    code = main(['sweep', {str(f)!r}, '--runs-dir', {str(runs)!r}, '-w', '1'])\n"
             "    print(json.dumps([code, 'matplotlib' in sys.modules, 'scipy.stats' in sys.modules]))\n")
    script = tmp_path / "probe.py"
    script.write_text(probe)
    from helpers import cli_env

    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=cli_env(), timeout=300)
    last = p.stdout.strip().splitlines()[-1]
    assert json.loads(last) == [0, False, False], p.stdout + p.stderr
    (cdir,) = list(runs.iterdir())
    command = f"ftclab sweep {f} --resume {cdir} --plots"  # the directory: found without --runs-dir
    assert f"plots: {command}" in " ".join(p.stdout.split())  # printed after the statistics
    summary = (cdir / cl.SUMMARY_FILE).read_text()
    assert "## Plots" in summary and f"`{command}`" in summary and "![" not in summary
    assert not (cdir / cl.PLOTS_DIR).exists()
    # the command it names: nothing runs again, the plot is drawn and linked
    code, out, err = sweep_cli(*command.split()[2:], "--json", "-q", capsys=capsys)
    assert code == 0, err
    res = json.loads(out)
    assert (res["executed"], res["skipped"], res["plots_command"]) == (0, 3, None)
    assert [Path(x).name for x in res["plots"]] == ["faults.0.start.png"]
    assert "![faults.0.start](plots/faults.0.start.png)" in (cdir / cl.SUMMARY_FILE).read_text()
    assert (cdir / cl.PLOTS_DIR / "faults.0.start.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_csv_fallback_without_pyarrow(full_campaign: tuple[Path, Path, dict], tmp_path: Path,
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    f, cdir, man = full_campaign
    rows = cr.load_table(cdir)
    import shutil

    copy = tmp_path / cdir.name
    shutil.copytree(cdir, copy, ignore=shutil.ignore_patterns("2*"))  # without the runs
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "pyarrow", None)
        m.setitem(sys.modules, "pyarrow.parquet", None)
        path = cr.write_table(rows, copy)
    assert path.name == cl.TABLE_CSV and not (copy / cl.TABLE_PARQUET).exists()
    back = cr.load_table(copy)
    assert comparable(back) == comparable(rows)  # numbers round-trip exactly (repr)
    assert cr.compare_campaign(copy, show=False)["statistics"] == cr.compare_campaign(cdir, show=False)["statistics"]


def test_resume_skips_done_points_and_runs_only_new_ones(kernel: None, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    f = write_sweep(tmp_path, '[set]\n"sim.duration" = 0.2\n[grid]\n"faults.0.start" = '
                    '{linspace = [0.02, 0.16, 8]}', head='log = "full"\nonly = ["inftsmc", "ntsmc"]')
    root = tmp_path / "runs"
    sw, pts = load_sweep(f)

    class Count(cp.Reporter):
        n = 0

        def point_done(self, ok: bool) -> None:
            Count.n += 1

    first = cp.run_campaign(sw, pts, root, workers=1, reporter=Count(), should_stop=lambda: Count.n >= 1)
    assert first.status == "interrupted"
    assert 1 <= first.executed < 8 and first.executed + first.not_run == 8
    cdir = first.dir
    complete = [r for r in list_runs(cdir) if r.status == "complete"]
    assert len(complete) == first.executed
    assert json.loads((cdir / cl.CAMPAIGN_FILE).read_text())["status"] == "interrupted"
    assert len(cr.load_table(cdir)) == 8 * 2  # the table has every point; those not run say so
    assert {r["status"] for r in cr.load_table(cdir)} == {"ok", "not run"}

    # --resume (through the command line) runs exactly the points not done
    code, out, err = sweep_cli(f, "--runs-dir", root, "--resume", cdir.name, "--json", capsys=capsys)
    assert code == 0, err
    second = json.loads(out)
    assert second["executed"] == 8 - first.executed and second["skipped"] == first.executed
    complete = [r for r in list_runs(cdir) if r.status == "complete"]
    assert sorted(r.manifest["scenario"]["hash"] for r in complete) == sorted(p.hash for p in pts)

    # resuming a complete campaign runs nothing; extending the sweep runs only the new points
    third = cp.run_campaign(sw, pts, root, resume=cdir)
    assert (third.executed, third.skipped, third.status) == (0, 8, "complete")
    # a new axis whose first value is the base scenario's (faults.1.start = 1.0): those 8 points
    # resolve to the same scenarios, so have the same addresses, as the points already done
    f.write_text(f.read_text().replace("0.16, 8]}", "0.16, 8]}\n\"faults.1.start\" = [1.0, 0.1]"))
    code, out, err = sweep_cli(f, "--runs-dir", root, "--resume", "latest", "--json", "-q", capsys=capsys)
    assert code == 0, err
    fourth = json.loads(out)
    assert (fourth["points"], fourth["executed"], fourth["skipped"]) == (16, 8, 8)
    assert len([r for r in list_runs(cdir) if r.status == "complete"]) == 16
    man = json.loads((cdir / cl.CAMPAIGN_FILE).read_text())
    assert len(man["sessions"]) == 4 and man["sessions"][-1]["sweep_changed"] is True


def test_sigint_to_the_process_group_stops_and_the_campaign_resumes(kernel: None, tmp_path: Path) -> None:
    f = write_sweep(tmp_path, '[set]\n"sim.duration" = 4.0\n[grid]\n"faults.0.start" = '
                    '{linspace = [0.1, 3.9, 40]}', head='log = "metrics"\nonly = ["inftsmc"]')
    ftc, env = cli_subprocess(tmp_path)
    cmd = [*ftc, "sweep", str(f), "--runs-dir", str(tmp_path / "runs"), "--workers", "2"]
    code, out, err, points = sigint_after_points(cmd, tmp_path, env, tmp_path / "runs", 3, 60)
    assert code == 130, err
    cdir = points.parent
    man = json.loads((cdir / cl.CAMPAIGN_FILE).read_text())
    assert man["status"] == "interrupted" and man["interrupted_by"] == "SIGINT"
    assert "--resume" in err
    done = len(cl.read_records(cdir))
    assert 3 <= done < 40
    p = subprocess.run(cmd + ["--resume", cdir.name, "--json", "-q"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    assert res["executed"] == 40 - done and res["skipped"] == done and res["status"] == "complete"


def test_dask_local_cluster_gives_identical_metrics(full_campaign: tuple[Path, Path, dict], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed (pip install 'ftclab[dask]')")
    f, cdir, man = full_campaign
    # the same sweep, metrics only, on local processes and on a LocalCluster (loopback only)
    local = cp.run_campaign(*_metrics_sweep(f), tmp_path / "local", workers=2, report=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        addr = cluster.scheduler_address
        assert addr.startswith("tcp://127.0.0.1:")
        code, out, err = sweep_cli(f, "--log", "metrics", "--scheduler", addr, "--runs-dir", tmp_path / "dask",
                                   "--json", "-q", capsys=capsys)
    assert code == 0, err
    res = json.loads(out)
    assert res["executor"].startswith(f"Dask cluster {addr}") and res["executed"] == 4
    rows_dask = cr.load_table(Path(res["dir"]))
    rows_full = cr.load_table(cdir)
    rows_local = cr.build_rows("x", _metrics_sweep(f)[1], cl.read_records(local.dir))
    assert comparable(rows_dask) == comparable(rows_local)
    # and both equal the full-log campaign (other chunking, MCAP streaming), but for the run ids
    assert comparable(rows_dask) == comparable(rows_full)


def _metrics_sweep(f: Path):
    sw, pts = load_sweep(f)
    sw.log = "metrics"
    return sw, pts


def test_dry_run_and_the_shipped_sweeps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = write_sweep(tmp_path, TINY_SWEEP)
    code, out, err = sweep_cli(f, "--dry-run", "--runs-dir", tmp_path / "runs", capsys=capsys)
    assert code == 0 and "4 points × 3 controllers" in out and "all valid" in out
    assert not (tmp_path / "runs").exists()
    for shipped, n in (("fault_time", 10), ("robustness", 200)):
        sw, pts = load_sweep(ROOT / "scenarios" / "sweeps" / f"{shipped}.toml")
        assert len(pts) == n and sw.log == "metrics" and sw.reference == "inftsmc"
        assert [c.label for c in pts[0].controllers] == ["inftsmc", "nftsmc", "ntsmc"]


def test_every_bad_value_of_a_point_is_named_with_its_sweep_key(tmp_path: Path) -> None:
    """Two bad gains of one point: two lines, each pointing at the sweep key that set it."""
    from ftclab.errors import FtclabError

    f = write_sweep(tmp_path, '[grid]\n"controllers.inftsmc.zeta" = [-1.0, 90.0]\n"controllers.nftsmc.k1" = [-2.0]')
    with pytest.raises(FtclabError) as info:
        load_sweep(f)
    lines = info.value.lines()
    assert len(lines) == 2
    assert lines[0].startswith(f'{f}: grid."controllers.inftsmc.zeta": zeta = -1 is outside its valid range')
    assert lines[0].endswith("(point 0: controllers.inftsmc.zeta = -1.0)")
    assert lines[1].startswith(f'{f}: grid."controllers.nftsmc.k1": k1 = -2 is outside its valid range')
