"""ftclab.views.replay: a stored run -> a Rerun recording (.rrd), checked with rerun's own tools."""

from __future__ import annotations

import contextlib
import ctypes.util
import glob
import io
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from ftclab.store import mcaplog
from ftclab.views import replay
from ftclab.sim.build import build, build_plant
from ftclab.sim.engine import signal_names, simulate
from ftclab.errors import LogError, RunError
from ftclab.sim.plants import forward_kinematics_batch
from ftclab.views.live import RunSender
from ftclab.views.replay import PLOT_SIGNALS, TIMELINE, arm_color, replay_run, series_name
from ftclab.sim.scenario import load_scenario, resolved_toml

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
RERUN = BIN / "rerun"


def _make_run(run_dir: Path) -> Path:
    """A real 2 s run of scenarios/fault.toml (3 controllers, faults from t = 1 s), stored like
    the runner does: signals.mcap + the resolved scenario.toml."""
    sc, ctrls, _ = load_scenario(ROOT / "scenarios" / "fault.toml", ["sim.duration=2"])
    specs = build(sc, ctrls)
    run_dir.mkdir(parents=True)
    (run_dir / "scenario.toml").write_text(resolved_toml(sc, ctrls), encoding="utf-8")
    log = mcaplog.LogWriter(run_dir / "signals.mcap", fault_labels=list(specs[0].fault_labels))
    for spec in specs:
        r = simulate(spec)
        log.add_channel(r.label, extra=tuple(s for s in signal_names(spec) if s not in mcaplog.SIGNALS))  # as the runner
        log.write(r.label, r.t, r.signals, r.faults_active)
    log.close()
    return run_dir


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _make_run(tmp_path_factory.mktemp("replay") / "20260101-000000-fault")


@pytest.fixture(scope="module")
def rrd(run: Path) -> Path:
    return replay_run(run)


@pytest.fixture(scope="module")
def log(run: Path) -> mcaplog.LogData:
    return mcaplog.read_log(run / "signals.mcap")


# ------------------------------------------------------------------------------- helpers


def _entities(path: Path, store: object = None) -> dict[str, dict[str, object]]:
    """entity path -> {"static": {component: value}, "t": (k,) int64 ns, component: [values]}
    of the recording store (default: the file's first; else a ``RrdReader(path).recordings()`` entry),
    read back with rerun's chunk reader."""
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, object]] = {}
    parts: dict[str, list[tuple[np.ndarray, dict[str, list]]]] = {}
    for chunk in RrdReader(path).stream(store=store):
        rb = chunk.to_record_batch()
        ent = out.setdefault(chunk.entity_path, {"static": {}})
        cols = {name: rb.column(i).to_pylist() for i, name in enumerate(rb.schema.names)
                if name not in (TIMELINE, "rerun.controls.RowId")}
        if chunk.is_static:
            for name, values in cols.items():
                ent["static"][name] = values[-1]  # type: ignore[index]
        else:
            t = rb.column(rb.schema.get_field_index(TIMELINE)).cast("int64").to_numpy()
            parts.setdefault(chunk.entity_path, []).append((t, cols))
    for path_, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        order = np.argsort(t, kind="stable")
        ent = out[path_]
        ent["t"] = t[order]
        for name in chunks[0][1]:
            values = [v for c in chunks for v in c[1][name]]
            ent[name] = [values[i] for i in order]
    return out


def _expected_paths(log: mcaplog.LogData) -> set[str]:
    """The entity tree documented in ftclab.views.replay, for this log."""
    paths = {"/__properties"}
    for label, data in log.controllers.items():
        paths |= {f"/{label}/arm/{leaf}" for leaf in ("links", "joints", "ghost", "path", "trail")}
        paths.add(f"/{label}/events")
        n = data["q"].shape[1]
        for signal in PLOT_SIGNALS:
            if signal in data:
                width = data[signal].shape[1]
                paths |= {f"/{label}/plots/{signal}/{series_name(signal, j, width, n)[0]}" for j in range(width)}
    return paths


# ------------------------------------------------------------------------------- the file


def test_default_output_is_atomic_and_verified(run: Path, rrd: Path) -> None:
    assert rrd == run / "replay.rrd" and rrd.stat().st_size > 0
    assert not list(run.glob(".*.tmp")), "temp file left behind"
    res = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


