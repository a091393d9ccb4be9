"""Replay a stored run into a Rerun recording (``.rrd``): the arm moving beside its error traces.

:func:`replay_run` reads only what the run directory holds: the signal log
(``signals.mcap``, via :func:`ftclab.store.mcaplog.read_log`) and the resolved ``scenario.toml`` (for
the link lengths and the fault definitions). It never looks at in-memory simulation state.

Timeline
--------
``sim_time``: a *duration* timeline, the simulated time in seconds from 0 (nanosecond values
equal the MCAP log times, ``round(t * 1e9)``). The time series carry every logged step (1 kHz
for ``log_period = 1e-3``); the arm is drawn at :data:`ARM_RATE` (100 Hz) plus every step at
which a fault switches on or off.

Entity tree (one subtree per controller label, in log order)
------------------------------------------------------------
::

    /<label>/arm/links                LineStrips2D  the arm: base -> joint 2 .. n -> tip, in the
                                                    controller's colour (per arm frame)
    /<label>/arm/joints               Points2D      n + 1 points: joint 1 (the base) .. joint n,
                                                    then the tip; the joint of an active fault
                                                    is red and larger (per arm frame)
    /<label>/arm/ghost                LineStrips2D  the reference pose FK(q_ref), faint grey
    /<label>/arm/path                 LineStrips2D  static: the whole end-effector path, faint
    /<label>/arm/trail                LineStrips2D  the end-effector path over the last second
    /<label>/plots/<signal>/joint<j>  Scalars       one series per joint j = 1..n; static
                                                    SeriesLines name "<symbol>[joint j]",
                                                    e.g. "e[joint 1]", "ė[joint 2]"
    /<label>/plots/<signal>/entry<j>  Scalars       a signal whose width is not n (e.g. a
                                                    shared Λ̂ of width 1: name "Λ̂", else "Λ̂[j]")
    /<label>/events                   TextLog       fault onsets (WARN) and clears (INFO), at the
                                                    step where faults_active changes

A 3D arm read from URDF (``plant.model = "urdf"``) is drawn from its URDF meshes instead, in the
URDF's frames (metres, z up), by Rerun's URDF support (``rerun.urdf.UrdfTree``, ``package://``
paths resolved through ``ROS_PACKAGE_PATH``, which replay points at example-robot-data's share
directory for the shipped arms)::

    /<label>/<robot>/visual_geometries/...  Asset3D  the URDF's meshes, in frames "<label>/<link>"
    /<label>/<robot>/collision_geometries/... the URDF's collision shapes (hidden in the view)
    /<label>/arm/joints/<joint>       Transform3D   each moving joint at the simulated q (not
                                                    clamped to the URDF limits: what was simulated),
                                                    per arm frame (locked joints: at the URDF's 0)
    /<label>/arm/ghost                LineStrips3D  the reference pose: the joint origins of FK(q_ref), grey
    /<label>/arm/target               Arrows3D      the end effector's reference pose, a frame triad (x, y, z
                                                    in yellow, green, blue: red marks faults)
    /<label>/arm/fault                Points3D      a red ball (9 cm) at each joint with an active fault
    /<label>/arm/path                 LineStrips3D  static: the whole end-effector path, faint
    /<label>/arm/trail                LineStrips3D  the end-effector path over the last second

``<signal>`` is the log's signal name (``e``, ``e_dot``, ``theta1``, ``theta2``, ``lambda_hat``,
``rho_hat``, ``u``, ``tau``; only those the controller logged) with the symbols
e, ė, ϑ1, ϑ2, Λ̂, ρ̂, u, τ (:data:`PLOT_SIGNALS`).

Coordinates: metres in the arm's plane, base at the origin. Rerun's 2D view has y pointing
down, so every stored y is the arm's y negated (``(x, -y)``): the arm is drawn the right way up.

Blueprint (sent with the recording, active and default): one column per controller, its
Spatial2DView of ``/<label>/arm`` on top (bounded to the arm's reach; a URDF arm: a Spatial3DView of
``/<label>`` showing the meshes and ``/<label>/arm``) and below it a tab
container of TimeSeriesViews (e first, then ė, u, τ, the adaptive estimates) plus a TextLogView
of the fault events; blueprint and selection panels hidden, time panel collapsed.

Speed: every entity is written with one ``rr.send_columns`` call (no per-step logging); a
3-controller x 10 s run at 1 kHz replays in well under a second.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ftclab.errors import LogError, RunError
from ftclab.sim import signals as sg
from ftclab.store import output
from ftclab.store import runstore as rs
from ftclab.store.output import Output

__all__ = ["ARM_RATE", "PLOT_SIGNALS", "TIMELINE", "replay_run", "series_name", "arm_color"]

#: The name of the (duration) timeline.
TIMELINE = "sim_time"
#: Arm frames per simulated second.
ARM_RATE = 100.0
#: Length of the end-effector trail, s.
TRAIL_SECONDS = 1.0
#: Plotted signals (log name -> legend symbol, from ftclab.sim.signals), in the order of the plot tabs.
PLOT_SIGNALS: dict[str, str] = {s.name: s.label for s in (sg.E, sg.E_DOT, sg.U, sg.TAU, *sg.STEP_LAW)}

# Tableau-10 without red (red marks faults) and grey (the reference ghost).
_PALETTE = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
]
_JOINT_COLOR = (225, 225, 225, 255)
_FAULT_COLOR = (230, 25, 25, 255)
_GHOST_COLOR = (170, 170, 170, 110)


def arm_color(index: int) -> tuple[int, int, int]:
    """The RGB colour of the ``index``-th controller's arm (0-based, log order)."""
    return _PALETTE[index % len(_PALETTE)]


