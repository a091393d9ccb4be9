"""A run as a Rerun recording, sent in blocks of log rows: by ``ftclab replay`` and while simulating.

One sender (:class:`RunSender`) makes every entity and the blueprint, whether the rows come from a
stored log (:mod:`ftclab.views.replay`: one block per controller) or from the kernel as it advances
(:class:`LiveRun`, the run's chunk callback: a block of the rows landed every :data:`SEND_WALL` s). So a
live recording and the replay of the run it stored hold the same entities with the same values (the
entity tree and the timeline are documented in :mod:`ftclab.views.replay`). Every time-varying entity
goes out with ``send_columns``, one call per entity and block, never point by point.

Live streaming (:func:`connect_target` / :func:`view_target`, then :class:`LiveRun`) only reads the
kernel's log rows: the stored run is the same bit for bit (its digests equal a run's without
streaming). Reachability is checked before anything is simulated (a TCP connect to the URL's host and
port), and while streaming (at most every :data:`PROBE_WALL` s, and at the end): a viewer closed
mid-run ends the stream with one warning, the run goes on and is stored."""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence
from urllib.parse import urlsplit

import numpy as np

from ftclab.errors import FtclabError, LogError
from ftclab.sim import signals as sg

#: The name of the (duration) timeline.
TIMELINE = "sim_time"
#: Arm frames per simulated second.
ARM_RATE = 100.0
#: Length of the end-effector trail, s.
TRAIL_SECONDS = 1.0
#: Plotted signals (log name -> legend symbol, from ftclab.sim.signals), in the order of the plot tabs.
PLOT_SIGNALS: dict[str, str] = {s.name: s.label for s in (sg.E, sg.E_DOT, sg.U, sg.TAU, *sg.STEP_LAW)}

#: Rerun's default viewer port (``rerun`` listens there; ``--view`` spawns or reuses the viewer there).
VIEWER_PORT = 9876
#: Real time between two checks that the viewer still listens, s (a TCP connect costs ~0.1 ms locally).
PROBE_WALL = 0.5
#: Real time between two sends of a live run, s: the rows of the chunks in between go in one block. Each
#: ``send_columns`` costs ~1.5 ms whatever its rows (rerun-sdk 0.41: 100 rows 2.4 ms, 10,000 rows 3.6 ms),
#: and a block is ~20 of them per controller: 4 blocks a second keep the stream within the 1.3x overhead
#: of issue 22 and the view moving (python -m ftclab.dev.livebench).
SEND_WALL = 0.25
#: How long the end of a run waits for the viewer to take what was sent, s.
FLUSH_TIMEOUT = 20.0
#: A TCP connect to the viewer's port that takes longer is "nothing listens", s.
CONNECT_TIMEOUT = 1.0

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


#: Rerun's own log lines that a lost connection prints (the SDK's Rust side, to the terminal): off, unless
#: RUST_LOG says otherwise. The stream says it once, in ftclab's words (:class:`Stream`).
_RUST_LOG = "warn,re_grpc_client=off,re_sdk=off,re_log_encoding=off"


def import_rerun() -> Any:
    """``rerun``, imported with its connection errors silenced (RUST_LOG is read once, at its import)."""
    if "rerun" in sys.modules:
        return sys.modules["rerun"]
    old = os.environ.get("RUST_LOG")
    if old is None:
        os.environ["RUST_LOG"] = _RUST_LOG
    try:
        import rerun
    finally:
        if old is None:  # the viewer ftclab spawns logs as it would
            os.environ.pop("RUST_LOG", None)
    return rerun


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


def _nanos(t: np.ndarray) -> np.ndarray:
    """Log times t (k,) s as the timeline's durations (the MCAP log times, ``round(t * 1e9)`` ns)."""
    return np.rint(t * 1e9).astype(np.int64).astype("timedelta64[ns]")


def arm_frames(t: np.ndarray, fa: np.ndarray | None, i0: int, i1: int) -> np.ndarray:
    """Indices in [i0, i1) of the steps drawn as arm frames: the first step of each 1/ARM_RATE slot and
    every step where a fault switches (each against the step before it, so blocks can be of any size;
    the run's last step is added when it ends, :meth:`RunSender.finish`)."""
    lo = max(i0 - 1, 0)
    if i1 <= i0:
        return np.zeros(0, dtype=np.intp)
    slot = np.floor(t[lo:i1] * ARM_RATE + 1e-6).astype(np.int64)
    keep = np.ones(i1 - lo, dtype=bool)
    keep[1:] = slot[1:] != slot[:-1]
    if fa is not None and fa.shape[1]:
        f = fa[lo:i1]
        keep[1:] |= (f[1:] != f[:-1]).any(axis=1)
    if i0 > 0:
        keep = keep[1:]  # row i0 - 1 only gave the context
    return i0 + np.flatnonzero(keep)


