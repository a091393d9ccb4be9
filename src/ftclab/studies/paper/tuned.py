"""Beyond the paper, fairly: every law of the comparison tuned on the realistic profiles, judged on held-out cases.

The paper (and the rest of the reproduction) pits default gains against default gains. Here every
law of the comparison (:data:`LAWS`: the paper's INFTSMC and its redundant controller, NTSMC, NFTSMC,
super-twisting, adaptive super-twisting, fixed-time NTSM, computed torque) is tuned with
``ftclab tune``'s machinery (:mod:`ftclab.studies.tune`: the same study, samplers, cases and
outputs; nothing is copied) on each realistic profile (:data:`PROFILES`,
``scenarios/profiles/*_realistic.toml``: every realism effect at once), with the same budget
(trials per law), the same objective, constraints and tuning cases, and the same seed. Each law's
search space (:data:`SPACES`) spans its main gains over one to two decades around its defaults.

Each tuned law is then judged on *held-out* cases (:data:`HELD_OUT`: other noise seeds and other
fault onsets than the tuning cases), all laws of a profile in one tracked run per case (common
random numbers: every law sees the same noise draw), beside the same cases with every law at its
defaults. Claim 2 is judged again on those runs with the criterion of
:func:`ftclab.studies.paper.claims.check_claim2`, for INFTSMC and for its redundant form, against the
paper's baselines together and against each other tuned law alone.

A tuning file is written per law and profile into ``<out>/tuned/`` (``ftclab tune`` runs it again as
it is), the tunes land in ``<runs dir>/tunes/``, each best point is a tracked run (tags ``tune``,
``tune:<id>``), and the held-out runs are tagged ``reproduce`` and ``reproduce:tuned``.
Only the standard library at import time.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from ftclab.studies.paper.claims import CLAIM2_FACTOR, UNSTABLE_RAD, Claim, Variant, check_claim2, verdict
from ftclab.studies.paper.jobs import BASELINES, PROPOSED, REDUNDANT
from ftclab.studies.paper.notation import NAMES, e_, g_

#: The laws of the comparison (their labels in the profiles are their type names).
LAWS = (PROPOSED, REDUNDANT, "ntsmc", "nftsmc", "sta", "asta", "fixed_time_ntsm", "computed_torque")


@dataclass(frozen=True)
class Profile:
    key: str  # short name in file names
    arm: str  # as the report names it
    file: str  # relative to the scenarios directory


PROFILES = (Profile("arm", "paper arm", "profiles/arm_realistic.toml"),
            Profile("panda", "Panda", "profiles/panda_realistic.toml"))

#: Per law: gain -> (low, high) of a log-uniform range (inside each gain's valid range; one to two
#: decades around the default, which every range contains).
SPACES: dict[str, dict[str, tuple[float, float]]] = {
    PROPOSED: {"k1": (0.3, 10.0), "zeta": (5.0, 300.0), "beta": (1.0, 200.0), "delta": (0.05, 50.0)},
    REDUNDANT: {"k1": (0.3, 10.0), "zeta": (5.0, 300.0), "beta": (1.0, 200.0), "delta": (0.05, 50.0)},
    "ntsmc": {"beta": (0.1, 10.0), "K": (1.0, 300.0), "phi": (0.005, 0.5)},
    "nftsmc": {"k1": (0.1, 10.0), "k2": (0.05, 5.0), "K": (1.0, 300.0), "ks": (0.5, 100.0)},
    "sta": {"lam": (1.0, 50.0), "k1": (1.0, 100.0), "k2": (10.0, 3000.0)},
    "asta": {"lam": (1.0, 50.0), "omega1": (1.0, 200.0), "epsilon": (0.3, 10.0)},
    "fixed_time_ntsm": {"a": (0.3, 10.0), "b": (0.3, 30.0), "c2": (0.3, 50.0), "K": (1.0, 300.0)},
    "computed_torque": {"kp": (10.0, 3000.0), "kd": (2.0, 150.0)},
}

#: The one objective every law is tuned for: the late RMSE (over the joints), the steady-state error
#: claim 2 is about.
OBJECTIVE = "rmse_late:min"
#: A tuned law may not lose the arm after the fault: claim 4's "loses stability" bound (UNSTABLE_RAD,
#: 1 rad) on the largest error after the first onset.
CONSTRAINTS = (f"max_abs_e_after_fault <= {UNSTABLE_RAD:g}",)
#: Applied to every tuning and held-out case: 3 s runs (the faults at 0.6 to 1.2 s, the late window
#: the last second: at least 0.8 s after the onset), short enough for a budget of trials on 2 cores.
COMMON = {"sim.duration": 3.0, "metrics.late_window": 1.0}
#: The tuning cases (the worse counts: aggregate max): noise seeds 0 and 1, the faults (41) at 1.0 s and 0.6 s.
TUNING = ({"sim.seed": 0, "faults.0.start": 1.0, "faults.1.start": 1.0},
          {"sim.seed": 1, "faults.0.start": 0.6, "faults.1.start": 0.6})
#: The held-out cases: other seeds, other onsets (none of the tuning cases').
HELD_OUT = ({"sim.seed": 2, "faults.0.start": 0.8, "faults.1.start": 0.8},
            {"sim.seed": 3, "faults.0.start": 1.2, "faults.1.start": 1.2},
            {"sim.seed": 4, "faults.0.start": 0.7, "faults.1.start": 0.7},
            {"sim.seed": 5, "faults.0.start": 1.1, "faults.1.start": 1.1})
#: Trials per law and profile by default: 16 laws x 20 trials x 2 cases of 3 s (measured in docs/profiles.md).
DEFAULT_BUDGET = 20
#: The samplers' seed (every law's study).
SEED = 1
SAMPLER = "tpe"


def _toml_value(v: Any) -> str:
    from ftclab.sim.scenario import toml_value

    return toml_value(v)


def tuning_text(profile: Profile, law: str, base: str, budget: int) -> str:
    """The tuning file of one law on one profile (``base``: the profile, relative to the file)."""
    lines = [f"# Written by ftclab reproduce --part tuned: {law} on {profile.file}; run it again with",
             "#     ftclab tune <this file>", "", "[tune]", f'name = "tuned_{profile.key}_{law}"',
             f'description = "{law} tuned on {Path(profile.file).name} (the tuned comparison)"',
             f"base = {_toml_value(base)}", f'controller = "{law}"', f"objectives = [{_toml_value(OBJECTIVE)}]",
             "constraints = [" + ", ".join(_toml_value(c) for c in CONSTRAINTS) + "]",
             f"trials = {budget}", f"seed = {SEED}", f'sampler = "{SAMPLER}"',
             "start_from_base = true    # trial 0: the profile's own gains (the defaults)", "", "[space]"]
    for gain, (lo, hi) in SPACES[law].items():
        lines.append(f'"controllers.{law}.{gain}" = {{ log_uniform = [{lo!r}, {hi!r}] }}')
    lines += ["", "[cases]", 'aggregate = "max"', "variants = ["]
    for case in TUNING:
        items = {**COMMON, **case}
        lines.append("    { " + ", ".join(f'"{k}" = {_toml_value(v)}' for k, v in items.items()) + " },")
    lines += ["]", ""]
    return "\n".join(lines)


def _case_overrides(case: dict[str, Any]) -> list[str]:
    return [f"{k}={_toml_value(v)}" for k, v in {**COMMON, **case}.items()]


@dataclass
class PlannedTune:
    profile: Profile
    law: str
    file: Path
    spec: Any  # ftclab.studies.tune.spec.TuneSpec


def plan_tuned(scenarios: Path, out_dir: Path, budget: int, skipped: list[str]) -> list[PlannedTune]:
    """Write and validate every tuning file before anything runs (raises FtclabError); a Panda without
    Pinocchio, or a profile missing from the scenarios directory, is skipped with a sentence in ``skipped``."""
    import importlib.util

    from ftclab.store import runstore as rs
    from ftclab.studies.tune.spec import load_tune

    tdir = out_dir / "tuned"
    tdir.mkdir(parents=True, exist_ok=True)
    out = []
    for prof in PROFILES:
        path = scenarios / prof.file
        if not path.is_file():
            skipped.append(f"{prof.arm}: no {prof.file} in the scenarios directory")
            continue
        if prof.key == "panda" and importlib.util.find_spec("pinocchio") is None:
            skipped.append(f"{prof.arm}: the Panda needs Pinocchio (pip install 'ftclab[robots]')")
            continue
        for law in LAWS:
            f = tdir / f"{prof.key}_{law}.toml"
            base = os.path.relpath(path.resolve(), tdir.resolve())
            rs.write_text_atomic(f, tuning_text(prof, law, Path(base).as_posix(), budget))
            out.append(PlannedTune(prof, law, f, load_tune(f)))
    return out


def _heldout_run(path: Path, root: Path, labels: Sequence[str], overrides: list[str], key: str) -> dict[str, Any]:
    from ftclab.store.annotations import Annotations
    from ftclab.store.runner import execute, plan_run

    plan = plan_run(path, only=list(labels), overrides=overrides)
    argv = ["ftclab", "run", str(path), *[a for ov in overrides for a in ("--set", ov)],
            *[a for lab in labels for a in ("--only", lab)]]
    outcome = execute(plan, root, argv=argv, annotations=Annotations(tags=["reproduce", f"reproduce:{key}"]))
    return {"run": outcome.run_id, "metrics": outcome.metrics, "peak_tau": peak_torque(outcome.run_dir, labels)}


def peak_torque(run_dir: Path, labels: Sequence[str]) -> dict[str, float | None]:
    """Per controller label: the peak |τ| of a stored run over its joints and log rows, N m (None when it
    logged no finite τ). τ is the torque applied to the arm, the primary actuators' and the backup
    actuators' together (the redundant law's u_b (33) included; each logged row the mean over its logging
    interval): what makes the comparison fair or not, where ``peak_u`` is the primary command alone.
    Read back from the run's log through :class:`ftclab.store.reader.Run`."""
    import numpy as np

    from ftclab.sim.signals import TAU
    from ftclab.store.reader import Run

    run = Run(run_dir.name, run_dir)
    out: dict[str, float | None] = {}
    for label in labels:
        tau = np.abs(np.asarray(run.signals(label)[TAU.name], dtype=float))
        finite = tau[np.isfinite(tau)]
        out[label] = float(finite.max()) if finite.size else None
    return out


