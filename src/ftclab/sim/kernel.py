"""The jitted closed loop: plant, faults, disturbance, controller, fixed-step RK4 and logging.

One kernel per number of joints and plant kind (:func:`run_chunk_for`) serves every control law
(:mod:`ftclab.sim.lawgen`) and every fault or disturbance formula (:mod:`ftclab.sim.exprgen`) as a
native function argument, and every urdf arm's dynamics (:mod:`ftclab.sim.rigidgen`) as a native
function in its plant record, so it compiles once per joint count and plant kind.
It advances a run by a chunk of steps and keeps all of its state in arrays owned by the caller,
so the engine can stream logs, show progress and stop cleanly between chunks.

What it takes comes in typed records, one per concept (:mod:`ftclab.sim.records`: the clock, the
plant and the controllers' model of it, the law, the task with its faults, the actuators, the
sensors, the stopping limits, the state, the workspace and the logs); their docstrings give the
shapes and units.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)

from ftclab.sim.exprgen import data_ptr
from ftclab.sim.linalg import chol_solve_n, solve2
from ftclab.sim.plants import (PLANAR, TWO_LINK_TOOL, paper_disturbance, planar_mass_and_bias,
                               two_link_mass_and_bias, two_link_mass_and_bias_at)
from ftclab.sim.signals import KERNEL_ROWS

# Signal rows of the log array, named in ftclab.sim.signals (the law's own signals go to out_log and z_log);
# the unpacking fails at import if the table's rows change.
SIGNAL_NAMES = KERNEL_ROWS
Q, QD, QR, QDR, E, ED, U, TAU, TAU_ENERGY = range(len(SIGNAL_NAMES))
N_SIGNALS = len(SIGNAL_NAMES)

FAULT_ADDITIVE = 0
FAULT_EFFECTIVENESS = 1
FAULT_BIAS = 2
FAULT_SENSOR_BIAS = 3  # from here on: faults of the position reading, never of the plant
FAULT_SENSOR_DRIFT = 4
FAULT_SENSOR_STUCK = 5
PROFILE_ABRUPT = 0
PROFILE_INCIPIENT = 1

DIST_NONE = 0
DIST_PAPER_EQ40 = 1
DIST_EXPRESSION = 2

MODE_CONTINUOUS = 0
MODE_SAMPLED = 1

STATUS_OK = 0
STATUS_DIVERGED = 1
STATUS_LIMIT = 2
STATUS_LAW_ERROR = 3  # the law raised (lawgen.LAW_RAISED): the engine names the exception (lawgen.failure)


@njit(cache=True, inline="always")
def fault_level(f_real, f, t):  # pragma: no cover - jitted
    """γ(t - T_f) of fault f: 0 before start and after end; 1 or 1 - exp(-κ (t - T_f)) between."""
    start = f_real[f, 0]
    if t < start or t >= f_real[f, 1]:
        return 0.0
    if f_real[f, 2] > 0.0:
        return 1.0 - math.exp(-f_real[f, 2] * (t - start))
    return 1.0


@njit(cache=True, error_model="numpy", inline="always")
def reference(n, ref, t, qr, qdr, qddr):  # pragma: no cover - jitted
    """q_d,i = offset_i + amplitude_i sin(ω_i t + phase_i), and its two derivatives, i < n."""
    for i in range(n):
        w = ref[2, i]
        arg = w * t + ref[3, i]
        s = math.sin(arg)
        c = math.cos(arg)
        A = ref[1, i]
        qr[i] = ref[0, i] + A * s
        qdr[i] = A * w * c
        qddr[i] = -A * w * w * s


@njit(cache=True, inline="always")
def add_noise(n, noise, r, qm, qdm):  # pragma: no cover - jitted
    """Add row r of the seeded sensor noise (n_rows, 2n) [rad, rad/s] to the measured q, q̇."""
    for i in range(n):
        qm[i] += noise[r, i]
        qdm[i] += noise[r, n + i]


@njit(cache=True, error_model="numpy")
def sense(n, t, f_int, f_real, res_q, stuck, qm, qdm):  # pragma: no cover - jitted
    """The sensors between the plant and the controller: the reading's faults, then the encoder's
    quantisation (res_q rad, 0: none); a stuck reading holds its value at onset (stuck: (m, 2) [held?,
    value], kept across steps) and its velocity reads 0."""
    m = f_int.shape[0]
    for f in range(m):
        kind = f_int[f, 0]
        if kind == FAULT_SENSOR_BIAS or kind == FAULT_SENSOR_DRIFT:
            g = fault_level(f_real, f, t)
            if g != 0.0:
                j = f_int[f, 1]
                if kind == FAULT_SENSOR_BIAS:
                    qm[j] += g * f_real[f, 3]
                else:
                    qm[j] += f_real[f, 3] * (t - f_real[f, 0])
    if res_q > 0.0:
        for i in range(n):
            qm[i] = math.floor(qm[i] / res_q + 0.5) * res_q
    for f in range(m):
        if f_int[f, 0] == FAULT_SENSOR_STUCK:
            j = f_int[f, 1]
            if fault_level(f_real, f, t) != 0.0:
                if stuck[f, 0] == 0.0:
                    stuck[f, 0] = 1.0
                    stuck[f, 1] = qm[j]
                qm[j] = stuck[f, 1]
                qdm[j] = 0.0
            else:
                stuck[f, 0] = 0.0


@njit(cache=True, error_model="numpy", inline="always")
def actuate(n, k, st, mode, c, uc, act, ws):  # pragma: no cover - jitted
    """The primary actuators between the command uc and the torque they deliver ws.ua (n,) N m: a
    transport delay of act.act[2] steps (ws.dbuf: the recent commands, per RK4 stage), then, where
    act.act[0] (time constant, s) or act.act[1] (rate limit, N m/s) is set, the state ws.xa with
    ẋa = clip((u - xa)/T, ±R) evaluated at this stage (c: its offset in the step, s) into ws.ka[st]."""
    dmax = act.dmax
    a_ = act.act
    dbuf = ws.dbuf
    xa = ws.xa
    ka = ws.ka
    ua = ws.ua
    if dmax > 0:
        slot = k % (dmax + 1)
        if mode == MODE_CONTINUOUS:
            for i in range(n):
                dbuf[slot, st, i] = uc[i]
        elif st == 0:
            for i in range(n):
                dbuf[slot, 0, i] = uc[i]
        col = st if mode == MODE_CONTINUOUS else 0
        for i in range(n):
            d = int(a_[2, i])
            ua[i] = dbuf[(k - d) % (dmax + 1), col, i] if k >= d else 0.0
    else:
        for i in range(n):
            ua[i] = uc[i]
    for i in range(n):
        T = a_[0, i]
        R = a_[1, i]
        if T > 0.0 or R < math.inf:
            a = xa[i] if st == 0 else xa[i] + c * ka[st - 1, i]
            rate = (ua[i] - a) / T
            ka[st, i] = min(max(rate, -R), R)
            ua[i] = a
        else:
            ka[st, i] = 0.0


@njit(cache=True, error_model="numpy")
def fault_levels(n, t, f_int, f_real, span, rho, bias, on, g_on):  # pragma: no cover - jitted
    """The plant faults (additive, effectiveness, bias) at time t s: effectiveness rho and bias N m (n,),
    the active additive faults on [count, then (joint, expression index) of each, in order] with their
    levels g_on (m,); and the span [lo, hi) around t in which none starts or ends, into span (3,)
    [lo s, hi s, constant], constant when none of the faults active there is incipient (the levels
    are then those of any time in the span). The kernel calls it at every RK4 stage of a step that the
    last span does not cover (the levels move: an incipient fault, a switch inside the step; or t has
    left the span), so once or twice a switch where the faults are abrupt. A call, not inlined: inlined
    the kernel compiled ~1.4 s longer; and a call site once a step (never taken in the paper's runs)
    cost the sampled loop ~5 %, so the step only reads the span."""
    lo = -math.inf
    hi = math.inf
    constant = True
    for i in range(n):
        rho[i] = 1.0
        bias[i] = 0.0
    n_on = 0
    for f in range(f_int.shape[0]):
        kind = f_int[f, 0]
        if kind >= FAULT_SENSOR_BIAS:
            continue
        start = f_real[f, 0]
        end = f_real[f, 1]
        if start <= t:  # compares, not max/min: numba's generic builtins are slow to compile
            if start > lo:
                lo = start
        elif start < hi:
            hi = start
        if end <= t:
            if end > lo:
                lo = end
        elif end < hi:
            hi = end
        g = fault_level(f_real, f, t)
        if t >= start and t < end and f_real[f, 2] > 0.0:
            constant = False  # incipient: its level moves within the span
        if g == 0.0:
            continue
        j = f_int[f, 1]
        if kind == FAULT_EFFECTIVENESS:
            rho[j] *= 1.0 - g * (1.0 - f_real[f, 3])
        elif kind == FAULT_BIAS:
            bias[j] += g * f_real[f, 3]
        else:
            on[1 + 2 * n_on] = j
            on[2 + 2 * n_on] = f_int[f, 3]
            g_on[n_on] = g
            n_on += 1
    on[0] = n_on
    span[0] = lo
    span[1] = hi
    span[2] = 1.0 if constant else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def accel(n, t, x, uc, ub, M, h, task, efn, act, ws, tau, tau_ready):  # pragma: no cover - jitted
    """Plant acceleration q̈ (1) into ws.qdd under the command uc, ub (n,) N m at state x (2n,), with the
    plant's M (n, n) and h (n,) there and the fault levels of ``fault_levels`` at t in ws.rho, ws.bias,
    ws.on, ws.g_on; also fills tau: (n,) N m, the torque applied (tau_ready: it holds it already, a held
    command under fixed levels).

    n: joints (a compile-time constant in the kernel, so the loops over joints unroll); efn: the
    native function of the scenario's expressions (ftclab.sim.exprgen), which writes all of them
    into ws.ev at once, evaluated only when an active additive fault or the disturbance reads them
    (nothing else does, and no value of ws.ev is logged). Returns q̈ as two floats when n = 2 (the
    kernel carries them in registers), else two nans (q̈ is in ws.qdd either way).
    """
    d_idx = task.d_idx
    vars = ws.vars
    ev = ws.ev
    bias = ws.bias
    qdd = ws.qdd
    on = ws.on
    g_on = ws.g_on
    if not tau_ready:
        tau_lim = act.tau_lim
        backup_lim = act.backup_lim
        rho = ws.rho
        for i in range(n):
            ui = min(max(uc[i], -tau_lim[i]), tau_lim[i])
            ti = rho[i] * ui + bias[i]
            if act.backup:
                ti += min(max(ub[i], -backup_lim[i]), backup_lim[i])
            tau[i] = ti
    if (on[0] > 0 or task.dkind == DIST_EXPRESSION) and task.n_expr > 0:
        vars[0] = t  # vars[1:1 + 2n] is x itself (ws.xs: a view of ws.vars)
        for i in range(n):
            vars[1 + 2 * n + i] = uc[i]
        efn(data_ptr(vars), data_ptr(task.consts), data_ptr(ev))
    if n == 2:
        # The paper's arm: the right-hand side and q̈ in registers, not in ws.rhs and ws.qdd (numba's
        # arrays may alias each other, so each store made the next loads reload: 2.5 % of a sampled run);
        # the same operations in the same order as the general path below.
        b0 = tau[0] - h[0]
        b1 = tau[1] - h[1]
        if task.dkind == DIST_PAPER_EQ40:
            d0, d1 = paper_disturbance(x[0], x[1], x[2], x[3])
            b0 -= d0
            b1 -= d1
        elif task.dkind == DIST_EXPRESSION:
            b0 -= ev[d_idx[0]]
            b1 -= ev[d_idx[1]]
        a0, a1 = solve2(M[0, 0], M[0, 1], M[1, 0], M[1, 1], b0, b1)  # chol_solve_n's n = 2 form
        for a in range(on[0]):
            v = g_on[a] * ev[on[2 + 2 * a]]
            if on[1 + 2 * a] == 0:
                a0 += v
            else:
                a1 += v
        qdd[0] = a0
        qdd[1] = a1
        return a0, a1
    # Right-hand side τ - C q̇ - G - (F + τ_d), in rhs, then solved into qdd.
    rhs = ws.rhs
    for i in range(n):
        rhs[i] = tau[i] - h[i]
    if task.dkind == DIST_EXPRESSION:  # (40) is the two-joint arm's (the scenario checks it): above
        for i in range(n):
            rhs[i] -= ev[d_idx[i]]
    chol_solve_n(n, M, rhs, ws.L, qdd)  # n: the kernel's constant, so the solve's loops unroll
    for a in range(on[0]):
        qdd[on[1 + 2 * a]] += g_on[a] * ev[on[2 + 2 * a]]
    return math.nan, math.nan


@njit(cache=True, inline="always")
def clip_state(z, lo, hi):  # pragma: no cover - jitted
    """Keep the law's state in [lo, hi] after an integration step (e.g. ρ̂ in [0, 1]); nan stays."""
    for i in range(z.shape[0]):
        if z[i] < lo[i]:
            z[i] = lo[i]
        elif z[i] > hi[i]:
            z[i] = hi[i]


def _make_run_chunk(N: int, PLANT: int, MODEL: int):
    """The kernel for robots of N joints whose plant and controllers' model are of kinds PLANT and MODEL
    (ftclab.sim.plants.TWO_LINK_TOOL ...): N is a compile-time constant, so that every loop over joints
    unrolls (sampled mode, the paper's arm: 1.2x); the kinds are too, so that numba prunes the other
    plants' code before it types and lowers the kernel (the compile time is mostly numba's, roughly in
    proportion to the code it sees: one plant inlined at three sites instead of three). Each (N, PLANT,
    MODEL) compiles once, cached. The mode stays a run-time value: a kernel per mode compiled in 12-15 s
    of CPU instead of 17 but ran the paper's arm only ~2 % faster sampled, and the tests use both modes
    of most arms, so it would have cost them more compiling than it saved."""
    # NRT (reference counting) is off: it costs ~10 ns per array per inlined call, which dominated the
    # loop. The kernel therefore allocates nothing; every buffer comes from ``workspace``.
    # nogil: a law stuck in a call (an endless loop) leaves the other threads running, so that a
    # second Ctrl-C can still end the process (ftclab.store.stopper).
    @njit(cache=True, error_model="numpy", _nrt=False, nogil=True)
    def run_chunk(k0, k1, clock, plant, model, law, cfn, task, efn, act, sens, limits, state, ws, logs):
        # pragma: no cover - jitted
        """Advance the loop from step k0 to step k1 (exclusive), logging every ``clock.log_every`` steps.

        Returns (status, k): STATUS_OK and k1, or STATUS_DIVERGED and the step after the one whose
        result left ``limits.bound``, or (``limits.enforce``) STATUS_LIMIT and the step after the one
        whose q left [qlo, qhi], or STATUS_LAW_ERROR and the step k whose law call raised: ws.vars[0]
        holds that call's time and the workspace its inputs (z: ws.zs in continuous mode, state.z
        sampled). Step ``clock.n_steps`` is the final time: it is logged, never integrated past.
        cfn: the law's native function (:mod:`ftclab.sim.lawgen`), efn: the scenario's expressions'
        (:mod:`ftclab.sim.exprgen`); the records: :mod:`ftclab.sim.records`.

        The controllers' model is evaluated at the measured state when ``sens.measured`` (noise,
        sensors or a nominal model differ from the truth); otherwise the plant's M and h at the true
        state serve both. The actuators: ``actuate``; the encoder and the reading's faults: ``sense``.

        Logged torque: the row at t_j (j ≥ 1) holds for u (command) and τ (applied) their mean over
        the logging interval [t_{j-1}, t_j], i.e. over its L = log_every steps the mean of each
        step's RK4 quadrature Σ_s b_s x_s (b = 1/6, 1/3, 1/3, 1/6, the weights that integrate the
        state: the torque the integrator applied over the step), and tau_energy = ∫_0^{t_j} τ² dt by
        the same quadrature; row 0 holds the stage-0 samples and 0. The sums run on the deviation
        from the interval's first stage-0 value (tq[2], tq[3]), so a torque constant over an
        interval is logged exactly. tq = ws.tq: (5, n) [Σ b (u - u_0), Σ b (τ - τ_0), u_0, τ_0,
        Σ b τ²] of the steps of the interval so far, summed once a step from the stage values
        ws.tstage: (2, 4, n) [u, τ]; it persists across chunks like the rest of ws.
        """
        n = N
        n_steps = clock.n_steps
        h_step = clock.h
        mode = clock.mode
        ctrl_every = clock.ctrl_every
        log_every = clock.log_every
        f_int = task.f_int
        f_real = task.f_real
        ref = task.ref
        noise = sens.noise
        noise_every = sens.noise_every
        res_q = sens.res_q
        has_sensor = sens.faulty
        measured = sens.measured
        has_act = act.dynamic
        cp = law.p
        x = state.x
        z = state.z
        hold = state.hold
        t_log = logs.t
        rows = logs.rows
        z_log = logs.z
        out_log = logs.out
        meas_log = logs.meas
        fa_log = logs.faults
        m = f_int.shape[0]
        nz = z.shape[0]
        n_out = out_log.shape[1]
        M = ws.M
        Mm = ws.Mm
        hb = ws.hb
        hm = ws.hm
        qr = ws.qr
        qdr = ws.qdr
        qddr = ws.qddr
        qm = ws.qm
        qdm = ws.qdm
        uc = ws.uc
        ub = ws.ub
        qdd = ws.qdd
        pw = ws.pw
        kx = ws.kx
        kz = ws.kz
        xs = ws.xs  # a view of ws.vars: the expressions read the stage state where it is computed
        xq = xs[:n]  # the plant's inputs, q and q̇ of the stage
        xqd = xs[n:]
        zs = ws.zs
        zlog = ws.zlog
        dzv = ws.dzv
        out = ws.out
        held = ws.held
        work = ws.work
        stuck = ws.stuck
        mheld = ws.mheld
        ua = ws.ua
        xa = ws.xa
        ka = ws.ka
        tq = ws.tq
        tstage = ws.tstage
        span = ws.span
        has_noise = noise.shape[0] > 0
        log_meas = meas_log.shape[0] > 0
        Mc = Mm if measured else M
        hc = hm if measured else hb
        shared_tick = mode == MODE_SAMPLED and not measured
        b_rk = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)
        # Countdown counters instead of k % period (an integer division per step).
        log_left = (-k0) % log_every
        ctrl_left = (-k0) % ctrl_every
        z_bad = False
        for i in range(nz):  # a slice may start between control instants: z as it stands
            if not (abs(z[i]) <= 1e12):
                z_bad = True

        for k in range(k0, k1):
            t = k * h_step
            do_log = log_left == 0
            log_left = log_every - 1 if do_log else log_left - 1
            do_ctrl = ctrl_left == 0
            ctrl_left = ctrl_every - 1 if do_ctrl else ctrl_left - 1
            if mode == MODE_SAMPLED and do_ctrl and k < n_steps:
                # Digital controller: sample, compute, hold; its state advances by Euler at its rate.
                reference(n, ref, t, qr, qdr, qddr)
                for i in range(n):
                    qm[i] = x[i]
                    qdm[i] = x[n + i]
                if has_noise:
                    add_noise(n, noise, k // noise_every, qm, qdm)
                if has_sensor:
                    sense(n, t, f_int, f_real, res_q, stuck, qm, qdm)
                if log_meas:
                    for i in range(n):
                        mheld[0, i] = qm[i]
                        mheld[1, i] = qdm[i]
                if MODEL == TWO_LINK_TOOL:  # the plant's M and h (ftclab.sim.plants.mass_and_bias), one kind
                    two_link_mass_and_bias(model.pp, qm, qdm, Mc, hc)
                elif MODEL == PLANAR:
                    planar_mass_and_bias(model.pA, model.pg, qm, qdm, Mc, hc, pw)
                else:
                    model.dynamics(data_ptr(model.pp), data_ptr(qm), data_ptr(qdm), data_ptr(Mc), data_ptr(hc),
                                   data_ptr(pw))
                if cfn(t, data_ptr(qm), data_ptr(qdm), data_ptr(qr), data_ptr(qdr), data_ptr(qddr), data_ptr(Mc),
                       data_ptr(hc), data_ptr(z), data_ptr(cp), data_ptr(uc), data_ptr(dzv), data_ptr(out),
                       data_ptr(ub), data_ptr(work)) != 0:
                    ws.vars[0] = t
                    return STATUS_LAW_ERROR, k
                for i in range(n):
                    hold[0, i] = uc[i]
                    hold[1, i] = ub[i]
                for i in range(n_out):
                    held[i] = out[i]
                # Logs show the state the controller saw, before its own state advances.
                dt_c = ctrl_every * h_step
                for i in range(nz):
                    zlog[i] = z[i]
                    z[i] += dt_c * dzv[i]
                if law.has_bounds:
                    clip_state(z, law.zlo, law.zhi)
                # z moves only here in sampled mode: check it once, not at every step
                z_bad = False
                for i in range(nz):
                    if not (abs(z[i]) <= 1e12):
                        z_bad = True

            # Fixed fault levels over the whole step (every stage time in the last span): no scan per stage.
            # t <= t + h/2 <= t + h as rounded, so the ends decide.
            fast = span[2] != 0.0 and t >= span[0] and t + h_step < span[1]
            # sampled, no actuator dynamics: the held command meets fixed levels, one torque the step
            held_tau = fast and mode == MODE_SAMPLED and not has_act
            # n = 2: the last stage's slopes (q̇, q̈), carried in registers from stage to stage (kx still holds
            # all four for the step's sum): 1.5-2 % of a sampled run of the paper's arm
            kp0 = kp1 = kp2 = kp3 = 0.0
            s0 = s1 = s2 = s3 = 0.0
            for st in range(4):
                c = 0.0 if st == 0 else (h_step if st == 3 else 0.5 * h_step)
                ts = t + c
                if st == 0:
                    for i in range(2 * n):
                        xs[i] = x[i]
                    if n == 2:
                        s0 = x[0]
                        s1 = x[1]
                        s2 = x[2]
                        s3 = x[3]
                    if mode == MODE_CONTINUOUS:
                        for i in range(nz):
                            zs[i] = z[i]
                            zlog[i] = z[i]
                else:
                    if n == 2:  # slopes from registers, not kx[st - 1] just stored (a load on the critical path)
                        s0 = x[0] + c * kp0
                        s1 = x[1] + c * kp1
                        s2 = x[2] + c * kp2
                        s3 = x[3] + c * kp3
                        xs[0] = s0
                        xs[1] = s1
                        xs[2] = s2
                        xs[3] = s3
                    else:
                        for i in range(2 * n):
                            xs[i] = x[i] + c * kx[st - 1, i]
                    if mode == MODE_CONTINUOUS:
                        for i in range(nz):
                            zs[i] = z[i] + c * kz[st - 1, i]
                # At a control instant of an exact model, the controller's M and h (just computed at x) are the plant's.
                if st == 0 and shared_tick and do_ctrl and k < n_steps:
                    pass
                elif PLANT == TWO_LINK_TOOL:  # the plant's M and h (ftclab.sim.plants.mass_and_bias), one kind
                    two_link_mass_and_bias_at(plant.pp, s0, s1, s2, s3, M, hb)  # two links: n = 2
                elif PLANT == PLANAR:
                    planar_mass_and_bias(plant.pA, plant.pg, xq, xqd, M, hb, pw)
                else:
                    plant.dynamics(data_ptr(plant.pp), data_ptr(xq), data_ptr(xqd), data_ptr(M), data_ptr(hb),
                                   data_ptr(pw))
                if mode == MODE_CONTINUOUS:
                    for i in range(n):  # the reading the controller gets (sampled: taken at its instants)
                        qm[i] = xs[i]
                        qdm[i] = xs[n + i]
                    if st != 2:  # stages 1 and 2 share t + h/2
                        reference(n, ref, ts, qr, qdr, qddr)
                    if has_noise:
                        add_noise(n, noise, k // noise_every, qm, qdm)
                    if has_sensor:
                        sense(n, ts, f_int, f_real, res_q, stuck, qm, qdm)
                    if measured:
                        if MODEL == TWO_LINK_TOOL:  # the plant's M and h (ftclab.sim.plants.mass_and_bias), one kind
                            two_link_mass_and_bias(model.pp, qm, qdm, Mm, hm)
                        elif MODEL == PLANAR:
                            planar_mass_and_bias(model.pA, model.pg, qm, qdm, Mm, hm, pw)
                        else:
                            model.dynamics(data_ptr(model.pp), data_ptr(qm), data_ptr(qdm), data_ptr(Mm), data_ptr(hm),
                                           data_ptr(pw))
                    dzs = kz[st]
                    if cfn(ts, data_ptr(qm), data_ptr(qdm), data_ptr(qr), data_ptr(qdr), data_ptr(qddr), data_ptr(Mc),
                           data_ptr(hc), data_ptr(zs), data_ptr(cp), data_ptr(uc), data_ptr(dzs), data_ptr(out),
                           data_ptr(ub), data_ptr(work)) != 0:
                        ws.vars[0] = ts
                        return STATUS_LAW_ERROR, k
                # sampled: uc and ub hold the controller's last output (hold) over the step, and nothing
                # between control instants writes them, so they are not copied back at every stage
                if has_act:
                    actuate(n, k, st, mode, c, uc, act, ws)
                # one inlined accel, whichever torque it gets (two copies cost the loop its i-cache)
                tau = tstage[1, st]  # accel writes the applied torque straight where the quadrature reads it
                if mode == MODE_CONTINUOUS:  # (sampled: the command is held over the step)
                    for i in range(n):
                        tstage[0, st, i] = uc[i]
                if held_tau and st > 0:
                    for i in range(n):
                        tau[i] = tstage[1, 0, i]
                if not fast:  # the levels at this stage's time
                    fault_levels(n, ts, f_int, f_real, span, ws.rho, ws.bias, ws.on, ws.g_on)
                r0, r1 = accel(n, ts, xs, ua if has_act else uc, ub, M, hb, task, efn, act, ws, tau,
                               held_tau and st > 0)
                if n == 2:
                    kp0 = s2
                    kp1 = s3
                    kp2 = r0
                    kp3 = r1
                for i in range(n):
                    kx[st, i] = xs[n + i]
                    kx[st, n + i] = qdd[i]

                if st == 0 and do_log:
                    li = k // log_every
                    t_log[li] = t
                    if mode == MODE_SAMPLED and k >= n_steps:
                        # No controller runs at the final time: log the estimates it ended with.
                        for i in range(nz):
                            zlog[i] = z[i]
                    if mode == MODE_SAMPLED:
                        if not (do_ctrl and k < n_steps):  # else the controller has just computed it at t
                            reference(n, ref, t, qr, qdr, qddr)
                        for i in range(n_out):
                            out_log[li, i] = held[i]
                    else:
                        for i in range(n_out):
                            out_log[li, i] = out[i]
                    for i in range(nz):
                        z_log[li, i] = zlog[i]
                    for i in range(n):
                        rows[li, Q, i] = x[i]
                        rows[li, QD, i] = x[n + i]
                        rows[li, QR, i] = qr[i]
                        rows[li, QDR, i] = qdr[i]
                        rows[li, E, i] = x[i] - qr[i]
                        rows[li, ED, i] = x[n + i] - qdr[i]
                    if li == 0:  # no interval before t = 0: the samples
                        for i in range(n):
                            rows[li, U, i] = uc[i]
                            rows[li, TAU, i] = tau[i]
                            rows[li, TAU_ENERGY, i] = 0.0
                    else:
                        for i in range(n):
                            rows[li, U, i] = tq[2, i] + tq[0, i] / log_every
                            rows[li, TAU, i] = tq[3, i] + tq[1, i] / log_every
                            rows[li, TAU_ENERGY, i] = rows[li - 1, TAU_ENERGY, i] + h_step * tq[4, i]
                    if log_meas:
                        for i in range(n):
                            if mode == MODE_SAMPLED:
                                meas_log[li, 0, i] = mheld[0, i]
                                meas_log[li, 1, i] = mheld[1, i]
                            else:
                                meas_log[li, 0, i] = qm[i]
                                meas_log[li, 1, i] = qdm[i]
                    for f in range(m):
                        fa_log[li, f] = fault_level(f_real, f, t) > 0.0
                    for i in range(n):  # the next interval starts here
                        tq[0, i] = 0.0
                        tq[1, i] = 0.0
                        tq[2, i] = uc[i]
                        tq[3, i] = tau[i]
                        tq[4, i] = 0.0
                if k >= n_steps:
                    break
            if k >= n_steps:
                return STATUS_OK, k + 1

            for i in range(2 * n):
                x[i] += h_step * (b_rk[0] * kx[0, i] + b_rk[1] * kx[1, i] + b_rk[2] * kx[2, i] + b_rk[3] * kx[3, i])
            # The torque of this step by the quadrature that just moved x, on the deviation from the
            # interval's first value (b0 = b3, b1 = b2: two products a sum).
            for i in range(n):
                t0 = tq[3, i]
                a0 = tstage[1, 0, i]
                a1 = tstage[1, 1, i]
                a2 = tstage[1, 2, i]
                a3 = tstage[1, 3, i]
                tq[1, i] += b_rk[0] * ((a0 - t0) + (a3 - t0)) + b_rk[1] * ((a1 - t0) + (a2 - t0))
                tq[4, i] += b_rk[0] * (a0 * a0 + a3 * a3) + b_rk[1] * (a1 * a1 + a2 * a2)
            if mode == MODE_CONTINUOUS:
                for i in range(n):
                    u0 = tq[2, i]
                    tq[0, i] += (b_rk[0] * ((tstage[0, 0, i] - u0) + (tstage[0, 3, i] - u0))
                                 + b_rk[1] * ((tstage[0, 1, i] - u0) + (tstage[0, 2, i] - u0)))
            else:
                for i in range(n):  # uc: the held command, the same at every stage
                    tq[0, i] += uc[i] - tq[2, i]
            if has_act:
                for i in range(n):
                    xa[i] += h_step * (b_rk[0] * ka[0, i] + b_rk[1] * ka[1, i] + b_rk[2] * ka[2, i] + b_rk[3] * ka[3, i])
            if mode == MODE_CONTINUOUS:
                for i in range(nz):
                    z[i] += h_step * (b_rk[0] * kz[0, i] + b_rk[1] * kz[1, i] + b_rk[2] * kz[2, i] + b_rk[3] * kz[3, i])
                if law.has_bounds:
                    clip_state(z, law.zlo, law.zhi)
            for i in range(2 * n):
                if not (abs(x[i]) <= limits.bound):
                    return STATUS_DIVERGED, k + 1
            if mode == MODE_CONTINUOUS:
                for i in range(nz):
                    if not (abs(z[i]) <= 1e12):
                        return STATUS_DIVERGED, k + 1
            elif z_bad:
                return STATUS_DIVERGED, k + 1
            if limits.enforce:
                for i in range(n):
                    if x[i] < limits.qlo[i] or x[i] > limits.qhi[i]:
                        return STATUS_LIMIT, k + 1
        return STATUS_OK, k1
    return run_chunk


_KERNELS: dict = {}


def run_chunk_for(n: int, plant: int, model: int | None = None):
    """The jitted ``run_chunk`` for robots of n joints with a plant of kind ``plant`` and a controllers'
    model of kind ``model`` (default: the plant's), compiled or loaded from disk on first use."""
    key = (n, plant, plant if model is None else model)
    fn = _KERNELS.get(key)
    if fn is None:
        fn = _KERNELS[key] = _make_run_chunk(*key)
    return fn
