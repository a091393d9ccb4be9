"""Input hardening (issue "Hardening", items 13 and 16): values the schema took that the run could not.

13. An encoder resolution so fine that the kernel's count floor(q / res + 0.5) overflowed numba's
    int64 (1e-25 rad read q = 0.33 rad as -9.2e-7 rad, and the run said "ok").
16. Buffers the memory check did not count: a long actuator delay allocates its delay line
    ((delay / step + 1) x 4 RK4 stages x n) up front, gigabytes at a 1 ms step.

Each is refused as the user meets it: ``ftclab run`` exits 2 with one line naming the file and the
field, and stores nothing.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import threading
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from ftclab.cli import main
from helpers import single_error

ROOT = Path(__file__).resolve().parents[2]
FAULT = ROOT / "scenarios" / "fault.toml"


def _nothing_stored(runs: Path) -> None:
    assert not runs.exists() or not any(runs.iterdir()), sorted(runs.iterdir())


def _run(capsys: pytest.CaptureFixture[str], runs: Path, *sets: str) -> str:
    """``ftclab run fault.toml --set ...`` in-process: exit 2, one error line (returned), nothing stored."""
    argv = ["run", str(FAULT), *[a for s in sets for a in ("--set", s)], "--runs-dir", str(runs)]
    line = single_error(main(argv), capsys.readouterr().err)
    _nothing_stored(runs)
    return line


def _validates(capsys: pytest.CaptureFixture[str], *sets: str) -> None:
    code = main(["validate", str(FAULT), *[a for s in sets for a in ("--set", s)]])
    assert code == 0, capsys.readouterr().err
    capsys.readouterr()


# ----------------------------------------------------------------------------- 13: encoder resolution


def test_a_resolution_too_fine_to_count_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    line = _run(capsys, tmp_path / "runs", "sensor.resolution_q=1e-25")
    # 1e6 rad (the default divergence bound) / 1e-25 rad = 1e31 quanta; 1e6 / 2^52 = 2.22e-10 rad the finest
    assert line == (f"error: {FAULT}: sensor.resolution_q: 1e-25 rad is too fine to count in float64: a reading of "
                    "up to 1e+06 rad (sim.divergence_bound) is 1e+31 quanta, more than 2^52 = 4.5e+15; must be 0 (no "
                    "quantisation) or ≥ 2.22e-10 rad, or lower sim.divergence_bound "
                    "(from --set sensor.resolution_q=1e-25)")


def test_the_bound_is_2_to_the_52_quanta_of_the_divergence_bound(capsys: pytest.CaptureFixture[str],
                                                                 tmp_path: Path) -> None:
    finest = 1e6 / 2**52  # the default divergence bound in exactly 2^52 quanta: accepted
    _validates(capsys, f"sensor.resolution_q={finest!r}")
    assert "sensor.resolution_q" in _run(capsys, tmp_path / "runs", f"sensor.resolution_q={finest * 0.99!r}")
    # A lower divergence bound allows a finer resolution, in proportion.
    _validates(capsys, "sim.divergence_bound=1e3", f"sensor.resolution_q={finest / 1e3!r}")


def _with_fault(tmp_path: Path, fault: str) -> Path:
    """fault.toml with one more fault (a [[faults]] table appended), as a file of its own."""
    p = tmp_path / "s.toml"
    p.write_text(FAULT.read_text() + "\n[[faults]]\njoint = 1\nstart = 1.0\n" + fault + "\n")
    return p


def test_a_sensor_offset_counts_in_the_reach(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    # 1e-3 rad counts the 1e6 rad bound in 1e9 quanta; a bias of 1e13 rad on the reading makes it 1e16 > 4.5e15.
    for fault, ok in (('kind = "sensor_bias"\nbias = 1e9', True), ('kind = "sensor_bias"\nbias = -1e13', False),
                      # a drift of 1e12 rad/s from t = 1 s over the 10 s run: 9e12 rad, 9e15 quanta
                      ('kind = "sensor_drift"\ndrift = 1e12', False), ('kind = "sensor_drift"\ndrift = 1e8', True)):
        f = _with_fault(tmp_path, fault)
        argv = ["run", str(f), "--set", "sensor.resolution_q=1e-3", "--runs-dir", str(runs)]
        if ok:
            assert main(["validate", *argv[1:4]]) == 0, capsys.readouterr().err
            capsys.readouterr()
            continue
        line = single_error(main(argv), capsys.readouterr().err)
        assert line.startswith(f"error: {f}: sensor.resolution_q: 0.001 rad is too fine"), line
        assert "sensor faults' offsets" in line, line
        _nothing_stored(runs)


@pytest.mark.parametrize("res", [1e6 / 2**52, 1e-3])
def test_within_the_bound_the_reading_is_the_nearest_multiple(res: float) -> None:
    """The kernel's reading against numpy's float floor (no integer to overflow), at the finest resolution
    allowed and at a coarse one: equal to the bit, and never more than half a quantum from q."""
    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.sim.scenario import load_scenario

    sc, ctrls, _ = load_scenario(FAULT, ["sim.duration=0.2", f"sensor.resolution_q={res!r}"])
    r = simulate(build(sc, ctrls)[1])
    q, qm = r.signals["q"], r.signals["q_meas"]
    assert r.status == "ok"
    assert np.array_equal(qm, np.floor(q / res + 0.5) * res)
    assert np.abs(qm - q).max() <= res / 2 * (1 + 1e-9)  # rounding of the product: 1e-9 of a quantum


# ----------------------------------------------------------------------------- 16: every buffer counted


def _limit_memory() -> None:
    # 2 GiB of address space: a regression allocates the 2.4 GiB delay line and fails at once (exit 1)
    # instead of running 4e7 steps
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))


def test_a_delay_line_over_2_gib_is_refused(tmp_path: Path) -> None:
    """4e4 s of delay at a 1 ms step: (4e7 + 1) commands x 4 RK4 stages x 2 joints x 8 B = 2.38 GiB."""
    runs = tmp_path / "runs"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), COLUMNS="100")
    env.pop("FTCLAB_DEBUG", None)
    sets = ["sim.duration=4e4", "sim.step=1e-3", "sim.control_period=1e-3", "sim.log_period=1", "actuators.delay=4e4"]
    p = subprocess.run([sys.executable, "-m", "ftclab", "run", str(FAULT), *[a for s in sets for a in ("--set", s)],
                        "--runs-dir", str(runs)], capture_output=True, text=True, env=env, timeout=120,
                       preexec_fn=_limit_memory)
    line = single_error(p.returncode, p.stderr)
    assert line.startswith(f"error: {FAULT}: actuators.delay: the run would hold 2.4 GiB of buffers"), line
    assert "the biggest: 2.38 GiB of the actuators' delay line" in line, line
    _nothing_stored(runs)


def test_a_delay_within_the_limit_is_accepted(capsys: pytest.CaptureFixture[str]) -> None:
    # 3e4 s at 1 ms: 1.79 GiB of delay line and 0.5 MB of logs, under 2 GiB
    _validates(capsys, "sim.duration=3e4", "sim.step=1e-3", "sim.control_period=1e-3", "sim.log_period=1",
               "actuators.delay=3e4")


def test_the_biggest_buffer_is_named(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # Sampled noise at the control period (1e8 rows of 2 x 2 x 8 B = 2.98 GiB) beside logs of 1e5 rows: those
    # of inftsmc (218 B a row and the reading's 32) still held while nftsmc's (154 + 32) and its metrics' (48)
    # are made: 48.4 MB more, 3.03 GiB in all.
    line = _run(capsys, tmp_path / "runs", "sim.duration=1e5", "sim.mode=sampled", "sim.control_period=1e-3",
                "sim.log_period=1", "sensor.noise_qd=1e-3")
    assert "sensor: the run would hold 3.03 GiB" in line and "2.98 GiB of sensor noise drawn up front (one row per " \
        "control period): shorten sim.duration or raise sim.control_period" in line, line


def test_the_counted_buffers_are_what_a_run_allocates() -> None:
    """The count of the check against what numpy allocates, measured by tracemalloc: a 20 s run of every law
    of fault.toml with noise, quantisation (the reading logged) and a 1 s delay (1e4 steps)."""
    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.sim.law import sizes
    from ftclab.sim.metrics import result_metrics
    from ftclab.sim.scenario import load_scenario
    from ftclab.sim.scenario.realism import delay_steps
    from ftclab.sim.scenario.settings import LawSize, run_buffers

    sc, ctrls, _ = load_scenario(FAULT, ["sim.duration=20", "actuators.delay=1.0", "sensor.noise_q=1e-4",
                                         "sensor.resolution_q=1e-6"])
    specs = build(sc, ctrls)
    for spec in specs:
        # the kernel and each law compiled or loaded, and each law run once, before measuring: not the run's
        # memory (with a warm numba cache, the kernel's first call with ntsmc's inputs allocated ~70 kB inside
        # numba's dispatcher, over the 64 kB allowed below, when only the first law had run before)
        simulate(spec, chunk_time=30)
    # tracemalloc counts every thread's allocations: a campaign run earlier in this process may still be
    # importing pyarrow in the background (ftclab.studies.campaign.report), ~140 kB that are not the run's
    for thread in threading.enumerate():
        if thread.name == "ftclab-prefetch-pyarrow":
            thread.join(60)
    for spec, c in zip(specs, ctrls):
        s = sizes(c.spec, spec.n, c.params)
        bufs = {b.what.split(" (")[0]: b.bytes for b in run_buffers(
            sc.sim, spec.n, noisy=True, reading=True, n_faults=len(sc.faults),
            delay_steps=delay_steps(sc.actuators, sc.sim.step), law=LawSize(c.label, s.state, s.out, s.work))}
        assert bufs["sensor noise drawn up front"] == spec.noise.nbytes  # drawn by build, once
        engine = sum(v for k, v in bufs.items() if k not in ("sensor noise drawn up front", "the metrics' working arrays"))
        tracemalloc.start()
        r = simulate(spec, chunk_time=30)
        held, peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        result_metrics(r, spec)
        metrics = tracemalloc.get_traced_memory()[1] - held  # the metrics' temporaries, beside the log
        tracemalloc.stop()
        # The engine's buffers (4.4 MB here) and a few objects of a run: ~10 kB measured, 64 kB allowed.
        assert engine <= peak <= engine + 64 * 1024, (c.label, engine, peak)
        assert 0 < metrics <= bufs["the metrics' working arrays"], (c.label, metrics)


def test_the_kernel_signal_count_is_the_checks() -> None:
    # both from the signal table: the logs the kernel is given are what the memory check counts
    from ftclab.sim import kernel
    from ftclab.sim.build import allocate, build
    from ftclab.sim.scenario import load_scenario
    from ftclab.sim.scenario.settings import KERNEL_SIGNALS

    assert kernel.N_SIGNALS == KERNEL_SIGNALS
    sc, ctrls, _ = load_scenario(ROOT / "scenarios" / "fault.toml", ["sim.duration=0.01"])
    logs = allocate(build(sc, ctrls[:1])[0])[2]
    assert logs.rows.shape[1] == KERNEL_SIGNALS