def series_name(signal: str, j: int, width: int, n: int) -> tuple[str, str]:
    """(entity leaf, legend name) of column ``j`` (0-based) of a signal of ``width`` columns."""
    sym = PLOT_SIGNALS.get(signal, signal)
    if width == n:
        return f"joint{j + 1}", f"{sym}[joint {j + 1}]"
    return f"entry{j + 1}", sym if width == 1 else f"{sym}[{j + 1}]"


def _rgba32(rgba: tuple[int, ...]) -> int:
    r, g, b, *a = rgba
    return (r << 24) | (g << 16) | (b << 8) | (a[0] if a else 255)


def _arm_frames(t: np.ndarray, fa: np.ndarray | None) -> np.ndarray:
    """Indices of the steps drawn as arm frames: a 1/ARM_RATE grid, the last step, and every
    step where a fault switches."""
    k = t.shape[0]
    if k == 0:
        return np.zeros(0, dtype=np.intp)
    slot = np.floor(t * ARM_RATE + 1e-6).astype(np.int64)
    keep = np.ones(k, dtype=bool)
    keep[1:] = slot[1:] != slot[:-1]  # the first step of each 1/ARM_RATE slot
    keep[-1] = True
    if fa is not None and fa.shape[1]:
        change = np.zeros(k, dtype=bool)
        change[1:] = (fa[1:] != fa[:-1]).any(axis=1)
        keep |= change
    return np.flatnonzero(keep)


def _fault_joints(sc: Any, fault_labels: list[str] | None, m: int, where: str) -> list[int]:
    """The faulty joint (1-based) of each faults_active column."""
    faults = list(sc.faults)
    by_label = {f.display_label(): f.joint for f in faults}
    if fault_labels is not None and len(fault_labels) == m and all(x in by_label for x in fault_labels):
        return [by_label[x] for x in fault_labels]
    if len(faults) == m:
        return [f.joint for f in faults]
    raise LogError(
        f"the log has {m} fault columns but scenario.toml defines {len(faults)} faults", file=where
    )


def _load(run_dir: Path, warn: Callable[[str], None]) -> tuple[Any, Any, Any]:
    """(log, plant model, scenario) of a run directory, with one-line errors."""
    from ftclab.store.reader import Run

    if not run_dir.exists():
        raise RunError("run directory not found", file=str(run_dir))
    if not run_dir.is_dir():
        raise RunError("not a run directory", file=str(run_dir))
    scenario_path = run_dir / rs.SCENARIO_FILE
    if not scenario_path.is_file():
        raise RunError(f"incomplete run: {rs.SCENARIO_FILE} is missing", file=str(scenario_path))
    # As compare reads it: a finalised run (no .tmp- prefix) whose log has no footer is damaged
    # (LogError); the log of an unfinished run (its writer was killed) is replayed up to its last
    # complete chunk, with a warning.
    name = run_dir.resolve().name
    unfinished = name.startswith(rs.TMP_PREFIX)
    run = Run(name[len(rs.TMP_PREFIX):] if unfinished else name, run_dir, unfinished=unfinished)
    log = run.log
    for w in run.warnings:
        warn(w)
    if not any(c[sg.T.name].shape[0] for c in log.controllers.values()):
        what = "is truncated before its first step" if log.truncated else "holds no steps"
        raise LogError(f"signal log {what}: nothing to replay", file=str(log.path))

    from ftclab.sim.build import build_plant

    sc = _drawn_scenario(scenario_path, _urdf_copy(run_dir))
    plant = build_plant(sc)
    return log, plant, sc


