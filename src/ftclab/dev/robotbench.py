"""``python -m ftclab.dev.robotbench``: speed of the URDF arms (issues 12 and 23), printed as a table.

- M(q) + h(q, q̇) on the Panda and the UR5 per call in a compiled loop: the general numba RNEA + CRBA
  (ftclab.sim.rigidbody) and the one generated for the arm's frames (ftclab.sim.rigidgen, what the
  kernel calls), taken in turn, CPU-time medians; the generated function's cold compile time (an empty
  numba cache, in a fresh process); the plant's solve M q̈ = b (ftclab.sim.linalg, n a constant as in
  the kernel),
  beside Pinocchio's Python bindings (crba + rnea, and aba, the O(n) forward dynamics) per call: the
  bindings' figures hold their call overhead, so Pinocchio's C++ is faster than they say.
- scenarios/panda_fault.toml, 10 s at RK4 h = 1e-4 s (10^5 steps), every controller, both modes:
  warm wall time (best of 3) and real-time factor. INFTSMC then against the hand-written compiled
  loop of the same plant and controller (ftclab.dev.robothand), the two run in turn several times:
  medians of the wall and CPU times and of the paired engine / hand-written ratios. Targets (issue
  23): INFTSMC continuous ≥ 25x real time, sampled ≥ 40x, engine / hand-written ≤ 1.6.
- The first compile for a new joint count: a fresh process whose numba cache holds the kernel of
  another joint count only (the UR5's 6), running the Panda (7): target ≤ 30 s; and with an empty cache.

The machine's load is printed first: wall times mean little on a loaded machine, so the runs also
report the thread's CPU time (RTF cpu), what they cost while they run.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
PANDA = ROOT / "scenarios" / "panda_fault.toml"
UR5 = ROOT / "scenarios" / "ur5_fault.toml"
DURATION = 10.0
TARGET_RTF = {"continuous": 25.0, "sampled": 40.0}
TARGET_RATIO = 1.6
PAIRS = 5
"""Engine and hand-written runs of INFTSMC taken in turn, per mode, for the medians."""


def _specs(path: Path, mode: str, duration: float = DURATION):
    from ftclab.sim.build import build
    from ftclab.sim.scenario import load_scenario

    sc, ctrls, _ = load_scenario(path, [f"sim.mode={mode}", f"sim.duration={duration}"])
    return build(sc, ctrls, str(path))


def _timed(fn, *args) -> float:
    t = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t


def _cpu(fn, *args) -> float:
    """The thread's CPU time of one call, s: on a shared machine, what the call costs when it runs
    (wall time there includes the time other processes hold the cores)."""
    t = time.thread_time()
    fn(*args)
    return time.thread_time() - t


def model_cost() -> list[tuple[str, float, float, float, float, float]]:
    """(robot, µs per M + h: general numba, generated; numba µs per solve, Pinocchio bindings µs per
    crba + rnea, per aba)."""
    import numpy as np
    from numba import njit

    from ftclab.sim import rigidgen
    from ftclab.sim.exprgen import data_ptr
    from ftclab.sim.linalg import chol_solve_n
    from ftclab.sim.rigidbody import PW_ROWS, rnea_crba
    from ftclab.sim.urdf import load_arm, pinocchio_q, reduced_model

    @njit(cache=False)
    def loop(pp, q, qd, M, h, pw, k):  # pragma: no cover - jitted
        acc = 0.0
        for _ in range(k):
            q[0] += 1e-12  # a new state each call
            rnea_crba(pp, q, qd, M, h, pw)
            acc += M[0, 0] + h[0]
        return acc

    @njit(cache=False)
    def loop_native(fn, pp, q, qd, M, h, pw, k):  # pragma: no cover - jitted
        acc = 0.0
        for _ in range(k):
            q[0] += 1e-12
            fn(data_ptr(pp), data_ptr(q), data_ptr(qd), data_ptr(M), data_ptr(h), data_ptr(pw))
            acc += M[0, 0] + h[0]
        return acc

    def solve_loop(n: int):
        @njit(cache=False)
        def solve(M, b, L, x, k):  # pragma: no cover - jitted
            acc = 0.0
            for _ in range(k):
                b[0] += 1e-12
                chol_solve_n(n, M, b, L, x)  # n: a constant here, as the kernel's joint count is
                acc += x[0]
            return acc
        return solve

    import pinocchio as pin

    out = []
    for robot in ("panda", "ur5"):
        arm = load_arm(robot=robot)
        n = arm.n
        q = np.full(n, 0.3)
        qd = np.full(n, 0.2)
        M = np.empty((n, n))
        h = np.empty(n)
        pw = np.empty((PW_ROWS, n))
        fn = rigidgen.native(arm.pp)
        loop(arm.pp, q, qd, M, h, pw, 10)
        loop_native(fn, arm.pp, q, qd, M, h, pw, 10)
        k = 300_000
        general, generated = [], []
        for _ in range(7):  # in turn: the machine's load falls on both alike
            general.append(_cpu(loop, arm.pp, q, qd, M, h, pw, k))
            generated.append(_cpu(loop_native, fn, arm.pp, q, qd, M, h, pw, k))
        ours = statistics.median(general) / k * 1e6
        ours_gen = statistics.median(generated) / k * 1e6
        solve = solve_loop(n)
        b = np.ones(n)
        x = np.empty(n)
        L = np.empty((n, n))
        solve(M, b, L, x, 10)
        solved = min(_timed(solve, M, b, L, x, k) for _ in range(5)) / k * 1e6
        model = reduced_model(arm, pin)
        data = model.createData()
        pq = pinocchio_q(arm, model, q)
        z = np.zeros(n)

        def both() -> None:
            for _ in range(20_000):
                pin.crba(model, data, pq)
                pin.rnea(model, data, pq, qd, z)

        def aba() -> None:
            for _ in range(20_000):
                pin.aba(model, data, pq, qd, z)

        theirs = min(_timed(both) for _ in range(3)) / 20_000 * 1e6
        theirs_aba = min(_timed(aba) for _ in range(3)) / 20_000 * 1e6
        out.append((robot, ours, ours_gen, solved, theirs, theirs_aba))
    return out


def _cold(path: str) -> tuple[float, float]:
    """Wall and CPU time of the first run in this process (load or compile everything, then 0.01 s), s."""
    from ftclab.sim.engine import simulate

    t = time.perf_counter()
    c = time.process_time()
    for spec in _specs(Path(path), "continuous", 0.01)[:1]:
        simulate(spec)
    return time.perf_counter() - t, time.process_time() - c


def _compile_dynamics() -> dict[str, tuple[float, float]]:
    """Wall and CPU time, s, of compiling the generated dynamics of the Panda and the UR5 (in a process
    whose numba cache is empty: the general cfunc it imports compiles first, outside the timing)."""
    from ftclab.sim import rigidgen
    from ftclab.sim.urdf import load_arm

    rigidgen.general()
    out = {}
    for robot in ("panda", "ur5"):
        pp = load_arm(robot=robot).pp
        t, c = time.perf_counter(), time.process_time()
        rigidgen.native(pp)
        out[robot] = (time.perf_counter() - t, time.process_time() - c)
    return out


def _fresh(path: Path, cache: str) -> tuple[float, float]:
    res = subprocess.run([sys.executable, "-m", "ftclab.dev.robotbench", "--cold", str(path)],
                         capture_output=True, text=True, env={**os.environ, "NUMBA_CACHE_DIR": cache}, check=True)
    wall, cpu = json.loads(res.stdout.strip().splitlines()[-1])
    return float(wall), float(cpu)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--cold"]:
        print(json.dumps(_cold(argv[1])))
        return 0
    if argv[:1] == ["--compile-dynamics"]:
        print(json.dumps(_compile_dynamics()))
        return 0
    from ftclab.dev import robothand
    from ftclab.sim.engine import simulate

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print("ftclab robot bench — URDF arms, RK4 h = 1e-4 s")
    print(f"machine: {os.cpu_count()} cores, load average {load:.1f}, Python {sys.version.split()[0]}")

    print("\nM(q) + h(q, q̇) and the solve, per call (numba: CPU-time medians of 7, general and generated in turn):")
    print(f"  {'robot':<7} {'RNEA+CRBA general':>18} {'generated':>10} {'numba solve':>12} "
          f"{'Pinocchio crba+rnea':>20} {'Pinocchio aba':>14}")
    for robot, ours, ours_gen, solved, theirs, theirs_aba in model_cost():
        print(f"  {robot:<7} {ours:>15.3f} µs {ours_gen:>7.3f} µs {solved:>9.3f} µs {theirs:>17.3f} µs "
              f"{theirs_aba:>11.3f} µs")
    print("  (Pinocchio from Python: each figure holds the bindings' call overhead)")
    with tempfile.TemporaryDirectory() as empty:
        res = subprocess.run([sys.executable, "-m", "ftclab.dev.robotbench", "--compile-dynamics"], capture_output=True,
                             text=True, env={**os.environ, "NUMBA_CACHE_DIR": empty}, check=True)
    cold = json.loads(res.stdout.strip().splitlines()[-1])
    print("  the generated dynamics' cold compile (empty numba cache): "
          + ", ".join(f"{robot} {wall:.1f} s wall, {cpu:.1f} s CPU" for robot, (wall, cpu) in cold.items()))

    print(f"\nscenarios/panda_fault.toml, {DURATION:g} s simulated, warm (best of 3):")
    print(f"  {'mode':<11} {'controller':<12} {'wall s':>8} {'RTF':>7} {'cpu s':>8} {'RTF cpu':>8}")
    specs = {}
    for mode in ("continuous", "sampled"):
        for spec in _specs(PANDA, mode):
            simulate(spec)  # compile or load
            w = min(_timed(simulate, spec) for _ in range(3))
            c = min(_cpu(simulate, spec) for _ in range(3))
            specs[(mode, spec.label)] = spec
            print(f"  {mode:<11} {spec.label:<12} {w:>8.3f} {DURATION / w:>7.1f} {c:>8.3f} {DURATION / c:>8.1f}")

    pp = specs[("continuous", "inftsmc")].plant.pp
    print(f"\nINFTSMC, the engine and the hand-written compiled loop of the same plant and law "
          f"(ftclab.dev.robothand) in turn, {PAIRS} pairs, medians:")
    print(f"  {'mode':<11} {'engine s':>9} {'RTF':>6} {'target':>7} {'cpu s':>7} {'RTF cpu':>8} "
          f"{'hand s':>7} {'cpu s':>7} {'engine/hand':>12} {'cpu':>6} {'target':>7}")
    for mode in ("continuous", "sampled"):
        sampled = mode == "sampled"
        spec = specs[(mode, "inftsmc")]
        robothand.run(pp, 0.01, sampled=sampled)
        ew, ec, hw, hc = [], [], [], []
        for _ in range(PAIRS):
            ew.append(_timed(simulate, spec))
            hw.append(_timed(robothand.run, pp, DURATION, 1e-4, sampled))
            ec.append(_cpu(simulate, spec))
            hc.append(_cpu(robothand.run, pp, DURATION, 1e-4, sampled))
        med = statistics.median
        w_e, c_e, w_h, c_h = med(ew), med(ec), med(hw), med(hc)
        ratio_w = med(e / h for e, h in zip(ew, hw))
        ratio_c = med(e / h for e, h in zip(ec, hc))
        print(f"  {mode:<11} {w_e:>9.3f} {DURATION / w_e:>6.1f} {TARGET_RTF[mode]:>6.0f}x {c_e:>7.3f} "
              f"{DURATION / c_e:>8.1f} {w_h:>7.3f} {c_h:>7.3f} {ratio_w:>11.2f}x {ratio_c:>5.2f}x "
              f"{TARGET_RATIO:>6.1f}x")

    print("\nfirst compile for a new joint count (a fresh process, the numba cache holding the UR5's 6 joints):")
    with tempfile.TemporaryDirectory() as cache:
        _fresh(UR5, cache)
        new_n = _fresh(PANDA, cache)
    with tempfile.TemporaryDirectory() as empty:
        nothing = _fresh(PANDA, empty)
    print(f"  Panda, 7 joints: {new_n[0]:.1f} s wall, {new_n[1]:.1f} s CPU (target <= 30 s); "
          f"with an empty cache: {nothing[0]:.1f} s wall, {nothing[1]:.1f} s CPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
