"""Run a SimSpec through the kernel in chunks; return time-major results.

Chunks let the caller stream logs, show progress and stop a run between chunks; they do not change
the numbers (the kernel keeps its whole state in arrays that persist across chunks, and counts its
control and log periods from the absolute step, so a chunk may end at any step).

Two cadences: ``on_chunk`` sees the rows of every ``chunk_time`` of simulated time (and, in a slow
run, at least every :data:`CALLBACK_WALL` s of real time); ``should_stop`` is polled after every
slice of the kernel, which is sized from the measured time per step to take about
:data:`SLICE_WALL` s, so a stop is honoured within ~50 ms whatever the step.
"""

from __future__ import annotations

import glob
import math
import os
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ftclab.sim import kernel as K
from ftclab.sim import signals as sg
from ftclab.sim.build import SimSpec, allocate, kernel_inputs
from ftclab.sim.exprgen import PAPER_EQ40_JOINTS, n_outputs, native
from ftclab.sim.records import Logs

ALWAYS = sg.KERNEL_ROWS
"""The signals of every controller. u, τ: at t = 0 the samples; after, each row holds their mean over the
logging interval that ends at it (the RK4 quadrature of every step in it: what the plant received);
tau_energy: ∫_0^t τ² dt (τ the applied torque) by the same quadrature, N² m² s (ftclab.sim.kernel.run_chunk)."""

#: Real time a kernel slice aims at, s: should_stop is polled between slices (a 50 ms promise with
#: room for a step that costs twice what it did in the slice before).
SLICE_WALL = 0.02
#: Steps of the first slice (before the time per step is known): ~1 ms for the paper's arm.
FIRST_SLICE = 1000
#: Real time after which the rows landed so far go to on_chunk even within a chunk_time, s (the
#: runner flushes its log per call: often enough for progress, not a flush per slice).
CALLBACK_WALL = 0.1


@dataclass
class Result:
    """One controller's run.

    t: (k,) s. signals: name -> (k, n) (``lambda_hat`` may be (k, 1)); only the signals this
    controller has. faults_active: (k, m) bool. status: "ok" | "diverged" | "limit" (left the
    position limits with ``sim.enforce_position_limits``) | "interrupted";
    t_stop: the simulated time reached, s.
    """

    label: str
    controller: str
    t: np.ndarray
    signals: dict[str, np.ndarray]
    faults_active: np.ndarray
    fault_labels: tuple[str, ...]
    fault_starts: tuple[float, ...]
    status: str
    t_stop: float
    wall_time: float
    metrics: dict = field(default_factory=dict)
    limit_stop: tuple[float, int, float] | None = None
    """Status "limit": (t s, joint 0-based, q minus the limit it crossed, rad) of the step that stopped it."""


ChunkCallback = Callable[[SimSpec, Result, int, int], None]


def _marker(n: int, plant: int | str, model: int | str) -> str:
    import numba

    return os.path.join(numba.config.CACHE_DIR, f"kernel-n{n}-k{plant}-{model}.compiled")


_RAN: set[tuple[int, int, int]] = set()


def _mark(key: tuple[int, int, int]) -> None:
    try:
        path = _marker(*key)
        if not os.path.exists(path):
            with open(path, "w"):
                pass
    except OSError:
        pass  # only a hint for the next run's message


def kernel_cached(n: int, plant: int | None = None, model: int | None = None) -> bool:
    """Whether the kernel for n joints, a plant of kind ``plant`` and a controllers' model of kind
    ``model`` (default: the plant's) is on disk (else the first run compiles it, 5-15 s); with no
    ``plant``, whether one for n joints and any plant is.

    Told by a marker that :func:`simulate` leaves beside numba's cache once that kernel has run;
    the cache directory is keyed by the numeric sources, so the marker goes stale with it.
    """
    try:
        if plant is None:
            return bool(glob.glob(_marker(n, "*", "*")))
        return os.path.exists(_marker(n, plant, plant if model is None else model))
    except (AttributeError, TypeError):
        return True  # unknown: say nothing


READING = sg.READING
"""The controller's reading of q and q̇, logged when it differs from the truth (noise, sensors)."""


def signal_names(spec: SimSpec) -> tuple[str, ...]:
    """The signals a controller produces, in log order: the state and error, the reading, the law's own,
    u, τ and tau_energy."""
    return ALWAYS[:6] + (READING if spec.logs_reading else ()) + spec.signals + ALWAYS[6:]