def _urdf_copy(run_dir: Path) -> Path | None:
    """The run's copy of its user URDF when the file its scenario names is gone or has changed since
    (its sha256 no longer the manifest's), else None: the original is drawn, with its meshes beside it."""
    import hashlib
    import json

    try:
        manifest = json.loads((run_dir / rs.MANIFEST_FILE).read_text(encoding="utf-8"))
        entry = (manifest.get("urdf") or [None])[0]
    except (OSError, ValueError, AttributeError, IndexError):
        return None
    if not isinstance(entry, dict) or not entry.get("file"):
        return None
    copy = run_dir / str(entry["file"])
    try:
        if hashlib.sha256(Path(str(entry.get("source"))).read_bytes()).hexdigest() == entry.get("sha256"):
            return None
    except OSError:
        pass
    return copy if copy.is_file() else None


def _drawn_scenario(path: Path, urdf: Path | None = None) -> Any:
    """The stored scenario, validated as the run's was, for what a replay draws: the plant and the faults.

    ``urdf``: the run's copy of its URDF, read instead of the file the scenario names. Its controllers
    are not resolved: a plugin's law need not be loaded to draw its run (the log holds every signal it
    produced), so each table is read as the built-in law ``zero``, whatever its type. The run's laws,
    gains and their checks do not enter the drawing.
    """
    from ftclab.sim.registry import builtins
    from ftclab.sim.scenario import parse_scenario, read_toml

    data = read_toml(path)
    if urdf is not None and isinstance(data.get("plant"), dict):
        data["plant"]["urdf"] = str(urdf.resolve())
    tables = data.get("controllers")
    if isinstance(tables, dict) and tables:
        known = builtins()
        stand_in = "zero" if "zero" in known else next(iter(known))  # zero: no gains, nothing to check
        data["controllers"] = {label: {"type": stand_in} for label in tables}
    sc, _ = parse_scenario(data, file=str(path))
    return sc


#: Where a recording never goes: kernel and device file systems.
def check_output(out: Path, run_dir: Path, runs_root: Path | None = None) -> Output:
    """Refuse an output path a recording must not be written to: :func:`ftclab.store.output.check_output`
    with no stream (a recording goes to a file) and ``run_dir`` the one run whose directory may hold it.

    Refused (RunError naming ``out``): a missing directory, a path in /proc, /sys or /dev, an
    existing directory or special file (FIFO, device, socket), and a path inside the directory of
    another run than ``run_dir`` (a run's directory holds that run's files only). An existing
    ``.rrd`` file is replaced; an existing symbolic link is replaced by the new file (its target is
    left as it is: the target may be anywhere, e.g. in another run). A path the system refuses
    (a name too long) is a RunError naming it and the cause. The Output's ``notice()`` says what
    replacing it means (None for a new file).
    """
    return output.check_output(out, streams=False, runs_root=runs_root, own_run=run_dir)


