"""Realism: what stands between the law and the arm. The actuators (limits, backup, lag, rate limit,
delay), the sensor (noise, encoder quantisation) and ``[model]``, the controllers' nominal plant.

:func:`actuator_errors` checks the actuators against the plant, :func:`actuator_step_errors` against the
step; :func:`sensor_errors` the encoder resolution against the readings it must count (:data:`QUANTA`);
:func:`nominal_model` resolves ``[model]`` into the plant the controllers' M, C q̇ + G come from.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import Field, ValidationError

from ftclab.errors import ScenarioError
from ftclab.sim.scenario.messages import pydantic_errors
from ftclab.sim.scenario.plant import UrdfPlant
from ftclab.sim.scenario.settings import MAX_STEPS, SimConfig
from ftclab.sim.scenario.table import FloatList, Strict, close_names


class ActuatorConfig(Strict):
    torque_limit: FloatList | Literal["urdf"] | None = Field(
        None, description="Per-joint limit of the primary actuators, N m (> 0); \"urdf\": the URDF's effort limits "
        "(a urdf plant); none by default.")
    backup: bool = Field(True, description="A backup actuator per joint delivers the redundant controller's u_b (33).")
    backup_limit: FloatList | None = Field(None, description="Per-joint limit of the backup actuators, N m (> 0).")
    time_constant: float | FloatList | None = Field(
        None, description="First-order lag T of the primary actuators, τ̇_a = (u - τ_a) / T from τ_a = 0 (0: no lag); "
        "one value or one per joint, s.")
    rate_limit: float | FloatList | None = Field(
        None, description="Most |τ̇_a| of the primary actuators (> 0; without a time_constant they follow the "
        "command with a lag of one step while the limit does not bind); one value or one per joint, N m/s.")
    delay: float | FloatList | None = Field(
        None, description="Transport delay of the primary actuators' command (a whole multiple of sim.step; the "
        "command before t = delay is 0); one value or one per joint, s.")


class SensorConfig(Strict):
    noise_q: float = Field(0.0, ge=0, description="Std. dev. of white noise on measured q, rad (seeded by sim.seed).")
    noise_qd: float = Field(0.0, ge=0, description="Std. dev. of white noise on measured q̇, rad/s.")
    resolution_q: float = Field(0.0, ge=0, description="Encoder quantisation: the position reading is the nearest "
                                "multiple of this (2π / counts per revolution; 0: none; at least the largest reading, "
                                "sim.divergence_bound and the sensor faults' offsets, over 2^52), rad.")


def actuator_errors(act: ActuatorConfig, plant: Any, n: int, file: str | None) -> list[ScenarioError]:
    """The actuators against the plant: per-joint lengths, limits > 0, "urdf" limits of a urdf plant
    (each > 0), lag, rate limit and delay ≥ 0 (> 0) and finite."""
    errors: list[ScenarioError] = []

    def need(field: str, values: list | None) -> None:
        if values is not None and len(values) != n:
            errors.append(ScenarioError(f"has {len(values)} entries, the plant has {n} joints", file=file, field=field))

    if act.torque_limit == "urdf":
        if not isinstance(plant, UrdfPlant):
            errors.append(ScenarioError("\"urdf\" takes the limits of a urdf plant; this plant is "
                                        f"{plant.model}: give the limits, N m", file=file, field="actuators.torque_limit"))
        else:  # a limit of 0 (an effort the URDF leaves out is 0) would let the joint exert nothing
            zero = [(nm, float(e)) for nm, e in zip(plant.arm.joint_names, plant.arm.effort) if not e > 0]
            if zero:
                errors.append(ScenarioError(f"\"urdf\": the URDF's effort limit of joint {zero[0][0]!r} is "
                                            f"{zero[0][1]:g} N m, it must be > 0: give the limits, N m", file=file,
                                            field="actuators.torque_limit"))
    else:
        need("actuators.torque_limit", act.torque_limit)
    need("actuators.backup_limit", act.backup_limit)
    for key in ("torque_limit", "backup_limit"):
        lim = getattr(act, key)
        if isinstance(lim, list) and any(not (v > 0) for v in lim):
            errors.append(ScenarioError("limits must be > 0", file=file, field=f"actuators.{key}"))
    for key, strict in (("time_constant", False), ("rate_limit", True), ("delay", False)):
        value = getattr(act, key)
        if value is None:
            continue
        values = value if isinstance(value, list) else [value]
        if isinstance(value, list):
            need(f"actuators.{key}", value)
        if any(not (v > 0.0 if strict else v >= 0.0) or not math.isfinite(v) for v in values):
            errors.append(ScenarioError(f"must be {'>' if strict else '≥'} 0 and finite", file=file,
                                        field=f"actuators.{key}"))
    return errors


def actuator_step_errors(act: ActuatorConfig, sim: SimConfig, file: str | None) -> list[ScenarioError]:
    """The actuators against the step: a lag of at least one step, a delay of whole steps within the run.
    (Values that are negative or not finite are :func:`actuator_errors`'.)"""
    errors: list[ScenarioError] = []
    for key in ("time_constant", "delay"):
        value = getattr(act, key)
        values = [] if value is None else value if isinstance(value, list) else [value]
        if any(not (v >= 0.0) or not math.isfinite(v) for v in values):
            continue
        if key == "time_constant" and any(0.0 < v < sim.step for v in values):
            # the lag is integrated by the plant's explicit RK4 step: stable only for T > step / 2.785
            errors.append(ScenarioError(f"must be 0 (no lag) or at least sim.step = {sim.step:g} s", file=file,
                                        field="actuators.time_constant"))
        if key == "delay":
            for v in values:
                if v > sim.duration:
                    errors.append(ScenarioError(f"{v:g} s is longer than the run (sim.duration = {sim.duration:g} s)",
                                                file=file, field="actuators.delay"))
                    break
                ratio = v / sim.step
                if abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio) or ratio > MAX_STEPS:
                    errors.append(ScenarioError(f"{v:g} s must be a whole multiple of step = {sim.step:g} s",
                                                file=file, field="actuators.delay"))
                    break
    return errors


