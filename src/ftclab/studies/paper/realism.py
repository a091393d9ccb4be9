"""Does the paper's claim 2 survive a real robot? Its verdict over the points of a campaign.

The shipped sweeps ``scenarios/sweeps/beyond_*.toml`` vary one realistic effect each (torque limit,
controller period, model error, encoder and noise, actuator lag) on the paper's fault case (the
2-link arm) and ``beyond_panda_*.toml`` the same on the Panda (7 joints), with the paper's three
laws and the modern baselines. For every point, claim 2 is judged exactly as ``ftclab reproduce``
judges it (:func:`ftclab.studies.paper.claims.check_claim2`): against the paper's baselines
together, and against each modern baseline alone. :func:`summary` lists the points where it holds
and fails; :func:`threshold` turns the verdicts along one swept key into "claim 2 holds for …,
fails from …".
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ftclab.studies.campaign.layout import read_campaign, read_records
from ftclab.studies.paper.claims import check_claim2

__all__ = ["PAPER_BASELINES", "PAPER", "PointVerdict", "Threshold", "verdicts", "summary", "threshold", "quantity"]

PAPER_BASELINES = ("ntsmc", "nftsmc")
#: The comparison of claim 2 as the paper makes it: INFTSMC against NTSMC and NFTSMC together.
PAPER = "paper baselines"



@dataclass(frozen=True)
class PointVerdict:
    """Claim 2 at one point: the swept values, INFTSMC's status and late RMSE, and each verdict.

    values: swept key -> the value as the tables show it (a string); raw: the same key -> the value
    as the point set it (a number, a list, ...), what :func:`threshold` orders the points by.
    inftsmc_tail: INFTSMC's late RMSE per joint, rad (n entries, None where undefined: diverged).
    worst_joint / worst_tail: the joint (from 1) with the largest late RMSE and that RMSE, rad (None
    when no joint has one, or INFTSMC did not finish: its late window is then partial).
    holds: comparison ("paper baselines" or a modern baseline's label) -> True / False (claim 2's
    criterion: a law that does not finish, INFTSMC or a baseline, makes it False) / None (not judged:
    a late RMSE is missing from the metrics).
    min_ratio: comparison -> the smallest baseline / INFTSMC late-RMSE ratio over its baselines and
    joints (claim 2 needs >= 10; None when there is none, e.g. INFTSMC diverged).
    inftsmc_t_stop: when INFTSMC's run ended, s (the duration unless it diverged).
    """

    point: int
    values: dict[str, Any]
    inftsmc_status: str
    inftsmc_tail: list[float | None]
    holds: dict[str, bool | None]
    raw: dict[str, Any] = field(default_factory=dict)
    worst_joint: int | None = None
    worst_tail: float | None = None
    min_ratio: dict[str, float | None] = field(default_factory=dict)
    inftsmc_t_stop: float | None = None


def _num(x: float) -> str:
    return f"{x:.3g}"


def _shown(raw: Any, text: str) -> str:
    """A swept value as the tables show it: a number with 3 significant digits; a list of numbers with
    6 and its runs of equal elements as value×count ([87, 87, 87, 87, 12, 12, 12] -> [87×4, 12×3]);
    anything else as written."""
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return _num(float(raw))
    if isinstance(raw, list) and raw and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in raw):
        runs: list[list[Any]] = []
        for x in raw:
            if runs and runs[-1][0] == x:
                runs[-1][1] += 1
            else:
                runs.append([x, 1])
        return "[" + ", ".join(f"{float(x):g}" + (f"×{k}" if k > 1 else "") for x, k in runs) + "]"
    return " ".join(text.split())


def _values(rec: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(shown, raw) values of a point's overrides, key by key."""
    shown: dict[str, Any] = {}
    raw: dict[str, Any] = {}
    for ov in rec.get("overrides") or []:
        key, _, text = ov.partition("=")
        try:
            value: Any = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()  # a bare word (a string), as --set reads it
        raw[key] = value
        shown[key] = _shown(value, text)
    return shown, raw


def _worst(tail: list[float | None]) -> tuple[int | None, float | None]:
    known = [(x, j + 1) for j, x in enumerate(tail) if x is not None and math.isfinite(x)]
    if not known:
        return None, None
    x, j = max(known)
    return j, x


