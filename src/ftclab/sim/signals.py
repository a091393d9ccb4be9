"""The signals a run logs, each declared once: its name, shape, unit, meaning and where it comes from.

Every other module takes a signal's name from here (``sig[E.name]``), not from a string of its own
(tests/sim/test_signals.py counts the files that spell one): the kernel's log rows, the engine's log
order, the names a law may not take, the MCAP fields, the reader, replay, compare, the exports, the
metrics, the paper's studies and docs/signals.md.

:data:`CORE` are the signals of every run, in log order; a controller's channel holds, in this order,
``t``, the state and error (``q`` .. ``e_dot``), the reading (``q_meas``, ``q_dot_meas``: only when it
differs from the truth), the law's own signals, then ``u``, ``tau``, ``tau_energy`` and
``faults_active`` (``ftclab.sim.engine.signal_names``). A law declares its own signals beside it, in
``@controller``'s ``signals=`` / ``state_signals=``, with a :class:`Signal` as the key to give their
unit and meaning; the four of the paper's laws that have fields of their own in the MCAP message
``ftclab.Step`` (:data:`STEP_LAW`) are declared here, since the log format names them.

Pure data: no numpy, no numba.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["Signal", "Source", "CORE", "KERNEL_ROWS", "READING", "RESERVED", "STEP_LAW", "law_signal",
           "T", "Q", "Q_DOT", "Q_REF", "Q_DOT_REF", "E", "E_DOT", "Q_MEAS", "Q_DOT_MEAS", "U", "TAU", "TAU_ENERGY",
           "FAULTS_ACTIVE", "THETA1", "THETA2", "LAMBDA_HAT", "RHO_HAT"]

#: Where a logged signal comes from: the log's clock (t_log), a row of the kernel's log array
#: (``ftclab.sim.kernel.SIGNAL_NAMES``), the controller's reading (meas_log), the law (its ``out`` or a
#: part of its state z), or the fault flags (fa_log).
Source = Literal["clock", "kernel", "reading", "law", "faults"]


@dataclass(frozen=True)
class Signal:
    """One logged signal.

    name: the key in a run's signals and the protobuf field name in signals.mcap (snake_case);
    shape: the columns per step, as text: ``"1"`` one value, ``"n"`` one per joint, ``"m"`` one per
    fault, or a law's own (``"2n"``, ``"1 or n"``); unit: SI text, ``"1"`` dimensionless, ``""`` for
    flags; meaning: one sentence for the docs; source: see :data:`Source`; symbol: the legend symbol
    in plots and recordings (empty: the name).
    """

    name: str
    shape: str
    unit: str
    meaning: str
    source: Source = "law"
    symbol: str = ""

    @property
    def label(self) -> str:
        """The legend symbol (the name when the signal has none)."""
        return self.symbol or self.name


T = Signal("t", "1", "s", "simulated time of the step", "clock", "t")
Q = Signal("q", "n", "rad", "joint positions (the plant's, not the reading)", "kernel", "q")
Q_DOT = Signal("q_dot", "n", "rad/s", "joint velocities", "kernel", "q̇")
Q_REF = Signal("q_ref", "n", "rad", "reference positions q_d", "kernel", "q_d")
Q_DOT_REF = Signal("q_dot_ref", "n", "rad/s", "reference velocities q̇_d", "kernel", "q̇_d")
E = Signal("e", "n", "rad", "tracking error q − q_d", "kernel", "e")
E_DOT = Signal("e_dot", "n", "rad/s", "tracking error rate q̇ − q̇_d", "kernel", "ė")
Q_MEAS = Signal("q_meas", "n", "rad", "the controller's reading of q (logged when it differs from the truth: "
                "sensor faults, noise, quantisation)", "reading")
Q_DOT_MEAS = Signal("q_dot_meas", "n", "rad/s", "the controller's reading of q̇ (logged with q_meas)", "reading")
U = Signal("u", "n", "N m", "commanded torque; at t = 0 the sample, after that its mean over the logging "
           "interval that ends at the row (the RK4 quadrature of every step in it)", "kernel", "u")
TAU = Signal("tau", "n", "N m", "torque applied to the plant, the interval mean like u", "kernel", "τ")
TAU_ENERGY = Signal("tau_energy", "n", "N² m² s", "∫₀ᵗ τ² dt of the applied torque by the same quadrature over "
                    "every step (0 at t = 0): the energy metric", "kernel", "∫τ²")
FAULTS_ACTIVE = Signal("faults_active", "m", "", "whether each fault is active at the step, in the order of the "
                       "log's fault labels", "faults")

#: The signals of every run, in log order (a law's own signals go between the reading and u).
CORE: tuple[Signal, ...] = (T, Q, Q_DOT, Q_REF, Q_DOT_REF, E, E_DOT, Q_MEAS, Q_DOT_MEAS, U, TAU, TAU_ENERGY,
                            FAULTS_ACTIVE)
#: The rows of the kernel's log array, in row order.
KERNEL_ROWS: tuple[str, ...] = tuple(s.name for s in CORE if s.source == "kernel")
#: The controller's reading of q and q̇, logged when it differs from the truth.
READING: tuple[str, ...] = tuple(s.name for s in CORE if s.source == "reading")
#: Names ftclab logs itself: a law's own signals may not take them.
RESERVED: frozenset[str] = frozenset(s.name for s in CORE)

# The paper's laws' signals that have fields of ftclab.Step (8..11): declared here, not in
# ftclab.sim.controllers.inftsmc, because the log format names them (and the store must not import numba).
THETA1 = Signal("theta1", "n", "rad s", "ϑ1 = σ1, the integral sliding variable of the INFTSMC (docs/paper.md)",
                symbol="ϑ1")
THETA2 = Signal("theta2", "n", "rad", "ϑ2 = σ2 − α1, the backstepping error of the INFTSMC that drives Λ̂ "
                "(docs/paper.md)", symbol="ϑ2")
LAMBDA_HAT = Signal("lambda_hat", "1 or n", "1", "Λ̂, the adaptive switching gain of (23): one, or one per joint "
                    "with lambda_per_joint", symbol="Λ̂")
RHO_HAT = Signal("rho_hat", "n", "1", "ρ̂, the estimated effectiveness of the primary actuators (34)-(37) of the "
                 "redundant law", symbol="ρ̂")
#: In the order of their fields of ftclab.Step.
STEP_LAW: tuple[Signal, ...] = (THETA1, THETA2, LAMBDA_HAT, RHO_HAT)


def law_signal(name: str, width: object = "") -> Signal:
    """The record of a law's signal declared by a plain name (a plugin's ``signals={"s": "n"}``): no unit or
    meaning known; the shape is the width when it is text or a number."""
    shape = str(width) if isinstance(width, (str, int)) and not isinstance(width, bool) else ""
    return Signal(name, shape, "", "")
