"""The registry of controllers: their parameters, units, valid ranges and source equations.

The numeric laws live in :mod:`ftclab.sim.controllers`; this module is pure data so that the scenario
layer, the docs and the CLI can describe controllers without importing the numeric stack.
Parameter order here is the order of the kernel's parameter vector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

ZERO = 0
COMPUTED_TORQUE = 1
NTSMC = 2
NFTSMC = 3
INFTSMC = 4
INFTSMC_REDUNDANT = 5


@dataclass(frozen=True)
class Param:
    """One controller parameter. ``low``/``high`` bound it; ``*_open`` excludes the bound."""

    name: str
    default: float | bool
    unit: str
    doc: str
    source: str = ""
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    boolean: bool = False

    def range_text(self) -> str:
        """The valid range as an interval, e.g. ``(1, 2)`` or ``[0, inf)``."""
        if self.boolean:
            return "true | false"
        lo = "(" if self.low_open or math.isinf(self.low) else "["
        hi = ")" if self.high_open or math.isinf(self.high) else "]"
        return f"{lo}{_num(self.low)}, {_num(self.high)}{hi}"

    def contains(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if value < self.low or (self.low_open and value == self.low):
            return False
        if value > self.high or (self.high_open and value == self.high):
            return False
        return True


def _num(x: float) -> str:
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:g}"


@dataclass(frozen=True)
class ControllerSpec:
    """A registered controller: kernel id, parameters, which internal signals it logs."""

    name: str
    kind: int
    summary: str
    params: tuple[Param, ...]
    signals: tuple[str, ...] = ()
    needs_backup: bool = False
    checks: tuple[tuple[str, str, str], ...] = field(default=())  # (a, "<"|">", b) constraints

    def param(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)


POS = dict(low=0.0, low_open=True)
NONNEG = dict(low=0.0)

_INFTSMC_PARAMS: tuple[Param, ...] = (
    Param("k1", 1.0, "1/s", "gain of s = ė + k1 e", "(7)", **POS),
    Param("k2", 0.8, "(rad/s)^p / rad", "gain of σ2 = s^[p] + k2 e", "(7)", **POS),
    Param("p", 9 / 7, "1", "exponent of s^[p]; the paper's '9' is read as 9/7 (docs/paper.md, § Gains)", "(7)",
          low=1.0, high=2.0, low_open=True, high_open=True),
    Param("zeta", 180.0, "1/s", "ζ, linear gain of the virtual control α1 and of ϑ2", "(16), (19)", **POS),
    Param("beta", 60.0, "1", "β, gain of the fractional-power terms", "(16), (19)", **POS),
    Param("gamma", 0.6, "1", "γ, exponent of ϑ^[γ] (also the paper's r)", "(16), (30)",
          low=0.5, high=1.0, low_open=True, high_open=True),
    Param("varsigma", 0.15, "1", "ς, small constant added to Λ̂ (the paper's η)", "(19), (24)", **NONNEG),
    Param("delta", 0.5, "1", "δ, adaptation law Λ̂̇ = ‖ϑ2‖₁ / δ", "(23)", **POS),
    Param("omega", 0.15, "1", "ω, boundary layer of sat(ϑ2)", "(29)", **POS),
    Param("eps_s", 1e-3, "rad/s", "ε_s, Ξ_i = p max(|s_i|, ε_s)^(p-1) (regularises Ξ⁻¹)",
          "docs/paper.md, § Errata, 2", **POS),
    Param("eps_alpha", 1e-2, "rad s", "ε_α, floor of |ϑ1| in |ϑ1|^(γ-1) of α̇1",
          "(30), docs/paper.md, § Errata, 3", **POS),
    Param("lambda0", 0.0, "1", "Λ̂(0)", "(23)", **NONNEG),
    Param("lambda_deadzone", 0.0, "1", "Λ̂ is frozen while ‖ϑ2‖₁ is below this (0: the paper's law)",
          "docs/paper.md, § Errata, 6", **NONNEG),
    Param("lambda_per_joint", False, "", "one Λ̂_i per joint driven by |ϑ2_i| instead of one Λ̂",
          "docs/paper.md, § Errata, 6", boolean=True),
)

_REDUNDANT_PARAMS: tuple[Param, ...] = _INFTSMC_PARAMS + (
    Param("rho_gain", 1.0, "1", "adaptation gain of ρ̂̇_i = gain (M⁻ᵀ Ξ ϑ2)_i u_ci", "(36)-(37)", **NONNEG),
    Param("rho0", 1.0, "1", "ρ̂(0), initial effectiveness estimate", "(34)", low=0.0, high=1.0),
    Param("projection", True, "",
          "project ρ̂ onto [0, 1] (the literal law diverges: docs/paper.md, § Redundant controller)",
          "docs/paper.md, § Redundant controller", boolean=True),
)

CONTROLLERS: dict[str, ControllerSpec] = {
    "inftsmc": ControllerSpec(
        "inftsmc",
        INFTSMC,
        "The paper's integral nonsingular fast terminal SMC with adaptive Λ̂: (24) with α̇1 of "
        "Remark 3, sat (29) and the adaptation (23).",
        _INFTSMC_PARAMS,
        signals=("theta1", "theta2", "lambda_hat"),
    ),
    "inftsmc_redundant": ControllerSpec(
        "inftsmc_redundant",
        INFTSMC_REDUNDANT,
        "The redundant controller (32)-(37): the INFTSMC command u_c plus u_b = (1 - ρ̂) u_c "
        "delivered by the backup actuator, with ρ̂ estimated online.",
        _REDUNDANT_PARAMS,
        signals=("theta1", "theta2", "lambda_hat", "rho_hat"),
        needs_backup=True,
    ),
    "ntsmc": ControllerSpec(
        "ntsmc",
        NTSMC,
        "Nonsingular terminal SMC (Feng, Yu, Man 2002): s = e + β⁻¹ ė^[p/q], "
        "a = q̈_d - β (q/p) ė^[2-p/q] - K sat(s/φ), τ = M a + C q̇ + G.",
        (
            Param("beta", 1.0, "1", "β of the sliding variable", "Feng 2002", **POS),
            Param("p_over_q", 5 / 3, "1", "p/q, ratio of odd integers", "Feng 2002",
                  low=1.0, high=2.0, low_open=True, high_open=True),
            Param("K", 25.0, "rad/s²", "switching gain", "Feng 2002", **POS),
            Param("phi", 0.05, "rad", "boundary layer of sat(s/φ)", "Feng 2002", **POS),
        ),
    ),
    "nftsmc": ControllerSpec(
        "nftsmc",
        NFTSMC,
        "Nonsingular fast terminal SMC (Yang & Yang 2011): s = e + k1 e^[γ1] + k2 ė^[γ2], "
        "a = q̈_d - (k2 γ2)⁻¹ ė^[2-γ2] (1 + k1 γ1 |e|^(γ1-1)) - K sat(s/φ) - k_s s.",
        (
            Param("k1", 1.0, "1", "gain of e^[γ1]", "Yang 2011", **POS),
            Param("k2", 0.5, "1", "gain of ė^[γ2]", "Yang 2011", **POS),
            Param("gamma1", 2.0, "1", "γ1 > γ2", "Yang 2011", low=1.0, low_open=True),
            Param("gamma2", 5 / 3, "1", "γ2", "Yang 2011", low=1.0, high=2.0, low_open=True, high_open=True),
            Param("K", 25.0, "rad/s²", "switching gain", "Yang 2011", **POS),
            Param("ks", 5.0, "1/s²", "linear reaching gain k_s", "Yang 2011", **NONNEG),
            Param("phi", 0.05, "rad", "boundary layer of sat(s/φ)", "Yang 2011", **POS),
        ),
        checks=(("gamma1", ">", "gamma2"),),
    ),
    "computed_torque": ControllerSpec(
        "computed_torque",
        COMPUTED_TORQUE,
        "Computed torque on the model: τ = M (q̈_d - kd ė - kp e) + C q̇ + G.",
        (
            Param("kp", 100.0, "1/s²", "proportional gain", "", **POS),
            Param("kd", 20.0, "1/s", "derivative gain", "", **POS),
        ),
    ),
    "zero": ControllerSpec("zero", ZERO, "No torque (free arm), for model checks.", ()),
}

