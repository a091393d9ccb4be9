"""``ftclab reproduce``: the theory formulas, the claim verdicts computed from runs, the report, the command.

The reproduction runs here are short (``sim.duration=4``, ``metrics.late_window=2``, passed as extra
overrides to every scenario): claims 2 and 4 hold at that length; claims 1 and 3 need the full 10 s
(claim 3 does not hold at any length with the paper's law, by the report's criterion). Verdicts are
flipped by changing a gain: ``controllers.inftsmc.zeta = beta = 1`` makes INFTSMC's late error
≈ 0.5 / 2 rad (claim 2 fails); ``controllers.inftsmc_redundant.rho_gain = 0`` freezes ρ̂ at 1 so
the redundant controller diverges like (32) alone (claim 4 fails).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ftclab.cli.progress import JobLines
from ftclab.store import runstore as rs
from ftclab.store.reader import list_runs
from ftclab.studies.paper import claims, jobs, notation, theory, theory_cases
from ftclab.studies.paper.reproduce import reproduce
from ftclab.errors import FtclabError, ScenarioError
from helpers import cli_subprocess, sigint_after_points

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"
SHORT = ("sim.duration=4", "metrics.late_window=2")
STUDIES_RUN = ("beyond_torque_limit", "beyond_lag")


# ----------------------------------------------------------------------------- theory


def test_reaching_bound_against_hand_computed_values():
    # ζ = 1, γ = 1/2, β = 2^-0.75 (so 2^((1+γ)/2) β = 1), V2(t0) = 16 (so V2^((1-γ)/2) = 2):
    # t_r - t0 = ln((2·1·2 + 1) / 1) / (1 · 0.5) = 2 ln 5.
    assert theory.reaching_time_bound(16.0, 1.0, 2**-0.75, 0.5) == pytest.approx(2 * math.log(5), rel=1e-12)
    assert theory.reaching_time_bound(16.0, 1.0, 2**-0.75, 0.5, t0=1.5) == pytest.approx(1.5 + 2 * math.log(5))
    # The paper's gains and the logged V2(0) of the normal case: 2ζ V^0.2 = 323.62, 2^0.8 β = 104.47,
    # ln(4.0977) / 72 = 0.019585 s.
    assert theory.reaching_time_bound(0.5857775854349224, 180, 60, 0.6) == pytest.approx(0.0195852, abs=1e-6)
    assert theory.reaching_time_bound(0.0, 180, 60, 0.6) == 0.0


def test_convergence_bound_against_hand_computed_values():
    # p = 3/2, k1 = k2 = 1: S = (e²)^(1/6); e = 0.125 gives S = 0.5 and t_c = 3 ln 1.5.
    assert theory.convergence_time_bound([0.125], 1.0, 1.0, 1.5) == pytest.approx(3 * math.log(1.5), rel=1e-12)
    # two joints: ‖e‖ = 0.5, S = 0.25^(1/6), t_c = 3 ln(1 + 0.25^(1/6)).
    assert theory.convergence_time_bound([0.3, -0.4], 1.0, 1.0, 1.5) == pytest.approx(3 * math.log(1 + 0.25 ** (1 / 6)))
    # the paper's gains, e(0) of the normal case: 4.5 ln((0.9011 + 0.8407) / 0.8407) = 3.2778 s
    assert theory.convergence_time_bound([-0.3814136, -0.49577068], 1, 0.8, 9 / 7) == pytest.approx(3.27777, abs=1e-4)


def _integrate(f, x0, dt, stop):
    """RK4 until stop(x) or 10^6 steps; returns the crossing time (linearly interpolated)."""
    t, x = 0.0, x0
    for _ in range(1_000_000):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        xn = x + dt * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        if stop(xn):
            return t + dt * stop(x, xn)
        t, x = t + dt, xn
    raise AssertionError("did not stop")


def test_lemma2_time_is_where_the_comparison_ode_reaches_zero():
    a, b, c, v0 = 2.0, 1.5, 0.7, 3.0
    t_formula = theory.lemma2_time(a, b, c, v0)

    def stop(x, xn=None):
        if xn is None:
            return x <= 0
        return x / (x - xn)

    t_num = _integrate(lambda v: -a * v - b * max(v, 0.0) ** c, v0, 1e-5, stop)
    assert t_num == pytest.approx(t_formula, rel=1e-3)


def test_surface_time_solves_the_surface_dynamics_and_is_below_the_bound():
    k1, k2, p = 1.0, 0.8, 9 / 7
    c = k2 ** (1 / p)
    e0, to = 0.49577068, 1e-6

    def stop(x, xn=None):
        if xn is None:
            return x <= to
        return (x - to) / (x - xn)

    t_num = _integrate(lambda e: -k1 * e - c * math.copysign(abs(e) ** (1 / p), e), e0, 1e-4, stop)
    assert theory.surface_time(e0, k1, k2, p, to=to) == pytest.approx(t_num, rel=1e-3)
    assert theory.surface_time(-e0, k1, k2, p) == pytest.approx(theory.convergence_time_bound([e0], k1, k2, p))
    e = [-0.3814136, -0.49577068]
    assert max(theory.surface_time(x, k1, k2, p) for x in e) < theory.convergence_time_bound(e, k1, k2, p)
    assert theory.surface_time(1e-7, k1, k2, p, to=1e-6) == 0.0


@pytest.mark.parametrize("call", [
    lambda: theory.lemma2_time(1.0, -1.0, 0.5, 1.0),  # the paper's "β < 0"
    lambda: theory.reaching_time_bound(1.0, 180, 60, 1.0),
    lambda: theory.convergence_time_bound([0.1], 1.0, 0.8, 9.0),  # the paper's literal p = 9
    lambda: theory.surface_time(0.1, 0.0, 0.8, 1.5),
])
def test_theory_rejects_parameters_outside_the_lemmas(call):
    with pytest.raises(ValueError):
        call()


def test_v2():
    assert theory.v2([3.0, 0.0], [0.0, 4.0]) == 12.5


# ----------------------------------------------------------------------------- verdict functions on data


def _m(tail, settling=1.0, status="ok"):
    return {"status": status, "per_joint": {"rmse_late": list(tail)}, "overall": {"settling_time": settling}}


def test_claim_checks_are_functions_of_the_metrics():
    holds, n = claims.check_claim2(_m([1e-7, 1e-7]), {"ntsmc": _m([1e-2, 1e-2]), "nftsmc": _m([1e-6, 1e-2])})
    assert holds and n["min_ratio"] == pytest.approx(10.0)
    holds, _ = claims.check_claim2(_m([1e-7, 1e-7]), {"ntsmc": _m([1e-2, 1e-2]), "nftsmc": _m([9e-7, 1e-2])})
    assert holds is False
    holds, n = claims.check_claim1(_m([1e-9, 1e-9], 1.0), _m([1e-8, 1e-8], 0.9), _m([1e-8, 1e-8], 1.2))
    assert holds and n["faster"] and all(n["lowest"])
    holds, n = claims.check_claim1(_m([1e-9, 1e-7], 1.0), _m([1e-8, 1e-8], 0.9), _m([1e-8, 1e-8], 1.2))
    assert holds is False and n["lowest"] == [True, False]
    flat = {"final": [0.1], "change": [0.0], "relative": [0.0], "rate": [0.0], "window": 5.0, "status": "ok"}
    creep = {**flat, "final": [0.2], "change": [0.01], "relative": [0.05]}
    assert claims.check_claim3(flat, {**flat, "final": [0.2]})[0] is True
    assert claims.check_claim3(flat, creep)[0] is False  # 5 % over the late window: not settled
    assert claims.check_claim3(flat, {**flat, "final": [0.05]})[0] is False  # not larger with faults


def test_extra_overrides_apply_only_where_they_make_sense():
    normal = {"controllers": {"inftsmc": {}, "ntsmc": {}}}
    assert jobs.override_for("sim.duration=4", "normal", normal) == "sim.duration=4"
    assert jobs.override_for("controllers.inftsmc_redundant.rho_gain=0", "normal", normal) is None
    assert jobs.override_for("controllers.inftsmc.zeta=1", "normal", normal) == "controllers.inftsmc.zeta=1"
    assert jobs.override_for("fault:controllers.inftsmc.zeta=1", "normal", normal) is None
    assert jobs.override_for("normal: sim.duration=2", "normal", normal) == "sim.duration=2"


def test_plan_errors_come_before_any_run(tmp_path):
    runs = tmp_path / "runs"
    with pytest.raises(ScenarioError, match="sim.duration"):
        reproduce(tmp_path / "out", runs, scenarios=SCENARIOS, overrides=["sim.duration=-1"])
    with pytest.raises(FtclabError, match="unknown"):
        reproduce(tmp_path / "out", runs, scenarios=SCENARIOS, jobs=["nope"])
    with pytest.raises(FtclabError, match="scenarios"):
        reproduce(tmp_path / "out", runs, scenarios=tmp_path / "missing")
    assert not runs.exists()


# ----------------------------------------------------------------------------- the disturbance model


def test_disturbance_model_of_the_report_matches_the_kernel():
    # A free arm (zero torque) under (40): the logged q̇ differentiated numerically must equal
    # M⁻¹(τ - h - F) with F from theory_cases.EQ40, i.e. the Λ of the report uses the kernel's (40).
    from helpers import minimal, run_data

    from ftclab.sim.build import build_plant
    from ftclab.sim.scenario import parse_scenario

    data = minimal(disturbance={"kind": "paper_eq40"}, controllers={"zero": {}})
    data["sim"] = {"duration": 0.5, "log_period": 1e-4}
    r, _ = run_data(data)["zero"]
    sc, _ = parse_scenario(data)
    plant = build_plant(sc)
    t, q, qd, tau = r.t, r.signals["q"], r.signals["q_dot"], r.signals["tau"]
    F = theory_cases.disturbance_torque({"disturbance": {"kind": "paper_eq40"}}, t, q, qd)
    model = np.array([np.linalg.solve(plant.mass_matrix(q[k]), tau[k] - plant.bias(q[k], qd[k]) - F[k])
                      for k in range(t.size)])
    fd = np.gradient(qd, t, axis=0)
    sel = slice(5, -5)
    assert np.abs(fd[sel] - model[sel]).max() < 1e-4 * np.abs(model[sel]).max()
    assert np.abs(F).max() > 0.1  # the disturbance is really there


# ----------------------------------------------------------------------------- a full (short) reproduction


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    base = tmp_path_factory.mktemp("reproduce")
    lines: list[str] = []
    # every job, and two of the realism studies (the others run the same code on other sweeps)
    res = reproduce(base / "out", base / "runs", scenarios=SCENARIOS, overrides=SHORT, progress=lines.append,
                    reporter=lambda i, n, job: JobLines(i, n, job, lines.append),
                    jobs=[*jobs.JOB_KEYS, *STUDIES_RUN])
    return res, base, lines


def _claim_row(report: str, n: int) -> str:
    rows = [ln for ln in report.splitlines() if ln.startswith(f"| {n} | ")]
    assert len(rows) == 1, rows
    return rows[0]


def test_short_reproduction_marks_claims_2_and_4_as_holding(short):
    res, _, _ = short
    report = res.report.read_text(encoding="utf-8")
    verdicts = {c.number: c.holds for c in res.claims}
    assert verdicts[2] is True and verdicts[4] is True
    assert "**holds**" in _claim_row(report, 2) and "**holds**" in _claim_row(report, 4)
    summary = json.loads(res.summary.read_text(encoding="utf-8"))
    assert {c["number"]: c["verdict"] for c in summary["claims"]}[2] == "holds"
    # the extra overrides are declared in the report: these are not the paper's settings
    assert "`sim.duration=4`" in report and "Extra overrides" in report


def test_report_numbers_come_from_the_logs_and_the_cited_runs_exist(short):
    res, base, lines = short
    report = res.report.read_text(encoding="utf-8")
    ids = set(re.findall(r"\d{8}-\d{6}-[A-Za-z0-9_.-]+-[0-9a-f]{4}", report))
    stored = {r.id for r in list_runs(base / "runs")}
    assert len(stored) == len(jobs.JOBS)
    campaigns = {p.parent.name for p in (base / "runs").glob("*/campaign.json")}
    assert len(campaigns) == len(STUDIES_RUN)
    assert ids and ids <= stored | campaigns
    # Metrics recomputed from the MCAP log equal those the runner stored (the log is lossless).
    fault = res.runs["fault"]
    stored_m = json.loads((fault.data.info.path / rs.METRICS_FILE).read_text())
    for lab in fault.labels():
        assert fault.metrics[lab]["per_joint"]["rmse_late"] == pytest.approx(stored_m[lab]["per_joint"]["rmse_late"],
                                                                             rel=1e-12)
    c2 = next(c for c in res.claims if c.number == 2)
    assert c2.numbers["tail"]["inftsmc"] == pytest.approx(stored_m["inftsmc"]["per_joint"]["rmse_late"], rel=1e-12)
    # progress: one line per run, plus the start and the end
    assert sum(1 for ln in lines if re.match(r"\[\d+/\d+\] ", ln)) == len(jobs.JOBS)


def test_theory_section_uses_the_logged_initial_values(short):
    res, _, _ = short
    normal = next(t for t in res.theory if t.case == "normal").numbers
    fault = next(t for t in res.theory if t.case == "fault").numbers
    run = res.runs["normal_reach"]
    s = run.sig("inftsmc")
    v0 = theory.v2(s["theta1"][0], s["theta2"][0])
    assert normal["v2_0"] == pytest.approx(v0)
    assert normal["t0"] == 0.0 and normal["precondition"] == "exact"  # Δ ≡ 0 without disturbance
    assert normal["reach_bound"] == pytest.approx(theory.reaching_time_bound(v0, 180, 60, 0.6))
    assert normal["reach_measured"] is not None and normal["converge_bound"] > normal["reach_measured"]
    # with (40) acting from t = 0, Λ̂ + ς stays below the reconstructed Λ during reaching
    assert fault["precondition"] == "not met" and fault["lambda_true_median"] > fault["lambda_hat_plus_varsigma_max"]
    report = res.report.read_text(encoding="utf-8")
    assert "is NOT met during the reaching phase" in report


def test_figures_and_audit(short):
    res, _, _ = short
    names = {f.name for f in res.figures}
    assert {"fig3.png", "fig4.png", "fig5.png", "fig6.png", "fig7.png", "fig8.png", "fig9.png", "fig_rho.png",
            "fig_theory.png", "fig_sampled.png", "fig_beyond.png"} <= names
    for f in res.figures:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 20_000
    assert [a["scenario"] for a in res.audits] == ["fault", "tloe"]
    row = res.audits[0]["rows"]["inftsmc"]
    # The 1 kHz controller costs accuracy (×7 on [2, 4] s of these short runs; ×1e4 over the last 5 s of 10 s).
    assert all(r > 3 for r in row["tail_ratio"]), row["tail_ratio"]


def test_a_gain_that_breaks_claim_2_is_reported_as_not_holding(tmp_path):
    res = reproduce(tmp_path / "out", tmp_path / "runs", scenarios=SCENARIOS, jobs=["fault"], figures=False,
                      overrides=[*SHORT, "fault:controllers.inftsmc.zeta=1", "fault:controllers.inftsmc.beta=1"])
    c2 = next(c for c in res.claims if c.number == 2)
    assert c2.holds is False
    report = res.report.read_text(encoding="utf-8")
    assert "**does not hold**" in _claim_row(report, 2)
    assert "**not evaluated**" in _claim_row(report, 4)  # its run was not asked for
    assert res.beyond is None and "Not evaluated: the runs of `fault_baselines.toml` are missing." in report


def test_total_loss_without_rho_adaptation_breaks_claim_4(tmp_path):
    res = reproduce(tmp_path / "out", tmp_path / "runs", scenarios=SCENARIOS, jobs=["tloe"], figures=False,
                      overrides=[*SHORT, "controllers.inftsmc_redundant.rho_gain=0"])
    c4 = next(c for c in res.claims if c.number == 4)
    assert c4.holds is False and c4.numbers["redundant_status"] == "diverged"
    assert "**does not hold**" in _claim_row(res.report.read_text(encoding="utf-8"), 4)


# ----------------------------------------------------------------------------- beyond the paper


def _beyond_table(report: str, title: str) -> dict[str, str]:
    """The rows of one mode's table of the beyond-the-paper section, by controller name."""
    section = report[report.index("### Modern baselines"):report.index("## Theory beside")]
    block = section[section.index(title):]
    rows = {}
    for ln in block.splitlines()[3:]:
        if not ln.startswith("| "):
            break
        if not ln.startswith("| ---"):
            rows[ln.split(" | ")[0][2:]] = ln
    return rows


