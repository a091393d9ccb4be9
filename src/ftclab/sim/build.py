"""From a validated scenario to the plain arrays the kernel consumes (no I/O, no pydantic inside)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from ftclab.sim import kernel as K
from ftclab.sim import records as R
from ftclab.sim import rigidgen
from ftclab.sim.expr import Program, compile_expressions
from ftclab.sim.law import LawSpec, Sizes, gain_fields, parameter_vector, sizes, state_arrays
from ftclab.sim.lawgen import native
from ftclab.sim.plants import PW_ROWS, URDF, PlantModel, planar, scaled, two_link_tool, urdf
from ftclab.sim.scenario import (
    ControllerConfig,
    PlanarPlant,
    Scenario,
    SinusoidReference,
    UrdfPlant,
    expression_fields,
)


@dataclass(frozen=True)
class SimSpec:
    """Everything one controller's run needs, as arrays. Shapes in ftclab.sim.kernel.

    law: the registered law; sizes: its array sizes here; cp: its parameter vector, gains: how the
    law reads it by name (:func:`ftclab.sim.law.gain_fields`); z0, zlo, zhi: its initial state and
    state bounds (nz,). model: the controllers' nominal plant (None: the plant);
    act: (3, n) actuator [time constant s, rate limit N m/s, delay steps] (None: ideal actuators), dmax
    its longest delay; res_q: encoder resolution, rad; sensor_faults: any fault of the reading. qlo, qhi: (n,) the position limits, rad (±inf: none;
    a urdf plant's), and enforce_limits: whether leaving them stops the run (status "limit").
    """

    label: str
    controller: str
    plant: PlantModel
    law: LawSpec
    sizes: Sizes
    cp: np.ndarray
    x0: np.ndarray
    z0: np.ndarray
    zlo: np.ndarray
    zhi: np.ndarray
    ref: np.ndarray
    f_int: np.ndarray
    f_real: np.ndarray
    fault_labels: tuple[str, ...]
    fault_starts: tuple[float, ...]
    dkind: int
    d_idx: np.ndarray
    program: Program
    tau_lim: np.ndarray
    backup: bool
    backup_lim: np.ndarray
    noise: np.ndarray
    noise_every: int
    bound: float
    mode: int
    h: float
    n_steps: int
    ctrl_every: int
    log_every: int
    late_window: float
    settle_band: float
    qlo: np.ndarray | None = None
    qhi: np.ndarray | None = None
    enforce_limits: bool = False
    model: PlantModel | None = None
    act: np.ndarray | None = None
    dmax: int = 0
    res_q: float = 0.0
    sensor_faults: bool = False
    gains: tuple[tuple[str, str, int], ...] = ()

    @property
    def nominal(self) -> PlantModel:
        """The controllers' model (the plant itself unless [model] says otherwise)."""
        return self.plant if self.model is None else self.model

    @property
    def has_actuators(self) -> bool:
        """Whether the actuators lag, are rate limited or delayed."""
        return self.act is not None

    @property
    def has_sensors(self) -> bool:
        """Whether the reading is quantised or has faults."""
        return self.res_q > 0.0 or self.sensor_faults

    @property
    def logs_reading(self) -> bool:
        """Whether the controller's reading differs from the truth, so is logged (q_meas, q_dot_meas)."""
        return self.has_sensors or self.noise.shape[0] > 0

    @property
    def position_limits(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(lower, upper) (n,) rad of a plant that has position limits (a urdf arm), else None."""
        return None if self.qlo is None or self.qhi is None else (self.qlo, self.qhi)

    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def signals(self) -> tuple[str, ...]:
        """The law's own logged signals, in log order."""
        return self.law.signal_names

    def native(self):
        """The law's compiled wrapper (:mod:`ftclab.sim.lawgen`; compiled or loaded on first use)."""
        return native(self.law, self.n, self.sizes, self.gains)

    @property
    def duration(self) -> float:
        return self.n_steps * self.h


def build_plant(sc: Scenario) -> PlantModel:
    """The simulated plant."""
    return plant_of(sc.plant)


def build_model(sc: Scenario, plant: PlantModel) -> PlantModel:
    """The controllers' nominal model: [model] over the plant's keys, masses and inertias × model.scale."""
    base = plant if sc.nominal_plant is None else plant_of(sc.nominal_plant)
    return base if sc.nominal_scale == 1.0 else scaled(base, sc.nominal_scale)


def plant_of(p: Any) -> PlantModel:
    """A PlantModel from a validated plant config."""
    if isinstance(p, UrdfPlant):
        return urdf(p.arm)
    if isinstance(p, PlanarPlant):
        return planar(masses=np.array(p.masses), lengths=np.array(p.lengths), com=np.array(p.com),
                      inertias=np.array(p.inertias), g=p.g)
    if p.e1 is not None:
        e1 = p.e1
    elif p.gravity == "paper":
        e1 = -7.0 / 12.0
    else:
        e1 = p.m1 * p.l1 * p.lc1 - p.I1 - p.m1 * p.lc1**2
    e2 = p.e2 if p.e2 is not None else p.g / p.l1
    return two_link_tool(m1=p.m1, l1=p.l1, lc1=p.lc1, I1=p.I1, me=p.me, lce=p.lce, Ie=p.Ie, de=p.de,
                         e1=e1, e2=e2, tool_length=p.tool_length)


def _reference(sc: Scenario, n: int) -> np.ndarray:
    r = sc.reference
    ref = np.zeros((4, n))
    if isinstance(r, SinusoidReference):
        ref[0], ref[1], ref[2], ref[3] = r.offset, r.amplitude, r.omega, r.phase
    else:
        ref[0] = r.position
    return ref


_FAULT_KIND = {"additive_acceleration": K.FAULT_ADDITIVE, "effectiveness": K.FAULT_EFFECTIVENESS, "bias": K.FAULT_BIAS,
               "sensor_bias": K.FAULT_SENSOR_BIAS, "sensor_drift": K.FAULT_SENSOR_DRIFT,
               "sensor_stuck": K.FAULT_SENSOR_STUCK}
_FAULT_VALUE = {"effectiveness": "effectiveness", "bias": "torque", "sensor_bias": "bias", "sensor_drift": "drift"}


def _per_joint(value: Any, n: int, default: float) -> np.ndarray:
    if value is None:
        return np.full(n, default)
    return np.array(value if isinstance(value, list) else [value] * n, dtype=np.float64)


def _actuators(sc: Scenario, n: int, h: float) -> tuple[np.ndarray, int]:
    """act: (3, n) [time constant s, rate limit N m/s, delay steps] and the longest delay, steps."""
    a = sc.actuators
    T = _per_joint(a.time_constant, n, 0.0)
    R = _per_joint(a.rate_limit, n, np.inf)
    T = np.where((T == 0.0) & np.isfinite(R), h, T)  # a rate limit alone: a lag of one step
    D = np.round(_per_joint(a.delay, n, 0.0) / h)
    return np.stack([T, R, D]), int(D.max()) if n else 0


def build(sc: Scenario, ctrls: list[ControllerConfig], file: str | None = None) -> list[SimSpec]:
    """One SimSpec per controller, all sharing the plant, faults and the noise draw (same seed)."""
    plant = build_plant(sc)
    n = plant.n
    texts, fields = expression_fields(sc)
    program = compile_expressions(texts, n, file=file, fields=fields)
    idx = {f: i for i, f in enumerate(fields)}

    m = len(sc.faults)
    f_int = np.zeros((m, 4), dtype=np.int64)
    f_real = np.zeros((m, 4))
    for i, f in enumerate(sc.faults):
        f_int[i] = (_FAULT_KIND[f.kind], f.joint - 1, 1 if f.profile == "incipient" else 0,
                    idx.get(f"faults.{i}.expression", -1))
        value = getattr(f, _FAULT_VALUE[f.kind]) if f.kind in _FAULT_VALUE else 0.0
        f_real[i] = (f.start, np.inf if f.end is None else f.end,
                     f.rate if f.profile == "incipient" else 0.0, value)
    dkind = {"none": K.DIST_NONE, "paper_eq40": K.DIST_PAPER_EQ40, "expression": K.DIST_EXPRESSION}[sc.disturbance.kind]
    d_idx = np.array([idx[f"disturbance.torque.{i}"] for i in range(n)] if dkind == K.DIST_EXPRESSION else [0] * n,
                     dtype=np.int64)

    s = sc.sim
    h = s.step
    n_steps = int(round(s.duration / h))
    ctrl_every = int(round(s.control_period / h))
    log_every = int(round(s.log_period / h))
    mode = K.MODE_SAMPLED if s.mode == "sampled" else K.MODE_CONTINUOUS
    noise_every = ctrl_every if mode == K.MODE_SAMPLED else 1
    if sc.sensor.noise_q > 0 or sc.sensor.noise_qd > 0:
        rng = np.random.default_rng(s.seed)
        rows = n_steps // noise_every + 1
        std = np.concatenate([np.full(n, sc.sensor.noise_q), np.full(n, sc.sensor.noise_qd)])
        noise = rng.standard_normal((rows, 2 * n)) * std
    else:
        noise = np.zeros((0, 2 * n))

    act = sc.actuators
    if act.torque_limit == "urdf":
        assert plant.arm is not None  # the schema allows "urdf" for a urdf plant only
        tau_lim = plant.arm.effort.copy()
    else:
        tau_lim = np.array(act.torque_limit if act.torque_limit else [np.inf] * n, dtype=np.float64)
    qlo = plant.arm.lower if plant.arm is not None else None
    qhi = plant.arm.upper if plant.arm is not None else None
    backup_lim = np.array(act.backup_limit if act.backup_limit else [np.inf] * n, dtype=np.float64)
    x0 = np.concatenate([np.array(sc.plant.q0, dtype=np.float64), np.array(sc.plant.qd0, dtype=np.float64)])
    ref = _reference(sc, n)
    labels = tuple(f.display_label() for f in sc.faults)
    starts = tuple(f.start for f in sc.faults)

    model = build_model(sc, plant)
    same = (model.kind == plant.kind and np.array_equal(model.pp, plant.pp) and np.array_equal(model.pA, plant.pA)
            and np.array_equal(model.pg, plant.pg))
    act_arr, dmax = _actuators(sc, n, h)
    ideal = dmax == 0 and not np.any(act_arr[0] > 0.0) and not np.any(np.isfinite(act_arr[1]))
    sensor_faults = any(f.kind.startswith("sensor_") for f in sc.faults)

    specs = []
    for c in ctrls:
        law = c.spec
        cp = parameter_vector(law, c.params, n)
        gains = gain_fields(law, c.params, n)
        z0, zlo, zhi = state_arrays(law, n, c.params)
        specs.append(
            SimSpec(
                label=c.label, controller=c.type, plant=plant, law=law, sizes=sizes(law, n, c.params), cp=cp,
                x0=x0, z0=z0, zlo=zlo, zhi=zhi, ref=ref, f_int=f_int, f_real=f_real, fault_labels=labels,
                fault_starts=starts, dkind=dkind, d_idx=d_idx,
                program=program, tau_lim=tau_lim, backup=act.backup, backup_lim=backup_lim, noise=noise,
                noise_every=noise_every, bound=s.divergence_bound, mode=mode, h=h, n_steps=n_steps,
                ctrl_every=ctrl_every, log_every=log_every, late_window=sc.metrics.late_window,
                settle_band=sc.metrics.settle_band, qlo=qlo, qhi=qhi, enforce_limits=s.enforce_position_limits,
                model=None if same else model, act=None if ideal else act_arr, dmax=dmax,
                res_q=sc.sensor.resolution_q, sensor_faults=sensor_faults, gains=gains,
            )
        )
    for spec in specs:  # compile (or load) each law now: a law that does not compile fails before any run
        spec.native()
    return specs


def with_controller(spec: SimSpec, c: ControllerConfig, sz: Sizes | None = None) -> SimSpec:
    """``spec`` with controller ``c`` instead of its own, on the same scenario: what :func:`build`
    gives for ``c`` (its law's arrays made by the same functions), the shared arrays reused; a
    tune's trial that changes only gains. ``sz``: ``c``'s sizes where the caller has them."""
    law, n = c.spec, spec.n
    z0, zlo, zhi = state_arrays(law, n, c.params)
    out = replace(spec, label=c.label, controller=c.type, law=law, sizes=sz or sizes(law, n, c.params),
                  cp=parameter_vector(law, c.params, n), gains=gain_fields(law, c.params, n), z0=z0, zlo=zlo,
                  zhi=zhi)
    out.native()
    return out


class KernelInputs(NamedTuple):
    """What the kernel reads and never writes, as its records (:mod:`ftclab.sim.records`)."""

    clock: R.Clock
    plant: R.PlantArrays
    model: R.PlantArrays
    law: R.LawArrays
    task: R.Task
    actuators: R.Actuators
    sensors: R.Sensors
    limits: R.Limits


def _plant_arrays(p: PlantModel) -> R.PlantArrays:
    dynamics = rigidgen.native(p.pp) if p.kind == URDF else rigidgen.absent()
    return R.PlantArrays(int(p.kind), p.pp, p.pA, p.pg, dynamics)


def kernel_inputs(spec: SimSpec) -> KernelInputs:
    """The kernel's read-only records of one controller's run (scalars cast to the kernel's types)."""
    n = spec.n
    prog = spec.program
    limits = spec.position_limits
    qlo, qhi = limits if limits is not None else (np.full(n, -np.inf), np.full(n, np.inf))
    measured = spec.noise.shape[0] > 0 or spec.has_sensors or spec.model is not None
    return KernelInputs(
        clock=R.Clock(int(spec.n_steps), float(spec.h), int(spec.mode), int(spec.ctrl_every), int(spec.log_every)),
        plant=_plant_arrays(spec.plant),
        model=_plant_arrays(spec.nominal),
        law=R.LawArrays(spec.cp, spec.zlo, spec.zhi,
                        bool(np.isfinite(spec.zlo).any() or np.isfinite(spec.zhi).any())),
        task=R.Task(spec.ref, spec.f_int, spec.f_real, int(spec.dkind), spec.d_idx, int(prog.n_expr), prog.consts),
        actuators=R.Actuators(spec.tau_lim, bool(spec.backup), spec.backup_lim, spec.has_actuators,
                              spec.act if spec.act is not None else np.zeros((3, n)), int(spec.dmax)),
        sensors=R.Sensors(spec.noise, int(spec.noise_every), float(spec.res_q), spec.has_sensors, measured),
        limits=R.Limits(float(spec.bound), qlo, qhi, bool(spec.enforce_limits)),
    )


def allocate(spec: SimSpec) -> tuple[R.State, R.Workspace, R.Logs]:
    """The arrays one run writes: its initial state, the kernel's workspace and the empty logs."""
    n = spec.n
    m = spec.f_int.shape[0]
    sz = spec.sizes
    nz = sz.state
    n_log = spec.n_steps // spec.log_every + 1
    state = R.State(spec.x0.copy(), spec.z0.copy(), np.zeros((3, n)))
    vars_ = np.empty(1 + 3 * n)
    ws = R.Workspace(
        M=np.empty((n, n)), Mm=np.empty((n, n)), L=np.empty((n, n)),
        hb=np.empty(n), hm=np.empty(n), qr=np.empty(n), qdr=np.empty(n), qddr=np.empty(n), qm=np.empty(n),
        qdm=np.empty(n), uc=np.empty(n), ub=np.empty(n), qdd=np.empty(n), rho=np.empty(n), bias=np.empty(n),
        pw=np.empty((PW_ROWS, n)), vars=vars_, ev=np.empty(max(spec.program.n_expr, 1)),
        kx=np.empty((4, 2 * n)), kz=np.empty((4, nz)), xs=vars_[1:1 + 2 * n], zs=np.empty(nz), zlog=np.empty(nz),
        dzv=np.empty(nz), out=np.zeros(max(sz.out, 1)), held=np.zeros(max(sz.out, 1)),
        work=np.zeros((max(sz.work, 1), n)), xa=np.zeros(n), ka=np.zeros((4, n)),
        dbuf=np.zeros((spec.dmax + 1, 4, n)), stuck=np.zeros((max(m, 1), 2)), mheld=np.zeros((2, n)),
        ua=np.empty(n), tq=np.zeros((5, n)), tstage=np.zeros((2, 4, n)),
        span=np.array([np.inf, -np.inf, 0.0]), on=np.zeros(2 * m + 1, dtype=np.int64), g_on=np.zeros(max(m, 1)),
        rhs=np.empty(n),
    )
    logs = R.Logs(t=np.zeros(n_log), rows=np.zeros((n_log, K.N_SIGNALS, n)), z=np.zeros((n_log, nz)),
                  out=np.zeros((n_log, sz.out)), meas=np.zeros((n_log if spec.logs_reading else 0, 2, n)),
                  faults=np.zeros((n_log, m), dtype=np.bool_))
    return state, ws, logs
