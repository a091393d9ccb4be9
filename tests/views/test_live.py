"""Live viewing in Rerun (issue 22): ``ftclab run / replay / sweep --connect URL`` and ``--view``.

Against a real receiver, ``rerun --port P --save out.rrd`` (Rerun's own CLI records what clients
stream): the live recording of a run must hold what ``ftclab replay`` writes for the run it stored
(the same entities, times and values), and the stored run must be bit for bit the run without streaming.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest

from helpers import ROOT, ftclab_popen, single_error
from test_replay import RERUN, _entities

from ftclab.views import live
from ftclab.views.replay import replay_run

BIN = Path(sys.executable).parent
FAULT = ROOT / "scenarios" / "fault.toml"
#: 1 s: the faults of fault.toml start at 1 s, so cut at 1.5 s the recording holds onsets (events, red joints).
SHORT = ["--set", "sim.duration=1.5"]

pytestmark = pytest.mark.skipif(not RERUN.exists(), reason="the rerun executable is not in the venv")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def receiver(out: Path) -> Iterator[tuple[str, subprocess.Popen[bytes]]]:
    """``rerun --port P --save out`` (the venv's, on PATH) listening: (its URL, the process). Stopped after."""
    port = _free_port()
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}
    # its own session: the rerun script runs the real binary as a child; the group is ended as one
    proc = subprocess.Popen(["rerun", "--port", str(port), "--save", str(out)], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60  # the receiver starts in ~1 s; a loaded machine is slower
        while not live.listening("127.0.0.1", port, timeout=0.2):
            assert proc.poll() is None and time.monotonic() < deadline, "the receiver did not start"
            time.sleep(0.1)
        yield f"rerun+http://127.0.0.1:{port}/proxy", proc
    finally:
        stop(proc)


def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGINT) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, sig)  # SIGINT: as Ctrl-C, the receiver writes out what it has
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _main(*args: str | Path) -> tuple[int, str, str]:
    """``ftclab ARGS`` in this process: (exit code, stdout, stderr)."""
    from ftclab.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return code, out.getvalue(), err.getvalue()


def _only_run(root: Path) -> Path:
    (run_dir,) = [p for p in root.iterdir() if not p.name.startswith(".")]
    return run_dir