def test_beyond_the_paper_judges_claim_2_against_each_modern_baseline(short):
    res, _, _ = short
    report = res.report.read_text(encoding="utf-8")
    b = res.beyond
    assert b is not None and [m["mode"] for m in b["modes"]] == ["continuous", "sampled"]
    for m, title in zip(b["modes"], ("**continuous", "**sampled")):
        run = res.runs["fault_baselines" if m["mode"] == "continuous" else "fault_baselines_sampled"]
        assert m["run"] == run.id and set(m["verdicts"]) == {"sta", "asta", "fixed_time_ntsm"}
        # The verdicts recomputed by hand from the metrics the runner stored: claim 2's criterion with
        # one baseline, every joint's late RMSE ≥ 10× INFTSMC's and every status ok.
        stored = json.loads((run.data.info.path / rs.METRICS_FILE).read_text())
        prop = stored["inftsmc"]["per_joint"]["rmse_late"]
        table = _beyond_table(report, title)
        assert len(table) == 6  # the paper's three laws and the three new ones
        for lab in ("sta", "asta", "fixed_time_ntsm", "ntsmc", "nftsmc"):
            mine = stored[lab]["per_joint"]["rmse_late"]
            expect = stored[lab]["status"] == stored["inftsmc"]["status"] == "ok" and all(
                x >= claims.CLAIM2_FACTOR * y for x, y in zip(mine, prop))
            assert m["rows"][lab]["claim2"] is expect, (m["mode"], lab)
            assert m["rows"][lab]["ratio"] == pytest.approx([x / y for x, y in zip(mine, prop)], rel=1e-12)
            name = next(k for k in table if k.startswith(notation.NAMES[lab]))
            assert f"**{claims.verdict(expect)}**" in table[name]
        # the paper's laws give the same numbers as in the paper's own fault run (same arm, faults, gains;
        # every controller is simulated on its own)
        assert m["same_as_paper_run"]["max_rel_diff"] == 0.0
        assert set(m["same_as_paper_run"]["labels"]) == {"inftsmc", "nftsmc", "ntsmc"}
    # The paper's claims are judged as before: the new runs change none of them.
    assert [c.runs for c in res.claims if c.number == 2][0] == [res.runs["fault"].id]
    summary = json.loads(res.summary.read_text(encoding="utf-8"))
    assert summary["beyond"]["modes"][0]["verdicts"] == b["modes"][0]["verdicts"]