def fault_joints(faults: Sequence[Any], fault_labels: Sequence[str] | None, m: int, where: str) -> list[int]:
    """The faulty joint (1-based) of each of the m faults_active columns."""
    by_label = {f.display_label(): f.joint for f in faults}
    if fault_labels is not None and len(fault_labels) == m and all(x in by_label for x in fault_labels):
        return [by_label[x] for x in fault_labels]
    if len(faults) == m:
        return [f.joint for f in faults]
    raise LogError(f"the log has {m} fault columns but scenario.toml defines {len(faults)} faults", file=where)


# ------------------------------------------------------------------------------------------
# The sender
# ------------------------------------------------------------------------------------------


@dataclass
class _Controller:
    """What the sender keeps of one controller between blocks."""

    index: int
    joints: list[int] | None = None  # the faulty joint of each faults_active column
    rows: int = 0  # log rows sent
    last_frame: int = -1  # the last row drawn as an arm frame
    trail_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the frames of the last TRAIL_SECONDS
    trail_tip: np.ndarray | None = None
    t: np.ndarray | None = None  # the latest views of the rows (for the path and last frame at the end)
    signals: Mapping[str, np.ndarray] = field(default_factory=dict)
    fa: np.ndarray | None = None
    finished: bool = False


class RunSender:
    """Sends one run's controllers to a Rerun recording stream, block after block of log rows.

    Args:
        rec: the ``rerun.RecordingStream``.
        plant: the run's plant (``ftclab.sim.build.build_plant``): its link lengths, or its URDF arm.
        faults: the scenario's fault definitions (for the joint each faults_active column marks).
        fault_labels: the log's fault labels (the faults_active columns), None if it has none.
        where: the log named in errors.

    :meth:`send` takes a controller's rows [i0, i1) (arrays holding at least i1 rows: the rows
    before i0 give the context of the arm frames and fault edges); :meth:`finish` ends it (the
    static end-effector path, the last step's frame).
    """

    def __init__(self, rec: Any, plant: Any, faults: Sequence[Any], fault_labels: Sequence[str] | None,
                 where: str) -> None:
        self.rr = import_rerun()  # here, not at module level: the CLI must start fast
        self.rec = rec
        self.plant = plant
        self.n = int(plant.n)
        self.faults = list(faults)
        self.fault_labels = list(fault_labels) if fault_labels is not None else None
        self.where = where
        self._ctrl: dict[str, _Controller] = {}
        self._trees: dict[str, Any] = {}
        self._scalars = list(self.rr.Scalars.columns(scalars=np.zeros(1)))[0].component_descriptor()

    # ------------------------------------------------------------------ blocks

    def send(self, label: str, t: np.ndarray, signals: Mapping[str, np.ndarray], fa: np.ndarray | None,
             i0: int, i1: int) -> None:
        """Send rows [i0, i1) of controller ``label``: t (>= i1,) s; signals name -> (>= i1, width);
        fa (>= i1, m) bool or None."""
        if fa is not None and not fa.shape[1]:
            fa = None
        c = self._ctrl.get(label)
        if c is None:
            c = self._ctrl[label] = _Controller(index=len(self._ctrl))
            self._begin(label, c, signals, fa)
        c.t, c.signals, c.fa = t, signals, fa
        if i1 <= i0:
            return
        if sg.Q.name in signals:
            idx = arm_frames(t, fa, i0, i1)
            if idx.shape[0]:
                self._frames(label, c, idx)
        ns = _nanos(t[i0:i1])
        self._plots(label, signals, ns, i0, i1)
        if fa is not None:
            self._events(label, c, ns, fa, i0, i1)
        c.rows = i1

    def finish(self, label: str) -> None:
        """End controller ``label``: its last step as an arm frame (if not drawn yet), its whole path."""
        c = self._ctrl.get(label)
        if c is None or c.finished or c.t is None:
            return
        c.finished = True
        q = c.signals.get(sg.Q.name)
        if q is None or c.rows == 0:
            return
        last = c.rows - 1
        if c.last_frame < last:
            self._frames(label, c, np.array([last], dtype=np.intp))
        rr, rec = self.rr, self.rec
        rgb = arm_color(c.index)
        if self.plant.arm is not None:
            _pos, ee, _rot = fk_3d(self.plant, q[: c.rows])
            rec.log(f"/{label}/arm/path", rr.LineStrips3D([ee], colors=[(*rgb, 120)], radii=rr.Radius.ui_points(1.0)),
                    static=True)
        else:
            pos = self._fk_2d(q[: c.rows])
            rec.log(f"/{label}/arm/path", rr.LineStrips2D([pos[:, -1, :]], colors=[(*rgb, 90)],
                                                          radii=rr.Radius.ui_points(0.75), draw_order=10.0),
                    static=True)

    def finish_all(self) -> None:
        for label in self._ctrl:
            self.finish(label)

    # ------------------------------------------------------------------ per controller, once

    def _begin(self, label: str, c: _Controller, signals: Mapping[str, np.ndarray], fa: np.ndarray | None) -> None:
        rr, rec = self.rr, self.rec
        for name in (sg.Q.name, sg.Q_REF.name):
            arr = signals.get(name)
            if arr is not None and arr.shape[1] != self.n:
                raise LogError(f"{label}: signal {name!r} has {arr.shape[1]} joints, the plant has {self.n}",
                               file=self.where)
        c.joints = fault_joints(self.faults, self.fault_labels, fa.shape[1], self.where) if fa is not None else []
        rgb = arm_color(c.index)
        base = f"/{label}/arm"
        if sg.Q.name in signals:
            if self.plant.arm is not None:
                with _package_path(self.plant.arm):  # the meshes are read as the tree is logged
                    self.tree(label).log_urdf_to_recording(rec)
                root_frame = f"{label}/{self.tree(label).root_link().name}"
                for leaf in ("path", "trail", "ghost", "target", "fault"):
                    rec.log(f"{base}/{leaf}", rr.CoordinateFrame(root_frame), static=True)
                rec.log(f"{base}/trail", rr.LineStrips3D.from_fields(colors=[(*rgb, 255)],
                                                                     radii=rr.Radius.ui_points(2.5)), static=True)
                if sg.Q_REF.name in signals:
                    rec.log(f"{base}/ghost", rr.LineStrips3D.from_fields(colors=[_GHOST_COLOR],
                                                                         radii=rr.Radius.ui_points(3.0)), static=True)
                    rec.log(f"{base}/target", rr.Arrows3D.from_fields(
                        # x yellow rather than red (red marks faults) or orange (the second controller's colour)
                        colors=[(255, 215, 0), (60, 200, 60), (60, 110, 240)], radii=rr.Radius.ui_points(2.0)),
                        static=True)
                if fa is not None:
                    # 9 cm: larger than the links' meshes around the joint (Panda ~6 cm), so the marker shows through.
                    rec.log(f"{base}/fault", rr.Points3D.from_fields(colors=[_FAULT_COLOR], radii=0.09), static=True)
            else:
                rec.log(f"{base}/links", rr.LineStrips2D.from_fields(
                    colors=[_rgba32((*rgb, 255))], radii=rr.Radius.ui_points(4.0), draw_order=30.0), static=True)
                rec.log(f"{base}/joints", rr.Points2D.from_fields(draw_order=40.0), static=True)
                if sg.Q_REF.name in signals:
                    rec.log(f"{base}/ghost", rr.LineStrips2D.from_fields(
                        colors=[_GHOST_COLOR], radii=rr.Radius.ui_points(3.0), draw_order=20.0), static=True)
                rec.log(f"{base}/trail", rr.LineStrips2D.from_fields(
                    colors=[(*rgb, 200)], radii=rr.Radius.ui_points(1.5), draw_order=15.0), static=True)
        for signal in PLOT_SIGNALS:
            arr = signals.get(signal)
            if arr is None:
                continue
            width = arr.shape[1]
            for j in range(width):
                leaf, name = series_name(signal, j, width, self.n)
                rec.log(f"/{label}/plots/{signal}/{leaf}",
                        rr.SeriesLines(names=name, colors=[_PALETTE[j % len(_PALETTE)]], widths=1.5), static=True)

    def tree(self, label: str) -> Any:
        """The URDF arm's ``rerun.urdf.UrdfTree`` under ``/<label>`` (frames ``<label>/<link>``)."""
        tree = self._trees.get(label)
        if tree is None:
            import rerun.urdf as rru

            with _package_path(self.plant.arm):
                tree = rru.UrdfTree.from_file_path(str(self.plant.arm.urdf), entity_path_prefix=label,
                                                   frame_prefix=f"{label}/")
            self._trees[label] = tree
        return tree

    # ------------------------------------------------------------------ per block

    def _fk_2d(self, q: np.ndarray) -> np.ndarray:
        """Joint and tip positions (k, n + 1, 2) m of q (k, n), y negated (Rerun's 2D view has y down)."""
        from ftclab.sim.plants import forward_kinematics_batch

        pos = forward_kinematics_batch(np.asarray(self.plant.lengths, dtype=np.float64), q)
        pos[..., 1] *= -1.0
        return pos

    def _frames(self, label: str, c: _Controller, idx: np.ndarray) -> None:
        """The arm at the steps idx (f,) (ascending, after c.last_frame)."""
        rr, rec = self.rr, self.rec
        t, data, fa = c.t, c.signals, c.fa
        assert t is not None
        base = f"/{label}/arm"
        times = [rr.TimeColumn(TIMELINE, duration=_nanos(t[idx]))]
        f = idx.shape[0]
        q = data[sg.Q.name][idx]
        if self.plant.arm is not None:
            for j, name in enumerate(self.plant.arm.joint_names):
                joint = self.tree(label).get_joint_by_name(name)
                # clamp=False: draw what was simulated, also past a limit the run reports.
                rec.send_columns(f"{base}/joints/{name}", indexes=times,
                                 columns=joint.compute_transform_columns(q[:, j].tolist(), clamp=False))
            jpos, tip, _rot = fk_3d(self.plant, q)
        else:
            pos = self._fk_2d(q)  # (f, n + 1, 2)
            tip = pos[:, -1, :]
            rec.send_columns(f"{base}/links", indexes=times,
                             columns=rr.LineStrips2D.columns(strips=_strips(rr, pos)))
            # Joints: joint j (1-based) sits at point j - 1; the last point is the tip.
            n = self.n
            colors = np.full((f, n + 1), _rgba32(_JOINT_COLOR), dtype=np.uint32)
            radii = np.full((f, n + 1), rr.Radius.ui_points(5.0), dtype=np.float32)
            radii[:, n] = rr.Radius.ui_points(3.5)
            if fa is not None:
                for col, joint in enumerate(c.joints or []):
                    on = fa[idx, col]
                    colors[on, joint - 1] = _rgba32(_FAULT_COLOR)
                    radii[on, joint - 1] = rr.Radius.ui_points(9.0)
            rec.send_columns(f"{base}/joints", indexes=times, columns=rr.Points2D.columns(
                positions=pos.reshape(-1, 2), colors=colors.reshape(-1), radii=radii.reshape(-1)
            ).partition(np.full(f, n + 1)))

        if sg.Q_REF.name in data:
            qr = data[sg.Q_REF.name][idx]
            if self.plant.arm is not None:
                gpos, gee, grot = fk_3d(self.plant, qr)
                strips = np.concatenate([np.zeros((f, 1, 3)), gpos, gee[:, None, :]], axis=1)  # base, joints, ee
                rec.send_columns(f"{base}/ghost", indexes=times,
                                 columns=rr.LineStrips3D.columns(strips=_strips(rr, strips)))
                L = 0.1  # m: the triad's arms
                vectors = (np.transpose(grot, (0, 2, 1)) * L).reshape(-1, 3)  # columns of R: the frame's x, y, z
                rec.send_columns(f"{base}/target", indexes=times, columns=rr.Arrows3D.columns(
                    origins=np.repeat(gee, 3, axis=0), vectors=vectors).partition(np.full(f, 3)))
            else:
                rec.send_columns(f"{base}/ghost", indexes=times,
                                 columns=rr.LineStrips2D.columns(strips=_strips(rr, self._fk_2d(qr))))

        if self.plant.arm is not None and fa is not None:
            on = np.zeros((f, self.n), dtype=bool)
            for col, joint in enumerate(c.joints or []):
                on[:, joint - 1] |= fa[idx, col]
            rec.send_columns(f"{base}/fault", indexes=times, columns=rr.Points3D.columns(
                positions=jpos[on].reshape(-1, 3)).partition(on.sum(axis=1)))

        # Trail: the tip over the last TRAIL_SECONDS, sampled at the arm frames (those of earlier blocks kept).
        ta = t[idx]
        all_t = np.concatenate([c.trail_t, ta])
        all_tip = tip if c.trail_tip is None else np.concatenate([c.trail_tip, tip])
        first = c.trail_t.shape[0]
        start = np.searchsorted(all_t, ta - TRAIL_SECONDS - 1e-9, side="left")
        send_trail(rr, rec, f"{base}/trail", times, all_tip, start, first)
        keep = int(np.searchsorted(all_t, all_t[-1] - TRAIL_SECONDS - 1e-9, side="left"))
        c.trail_t, c.trail_tip = all_t[keep:], all_tip[keep:]
        c.last_frame = int(idx[-1])

    def _plots(self, label: str, data: Mapping[str, np.ndarray], ns: np.ndarray, i0: int, i1: int) -> None:
        rr, rec = self.rr, self.rec
        times = [rr.TimeColumn(TIMELINE, duration=ns)]
        for signal in PLOT_SIGNALS:
            arr = data.get(signal)
            if arr is None:
                continue
            width = arr.shape[1]
            for j in range(width):
                leaf, _ = series_name(signal, j, width, self.n)
                # the column built from its component batch: Scalars.columns costs ~0.9 ms a call, this ~0.15
                column = rr.ComponentColumn(self._scalars, rr.components.ScalarBatch(arr[i0:i1, j]))
                rec.send_columns(f"/{label}/plots/{signal}/{leaf}", indexes=times, columns=[column])

    def _events(self, label: str, c: _Controller, ns: np.ndarray, fa: np.ndarray, i0: int, i1: int) -> None:
        """Fault onsets (WARN) and clears (INFO) among rows [i0, i1), each against the row before it."""
        rr = self.rr
        names = self.fault_labels or [f.display_label() for f in self.faults]
        before = fa[i0 - 1] if i0 > 0 else np.zeros(fa.shape[1], dtype=bool)
        block = np.vstack([before[None, :], fa[i0:i1]]).astype(np.int8)
        rows: list[tuple[int, str, str]] = []
        for col, joint in enumerate(c.joints or []):
            name = names[col] if col < len(names) else f"fault {col + 1}"
            for i in np.flatnonzero(np.diff(block[:, col])).tolist():
                if block[i + 1, col]:
                    rows.append((i, f"fault {name} on joint {joint} active", "WARN"))
                else:
                    rows.append((i, f"fault {name} on joint {joint} cleared", "INFO"))
        if not rows:
            return
        rows.sort(key=lambda r: r[0])
        at = np.array([r[0] for r in rows])
        self.rec.send_columns(f"/{label}/events", indexes=[rr.TimeColumn(TIMELINE, duration=ns[at])],
                              columns=rr.TextLog.columns(text=[r[1] for r in rows], level=[r[2] for r in rows]))

    # ------------------------------------------------------------------ blueprint

    def send_blueprint(self, controllers: Mapping[str, Iterable[str]]) -> None:
        """The layout (active and default): controllers label -> the names of the signals it logs."""
        robot = None
        if self.plant.arm is not None and controllers:
            tree = self.tree(next(iter(controllers)))
            robot = (tree.name, tree.root_link().name)
        self.rec.send_blueprint(blueprint({k: set(v) for k, v in controllers.items()}, self.plant, robot),
                                make_active=True, make_default=True)


