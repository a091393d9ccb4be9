"""The 'beyond the paper' study: claim 2's verdict over a campaign, point by point.

A real (short) campaign of the shipped torque-limit sweep's first and last points, judged by
ftclab.studies.paper.realism, must give the verdicts that claims.check_claim2 gives on each point's
metrics read back by hand, on the paper's arm and on the Panda (7 joints); the shipped beyond_*
sweeps must all be valid; the threshold along a swept key is checked on hand-made verdicts whose
answer is known by construction.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from ftclab.studies.paper.claims import check_claim2
from ftclab.studies.paper.jobs import STUDIES
from ftclab.studies.paper.realism import PAPER_BASELINES, PointVerdict, Threshold, summary, threshold, verdicts
from ftclab.studies.paper.realism_section import study_lines, study_result

ROOT = Path(__file__).resolve().parents[2]
SWEEPS = sorted((ROOT / "scenarios" / "sweeps").glob("beyond_*.toml"))
EFFECTS = ("torque_limit", "period", "mismatch", "encoder", "lag")


def test_the_shipped_study_sweeps_are_valid(capsys: pytest.CaptureFixture[str]) -> None:
    from ftclab.cli.root import main

    # the five effects on the paper's arm and the same five on the Panda, by the names reproduce runs
    assert [f.stem for f in SWEEPS] == sorted([f"beyond_{e}" for e in EFFECTS] + [f"beyond_panda_{e}" for e in EFFECTS])
    for f in SWEEPS:
        if "panda" in f.stem:
            pytest.importorskip("pinocchio")
        assert main(["sweep", str(f), "--dry-run"]) == 0, capsys.readouterr().err
        assert "all valid" in capsys.readouterr().out


def _campaign(tmp_path: Path, sweep: str, tail: str, capsys: pytest.CaptureFixture[str]) -> Path:
    """A shipped sweep's header (its base scenario) with ``tail`` for [set] and [grid], run; its directory."""
    from ftclab.cli.root import main

    f = tmp_path / "s.toml"
    head = (ROOT / "scenarios" / "sweeps" / f"{sweep}.toml").read_text().split("[set]")[0].split("[grid]")[0]
    f.write_text(head.replace('base = "../', f'base = "{(ROOT / "scenarios").as_posix()}/') + tail, encoding="utf-8")
    code = main(["sweep", str(f), "--runs-dir", str(tmp_path / "runs"), "--json", "-q", "--workers", "2"])
    out, err = capsys.readouterr()
    assert code == 0, err
    return Path(json.loads(out)["dir"])


def _records(cdir: Path) -> list[dict]:
    return sorted((json.loads(x) for x in (cdir / "points.jsonl").read_text().splitlines()), key=lambda r: r["point"])


def _same_as_check_claim2(cdir: Path, modern: tuple[str, ...]) -> list[PointVerdict]:
    vs = verdicts(cdir)
    assert [v.point for v in vs] == [0, 1]
    for v, rec in zip(vs, _records(cdir)):
        m = rec["metrics"]
        assert v.holds["paper baselines"] == check_claim2(m["inftsmc"], {b: m[b] for b in PAPER_BASELINES})[0]
        for b in modern:
            assert v.holds[b] == check_claim2(m["inftsmc"], {b: m[b]})[0]
        assert v.inftsmc_status == m["inftsmc"]["status"]
        assert v.inftsmc_tail == m["inftsmc"]["per_joint"]["rmse_late"]
    return vs


def _lines(cdir: Path, key: str) -> str:
    """The study as the report and docs/beyond.md write it."""
    return "\n".join(study_lines(study_result(next(s for s in STUDIES if s.key == key), cdir)))