def test_a_slow_surface_makes_claim_2_hold_against_super_twisting(tmp_path):
    # λ = 0.05 1/s: on s = ė + λe = 0 the error decays as e^(−0.05 t), by 15 % in the 3 s after the
    # faults of these 4 s runs, so STA's late error stays near its 0.1 rad scale while INFTSMC's is
    # ≈ 4e-4 rad: claim 2 holds against it (ratio ≫ 10). Only that scenario's STA changes.
    res = reproduce(tmp_path / "out", tmp_path / "runs", scenarios=SCENARIOS, jobs=["fault_baselines"], figures=False,
                    overrides=[*SHORT, "fault_baselines:controllers.sta.lam=0.05"])
    assert res.beyond is not None and len(res.beyond["modes"]) == 1
    m = res.beyond["modes"][0]
    assert m["verdicts"]["sta"] is True and m["rows"]["sta"]["min_ratio"] > claims.CLAIM2_FACTOR
    assert m["verdicts"]["asta"] is False  # untouched: still below INFTSMC's error
    assert m["same_as_paper_run"] is None  # the paper's fault run was not asked for
    assert "claim 2 holds against STA" in res.report.read_text(encoding="utf-8")


def test_reproduce_without_the_beyond_scenario_skips_its_jobs(tmp_path):
    only_paper = tmp_path / "scenarios"
    only_paper.mkdir()
    for name in ("normal", "fault", "tloe"):
        (only_paper / f"{name}.toml").write_bytes((SCENARIOS / f"{name}.toml").read_bytes())
    planned = jobs.plan_jobs(only_paper, SHORT)
    assert [p.job.key for p in planned] == [j.key for j in jobs.JOBS if not j.optional]
    assert {j.key for j in jobs.JOBS if j.optional} == {"fault_baselines", "fault_baselines_sampled"}
    with pytest.raises(FtclabError, match="fault_baselines.toml"):  # asked for by name: an error, not a skip
        jobs.plan_jobs(only_paper, SHORT, ["fault_baselines"])


