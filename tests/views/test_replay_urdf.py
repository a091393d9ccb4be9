"""Replay of a URDF arm: the Panda drawn from its meshes, moved by the simulated q, in a real viewer.

The recording is read back with rerun's chunk reader and checked against Pinocchio (the joint
transforms, the end-effector path); the viewer test screenshots the Panda. Needs the extra ``robots``.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")

from ftclab.store import mcaplog  # noqa: E402
from ftclab.sim.scenario import load_scenario  # noqa: E402
from ftclab.sim.build import build_plant  # noqa: E402
from ftclab.sim.urdf import pinocchio_q, reduced_model  # noqa: E402
from ftclab.views.replay import TIMELINE, arm_color, replay_run  # noqa: E402
from test_replay import RERUN, _entities, _near, _software_vulkan, open_in_viewer  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _run(tmp: Path, *sets: str, only: str = "inftsmc") -> Path:
    res = subprocess.run([sys.executable, "-m", "ftclab", "run", str(ROOT / "scenarios" / "panda_fault.toml"),
                          "--only", only, "--runs-dir", str(tmp), "--json", "--quiet", *sets],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return Path(json.loads(res.stdout)["run_dir"])


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _run(tmp_path_factory.mktemp("panda"), "--set", "sim.duration=2")


@pytest.fixture(scope="module")
def rrd(run: Path) -> Path:
    return replay_run(run)


def _quat_matrix(xyzw: list[float]) -> np.ndarray:
    x, y, z, w = xyzw
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _check_recording(run: Path, rrd: Path) -> None:
    ents = _entities(rrd)
    log = mcaplog.read_log(run / "signals.mcap")
    data = log.controllers["inftsmc"]
    sc, _, _ = load_scenario(run / "scenario.toml")
    plant = build_plant(sc)
    arm = plant.arm
    meshes = [p for p, e in ents.items() if p.startswith("/inftsmc/panda/visual_geometries/")
              and "Asset3D:blob" in e["static"]]
    assert len(meshes) >= 10  # link0..7, the hand and two fingers
    model = reduced_model(arm, pin)
    pdata = model.createData()
    for j, name in enumerate(arm.joint_names):
        ent = ents[f"/inftsmc/arm/joints/{name}"]
        t = np.asarray(ent["t"]) / 1e9
        for i in (0, len(t) // 2, len(t) - 1):
            row = int(np.argmin(abs(data["t"] - t[i])))
            q = data["q"][row]
            # Pinocchio's joint placement in its parent at q: the URDF origin turned by the joint angle.
            pin.forwardKinematics(model, pdata, pinocchio_q(arm, model, q))
            want = pdata.liMi[j + 1]
            got_r = _quat_matrix(ent["Transform3D:quaternion"][i][0])
            assert np.abs(got_r - want.rotation).max() < 1e-6  # float32 in the recording
            assert np.abs(np.array(ent["Transform3D:translation"][i][0]) - want.translation).max() < 1e-6
    # The end-effector path: Pinocchio's panda_hand_tcp at every logged q.
    path = np.array(ents["/inftsmc/arm/path"]["static"]["LineStrips3D:strips"][0])
    ee = model.getFrameId("panda_hand_tcp")
    for row in (0, 700, len(data["t"]) - 1):
        pin.framesForwardKinematics(model, pdata, pinocchio_q(arm, model, data["q"][row]))
        assert np.abs(path[row] - pdata.oMf[ee].translation).max() < 1e-6
    # The fault ball is drawn at joints 2 and 4 while their faults are active (from 1 s), not before.
    fault = ents["/inftsmc/arm/fault"]
    ft = np.asarray(fault["t"]) / 1e9
    counts = np.array([len(p or []) for p in fault["Points3D:positions"]])
    assert (counts[ft < 1.0] == 0).all() and (counts[ft >= 1.0] == 2).all()
    for leaf in ("ghost", "target", "trail"):
        assert f"/inftsmc/arm/{leaf}" in ents


def test_recording_moves_the_meshes_by_the_simulated_q(run: Path, rrd: Path) -> None:
    _check_recording(run, rrd)


def test_beyond_the_limits_the_drawing_is_not_clamped(tmp_path: Path) -> None:
    # The free arm falls through joint 4's upper limit (-0.0698 rad): the drawn transform is the
    # simulated angle, not the limit (clamp=False).
    run = _run(tmp_path, "--set", "sim.duration=1", "--set", "controllers={zero={}}",
               "--set", "plant.q0=[0.0, 0.3, 0.0, -0.12, 0.0, 1.5, 0.0]", "--set", "faults=[]",
               "--set", 'disturbance={kind="none"}', only="zero")
    rrd = replay_run(run)
    sc, _, _ = load_scenario(run / "scenario.toml")
    arm = build_plant(sc).arm
    q = mcaplog.read_log(run / "signals.mcap").controllers["zero"]["q"]
    ent = _entities(rrd)["/zero/arm/joints/panda_joint4"]
    rows = np.rint(np.asarray(ent["t"]) / 1e6).astype(int)  # arm frames at logged steps, 1 ms apart
    i = int(np.argmax(q[rows, 3]))
    assert q[rows[i], 3] > arm.upper[3] + 0.1
    model = reduced_model(arm, pin)
    pdata = model.createData()
    pin.forwardKinematics(model, pdata, pinocchio_q(arm, model, q[rows[i]]))
    assert np.abs(_quat_matrix(ent["Transform3D:quaternion"][i][0]) - pdata.liMi[4].rotation).max() < 1e-6


@pytest.mark.skipif(not _software_vulkan(), reason="the headless viewer needs Vulkan: "
                    "apt-get install -y mesa-vulkan-drivers libvulkan1")
@pytest.mark.skipif(not RERUN.exists(), reason="the rerun executable is not in the venv")
def test_viewer_shows_the_panda(rrd: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from PIL import Image

    with open_in_viewer(rrd, tmp_path, monkeypatch, timeout=90) as (viewer, state):
        views = {v.origin: v for v in state.views}
        assert views["/inftsmc"].view_class == "3D"
        shots = {}
        for t in (0.5, 1.5):
            viewer.set_time(TIMELINE, duration=t, play_state="paused")
            time.sleep(1.5)  # the 3D view's first frames still stream the meshes in
            view = {v.origin: v for v in viewer.get_state().views}["/inftsmc"]
            assert not view.reports, view.reports  # e.g. an unknown target frame
            png = viewer.take_screenshot(view.view_id)
            (tmp_path / f"panda_t{t}.png").write_bytes(png)
            shots[t] = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    for t, img in shots.items():
        h, w = img.shape[:2]
        # The Panda's meshes are white and grey: bright, unsaturated pixels, in the middle of the view
        # (the arm covers ~1.6% of a one-controller view 1913 x 473 wide; the floor grid is dark grey).
        rgb = img.astype(int)
        bright = (rgb.min(axis=-1) > 150) & (rgb.max(axis=-1) - rgb.min(axis=-1) < 30)
        assert bright.sum() > 0.005 * h * w, f"t = {t}: no arm meshes"
        ys, xs = np.nonzero(bright)
        assert w / 4 < xs.mean() < 3 * w / 4 and h / 8 < ys.mean() < 7 * h / 8
        assert _near(img, arm_color(0), 50).sum() > 50, f"t = {t}: no end-effector trail"
    def red(img: np.ndarray) -> int:  # the lit fault balls: dark to bright red, and nothing else is red
        rgb = img.astype(int)
        return int(((rgb[..., 0] > 90) & (rgb[..., 1] < 45) & (rgb[..., 2] < 45)).sum())

    assert red(shots[1.5]) > 500, "no fault marker at t = 1.5 s"
    assert red(shots[0.5]) == 0, "a fault marker before the fault"