def replay_run(run_dir: Path, out: Path | None = None, *, runs_root: Path | None = None,
               warn: Callable[[str], None] | None = None) -> Path:
    """Write a Rerun recording of a stored run; returns the path written.

    Args:
        run_dir: the run directory (``runs/<run_id>/``) holding ``signals.mcap`` and the
            resolved ``scenario.toml``.
        out: the ``.rrd`` file to write; default ``run_dir / "replay.rrd"``; checked by
            :func:`check_output` (``runs_root``: the runs directory, whose run-id-named
            directories count as runs). The recording is encoded in memory, written to a temp
            file in the same directory and renamed into place, so a failure (a full disk)
            leaves no partial file and an existing file untouched.
        warn: receives what the user should know: a log without footer; an explicit ``out``
            that replaces a file ("replacing FILE") or a symbolic link.

    Raises:
        RunError: the run directory or its scenario.toml is missing; a refused output path; the
            output cannot be written (naming the file and the cause).
        LogError: signals.mcap is missing, corrupt, truncated (a finalised run), or does not
            match the scenario.
        ScenarioError: scenario.toml does not validate.
    """
    say = warn or (lambda text: None)
    run_dir = Path(run_dir)
    explicit = out is not None  # replacing the run's own replay.rrd goes without saying
    out = Path(out) if out is not None else run_dir / "replay.rrd"
    log, plant, sc = _load(run_dir, say)
    target = check_output(out, run_dir, runs_root)
    notice = target.notice()

    import rerun as rr  # here, not at module level: the CLI must start fast
    from rerun.error_utils import catch_and_log_exceptions

    rec = rr.RecordingStream(application_id="ftclab", recording_id=uuid.uuid4())
    try:
        # The SDK's own file sink reports a write error only as "File-writer thread shut down
        # prematurely": encode in memory and write the bytes here, where the OSError says why.
        stream = rec.binary_stream()
        # strict: a rerun usage error raises here instead of becoming a logged warning
        # (and a silently incomplete recording).
        with catch_and_log_exceptions(strict=True):
            rec.send_recording_name(run_dir.name)
            robot = _send_run(rr, rec, log, plant, sc)
            rec.send_blueprint(_blueprint(log.controllers, plant, robot), make_active=True, make_default=True)
        data = stream.read(flush=True)
    finally:
        rec.disconnect()
        del rec
    if not data:
        raise RunError("rerun wrote no recording", file=str(out))
    if notice and explicit:
        say(notice)
    target.write(lambda tmp: tmp.write_bytes(data), what=" the recording")
    return out


# ------------------------------------------------------------------------------------------
# Recording content
# ------------------------------------------------------------------------------------------


def _send_run(rr: Any, rec: Any, log: Any, plant: Any, sc: Any) -> tuple[str, str] | None:
    """Send every controller's arm, plots and events; returns the URDF's (robot name, root link), None
    for a planar arm."""
    n = plant.n
    where = str(log.path)
    robot = None
    for index, (label, data) in enumerate(log.controllers.items()):
        t = data[sg.T.name]
        k = t.shape[0]
        if k == 0:
            continue
        ns = np.rint(t * 1e9).astype(np.int64).astype("timedelta64[ns]")
        fa = data.get(sg.FAULTS_ACTIVE.name)
        joints = _fault_joints(sc, log.fault_labels, fa.shape[1], where) if fa is not None else []
        for name, arr in data.items():
            if name in (sg.Q.name, sg.Q_REF.name) and arr.shape[1] != n:
                raise LogError(
                    f"{label}: signal {name!r} has {arr.shape[1]} joints, the plant has {n}", file=where
                )
        if plant.arm is not None:
            robot = _send_arm_3d(rr, rec, label, index, t, ns, data, fa, joints, plant) or robot
        else:
            _send_arm(rr, rec, label, index, t, ns, data, fa, joints, np.asarray(plant.lengths, dtype=np.float64))
        _send_plots(rr, rec, label, ns, data, n)
        if fa is not None and fa.shape[1]:
            _send_events(rr, rec, label, ns, fa, joints, log.fault_labels or [f.display_label() for f in sc.faults])
    return robot