def test_recording_holds_the_logged_values(rrd: Path, log: mcaplog.LogData) -> None:
    ents = _entities(rrd)
    assert set(ents) == _expected_paths(log)
    assert len(log.controllers) == 3

    e_ent = ents["/inftsmc/plots/e/joint1"]
    assert e_ent["static"]["SeriesLines:names"] == ["e[joint 1]"]
    assert ents["/inftsmc/plots/e_dot/joint2"]["static"]["SeriesLines:names"] == ["ė[joint 2]"]
    assert ents["/inftsmc/plots/lambda_hat/entry1"]["static"]["SeriesLines:names"] == ["Λ̂"]
    for label, data in log.controllers.items():
        ns = np.rint(data["t"] * 1e9).astype(np.int64)
        for signal, j in (("e", 0), ("e", 1), ("e_dot", 0), ("u", 1), ("tau", 0)):
            ent = ents[f"/{label}/plots/{signal}/joint{j + 1}"]
            np.testing.assert_array_equal(ent["t"], ns)  # full rate, same times as the MCAP log
            got = np.array([v[0] for v in ent["Scalars:scalars"]])
            np.testing.assert_array_equal(got, data[signal][:, j])
    # e[joint 1] at a few times, looked up by time
    data = log.controllers["nftsmc"]
    ent = ents["/nftsmc/plots/e/joint1"]
    for t in (0.0, 0.5, 1.0, 1.5, 2.0):
        i = int(np.argmin(abs(data["t"] - t)))
        k = int(np.searchsorted(ent["t"], round(t * 1e9)))
        assert ent["Scalars:scalars"][k] == [data["e"][i, 0]]


def test_arm_pose_fault_marker_and_events(run: Path, rrd: Path, log: mcaplog.LogData) -> None:
    sc, _, _ = load_scenario(run / "scenario.toml")
    lengths = build_plant(sc).lengths
    ents = _entities(rrd)
    data = log.controllers["inftsmc"]
    joints = ents["/inftsmc/arm/joints"]
    links = ents["/inftsmc/arm/links"]
    ghost = ents["/inftsmc/arm/ghost"]
    assert len(joints["t"]) == 201  # 100 Hz over 2 s (the fault switch at 1.0 s is on the grid)
    assert links["static"]["LineStrips2D:colors"] == [int.from_bytes(bytes((*arm_color(0), 255)), "big")]
    red = int.from_bytes(bytes((230, 25, 25, 255)), "big")
    for t, faulty in ((0.5, False), (1.5, True)):
        i = int(np.argmin(abs(data["t"] - t)))
        k = int(np.searchsorted(joints["t"], round(t * 1e9)))
        want = forward_kinematics_batch(lengths, data["q"][i : i + 1])[0] * [1.0, -1.0]  # y flipped
        np.testing.assert_allclose(joints["Points2D:positions"][k], want, atol=1e-6)
        np.testing.assert_allclose(links["LineStrips2D:strips"][k][0], want, atol=1e-6)
        want_ref = forward_kinematics_batch(lengths, data["q_ref"][i : i + 1])[0] * [1.0, -1.0]
        np.testing.assert_allclose(ghost["LineStrips2D:strips"][k][0], want_ref, atol=1e-6)
        colors = joints["Points2D:colors"][k]
        assert [c == red for c in colors] == [faulty, faulty, False]  # both faults: joints 1, 2
        assert data["faults_active"][i].all() == faulty
    events = ents["/inftsmc/events"]
    assert list(events["t"]) == [1_000_000_000, 1_000_000_000]
    assert events["TextLog:level"] == [["WARN"], ["WARN"]]
    assert events["TextLog:text"] == [
        ["fault additive_acceleration[joint 1] on joint 1 active"],
        ["fault additive_acceleration[joint 2] on joint 2 active"],
    ]
    path = ents["/inftsmc/arm/path"]["static"]["LineStrips2D:strips"]
    assert len(path) == 1 and len(path[0]) == data["t"].shape[0]


