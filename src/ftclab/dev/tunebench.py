"""The tuning benchmark of ``make bench``: what ``ftclab tune`` spends beside the simulations themselves.

A tune of the paper's INFTSMC on its fault case, trials of 2 simulated seconds (k1, ζ, β by TPE,
in this process: ``--workers 1``), against the same trials' scenarios run as bare simulations
(:func:`ftclab.sim.session.simulate_all` on the built scenario, metrics only: what one trial must
compute at the least). The overhead is ``(study wall − Σ bare simulations) / study wall``: the
sampler's ask, the journal's writes, validating each trial's scenario, the case bookkeeping. The
two are timed alternately in one process (the machine is shared: medians of the rounds), the kernel
loaded before.

    python -m ftclab.dev.tunebench [--trials N] [--rounds R]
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


def tune_text(trials: int) -> str:
    fault = (ROOT / "scenarios" / "fault.toml").as_posix()
    return (f'[tune]\nname = "bench"\nbase = "{fault}"\ncontroller = "inftsmc"\nobjectives = ["rmse_late:min"]\n'
            f'trials = {trials}\nseed = 0\nsampler = "tpe"\n'
            '[space]\n"controllers.inftsmc.k1" = { log_uniform = [0.3, 10.0] }\n'
            '"controllers.inftsmc.zeta" = { uniform = [60.0, 300.0] }\n'
            '"controllers.inftsmc.beta" = { log_uniform = [10.0, 200.0] }\n'
            f'[cases]\nvariants = [{{ "sim.duration" = {DURATION!r}, "metrics.late_window" = 1.0 }}]\n')


def _study(tmp: Path, trials: int, k: int) -> tuple[float, list[dict[str, object]]]:
    """One tune's wall time (create to last trial told) and its trials' parameters."""
    from ftclab.studies.tune import study as st
    from ftclab.studies.tune.spec import load_tune

    f = tmp / f"bench{k}.toml"
    f.write_text(tune_text(trials))
    spec = load_tune(f)
    t = time.perf_counter()
    tdir = st.create_tune_dir(spec, tmp / f"runs{k}")
    st.run_tune(spec, tdir, workers=1)
    wall = time.perf_counter() - t
    trials_ = st.open_study(tdir, spec).get_trials(deepcopy=False)
    return wall, [dict(tr.params) for tr in sorted(trials_, key=lambda tr: tr.number)]


def _bare(tmp: Path, params: list[dict[str, object]]) -> float:
    """The same trials as bare simulations: build and simulate each scenario, metrics only."""
    from ftclab.sim.build import build
    from ftclab.sim.session import simulate_all
    from ftclab.studies.campaign.workers import METRICS_CHUNK
    from ftclab.studies.tune.objective import case_scenario
    from ftclab.studies.tune.spec import load_tune

    spec = load_tune(next(tmp.glob("bench*.toml")))
    scen = [case_scenario(spec, p, 0) for p in params]  # validated before the clock: run's own work
    t = time.perf_counter()
    for cs in scen:
        for _ in simulate_all(build(cs.scenario, cs.controllers), chunk_time=METRICS_CHUNK):
            pass
    return time.perf_counter() - t


def tune_bench(trials: int = 30, rounds: int = 3) -> list[tuple[str, float, str]]:
    """Rows (name, value, unit): ``tune.study_wall``, ``tune.bare_sims``, ``tune.per_trial_overhead``
    (ms) and ``tune.overhead`` (%), medians over ``rounds`` alternating rounds."""
    import optuna  # noqa: F401  (its import, ~1 s, is the command's start-up, not the tuning)

    walls, bares = [], []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        _study(tmp, 2, -1)  # warm: the kernel loaded, Optuna's and the sampler's imports made
        for k in range(rounds):
            wall, params = _study(tmp, trials, k)
            walls.append(wall)
            bares.append(_bare(tmp, params))
    w, b = statistics.median(walls), statistics.median(bares)
    return [("tune.study_wall", w, "s"), ("tune.bare_sims", b, "s"),
            ("tune.per_trial_overhead", (w - b) / trials * 1e3, "ms"), ("tune.overhead", (w - b) / w * 100, "%")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    print(f"  {a.trials} TPE trials of INFTSMC on fault.toml, {DURATION:g} s simulated each, in this process; "
          f"medians of {a.rounds} alternating rounds:")
    rows = tune_bench(a.trials, a.rounds)
    for name, value, unit in rows:
        print(f"  {name:<26} {value:10.3f} {unit}")
    over = rows[-1][1]
    print(f"  overhead beside the simulations {over:.1f} % (target ≤ {TARGET:.0%}): "
          + ("met" if over <= TARGET * 100 else "NOT met"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
