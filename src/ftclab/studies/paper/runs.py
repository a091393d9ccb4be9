"""A finished run of the reproduction, read back from its MCAP log, and its per-controller metrics."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ftclab.studies.paper.jobs import Job

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from ftclab.store.reader import Run


@dataclass
class JobRun:
    """One job's run as the reproduction reads it (through ``store.reader``): log, metrics recomputed from it."""

    job: Job
    data: "Run"
    metrics: dict[str, Any]

    @property
    def id(self) -> str:
        return self.data.run_id

    @property
    def resolved(self) -> dict[str, Any]:
        return self.data.resolved

    def labels(self, ctype: str | None = None) -> list[str]:
        ctrls = self.resolved.get("controllers") or {}
        return [lab for lab, c in ctrls.items() if ctype is None or c.get("type", lab) == ctype]

    def label(self, ctype: str) -> str | None:
        found = self.labels(ctype)
        return found[0] if found else None

    def params(self, label: str) -> dict[str, Any]:
        return dict((self.resolved.get("controllers") or {}).get(label) or {})

    def sig(self, label: str) -> dict[str, "np.ndarray"]:
        return self.data.log.controllers[label]

    @property
    def late_window(self) -> float:
        return float((self.resolved.get("metrics") or {}).get("late_window", 5.0))

    @property
    def settle_band(self) -> float:
        return float((self.resolved.get("metrics") or {}).get("settle_band", 1e-2))

    @property
    def duration(self) -> float:
        return float((self.resolved.get("sim") or {}).get("duration", 0.0))

    @property
    def mode(self) -> str:
        return str((self.resolved.get("sim") or {}).get("mode", "continuous"))

    def fault_starts(self) -> list[float]:
        return [float(f.get("start", 0.0)) for f in self.resolved.get("faults") or []]


def read_run(job: Job, run_dir: Path) -> JobRun:
    """Read a run from its directory: the MCAP log, and the metrics recomputed from it."""
    from ftclab.store import runstore as rs
    from ftclab.store.reader import Run, recompute_metrics

    rd = Run(run_dir.name, run_dir, manifest=rs.read_manifest(run_dir)).load(signals=True)
    return JobRun(job, rd, recompute_metrics(rd))


def controller_metrics(run: JobRun | None, label: str | None) -> dict[str, Any]:
    if run is None or label is None:
        return {}
    return run.metrics.get(label) or {}


def tail(m: dict[str, Any]) -> list[float | None]:
    """Late RMSE per joint, rad (None when undefined, e.g. a diverged run)."""
    v = (m.get("per_joint") or {}).get("rmse_late") or []
    return [None if x is None or not math.isfinite(x) else float(x) for x in v]


def settle(m: dict[str, Any]) -> float | None:
    v = (m.get("overall") or {}).get("settling_time")
    return None if v is None else float(v)



def status_text(m: dict[str, Any]) -> str:
    st = m.get("status", "?")
    if st == "ok":
        return "ok"
    if st == "diverged":
        return f"diverged at {m.get('t_stop', 0):.3g} s"
    return str(st)
