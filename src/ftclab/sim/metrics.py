"""Metrics of one controller's run, from its logged arrays (so they can be recomputed from a log).

Integrals of the error use the trapezoid rule on the log grid. Per-joint values are lists indexed by
joint; "overall" values combine joints (RMSE over all joints and samples, sums of integrals, maxima).

The torque metrics are of interval means, not of samples: a logged row of u (the command) and of τ
(the torque the plant received, after faults, limits and actuators) after t = 0 is its mean over the
logging interval that ends at the row, and tau_energy the kernel's running ∫τ² dt
(:data:`ftclab.sim.engine.ALWAYS`). peak_u is the largest |u| of those rows (what the controller asked
for; the t = 0 row is the first command itself); energy and chattering are of what the plant received:
energy the final tau_energy, ∫τ² dt by the RK4 quadrature over every step, which switching within a row
does not hide (Σ τ̄² Δt of the means would: it is ≤ ∫τ² dt), chattering the total variation of the τ
rows per second (switching faster than the log period averages out within a row). A log written before
tau_energy existed gets the definitions of its time: the trapezoid of u² and the variation of u.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ftclab.sim import signals as sg


@dataclass(frozen=True)
class MetricInfo:
    """How a metric is named and shown wherever metrics are printed, plotted or chosen."""

    label: str  # as ``ftclab compare`` names its row
    unit: str  # as printed after the value ("" when it has none)
    lower_better: bool  # a lower value is better (False also when there is no better: status, estimates)
    sci: bool = False  # shown in scientific notation (values span decades)
    scope: Literal["overall", "top"] = "overall"  # in metrics["overall"], or at the top of a controller's metrics
    report_label: str = ""  # the campaign reports' name when it is not ``label`` (they say "tail RMSE")

    @property
    def campaign_label(self) -> str:
        """The name in a campaign's summary.md, plots and statistics tables."""
        return self.report_label or self.label


#: Every metric of a controller's run, in the order ``ftclab compare`` shows them.
METRICS: dict[str, MetricInfo] = {
    "status": MetricInfo("status", "", False, scope="top"),
    "t_stop": MetricInfo("simulated", "s", False, scope="top"),
    "rmse": MetricInfo("RMSE", "rad", True, True),
    "rmse_late": MetricInfo("RMSE late", "rad", True, True, report_label="tail RMSE"),
    "max_abs_e": MetricInfo("max |e|", "rad", True, True),
    "max_abs_e_after_fault": MetricInfo("max |e| after fault", "rad", True, True),
    "iae": MetricInfo("IAE", "rad s", True, True),
    "ise": MetricInfo("ISE", "rad² s", True, True),
    "settling_time": MetricInfo("settling time", "s", True),
    # peak of the command u, energy and chattering of the applied τ, all of interval means (module docstring)
    "peak_u": MetricInfo("peak |u|", "N m", True),
    "energy": MetricInfo("∫τ² dt", "N² m² s", True),
    "chattering": MetricInfo("chattering of τ", "N m/s", True),
    "lambda_hat_final": MetricInfo("Λ̂ final", "", False),  # one value per joint
    "rho_hat_final": MetricInfo("ρ̂ final", "", False),
    "wall_time": MetricInfo("wall time", "s", True, scope="top"),
}
#: The scalar metrics of metrics["overall"] a sweep may summarise, in the column order of a
#: campaign's table (a file format: append, never reorder).
OVERALL_METRICS = ("rmse", "rmse_late", "iae", "ise", "max_abs_e", "max_abs_e_after_fault", "settling_time",
                   "peak_u", "energy", "chattering")
#: Metrics also given per joint (metrics["per_joint"][key][j]) in tables and campaign columns.
PER_JOINT = ("rmse", "rmse_late", "max_abs_e_after_fault", "settling_time", "peak_u")


def _trapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    if t.size < 2:
        return np.zeros(y.shape[1:])
    dt = np.diff(t)
    return np.einsum("i,i...->...", dt, 0.5 * (y[1:] + y[:-1]))


