"""The simulation settings: ``[sim]`` (duration, step, mode, periods, seed, bounds) and ``[metrics]``,
with the limits a run is held to: its number of steps (:data:`MAX_STEPS`) and the memory it holds
(:data:`MAX_BUFFER_BYTES`, every buffer counted by :func:`run_buffers`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import Field

from ftclab.errors import ScenarioError
from ftclab.sim.signals import KERNEL_ROWS
from ftclab.sim.scenario.table import Strict

MAX_STEPS = 1e10
"""Most RK4 steps in a run (and in a control or log period): 1e10 steps take hours (about 1e6 steps/s),
far past any useful run. It also keeps the kernel's int64 step counters and its time t = k step
exact enough: a step is then at least 1e-10 of the duration, far above float64's 2.2e-16."""
MAX_STEPS_TEXT = "1e10"

MAX_BUFFER_BYTES = 2 * 2**30
"""Most memory a run may hold in the buffers it allocates up front (:func:`run_buffers`: the logs, the
sensor noise, the actuators' delay line, ...). 2 GiB is 10^7 logged rows of the two-link arm (the
paper's 10 s run needs 10^4, 2 MB); beyond it a run is a MemoryError after validation said OK."""

# (n,) signals of a logged row the kernel writes (kernel.N_SIGNALS), from the signal table
KERNEL_SIGNALS = len(KERNEL_ROWS)
# (rows, n) arrays the metrics of a controller make at a time from its log (e², |e|, ... of
# ftclab.sim.metrics), on top of the log itself
METRICS_ARRAYS = 3


class SimConfig(Strict):
    duration: float = Field(10.0, gt=0, le=1e5, description="Simulated time, s.")
    mode: Literal["continuous", "sampled"] = Field(
        "continuous",
        description="continuous: the controller is evaluated at every RK4 stage and its states "
        "(σ1, Λ̂, ρ̂) are integrated with the plant, like the paper's simulation; sampled: a digital "
        "controller runs every control_period, its torque held (ZOH) and its states advanced by Euler.",
    )
    step: float = Field(1e-4, gt=0, le=0.1, description="RK4 step of the plant, s; duration / step is at most "
                        "1e10 steps (the paper's 10 s run is 1e5).")
    control_period: float = Field(1e-3, gt=0, description="Sampled mode: controller period, s (a multiple of step).")
    log_period: float = Field(1e-3, gt=0, description="Signals are recorded at this period, s (a multiple of step); the torques u and tau as their means over it.")
    seed: int = Field(0, ge=0, description="Seed of every random draw of the run (sensor noise).")
    divergence_bound: float = Field(
        1e6, gt=0, description="A run whose |q| or |q̇| exceeds this (rad, rad/s) stops as diverged."
    )
    enforce_position_limits: bool = Field(
        False, description="A urdf plant: a run that leaves the URDF's position limits stops there with status "
        "`limit` (off: it goes on, and the metrics report when, which joint and by how much; docs/robots.md).",
    )


class MetricsConfig(Strict):
    late_window: float = Field(5.0, gt=0, description="RMSE is also reported over the last late_window s.")
    settle_band: float = Field(1e-2, gt=0, description="Settling time: when |e_i| enters this band for good, rad.")


def sim_errors(sim: SimConfig, file: str | None) -> list[ScenarioError]:
    """The number of steps of the run and of each period, and the periods as whole multiples of the step."""
    if sim.duration / sim.step > MAX_STEPS:  # the periods would say so too: name the step once
        return [ScenarioError(
            f"{sim.step:g} s makes {sim.duration / sim.step:.3g} steps over duration = {sim.duration:g} s, more "
            f"than the {MAX_STEPS_TEXT} a run may take (the paper's 10 s run takes 1e5)", file=file, field="sim.step")]
    errors: list[ScenarioError] = []
    for name in ("duration", "control_period", "log_period"):
        value = getattr(sim, name)
        ratio = value / sim.step
        if ratio > MAX_STEPS:  # before the multiple test: a float this large is always "whole"
            errors.append(ScenarioError(f"{value:g} s is {ratio:.3g} steps of {sim.step:g} s, more than {MAX_STEPS_TEXT}",
                                        file=file, field=f"sim.{name}"))
            continue
        if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio) or round(ratio) < 1:
            errors.append(ScenarioError(f"{value:g} s must be a whole multiple of step = {sim.step:g} s",
                                        file=file, field=f"sim.{name}"))
    return errors


def limits_errors(sim: SimConfig, plant: Any, file: str | None) -> list[ScenarioError]:
    """Position limits are a URDF's: enforcing them needs a urdf plant."""
    if sim.enforce_position_limits and plant.model != "urdf":
        return [ScenarioError(f"needs the position limits of a urdf plant; this plant is {plant.model}",
                              file=file, field="sim.enforce_position_limits")]
    return []