@pytest.fixture(scope="module")
def streamed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One receiver for the module, sent to by: ``run --connect``, ``replay --connect`` of that run, and a
    two-point ``sweep --connect``; beside them the same run without streaming. Then the receiver is stopped
    and its file read back."""
    tmp = tmp_path_factory.mktemp("live")
    out = tmp / "received.rrd"
    sweep = tmp / "sweep.toml"
    sweep.write_text(f'[sweep]\nname = "live"\nbase = "{FAULT.as_posix()}"\nlog = "full"\n'
                     '[set]\n"sim.duration" = 0.3\n"controllers.inftsmc.zeta" = 60.0\n'
                     '[grid]\n"faults.0.start" = [0.1, 0.2]\n')
    res: dict[str, Any] = {}
    with receiver(out) as (url, proc):
        res["run"] = _main("run", FAULT, *SHORT, "--runs-dir", tmp / "live", "--quiet", "--connect", url)
        res["run_dir"] = _only_run(tmp / "live")
        res["plain"] = _only_run(tmp / "plain") if _main("run", FAULT, *SHORT, "--runs-dir", tmp / "plain",
                                                           "--quiet")[0] == 0 else None
        res["replay"] = _main("replay", res["run_dir"], "--connect", url)
        with pytest.MonkeyPatch.context() as mp:  # --view reuses a viewer already on its port: this one
            mp.setattr(live, "VIEWER_PORT", int(url.rsplit(":", 1)[1].split("/")[0]))
            res["view"] = _main("replay", res["run_dir"], "--view")
        res["sweep"] = _main("sweep", sweep, "--runs-dir", tmp / "sweeps", "--workers", "1", "--quiet", "--connect",
                             url)
        stop(proc)
    from rerun.chunk import RrdReader

    stores = RrdReader(out).recordings()
    res["recordings"], res["by_id"] = {}, {}
    for store in stores:
        ents = _entities(out, store)
        name = ents["/__properties"]["static"].get("RecordingInfo:name")  # a batch of one: [name]
        name = name[0] if isinstance(name, list) else name
        res["recordings"].setdefault(name, []).append(ents)
        res["by_id"][store.recording_id] = ents
        res.setdefault("chunks", {}).setdefault(name, []).append(sum(
            1 for c in RrdReader(out).stream(store=store) if c.entity_path == "/inftsmc/plots/e/joint1"
            and not c.is_static))
    res["file"] = _entities(replay_run(res["run_dir"], tmp / "replay.rrd"))
    res["tmp"] = tmp
    return res


def _same_recording(a: dict[str, dict[str, Any]], b: dict[str, dict[str, Any]]) -> None:
    """Equal entity trees, and per entity equal times and values (the recording's own properties aside)."""
    assert set(a) == set(b), set(a) ^ set(b)
    for path in a:
        if path == "/__properties":
            continue
        ea, eb = a[path], b[path]
        assert set(ea) == set(eb), path
        assert ea["static"] == eb["static"], path
        if "t" in ea:
            np.testing.assert_array_equal(ea["t"], eb["t"], err_msg=path)
        for comp in ea:
            if comp not in ("static", "t"):
                assert ea[comp] == eb[comp], f"{path} {comp}"


def test_live_run_holds_what_its_replay_holds(streamed: dict[str, Any]) -> None:
    code, out, err = streamed["run"]
    assert code == 0 and err == "", err
    run_id = streamed["run_dir"].name
    # three recordings named after the run: streamed while simulating, `replay --connect` and `--view` of it
    assert streamed["view"][0] == 0, streamed["view"]
    recs = streamed["recordings"][run_id]
    assert len(recs) == 3
    for rec in recs:
        _same_recording(rec, streamed["file"])
    # each logged step once (1501 rows: t = 0 .. 1.5 s at 1 kHz), in as many chunks as blocks were sent (how
    # many the live one took depends on the machine's speed: test_blocks_... checks blocks of any size)
    assert all(n >= 1 for n in streamed["chunks"][run_id])
    plot = recs[0]["/inftsmc/plots/e/joint1"]
    assert len(plot["t"]) == 1501 and len(set(plot["t"].tolist())) == 1501
    events = recs[0]["/inftsmc/events"]
    assert any("active" in str(v) for v in events["TextLog:text"])  # the faults switch on at 1 s


def test_blocks_of_any_size_make_the_same_recording(streamed: dict[str, Any], tmp_path: Path) -> None:
    """The sender fed a stored log in blocks, as a live run feeds it, writes what one block writes."""
    import rerun as rr

    from ftclab.views.replay import load_stored

    log, plant, sc = load_stored(streamed["run_dir"])
    rec = rr.RecordingStream(application_id="ftclab", recording_id="blocks")
    stream = rec.binary_stream()
    sender = live.RunSender(rec, plant, sc.faults, log.fault_labels, str(log.path))
    for label, data in log.controllers.items():
        k = data["t"].shape[0]
        # 125 rows: the fault onset (row 1000, t = 1 s) starts a block, and blocks start both on and
        # between the 10-row arm-frame slots (125 = 12 x 10 + 5)
        edges = [*range(0, k, 125), k]
        for i0, i1 in zip(edges[:-1], edges[1:]):
            sender.send(label, data["t"], data, data.get("faults_active"), i0, i1)
        sender.finish(label)
    path = tmp_path / "blocks.rrd"
    path.write_bytes(stream.read(flush=True))
    rec.disconnect()
    _same_recording(_entities(path), streamed["file"])


@pytest.mark.parametrize("dim", [2, 3])
def test_strips_built_at_once_are_rerun_s_own(dim: int) -> None:
    """The arm's links and ghost go out as one Arrow array (live._strips), not rerun's strip-by-strip
    conversion: the replay and the live run both use it, so only rerun's own way can tell it is the same."""
    import rerun as rr

    # 37 frames of a 3-joint arm's 4 points, in 2D (the planar arms) and 3D (URDF arms): odd sizes so an
    # offset off by one shows; values not exactly float32, so the cast is checked too
    points = np.random.default_rng(0).normal(size=(37, 4, dim))
    archetype = rr.LineStrips2D if dim == 2 else rr.LineStrips3D
    ours = [c.as_arrow_array() for c in archetype.columns(strips=live._strips(rr, points))]
    theirs = [c.as_arrow_array() for c in archetype.columns(strips=points)]
    assert len(ours) == len(theirs) == 1
    assert ours[0].equals(theirs[0])


def test_streaming_leaves_the_stored_run_unchanged(streamed: dict[str, Any]) -> None:
    assert streamed["plain"] is not None
    a = json.loads((streamed["run_dir"] / "manifest.json").read_text())
    b = json.loads((streamed["plain"] / "manifest.json").read_text())
    # the digests: sha256 of every logged array's bytes, per controller and signal
    assert a["digests"] == b["digests"] and a["status"] == b["status"] == "complete"
    assert set(a["digests"]) == {"inftsmc", "ntsmc", "nftsmc"}


def test_replay_connect_sends_instead_of_writing(streamed: dict[str, Any]) -> None:
    code, out, err = streamed["replay"]
    assert code == 0 and err == "", err
    assert "replay sent in" in out and "rerun+http://127.0.0.1:" in out
    assert not (streamed["run_dir"] / "replay.rrd").exists()  # no file written beside the run


def test_sweep_connect_sends_each_point_as_its_own_recording(streamed: dict[str, Any]) -> None:
    code, out, err = streamed["sweep"]
    assert code == 0, err
    (cdir,) = [p for p in (streamed["tmp"] / "sweeps").iterdir() if p.is_dir()]
    runs = [p for p in cdir.iterdir() if (p / "manifest.json").is_file()]
    assert len(runs) == 2  # the grid's two fault onsets
    names = [n for n in streamed["recordings"] if n and n.startswith(f"{cdir.name} point")]
    assert len(names) == 2, list(streamed["recordings"])
    assert any("faults.0.start=0.1" in n for n in names) and any("faults.0.start=0.2" in n for n in names)
    for run_dir in runs:  # a point's recording (its id: the point's run id) holds what its replay holds
        _same_recording(streamed["by_id"][run_dir.name], _entities(replay_run(run_dir)))


# ------------------------------------------------------------------------------- faults


def test_connect_to_nothing_is_one_line_before_anything_runs(tmp_path: Path, cli: Any) -> None:
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"  # a port just freed: nothing listens
    runs = tmp_path / "runs"
    code, out, err = cli("run", FAULT, *SHORT, "--runs-dir", runs, "--connect", url)
    single_error(code, err, url, "nothing listens")
    assert not runs.exists() or not any(runs.iterdir())  # nothing stored, not even a reserved directory
    code, _, err = cli("run", FAULT, "--runs-dir", runs, "--connect", "127.0.0.1:9876")
    single_error(code, err, "127.0.0.1:9876", "rerun+http://")


def test_view_without_display_or_viewer_is_one_line(tmp_path: Path, cli: Any, monkeypatch: pytest.MonkeyPatch,
                                                     fault_run: Path) -> None:
    monkeypatch.setattr(live, "VIEWER_PORT", _free_port())  # no viewer to reuse there
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    runs = tmp_path / "runs"
    if sys.platform.startswith("linux"):
        code, _, err = cli("run", FAULT, *SHORT, "--runs-dir", runs, "--view")
        single_error(code, err, "--view", "no display")
        assert not runs.exists() or not any(runs.iterdir())
    monkeypatch.setenv("DISPLAY", ":0")
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.setattr(sys, "executable", str(empty / "python"))
    code, _, err = cli("run", FAULT, *SHORT, "--runs-dir", runs, "--view")
    single_error(code, err, "--view", "rerun executable")
    assert not runs.exists() or not any(runs.iterdir())
    code, _, err = cli("replay", fault_run, "--view")
    single_error(code, err, "--view", "rerun executable")
    code, _, err = cli("replay", fault_run, "--view", "--output", tmp_path / "x.rrd")
    single_error(code, err, "--output", "not both")


def test_viewer_closed_mid_run_keeps_the_run(tmp_path: Path) -> None:
    """A real ftclab process streaming to a receiver that is killed once the stream has started."""
    out = tmp_path / "got.rrd"
    runs = tmp_path / "runs"
    with receiver(out) as (url, proc):
        # 60 s of one controller: ~3 s of simulation after the stream starts (a kill in the middle)
        run = ftclab_popen("run", FAULT, "--only", "inftsmc", "--set", "sim.duration=60", "--runs-dir", runs,
                           "--quiet", "--connect", url)
        deadline = time.monotonic() + 120
        # 100 kB: the first block (blueprint, arm, plots of the first 0.25 s) has arrived
        while not (out.exists() and out.stat().st_size > 100_000):
            assert run.poll() is None, run.communicate()
            assert time.monotonic() < deadline, "nothing streamed"
            time.sleep(0.02)
        stop(proc, signal.SIGKILL)
        assert run.poll() is None, "the run ended before the viewer closed: the test proves nothing"
        stdout, stderr = run.communicate(timeout=300)
    assert run.returncode == 0, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: ") and url in lines[0], lines
    manifest = json.loads((_only_run(runs) / "manifest.json").read_text())
    assert manifest["status"] == "complete"
    assert manifest["controllers"]["inftsmc"]["t_stop"] == pytest.approx(60.0)  # simulated to its end
