"""The typed records the kernel (:mod:`ftclab.sim.kernel`) takes, one per concept.

They are NamedTuples of arrays and scalars, which numba passes to compiled code as plain structs:
the kernel reads ``act.tau_lim`` as it would a separate argument, at no cost. The static ones are
built once per controller by :func:`ftclab.sim.build.build`; the per-run ones (state, workspace,
logs) by :func:`ftclab.sim.build.allocate`, owned by the caller so the kernel allocates nothing
and a run can be advanced in slices. Every scalar has one fixed type (int, float or bool), so that
one compiled kernel serves every scenario with the same joint count.

Shapes: n joints, m faults, nz the law's state, n_out its signals, n_log logged rows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Clock", "PlantArrays", "LawArrays", "Task", "Actuators", "Sensors", "Limits", "State", "Workspace",
           "Logs"]


class Clock(NamedTuple):
    """The time grid: RK4 step ``h`` s, ``n_steps`` of them (the last logged, never integrated past);
    the controller runs every ``ctrl_every`` steps in sampled mode (``mode``: kernel.MODE_*), the log
    keeps every ``log_every``-th step."""

    n_steps: int
    h: float
    mode: int
    ctrl_every: int
    log_every: int


class PlantArrays(NamedTuple):
    """A plant model as :func:`ftclab.sim.plants.mass_and_bias` takes it: kind, pp, pA (n, n), pg (n,);
    and, for a urdf arm, its rigid-body dynamics as a native function of pp (:mod:`ftclab.sim.rigidgen`:
    generated for its frames, :data:`~ftclab.sim.rigidgen.SIGNATURE`; any other kind:
    :func:`~ftclab.sim.rigidgen.absent`, never called)."""

    kind: int
    pp: np.ndarray
    pA: np.ndarray
    pg: np.ndarray
    dynamics: object


class LawArrays(NamedTuple):
    """The law's data: its gains p (:func:`ftclab.sim.law.parameter_vector`) and the bounds (nz,) its
    state z is clipped to after every integration step, when ``has_bounds``."""

    p: np.ndarray
    zlo: np.ndarray
    zhi: np.ndarray
    has_bounds: bool


class Task(NamedTuple):
    """What the arm is asked to do and what goes wrong.

    ref: (4, n) sinusoid [offset rad, amplitude rad, ω rad/s, phase rad]; f_int: (m, 4) [kind, joint
    (0-based), profile, expression index]; f_real: (m, 4) [start s, end s, rate 1/s, value
    (effectiveness or bias N m)]; dkind: the disturbance (kernel.DIST_*), d_idx: (n,) its expression
    per joint; n_expr: the scenario's expressions, consts: their constants.
    """

    ref: np.ndarray
    f_int: np.ndarray
    f_real: np.ndarray
    dkind: int
    d_idx: np.ndarray
    n_expr: int
    consts: np.ndarray


class Actuators(NamedTuple):
    """Between the command and the joints: torque limits tau_lim (n,) N m; the backup actuators
    (``backup``, limited to backup_lim (n,) N m); and, when ``dynamic``, act: (3, n) [time constant s,
    rate limit N m/s, delay steps] with dmax the longest delay, steps."""

    tau_lim: np.ndarray
    backup: bool
    backup_lim: np.ndarray
    dynamic: bool
    act: np.ndarray
    dmax: int


class Sensors(NamedTuple):
    """Between the joints and the controller: noise (rows, 2n) [rad, rad/s], a row every
    ``noise_every`` steps (no rows: none); the encoder resolution res_q rad and the reading's faults
    (``faulty``: either is set); ``measured``: the controllers' model is evaluated at the reading
    (it differs from the truth, or the model from the plant)."""

    noise: np.ndarray
    noise_every: int
    res_q: float
    faulty: bool
    measured: bool


class Limits(NamedTuple):
    """When a run stops: |q| or |q̇| above ``bound`` (diverged); with ``enforce``, q outside [qlo, qhi] (n,) rad."""

    bound: float
    qlo: np.ndarray
    qhi: np.ndarray
    enforce: bool


class State(NamedTuple):
    """What carries a run from one step to the next: x (2n,) [q rad, q̇ rad/s], the law's z (nz,) and
    hold (3, n), the sampled controller's held [u_c, u_b, spare] N m."""

    x: np.ndarray
    z: np.ndarray
    hold: np.ndarray