def _send_arm(rr: Any, rec: Any, label: str, index: int, t: np.ndarray, ns: np.ndarray,
              data: dict[str, np.ndarray], fa: np.ndarray | None, joints: list[int],
              lengths: np.ndarray) -> None:
    from ftclab.sim.plants import forward_kinematics_batch

    if sg.Q.name not in data:
        return
    n = lengths.shape[0]
    base = f"/{label}/arm"
    rgb = arm_color(index)
    color = _rgba32((*rgb, 255))

    # Static: the whole tip path.
    pos_all = forward_kinematics_batch(lengths, data[sg.Q.name])
    pos_all[..., 1] *= -1.0  # Rerun 2D: y down
    tip_all = pos_all[:, -1, :]
    rec.log(f"{base}/path", rr.LineStrips2D([tip_all], colors=[(*rgb, 90)], radii=rr.Radius.ui_points(0.75),
                                            draw_order=10.0), static=True)

    idx = _arm_frames(t, fa)
    f = idx.shape[0]
    times = [rr.TimeColumn(TIMELINE, duration=ns[idx])]
    pos = pos_all[idx]  # (f, n + 1, 2)

    rec.send_columns(
        f"{base}/links",
        indexes=times,
        columns=rr.LineStrips2D.columns(strips=pos),
    )
    rec.log(f"{base}/links", rr.LineStrips2D.from_fields(colors=[color], radii=rr.Radius.ui_points(4.0),
                                                         draw_order=30.0), static=True)

    # Joints: joint j (1-based) sits at point j - 1; the last point is the tip.
    colors = np.full((f, n + 1), _rgba32(_JOINT_COLOR), dtype=np.uint32)
    radii = np.full((f, n + 1), rr.Radius.ui_points(5.0), dtype=np.float32)
    radii[:, n] = rr.Radius.ui_points(3.5)
    if fa is not None:
        for col, joint in enumerate(joints):
            on = fa[idx, col]
            colors[on, joint - 1] = _rgba32(_FAULT_COLOR)
            radii[on, joint - 1] = rr.Radius.ui_points(9.0)
    rec.send_columns(
        f"{base}/joints",
        indexes=times,
        columns=rr.Points2D.columns(
            positions=pos.reshape(-1, 2), colors=colors.reshape(-1), radii=radii.reshape(-1)
        ).partition(np.full(f, n + 1)),
    )
    rec.log(f"{base}/joints", rr.Points2D.from_fields(draw_order=40.0), static=True)

    if sg.Q_REF.name in data:
        ghost = forward_kinematics_batch(lengths, data[sg.Q_REF.name][idx])
        ghost[..., 1] *= -1.0
        rec.send_columns(f"{base}/ghost", indexes=times, columns=rr.LineStrips2D.columns(strips=ghost))
        rec.log(f"{base}/ghost", rr.LineStrips2D.from_fields(colors=[_GHOST_COLOR], radii=rr.Radius.ui_points(3.0),
                                                             draw_order=20.0), static=True)

    # Trail: the tip over the last TRAIL_SECONDS, sampled at the arm frames.
    ta = t[idx]
    start = np.searchsorted(ta, ta - TRAIL_SECONDS - 1e-9, side="left")
    _send_trail(rr, rec, f"{base}/trail", times, pos[:, -1, :], start)
    rec.log(f"{base}/trail", rr.LineStrips2D.from_fields(colors=[(*rgb, 200)], radii=rr.Radius.ui_points(1.5),
                                                         draw_order=15.0), static=True)


def _send_trail(rr: Any, rec: Any, path: str, times: list[Any], tip: np.ndarray, start: np.ndarray) -> None:
    """One strip per arm frame i: the tip positions (f, 2) or (f, 3) of frames start[i]..i (built as
    one Arrow list array, not strip by strip)."""
    import pyarrow as pa

    f = tip.shape[0]
    three = tip.shape[1] == 3
    lens = np.arange(f) - start + 1
    offsets = np.zeros(f + 1, dtype=np.int32)
    np.cumsum(lens, out=offsets[1:])
    # flat[o_i + r] = start_i + r
    flat = np.repeat(start - offsets[:-1], lens) + np.arange(offsets[-1])
    batch = rr.components.LineStrip3DBatch if three else rr.components.LineStrip2DBatch
    dtype = batch._ARROW_DATATYPE  # noqa: SLF001 - list<fixed_size_list<f32, 2 or 3>>
    values = pa.FixedSizeListArray.from_arrays(
        pa.array(tip[flat].astype(np.float32).reshape(-1)), type=dtype.value_type
    )
    strips = pa.ListArray.from_arrays(pa.array(offsets), values, type=dtype)
    archetype = rr.LineStrips3D if three else rr.LineStrips2D
    rec.send_columns(path, indexes=times, columns=archetype.columns(strips=strips))


