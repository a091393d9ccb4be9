"""Preloaded by the forkserver of a campaign's local workers: the numeric stack and the kernel.

The forkserver is a fresh, single-threaded process; it imports this module once, then forks every
worker process from itself, so the workers start with numba, pydantic and the compiled kernel
already loaded (forking a process without threads is safe with numba; forking the campaign's own
process, which has threads, would not be). Nothing here may raise: a failure only means the
workers load what they need themselves.
"""

from __future__ import annotations

import gc


def _warm() -> None:
    from ftclab.sim.scenario import parse_scenario
    from ftclab.studies.campaign.workers import prepare

    data = {
        "name": "preload",
        "sim": {"duration": 0.001},
        "plant": {"model": "two_link_tool"},
        "reference": {"kind": "sinusoid", "offset": [0.33, 0.41], "amplitude": [0.1, 0.1],
                      "omega": [3.0, 3.0], "phase": [0.54, 2.1108]},
        "disturbance": {"kind": "paper_eq40"},
        "faults": [{"joint": 2, "kind": "additive_acceleration", "expression": "-0.2*u2", "start": 0.0}],
        "controllers": {"inftsmc": {}},
    }
    sc, ctrls = parse_scenario(data)
    # Not full: the forkserver's preload is the campaign's critical path (every worker waits for it)
    # and most campaigns log metrics only; a log = "full" worker imports the run writer and MCAP
    # (~0.05 s) in its own initializer, in parallel with the other workers.
    prepare((sc, ctrls, ()), full=False)


try:
    _warm()
except Exception:  # pragma: no cover - the workers will load the kernel themselves
    pass
gc.collect()
gc.freeze()