@dataclass(frozen=True)
class Buffer:
    """One array a run allocates before its first step: bytes, what it is, the field that sizes it and how
    to make it smaller."""

    bytes: float
    what: str
    field: str
    fix: str


@dataclass(frozen=True)
class LawSize:
    """A resolved controller's sizes as its run allocates them: state z (nz,), own signals (n_out,),
    scratch (n_work, n)."""

    label: str
    state: int
    out: int
    work: int


def run_buffers(sim: SimConfig, n: int, *, noisy: bool, reading: bool, n_faults: int, delay_steps: int,
                law: LawSize | None) -> list[Buffer]:
    """Every buffer the run of one controller allocates up front, as ftclab.sim.engine.simulate, the kernel's
    workspace and ftclab.sim.build make them (floats of 8 B, fault flags of 1 B), for n joints.

    rows: logged rows, duration / log_period + 1; noisy: sensor noise is drawn (one row of 2n per step, or per
    control period in sampled mode); reading: q_meas and q_dot_meas are logged; delay_steps: the longest
    actuator delay (a ring of delay_steps + 1 commands, 4 RK4 stages of n); law: the controller's sizes
    (None: not known, its buffers left out).
    """
    steps = round(sim.duration / sim.step)
    rows = steps // round(sim.log_period / sim.step) + 1
    every = round(sim.control_period / sim.step) if sim.mode == "sampled" else 1
    by_period = "raise sim.log_period or shorten sim.duration"
    per_row = 8 * (1 + KERNEL_SIGNALS * n) + n_faults + (8 * (law.state + law.out) if law else 0)
    out = [Buffer(rows * per_row, f"logged signals ({rows:.3g} rows of duration / log_period)", "sim.log_period",
                  by_period)]
    if reading:
        out.append(Buffer(rows * 2 * n * 8, f"logged readings q_meas, q_dot_meas ({rows:.3g} rows)", "sim.log_period",
                          by_period))
    out.append(Buffer(rows * METRICS_ARRAYS * n * 8, f"the metrics' working arrays ({rows:.3g} rows)",
                      "sim.log_period", by_period))
    if noisy:
        what = "control period" if sim.mode == "sampled" else "step"
        out.append(Buffer((steps // every + 1) * 2 * n * 8, f"sensor noise drawn up front (one row per {what})",
                          "sensor", f"shorten sim.duration or raise sim.{'control_period' if every > 1 else 'step'}"))
    if delay_steps:
        out.append(Buffer((delay_steps + 1) * 4 * n * 8,
                          f"the actuators' delay line ({delay_steps:.3g} steps of the longest delay, 4 RK4 stages each)",
                          "actuators.delay", "shorten actuators.delay or raise sim.step"))
    if law is not None and law.work:
        out.append(Buffer(law.work * n * 8, f"{law.label}'s scratch ({law.work} rows)", f"controllers.{law.label}",
                          "a smaller work size of the law"))
    return out


def buffer_errors(sim: SimConfig, n: int, *, noisy: bool, reading: bool, n_faults: int, delay_steps: int,
                  laws: list[LawSize], file: str | None) -> list[ScenarioError]:
    """The memory a run holds at its peak (see :data:`MAX_BUFFER_BYTES`): the buffers of the controller
    running with the logs of the one before it (the loop over the controllers still holds that result while
    the next one runs), for each controller in turn; one error naming the biggest buffer of the worst one."""
    kw = dict(noisy=noisy, reading=reading, n_faults=n_faults, delay_steps=delay_steps)
    runs = [(law.label, run_buffers(sim, n, law=law, **kw)) for law in laws] or [(None, run_buffers(sim, n, law=None, **kw))]
    worst, worst_total, worst_bufs = runs[0][0], -1.0, runs[0][1]
    for i, (label, bufs) in enumerate(runs):
        if i:
            prev, before = runs[i - 1]
            held = sum(b.bytes for b in before if b.field == "sim.log_period" and "metrics" not in b.what)
            bufs = [*bufs, Buffer(held, f"{prev}'s logs, still held while {label} runs", "sim.log_period",
                                  "raise sim.log_period or shorten sim.duration")]
        total = sum(b.bytes for b in bufs)
        if total > worst_total:
            worst, worst_total, worst_bufs = label, total, bufs
    if worst_total <= MAX_BUFFER_BYTES:
        return []
    big = max(worst_bufs, key=lambda b: b.bytes)
    whose = f" while {worst} runs" if worst else ""
    return [ScenarioError(
        f"the run would hold {worst_total / 2**30:.3g} GiB of buffers{whose}, more than the "
        f"{MAX_BUFFER_BYTES / 2**30:g} GiB a run may hold; the biggest: {big.bytes / 2**30:.3g} GiB of {big.what}: "
        f"{big.fix}", file=file, field=big.field)]