def _settling(t: np.ndarray, e: np.ndarray, band: float) -> list[float | None]:
    """Time after which |e_i| stays inside the band to the end of the run (None: never)."""
    out: list[float | None] = []
    for i in range(e.shape[1]):
        outside = np.nonzero(np.abs(e[:, i]) >= band)[0]
        if outside.size == 0:
            out.append(float(t[0]) if t.size else None)
        elif outside[-1] == e.shape[0] - 1:
            out.append(None)
        else:
            out.append(float(t[outside[-1] + 1]))
    return out


def _clean(x: Any) -> Any:
    """JSON-safe: non-finite floats become None; arrays become lists."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def limit_events(t: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 stop: tuple[float, int, float] | None = None) -> dict[str, Any]:
    """Where q (k, n) rad at times t (k,) s left the position limits lower, upper (n,) rad.

    Returns {"first": event | None, "worst": event | None, "per_joint": (n,) most rad beyond, 0 if
    never}, an event being {"t": s, "joint": 1-based, "by": rad beyond the limit, "limit": "lower" |
    "upper"}. ``stop``: (t, joint 0-based, signed excess) of the step that stopped an enforced run
    (between two logged samples: the first event then).
    """
    above = q - upper
    below = lower - q
    beyond = np.maximum(np.maximum(above, below), 0.0) if q.size else np.zeros((0, lower.shape[0]))

    def event(i: int, j: int) -> dict[str, Any]:
        return {"t": float(t[i]), "joint": j + 1, "by": float(beyond[i, j]),
                "limit": "upper" if above[i, j] > 0 else "lower"}

    out: dict[str, Any] = {"first": None, "worst": None,
                           "per_joint": beyond.max(axis=0) if beyond.shape[0] else np.zeros(lower.shape[0])}
    hits = np.argwhere(beyond > 0.0)
    if hits.size:
        i, j = hits[0]
        out["first"] = event(int(i), int(j))
        i, j = np.unravel_index(int(np.argmax(beyond)), beyond.shape)
        out["worst"] = event(int(i), int(j))
    if stop is not None:
        ts, js, by = stop
        ev = {"t": ts, "joint": js + 1, "by": abs(by), "limit": "upper" if by > 0 else "lower"}
        out["first"] = ev if out["first"] is None or ts < out["first"]["t"] else out["first"]
        if out["worst"] is None or abs(by) > out["worst"]["by"]:
            out["worst"] = ev
        out["per_joint"][js] = max(out["per_joint"][js], abs(by))
    return out


def late_rows(t: np.ndarray, *, status: str, duration: float, late_window: float = 5.0) -> np.ndarray:
    """The rows ``rmse_late`` averages over, (k,) bool of t (k,) s: those of the run's last ``late_window``
    seconds. A run that stopped early (status not "ok", e.g. diverged) has no late window of its own: it
    is the scenario's last ``late_window`` s, which such a run never reached, so its late metrics are
    undefined (None), not those of the moments before it blew up."""
    return t >= (t[-1] - late_window) if status == "ok" else t >= duration - late_window


def late_span(t: np.ndarray, *, status: str, duration: float, late_window: float = 5.0) -> tuple[float, float] | None:
    """(first, last) logged time of :func:`late_rows`, s; None when the window holds no row (what a plot shades)."""
    rows = late_rows(t, status=status, duration=duration, late_window=late_window) if t.size else t.astype(bool)
    if not rows.any():
        return None
    sel = t[rows]
    return float(sel[0]), float(sel[-1])


def compute_metrics(
    t: np.ndarray,
    signals: dict[str, np.ndarray],
    *,
    status: str,
    t_stop: float,
    duration: float,
    fault_starts: tuple[float, ...] = (),
    late_window: float = 5.0,
    settle_band: float = 1e-2,
    position_limits: tuple[np.ndarray, np.ndarray] | None = None,
    limit_stop: tuple[float, int, float] | None = None,
) -> dict[str, Any]:
    """Metrics of one run. t: (k,) s; signals as in Result. Units: rad, N m, s.

    peak_u: max |u| over the logged rows, N m; energy: tau_energy at the last row (∫τ² dt from 0, the
    RK4 quadrature; without that signal the trapezoid of u²), N² m² s; chattering: Σ |Δτ| over the
    rows (of u without tau_energy) / the logged time span, N m/s (u, τ: the interval means, see the
    module docstring).

    position_limits: (lower, upper) (n,) rad of a plant that has them (a urdf arm): metrics["limits"]
    says when, which joint and by how much q left them (:func:`limit_events`, from the logged q and
    ``limit_stop``, the step that stopped an enforced run) and the most, rad ("max", 0 when within);
    per_joint["limit_violation"] the most per joint.
    """
    e = signals[sg.E.name]
    ed = signals[sg.E_DOT.name]
    u = signals[sg.U.name]
    acted = sg.TAU_ENERGY.name in signals  # a log of interval means: energy and chattering of what acted
    w = signals[sg.TAU.name] if acted else u
    k = t.size
    out: dict[str, Any] = {"status": status, "t_stop": t_stop, "duration": duration, "samples": int(k)}
    if k == 0:
        return _clean(out)
    late = late_rows(t, status=status, duration=duration, late_window=late_window)
    e_late = e[late]
    pj: dict[str, Any] = {
        "rmse": np.sqrt(np.mean(e**2, axis=0)),
        "rmse_late": np.sqrt(np.mean(e_late**2, axis=0)) if e_late.size else [math.nan] * e.shape[1],
        "rmse_e_dot": np.sqrt(np.mean(ed**2, axis=0)),
        "iae": _trapz(np.abs(e), t),
        "ise": _trapz(e**2, t),
        # A run that stopped early has not settled, whatever its last samples show.
        "settling_time": _settling(t, e, settle_band) if status == "ok" else [None] * e.shape[1],
        "peak_u": np.max(np.abs(u), axis=0),
        "energy": signals[sg.TAU_ENERGY.name][-1] if acted else _trapz(u**2, t),
        "chattering": (np.sum(np.abs(np.diff(w, axis=0)), axis=0) / max(t[-1] - t[0], 1e-12))
        if k > 1 else np.zeros(u.shape[1]),
    }
    if fault_starts:
        after = t >= min(fault_starts)
        pj["max_abs_e_after_fault"] = np.max(np.abs(e[after]), axis=0) if after.any() else [math.nan] * e.shape[1]
    out["per_joint"] = pj
    overall: dict[str, Any] = {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "rmse_late": float(np.sqrt(np.mean(e_late**2))) if e_late.size else math.nan,
        "iae": float(np.sum(pj["iae"])),
        "ise": float(np.sum(pj["ise"])),
        "max_abs_e": float(np.max(np.abs(e))),
        "peak_u": float(np.max(pj["peak_u"])),
        "energy": float(np.sum(pj["energy"])),
        "chattering": float(np.sum(pj["chattering"])),
    }
    st = pj["settling_time"]
    overall["settling_time"] = None if any(v is None for v in st) else max(st)
    if fault_starts:
        after = np.asarray(pj["max_abs_e_after_fault"], dtype=float)
        overall["max_abs_e_after_fault"] = float(np.max(after)) if np.all(np.isfinite(after)) else math.nan
    if position_limits is not None:
        ev = limit_events(t, signals[sg.Q.name], position_limits[0], position_limits[1], limit_stop)
        pj["limit_violation"] = ev.pop("per_joint")
        ev["max"] = float(np.max(pj["limit_violation"])) if pj["limit_violation"].size else 0.0
        out["limits"] = ev
    if sg.LAMBDA_HAT.name in signals:
        overall["lambda_hat_final"] = signals[sg.LAMBDA_HAT.name][-1].tolist()
    if sg.RHO_HAT.name in signals:
        overall["rho_hat_final"] = signals[sg.RHO_HAT.name][-1].tolist()
    out["overall"] = overall
    return _clean(out)


def result_metrics(result, spec) -> dict[str, Any]:
    """Metrics of an engine Result (duck-typed to avoid importing the engine here)."""
    return compute_metrics(
        result.t,
        result.signals,
        status=result.status,
        t_stop=result.t_stop,
        duration=spec.duration,
        fault_starts=result.fault_starts,
        late_window=spec.late_window,
        settle_band=spec.settle_band,
        position_limits=spec.position_limits,
        limit_stop=getattr(result, "limit_stop", None),
    )