def test_verdicts_are_claim_2_on_each_point(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # 200 N m: INFTSMC diverges on the fault (it needs ~1e4 N m); 5e4 N m: it never saturates
    cdir = _campaign(tmp_path, "beyond_torque_limit", '[set]\n"sim.duration" = 2.0\n"metrics.late_window" = 0.5\n\n'
                     '[grid]\n"actuators.torque_limit" = [[200.0, 200.0], [50000.0, 50000.0]]\n', capsys)
    vs = _same_as_check_claim2(cdir, ("sta", "asta", "fixed_time_ntsm"))
    assert vs[0].inftsmc_status == "diverged" and vs[0].holds["paper baselines"] is False
    assert vs[1].inftsmc_status == "ok"
    text = _lines(cdir, "beyond_torque_limit")
    assert "| torque limit [N m] | INFTSMC worst late RMSE [rad] |" in text
    assert f"| [200×2] | diverged at {vs[0].inftsmc_t_stop:.2f} s |" in text
    assert "- against NTSMC and NFTSMC: " in text and "In one sentence: claim 2 " in text
    assert summary(vs, "paper baselines").startswith(("holds for [50000×2]", "holds nowhere"))


def test_verdicts_on_the_panda(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pinocchio")
    # half the URDF's effort limits: INFTSMC diverges within 0.5 s of the fault (measured: at 1.49 s,
    # docs/beyond.md); the URDF's own limits: it finishes. 2 s with the late window after 1.5 s is enough
    # for both and keeps the test short.
    cdir = _campaign(tmp_path, "beyond_panda_torque_limit",
                     '[set]\n"sim.duration" = 2.0\n"metrics.late_window" = 0.5\n\n[grid]\n"actuators.torque_limit" = '
                     '[[43.5, 43.5, 43.5, 43.5, 6.0, 6.0, 6.0], [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]]\n', capsys)
    vs = _same_as_check_claim2(cdir, ("sta", "asta", "fixed_time_ntsm"))
    assert vs[0].inftsmc_status == "diverged" and vs[0].holds["paper baselines"] is False
    assert vs[1].inftsmc_status == "ok"
    tail = vs[1].inftsmc_tail
    assert len(tail) == 7 and vs[1].worst_tail == max(tail) and tail[vs[1].worst_joint - 1] == max(tail)
    assert vs[0].worst_joint is None  # a diverged run has no late RMSE on any joint
    assert vs[0].inftsmc_t_stop == _records(cdir)[0]["metrics"]["inftsmc"]["t_stop"] < 2.0
    text = _lines(cdir, "beyond_panda_torque_limit")
    # seven joints: the worst one, named; the limits shown as runs of equal elements
    assert "| torque limit [N m] | INFTSMC worst late RMSE [rad] |" in text
    assert f"| [87×4, 12×3] | {max(tail):.2e} (j{vs[1].worst_joint}) |" in text
    assert f"| [43.5×4, 6×3] | diverged at {vs[0].inftsmc_t_stop:.2f} s |" in text
    assert vs[0].min_ratio["paper baselines"] is None  # no ratio to a diverged INFTSMC
    # at the URDF's limits INFTSMC's late RMSE is far below the paper's baselines' on every joint
    # (measured: the smallest ratio 1.6e4, the criterion 10), so the limit is where claim 2 switches
    assert vs[1].holds["paper baselines"] is True and vs[1].min_ratio["paper baselines"] >= 10
    th = threshold(vs, "paper baselines", "actuators.torque_limit")
    assert (th.kind, th.first_failed, th.last_held) == ("above", [43.5] * 4 + [6.0] * 3, [87.0] * 4 + [12.0] * 3)


# --- the threshold along one key, on hand-made verdicts ---------------------------------------------

def _vs(key: str, pairs: list[tuple[object, bool | None]], comparison: str = "paper baselines") -> list[PointVerdict]:
    """One PointVerdict per (raw value, verdict), shown with 3 significant digits like verdicts() does."""
    return [PointVerdict(i, {key: f"{x:.3g}" if isinstance(x, float) else str(x)}, "ok", [1e-7, 2e-7],
                         {comparison: h}, raw={key: x}) for i, (x, h) in enumerate(pairs)]


def _th(key: str, pairs: list[tuple[object, bool | None]]) -> Threshold:
    return threshold(_vs(key, pairs), "paper baselines", key)


def test_threshold_when_it_holds_at_small_values():
    # a controller period: holds up to 1 ms, fails from 2 ms
    th = _th("sim.control_period", [(1e-4, True), (5e-4, True), (1e-3, True), (2e-3, False), (5e-3, False)])
    assert (th.kind, th.last_held, th.first_failed) == ("below", 1e-3, 2e-3)
    assert th.sentence() == "holds for control period ≤ 1 ms; fails from 2 ms"
    assert th.requirement() == "control period ≤ 1 ms (it fails at 2 ms)"


def test_threshold_when_it_holds_at_large_values_and_the_points_are_not_in_order():
    # a torque limit, the points listed out of order: sorted by value it fails up to 5000 and holds from 1e4
    th = _th("actuators.torque_limit", [(1e4, True), (50.0, False), (5e4, True), (5e3, False), (2e4, True)])
    assert (th.kind, th.first_failed, th.last_held) == ("above", 5e3, 1e4)
    assert th.held == (1e4, 2e4, 5e4) and th.failed == (50.0, 5e3)
    assert th.sentence() == "fails for torque limit ≤ 5000 N m; holds from 10000 N m"
    assert th.requirement() == "torque limit ≥ 10000 N m (it fails at 5000 N m)"


def test_threshold_orders_lists_element_by_element():
    # torque limits scaled on every joint, given as lists; [3, 1] < [6, 2] < [12, 4]
    th = _th("tl", [([12.0, 4.0], True), ([3.0, 1.0], False), ([6.0, 2.0], True)])
    assert (th.kind, th.first_failed, th.last_held) == ("above", [3.0, 1.0], [6.0, 2.0])
    assert th.sentence() == "fails for tl ≤ [3, 1]; holds from [6, 2]"
    # the same limit on every joint is said once, with its unit
    th = _th("actuators.torque_limit", [([50.0, 50.0], False), ([1e4, 1e4], True)])
    assert th.sentence() == "fails for torque limit ≤ 50 N m; holds from 10000 N m"
    lag = _th("actuators.time_constant", [(0.0, True), (1e-3, False)])
    assert lag.sentence() == "holds only without actuator lag; fails from 1 ms"
    assert lag.requirement() == "no actuator lag (it fails at 1 ms)"


def test_an_encoder_threshold_is_said_in_counts():
    # resolution 2π/2^k rad: 2^16 counts holds, 2^12 fails (the coarser resolution is the larger value)
    th = _th("sensor.resolution_q", [(2 * math.pi / 2**16, True), (2 * math.pi / 2**12, False)])
    assert th.kind == "below"
    assert th.sentence() == "holds down to 2^16 counts/rev; fails from 2^12 counts/rev and coarser"
    assert th.requirement() == "an encoder of at least 2^16 counts/rev (it fails at 2^12 counts/rev)"
    # the other way round (holds only when coarse): a bound from above, still in counts
    coarse = _th("sensor.resolution_q", [(2 * math.pi / 2**16, False), (2 * math.pi / 2**12, True)])
    assert coarse.kind == "above"
    assert coarse.requirement() == "an encoder of at most 2^12 counts/rev (it fails at 2^16 counts/rev)"


def test_no_threshold_when_the_verdict_switches_twice_or_never():
    twice = _th("x", [(1.0, True), (2.0, False), (3.0, True)])
    assert (twice.kind, twice.held, twice.failed) == ("mixed", (1.0, 3.0), (2.0,))
    assert twice.sentence() == "holds at 1, 3; fails at 2"
    assert _th("x", [(1.0, True), (2.0, True)]).sentence() == "holds at every level swept"
    assert _th("x", [(1.0, True), (2.0, True)]).requirement() is None
    never = _th("x", [(2.0, False), (1.0, False)])
    assert never.kind == "fails" and never.requirement() is None  # no level is enough: the report says "lost"
    assert _th("x", [(1.0, None), (2.0, None)]).kind == "open"
    # a level where nothing could be judged is said, not dropped
    some = _th("x", [(1.0, True), (2.0, None), (3.0, None)])
    assert some.kind == "holds" and some.undecided == (2.0, 3.0)
    assert some.sentence() == "holds at every level swept; not judged at 2, 3"


def test_undecided_points_do_not_move_the_threshold():
    # the undecided point at 2 lies between the last holding (1) and the first failing (3)
    th = _th("x", [(1.0, True), (2.0, None), (3.0, False), (4.0, None), (5.0, False)])
    assert (th.kind, th.last_held, th.first_failed) == ("below", 1.0, 3.0)


def test_a_level_holds_only_when_every_point_at_it_holds():
    # two noise levels at each resolution: a resolution holds only if it holds at both noise levels
    def grid(at_2: tuple[bool, bool]) -> list[PointVerdict]:
        pts = [(1.0, True, True), (2.0, *at_2), (3.0, False, False)]
        return [PointVerdict(2 * i + j, {"res": f"{r:.3g}", "noise": str(j)}, "ok", [], {"c": h},
                             raw={"res": r, "noise": j})
                for i, (r, *hs) in enumerate(pts) for j, h in enumerate(hs)]
    th = threshold(grid((True, True)), "c", "res")
    assert (th.kind, th.last_held, th.first_failed) == ("below", 2.0, 3.0)
    th = threshold(grid((True, False)), "c", "res")
    assert (th.kind, th.last_held, th.first_failed) == ("below", 1.0, 2.0)


def test_no_threshold_over_values_that_cannot_be_ordered():
    vs = _vs("sim.mode", [("continuous", True), ("sampled", False)])
    assert threshold(vs, "paper baselines", "sim.mode").kind == "unordered"
    assert threshold(vs, "paper baselines", "not.swept").kind == "unordered"
