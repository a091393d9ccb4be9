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
