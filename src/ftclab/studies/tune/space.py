"""The search space: one :class:`Dimension` per ``[space]`` key, as an Optuna distribution and as overrides.

A key is a dotted scenario key as ``ftclab run --set`` takes it (``plant.m2``, ``faults.0.start``,
``controllers.inftsmc.k1``), or one joint of a per-joint gain: ``controllers.<label>.<gain>[j]``
with j counted from 1, like a fault's ``joint`` and the metrics' ``.j1`` (the rest of the gain's
joints keep the base scenario's values).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from ftclab.sim.scenario import toml_value

#: ``controllers.<label>.<gain>[j]``: one joint (from 1) of a per-joint gain.
JOINT_KEY = re.compile(r"^(?P<gain>controllers\.[A-Za-z0-9_-]+\.[A-Za-z_][A-Za-z0-9_]*)\[(?P<j>[0-9]+)\]$")

KINDS = ("uniform", "log_uniform", "int", "choice")


@dataclass(frozen=True)
class Dimension:
    """One tuned key: its kind and bounds (or choices), and where it lands in the scenario."""

    key: str  # as written in the tuning file, the Optuna parameter's name
    kind: str  # one of KINDS
    low: float | int | None = None
    high: float | int | None = None
    step: float | int | None = None
    choices: tuple[Any, ...] = ()
    target: str = ""  # the scenario key set (the gain itself for a joint key)
    joint: int | None = None  # 0-based element of the per-joint gain, for a joint key

    def distribution(self) -> Any:
        """The Optuna distribution of this key."""
        from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

        if self.kind == "choice":
            return CategoricalDistribution(list(self.choices))
        if self.kind == "int":
            return IntDistribution(int(self.low), int(self.high), step=int(self.step or 1))  # type: ignore[arg-type]
        if self.kind == "log_uniform":
            return FloatDistribution(float(self.low), float(self.high), log=True)  # type: ignore[arg-type]
        return FloatDistribution(float(self.low), float(self.high), step=self.step)  # type: ignore[arg-type]

    def extremes(self) -> list[Any]:
        """The values validation tries: the two ends of a range, every choice."""
        return list(self.choices) if self.kind == "choice" else [self.low, self.high]

    def grid(self) -> list[Any] | None:
        """Every value of a discrete dimension (the grid sampler's axis); None for a continuous one."""
        if self.kind == "choice":
            return list(self.choices)
        if self.kind == "int":
            return list(range(int(self.low), int(self.high) + 1, int(self.step or 1)))  # type: ignore[arg-type]
        if self.kind == "uniform" and self.step is not None:
            n = int(round((float(self.high) - float(self.low)) / float(self.step)))  # type: ignore[arg-type]
            return [float(self.low) + i * float(self.step) for i in range(n + 1)]  # type: ignore[arg-type]
        return None


def distributions(dims: Sequence[Dimension]) -> dict[str, Any]:
    return {d.key: d.distribution() for d in dims}


def plain(v: Any) -> Any:
    """An Optuna value as the scenario takes it (numpy scalars to Python numbers)."""
    if hasattr(v, "item"):
        return v.item()
    return v


def overrides(dims: Sequence[Dimension], params: Mapping[str, Any], joint_base: Mapping[str, list[float]]) -> list[str]:
    """The ``key=value`` overrides of one trial's ``params`` (``joint_base``: each per-joint gain's
    base values, (n,), the list the joint keys edit)."""
    out: list[str] = []
    lists: dict[str, list[float]] = {}
    for d in dims:
        v = plain(params[d.key])
        if d.joint is None:
            out.append(f"{d.target}={toml_value(v)}")
        else:
            lst = lists.setdefault(d.target, list(joint_base[d.target]))
            lst[d.joint] = float(v)
    out += [f"{k}={toml_value(v)}" for k, v in lists.items()]
    return out


def finite_pair(a: Any, b: Any) -> bool:
    return all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in (a, b))