def delay_steps(act: ActuatorConfig, step: float) -> int:
    """The longest actuator delay, in steps (as the engine rounds it; 0: none)."""
    if act.delay is None:
        return 0
    values = act.delay if isinstance(act.delay, list) else [act.delay]
    return max(0, int(max(round(v / step) for v in values))) if values else 0


QUANTA = 2**52
"""Most quanta of encoder resolution a reading may count. The kernel quantises as floor(q / res + 0.5) * res:
below 2^52 the count q / res + 0.5 and its floor are exact in float64; from 2^63 numba's floor overflows
int64 and the reading is garbage (res = 1e-25 rad read q = 0.33 rad as -9.2e-7 rad, the run "ok")."""
NOISE_SIGMAS = 10
"""Sensor noise counted in a reading's reach: 10 standard deviations (the most of 2e10 normal draws, the
noise of the longest run, is about 7)."""


def reading_reach(sim: SimConfig, sensor: SensorConfig, faults: list[Any] | None) -> float:
    """The largest |position reading| a run can quantise, rad: the divergence bound (beyond it the run
    stops), the noise and, when ``faults`` are known, the largest sum of a joint's sensor offsets (a bias,
    or a drift over the whole run)."""
    offsets: dict[int, float] = {}
    for f in faults or []:
        if f.kind == "sensor_bias":
            offsets[f.joint] = offsets.get(f.joint, 0.0) + abs(f.bias)
        elif f.kind == "sensor_drift":
            offsets[f.joint] = offsets.get(f.joint, 0.0) + abs(f.drift) * max(sim.duration - f.start, 0.0)
    return sim.divergence_bound + NOISE_SIGMAS * sensor.noise_q + max(offsets.values(), default=0.0)


def sensor_errors(sensor: SensorConfig, sim: SimConfig, faults: list[Any] | None,
                  file: str | None) -> list[ScenarioError]:
    """An encoder resolution the kernel can count with (:data:`QUANTA`); faults None: their offsets unknown
    (the check is then of the divergence bound and the noise alone)."""
    res = sensor.resolution_q
    if res == 0.0:
        return []
    reach = reading_reach(sim, sensor, faults)
    if reach / res <= QUANTA:
        return []
    what = "sim.divergence_bound" + (", the noise" if sensor.noise_q else "") + (
        " and the sensor faults' offsets" if reach > sim.divergence_bound + NOISE_SIGMAS * sensor.noise_q else "")
    return [ScenarioError(
        f"{res:g} rad is too fine to count in float64: a reading of up to {reach:g} rad ({what}) is {reach / res:.3g} "
        f"quanta, more than 2^52 = {QUANTA:.3g}; must be 0 (no quantisation) or ≥ {reach / QUANTA:.3g} rad, or lower "
        "sim.divergence_bound",
        file=file, field="sensor.resolution_q")]


_NOT_IN_MODEL = ("model", "q0", "qd0")


def nominal_model(table: dict[str, Any], plant: Any, file: str | None) -> tuple[Any, float, list[ScenarioError]]:
    """``[model]`` resolved against the plant: (the controllers' nominal plant config, None for the plant
    itself; model.scale; the errors, every one found)."""
    table = dict(table)
    scale = 1.0
    if not table and not isinstance(plant, UrdfPlant):
        return None, scale, []
    errors: list[ScenarioError] = []
    if "scale" in table:
        value = table.pop("scale")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0 < value < math.inf):
            errors.append(ScenarioError(f"must be a number > 0, got {value!r}", file=file, field="model.scale"))
        else:
            scale = float(value)
    cls = type(plant)
    for key in list(table):
        if key in _NOT_IN_MODEL or key not in cls.model_fields:
            valid = [k for k in cls.model_fields if k not in _NOT_IN_MODEL] + ["scale"]
            errors.append(ScenarioError(f"not a key of the model of a {plant.model} plant{close_names(key, valid)}; "
                                        f"valid: {', '.join(valid)}", file=file, field=f"model.{key}"))
            table.pop(key)
    if errors:
        return None, scale, errors
    base = plant.model_dump()
    if isinstance(plant, UrdfPlant) and "payload" not in table:
        if not table and plant.payload is None:
            return None, scale, []
        base["payload"] = None  # the payload is the plant's: the controllers do not know it
    try:
        nominal = cls.model_validate({**base, **table})
    except ValidationError as err:
        return None, scale, [ScenarioError(e.message, file=file, field=f"model.{e.field}" if e.field else "model")
                             for e in pydantic_errors(err, file, cls).errors]
    if isinstance(nominal, UrdfPlant):
        try:
            nominal.load(file)
        except ScenarioError as err:
            return None, scale, [ScenarioError(e.message, file=file, field="model") for e in err.errors]
    if nominal.n != plant.n:
        return None, scale, [ScenarioError(f"the model has {nominal.n} joints, the plant {plant.n}", file=file,
                                           field="model")]
    return nominal, scale, []