# ----------------------------------------------------------------------------- the command


def test_the_reproduce_command_works(tmp_path):
    from typer.testing import CliRunner

    from ftclab.cli import app

    runner = CliRunner()
    help_ = runner.invoke(app, ["reproduce", "--help"])
    assert help_.exit_code == 0 and "--out" in help_.output and "--runs-dir" in help_.output
    assert "--job" not in help_.output  # the test hooks are hidden
    out = tmp_path / "out"
    r = runner.invoke(app, ["reproduce", "--out", str(out), "--runs-dir", str(tmp_path / "runs"),
                            "--scenarios", str(SCENARIOS), "--set", SHORT[0], "--set", SHORT[1],
                            "--job", "tloe", "--quiet"])
    assert r.exit_code == 0, r.output
    assert re.search(r"^claim 4: holds ", r.output, re.M), r.output
    assert (out / "report.md").exists() and (out / "fig8.png").exists()
    bad = runner.invoke(app, ["reproduce", "--scenarios", str(tmp_path / "nope"), "--runs-dir", str(tmp_path / "r")])
    assert isinstance(bad.exception, FtclabError)  # ftclab.cli.root.main turns it into one line, exit 2


def test_importing_the_command_module_stays_light():
    code = "import sys, ftclab.cli.reproduce, ftclab.studies.paper.reproduce; print(sorted(m for m in ('numpy', 'matplotlib', 'numba', 'pydantic') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