@contextlib.contextmanager
def _package_path(arm: Any) -> Iterator[None]:
    """ROS_PACKAGE_PATH led by the shipped arms' package root (their ``package://`` paths), restored after."""
    env = os.environ.get("ROS_PACKAGE_PATH")
    if arm.package_root is not None:
        os.environ["ROS_PACKAGE_PATH"] = os.pathsep.join(x for x in (str(arm.package_root), env) if x)
    try:
        yield
    finally:
        if env is None:
            os.environ.pop("ROS_PACKAGE_PATH", None)
        else:
            os.environ["ROS_PACKAGE_PATH"] = env


def _strips(rr: Any, points: np.ndarray) -> Any:
    """Strips (f, p, 2) or (f, p, 3) m, one per row, as Rerun's LineStrip2D/3D Arrow array: the values
    LineStrips2D/3D(strips=points) make (float32), built at once rather than strip by strip in Python
    (rerun-sdk 0.41's way: ~0.25 ms per 100 strips, held under the GIL that the kernel's thread waits for)."""
    import pyarrow as pa

    f, p, d = points.shape
    batch = rr.components.LineStrip3DBatch if d == 3 else rr.components.LineStrip2DBatch
    dtype = batch._ARROW_DATATYPE  # noqa: SLF001 - list<fixed_size_list<f32, 2 or 3>>
    flat = np.ascontiguousarray(points, dtype=np.float32).reshape(-1)
    values = pa.FixedSizeListArray.from_arrays(pa.array(flat), type=dtype.value_type)
    return pa.ListArray.from_arrays(pa.array(np.arange(f + 1, dtype=np.int32) * p), values, type=dtype)