def _fk_3d(plant: Any, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For a trajectory q (k, n) rad: joint origins (k, n, 3) m, end-effector origins (k, 3) m and
    end-effector rotations (k, 3, 3), in the URDF's base frame."""
    k, n = q.shape
    pos = np.empty((k, n, 3))
    ee = np.empty((k, 3))
    rot = np.empty((k, 3, 3))
    off = plant.arm.ee_offset
    for i in range(k):
        Rw, p = plant.frames(q[i])
        pos[i] = p
        ee[i] = p[-1] + Rw[-1] @ off
        rot[i] = Rw[-1] @ plant.arm.axis_turn[-1].T  # the URDF frame of the last link, not the turned one
    return pos, ee, rot


def _send_arm_3d(rr: Any, rec: Any, label: str, index: int, t: np.ndarray, ns: np.ndarray,
                 data: dict[str, np.ndarray], fa: np.ndarray | None, joints: list[int],
                 plant: Any) -> tuple[str, str] | None:
    """A URDF arm: its meshes moved by the simulated joint angles; returns the URDF's (robot name, root link)."""
    import rerun.urdf as rru

    if sg.Q.name not in data:
        return None
    arm = plant.arm
    env = os.environ.get("ROS_PACKAGE_PATH")
    if arm.package_root is not None:  # the shipped arms' package:// paths
        os.environ["ROS_PACKAGE_PATH"] = os.pathsep.join(x for x in (str(arm.package_root), env) if x)
    try:
        tree = rru.UrdfTree.from_file_path(str(arm.urdf), entity_path_prefix=label, frame_prefix=f"{label}/")
        tree.log_urdf_to_recording(rec)
    finally:
        if env is None:
            os.environ.pop("ROS_PACKAGE_PATH", None)
        else:
            os.environ["ROS_PACKAGE_PATH"] = env
    base = f"/{label}/arm"
    root_frame = f"{label}/{tree.root_link().name}"
    idx = _arm_frames(t, fa)
    f = idx.shape[0]
    times = [rr.TimeColumn(TIMELINE, duration=ns[idx])]
    q = data[sg.Q.name]
    for j, name in enumerate(arm.joint_names):
        joint = tree.get_joint_by_name(name)
        # clamp=False: draw what was simulated, also past a limit the run reports.
        rec.send_columns(f"{base}/joints/{name}", indexes=times,
                         columns=joint.compute_transform_columns(q[idx, j].tolist(), clamp=False))
    for leaf in ("path", "trail", "ghost", "target", "fault"):
        rec.log(f"{base}/{leaf}", rr.CoordinateFrame(root_frame), static=True)

    rgb = arm_color(index)
    _pos, ee_all, _rot = _fk_3d(plant, q)
    rec.log(f"{base}/path", rr.LineStrips3D([ee_all], colors=[(*rgb, 120)], radii=rr.Radius.ui_points(1.0)),
            static=True)
    ta = t[idx]
    start = np.searchsorted(ta, ta - TRAIL_SECONDS - 1e-9, side="left")
    _send_trail(rr, rec, f"{base}/trail", times, ee_all[idx], start)
    rec.log(f"{base}/trail", rr.LineStrips3D.from_fields(colors=[(*rgb, 255)], radii=rr.Radius.ui_points(2.5)),
            static=True)

    if sg.Q_REF.name in data:
        gpos, gee, grot = _fk_3d(plant, data[sg.Q_REF.name][idx])
        strips = np.concatenate([np.zeros((f, 1, 3)), gpos, gee[:, None, :]], axis=1)  # base, joints, ee
        rec.send_columns(f"{base}/ghost", indexes=times, columns=rr.LineStrips3D.columns(strips=strips))
        rec.log(f"{base}/ghost", rr.LineStrips3D.from_fields(colors=[_GHOST_COLOR], radii=rr.Radius.ui_points(3.0)),
                static=True)
        L = 0.1  # m: the triad's arms
        vectors = (np.transpose(grot, (0, 2, 1)) * L).reshape(-1, 3)  # columns of R: the frame's x, y, z
        origins = np.repeat(gee, 3, axis=0)
        rec.send_columns(f"{base}/target", indexes=times, columns=rr.Arrows3D.columns(
            origins=origins, vectors=vectors).partition(np.full(f, 3)))
        rec.log(f"{base}/target", rr.Arrows3D.from_fields(
            # x yellow rather than red (red marks faults) or orange (the second controller's colour)
            colors=[(255, 215, 0), (60, 200, 60), (60, 110, 240)], radii=rr.Radius.ui_points(2.0)), static=True)

    if fa is not None and fa.shape[1]:
        jpos, _, _ = _fk_3d(plant, q[idx])
        on = np.zeros((f, plant.n), dtype=bool)
        for col, joint in enumerate(joints):
            on[:, joint - 1] |= fa[idx, col]
        counts = on.sum(axis=1)
        rec.send_columns(f"{base}/fault", indexes=times,
                         columns=rr.Points3D.columns(positions=jpos[on].reshape(-1, 3)).partition(counts))
        # 9 cm: larger than the links' meshes around the joint (Panda ~6 cm), so the marker shows through.
        rec.log(f"{base}/fault", rr.Points3D.from_fields(colors=[_FAULT_COLOR], radii=0.09), static=True)
    return tree.name, tree.root_link().name


def _send_plots(rr: Any, rec: Any, label: str, ns: np.ndarray, data: dict[str, np.ndarray], n: int) -> None:
    times = [rr.TimeColumn(TIMELINE, duration=ns)]
    for signal in PLOT_SIGNALS:
        arr = data.get(signal)
        if arr is None:
            continue
        width = arr.shape[1]
        for j in range(width):
            leaf, name = series_name(signal, j, width, n)
            path = f"/{label}/plots/{signal}/{leaf}"
            color = _PALETTE[j % len(_PALETTE)]
            rec.log(path, rr.SeriesLines(names=name, colors=[color], widths=1.5), static=True)
            rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=arr[:, j]))