def _views(spec: SimSpec, logs: Logs, stop: int) -> tuple:
    sig = {name: logs.rows[:stop, K.SIGNAL_NAMES.index(name), :] for name in ALWAYS[:6]}
    if spec.logs_reading:
        sig[sg.Q_MEAS.name] = logs.meas[:stop, 0, :]
        sig[sg.Q_DOT_MEAS.name] = logs.meas[:stop, 1, :]
    for name, off, width in spec.sizes.signals:
        sig[name] = logs.out[:stop, off : off + width]
    for name, off, width in spec.sizes.state_signals:
        sig[name] = logs.z[:stop, off : off + width]
    for name in ALWAYS[6:]:
        sig[name] = logs.rows[:stop, K.SIGNAL_NAMES.index(name), :]
    return logs.t[:stop], sig, logs.faults[:stop]


def _law_error(spec: SimSpec, inputs, state, ws) -> Exception:  # noqa: ANN001 - the kernel's records
    """The PluginError of a law whose call raised: the inputs of that call, where the kernel left them
    (:func:`ftclab.sim.kernel.run_chunk`), given to the Python law by :func:`ftclab.sim.lawgen.failure`."""
    from ftclab.sim.lawgen import failure

    measured = inputs.sensors.measured
    z = ws.zs if spec.mode == K.MODE_CONTINUOUS else state.z
    arrays = {"q": ws.qm, "qd": ws.qdm, "qr": ws.qr, "qdr": ws.qdr, "qddr": ws.qddr, "M": ws.Mm if measured else ws.M,
              "h": ws.hm if measured else ws.hb, "z": z, "p": inputs.law.p, "u": ws.uc, "dz": np.zeros_like(z),
              "out": ws.out[: spec.sizes.out], "ub": np.zeros_like(ws.ub), "work": ws.work[: spec.sizes.work]}
    return failure(spec.law, spec.gains, float(ws.vars[0]), arrays)


def _compiled(dispatcher, args: tuple):  # noqa: ANN001, ANN202 - numba's dispatcher and its compiled entry
    """The compiled function the dispatcher picked for these arguments, to call the next slices with the
    same argument types: the dispatcher resolves the types of all the records' arrays (70-odd) at every
    call, 70-140 µs on this machine, against 14-28 µs for the entry point's unboxing alone (the paper's
    arm in 0.1 s chunks: 0.6-1.4 ms per simulated second, 10-20 % of its run). A kernel has one
    compiled overload in nearly every process, and then it is the one the dispatcher just ran: found
    without typing the arguments again (which costs as much as a dispatcher call, paid once per run: a
    2-s tuning trial has two slices). Falls back to the dispatcher if numba keeps its overloads otherwise."""
    try:
        overloads = dispatcher.overloads
        if len(overloads) == 1:
            return next(iter(overloads.values())).entry_point
        return overloads[tuple(dispatcher.typeof_pyval(a) for a in args)].entry_point
    except (AttributeError, KeyError, TypeError):
        return dispatcher


#: Whether the paper's disturbance (40) goes into the expressions' native function when there are any
#: (:func:`_expressions`); False: the kernel's own branch (the two are compared bit for bit in the tests).
FOLD_PAPER_EQ40 = True


def _expressions(spec: SimSpec, inputs, ws):  # noqa: ANN001, ANN202 - the kernel's records
    """The native function of the scenario's expressions and the task it is called with, the workspace,
    and the step from which the kernel gets ``folded`` (a task and a function) instead.

    The paper's disturbance (40) of a scenario with additive faults goes into their function once the
    first of them can act (:func:`ftclab.sim.exprgen.native`'s ``with_paper_eq40``), where it shares its
    trigonometry with the faults'; the kernel then reads it as an expression disturbance at the two
    values after the expressions. Before, the kernel's own branch computes it, as the expressions are
    not evaluated then (folded from the start, the faults' expressions were evaluated before they act:
    the first second of the paper's fault case cost 20 % more). Either way the numbers are the same (the
    same operations), so the step of the switch (at or before the first start) changes no result.
    Without such faults nothing is folded (the step: ``spec.n_steps + 1``)."""
    task = inputs.task
    efn = native(spec.program)
    never = spec.n_steps + 1
    starts = [float(spec.f_real[f, 0]) for f in range(spec.f_int.shape[0]) if spec.f_int[f, 0] == K.FAULT_ADDITIVE]
    first_start = min(starts, default=math.inf)
    k_fold = min(never, max(0, int(first_start / spec.h))) if math.isfinite(first_start) else never
    fold = (FOLD_PAPER_EQ40 and task.dkind == K.DIST_PAPER_EQ40 and task.n_expr > 0 and spec.n == PAPER_EQ40_JOINTS
            and k_fold < never)
    if not fold:
        return efn, task, ws, never, (task, efn)
    first = spec.program.n_expr
    total = n_outputs(spec.program, True)
    folded = task._replace(dkind=K.DIST_EXPRESSION, d_idx=np.arange(first, total, dtype=task.d_idx.dtype),
                           n_expr=total)
    return efn, task, ws._replace(ev=np.empty(total)), k_fold, (folded, native(spec.program, True))


