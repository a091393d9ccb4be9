"""Processes: no orphans after a killed campaign, one campaign lock holder, stopping by the wall clock."""

from __future__ import annotations

import copy
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ftclab.errors import RunError
from ftclab.sim import engine
from ftclab.sim.build import build
from ftclab.sim.scenario import parse_scenario
from ftclab.studies.campaign.layout import LOCK_FILE, CampaignLock
from helpers import SCENARIOS, cli_env, ftclab_popen, minimal, scenario_data

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc, flock, forkserver")


def _env() -> dict[str, str]:
    return cli_env(PYTHONUNBUFFERED="1")


def _ftclab(*args: str, cwd: Path, **kw: Any) -> subprocess.Popen[str]:
    return ftclab_popen(*args, cwd=cwd, env={"PYTHONUNBUFFERED": "1"}, **kw)


# ----------------------------------------------------------------------------- /proc


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, start time) of a process from /proc/<pid>/stat, None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = text[text.rindex(")") + 2:].split()  # the command name may hold spaces: skip past it
    return rest[0], int(rest[1]), int(rest[19])


def _descendants(root: int) -> dict[int, int]:
    """pid -> start time of every process below ``root`` (the ppid chain through /proc)."""
    children: dict[int, list[int]] = {}
    starts: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (st := _stat(int(entry))) is not None:
            children.setdefault(st[1], []).append(int(entry))
            starts[int(entry)] = st[2]
    out: dict[int, int] = {}
    todo = [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out[c] = starts[c]
            todo.append(c)
    return out


def _alive(procs: dict[int, int]) -> list[int]:
    """Those still running: same pid and start time (not reused), not a zombie."""
    return [p for p, start in procs.items() if (st := _stat(p)) is not None and st[2] == start and st[0] != "Z"]


# ----------------------------------------------------------------------------- 2. orphans


@pytest.mark.parametrize("start", ["forkserver", "spawn"])
def test_killed_sweep_leaves_no_process_behind(tmp_path: Path, start: str) -> None:
    env = _env()
    if start == "spawn":
        env["FTCLAB_SWEEP_START"] = "spawn"
    # 60 s points (6e5 steps each): the workers are busy in the kernel when the campaign dies.
    proc = subprocess.Popen([sys.executable, "-m", "ftclab", "sweep", str(SCENARIOS / "sweeps" / "fault_time.toml"),
                             "--workers", "2", "--runs-dir", str(tmp_path / "runs"), "--set", "sim.duration=60"],
                            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        # forkserver: tracker, forkserver, 2 workers; spawn: tracker, 2 workers.
        want = 4 if start == "forkserver" else 3
        deadline = time.monotonic() + 120
        procs: dict[int, int] = {}
        while time.monotonic() < deadline and len(procs) < want and proc.poll() is None:
            time.sleep(0.2)
            procs = _descendants(proc.pid)
        assert len(procs) >= want, f"the sweep did not start its workers: {procs}"
        time.sleep(1.0)  # let the workers take their first points
        procs = _descendants(proc.pid)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    deadline = time.monotonic() + 10  # "within a few seconds"; the mechanism takes ~0.1 s
    while _alive(procs) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = _alive(procs)
    for p in left:  # do not leave them to the next test
        os.kill(p, signal.SIGKILL)
    assert not left, f"still running 10 s after the campaign process was killed: {left}"


# ----------------------------------------------------------------------------- 8. the campaign lock


def _racer(cdir: str, rounds: int, barrier: Any, wins: Any, me: int) -> None:
    for i in range(rounds):
        barrier.wait()
        lock = CampaignLock(Path(cdir))
        try:
            lock.acquire()
            wins[2 * i + me] = 1
        except RunError:
            pass
        barrier.wait()  # both have tried: the winner lets go
        lock.release()
        barrier.wait()


def test_two_processes_racing_for_the_lock_one_wins_every_round(tmp_path: Path) -> None:
    rounds = 200  # the pid-file lock let both win in 229 of 300 rounds
    ctx = mp.get_context("fork")
    barrier = ctx.Barrier(2)
    wins = ctx.Array("b", 2 * rounds, lock=False)
    procs = [ctx.Process(target=_racer, args=(str(tmp_path), rounds, barrier, wins, me)) for me in (0, 1)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert all(p.exitcode == 0 for p in procs)
    per_round = [wins[2 * i] + wins[2 * i + 1] for i in range(rounds)]
    assert per_round == [1] * rounds, f"rounds without exactly one holder: {[i for i, n in enumerate(per_round) if n != 1]}"
    assert not (tmp_path / LOCK_FILE).exists()  # every winner removed its lock file


def _hammer(cdir: str, seconds: float, inside: Any, overlaps: Any, entries: Any) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        lock = CampaignLock(Path(cdir))
        try:
            lock.acquire()
        except RunError:
            continue
        with inside.get_lock():
            inside.value += 1
            if inside.value > 1:
                overlaps.value += 1
        entries.value += 1
        time.sleep(0.0005)
        with inside.get_lock():
            inside.value -= 1
        lock.release()


def test_the_lock_excludes_while_holders_come_and_go(tmp_path: Path) -> None:
    # Three processes take and release the lock in a loop: a release unlinks the file, which a
    # flock on the unlinked file must not survive (two holders of two different files).
    ctx = mp.get_context("fork")
    inside, overlaps, entries = ctx.Value("i", 0), ctx.Value("i", 0), ctx.Value("i", 0)
    procs = [ctx.Process(target=_hammer, args=(str(tmp_path), 2.0, inside, overlaps, entries)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert all(p.exitcode == 0 for p in procs)
    # 3 processes x 2 s of turns of ~1 ms each allow thousands; 50 is far below that even on a loaded
    # machine, and enough turns for the old lock to overlap (917 overlaps in the same loop)
    assert entries.value > 50
    assert overlaps.value == 0


def test_an_empty_lock_file_with_a_live_holder_is_refused(tmp_path: Path) -> None:
    import fcntl

    path = tmp_path / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT)  # a holder that has not written its pid yet
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        with pytest.raises(RunError, match="in progress in another process"):
            CampaignLock(tmp_path).acquire()
        assert path.read_text() == ""  # refused: the holder's file untouched
    finally:
        os.close(fd)
    old = time.time() - 5
    os.utime(path, (old, old))  # empty for 5 s: its holder died before writing its pid
    notices: list[str] = []
    lock = CampaignLock(tmp_path)
    lock.acquire(notices.append)  # its holder gone: taken over, said so
    assert len(notices) == 1 and "empty lock file" in notices[0] and str(path) in notices[0]
    assert path.read_text().split()[0] == str(os.getpid())
    lock.release()


def test_a_lock_file_just_created_by_another_is_taken_without_a_notice(tmp_path: Path) -> None:
    # B created .lock and has not flocked it yet; C flocks it first: nothing was stale, nothing to
    # say (was: "an empty lock file that no process holds: taken over"); B is then refused.
    path = tmp_path / LOCK_FILE
    os.close(os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL))
    notices: list[str] = []
    lock = CampaignLock(tmp_path)
    lock.acquire(notices.append)
    assert notices == []
    with pytest.raises(RunError, match="in progress in another process"):
        CampaignLock(tmp_path).acquire()
    lock.release()


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_stale_lock_of_a_dead_pid_is_taken_over_with_a_notice(tmp_path: Path) -> None:
    import socket

    dead = _dead_pid()
    path = tmp_path / LOCK_FILE
    for text in (f"{dead} {socket.gethostname()}\n", f"{dead}"):  # this format; the pid-only one before it
        path.write_text(text)
        notices: list[str] = []
        lock = CampaignLock(tmp_path)
        lock.acquire(notices.append)
        assert len(notices) == 1 and f"pid {dead}" in notices[0] and "no longer running" in notices[0]
        assert path.read_text() == f"{os.getpid()} {socket.gethostname()}\n"
        with pytest.raises(RunError, match=rf"in progress in another process \(pid {os.getpid()}\)"):
            CampaignLock(tmp_path).acquire()  # held: a second acquirer (another open file) is refused
        lock.release()
        assert not path.exists()


def test_a_lock_that_may_still_be_held_is_refused(tmp_path: Path) -> None:
    path = tmp_path / LOCK_FILE
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])  # holds no flock: an older ftclab
    try:
        path.write_text(f"{live.pid}\n")  # or a reused pid: said how to clear it
        with pytest.raises(RunError, match=rf"\(pid {live.pid}\); if pid {live.pid} is not an ftclab "
                           rf"process, delete {path}"):
            CampaignLock(tmp_path).acquire()
    finally:
        live.kill()
        live.wait()
    path.write_text("4242 some-other-host\n")  # a shared file system: that pid cannot be checked
    with pytest.raises(RunError, match="pid 4242 on host some-other-host; if that process is gone, delete"):
        CampaignLock(tmp_path).acquire()
    assert path.read_text() == "4242 some-other-host\n"
    path.write_text("not a pid at all")
    notices: list[str] = []
    lock = CampaignLock(tmp_path)
    lock.acquire(notices.append)
    assert len(notices) == 1 and "garbled lock file" in notices[0]
    lock.release()


def test_resume_takes_over_a_stale_lock_and_says_so(tmp_path: Path) -> None:
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'[sweep]\nname = "lk"\nbase = "{SCENARIOS / "fault.toml"}"\n'
                     '[grid]\n"controllers.inftsmc.zeta" = [80, 90]\n')
    args = [str(sweep), "--workers", "1", "--runs-dir", str(tmp_path / "runs"), "--set", "sim.duration=0.2"]
    first = _ftclab("sweep", *args, cwd=tmp_path)
    out, err = first.communicate(timeout=180)
    assert first.returncode == 0, err
    (cdir,) = [d for d in (tmp_path / "runs").iterdir() if (d / "campaign.json").exists()]
    dead = _dead_pid()
    (cdir / LOCK_FILE).write_text(f"{dead}\n")
    again = _ftclab("sweep", *args, "--resume", cdir.name, cwd=tmp_path)
    out, err = again.communicate(timeout=180)
    assert again.returncode == 0, err
    assert f"the lock of pid {dead}, which is no longer running: taken over" in err
    assert not (cdir / LOCK_FILE).exists()