def verdicts(cdir: Path) -> list[PointVerdict]:
    """Claim 2 at every finished point of a campaign directory, in point order."""
    manifest = read_campaign(cdir)  # a RunError naming the file when this is not a campaign
    recs = sorted((r for r in read_records(cdir).values() if r.get("metrics")), key=lambda r: r["point"])
    out = []
    for rec in recs:
        m = rec["metrics"]
        prop = m.get("inftsmc") or {}
        holds: dict[str, bool | None] = {}
        ratio: dict[str, float | None] = {}
        paper = {b: m[b] for b in PAPER_BASELINES if b in m}
        if paper:
            holds[PAPER], nums = check_claim2(prop, paper)
            ratio[PAPER] = nums.get("min_ratio")
        for label in m:
            if label != "inftsmc" and label not in PAPER_BASELINES:
                holds[label], nums = check_claim2(prop, {label: m[label]})
                ratio[label] = nums.get("min_ratio")
        tail = list(((prop.get("per_joint") or {}).get("rmse_late")) or [])
        finished = prop.get("status") == "ok"
        if not finished or not tail or any(x is None or not math.isfinite(x) for x in tail):
            ratio = {c: None for c in ratio}  # check_claim2 calls a missing INFTSMC tail an infinite ratio
        shown, raw = _values(rec)
        wj, wt = _worst(tail) if finished else (None, None)
        t_stop = prop.get("t_stop")
        out.append(PointVerdict(rec["point"], shown, str(prop.get("status")), tail, holds, raw, wj, wt, ratio,
                                None if t_stop is None else float(t_stop)))
    # what the points vary is the campaign's axes (a sweep's [set] and --set are not), in their order
    swept = [k for a in manifest.get("axes") or [] for k in a.get("keys") or []]
    for v in out:
        for d in (v.values, v.raw):
            kept = {k: d[k] for k in swept if k in d}
            d.clear()
            d.update(kept)
    return out


def _show(group: list[PointVerdict]) -> str:
    return ", ".join(" & ".join(f"{val}" for val in v.values.values()) for v in group)


def summary(vs: list[PointVerdict], comparison: str) -> str:
    """"holds for A, B; fails for C, D" over the points, in their order, for one comparison."""
    held = [v for v in vs if v.holds.get(comparison) is True]
    failed = [v for v in vs if v.holds.get(comparison) is False]
    open_ = [v for v in vs if v.holds.get(comparison) is None]
    parts = []
    parts.append(f"holds for {_show(held)}" if held else "holds nowhere")
    if failed:
        parts.append(f"fails for {_show(failed)}")
    if open_:
        parts.append(f"not judged (a late RMSE missing) for {_show(open_)}")
    return "; ".join(parts)


#: Units of the swept keys, as sentences show them (times in ms, encoder resolutions in counts/rev).
UNITS = {"actuators.torque_limit": "N m", "sim.control_period": "s", "actuators.time_constant": "s",
         "sensor.resolution_q": "rad", "sensor.noise_q": "rad", "model.me": "kg", "model.payload.mass": "kg",
         "plant.payload.mass": "kg", "model.scale": ""}
#: Short names of the swept keys, for sentences, headings and axis labels.
NAMES = {"actuators.torque_limit": "torque limit", "sim.control_period": "control period",
         "actuators.time_constant": "actuator lag", "sensor.resolution_q": "encoder resolution",
         "sensor.noise_q": "position noise", "model.me": "nominal tool mass", "model.payload.mass": "nominal payload",
         "model.scale": "model scale"}


