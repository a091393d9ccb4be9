"""Does the paper's claim 2 survive a real robot? Its verdict over the points of a campaign.

The shipped sweeps ``scenarios/sweeps/beyond_*.toml`` vary one realistic effect each (torque limit,
controller period, model error, encoder and noise, actuator lag) on the paper's fault case (the
2-link arm) and ``beyond_panda_*.toml`` the same on the Panda (7 joints), with the paper's three
laws and the modern baselines. For every point, claim 2 is judged exactly as ``ftclab reproduce``
judges it (:func:`ftclab.studies.paper.claims.check_claim2`): against the paper's baselines
together, and against each modern baseline alone. :func:`summary` lists the points where it holds
and fails; :func:`boundary` and :func:`threshold` turn the verdicts along one swept key into
"claim 2 holds for …, fails beyond …".
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ftclab.studies.campaign_layout import read_campaign, read_records
from ftclab.studies.paper.claims import check_claim2

__all__ = ["PAPER_BASELINES", "PointVerdict", "Boundary", "verdicts", "summary", "boundary", "threshold",
           "markdown"]

PAPER_BASELINES = ("ntsmc", "nftsmc")

#: Up to this many joints the tables show INFTSMC's late RMSE of every joint; beyond, the worst one.
ALL_JOINTS_UP_TO = 3


@dataclass(frozen=True)
class PointVerdict:
    """Claim 2 at one point: the swept values, INFTSMC's status and late RMSE, and each verdict.

    values: swept key -> the value as the tables show it (a string); raw: the same key -> the value
    as the point set it (a number, a list, ...), what :func:`boundary` orders the points by.
    inftsmc_tail: INFTSMC's late RMSE per joint, rad (n entries, None where undefined: diverged).
    worst_joint / worst_tail: the joint (from 1) with the largest late RMSE and that RMSE, rad (None
    when no joint has one).
    holds: comparison ("paper baselines" or a modern baseline's label) -> True / False / None (not
    decidable, e.g. a baseline diverged too: claim 2 is then not judged against it).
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
    read_campaign(cdir)  # a RunError naming the file when this is not a campaign
    recs = sorted((r for r in read_records(cdir).values() if r.get("metrics")), key=lambda r: r["point"])
    out = []
    for rec in recs:
        m = rec["metrics"]
        prop = m.get("inftsmc") or {}
        holds: dict[str, bool | None] = {}
        ratio: dict[str, float | None] = {}
        paper = {b: m[b] for b in PAPER_BASELINES if b in m}
        if paper:
            holds["paper baselines"], nums = check_claim2(prop, paper)
            ratio["paper baselines"] = nums.get("min_ratio")
        for label in m:
            if label != "inftsmc" and label not in PAPER_BASELINES:
                holds[label], nums = check_claim2(prop, {label: m[label]})
                ratio[label] = nums.get("min_ratio")
        tail = list(((prop.get("per_joint") or {}).get("rmse_late")) or [])
        if not tail or any(x is None or not math.isfinite(x) for x in tail):
            ratio = {c: None for c in ratio}  # check_claim2 calls a missing INFTSMC tail an infinite ratio
        shown, raw = _values(rec)
        wj, wt = _worst(tail)
        t_stop = prop.get("t_stop")
        out.append(PointVerdict(rec["point"], shown, str(prop.get("status")), tail, holds, raw, wj, wt, ratio,
                                None if t_stop is None else float(t_stop)))
    # keys every point sets alike (a sweep's [set]) are not what varies: leave them out
    fixed = [k for k in (out[0].values if out else {}) if len({v.values.get(k) for v in out}) == 1 and len(out) > 1]
    for v in out:
        for k in fixed:
            v.values.pop(k, None)
            v.raw.pop(k, None)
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
        parts.append(f"undecided (a baseline fails too) for {_show(open_)}")
    return "; ".join(parts)


@dataclass(frozen=True)
class Boundary:
    """Where claim 2 switches along one swept key: it holds on one side, fails on the other.

    holds_below: True when it holds at the small values and fails at the large ones (a controller
    period, a lag), False when the other way round (a torque limit). last_holding / first_failing:
    the two neighbouring swept values (as the tables show them) the threshold lies between.
    """

    key: str
    comparison: str
    holds_below: bool
    last_holding: str
    first_failing: str

    def sentence(self) -> str:
        """"claim 2 holds for KEY ≤ A, fails from B" (or ≥ / "and below" when it holds above)."""
        if self.holds_below:
            return f"claim 2 holds for {self.key} ≤ {self.last_holding}, fails from {self.first_failing}"
        return f"claim 2 holds for {self.key} ≥ {self.last_holding}, fails at {self.first_failing} and below"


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


