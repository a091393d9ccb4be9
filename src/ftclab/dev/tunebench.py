"""The tuning benchmark of ``make bench``: what ``ftclab tune`` spends beside the simulations themselves.

A tune of the paper's INFTSMC on its fault case, trials of 2 simulated seconds (k1, ζ, β by TPE,
in this process: ``--workers 1``; then the same with Optuna's random sampler, no model: what is left is
ftclab's own part and Optuna's ask and tell), against the same trials' scenarios run as bare simulations
(:func:`ftclab.sim.session.simulate_all` on the built scenario, metrics only: what one trial must
compute at the least). The overhead is ``(study − Σ bare simulations) / study``: the sampler's ask,
the journal's writes, validating each trial's scenario, the case bookkeeping. Both are timed in CPU
seconds of this process (``time.process_time``: everything runs in it, single-threaded, so a shared
machine's other load barely moves it) and in wall seconds, alternately in one process (medians of
the rounds), the kernel loaded before.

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
    """One tune's CPU and wall time (create to last trial told) and its trials' parameters."""
    from ftclab.studies.tune import study as st
    from ftclab.studies.tune.spec import load_tune

    f = tmp / f"bench{k}.toml"
    f.write_text(tune_text(trials, sampler))
    spec = load_tune(f)
    c, t = time.process_time(), time.perf_counter()
    tdir = st.create_tune_dir(spec, tmp / f"runs{k}")
    st.run_tune(spec, tdir, workers=1)
    cpu, wall = time.process_time() - c, time.perf_counter() - t
    trials_ = st.open_study(tdir, spec).get_trials(deepcopy=False)
    return cpu, wall, [dict(tr.params) for tr in sorted(trials_, key=lambda tr: tr.number)]


def _bare(tmp: Path, params: list[dict[str, object]]) -> tuple[float, float]:
    """The same trials as bare simulations: build and simulate each scenario, metrics only."""
    from ftclab.sim.build import build
    from ftclab.sim.session import simulate_all
    from ftclab.studies.campaign.workers import METRICS_CHUNK
    from ftclab.studies.tune.objective import case_scenario
    from ftclab.studies.tune.spec import load_tune

    spec = load_tune(next(tmp.glob("bench*.toml")))
    scen = [case_scenario(spec, p, 0) for p in params]  # validated before the clock: run's own work
    c, t = time.process_time(), time.perf_counter()
    for cs in scen:
        for _ in simulate_all(build(cs.scenario, cs.controllers), chunk_time=METRICS_CHUNK):
            pass
    return time.process_time() - c, time.perf_counter() - t


def tune_bench(trials: int = 30, rounds: int = 5, sampler: str = "tpe") -> list[tuple[str, float, str]]:
    """Rows (name, value, unit), medians over ``rounds`` alternating rounds: ``tune.study_cpu`` and
    ``tune.bare_cpu`` (s), ``tune.per_trial_overhead`` (ms CPU), ``tune.overhead`` (% of the study's
    CPU time), and the same in wall time (``tune.*_wall``, ``tune.overhead_wall``)."""
    import optuna  # noqa: F401  (its import, ~1 s, is the command's start-up, not the tuning)

    sc, sw, bc, bw = [], [], [], []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        _study(tmp, 2, -1)  # warm: the kernel loaded, Optuna's and the sampler's imports made
        for k in range(rounds):
            cpu, wall, params = _study(tmp, trials, k, sampler)
            b_cpu, b_wall = _bare(tmp, params)
            sc.append(cpu)
            sw.append(wall)
            bc.append(b_cpu)
            bw.append(b_wall)
    m = statistics.median
    over = [(a - b) / a for a, b in zip(sc, bc)]  # per round, then the median: the rounds are pairs
    over_w = [(a - b) / a for a, b in zip(sw, bw)]
    return [("tune.study_cpu", m(sc), "s"), ("tune.bare_cpu", m(bc), "s"),
            ("tune.per_trial_overhead", m([(a - b) / trials * 1e3 for a, b in zip(sc, bc)]), "ms"),
            ("tune.study_wall", m(sw), "s"), ("tune.bare_wall", m(bw), "s"),
            ("tune.overhead_wall", m(over_w) * 100, "%"), ("tune.overhead", m(over) * 100, "%")]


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
              + " (the wall time also holds waiting: for the disk, or for a core of a shared machine)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
