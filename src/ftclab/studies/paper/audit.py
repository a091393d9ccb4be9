"""The audit: the continuous-mode runs beside the 1 kHz sampled controller, per controller."""

from __future__ import annotations

from typing import Any

from ftclab.studies.paper.runs import JobRun, controller_metrics, status_text, tail


def audit(cont: JobRun | None, samp: JobRun | None) -> dict[str, Any] | None:
    """Continuous versus sampled mode of one scenario: per controller, the error metrics side by side."""
    if cont is None or samp is None:
        return None
    rows = {}
    for lab in cont.labels():
        if lab not in samp.labels():
            continue
        a, b = controller_metrics(cont, lab), controller_metrics(samp, lab)
        ta, tb = tail(a), tail(b)
        row = {"status": [status_text(a), status_text(b)], "tail": [ta, tb],
               "tail_ratio": [(y / x) if (x and y is not None) else None for x, y in zip(ta, tb)],
               "rmse": [(a.get("overall") or {}).get("rmse"), (b.get("overall") or {}).get("rmse")],
               "max_after_fault": [(a.get("overall") or {}).get("max_abs_e_after_fault"),
                                   (b.get("overall") or {}).get("max_abs_e_after_fault")],
               "peak_u": [(a.get("overall") or {}).get("peak_u"), (b.get("overall") or {}).get("peak_u")],
               "lambda_final": [(a.get("overall") or {}).get("lambda_hat_final"),
                                (b.get("overall") or {}).get("lambda_hat_final")],
               "rho_final": [(a.get("overall") or {}).get("rho_hat_final"),
                             (b.get("overall") or {}).get("rho_hat_final")]}
        rows[lab] = row
    sim = samp.resolved.get("sim") or {}
    return {"scenario": cont.resolved.get("name"), "runs": [cont.id, samp.id], "rows": rows,
            "control_period": sim.get("control_period"), "step": sim.get("step")}