def send_trail(rr: Any, rec: Any, path: str, times: list[Any], tip: np.ndarray, start: np.ndarray,
               first: int = 0) -> None:
    """One strip per arm frame i = first .. f - 1 of tip (f, 2) or (f, 3): the tips of frames
    start[i - first] .. i (built as one Arrow list array, not strip by strip)."""
    import pyarrow as pa

    three = tip.shape[1] == 3
    lens = np.arange(first, tip.shape[0]) - start + 1
    offsets = np.zeros(lens.shape[0] + 1, dtype=np.int32)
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


def fk_3d(plant: Any, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


#: Where the 3D view's camera starts, m in the URDF's base frame (z up): in front, to the side and above,
#: looking at the middle of a typical arm's reach.
EYE_POSITION = (1.1, -0.8, 0.8)
EYE_TARGET = (0.1, 0.0, 0.35)


def blueprint(controllers: Mapping[str, Iterable[str]], plant: Any, robot: tuple[str, str] | None) -> Any:
    """One column per controller (label -> its signals' names): its arm on top, below it tabs of its plots
    and its fault events."""
    import rerun.blueprint as rrb

    reach = float(np.sum(plant.lengths)) * 1.1
    arms = []
    plots = []
    for label, data in controllers.items():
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
            arms.append(rrb.Spatial2DView(
                origin=f"/{label}/arm", name=label,
                visual_bounds=rrb.VisualBounds2D(x_range=[-reach, reach], y_range=[-reach, reach]),
            ))
        names = set(data)
        tabs = [
            rrb.TimeSeriesView(origin=f"/{label}/plots/{signal}", name=f"{label}: {sym}",
                               plot_legend=rrb.PlotLegend(corner=rrb.components.Corner2D.RightTop))
            for signal, sym in PLOT_SIGNALS.items()
            if signal in names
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


# ------------------------------------------------------------------------------------------
# Where a live recording goes: a viewer or receiver already running, or a viewer spawned
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """A live recording's destination: Rerun's gRPC URL, and whether ftclab spawned (or reused) the viewer."""

    url: str
    host: str
    port: int
    spawned: bool = False
    executable: str | None = None  # the viewer spawned

    @property
    def option(self) -> str:
        return "--view" if self.spawned else f"--connect {self.url}"


def parse_url(url: str) -> tuple[str, int]:
    """(host, port) of Rerun's gRPC URL ``rerun+http://HOST:PORT/proxy`` (also ``rerun://``,
    ``rerun+https://``); FtclabError otherwise."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:
        parts, port = None, None
    if parts is None or parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise FtclabError(f"--connect {url}: expected Rerun's gRPC URL, e.g. rerun+http://127.0.0.1:9876/proxy")
    if port is None:
        port = 443 if parts.scheme == "rerun+https" else VIEWER_PORT
    return parts.hostname, port


def listening(host: str, port: int, timeout: float = CONNECT_TIMEOUT) -> bool:
    """Whether something accepts a TCP connection at host:port within ``timeout`` s."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def connect_target(url: str) -> Target:
    """Check that a viewer or receiver listens at ``url`` (before anything is simulated).

    Raises FtclabError (one line naming the URL) when nothing listens there."""
    host, port = parse_url(url)
    if not listening(host, port):
        raise FtclabError(f"--connect {url}: nothing listens at {host}:{port} (start a viewer: rerun; or a "
                          f"receiver: rerun --port {port} --save FILE.rrd)")
    return Target(url, host, port)


def viewer_executable() -> str | None:
    """The ``rerun`` executable: beside this Python's (the venv's bin), else on PATH."""
    exe = "rerun.exe" if sys.platform == "win32" else "rerun"
    beside = Path(sys.executable).parent / exe
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    return shutil.which("rerun")


def view_target(port: int | None = None) -> Target:
    """The viewer ``--view`` spawns (or the one already listening on ``port``, default
    :data:`VIEWER_PORT`, which it reuses).

    Raises FtclabError (one line) when none can be spawned: no display, no ``rerun`` executable."""
    port = port or VIEWER_PORT
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    if listening("127.0.0.1", port, timeout=0.2):  # a viewer runs already: rr.spawn connects to it
        return Target(url, "127.0.0.1", port, spawned=True)
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise FtclabError("--view: no display to open the Rerun viewer on ($DISPLAY and $WAYLAND_DISPLAY are "
                          "unset); stream to a viewer elsewhere with --connect URL, or write a file with ftclab replay")
    exe = viewer_executable()
    if exe is None:
        raise FtclabError("--view: the Rerun viewer (the rerun executable) is neither beside this Python nor "
                          "on PATH: pip install rerun-sdk, or --connect URL to a viewer running elsewhere")
    return Target(url, "127.0.0.1", port, spawned=True, executable=exe)


def live_target(view: bool, connect: str | None) -> Target:
    """The target of ``--view`` or ``--connect URL`` (not both), checked: FtclabError (one line) if unusable."""
    if view and connect is not None:
        raise FtclabError(f"--view and --connect {connect}: choose one (--view spawns a viewer, --connect uses one)")
    return view_target() if view else connect_target(str(connect))


def open_recording(target: Target, name: str, recording_id: str | None = None) -> Any:
    """A ``rerun.RecordingStream`` (application ``ftclab``) streaming to ``target``, named ``name``."""
    rr = import_rerun()

    rec = rr.RecordingStream(application_id="ftclab", recording_id=recording_id or str(uuid.uuid4()))
    if target.spawned and target.executable is not None:
        rr.spawn(port=target.port, executable_path=target.executable, recording=rec, hide_welcome_screen=True)
    else:
        rec.connect_grpc(target.url)
    rec.send_recording_name(name)
    return rec


class Stream:
    """A live recording's connection: notices once when the viewer went away, then sends nothing more."""

    def __init__(self, target: Target, rec: Any, warn: Callable[[str], None]) -> None:
        self.target = target
        self.rec = rec
        self.warn = warn
        self.lost = False
        self._seen = not target.spawned  # a spawned viewer may not listen yet: only a viewer seen can be lost
        self._probed = time.perf_counter()

    def alive(self, now: bool = False) -> bool:
        """False once the viewer stopped listening (checked at most every PROBE_WALL s, or ``now``)."""
        if self.lost:
            return False
        t = time.perf_counter()
        if not now and t - self._probed < PROBE_WALL:
            return True
        self._probed = t
        if listening(self.target.host, self.target.port, timeout=0.2):
            self._seen = True
        elif self._seen:
            self._lose()
        return not self.lost

    def _lose(self) -> None:
        self.lost = True
        self.warn(f"the Rerun viewer at {self.target.url} went away: not streaming any more; the run goes on "
                  "and is stored (ftclab replay RUN shows it whole)")
        with _quiet():
            self.rec.disconnect()

    def close(self) -> None:
        """Wait (at most FLUSH_TIMEOUT s) until the viewer has what was sent, then disconnect."""
        if not self.alive(now=True):
            return
        try:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT)
        except Exception:  # noqa: BLE001 - "gRPC connection severed": the viewer went away meanwhile
            self._lose()
            return
        with _quiet():
            self.rec.disconnect()


class _quiet:
    """Swallow what a closing connection raises: the run, not the stream, is what must survive."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> bool:
        return exc[0] is not None and issubclass(exc[0], Exception)  # type: ignore[arg-type]


class LiveRun:
    """A run streamed while it simulates: pass :meth:`on_chunk` as :func:`ftclab.store.runner.execute`'s
    ``on_logged``.

    The rows are sent by a thread of their own, so that encoding them for Rerun overlaps the kernel (which
    runs without the GIL): ``on_chunk`` only queues views of the rows that landed (rows the kernel never
    writes again), the thread sends what has queued up, one block per controller, then waits at least
    :data:`SEND_WALL` s before the next (the run's end cuts that wait short: it ends once the last rows
    are sent, not a pause later).

    Args:
        target: from :func:`connect_target` or :func:`view_target` (checked before the run starts).
        plan: the run's :class:`ftclab.store.runner.Plan` (its scenario gives the plant and the faults).
        warn: one-line warnings (the viewer went away, the stream failed).
    """

    def __init__(self, target: Target, plan: Any, warn: Callable[[str], None]) -> None:
        import queue
        import threading

        from ftclab.sim.build import build_plant

        self.plan = plan
        self.rec = open_recording(target, plan.scenario.name)
        self.stream = Stream(target, self.rec, warn)
        self.sender = RunSender(self.rec, build_plant(plan.scenario), plan.scenario.faults, None, plan.path)
        self._queue: "queue.SimpleQueue[tuple | None]" = queue.SimpleQueue()
        self._sent: dict[str, int] = {}  # label -> the rows sent
        self._blueprint = False
        self._current: str | None = None  # the controller streaming
        self.send_cpu = 0.0  # CPU time the sending thread spent, s (python -m ftclab.dev.livebench)
        # set at the run's end: the thread stops waiting out SEND_WALL (the run's end waited for it: ~0.1 s)
        self._over = threading.Event()
        self._thread = threading.Thread(target=self._send_loop, name="ftclab-live", daemon=True)
        self._thread.start()

    def named(self, run_id: str) -> None:
        """Name the recording after the run (its id is known once the run directory is reserved)."""
        self._queue.put(("name", run_id))

    def on_chunk(self, spec: Any, result: Any, i0: int, i1: int) -> None:
        """The run's chunk callback: rows [i0, i1) of ``spec``'s controller landed (read, never written)."""
        if not self.stream.lost:
            # the engine replaces result's arrays at each call: queue the ones of this call
            self._queue.put(("rows", spec, result.t, result.signals, result.faults_active, i1))

    def close(self) -> None:
        """The run is over: send what is left, wait for the viewer to take it (never raises)."""
        self._queue.put(None)
        self._over.set()
        self._thread.join()
        self.stream.close()

    def _send_loop(self) -> None:
        import queue

        done = False
        while not done:
            items = [self._queue.get()]
            while True:
                try:
                    items.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            done = items[-1] is None
            t = time.perf_counter()
            if self.stream.lost:
                continue
            cpu = time.thread_time()
            try:
                self._send(items)
            except Exception as err:  # noqa: BLE001 - the run, not the view, is what must survive
                self._fail(err)
            self.send_cpu += time.thread_time() - cpu
            if not done:
                self._over.wait(max(0.0, SEND_WALL - (time.perf_counter() - t)))

    def _send(self, items: list[tuple | None]) -> None:
        latest: dict[str, tuple] = {}  # label -> its last rows queued, in the order they started
        for item in items:
            if item is None:
                continue
            if item[0] == "name":
                if self.stream.alive():
                    self.rec.send_recording_name(item[1])
                continue
            spec = item[1]
            if not self._blueprint:
                self._blueprint = True
                self.sender.fault_labels = list(spec.fault_labels)
                if self.stream.alive():
                    # every run logs the kernel's rows, then the law's own signals
                    self.sender.send_blueprint({c.label: (*sg.KERNEL_ROWS, *c.spec.signal_names)
                                                for c in self.plan.controllers})
            if self._current is not None and spec.label != self._current:
                # a new controller started: the one before it is over
                self._rows(latest.pop(self._current, None) or ("rows", None, None, None, None, 0), final=True,
                           label=self._current)
            self._current = spec.label
            latest[spec.label] = item
        for item in latest.values():
            self._rows(item, final=items[-1] is None)
        if items[-1] is None and self.stream.alive():  # the run is over: also a controller whose rows all went before
            self.sender.finish_all()

    def _rows(self, item: tuple, final: bool, label: str | None = None) -> None:
        """Send the rows of ``item`` not sent yet (none: ``item``'s spec is None); ``final``: end its controller."""
        _, spec, t, signals, fa, i1 = item
        label = label or spec.label
        if not self.stream.alive():
            return
        i0 = self._sent.get(label, 0)
        if spec is not None and i1 > i0:
            self.sender.send(label, t, signals, fa, i0, i1)
            self._sent[label] = i1
        if final:
            self.sender.finish(label)

    def _fail(self, err: Exception) -> None:
        self.stream.lost = True
        self.stream.warn(f"streaming to {self.stream.target.url} failed ({type(err).__name__}: {err}): not "
                         "streaming any more; the run goes on and is stored")
        with _quiet():
            self.rec.disconnect()