# ----------------------------------------------------------------------------- beyond the paper: realism studies


def test_the_realism_studies_judge_claim_2_point_by_point(short):
    from ftclab.studies.campaign.layout import read_records

    res, _, _ = short
    report = res.report.read_text(encoding="utf-8")
    assert [r["key"] for r in res.realism] == list(STUDIES_RUN)
    for r in res.realism:
        recs = {rec["point"]: rec for rec in read_records(Path(r["dir"])).values()}
        assert r["status"] == "complete" and len(r["points"]) == len(recs)
        for p in r["points"]:
            m = recs[p["point"]]["metrics"]
            prop = m["inftsmc"]
            # claim 2 by hand from the stored metrics: every joint's late RMSE ≥ 10× INFTSMC's, all finished
            # (a baseline that does not finish makes it fail too: the criterion asks every law to finish)
            for comp, labs in (("paper baselines", ("ntsmc", "nftsmc")), ("sta", ("sta",)), ("asta", ("asta",)),
                               ("fixed_time_ntsm", ("fixed_time_ntsm",))):
                base = [m[b] for b in labs]
                expect = prop["status"] == "ok" and all(b["status"] == "ok" for b in base) and all(
                    x >= claims.CLAIM2_FACTOR * y for b in base
                    for x, y in zip(b["per_joint"]["rmse_late"], prop["per_joint"]["rmse_late"]))
                assert p["holds"][comp] is expect, (r["key"], p["point"], comp)
        assert f"campaign `{r['campaign']}`" in report
    # INFTSMC asks for ~1e4 N m after the fault (its peak |u| when nothing limits it): held to less than
    # half of that, it diverges; the baselines need a few hundred N m.
    tl = res.realism[0]
    peak = [p for p in tl["points"] if p["x"]["actuators.torque_limit"] == 50000.0][0]["laws"]["inftsmc"]["peak_u"]
    th = tl["thresholds"]["paper baselines"]
    assert th["kind"] == "above" and max(th["first_failed"]) < peak / 2 and max(th["last_held"]) <= 50000.0
    row = [ln for ln in report.splitlines() if ln.startswith("| paper arm | torque limit |")]
    held = th["last_held"]
    assert len(row) == 1 and th["sentence"] in row[0] and f"holds from {held[0]:g} N m" in row[0]
    # The lag study: no lag is the paper's setting, where claim 2 holds; 20 ms of lag breaks it.
    lag = res.realism[1]["thresholds"]["paper baselines"]
    assert lag["kind"] == "below" and 0.0 in lag["held"] and 0.02 in lag["failed"]
    assert (res.out / "fig_realism_arm.png").stat().st_size > 10_000
    summary = json.loads(res.summary.read_text(encoding="utf-8"))
    assert [r["campaign"] for r in summary["realism"]] == [r["campaign"] for r in res.realism]
    # the studies not asked for are not run, and not reported as skipped either
    assert summary["realism_skipped"] == []