def heldout_summary(law: str, runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One law's numbers over the held-out cases' runs (each as :func:`_heldout_run` returns it: run id,
    metrics, peak_tau): late RMSE, worst joint, peak |u| (the primary command), peak |τ| (primary + backup
    applied, :func:`peak_torque`), the largest error after the fault, and the cases it finished. The late
    RMSE and the worst joint are of the cases it finished: a run that diverged or left its limits inside
    the late window still has a finite late RMSE, of a window it did not live through."""
    ms = [c["metrics"].get(law) or {} for c in runs]
    ok = [m for m in ms if m.get("status") == "ok"]
    return {"rmse_late": _stats([_overall(m, "rmse_late") for m in ok]),
            "worst_joint": _stats([max((x for x in (m.get("per_joint") or {}).get("rmse_late") or []
                                        if x is not None), default=None) for m in ok]),
            "peak_u": _stats([_overall(m, "peak_u") for m in ms]),
            "peak_tau": _stats([(c.get("peak_tau") or {}).get(law) for c in runs]),
            "max_after_fault": _stats([_overall(m, "max_abs_e_after_fault") for m in ms]),
            "ok": len(ok), "cases": len(ms),
            "values": [_overall(m, "rmse_late") if m.get("status") == "ok" else None for m in ms],
            "status": [m.get("status") for m in ms]}


def _stats(values: Sequence[float | None]) -> dict[str, Any]:
    vals = sorted(v for v in values if v is not None and math.isfinite(v))
    if not vals:
        return {"median": None, "min": None, "max": None, "n": 0}
    k = len(vals)
    med = vals[k // 2] if k % 2 else 0.5 * (vals[k // 2 - 1] + vals[k // 2])
    return {"median": med, "min": vals[0], "max": vals[-1], "n": k}


def _overall(m: dict[str, Any], name: str) -> float | None:
    v = (m.get("overall") or {}).get(name)
    return None if v is None or isinstance(v, bool) or not math.isfinite(v) else float(v)


def run_tuned(scenarios: str | os.PathLike[str], out_dir: Path, root: Path, *, budget: int = DEFAULT_BUDGET,
              workers: int | None = None, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Tune every law on every profile, run the held-out cases, judge claim 2; the section's numbers.

    ``workers``: trials evaluated at once (local worker processes; 1: in this process; default: the
    number of cores); it is also the batch size of the studies, so the same number gives the same trials.
    """
    from ftclab.errors import FtclabError
    from ftclab.studies.tune import outputs as tout
    from ftclab.studies.tune import study as st
    from ftclab.studies.tune.objective import trial_overrides

    say = progress or (lambda s: None)
    if budget < 1:
        raise FtclabError(f"--budget {budget}: must be ≥ 1")
    workers = workers or os.cpu_count() or 1
    skipped: list[str] = []
    planned = plan_tuned(Path(scenarios), out_dir, budget, skipped)
    t0 = time.perf_counter()
    results: dict[str, dict[str, Any]] = {pt.profile.key: {} for pt in planned}
    pools: dict[str, Any] = {}
    try:
        for i, pt in enumerate(planned, 1):
            if workers > 1 and pt.profile.key not in pools:
                for k in list(pools):  # one arm's pool at a time: its workers hold that arm's kernel
                    pools.pop(k).close()
                pools[pt.profile.key] = st.start_pool(pt.spec, workers)
            t1 = time.perf_counter()
            tdir = st.create_tune_dir(pt.spec, root)
            outcome = st.run_tune(pt.spec, tdir, workers=workers, pool=pools.get(pt.profile.key))
            if outcome.status != "complete":
                raise KeyboardInterrupt
            study = st.open_study(tdir, pt.spec)
            trials = study.get_trials(deepcopy=False)
            points = tout.best_points(pt.spec, trials)
            runs: dict[int, str] = {}
            if points:
                tout.write_scenarios(pt.spec, tdir, points)
                runs = tout.store_runs(pt.spec, tdir, points, root, ["ftclab", "tune", str(pt.file)])
            tout.write_outputs(pt.spec, tdir, trials, runs)
            best = points[0] if points else None
            wall = time.perf_counter() - t1
            sim = math.fsum(float(t.user_attrs.get("wall_time") or 0.0) for t in trials)
            results[pt.profile.key][pt.law] = {
                "tune": tdir.name, "tune_dir": str(tdir), "file": str(pt.file), "trials": len(trials),
                "wall": wall, "sim_time": sim,
                "feasible": sum(1 for t in trials if tout.feasible(t)),
                "best": None if best is None else {"number": best.number, "value": best.values[0],
                                                   "params": {k.rsplit(".", 1)[1]: v for k, v in best.params.items()},
                                                   "overrides": trial_overrides(pt.spec, best.params),
                                                   "run": runs.get(best.number)}}
            b = results[pt.profile.key][pt.law]["best"]
            say(f"tuned {i}/{len(planned)}: {pt.profile.arm}, {pt.law}: "
                + (f"best rmse_late {b['value']:.3g} rad (trial {b['number']})" if b else "no feasible trial")
                + f", {len(trials)} trials in {wall:.1f} s (tune {tdir.name})")
    finally:
        for p in pools.values():
            p.close()
    tune_wall = time.perf_counter() - t0
    profiles = []
    for prof in PROFILES:
        if prof.key not in results:
            continue
        res = results[prof.key]
        path = Path(scenarios) / prof.file
        laws = [law for law in LAWS if law in res]
        tuned_ov = [ov for law in laws if res[law]["best"] for ov in res[law]["best"]["overrides"]]
        cases = []
        for j, case in enumerate(HELD_OUT):
            ovs = _case_overrides(case)
            tuned_run = _heldout_run(path, root, laws, ovs + tuned_ov, "tuned")
            default_run = _heldout_run(path, root, laws, ovs, "tuned_defaults")
            cases.append({"case": case, "tuned": tuned_run, "defaults": default_run})
            say(f"held-out {j + 1}/{len(HELD_OUT)} on the {prof.arm}: runs {tuned_run['run']} (tuned), "
                f"{default_run['run']} (defaults)")
        rows = {}
        for law in laws:
            row: dict[str, Any] = {"tuned": res[law]}
            for which in ("tuned", "defaults"):
                row[which + "_heldout"] = heldout_summary(law, [c[which] for c in cases])
            rows[law] = row
        profiles.append({"key": prof.key, "arm": prof.arm, "file": prof.file, "laws": laws, "rows": rows,
                         "cases": [{"case": c["case"], "tuned_run": c["tuned"]["run"],
                                    "defaults_run": c["defaults"]["run"]} for c in cases],
                         "claim2": judge_claim2([c["tuned"]["metrics"] for c in cases],
                                                [c["tuned"]["run"] for c in cases], prof.arm)})
    return {"budget": budget, "workers": workers, "objective": OBJECTIVE, "constraints": list(CONSTRAINTS),
            "common": COMMON, "tuning_cases": list(TUNING), "held_out": list(HELD_OUT), "sampler": SAMPLER,
            "seed": SEED, "spaces": SPACES, "profiles": profiles, "skipped": skipped,
            "tune_wall": tune_wall, "wall": time.perf_counter() - t0}


CRITERION = (f"claim 2's criterion (every baseline's late RMSE at least {CLAIM2_FACTOR:g}× the proposed law's, at "
             "every joint, every law finishing) in every held-out case, each law with its own tuned gains")


def _judge(cases: Sequence[dict[str, Any]], prop: str, bases: Sequence[str]) -> tuple[bool | None, list[Any]]:
    """Claim 2's verdict for ``prop`` against ``bases`` over the cases: holds when it holds in every
    case; fails when it fails in one; not evaluated when a law is missing."""
    verdicts, nums = [], []
    for m in cases:
        if prop not in m or any(b not in m for b in bases):
            return None, []
        h, n = check_claim2(m[prop], {b: m[b] for b in bases})
        verdicts.append(h)
        nums.append(n)
    if any(v is False for v in verdicts):
        return False, nums
    return (None if any(v is None for v in verdicts) else True), nums


def _measured(nums: list[Any], holds_in: int, k: int) -> str:
    ratios = [n.get("min_ratio") for n in nums if n.get("min_ratio") is not None]
    bad = sorted({f"{c} {s}" for n in nums for c, s in (n.get("status") or {}).items() if s != "ok"})
    text = f"holds in {holds_in} of {k} held-out cases"
    if ratios:
        text += f"; smallest baseline / proposed late-RMSE ratio per case {', '.join(g_(r) for r in ratios)}"
    if bad:
        text += "; not ok: " + ", ".join(bad)
    return text


def judge_claim2(cases: Sequence[dict[str, Any]], runs: Sequence[str], arm: str) -> list[Claim]:
    """Claim 2 re-judged on the held-out runs' metrics (label -> metrics, one dict per case): for INFTSMC
    and for its redundant form, against the paper's baselines; each other tuned law alone as a variant."""
    out = []
    others = [law for law in LAWS if law not in (PROPOSED, REDUNDANT) and law not in BASELINES]
    for prop in (PROPOSED, REDUNDANT):
        holds, nums = _judge(cases, prop, BASELINES)
        n_ok = sum(1 for m in cases if prop in m and all(b in m for b in BASELINES)
                   and check_claim2(m[prop], {b: m[b] for b in BASELINES})[0])
        c = Claim(2, f"{arm}, every law tuned: {NAMES.get(prop, prop)} keeps a smaller steady-state error than "
                  "NTSMC and NFTSMC under the faults", CRITERION, holds, _measured(nums, n_ok, len(cases)),
                  list(runs), numbers={"proposed": prop, "per_case": nums})
        for b in others:
            h, n = _judge(cases, prop, (b,))
            k_ok = sum(1 for m in cases if prop in m and b in m and check_claim2(m[prop], {b: m[b]})[0])
            c.variants.append(Variant(f"against tuned {b} alone", h, _measured(n, k_ok, len(cases)), list(runs)))
        out.append(c)
    return out


def _spread(s: dict[str, Any], fmt: Callable[[Any], str] = e_) -> str:
    if not s or s.get("median") is None:
        return "—"
    if s["n"] == 1 or s["min"] == s["max"]:
        return fmt(s["median"])
    return f"{fmt(s['median'])} [{fmt(s['min'])}, {fmt(s['max'])}]"


def _gains(best: dict[str, Any] | None) -> str:
    if not best:
        return "defaults (no feasible trial)"
    return ", ".join(f"{k} = {v:.4g}" for k, v in best["params"].items())


def section_lines(tuned: dict[str, Any] | None, figures: Sequence[Path] = ()) -> list[str]:
    """The report's "Tuned comparison" section."""
    lines = ["", "## Tuned comparison", ""]
    if tuned is None:
        return lines + ["Not evaluated (`ftclab reproduce --part tuned` runs it)."]
    add = lines.append
    tc = ", ".join("{" + ", ".join(f"{k} = {v:g}" for k, v in c.items()) + "}" for c in tuned["tuning_cases"])
    ho = ", ".join("{" + ", ".join(f"{k} = {v:g}" for k, v in c.items()) + "}" for c in tuned["held_out"])
    add("The paper's comparison, and the rest of the reproduction, pit default gains against default gains. Here every "
        "law is tuned with `ftclab tune` "
        f"on each realistic profile (`scenarios/profiles/`, every realism effect at once; docs/profiles.md) with the "
        f"same budget ({tuned['budget']} trials per law, `--budget N`), the same sampler ({tuned['sampler']}, seed "
        f"{tuned['seed']}; trial 0 is the law's default gains, so tuning never ends worse than them on the tuning "
        f"cases), the same objective (`{tuned['objective']}`), the same constraints "
        f"({', '.join(f'`{c}`' for c in tuned['constraints'])}) and the same tuning cases (the worse counts; "
        + ", ".join(f"{k} = {v:g}" for k, v in tuned["common"].items()) + f" in every case): {tc}. "
        f"Each tuned law is then judged on held-out cases (other noise seeds and fault onsets): {ho}; all the laws of "
        "a profile in one tracked run per case, so every law sees the same noise draw, beside the same cases with "
        "every law at its defaults. Held-out numbers: the median over the cases [smallest, largest] of the ok runs; "
        "“ok” counts the cases a law finished.")
    for s in tuned.get("skipped") or []:
        add("")
        add(f"Skipped: {s}.")
    for prof in tuned["profiles"]:
        add("")
        add(f"### {prof['arm']} (`{prof['file']}`)")
        add("")
        add("| law | tuned gains | tuning objective (worse case) | tune | held-out late RMSE, cases finished [rad] | "
            "held-out worst joint, cases finished [rad] | held-out peak \\|u\\| [N m] | held-out peak \\|τ\\|, primary + "
            "backup [N m] | ok | at defaults: late RMSE [rad] | ok |")
        add("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for law in prof["laws"]:
            r = prof["rows"][law]
            t, d = r["tuned_heldout"], r["defaults_heldout"]
            best = r["tuned"]["best"]
            add("| " + " | ".join([f"`{law}`", _gains(best), e_(best["value"]) if best else "—",
                                   f"`{r['tuned']['tune']}`", _spread(t["rmse_late"]), _spread(t["worst_joint"]),
                                   _spread(t["peak_u"], lambda x: f"{x:.0f}"),
                                   _spread(t.get("peak_tau") or {}, lambda x: f"{x:.0f}"), f"{t['ok']}/{t['cases']}",
                                   _spread(d["rmse_late"]), f"{d['ok']}/{d['cases']}"]) + " |")
        add("")
        add("Held-out runs: " + "; ".join(f"`{c['tuned_run']}` (tuned), `{c['defaults_run']}` (defaults)"
                                           for c in prof["cases"]) + ".")
        add("")
        for c in prof["claim2"]:
            add(f"**Claim 2, {c.numbers['proposed']}: {verdict(c.holds)}.** *{c.statement}.* {c.measured}.")
            for v in c.variants:
                add(f"- {v.label}: **{verdict(v.holds)}** ({v.measured})")
            add("")
        add(_sentence(prof))
        torque = _torque_sentence(prof)
        if torque:
            add("")
            add(torque)
    add("")
    add(f"Criterion: {CRITERION}. Tuning took {tuned['tune_wall']:.0f} s, the whole section {tuned['wall']:.0f} s "
        f"({tuned['workers']} trial{'s' if tuned['workers'] > 1 else ''} at once). The tuning files are in "
        "`tuned/` beside this report (`ftclab tune tuned/<arm>_<law>.toml` runs one again); each tune's own "
        "report (history, importances) is in its directory under the runs directory's `tunes/`.")
    for f in figures:
        add("")
        add(f"![held-out late RMSE of every law, tuned and at its defaults]({f.name})")
    return lines


def _sentence(prof: dict[str, Any]) -> str:
    """What the tuned comparison says on one profile, computed: the best law on the held-out cases."""
    scored = [(r["tuned_heldout"]["rmse_late"]["median"], law) for law, r in prof["rows"].items()
              if r["tuned_heldout"]["ok"] == r["tuned_heldout"]["cases"] and r["tuned_heldout"]["rmse_late"]["median"]
              is not None]
    if not scored:
        return "No tuned law finished every held-out case."
    scored.sort()
    best_v, best = scored[0]
    lost = [law for law, r in prof["rows"].items() if r["tuned_heldout"]["ok"] < r["tuned_heldout"]["cases"]]
    text = (f"Tuned, the smallest held-out late RMSE is {best}'s ({e_(best_v)} rad, median)"
            + (f", then {scored[1][1]}'s ({e_(scored[1][0])} rad)" if len(scored) > 1 else "") + ".")
    if lost:
        text += f" Not finishing every held-out case even tuned: {', '.join(lost)}."
    return text


def _torque_sentence(prof: dict[str, Any]) -> str:
    """Whether the redundant controller, which also drives the backup actuators, had more torque than the
    other laws on one profile, computed from the held-out peak |τ| (primary + backup applied, the largest
    over the cases); "" when the profile has no such numbers."""
    peaks = {law: (r["tuned_heldout"].get("peak_tau") or {}).get("max") for law, r in prof["rows"].items()}
    red = peaks.get(REDUNDANT)
    others = {law: v for law, v in peaks.items() if law != REDUNDANT and v is not None}
    if red is None or not others:
        return ""
    top = max(others, key=lambda law: others[law])
    text = (f"Torque: tuned, the redundant controller, which also drives the backup actuators (33), applied up to "
            f"{red:.0f} N m (peak |τ|, primary + backup, over the held-out cases)")
    if others.get(PROPOSED):
        text += f", {g_(red / others[PROPOSED])}× tuned INFTSMC's {others[PROPOSED]:.0f} N m"
    text += f"; the most any other law applied is {others[top]:.0f} N m ({top})"
    if red <= others[top]:
        return text + f": no more than {top}, so its backup actuators gave it no torque advantage here."
    text += f": {g_(red / others[top])}× what any other law had, so it is not compared on equal torque"
    rmse = {law: r["tuned_heldout"]["rmse_late"]["median"] for law, r in prof["rows"].items()
            if r["tuned_heldout"]["ok"] == r["tuned_heldout"]["cases"]}  # laws that finished every case
    if rmse.get(REDUNDANT) is not None and rmse.get(PROPOSED) is not None and rmse[REDUNDANT] < rmse[PROPOSED]:
        text += (f", and its lead over tuned INFTSMC (late RMSE {e_(rmse[REDUNDANT])} against {e_(rmse[PROPOSED])} "
                 "rad, median) may owe to it in part")
    return text + "."


def tuned_figure(out_dir: Path, tuned: dict[str, Any] | None) -> list[Path]:
    """``fig_tuned.png``: per profile, each law's held-out late RMSE per case, tuned (filled) and at its
    defaults (hollow); a case the law did not finish at the top (×)."""
    if not tuned or not tuned["profiles"]:
        return []
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    profs = tuned["profiles"]
    fig = Figure(figsize=(8.0, 3.2 * len(profs)), dpi=110)
    FigureCanvasAgg(fig)
    for i, prof in enumerate(profs):
        ax = fig.add_subplot(len(profs), 1, i + 1)
        vals = [v for law in prof["laws"] for w in ("tuned_heldout", "defaults_heldout")
                for v in prof["rows"][law][w]["values"] if v]
        top = max(vals) * 10 if vals else 1.0  # where a case a law did not finish is drawn
        labelled: set[str] = set()

        def once(name: str) -> str | None:
            if name in labelled:
                return None
            labelled.add(name)
            return name

        for x, law in enumerate(prof["laws"]):
            for w, dx, face in (("tuned_heldout", -0.12, "C0"), ("defaults_heldout", 0.12, "none")):
                v = prof["rows"][law][w]["values"]
                ok = [y for y in v if y]
                if ok:
                    ax.scatter([x + dx] * len(ok), ok, s=18, facecolors=face, edgecolors="C0",
                               label=once("tuned" if w.startswith("tuned") else "defaults"))
                if any(not y for y in v):
                    ax.scatter([x + dx], [top], marker="x", color="C3", label=once("not finished"))
        ax.set_yscale("log")
        ax.set_xticks(range(len(prof["laws"])))
        ax.set_xticklabels(prof["laws"], fontsize=7, rotation=20)
        ax.set_ylabel("held-out late RMSE, rad", fontsize=8)
        ax.set_title(f"{prof['arm']}: every law tuned ({tuned['budget']} trials) vs its defaults", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "fig_tuned.png"
    fig.savefig(path)
    return [path]
