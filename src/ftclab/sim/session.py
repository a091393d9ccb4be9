"""The one loop from specs to results: simulate each controller, then compute its metrics.

The runner (streaming to a log), the campaign workers (metrics only), the bench and the tests all
go through :func:`simulate_all`, so every consumer gets the same numbers the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

from ftclab.sim.build import SimSpec
from ftclab.sim.engine import ChunkCallback, Result, simulate
from ftclab.sim.metrics import result_metrics


@dataclass
class ControllerOutcome:
    """One controller of a scenario: its spec, its result (None when it was not run) and metrics."""

    spec: SimSpec
    result: Result | None
    metrics: dict[str, Any]

    @property
    def label(self) -> str:
        return self.spec.label


def not_run_metrics(spec: SimSpec) -> dict[str, Any]:
    """The metrics entry of a controller that was never started (the run was stopped before it)."""
    return {"status": "not run", "t_stop": 0.0, "duration": spec.duration, "samples": 0, "wall_time": None}


def simulate_all(
    specs: Sequence[SimSpec],
    *,
    chunk_time: float = 0.1,
    on_chunk: ChunkCallback | None = None,
    should_stop: Callable[[], bool] | None = None,
    on_start: Callable[[SimSpec, int, int], None] | None = None,
) -> Iterator[ControllerOutcome]:
    """Simulate ``specs`` one after the other, yielding each with its metrics (``wall_time`` s added).

    Once ``should_stop()`` is true, or a controller ends "interrupted", the remaining specs are
    yielded with ``result=None`` and :func:`not_run_metrics`. ``on_start(spec, index, total)`` is
    called before each simulation.
    """
    stop = should_stop or (lambda: False)
    stopped = False
    for i, spec in enumerate(specs):
        if stopped or stop():
            stopped = True
            yield ControllerOutcome(spec, None, not_run_metrics(spec))
            continue
        if on_start is not None:
            on_start(spec, i, len(specs))
        result = simulate(spec, chunk_time=chunk_time, on_chunk=on_chunk, should_stop=should_stop)
        m = result_metrics(result, spec)
        m["wall_time"] = result.wall_time
        if result.status == "interrupted":
            stopped = True
        yield ControllerOutcome(spec, result, m)