def test_parts_select_the_paper_or_what_lies_beyond(tmp_path):
    planned = jobs.plan_jobs(SCENARIOS, SHORT, part="paper")
    assert [p.job.key for p in planned] == [j.key for j in jobs.JOBS if j.part == "paper"]
    assert jobs.plan_studies(SCENARIOS, SHORT, part="paper") == []
    beyond = jobs.plan_jobs(SCENARIOS, SHORT, part="beyond")
    assert {p.job.key for p in beyond} == {"fault_baselines", "fault_baselines_sampled"}
    with pytest.raises(FtclabError, match="--part nope"):
        jobs.plan_jobs(SCENARIOS, SHORT, part="nope")
    # a scenarios directory without the sweeps: the studies are skipped, each with its reason
    only = tmp_path / "scenarios"
    only.mkdir()
    (only / "fault_baselines.toml").write_bytes((SCENARIOS / "fault_baselines.toml").read_bytes())
    skipped: list[str] = []
    assert jobs.plan_studies(only, SHORT, part="beyond", skipped=skipped) == []
    assert len(skipped) == len(jobs.STUDIES) and "beyond_lag" in skipped[4]
    with pytest.raises(FtclabError, match="sweeps/beyond_lag.toml"):  # asked for by name: an error
        jobs.plan_studies(only, SHORT, ["beyond_lag"])


def test_the_paper_part_says_the_studies_were_not_run(tmp_path):
    res = reproduce(tmp_path / "out", tmp_path / "runs", scenarios=SCENARIOS, jobs=["tloe"], part="paper",
                    figures=False, overrides=SHORT)
    report = res.report.read_text(encoding="utf-8")
    assert "`--part paper` runs the paper's own runs only" in report and res.realism == []
    assert "## The claims" in report
    # a part has its own report: a whole report.md in the same directory stays as it was
    assert res.report.name == "report_paper.md" and res.summary.name == "summary_paper.json"


def test_an_override_a_study_sets_itself_is_named(tmp_path):
    scen = tmp_path / "scenarios"
    (scen / "sweeps").mkdir(parents=True)
    (scen / "fault_baselines.toml").write_bytes((SCENARIOS / "fault_baselines.toml").read_bytes())
    text = (SCENARIOS / "sweeps" / "beyond_lag.toml").read_text(encoding="utf-8")
    (scen / "sweeps" / "beyond_lag.toml").write_text(text.replace("[grid]", '[set]\n"sim.duration" = 3.0\n\n[grid]'),
                                                     encoding="utf-8")
    ps, = jobs.plan_studies(scen, SHORT, ["beyond_lag"])
    assert ps.shadowed == ["sim.duration"]  # late_window is not in its [set]: it applies
    assert all(p.scenario.sim.duration == 3.0 for p in ps.points)


def test_ctrl_c_during_a_study_stops_the_reproduction_and_names_the_campaign_to_resume(tmp_path):
    from ftclab.studies.campaign import layout as cl

    # the encoder study (15 points, 6 laws, 10 s each: ~1 s a point per worker) is caught while it runs
    ftc, env = cli_subprocess(tmp_path)
    runs = tmp_path / "runs"
    cmd = [*ftc, "reproduce", "--job", "beyond_encoder", "--scenarios", str(SCENARIOS),
           "--runs-dir", str(runs), "--out", str(tmp_path / "out"), "--workers", "2"]
    code, out, err, points = sigint_after_points(cmd, tmp_path, env, runs, 2, 120)
    assert code == 130, err
    cdir = points.parent
    man = json.loads((cdir / cl.CAMPAIGN_FILE).read_text())
    assert man["status"] == "interrupted" and man["interrupted_by"] == "SIGINT"
    resume = [ln for ln in err.splitlines() if ln.startswith("study beyond_encoder interrupted")]
    assert len(resume) == 1 and f"--resume {cdir.name}" in resume[0] and "Traceback" not in err
    assert not (tmp_path / "out" / "report.md").exists()  # no report of a study half done
    done = len(cl.read_records(cdir))
    assert 2 <= done < 15


# ----------------------------------------------------------------------------- the tuned comparison


@pytest.fixture
def tiny_tuned(monkeypatch):
    """The tuned comparison made small: the paper arm's profile only, five laws (the two proposed, the
    paper's baselines, super-twisting), 1.5 s cases (the late window the last 0.3 s), one held-out case."""
    from ftclab.studies.paper import tuned

    monkeypatch.setattr(tuned, "PROFILES", tuned.PROFILES[:1])
    monkeypatch.setattr(tuned, "LAWS", ("inftsmc", "inftsmc_redundant", "ntsmc", "nftsmc", "sta"))
    monkeypatch.setattr(tuned, "COMMON", {"sim.duration": 1.5, "metrics.late_window": 0.3})
    monkeypatch.setattr(tuned, "HELD_OUT", ({"sim.seed": 2, "faults.0.start": 0.8, "faults.1.start": 0.8},))
    return tuned