class Workspace(NamedTuple):
    """Scratch the kernel works in (it persists across slices with the state)."""

    M: np.ndarray  # (n, n) the plant's mass matrix, kg m²
    Mm: np.ndarray  # (n, n) the controllers' model at the reading
    L: np.ndarray  # (n, n) Cholesky factor
    hb: np.ndarray  # (n,) the plant's C q̇ + G, N m
    hm: np.ndarray  # (n,) the model's, at the reading
    qr: np.ndarray  # (n,) the reference and its derivatives
    qdr: np.ndarray
    qddr: np.ndarray
    qm: np.ndarray  # (n,) the reading of q, q̇
    qdm: np.ndarray
    uc: np.ndarray  # (n,) the command, the backup's command, N m
    ub: np.ndarray
    qdd: np.ndarray  # (n,) the plant's acceleration, rad/s²
    rho: np.ndarray  # (n,) effectiveness, bias N m of the plant faults (kernel.fault_levels)
    bias: np.ndarray
    pw: np.ndarray  # (PW_ROWS, n) plant scratch
    vars: np.ndarray  # (1 + 3n,) expression variables [t, q, q̇, u]
    ev: np.ndarray  # (n_expr,) expression values
    kx: np.ndarray  # (4, 2n) RK4 slopes of x
    kz: np.ndarray  # (4, nz) RK4 slopes of z
    xs: np.ndarray  # (2n,) stage x: the view vars[1:1 + 2n]
    zs: np.ndarray  # (nz,) stage z
    zlog: np.ndarray  # (nz,) z as logged
    dzv: np.ndarray  # (nz,) the sampled controller's ż
    out: np.ndarray  # (n_out,) the law's signals
    held: np.ndarray  # (n_out,) the same, held in sampled mode
    work: np.ndarray  # (rows, n) the law's scratch
    xa: np.ndarray  # (n,) actuator state τ_a, N m
    ka: np.ndarray  # (4, n) RK4 slopes of τ_a
    dbuf: np.ndarray  # (dmax + 1, 4, n) recent commands (actuator delay), per RK4 stage
    stuck: np.ndarray  # (m, 2) stuck readings [held?, value]
    mheld: np.ndarray  # (2, n) the reading, held in sampled mode (for the log)
    ua: np.ndarray  # (n,) the actuators' output
    tq: np.ndarray  # (5, n) the logged torque's accumulators (kernel.run_chunk)
    tstage: np.ndarray  # (2, 4, n) u and τ at each RK4 stage of the step, N m
    span: np.ndarray  # (3,) [lo s, hi s, constant 1/0]: no plant fault starts or ends for t in [lo, hi)
    on: np.ndarray  # (2m + 1,) int: [count, (joint, expression index) of each active additive fault]
    g_on: np.ndarray  # (m,) their levels
    rhs: np.ndarray  # (n,) the right-hand side of M q̈ = rhs, N m


class Logs(NamedTuple):
    """What the kernel records, one row every log_every steps: t (n_log,) s; rows (n_log, N_SIGNALS, n)
    the core signals (kernel.Q ...); z (n_log, nz); out (n_log, n_out); meas (rows, 2, n) the reading
    [q, q̇] (no rows: not logged); faults (n_log, m) bool."""

    t: np.ndarray
    rows: np.ndarray
    z: np.ndarray
    out: np.ndarray
    meas: np.ndarray
    faults: np.ndarray
