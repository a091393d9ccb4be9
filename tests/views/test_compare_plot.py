"""compare --plot shades the late window over which rmse_late is averaged, and names it in the legend.

The band drawn is checked against the stored metric: the RMSE of the logged e over the rows inside the
band is metrics.json's rmse_late, so the band is the metric's window, not a copy of its definition.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ftclab.store.reader import Run
from helpers import ROOT

pytest.importorskip("matplotlib")

#: 1.5 s with a 0.5 s late window: the window (1.0-1.5 s) is a third of the run, so a band over the
#: whole run (or the default 5 s window, wider than the run) would not pass
DURATION, WINDOW = 1.5, 0.5


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    from ftclab.cli import main

    runs = tmp_path_factory.mktemp("late") / "runs"
    assert main(["run", str(ROOT / "scenarios" / "fault.toml"), "--set", f"sim.duration={DURATION}",
                 "--set", f"metrics.late_window={WINDOW}", "--runs-dir", str(runs), "-q", "--json"]) == 0
    (d,) = [p for p in runs.iterdir() if not p.name.startswith(".")]
    return Run(d.name, d).load()


def spans_drawn(monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, float, str | None]]:
    """Every axvspan the plot draws: (start, end, legend label)."""
    from matplotlib.axes import Axes

    calls: list[tuple[float, float, str | None]] = []
    real = Axes.axvspan

    def spy(self: Any, xmin: float, xmax: float, *a: Any, **kw: Any) -> Any:
        calls.append((xmin, xmax, kw.get("label")))
        return real(self, xmin, xmax, *a, **kw)

    monkeypatch.setattr(Axes, "axvspan", spy)
    return calls


def check_band(rd: Run, calls: list[tuple[float, float, str | None]], panels: int) -> None:
    spans = {(a, b) for a, b, _ in calls}
    assert len(spans) == 1  # the three laws finish: one window
    (a, b), = spans
    assert sum(1 for *_, lab in calls if lab) == 1  # named once, in the legend
    label = next(lab for *_, lab in calls if lab)
    assert "rmse_late" in label and f"{WINDOW:g} s" in label
    assert len(calls) == panels
    for c in rd.controllers:
        sig = rd.signals(c)
        inside = (sig["t"] >= a) & (sig["t"] <= b)
        rmse = np.sqrt(np.mean(sig["e"][inside] ** 2, axis=0))
        want = rd.metrics[c]["per_joint"]["rmse_late"]
        assert np.allclose(rmse, want, rtol=1e-12, atol=0)  # the band holds exactly the metric's rows
        assert inside.sum() < sig["t"].size  # and not the whole run


def test_compare_plot_shades_the_late_window(cli: Any, run: Run, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    calls = spans_drawn(monkeypatch)
    code, _, err = cli("compare", str(run.path), "--plot", tmp_path / "cmp.png")
    assert code == 0, err
    check_band(run, calls, panels=4)  # e and ė of two joints