def test_the_tuned_part_tunes_each_law_and_judges_it_on_held_out_cases(tmp_path, tiny_tuned):
    import csv

    from ftclab.sim.registry import laws
    from ftclab.sim.scenario import read_toml

    res = reproduce(tmp_path / "out", tmp_path / "runs", scenarios=SCENARIOS, part="tuned", budget=2, workers=1)
    assert res.report.name == "report_tuned.md" and res.claims == []
    report = res.report.read_text(encoding="utf-8")
    assert "## Tuned comparison" in report and "## The claims" not in report and "fig_tuned.png" in report
    (prof,) = res.tuned["profiles"]
    (held,) = prof["cases"]
    heldout_dir = tmp_path / "runs" / held["tuned_run"]
    scen = read_toml(heldout_dir / "scenario.toml")  # the run's resolved scenario
    # held out: the case's seed and onsets, none of the tuning cases' (seeds 0, 1; onsets 1.0, 0.6)
    assert scen["sim"]["seed"] == 2 and [f["start"] for f in scen["faults"][:2]] == [0.8, 0.8]
    metrics = json.loads((heldout_dir / "metrics.json").read_text())
    for law in tiny_tuned.LAWS:
        row = prof["rows"][law]
        assert f"| `{law}` |" in report
        with open(Path(row["tuned"]["tune_dir"]) / "trials.csv") as fh:
            trials = list(csv.DictReader(fh))
        assert len(trials) == 2  # the budget
        # start_from_base: trial 0 is the law's default gains (ftclab controllers), so the best is no worse
        spec = laws()[law]
        for gain in tiny_tuned.SPACES[law]:
            assert float(trials[0][f"params.controllers.{law}.{gain}"]) == spec.param(gain).default
        best = row["tuned"]["best"]
        if best is not None:
            assert best["value"] <= float(trials[0]["values.rmse_late"])
            # the held-out run runs the tuned gains
            for gain, v in best["params"].items():
                assert scen["controllers"][law][gain] == v
    # claim 2 recomputed here from the held-out run's stored metrics: every baseline's late RMSE at
    # least 10x the proposed law's at every joint, every law ok (the criterion's words)
    def holds(prop: str) -> bool:
        p = metrics[prop]
        if any(metrics[x]["status"] != "ok" for x in (prop, "ntsmc", "nftsmc")):
            return False
        return all(b >= 10 * a for base in ("ntsmc", "nftsmc")
                   for a, b in zip(p["per_joint"]["rmse_late"], metrics[base]["per_joint"]["rmse_late"]))

    verdicts = {c.numbers["proposed"]: c.holds for c in prof["claim2"]}
    assert verdicts == {"inftsmc": holds("inftsmc"), "inftsmc_redundant": holds("inftsmc_redundant")}
    summary = json.loads(res.summary.read_text())
    assert [c["holds"] for c in summary["tuned"]["profiles"][0]["claim2"]] == list(verdicts.values())
    # the torque column: each law's peak |τ| (primary + backup applied), read here with the official MCAP
    # reader from the held-out run's log, is the table's
    tau = _mcap_peak_tau(heldout_dir / "signals.mcap")
    assert "held-out peak \\|τ\\|, primary + backup [N m]" in report
    for law in tiny_tuned.LAWS:
        assert prof["rows"][law]["tuned_heldout"]["peak_tau"]["median"] == tau[law]
        (line,) = [ln for ln in report.splitlines() if ln.startswith(f"| `{law}` |")]
        assert line.split(" | ")[7] == f"{tau[law]:.0f}", line  # one case: the value alone
    assert "Torque: tuned, the redundant controller" in report


def test_the_held_out_late_rmse_is_of_the_cases_finished():
    # A run that diverged inside the late window still has a finite late RMSE, of a window it did not
    # live through (the tuned INFTSMC on the Panda once read 2.4 rad so): it is left out of the late-RMSE
    # and worst-joint figures, while the error it reached stays in the largest error after the fault.
    from ftclab.studies.paper import tuned

    def case(status: str, rmse: float) -> dict:
        return {"metrics": {"law": {"status": status, "per_joint": {"rmse_late": [rmse]},
                                    "overall": {"rmse_late": rmse, "peak_u": 1.0, "max_abs_e_after_fault": rmse}}},
                "peak_tau": {"law": 1.0}}

    s = tuned.heldout_summary("law", [case("ok", 1e-3), case("diverged", 2.4), case("ok", 3e-3)])
    assert s["rmse_late"]["n"] == 2 and s["rmse_late"]["max"] == 3e-3 and s["worst_joint"]["max"] == 3e-3
    assert s["ok"] == 2 and s["cases"] == 3 and s["max_after_fault"]["max"] == 2.4