def test_explicit_output_and_failure_leaves_nothing(run: Path, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    out = replay_run(run, tmp_path / "a.rrd")
    assert out == tmp_path / "a.rrd" and out.is_file()
    (tmp_path / "b.rrd").write_bytes(b"old")

    def boom(*args: object, **kwargs: object) -> None:
        raise RuntimeError("boom")

    monkeypatch.setattr(RunSender, "_plots", boom)  # fail half-way through the recording
    with pytest.raises(RuntimeError, match="boom"):
        replay_run(run, tmp_path / "b.rrd")
    assert (tmp_path / "b.rrd").read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.rrd", "b.rrd"]
    with pytest.raises(RuntimeError, match="boom"):
        replay_run(run, tmp_path / "c.rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.rrd", "b.rrd"]


def test_output_directory_missing(run: Path, tmp_path: Path) -> None:
    with pytest.raises(RunError) as err:
        replay_run(run, tmp_path / "no" / "x.rrd")
    _one_line(err, str(tmp_path / "no"))


# ------------------------------------------------------------------------------- errors


def _one_line(err: pytest.ExceptionInfo[BaseException], *needles: str) -> None:
    msg = str(err.value)
    assert "\n" not in msg and msg.strip() == msg
    for s in needles:
        assert s in msg, msg


def test_missing_run_dir(tmp_path: Path) -> None:
    with pytest.raises(RunError) as err:
        replay_run(tmp_path / "nope")
    _one_line(err, str(tmp_path / "nope"), "not found")


def test_missing_scenario(run: Path, tmp_path: Path) -> None:
    d = tmp_path / "r"
    d.mkdir()
    shutil.copy(run / "signals.mcap", d)
    with pytest.raises(RunError) as err:
        replay_run(d)
    _one_line(err, "scenario.toml")


def test_missing_log(run: Path, tmp_path: Path) -> None:
    d = tmp_path / "r"
    d.mkdir()
    shutil.copy(run / "scenario.toml", d)
    with pytest.raises(LogError) as err:
        replay_run(d)
    _one_line(err, str(d / "signals.mcap"), "not found")
    assert not list(d.glob("*.rrd")) and not list(d.glob(".*"))


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", b"\x89MCAP0\r\n" + b"\x06" + b"\xff" * 40])
def test_corrupt_log(run: Path, tmp_path: Path, content: bytes) -> None:
    d = tmp_path / "r"
    d.mkdir()
    shutil.copy(run / "scenario.toml", d)
    (d / "signals.mcap").write_bytes(content)
    with pytest.raises(LogError) as err:
        replay_run(d)
    _one_line(err, str(d / "signals.mcap"))
    assert sorted(p.name for p in d.iterdir()) == ["scenario.toml", "signals.mcap"]


def test_import_does_not_load_rerun() -> None:
    code = "import sys, ftclab.views.replay; assert 'rerun' not in sys.modules, 'rerun imported'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


# ------------------------------------------------------------------------------- a real viewer


def _software_vulkan() -> bool:
    icds = glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json") + glob.glob("/etc/vulkan/icd.d/*.json")
    return ctypes.util.find_library("vulkan") is not None and bool(icds or glob.glob("/usr/share/vulkan/icd.d/*.json"))


@contextlib.contextmanager
def open_in_viewer(rrd: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, timeout: float) -> Iterator[tuple]:
    """A headless Rerun viewer (the venv's, on PATH) with ``rrd`` loaded: (viewer, its state); quit after."""
    from rerun.experimental import ViewerClient

    monkeypatch.setenv("PATH", f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    xdg = tmp_path / "xdg"
    xdg.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(xdg))
    viewer = ViewerClient.spawn(headless=True, port=_free_port(), hide_welcome_screen=True)
    try:
        deadline = time.monotonic() + timeout  # a software-Vulkan viewer starts slowly on a loaded machine
        while True:
            try:
                viewer.get_state()
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        viewer.open(str(rrd))
        while True:
            state = viewer.get_state()
            if not state.loading and state.recordings and state.recordings[0].timelines:
                break
            assert time.monotonic() < deadline, "the recording did not load"
            time.sleep(0.2)
        yield viewer, state
    finally:
        viewer.quit()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _near(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    return (np.abs(img[..., :3].astype(int) - np.array(rgb)) <= tol).all(axis=-1)


@pytest.mark.skipif(not _software_vulkan(), reason="the headless viewer needs Vulkan: "
                    "apt-get install -y mesa-vulkan-drivers libvulkan1")
@pytest.mark.skipif(not RERUN.exists(), reason="the rerun executable is not in the venv")
def test_viewer_draws_the_arm(run: Path, rrd: Path, log: mcaplog.LogData, tmp_path: Path,
                              monkeypatch: pytest.MonkeyPatch) -> None:
    from PIL import Image

    with open_in_viewer(rrd, tmp_path, monkeypatch, timeout=60) as (viewer, state):
        timeline = state.recordings[0].timelines[0]
        assert (timeline.name, timeline.time_type, timeline.end) == (TIMELINE, "duration", 2_000_000_000)
        views = {v.origin: v for v in state.views}
        assert {f"/{label}/arm" for label in log.controllers} <= set(views)
        assert views["/inftsmc/arm"].view_class == "2D" and not views["/inftsmc/arm"].reports

        shots = {}
        for t in (0.5, 1.5):
            viewer.set_time(TIMELINE, duration=t, play_state="paused")
            png = viewer.take_screenshot(views["/inftsmc/arm"].view_id)
            (tmp_path / f"inftsmc_arm_t{t}.png").write_bytes(png)
            shots[t] = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        img = shots[1.5]

    h, w = img.shape[:2]
    arm = _near(img, arm_color(0))
    assert arm.sum() > 300, "no arm-coloured pixels"
    # The view is bounded to ±1.1 x reach around the base, so the base is the view's centre.
    sc, _, _ = load_scenario(run / "scenario.toml")
    lengths = build_plant(sc).lengths
    reach = 1.1 * float(lengths.sum())
    scale = min(w, h) / (2 * reach)
    data = log.controllers["inftsmc"]
    i = int(np.argmin(abs(data["t"] - 1.5)))
    pts = forward_kinematics_batch(lengths, data["q"][i : i + 1])[0]
    for a, b in zip(pts[:-1], pts[1:]):
        for f in (0.3, 0.5, 0.7):  # along each link, away from the joint markers
            x, y = a + f * (b - a)
            px, py = int(round(w / 2 + scale * x)), int(round(h / 2 - scale * y))  # y up on screen
            win = arm[max(py - 6, 0) : py + 7, max(px - 6, 0) : px + 7]
            assert win.any(), f"no arm pixels at link point ({x:.2f}, {y:.2f}) m -> pixel ({px}, {py})"
    ys, xs = np.nonzero(arm)
    assert ys.mean() < h / 2 and xs.mean() > w / 2  # the arm reaches up and right: drawn y-up
    red = _near(img, (230, 25, 25))
    assert red.sum() > 50, "faulty joints not marked at t = 1.5 s"
    assert _near(shots[0.5], (230, 25, 25)).sum() == 0, "a fault marker before the fault"
    assert _near(shots[0.5], arm_color(0)).sum() > 300


def test_cli_run_with_replay_and_replay_errors(tmp_path):
    """`ftclab run --replay` writes RUN/replay.rrd and says how to open it; bad input exits 2."""
    import subprocess

    exe = Path(sys.executable).parent / "ftclab"
    root = Path(__file__).resolve().parents[2]
    runs = tmp_path / "runs"
    res = subprocess.run([str(exe), "run", str(root / "scenarios" / "fault.toml"), "--set", "sim.duration=0.3",
                          "--only", "inftsmc", "--replay", "--runs-dir", str(runs), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    (run_dir,) = [p for p in runs.iterdir() if not p.name.startswith(".")]
    assert (run_dir / "replay.rrd").stat().st_size > 0
    assert f"open it with: rerun {run_dir / 'replay.rrd'}\n" in res.stdout
    bad = subprocess.run([str(exe), "replay", "no-such-run", "--runs-dir", str(runs)],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "no-such-run" in bad.stderr
    (run_dir / "signals.mcap").write_bytes(b"not an mcap file")
    corrupt = subprocess.run([str(exe), "replay", str(run_dir), "--runs-dir", str(runs)],
                             capture_output=True, text=True, timeout=120)
    assert corrupt.returncode == 2 and "signals.mcap" in corrupt.stderr
    assert len(corrupt.stderr.strip().splitlines()) == 1
