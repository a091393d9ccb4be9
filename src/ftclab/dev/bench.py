"""``make bench``: speed of the simulation core (and of the CLI when it is there), printed as a table.

For scenarios/fault.toml (10 s at h = 1e-4 s: 10^5 RK4 steps) and each controller, in both modes:
wall time and real-time factor, cold (the first call in a fresh process: loading or compiling the
kernel, plus the run) and warm (best of several runs in a warm process). "Cold, no cache" compiles
the kernel from scratch in an empty numba cache.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
FAULT = ROOT / "scenarios" / "fault.toml"
MODES = ("continuous", "sampled")


def _specs(mode: str, extra: list[str] | None = None):
    from ftclab.sim.build import build
    from ftclab.sim.scenario import load_scenario

    sc, ctrls, _ = load_scenario(FAULT, [f"sim.mode={mode}", *(extra or [])])
    return build(sc, ctrls, str(FAULT))


def _cold(mode: str) -> dict[str, float]:
    """First call of each controller in this (fresh) process."""
    from ftclab.sim.engine import simulate

    out = {}
    t0 = time.perf_counter()
    for spec in _specs(mode):
        t = time.perf_counter()
        simulate(spec)
        out[spec.label] = time.perf_counter() - t
    out["_total"] = time.perf_counter() - t0
    return out


def _warm(specs, repeats: int = 5) -> dict[str, float]:
    from ftclab.sim.engine import simulate

    out = {}
    for spec in specs:
        simulate(spec)
        out[spec.label] = min(_timed(simulate, spec) for _ in range(repeats))
    return out


def _timed(fn, *args) -> float:
    t = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t


def _cpu(fn, *args) -> float:
    t = time.process_time()
    fn(*args)
    return time.process_time() - t


def _marginal(mode: str, short: float = 10.0, long: float = 50.0, repeats: int = 5) -> tuple[float, float]:
    """Marginal CPU time per simulated second, s/s, of ``simulate`` (INFTSMC on the fault scenario, logging
    on) and of the hand-written loop (ftclab.dev.handloop): (long run - short run) / (long - short), so
    that start-up and per-run costs drop out; each the median of ``repeats`` pairs, the two interleaved so
    that both see the same load. CPU time, not wall time: on a shared machine the wall time of a run also
    holds the time other processes had the core."""
    import statistics

    from ftclab.dev import handloop
    from ftclab.sim.engine import simulate

    specs = [next(s for s in _specs(mode, [f"sim.duration={d}"]) if s.label == "inftsmc") for d in (short, long)]
    sampled = mode == "sampled"
    simulate(specs[0])
    handloop.run(0.01, sampled=sampled)
    eng, hand = [], []
    for _ in range(repeats):
        eng.append((_cpu(simulate, specs[1]) - _cpu(simulate, specs[0])) / (long - short))
        hand.append((_cpu(handloop.run, long, 1e-4, sampled) - _cpu(handloop.run, short, 1e-4, sampled))
                    / (long - short))
    return statistics.median(eng), statistics.median(hand)


def _fresh(mode: str, env: dict[str, str] | None = None) -> dict[str, float]:
    cmd = [sys.executable, "-m", "ftclab.dev.bench", "--cold", mode]
    res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})}, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--cold"]:
        print(json.dumps(_cold(argv[1])))
        return 0

    duration = 10.0
    print("ftclab bench — scenarios/fault.toml, 10 s simulated, RK4 h = 1e-4 s (10^5 steps), log 1 kHz")
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}")
    with tempfile.TemporaryDirectory() as empty:
        nocache = _fresh("continuous", {"NUMBA_CACHE_DIR": empty})
    print(f"\ncold, no cache (compiles the kernel for 2 joints, continuous mode, the two-link plant; the law and"
          f" the expressions): first run {nocache['inftsmc']:.2f} s in a fresh process")

    rows = []
    for mode in MODES:
        cold = _fresh(mode)
        warm = _warm(_specs(mode))
        for label, w in warm.items():
            rows.append((mode, label, cold[label], duration / cold[label], w, duration / w))
    print(f"\n{'mode':<11} {'controller':<10} {'cold s':>8} {'cold RTF':>9} {'warm s':>8} {'warm RTF':>9}")
    for mode, label, c, crtf, w, wrtf in rows:
        print(f"{mode:<11} {label:<10} {c:>8.3f} {crtf:>9.1f} {w:>8.3f} {wrtf:>9.1f}")
    print("targets (warm): RTF >= 150 per controller sampled, >= 50 continuous")

    # The yardstick: the same scenario written out by hand (ftclab.dev.handloop), INFTSMC only.
    from ftclab.dev import handloop

    print("\nhand-written compiled loop of the same scenario (INFTSMC), warm:")
    engine = {mode: w for mode, label, c, crtf, w, wrtf in rows if label == "inftsmc"}
    for mode in MODES:
        sampled = mode == "sampled"
        handloop.run(0.01, sampled=sampled)
        t = min(_timed(handloop.run, duration, 1e-4, sampled) for _ in range(5))
        print(f"  {mode:<11} {t:.3f} s  RTF {duration / t:6.1f}   engine/hand-written: {engine[mode] / t:.2f}x")
    print("  marginal CPU time per simulated second ((50 s run - 10 s run) / 40 s: fixed costs drop out; median"
          " of 5, engine and hand loop interleaved):")
    for mode in MODES:
        eng, hand = _marginal(mode)
        print(f"  {mode:<11} engine {1e3 * eng:6.2f} ms/s   hand-written {1e3 * hand:6.2f} ms/s   "
              f"engine/hand-written: {eng / hand:.2f}x   (target <= 1.15x)")

    _bench_plugins(duration)
    _bench_realism(duration)

    # Expressions against the built-in equivalent: (40) written as an expression disturbance.
    expr = ('disturbance.torque=["0.5*qd1 + sin(3*q1) + 0.3*sin(qd1)", '
            '"1.3*qd2 + 1.1*sin(2*q2) + 0.8*sin(qd2)"]')
    print("\nexpression disturbance vs built-in (40), warm, sampled mode (where the plant dominates):")
    for name, extra in (("built-in", []), ("expression", ["disturbance.kind=expression", expr])):
        w = _warm(_specs("sampled", extra)[:1])
        (label, t), = w.items()
        print(f"  {name:<11} {label}: {t:.3f} s  RTF {duration / t:.1f}")

    from ftclab.dev.benchcli import cli_bench

    print("\nCLI:")
    cli = cli_bench()
    for name, value, unit in cli:
        print(f"  {name:<44} {value:>10.3f} {unit}")
    _bench_replay()

    # Should the `mcap` library write the container? docs/mcap.md: yes if it costs < 10% of a run.
    from ftclab.dev.mcapbench import mcap_bench

    run_wall = next(value for name, value, _ in cli if name == "cli.run_fault_warm")
    print("\nMCAP log of the fault run: the mcap library vs mcaplog, best of 5,"
          " shares of cli.run_fault_warm:")
    for name, value, unit in mcap_bench(run_wall):
        print(f"  {name:<44} {value:>10.3f} {unit}")

    from ftclab.dev.sweepbench import sweep_bench

    print("\nsweep: a campaign's fixed and marginal costs (ftclab sweep in fresh processes, fitted), then"
          " 200 points of fault.toml, INFTSMC, 10 s, metrics only:")
    for name, value, unit in sweep_bench():
        print(f"  {name:<44} {value:>10.3f} {unit}")
    # The other layers' benches, each in its own process (they print their own tables).
    for module, what in (("robotbench", "URDF arms (Panda, UR5)"), ("storebench", "the run store with 10,000 runs"),
                         ("rerunbench", "digests, rerun --verify, export"),
                         ("tunebench", "ftclab tune's overhead beside the simulations, trials of 2 s"),
                         ("livebench", "a run streamed to Rerun as it simulates (ftclab run --connect)")):
        print(f"\n{what} (python -m ftclab.dev.{module}):", flush=True)
        subprocess.run([sys.executable, "-m", f"ftclab.dev.{module}"], check=False)
    return 0


#: Every realism feature at once (issue 14): a wrong tool mass, a lagging, rate-limited, delayed actuator,
#: and a 2^16-count encoder with noise. Mild values: with a binding rate limit (1e5 N m/s) INFTSMC's torque
#: reaches 1e6 N m and q̇ 1e4 rad/s, where sin and cos of the disturbance cost several times more (their
#: argument reduction): the run then measures another trajectory, not the features' cost.
REALISM = ["model.me=3.3", "actuators.time_constant=0.0002", "actuators.rate_limit=1e7", "actuators.delay=0.0001",
           "sensor.resolution_q=9.587379924285257e-05", "sensor.noise_q=1e-5"]


def _bench_realism(duration: float) -> None:
    """The fault case with every realism feature on against the same run without (target: within 1.3x)."""
    from ftclab.sim.engine import simulate

    print("\nrealism features all on (model error, actuator lag + rate limit + delay, encoder, noise) vs off, warm:")
    for mode in MODES:
        for law in ("inftsmc", "nftsmc"):
            plain = _warm([s for s in _specs(mode) if s.label == law])[law]
            spec = next(s for s in _specs(mode, REALISM) if s.label == law)
            real = _warm([spec])[law]
            res = simulate(spec)
            note = "" if res.status == "ok" else f"   ({res.status} at {res.t_stop:g} s: not comparable)"
            print(f"  {mode:<11} {law:<8} off {plain:.3f} s   on {real:.3f} s   on/off {real / plain:.2f}x{note}")


COPIES = ROOT / "tests" / "data" / "plugins" / "copies.py"  # built-in laws written again as a user would


def _bench_plugins(duration: float) -> None:
    """A law from a plugin file against the same law built in; and a new plugin's first compile."""
    import ftclab

    ftclab.load_plugin(COPIES)
    print("\nplugin vs built-in: INFTSMC written again in a plugin file (tests/data/plugins/copies.py), warm:")
    for mode in MODES:
        extra = ["controllers.inftsmc_copy.type=inftsmc_copy"]
        specs = [s for s in _specs(mode, extra) if s.label in ("inftsmc", "inftsmc_copy")]
        w = _warm(specs)
        print(f"  {mode:<11} built-in {w['inftsmc']:.3f} s (RTF {duration / w['inftsmc']:5.1f})   plugin "
              f"{w['inftsmc_copy']:.3f} s (RTF {duration / w['inftsmc_copy']:5.1f})   "
              f"plugin/built-in {w['inftsmc_copy'] / w['inftsmc']:.2f}x")
    with tempfile.TemporaryDirectory() as empty:
        code = ("import time, ftclab; from ftclab.sim.law import sizes, gain_fields, defaults; "
                "from ftclab.sim.lawgen import native; from ftclab.sim.registry import laws; "
                # numba's own start-up (its typing registries, ~2 s), paid once a process by any run: not timed
                "from numba.core.registry import cpu_target; cpu_target.target_context.refresh(); "
                f"ftclab.load_plugin({str(ROOT / 'examples' / 'ismc.py')!r}); s = laws()['ismc']; p = defaults(s, 2); "
                "t = time.perf_counter(); native(s, 2, sizes(s, 2, p), gain_fields(s, p, 2)); "
                "print(time.perf_counter() - t)")
        env = {**os.environ, "NUMBA_CACHE_DIR": empty}
        first = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                                     check=True).stdout.strip().splitlines()[-1])
        again = float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                                     check=True).stdout.strip().splitlines()[-1])
    print(f"  a new plugin's first compile (examples/ismc.py, 2 joints): {first:.2f} s; from the cache: {again:.3f} s")


def _bench_replay() -> None:
    """Replay of a stored fault run (3 controllers x 10 s at 1 kHz), after the imports."""
    exe = Path(sys.executable).parent / "ftclab"
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([str(exe), "run", str(FAULT), "--runs-dir", tmp, "--quiet", "--json"],
                       capture_output=True, check=True)
        (run_dir,) = [p for p in Path(tmp).iterdir() if not p.name.startswith(".")]
        t = time.perf_counter()
        import rerun  # noqa: F401  (start-up, reported apart)

        from ftclab.views.replay import replay_run

        imports = time.perf_counter() - t
        best = min(_timed(replay_run, run_dir) for _ in range(3))
        size = (run_dir / "replay.rrd").stat().st_size / 1e6
    print(f"\nreplay of the fault run: {best:.3f} s after start-up (imports {imports:.2f} s), .rrd {size:.1f} MB")


if __name__ == "__main__":
    raise SystemExit(main())