def _order(value: Any) -> tuple[float, ...] | None:
    """A swept value as something to sort by: a number, or a list of numbers compared element by element
    (a torque limit scaled on every joint); None when it is neither."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return (float(value),)
    if isinstance(value, list) and value and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                  for x in value):
        return tuple(float(x) for x in value)
    return None


def quantity(key: str, value: Any) -> str:
    """A swept value with its unit: ms for times, counts/rev for an encoder, lists as :func:`_shown` writes them."""
    if isinstance(value, list) and value and len(set(value)) == 1:  # the same on every joint
        return quantity(key, value[0])
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        unit = UNITS.get(key, "")
        return f"{_shown(value, str(value))} {unit}".strip()
    x = float(value)
    unit = UNITS.get(key, "")
    if unit == "s":
        return f"{x * 1e3:g} ms"
    if key == "sensor.resolution_q" and x > 0:
        return f"2^{math.log2(2 * math.pi / x):.0f} counts/rev"
    return f"{x:g} {unit}".strip()


@dataclass(frozen=True)
class Threshold:
    """Where claim 2 stops holding along one swept key.

    A level (a distinct value of ``key``) holds when every decided point at it holds (every level of the
    other keys), fails when any fails; a level with no decided point is left out. kind: "holds" (at every
    level), "fails" (at none), "below" (holds up to ``last_held``, fails from ``first_failed``), "above"
    (fails up to ``first_failed``, holds from ``last_held``), "mixed" (more than one switch), "open" (no
    level decided) or "unordered" (the values are not numbers). held / failed: the levels, ascending.
    """

    key: str
    kind: str
    held: tuple[Any, ...] = ()
    failed: tuple[Any, ...] = ()
    last_held: Any = None
    first_failed: Any = None
    undecided: tuple[Any, ...] = ()  # levels where no point could be judged

    def sentence(self) -> str:
        """The threshold as a report says it, after "claim 2 ": "holds for control period ≤ 1 ms; fails from 2 ms"."""
        text = self._sentence()
        if self.undecided and self.kind not in ("open", "unordered"):
            text += "; not judged at " + ", ".join(quantity(self.key, v) for v in self.undecided)
        return text

    def _sentence(self) -> str:
        key, q = self.key, (lambda v: quantity(self.key, v))
        name = NAMES.get(key, key)
        if self.kind in ("holds", "fails"):
            return f"{self.kind} at every level swept"
        if self.kind == "open":
            return "is not judged at any level (a late RMSE missing)"
        if self.kind == "unordered":
            return f"has no threshold along {key} (its values are not numbers)"
        if self.kind == "mixed":
            return f"holds at {', '.join(map(q, self.held))}; fails at {', '.join(map(q, self.failed))}"
        if key == "sensor.resolution_q":  # a finer resolution is the larger count: say it in counts
            if self.kind == "below":
                return f"holds down to {q(self.last_held)}; fails from {q(self.first_failed)} and coarser"
            return f"fails down to {q(self.first_failed)}; holds from {q(self.last_held)} and coarser"
        if self.kind == "below" and _order(self.last_held) == (0.0,):
            return f"holds only without {name}; fails from {q(self.first_failed)}"
        if self.kind == "below":
            return f"holds for {name} ≤ {q(self.last_held)}; fails from {q(self.first_failed)}"
        return f"fails for {name} ≤ {q(self.first_failed)}; holds from {q(self.last_held)}"

    def requirement(self) -> str | None:
        """What the hardware must offer for claim 2 to hold ("control period ≤ 1 ms"); None: nothing within
        the range swept."""
        name, q = NAMES.get(self.key, self.key), (lambda v: quantity(self.key, v))
        if self.key == "sensor.resolution_q" and self.kind in ("below", "above"):
            bound = "at least" if self.kind == "below" else "at most"  # a smaller resolution is more counts
            return f"an encoder of {bound} {q(self.last_held)} (it fails at {q(self.first_failed)})"
        if self.kind == "below" and _order(self.last_held) == (0.0,):
            return f"no {name} (it fails at {q(self.first_failed)})"
        if self.kind == "below":
            return f"{name} ≤ {q(self.last_held)} (it fails at {q(self.first_failed)})"
        if self.kind == "above":
            return f"{name} ≥ {q(self.last_held)} (it fails at {q(self.first_failed)})"
        if self.kind == "mixed":
            return f"one of the levels {', '.join(map(q, self.held))} of {name}"
        return None  # "holds": nothing within the range; "fails": no level is enough (the report says so)


def threshold(vs: list[PointVerdict], comparison: str, key: str) -> Threshold:
    """Claim 2's :class:`Threshold` for one comparison along one swept key (``key`` in every point's ``raw``)."""
    levels: dict[tuple[float, ...], tuple[Any, list[bool]]] = {}
    for v in vs:
        o = _order(v.raw.get(key))
        if o is None:
            return Threshold(key, "unordered")
        verdict = v.holds.get(comparison)
        seen = levels.setdefault(o, (v.raw[key], []))[1]
        if verdict is not None:
            seen.append(verdict)
    judged = [(value, all(seen)) for _, (value, seen) in sorted(levels.items()) if seen]
    open_ = tuple(value for _, (value, seen) in sorted(levels.items()) if not seen)
    held = tuple(x for x, h in judged if h)
    failed = tuple(x for x, h in judged if not h)
    if not judged:
        return Threshold(key, "open", undecided=open_)
    flags = [h for _, h in judged]
    switches = [i for i in range(1, len(flags)) if flags[i] != flags[i - 1]]
    if not switches:
        return Threshold(key, "holds" if flags[0] else "fails", held, failed, undecided=open_)
    if len(switches) > 1:
        return Threshold(key, "mixed", held, failed, undecided=open_)
    lo, hi = judged[switches[0] - 1][0], judged[switches[0]][0]
    if flags[0]:
        return Threshold(key, "below", held, failed, last_held=lo, first_failed=hi, undecided=open_)
    return Threshold(key, "above", held, failed, last_held=hi, first_failed=lo, undecided=open_)