# ----------------------------------------------------------------------------- 9. stopping by the wall clock


def _spec(data: dict[str, Any]) -> Any:
    sc, ctrls = parse_scenario(copy.deepcopy(data))
    return build(sc, ctrls)[0]


def test_stop_is_polled_every_few_ms_of_real_time_whatever_the_step() -> None:
    # h = 1e-8 s: a 0.1 s chunk is 1e7 steps, seconds of real time between two polls before.
    spec = _spec(minimal(sim={"duration": 100.0, "step": 1e-8}))
    engine.simulate(_spec(minimal(sim={"duration": 0.01})))  # the kernel loaded: not timed below
    polls: list[float] = []
    calls: list[tuple[int, int]] = []
    t0 = time.perf_counter()

    def stop() -> bool:
        polls.append(time.perf_counter())
        return polls[-1] - t0 > 1.5

    r = engine.simulate(spec, should_stop=stop, on_chunk=lambda s, res, i0, i1: calls.append((i0, i1)))
    wall = time.perf_counter() - t0
    assert r.status == "interrupted"
    gaps = np.diff([t0, *polls])
    # 50 ms promised; 0.5 s leaves 10x for a loaded 2-core machine, and the old engine's gap was 2.64 s
    assert gaps.max() < 0.5, f"{gaps.max():.3f} s between two polls (50 ms promised)"
    # on_chunk: the rows in order, each once, and not once per slice (at most every 0.1 s + the last).
    assert calls and calls[0][0] == 0 and all(a[1] == b[0] for a, b in zip(calls, calls[1:]))
    assert calls[-1][1] == r.t.size
    assert len(calls) <= wall / engine.CALLBACK_WALL + 2