def _send_events(rr: Any, rec: Any, label: str, ns: np.ndarray, fa: np.ndarray, joints: list[int],
                 fault_labels: list[str]) -> None:
    k, m = fa.shape
    rows: list[tuple[int, str, str]] = []
    for col in range(m):
        on = fa[:, col]
        edges = np.flatnonzero(np.diff(on.astype(np.int8), prepend=np.int8(0)))
        name = fault_labels[col] if col < len(fault_labels) else f"fault {col + 1}"
        for i in edges.tolist():
            if on[i]:
                rows.append((i, f"fault {name} on joint {joints[col]} active", "WARN"))
            else:
                rows.append((i, f"fault {name} on joint {joints[col]} cleared", "INFO"))
    if not rows:
        return
    rows.sort(key=lambda r: r[0])
    at = np.array([r[0] for r in rows])
    rec.send_columns(
        f"/{label}/events",
        indexes=[rr.TimeColumn(TIMELINE, duration=ns[at])],
        columns=rr.TextLog.columns(text=[r[1] for r in rows], level=[r[2] for r in rows]),
    )


# ------------------------------------------------------------------------------------------
# Blueprint
# ------------------------------------------------------------------------------------------


#: Where the 3D view's camera starts, m in the URDF's base frame (z up): in front, to the side and above,
#: looking at the middle of a typical arm's reach.
EYE_POSITION = (1.1, -0.8, 0.8)
EYE_TARGET = (0.1, 0.0, 0.35)


def _blueprint(controllers: dict[str, dict[str, np.ndarray]], plant: Any, robot: tuple[str, str] | None) -> Any:
    import rerun.blueprint as rrb

    reach = float(np.sum(plant.lengths)) * 1.1
    arms = []
    plots = []
    for label in controllers:
        if plant.arm is not None and robot is not None:
            name, root = robot
            arms.append(rrb.Spatial3DView(
                origin=f"/{label}", name=label,
                contents=[f"/{label}/{name}/visual_geometries/**", f"/{label}/arm/**"],
                spatial_information=rrb.archetypes.SpatialInformation(target_frame=f"{label}/{root}"),
                eye_controls=rrb.archetypes.EyeControls3D(position=EYE_POSITION, look_target=EYE_TARGET,
                                                          eye_up=(0.0, 0.0, 1.0)),
            ))
        else:
            arms.append(
                rrb.Spatial2DView(
                    origin=f"/{label}/arm",
                    name=label,
                    visual_bounds=rrb.VisualBounds2D(x_range=[-reach, reach], y_range=[-reach, reach]),
                )
            )
        data = controllers[label]
        tabs = [
            rrb.TimeSeriesView(
                origin=f"/{label}/plots/{signal}",
                name=f"{label}: {sym}",
                plot_legend=rrb.PlotLegend(corner=rrb.components.Corner2D.RightTop),
            )
            for signal, sym in PLOT_SIGNALS.items()
            if signal in data
        ]
        tabs.append(rrb.TextLogView(origin=f"/{label}/events", name=f"{label}: faults"))
        plots.append(rrb.Tabs(*tabs, active_tab=0))
    return rrb.Blueprint(
        rrb.Vertical(rrb.Horizontal(*arms), rrb.Horizontal(*plots), row_shares=[1.0, 1.0]),
        rrb.BlueprintPanel(state="hidden"),
        rrb.SelectionPanel(state="hidden"),
        rrb.TimePanel(state="collapsed"),
        auto_layout=False,
        auto_views=False,
    )