def simulate(
    spec: SimSpec,
    *,
    chunk_time: float = 0.1,
    on_chunk: ChunkCallback | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> Result:
    """Simulate one controller. ``on_chunk(spec, result, i0, i1)`` sees log rows [i0, i1) as they land.

    ``should_stop()`` is polled between slices (every ~20 ms of real time, and at every chunk's
    end); when it returns True the run ends "interrupted". A law that raises ends the run with a
    :class:`~ftclab.errors.PluginError` naming its exception and line (:func:`ftclab.sim.lawgen.failure`).
    """
    n = spec.n
    n_log = spec.n_steps // spec.log_every + 1
    inputs = kernel_inputs(spec)
    state, ws, logs = allocate(spec)
    x = state.x
    qlo, qhi = inputs.limits.qlo, inputs.limits.qhi
    period = math.lcm(spec.ctrl_every, spec.log_every)
    chunk = max(period, int(round(chunk_time / spec.h)) // period * period)
    efn, task, ws, k_fold, folded = _expressions(spec, inputs, ws)
    cfn = spec.native()
    kinds = (n, inputs.plant.kind, inputs.model.kind)
    run_chunk = K.run_chunk_for(*kinds)
    first = kinds not in _RAN
    status = "ok"
    k = 0
    landed = 0  # log rows the kernel has written
    logged = 0  # of those, the rows on_chunk has seen
    t0 = time.perf_counter()
    t_call = t0
    result = Result(spec.label, spec.controller, logs.t[:0], {}, logs.faults[:0], spec.fault_labels,
                    spec.fault_starts, "ok", 0.0, 0.0)
    steps = min(chunk, FIRST_SLICE)
    # Without on_chunk nothing needs the chunk's cadence: the slices are sized by SLICE_WALL alone.
    cap = chunk if on_chunk is not None else spec.n_steps + 1
    records = (inputs.clock, inputs.plant, inputs.model, inputs.law, cfn, task, efn, inputs.actuators,
               inputs.sensors, inputs.limits, state, ws, logs)
    call = run_chunk
    while k <= spec.n_steps:
        if k >= k_fold:  # (40) from the expressions' function from here on (_expressions): the same numbers
            records = records[:5] + folded + records[7:]
            k_fold = spec.n_steps + 1
        boundary = (k // cap + 1) * cap  # the end of this chunk_time: on_chunk's cadence as before
        k1 = min(k + steps, boundary, spec.n_steps + 1, k_fold)
        ts = time.perf_counter()
        code, k_reached = call(k, k1, *records)
        te = time.perf_counter()
        if call is run_chunk:
            call = _compiled(run_chunk, (k, k1, *records))
        # The next slice from this one's time per step: at most 8x longer (one fast slice is no
        # proof), never beyond the chunk (the normal case runs whole chunks, as it always did).
        per_step = (te - ts) / max(1, k_reached - k)
        steps = max(1, min(cap, 8 * steps, int(SLICE_WALL / per_step) if per_step > 0 else cap))
        landed = min((k_reached - 1) // spec.log_every + 1, n_log)
        k = k_reached
        if code == K.STATUS_LAW_ERROR:
            raise _law_error(spec, inputs, state, ws)
        if code == K.STATUS_DIVERGED:
            status = "diverged"
            break
        if code == K.STATUS_LIMIT:
            status = "limit"
            q = x[:n]
            over = np.where(q > qhi, q - qhi, np.where(q < qlo, q - qlo, 0.0))
            j = int(np.argmax(np.abs(over)))
            result.limit_stop = (k_reached * spec.h, j, float(over[j]))
            break
        if k > spec.n_steps:
            break
        if on_chunk is not None and landed > logged and (k >= boundary or te - t_call >= CALLBACK_WALL):
            result.t, result.signals, result.faults_active = _views(spec, logs, landed)
            on_chunk(spec, result, logged, landed)
            logged = landed
            t_call = time.perf_counter()
        if should_stop is not None and should_stop():
            status = "interrupted"
            break
    if on_chunk is not None and landed > logged:  # the last rows (end, divergence, stop)
        result.t, result.signals, result.faults_active = _views(spec, logs, landed)
        on_chunk(spec, result, logged, landed)
    logged = landed
    if first:
        _RAN.add(kinds)
        _mark(kinds)
    result.t, result.signals, result.faults_active = _views(spec, logs, logged)
    result.status = status
    result.t_stop = min(k, spec.n_steps) * spec.h
    result.wall_time = time.perf_counter() - t0
    return result