def test_slices_do_not_change_the_numbers(monkeypatch: pytest.MonkeyPatch) -> None:
    # Slices of a few steps, ending anywhere between control and log instants, give the same bits
    # as whole chunks (sampled mode with noise: the controller's hold and the noise index cross them).
    data = scenario_data("fault", "sim.duration=0.3", "sim.mode=sampled", "sensor.noise_q=1e-4")
    spec = _spec(data)
    whole = engine.simulate(spec)
    monkeypatch.setattr(engine, "FIRST_SLICE", 7)
    monkeypatch.setattr(engine, "SLICE_WALL", 1e-9)  # every slice shrinks to one step
    monkeypatch.setattr(engine, "CALLBACK_WALL", float("inf"))  # one-step slices are slow: no early flush
    rows: list[tuple[int, int]] = []
    sliced = engine.simulate(spec, on_chunk=lambda s, res, i0, i1: rows.append((i0, i1)))
    for name, arr in whole.signals.items():
        assert arr.tobytes() == sliced.signals[name].tobytes(), name
    assert whole.t.tobytes() == sliced.t.tobytes()
    assert rows[0] == (0, 100)  # on_chunk still sees 0.1 s of rows (1 kHz logging) at a time


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_is_honoured_at_a_tiny_step(tmp_path: Path, sig: int, code: int) -> None:
    # At 1e-9 s a 0.1 s chunk is 1e8 steps, over a minute of real time: the engine before e26ca74
    # (polling between chunks only) failed this by far; 10 s leaves room for the run's finalisation
    # and the exit of an interpreter with numba loaded on a loaded machine.
    proc = _ftclab("run", str(SCENARIOS / "fault.toml"), "--only", "inftsmc", "--set", "sim.step=1e-9",
                   "--set", "sim.duration=5", "--runs-dir", str(tmp_path / "runs"), cwd=tmp_path)
    assert proc.stderr is not None
    lines = []
    deadline = time.monotonic() + 120  # a first run may compile the kernel
    while time.monotonic() < deadline:
        lines.append(proc.stderr.readline())
        if " t = " in lines[-1] or not lines[-1]:  # the first progress line: it is simulating
            break
    # Not at once: right after a progress line the engine is about to poll anyway; 0.5 s later it
    # is inside the kernel.
    time.sleep(0.5)
    t_sig = time.monotonic()
    proc.send_signal(sig)
    try:
        proc.wait(timeout=10.0)  # the 50 ms poll itself is tested in-process above
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"not stopped 10 s after {signal.Signals(sig).name}: {''.join(lines)}")
    err = "".join(lines) + proc.stderr.read()
    proc.stdout.close() if proc.stdout else None
    proc.stderr.close()
    assert proc.returncode == code, err
    assert time.monotonic() - t_sig < 10.0
    assert "interrupted" in err and "Traceback" not in err
