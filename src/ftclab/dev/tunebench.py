"""The tuning benchmark of ``make bench``: what ``ftclab tune`` spends beside the simulations themselves.

A tune of the paper's INFTSMC on its fault case, trials of 2 simulated seconds (k1, ζ, β by TPE,
in this process: ``--workers 1``; then the same with Optuna's random sampler, no model: what is left is
ftclab's own part and Optuna's ask and tell), against the same trials' scenarios run as bare simulations
(:func:`ftclab.sim.session.simulate_all` on the built scenario, metrics only: what one trial must
compute at the least). The overhead is ``(study − Σ bare simulations) / study``: the sampler's ask,
the journal's writes, validating each trial's scenario, the case bookkeeping. Both are timed in CPU
seconds of this process (``time.process_time``: everything runs in it, single-threaded, so a shared
machine's other load barely moves it) and in wall seconds, alternately in one process (medians of
the rounds), the kernel loaded before. The overhead is then split: Optuna's own part is the same
sampler asked and told the same values on Optuna's in-memory storage alone (the same proposals,
checked), timed in the same round; the rest is ftclab's (the journal, the trial's scenario, the
evaluation).

    python -m ftclab.dev.tunebench [--trials N] [--rounds R] [--sampler tpe|random]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
#: The issue's target: tuning overhead at most this fraction of the time, for trials of 2 s.
TARGET = 0.05
DURATION = 2.0  # s simulated per trial


def tune_text(trials: int, sampler: str = "tpe") -> str:
    fault = (ROOT / "scenarios" / "fault.toml").as_posix()
    return (f'[tune]\nname = "bench"\nbase = "{fault}"\ncontroller = "inftsmc"\nobjectives = ["rmse_late:min"]\n'
            f'trials = {trials}\nseed = 0\nsampler = "{sampler}"\n'
            '[space]\n"controllers.inftsmc.k1" = { log_uniform = [0.3, 10.0] }\n'
            '"controllers.inftsmc.zeta" = { uniform = [60.0, 300.0] }\n'
            '"controllers.inftsmc.beta" = { log_uniform = [10.0, 200.0] }\n'
            f'[cases]\nvariants = [{{ "sim.duration" = {DURATION!r}, "metrics.late_window" = 1.0 }}]\n')


def _study(tmp: Path, trials: int, k: int, sampler: str = "tpe") -> tuple[float, float, list[dict[str, object]]]:
    """One tune's CPU and wall time (create to last trial told) and its trials' parameters and values."""
    from ftclab.studies.tune import study as st
    from ftclab.studies.tune.spec import load_tune

    f = tmp / f"bench{k}.toml"
    f.write_text(tune_text(trials, sampler))
    spec = load_tune(f)
    c, t = time.process_time(), time.perf_counter()
    tdir = st.create_tune_dir(spec, tmp / f"runs{k}")
    st.run_tune(spec, tdir, workers=1)
    cpu, wall = time.process_time() - c, time.perf_counter() - t
    trials_ = sorted(st.open_study(tdir, spec).get_trials(deepcopy=False), key=lambda tr: tr.number)
    return cpu, wall, [{"params": dict(tr.params), "values": tr.values} for tr in trials_]


def _optuna_alone(tmp: Path, k: int, trials: list[dict[str, object]]) -> float:
    """CPU seconds of Optuna's own part of the same tune: its sampler asked and told the same values in
    order on Optuna's in-memory storage, nothing of ftclab's around it (the proposals must be the tune's:
    checked, or the figure would be of another study)."""
    import optuna

    from ftclab.studies.tune.space import distributions
    from ftclab.studies.tune.spec import load_tune
    from ftclab.studies.tune.study import make_sampler, told

    spec = load_tune(tmp / f"bench{k}.toml")  # round k's file: its sampler
    study = optuna.create_study(sampler=make_sampler(spec), directions=spec.directions)
    dists = distributions(spec.dims)
    c = time.process_time()
    for tr in trials:
        trial = study.ask(dists)
        if trial.params != tr["params"]:
            raise RuntimeError(f"Optuna alone proposed {trial.params} for trial {trial.number}, the tune {tr['params']}")
        told(study, trial, tr["values"])  # as the tune tells: without the deep copy study.tell returns
    return time.process_time() - c


def _bare(tmp: Path, ran: list[dict[str, object]]) -> tuple[float, float]:
    """The same trials as bare simulations: build and simulate each scenario, metrics only."""
    from ftclab.sim.build import build
    from ftclab.sim.session import simulate_all
    from ftclab.studies.campaign.workers import METRICS_CHUNK
    from ftclab.studies.tune.objective import case_scenario
    from ftclab.studies.tune.spec import load_tune

    spec = load_tune(next(tmp.glob("bench*.toml")))
    scen = [case_scenario(spec, tr["params"], 0) for tr in ran]  # validated before the clock: run's own work
    c, t = time.process_time(), time.perf_counter()
    for cs in scen:
        for _ in simulate_all(build(cs.scenario, cs.controllers), chunk_time=METRICS_CHUNK):
            pass
    return time.process_time() - c, time.perf_counter() - t


def tune_bench(trials: int = 30, rounds: int = 5, sampler: str = "tpe") -> list[tuple[str, float, str]]:
    """Rows (name, value, unit), medians over ``rounds`` alternating rounds: ``tune.study_cpu`` and
    ``tune.bare_cpu`` (s), ``tune.per_trial_overhead`` (ms CPU), ``tune.overhead`` (% of the study's
    CPU time), and the same in wall time (``tune.*_wall``, ``tune.overhead_wall``); the overhead split
    into Optuna's own part (``tune.optuna_per_trial``, ms CPU: :func:`_optuna_alone`) and the rest,
    ftclab's (``tune.ftclab_per_trial`` ms, ``tune.ftclab_overhead`` % of the study's CPU time)."""
    import optuna  # noqa: F401  (its import, ~1 s, is the command's start-up, not the tuning)

    sc, sw, bc, bw, oc = [], [], [], [], []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        _study(tmp, 2, -1)  # warm: the kernel loaded, Optuna's and the sampler's imports made
        for k in range(rounds):
            cpu, wall, ran = _study(tmp, trials, k, sampler)
            b_cpu, b_wall = _bare(tmp, ran)
            sc.append(cpu)
            sw.append(wall)
            bc.append(b_cpu)
            bw.append(b_wall)
            oc.append(_optuna_alone(tmp, k, ran))
    m = statistics.median
    over = [(a - b) / a for a, b in zip(sc, bc)]  # per round, then the median: the rounds are pairs
    over_w = [(a - b) / a for a, b in zip(sw, bw)]
    ours = [(a - b - o) for a, b, o in zip(sc, bc, oc)]
    return [("tune.study_cpu", m(sc), "s"), ("tune.bare_cpu", m(bc), "s"),
            ("tune.per_trial_overhead", m([(a - b) / trials * 1e3 for a, b in zip(sc, bc)]), "ms"),
            ("tune.optuna_per_trial", m(oc) / trials * 1e3, "ms"),
            ("tune.ftclab_per_trial", m(ours) / trials * 1e3, "ms"),
            ("tune.study_wall", m(sw), "s"), ("tune.bare_wall", m(bw), "s"),
            ("tune.overhead_wall", m(over_w) * 100, "%"),
            ("tune.ftclab_overhead", m([o / a for o, a in zip(ours, sc)]) * 100, "%"),
            ("tune.overhead", m(over) * 100, "%")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--sampler", choices=("tpe", "random"), action="append",
                    help="tpe (the default of one objective) or random (no model: what is left is ftclab's own "
                    "part and Optuna's ask and tell); default both")
    a = ap.parse_args(argv)
    for sampler in a.sampler or ["tpe", "random"]:
        print(f"  {a.trials} {sampler} trials of INFTSMC on fault.toml, {DURATION:g} s simulated each, in this "
              f"process; medians of {a.rounds} alternating rounds:")
        rows = tune_bench(a.trials, a.rounds, sampler)
        for name, value, unit in rows:
            print(f"  {name:<26} {value:10.3f} {unit}")
        got = {name: value for name, value, _ in rows}
        over = got["tune.overhead"]
        print(f"  {sampler}: overhead beside the simulations {over:.1f} % of the CPU time, "
              f"{got['tune.overhead_wall']:.1f} % of the wall time (target ≤ {TARGET:.0%}): "
              + ("met" if over <= TARGET * 100 else "NOT met")
              + " (the wall time also holds waiting: for the disk, or for a core of a shared machine); "
              f"of it Optuna's own ask and tell {got['tune.optuna_per_trial']:.2f} ms a trial, "
              f"ftclab's part {got['tune.ftclab_per_trial']:.2f} ms ({got['tune.ftclab_overhead']:.1f} %)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