def _mcap_peak_tau(path: Path) -> dict[str, float]:
    """Per controller, max |τ| over every message of its channel: the official reader and protobuf decoder."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    peaks: dict[str, float] = {}
    with open(path, "rb") as f:
        for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            label = channel.topic.split("/")[1]
            peaks[label] = max(peaks.get(label, 0.0), max((abs(x) for x in msg.tau), default=0.0))
    return peaks


def test_the_peak_torque_counts_the_backup_actuators_and_the_report_says_what_it_means(tmp_path):
    # Both actuators saturated: INFTSMC's default gains command ~4e4 N m from rest off the reference, and
    # the redundant law's u_b = (1 - ρ̂) u with ρ̂ from 0.5 is as large, so the applied torque is the
    # primary limit alone (100 N m) for INFTSMC and computed torque, the primary plus the backup limit
    # (100 + 50 N m) for the redundant law.
    import ftclab
    from ftclab.studies.paper import tuned
    from helpers import minimal_toml

    f = tmp_path / "sat.toml"
    f.write_text(minimal_toml(sim={"duration": 0.1}, actuators={"torque_limit": [100.0, 100.0],
                                                                "backup_limit": [50.0, 50.0]},
                              controllers={"inftsmc": {}, "inftsmc_redundant": {"rho0": 0.5}, "computed_torque": {}}))
    run = ftclab.run_scenario(f, runs_dir=tmp_path / "runs")
    labels = ["inftsmc", "inftsmc_redundant", "computed_torque"]
    peaks = tuned.peak_torque(run.path, labels)
    assert peaks == {"inftsmc": 100.0, "inftsmc_redundant": 150.0, "computed_torque": 100.0}
    assert peaks == _mcap_peak_tau(run.path / "signals.mcap")
    # the same numbers through the table's summary into the sentence, computed, not written by hand
    held = [{"run": run.id, "metrics": run.metrics, "peak_tau": peaks}]
    prof = {"rows": {law: {"tuned_heldout": tuned.heldout_summary(law, held)} for law in labels}}
    assert prof["rows"]["inftsmc_redundant"]["tuned_heldout"]["peak_tau"]["max"] == 150.0
    text = tuned._torque_sentence(prof)
    assert "applied up to 150 N m" in text and "1.5× tuned INFTSMC's 100 N m" in text, text
    assert "the most any other law applied is 100 N m" in text and "not compared on equal torque" in text, text
    # a lead over INFTSMC is named only where the numbers show one (here 0.1 s from rest: ρ̂ and INFTSMC's
    # late RMSE as they come; the sentence must follow them either way)
    lead = (prof["rows"]["inftsmc_redundant"]["tuned_heldout"]["rmse_late"]["median"]
            < prof["rows"]["inftsmc"]["tuned_heldout"]["rmse_late"]["median"])
    assert ("its lead over tuned INFTSMC" in text) == lead, text
    for law, v in (("inftsmc_redundant", 1e-4), ("inftsmc", 2e-3)):  # a synthetic lead: 1e-4 against 2e-3 rad
        prof["rows"][law]["tuned_heldout"]["rmse_late"]["median"] = v
    text = tuned._torque_sentence(prof)
    assert "its lead over tuned INFTSMC (late RMSE 1.00e-04 against 2.00e-03 rad, median)" in text, text
    # had it no more than another law (a synthetic 200 N m for computed torque), the sentence says so
    prof["rows"]["computed_torque"]["tuned_heldout"]["peak_tau"]["max"] = 200.0
    text = tuned._torque_sentence(prof)
    assert "no more than computed_torque" in text and "no torque advantage" in text, text


def test_budget_is_for_the_tuned_part(tmp_path, capsys):
    from ftclab.cli import main

    code = main(["reproduce", "--part", "paper", "--budget", "3", "--out", str(tmp_path / "o"),
                 "--runs-dir", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and "--budget" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


def test_every_tuning_file_of_the_tuned_part_validates_and_starts_at_the_defaults(tmp_path):
    # planning validates each generated tuning file as `ftclab tune` would, before anything runs:
    # every space inside its gain's valid range, and (start_from_base) containing the profile's gains
    import importlib.util

    from ftclab.studies.paper import tuned

    skipped: list[str] = []
    planned = tuned.plan_tuned(SCENARIOS, tmp_path, 5, skipped)
    arms = ["arm"] + (["panda"] if importlib.util.find_spec("pinocchio") else [])
    assert [(p.profile.key, p.law) for p in planned] == [(a, law) for a in arms for law in tuned.LAWS]
    from ftclab.store.runner import plan_run

    resolved = {prof.key: plan_run(SCENARIOS / prof.file).resolved["controllers"] for prof in tuned.PROFILES
                if prof.key in arms}
    for p in planned:
        assert p.spec.trials == 5 and p.spec.controller == p.law and p.spec.objectives[0].text == tuned.OBJECTIVE
        # trial 0: the profile's own gains of the law (its defaults, or the Panda scenarios' ζ, β)
        assert p.spec.start == {f"controllers.{p.law}.{g}": resolved[p.profile.key][p.law][g]
                                for g in tuned.SPACES[p.law]}
    # the held-out cases share no seed and no onset with the tuning cases
    seeds = {c["sim.seed"] for c in tuned.TUNING}
    onsets = {c["faults.0.start"] for c in tuned.TUNING}
    assert all(c["sim.seed"] not in seeds and c["faults.0.start"] not in onsets for c in tuned.HELD_OUT)
    # a scenarios directory without the profiles: each skipped with its reason, nothing planned
    empty = tmp_path / "scenarios"
    empty.mkdir()
    skipped = []
    assert tuned.plan_tuned(empty, tmp_path / "o", 5, skipped) == [] and len(skipped) == len(tuned.PROFILES)
    assert "profiles/arm_realistic.toml" in skipped[0]
