"""The paper's error figures shade the late window that rmse_late averages over (and ė's do not).

The run and the checks are compare --plot's (tests/views/test_compare_plot.py): the band drawn holds
exactly the rows whose RMSE is the stored rmse_late.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from ftclab.store.reader import Run
from views.test_compare_plot import check_band, run, spans_drawn  # noqa: F401  (run: the module's fixture)


def test_paper_error_figure_shades_it_too(run: Run, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from ftclab.store.reader import recompute_metrics
    from ftclab.studies.paper.figures import error_figure
    from ftclab.studies.paper.runs import JobRun

    job_run = JobRun(None, run.load(signals=True), recompute_metrics(run))  # type: ignore[arg-type]
    calls = spans_drawn(monkeypatch)
    error_figure(job_run, run.controllers, "e", tmp_path / "fig5.png", "Figure 5")
    check_band(run, calls, panels=4)  # e and |e| of two joints
    calls.clear()
    error_figure(job_run, run.controllers, "e_dot", tmp_path / "fig6.png", "Figure 6")
    assert calls == []  # rmse_late is of e: the ė figure has no band


def _study(key: str, effect: str, xs: list[float], other: str | None = None) -> dict:
    """A realism study's result as study_result gives it: per point the swept values, each law's worst
    late RMSE (None: did not finish) and claim 2's verdict."""
    from ftclab.studies.paper.realism import PAPER

    points = []
    for lev in ([0.0, 1e-4] if other else [None]):
        for i, x in enumerate(xs):
            laws = {lab: {"tail_max": (None if lab == "inftsmc" and i == 0 else 1e-3 * (k + 1) * (i + 1))}
                    for k, lab in enumerate(("inftsmc", "nftsmc", "ntsmc", "sta"))}
            points.append({"x": {key: x, **({other: lev} if other else {})}, "laws": laws,
                           "holds": {PAPER: i > 1}})
    return {"arm": "paper arm", "effect": effect, "keys": [key, *([other] if other else [])], "points": points,
            "thresholds": {PAPER: {"sentence": f"holds from {xs[2]:g}"}}}


def test_realism_figure_is_a_grid_with_units_on_every_axis(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Five studies: two columns of panels (a row of five was 2310 × 429 px, unreadable scaled to a page),
    every axis labelled with its unit, the legend in the spare sixth cell."""
    from ftclab.studies.paper import figures, realism_section

    results = [_study("actuators.torque_limit", "torque limit", [50.0, 200.0, 1e3, 1e4]),
               _study("sim.control_period", "controller period", [1e-4, 1e-3, 2e-3, 5e-3]),
               _study("model.me", "model error", [2.1, 3.0, 3.9, 4.5]),
               _study("sensor.resolution_q", "encoder", [1e-5, 1e-4, 1e-3, 2e-3], other="sensor.noise_q"),
               _study("actuators.time_constant", "actuator lag", [0.0, 0.005, 0.01, 0.02])]
    seen = {}
    real = figures._save

    def keep(fig, path):  # noqa: ANN001 - the figure as drawn, before it is written
        seen[path.name] = fig
        w, h = fig.get_size_inches()
        seen["px"] = (w * fig.dpi, h * fig.dpi)
        seen["axes"] = [(ax.get_position().x0, ax.get_xlabel(), ax.get_ylabel(), ax.axison) for ax in fig.axes]
        return real(fig, path)

    monkeypatch.setattr(figures, "_save", keep)
    (path,) = realism_section.realism_figures(tmp_path, results)
    assert path.name == "fig_realism_arm.png" and path.stat().st_size > 10_000  # drawn: a blank canvas of that size saves as 8 kB
    drawn = [a for a in seen["axes"] if a[3]]
    assert len(drawn) == 5 and len(seen["axes"]) == 6  # five panels and the legend's cell
    assert len({round(x0, 2) for x0, *_ in drawn}) == 2  # two columns
    w, h = seen["px"]
    assert w < 1300 and h > w  # narrow enough for a page, the panels stacked three high
    for _, xlabel, ylabel, _ in drawn:
        assert xlabel.endswith("]") and "[" in xlabel, xlabel  # a unit ([-] for a pure number)
        assert ylabel == "worst joint's late RMSE [rad]"