def _levels(vs: list[PointVerdict], comparison: str, key: str) -> list[tuple[tuple[float, ...], str, bool]] | None:
    """The decided verdicts along ``key``, sorted: (order, shown value, verdict) per distinct value.

    Points whose verdict is undecided are left out (they neither hold nor fail). Several points at one
    value (a second axis) must agree; None when they do not, or a value cannot be ordered.
    """
    by: dict[tuple[float, ...], tuple[str, set[bool]]] = {}
    for v in vs:
        if key not in v.raw:
            return None
        o = _order(v.raw[key])
        if o is None:
            return None
        verdict = v.holds.get(comparison)
        shown, seen = by.setdefault(o, (str(v.values.get(key, v.raw[key])), set()))
        if verdict is not None:
            seen.add(verdict)
    if any(len(seen) > 1 for _, seen in by.values()):
        return None
    return [(o, shown, next(iter(seen))) for o, (shown, seen) in sorted(by.items()) if seen]


def boundary(vs: list[PointVerdict], comparison: str, key: str) -> Boundary | None:
    """The threshold of claim 2 along one swept key, when there is one.

    The points are sorted by their value of ``key`` (numbers; lists element by element); undecided
    points are left out. When the verdicts switch exactly once (holds … holds, fails … fails or the
    other way round), the last holding and the first failing value; None otherwise: it holds (or
    fails) everywhere, switches more than once, points at one value disagree (a second axis matters),
    or the values cannot be ordered.
    """
    lv = _levels(vs, comparison, key)
    if not lv:
        return None
    flips = [i for i in range(1, len(lv)) if lv[i][2] != lv[i - 1][2]]
    if len(flips) != 1:
        return None
    i = flips[0]
    if lv[i - 1][2]:  # holds below the switch
        return Boundary(key, comparison, True, lv[i - 1][1], lv[i][1])
    return Boundary(key, comparison, False, lv[i][1], lv[i - 1][1])


def threshold(vs: list[PointVerdict], comparison: str, key: str) -> str:
    """The sentence a report prints for one comparison along one key, whatever the verdicts:
    "claim 2 holds for KEY ≤ A, fails from B", "claim 2 holds at every point (KEY a to b)", "claim 2
    fails at every point …", or "no single threshold along KEY: " and the :func:`summary`."""
    b = boundary(vs, comparison, key)
    if b is not None:
        return b.sentence()
    lv = _levels(vs, comparison, key)
    if lv and len({h for _, _, h in lv}) == 1:
        span = f"{key} {lv[0][1]} to {lv[-1][1]}" if len(lv) > 1 else f"{key} = {lv[0][1]}"
        return f"claim 2 {'holds' if lv[0][2] else 'fails'} at every decided point ({span})"
    if not lv and lv is not None:
        return f"claim 2 is undecided at every point along {key}"
    return f"no single threshold along {key}: {summary(vs, comparison)}"


def _tail_header(n: int) -> str:
    if n <= ALL_JOINTS_UP_TO:
        return "late RMSE " + " / ".join(f"j{j + 1}" for j in range(n)) + ", rad"
    return "worst joint's late RMSE, rad"


def _tail_cell(v: PointVerdict, n: int) -> str:
    if n <= ALL_JOINTS_UP_TO:
        return " / ".join("—" if x is None else f"{x:.2e}" for x in v.inftsmc_tail) or "—"
    # a run that stopped early has a late RMSE only over what it ran of the window: not shown
    return "—" if v.worst_tail is None or v.inftsmc_status != "ok" else f"{v.worst_tail:.2e} (j{v.worst_joint})"


def _status_cell(v: PointVerdict) -> str:
    if v.inftsmc_status != "ok" and v.inftsmc_t_stop is not None:
        return f"{v.inftsmc_status} at {v.inftsmc_t_stop:.2f} s"
    return v.inftsmc_status


def markdown(cdir: Path) -> str:
    """A section for one campaign: per point INFTSMC's late RMSE and each verdict, then the summaries
    (and, when one key varies, the threshold sentence of each comparison)."""
    vs = verdicts(cdir)
    if not vs:
        return f"{cdir.name}: no finished points\n"
    comps = list(vs[0].holds)
    keys = list(vs[0].values)
    n = max(len(v.inftsmc_tail) for v in vs)
    mark = {True: "holds", False: "**fails**", None: "—"}
    lines = [f"| {' | '.join(keys)} | INFTSMC | {_tail_header(n)} | " + " | ".join(comps) + " |",
             "| " + " | ".join("---" for _ in range(len(keys) + 2 + len(comps))) + " |"]
    for v in vs:
        lines.append(f"| {' | '.join(str(v.values[k]) for k in keys)} | {_status_cell(v)} | {_tail_cell(v, n)} | "
                     + " | ".join(mark[v.holds.get(c)] for c in comps) + " |")
    lines.append("")
    for c in comps:
        line = f"- against {c}: {summary(vs, c)}."
        if len(keys) == 1:
            line += f" In one sentence: {threshold(vs, c, keys[0])}."
        else:  # several axes: a threshold along each one the others do not change
            line += "".join(f" Along {k}: {b.sentence()}." for k in keys if (b := boundary(vs, c, k)) is not None)
        lines.append(line)
    return "\n".join(lines) + "\n"
