"""A stored run as an MCAP file for Foxglove and Lichtblick: the arm moving in the 3D panel, every signal plottable.

``ftclab export RUN --format foxglove -o arm.mcap`` (:func:`export_foxglove`) reads the run with the
one run reader (:class:`ftclab.store.reader.Run`: its ``signals.mcap`` and ``scenario.toml``) and
writes, with the official Foxglove protobuf schemas (PyPI ``foxglove-schemas-protobuf``, the extra
``foxglove``), embedded as ``FileDescriptorSet``\\ s like every protobuf MCAP:

``/tf`` (``foxglove.FrameTransforms``), one message at each logged time t, every transform stamped t
    (the 3D panel places a frame by its transform's own timestamp). Frames, metres, z up::

        world ─ <c>/base ─ <c>/link1 ─ … ─ <c>/link<n> ─ <c>/tip        per controller c
                       └─ reference/<c>/link1 ─ … ─ reference/<c>/tip   the reference arm FK(q_ref)

    ``<c>/link<j>`` (a planar arm) or ``<c>/<urdf link>`` (a URDF arm: the child link of each moving
    joint) is the frame of the link that joint j moves, at the joint; ``<c>/tip`` the end effector
    (a planar arm: the end of the last link; a URDF arm: its end-effector frame's origin,
    ``arm.ee_frame``, in the last link's orientation). Every pose comes from the plant model the
    run used (:func:`ftclab.sim.plants.forward_kinematics_batch`, :meth:`PlantModel.frames`), at the
    logged q. A planar arm's plane is the world's x-z plane (its y, against gravity, is the world's
    z: up); controllers stand side by side (along x for a planar arm, y for a URDF arm), 2.4 reaches
    apart, in log order, so that each is seen; each reference arm shares its controller's base.
``/arm`` (``foxglove.SceneUpdate``), once at t = 0, frame-locked, without lifetime: the geometry. One
    entity per link of each controller, id ``<c>/<link>``, in the frame of that link (an entity has
    one frame, and the links move apart), in the controller's colour (:func:`ftclab.views.replay.arm_color`),
    its metadata ``controller = c``; the reference arm's, ``reference/<c>/<link>``, a translucent grey
    ghost. A planar arm: a cylinder along each link, a sphere at each joint and at the tip, a cube
    at the base. A URDF arm: each link's collision geometry from the URDF (meshes embedded with their
    media type, and its boxes, cylinders and spheres), its visual geometry where it has none; links
    fixed to a moving one (a hand, locked fingers) are drawn in that one's frame. Collision meshes
    because they are small: the Panda's visual Collada meshes are 10 MB, embedded again per arm.
``/<c>/step``: every logged signal of controller c, the run's own message (``ftclab.Step``, or
    ``ftclab.Step_<h>`` with its extra signals; docs/mcap.md), so the Plot panel plots
    ``/inftsmc/step.e[0]`` (joint 1's error), ``.u[1]``, ``.lambda_hat[0]``, ``.faults_active[0]``.
``/events`` (``foxglove.Log``): each fault's onset (WARN) and clearing (INFO), for the Log panel.

Log time = publish time = the simulated time ``round(t * 1e9)`` ns, as in ``signals.mcap``; messages
in time order. ``/tf`` and the signals are encoded by numpy in the protobuf wire format of their
schemas (one byte layout per group of messages, as mcaplog encodes ``ftclab.Step``): built from the
official classes, the 2 × 10⁵ FrameTransform objects of the fault run took 5 of the export's 9 s. The metadata records of the run's log (``scenario``, ``ftclab``) are copied.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ftclab.errors import FtclabError, LogError, RunError
from ftclab.sim import signals as sg
from ftclab.store.mcaplog import varint
from ftclab.store.output import Output
from ftclab.store.reader import Run

__all__ = ["FOXGLOVE_HINT", "foxglove_available", "ArmChain", "arm_chain", "export_foxglove", "FoxgloveExport",
           "TF_TOPIC", "SCENE_TOPIC", "EVENTS_TOPIC", "WORLD", "REFERENCE", "quaternions"]

FOXGLOVE_HINT = "pip install 'ftclab[foxglove]'"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/arm"
EVENTS_TOPIC = "/events"
WORLD = "world"
REFERENCE = "reference"
#: Controllers' bases apart, in reaches: the arms (one reach each way) and a gap of 0.4 reach.
SPACING = 2.4
_GHOST = (0.6, 0.6, 0.6, 0.3)  # grey, translucent: the reference arm (replay's ghost is grey too)


def foxglove_available() -> bool:
    """Whether the official Foxglove protobuf schemas (``foxglove_schemas_protobuf``) are installed."""
    try:
        import foxglove_schemas_protobuf  # noqa: F401
    except ImportError:
        return False
    return True


# ------------------------------------------------------------------------------------------
# Kinematics: the frames of an arm, from the plant model
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmChain:
    """The link frames of an arm as the plant model places them.

    names: each frame's name (links, then ``tip`` last); parents: the index of each frame's parent
    in ``names``, -1 for the arm's base; joints: the joint (0-based) that moves each link frame
    (-1 for the tip); geometry: per frame name, the URDF shapes drawn in it (empty for a planar arm).
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    joints: tuple[int, ...]
    planar_lengths: np.ndarray | None = None
    geometry: dict[str, list["Shape"]] = field(default_factory=dict)


@dataclass(frozen=True)
class Shape:
    """One URDF geometry element: ``kind`` box | cylinder | sphere | mesh; ``pose`` (4, 4) in the frame
    it is drawn in; ``size`` (3,) m (box: edges; cylinder: 2r, 2r, length; sphere: 2r) or the mesh's
    scale; ``mesh``: its file (None when not found)."""

    kind: str
    pose: np.ndarray
    size: tuple[float, float, float]
    mesh: Path | None = None


def arm_chain(plant: Any, *, warn: Callable[[str], None] | None = None) -> ArmChain:
    """The frames (and, for a URDF arm, the shapes) of a built plant (:func:`ftclab.sim.build.build_plant`)."""
    if plant.arm is None:
        n = plant.n
        return ArmChain(names=(*(f"link{j + 1}" for j in range(n)), "tip"), parents=tuple(range(-1, n)),
                        joints=(*range(n), -1), planar_lengths=np.asarray(plant.lengths, dtype=np.float64))
    return _urdf_chain(plant, warn or (lambda text: None))


def link_poses(plant: Any, chain: ArmChain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (k, F, 3, 3) and origins (k, F, 3) m of the chain's F frames in the arm's base frame,
    at the joint angles q (k, n) rad: the plant model's forward kinematics."""
    q = np.asarray(q, dtype=np.float64)
    k, n = q.shape
    F = len(chain.names)
    R = np.empty((k, F, 3, 3))
    p = np.zeros((k, F, 3))
    if plant.arm is None:
        from ftclab.sim.plants import forward_kinematics_batch

        pos = forward_kinematics_batch(plant.lengths, q)  # (k, n + 1, 2): base, joints 2..n, tip
        th = np.cumsum(q, axis=1)
        th = np.concatenate([th, th[:, -1:]], axis=1)  # the tip: the last link's orientation
        c, s = np.cos(th), np.sin(th)
        R[:] = 0.0
        R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
        p[..., :2] = pos
        return R, p
    arm = plant.arm
    turn_t = np.transpose(arm.axis_turn, (0, 2, 1))
    for i in range(k):
        Rw, pos = plant.frames(q[i])
        Ru = Rw @ turn_t  # the URDF frames of the child links (the kernel's are turned: axis +z)
        for f, j in enumerate(chain.joints):
            if j >= 0:
                R[i, f], p[i, f] = Ru[j], pos[j]
        R[i, -1] = Ru[-1]
        p[i, -1] = pos[-1] + Rw[-1] @ arm.ee_offset
    return R, p


def relative(R: np.ndarray, p: np.ndarray, parents: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's pose in its parent's (a parent -1: the base, whose pose is the identity):
    rotations (k, F, 3, 3) and translations (k, F, 3)."""
    Rp = np.empty_like(R)
    pp = np.empty_like(p)
    for f, par in enumerate(parents):
        if par < 0:
            Rp[:, f], pp[:, f] = np.eye(3), 0.0
        else:
            Rp[:, f], pp[:, f] = R[:, par], p[:, par]
    Rrel = np.einsum("kfji,kfjl->kfil", Rp, R)
    trel = np.einsum("kfji,kfj->kfi", Rp, p - pp)
    return Rrel, trel


def quaternions(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) as (x, y, z, w), w ≥ 0, of rotation matrices (..., 3, 3)
    (Shepperd's method: from the largest of w², x², y², z², so no division by a small number)."""
    m = R
    t = np.stack([1 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                  1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], 1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]],
                 axis=-1)
    best = np.argmax(t, axis=-1)
    out = np.empty(R.shape[:-2] + (4,))
    r = np.sqrt(np.maximum(np.take_along_axis(t, best[..., None], -1)[..., 0], 1e-300))
    h = 0.5 / r
    # the off-diagonal formulas, by the chosen pivot (w, x, y or z)
    x = np.choose(best, [(m[..., 2, 1] - m[..., 1, 2]) * h, 0.5 * r, (m[..., 0, 1] + m[..., 1, 0]) * h,
                         (m[..., 0, 2] + m[..., 2, 0]) * h])
    y = np.choose(best, [(m[..., 0, 2] - m[..., 2, 0]) * h, (m[..., 0, 1] + m[..., 1, 0]) * h, 0.5 * r,
                         (m[..., 1, 2] + m[..., 2, 1]) * h])
    z = np.choose(best, [(m[..., 1, 0] - m[..., 0, 1]) * h, (m[..., 0, 2] + m[..., 2, 0]) * h,
                         (m[..., 1, 2] + m[..., 2, 1]) * h, 0.5 * r])
    w = np.choose(best, [0.5 * r, (m[..., 2, 1] - m[..., 1, 2]) * h, (m[..., 0, 2] - m[..., 2, 0]) * h,
                         (m[..., 1, 0] - m[..., 0, 1]) * h])
    out[..., 0], out[..., 1], out[..., 2], out[..., 3] = x, y, z, w
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    out *= np.where(out[..., 3:] < 0, -1.0, 1.0)
    return out


# ------------------------------------------------------------------------------------------
# URDF: link names and shapes
# ------------------------------------------------------------------------------------------


def _floats(text: str | None, default: tuple[float, ...]) -> tuple[float, ...]:
    if not text:
        return default
    vals = tuple(float(x) for x in text.split())
    return vals if len(vals) == len(default) else default


def _origin(el: ET.Element | None) -> np.ndarray:
    """The 4×4 pose of a URDF <origin xyz rpy> (fixed axes: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    T = np.eye(4)
    if el is None:
        return T
    x, y, z = _floats(el.get("xyz"), (0.0, 0.0, 0.0))
    r, pch, yw = _floats(el.get("rpy"), (0.0, 0.0, 0.0))
    T[:3, :3] = _rot_z(yw) @ _rot_y(pch) @ _rot_x(r)
    T[:3, 3] = (x, y, z)
    return T


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _axis_angle(axis: np.ndarray, a: float) -> np.ndarray:
    u = axis / (np.linalg.norm(axis) or 1.0)
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * (K @ K)


def _mesh_file(name: str, urdf: Path, package_root: Path | None) -> Path | None:
    """Where a URDF mesh filename points: ``package://`` against the arm's package root (or
    ROS_PACKAGE_PATH), ``file://`` as is, a relative path against the URDF's directory."""
    if name.startswith("package://"):
        rest = name[len("package://"):]
        roots = [package_root] if package_root is not None else []
        roots += [Path(x) for x in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if x]
        for root in roots:
            if (root / rest).is_file():
                return root / rest
        return None
    path = Path(name[len("file://"):]) if name.startswith("file://") else Path(name)
    path = path if path.is_absolute() else urdf.parent / path
    return path if path.is_file() else None


def _shapes(link: ET.Element, urdf: Path, package_root: Path | None, warn: Callable[[str], None]) -> list[Shape]:
    """A link's collision shapes (its visual ones when it has none), in the link's frame."""
    elements = link.findall("collision") or link.findall("visual")
    out = []
    for el in elements:
        geom = el.find("geometry")
        if geom is None or len(geom) == 0:
            continue
        g = geom[0]
        pose = _origin(el.find("origin"))
        if g.tag == "box":
            out.append(Shape("box", pose, _floats(g.get("size"), (0.0, 0.0, 0.0))))  # type: ignore[arg-type]
        elif g.tag == "cylinder":
            r, ln = float(g.get("radius", 0.0)), float(g.get("length", 0.0))
            out.append(Shape("cylinder", pose, (2 * r, 2 * r, ln)))
        elif g.tag == "sphere":
            r = float(g.get("radius", 0.0))
            out.append(Shape("sphere", pose, (2 * r, 2 * r, 2 * r)))
        elif g.tag == "mesh":
            name = g.get("filename", "")
            found = _mesh_file(name, urdf, package_root)
            if found is None:
                warn(f"{urdf}: link {link.get('name')!r}: mesh {name!r} not found: not drawn")
                continue
            out.append(Shape("mesh", pose, _floats(g.get("scale"), (1.0, 1.0, 1.0)), found))  # type: ignore[arg-type]
    return out


def _urdf_chain(plant: Any, warn: Callable[[str], None]) -> ArmChain:
    from ftclab.sim import rigidbody

    arm = plant.arm
    try:
        root_el = ET.parse(arm.urdf).getroot()
    except (OSError, ET.ParseError) as err:
        raise RunError(f"cannot read the URDF: {err}", file=str(arm.urdf)) from None
    links = {el.get("name"): el for el in root_el.findall("link")}
    joints = {}  # child link -> (joint name, type, parent link, origin, axis)
    for el in root_el.findall("joint"):
        parent, child = el.find("parent"), el.find("child")
        if parent is None or child is None:
            continue
        axis = np.array(_floats((el.find("axis").get("xyz") if el.find("axis") is not None else None),
                                (1.0, 0.0, 0.0)))
        joints[child.get("link")] = (el.get("name"), el.get("type"), parent.get("link"), _origin(el.find("origin")),
                                     axis)
    moving = {name: j for j, name in enumerate(arm.joint_names)}
    child_of = {jn: child for child, (jn, *_rest) in joints.items()}
    link_names = []
    for name in arm.joint_names:
        if name not in child_of:
            raise RunError(f"joint {name!r} of the simulated arm is not in the URDF", file=str(arm.urdf))
        link_names.append(child_of[name])
    parents = []
    for j in range(arm.n):
        par = int(plant.pp[rigidbody.HEAD + j * rigidbody.STRIDE])
        parents.append(par)
    locked = dict(arm.locked)
    frame_of = {link: link for link in link_names}
    geometry: dict[str, list[Shape]] = {"base": []}
    for name in link_names:
        geometry[name] = []
    for link, el in links.items():
        # up to the nearest link a moving joint moves (or the root): the frame it is drawn in
        T = np.eye(4)
        cur = link
        while cur in joints and joints[cur][0] not in moving:
            jn, kind, parent, origin, axis = joints[cur]
            M = np.eye(4)
            value = locked.get(jn, 0.0)
            if kind in ("revolute", "continuous"):
                M[:3, :3] = _axis_angle(axis, value)
            elif kind == "prismatic":
                M[:3, 3] = axis / (np.linalg.norm(axis) or 1.0) * value
            T = origin @ M @ T
            cur = parent
        frame = frame_of.get(cur, "base")
        for s in _shapes(el, arm.urdf, arm.package_root, warn):
            geometry[frame].append(Shape(s.kind, T @ s.pose, s.size, s.mesh))
    return ArmChain(names=(*link_names, "tip"), parents=(*parents, arm.n - 1), joints=(*range(arm.n), -1),
                    geometry=geometry)


# ------------------------------------------------------------------------------------------
# The file
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FoxgloveExport:
    """What :func:`export_foxglove` wrote: the path, message counts by topic, the controllers."""

    path: Path
    messages: dict[str, int]
    controllers: tuple[str, ...]


def _file_descriptor_set(message_class: Any) -> bytes:
    """The serialized FileDescriptorSet of a protobuf message class and every file it imports."""
    from google.protobuf import descriptor_pb2

    files: list[Any] = []
    seen: set[str] = set()

    def add(fd: Any) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        files.append(fd)

    add(message_class.DESCRIPTOR.file)
    fds = descriptor_pb2.FileDescriptorSet()
    for fd in files:
        proto = fds.file.add()
        fd.CopyToProto(proto)
    return fds.SerializeToString(deterministic=True)


def _stamp(msg: Any, ns: int) -> None:  # a Timestamp field of a message built with the official classes
    msg.seconds, msg.nanos = divmod(int(ns), 1_000_000_000)


def _drawn_plant(rd: Run) -> tuple[Any, Any]:
    """(the plant model the run used, its scenario as a replay draws it), as ftclab replay builds them."""
    from ftclab.sim.build import build_plant
    from ftclab.store import runstore as rs
    from ftclab.views.replay import _drawn_scenario, _urdf_copy

    sc = _drawn_scenario(rd.path / rs.SCENARIO_FILE, _urdf_copy(rd.path))
    return build_plant(sc), sc


def export_foxglove(rd: Run, out: Output, *, warn: Callable[[str], None] | None = None) -> FoxgloveExport:
    """Write the Foxglove MCAP of a stored run (see the module docstring) to the checked output ``out``.

    Raises FtclabError when the Foxglove schemas are not installed, RunError / LogError for a
    run that cannot be drawn (a damaged log, a URDF that is gone), RunError when writing fails.
    Written whole through a temporary file (:meth:`ftclab.store.output.Output.write`).
    """
    if not foxglove_available():
        raise FtclabError(f"--format foxglove needs the Foxglove schemas: {FOXGLOVE_HINT}", field="--format")
    say = warn or (lambda text: None)
    log = rd.log
    for w in rd.warnings:
        say(w)
    ctrls = {k: v for k, v in log.controllers.items() if v[sg.T.name].shape[0]}
    if not ctrls:
        what = "is truncated before its first step" if log.truncated else "holds no steps"
        raise LogError(f"signal log {what}: nothing to export", file=str(log.path))
    plant, sc = _drawn_plant(rd)
    chain = arm_chain(plant, warn=say)
    for label, data in ctrls.items():
        for name in (sg.Q.name, sg.Q_REF.name):
            if name in data and data[name].shape[1] != plant.n:
                raise LogError(f"{label}: signal {name!r} has {data[name].shape[1]} joints, the plant has {plant.n}",
                               file=str(log.path))
    messages = _messages(rd, log, ctrls, plant, sc, chain)
    counts: dict[str, int] = {}
    for _t, topic, _data in messages["order"]:
        counts[topic] = counts.get(topic, 0) + 1

    def write(tmp: Path) -> None:
        from ftclab.store.mcapfile import McapWriter

        with open(tmp, "wb") as f:
            w = McapWriter(f)
            ids, schema_ids = {}, {}
            for topic, (schema_name, schema_data, encoding) in messages["channels"].items():
                if schema_name not in schema_ids:  # channels of one schema share its record
                    schema_ids[schema_name] = w.add_schema(schema_name, "protobuf", schema_data)
                ids[topic] = w.add_channel(topic, schema_ids[schema_name], encoding)
            for name, meta in log.metadata.items():
                if name in ("scenario", "ftclab"):
                    w.add_metadata(name, meta)
            for t, topic, data in messages["order"]:
                w.write(ids[topic], t, data)
            w.close()

    out.write(write, what=" the Foxglove file")
    return FoxgloveExport(path=out.path, messages=counts, controllers=tuple(ctrls))


def _messages(rd: Run, log: Any, ctrls: dict[str, dict[str, np.ndarray]], plant: Any, sc: Any,
              chain: ArmChain) -> dict[str, Any]:
    """The file's channels (topic -> (schema name, FileDescriptorSet, encoding)) and its messages
    ("order": (log time ns, topic, bytes), in time order)."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.Log_pb2 import Log
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from ftclab.store.mcaplog import step_schema, topic_for

    channels: dict[str, tuple[str, bytes, str]] = {
        TF_TOPIC: (FrameTransforms.DESCRIPTOR.full_name, _file_descriptor_set(FrameTransforms), "protobuf"),
        SCENE_TOPIC: (SceneUpdate.DESCRIPTOR.full_name, _file_descriptor_set(SceneUpdate), "protobuf"),
    }
    order: list[tuple[int, str, bytes]] = []

    # kinematics of every controller and its reference, in the base frame
    poses: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    reach = float(np.sum(plant.lengths)) if plant.arm is None else 0.0
    for label, data in ctrls.items():
        poses[label] = {}
        for who, name in (("arm", sg.Q.name), (REFERENCE, sg.Q_REF.name)):
            if name in data:
                R, p = link_poses(plant, chain, data[name])
                poses[label][who] = (R, p)
                if plant.arm is not None:
                    reach = max(reach, float(np.max(np.linalg.norm(p, axis=-1))))
    reach = reach or 1.0
    axis = 0 if plant.arm is None else 1
    # a planar arm's plane (x, y) is the world's (x, z): Rx(+90°)
    base_q = (math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)) if plant.arm is None else (0.0, 0.0, 0.0, 1.0)

    # /tf: one FrameTransforms per logged time, every controller's frames
    tf_rows: dict[str, tuple[np.ndarray, list[str], list[str], np.ndarray, np.ndarray]] = {}
    for index, (label, data) in enumerate(ctrls.items()):
        k = data[sg.T.name].shape[0]
        offset = np.zeros(3)
        offset[axis] = SPACING * reach * index
        parents, children = [WORLD], [f"{label}/base"]
        trans = [np.broadcast_to(offset, (k, 1, 3))]
        quats = [np.broadcast_to(np.array(base_q), (k, 1, 4))]
        for who, (R, p) in poses[label].items():
            Rrel, trel = relative(R, p, chain.parents)
            prefix = f"{label}/" if who == "arm" else f"{REFERENCE}/{label}/"
            names = [f"{prefix}{n}" for n in chain.names]
            parents += [f"{label}/base" if par < 0 else names[par] for par in chain.parents]
            children += names
            trans.append(trel)
            quats.append(quaternions(Rrel))
        tf_rows[label] = (np.rint(data[sg.T.name] * 1e9).astype(np.int64), parents, children,
                          np.concatenate(trans, axis=1), np.concatenate(quats, axis=1))
    order += [(t, TF_TOPIC, m) for t, m in _frame_transforms(tf_rows)]

    # /arm: the geometry, once
    order.append((0, SCENE_TOPIC, _scene(ctrls, poses, plant, chain, reach).SerializeToString()))

    # /<c>/step: the run's own messages, every signal
    for label, data in ctrls.items():
        schema = step_schema(log.extra.get(label, ()))
        topic = topic_for(label)
        channels[topic] = (schema.name, schema.data, "protobuf")
        ns = np.rint(data[sg.T.name] * 1e9).astype(np.int64).tolist()
        order += list(zip(ns, [topic] * len(ns), _steps(schema, data)))

    # /events: fault onsets and clears
    events = _events(log, ctrls, sc)
    if events:
        channels[EVENTS_TOPIC] = (Log.DESCRIPTOR.full_name, _file_descriptor_set(Log), "protobuf")
        for tn, level, text, label in events:
            m = Log(level=level, message=text, name=label)
            _stamp(m.timestamp, tn)
            order.append((tn, EVENTS_TOPIC, m.SerializeToString()))
    order.sort(key=lambda r: r[0])  # stable: /tf before the signals at one time
    return {"channels": channels, "order": order}


# ------------------------------------------------------------------------------------------
# protobuf by numpy: messages of one layout at a time (10^5 FrameTransform objects take seconds)
# ------------------------------------------------------------------------------------------


class _Layout:
    """m messages of one byte layout: constant bytes and per-message columns, laid side by side."""

    def __init__(self, m: int) -> None:
        self.m = m
        self.parts: list[bytes | np.ndarray] = []

    def const(self, b: bytes) -> None:
        self.parts.append(b)

    def column(self, values: np.ndarray) -> None:
        """(m,) float64 as little-endian doubles, (m, w) uint8 as raw bytes."""
        v = np.ascontiguousarray(values)
        self.parts.append(v.astype("<f8").view(np.uint8).reshape(self.m, 8) if v.ndim == 1 else v)

    def messages(self) -> list[bytes]:
        width = sum(len(p) if isinstance(p, bytes) else p.shape[1] for p in self.parts)
        buf = np.empty((self.m, width), dtype=np.uint8)
        o = 0
        for p in self.parts:
            w = len(p) if isinstance(p, bytes) else p.shape[1]
            buf[:, o:o + w] = np.frombuffer(p, dtype=np.uint8) if isinstance(p, bytes) else p
            o += w
        raw = buf.tobytes()
        return [raw[i * width:(i + 1) * width] for i in range(self.m)]


def _steps(schema: Any, data: dict[str, np.ndarray]) -> list[bytes]:
    """The ``ftclab.Step`` (or ``Step_<h>``) message of each logged step: t (field 1), then each
    non-empty signal packed, in field order (what mcaplog writes: the same decoded values)."""
    t = data[sg.T.name]
    lay = _Layout(t.shape[0])
    lay.const(b"\x09")  # field 1, 64-bit
    lay.column(t)
    fields = {name: num for num, name in schema.doubles.items()}
    fields[sg.FAULTS_ACTIVE.name] = 14
    for name, num in sorted(fields.items(), key=lambda kv: kv[1]):
        arr = data.get(name)
        if arr is None or arr.shape[1] == 0:
            continue
        if arr.dtype == np.bool_:
            lay.const(varint(num << 3 | 2) + varint(arr.shape[1]))
            lay.column(arr.astype(np.uint8))
        else:
            lay.const(varint(num << 3 | 2) + varint(8 * arr.shape[1]))
            lay.column(np.ascontiguousarray(arr, dtype="<f8").view(np.uint8).reshape(arr.shape[0], -1))
    return lay.messages()


def _timestamp(ns: int) -> bytes:
    """A google.protobuf.Timestamp's fields (seconds = 1, nanos = 2; zeros omitted, as protobuf does)."""
    sec, nanos = divmod(int(ns), 1_000_000_000)
    return (b"\x08" + varint(sec) if sec else b"") + (b"\x10" + varint(nanos) if nanos else b"")


def _frame_transforms(rows: dict[str, tuple[np.ndarray, list[str], list[str], np.ndarray, np.ndarray]]
                      ) -> list[tuple[int, bytes]]:
    """(ns, foxglove.FrameTransforms) at each time any controller logged: its transforms, each stamped
    with that time. ``rows``: per controller (times (k,) ns, parent ids (F,), child ids (F,),
    translations (k, F, 3) m, quaternions (k, F, 4) xyzw)."""
    at: dict[int, list[tuple[str, int]]] = {}
    for label, (ns, *_rest) in rows.items():
        for i, t in enumerate(ns.tolist()):
            at.setdefault(t, []).append((label, i))
    groups: dict[tuple[Any, ...], list[int]] = {}
    for t, who in at.items():
        groups.setdefault((tuple(lb for lb, _ in who), len(_timestamp(t))), []).append(t)
    out: list[tuple[int, bytes]] = []
    for (labels, _), times in groups.items():
        lay = _Layout(len(times))
        stamps = [_timestamp(t) for t in times]
        ts = np.frombuffer(b"".join(stamps), dtype=np.uint8).reshape(len(times), -1)
        for label in labels:
            ns, parents, children, trans, quats = rows[label]
            index = {t: i for i, t in enumerate(ns.tolist())}
            idx = np.array([index[t] for t in times])
            for f, (par, child) in enumerate(zip(parents, children)):
                names = (b"\x12" + varint(len(par.encode())) + par.encode()
                         + b"\x1a" + varint(len(child.encode())) + child.encode())
                stamp = b"\x0a" + varint(ts.shape[1])
                body = len(stamp) + ts.shape[1] + len(names) + 2 + 27 + 2 + 36
                lay.const(b"\x0a" + varint(body) + stamp)  # FrameTransforms.transforms (1); .timestamp (1)
                lay.column(ts)
                lay.const(names + b"\x22\x1b\x09")  # .parent_frame_id (2), .child_frame_id (3); .translation (4)
                for c, tag in ((0, b"\x11"), (1, b"\x19"), (2, b"\x2a\x24\x09")):  # Vector3 x, y, z; .rotation (5)
                    lay.column(trans[idx, f, c])
                    lay.const(tag)
                for c, tag in ((0, b"\x11"), (1, b"\x19"), (2, b"\x21"), (3, b"")):  # Quaternion x, y, z, w
                    lay.column(quats[idx, f, c])
                    if tag:
                        lay.const(tag)
        out += list(zip(times, lay.messages()))
    out.sort(key=lambda r: r[0])
    return out


def _events(log: Any, ctrls: dict[str, dict[str, np.ndarray]], sc: Any) -> list[tuple[int, int, str, str]]:
    """(ns, foxglove.Log level, text, controller) of each fault switching on or off."""
    from foxglove_schemas_protobuf.Log_pb2 import Log

    from ftclab.views.live import fault_joints

    out = []
    labels = log.fault_labels or [f.display_label() for f in sc.faults]
    for label, data in ctrls.items():
        fa = data.get(sg.FAULTS_ACTIVE.name)
        if fa is None or not fa.shape[1]:
            continue
        joints = fault_joints(list(sc.faults), log.fault_labels, fa.shape[1], str(log.path))
        ns = np.rint(data[sg.T.name] * 1e9).astype(np.int64)
        for col in range(fa.shape[1]):
            on = fa[:, col]
            edges = np.flatnonzero(np.diff(on.astype(np.int8), prepend=np.int8(0)))
            name = labels[col] if col < len(labels) else f"fault {col + 1}"
            for i in edges.tolist():
                what = "active" if on[i] else "cleared"
                out.append((int(ns[i]), Log.WARNING if on[i] else Log.INFO,
                            f"{label}: fault {name} on joint {joints[col]} {what}", label))
    return out


def _color(msg: Any, rgba: Sequence[float]) -> None:
    msg.r, msg.g, msg.b, msg.a = rgba


def _pose(msg: Any, T: np.ndarray) -> None:
    msg.position.x, msg.position.y, msg.position.z = T[:3, 3].tolist()
    x, y, z, w = quaternions(T[:3, :3]).tolist()
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = x, y, z, w


_MEDIA = {".stl": "model/stl", ".dae": "model/vnd.collada+xml", ".glb": "model/gltf-binary",
          ".gltf": "model/gltf+json", ".obj": "model/obj"}


def _scene(ctrls: dict[str, Any], poses: dict[str, Any], plant: Any, chain: ArmChain, reach: float) -> Any:
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    from ftclab.views.replay import arm_color

    update = SceneUpdate()
    meshes: dict[Path, bytes] = {}
    for index, label in enumerate(ctrls):
        rgb = arm_color(index)
        for who in poses[label]:
            color = (*(c / 255 for c in rgb), 1.0) if who == "arm" else _GHOST
            prefix = f"{label}/" if who == "arm" else f"{REFERENCE}/{label}/"
            frames = ["base", *chain.names]
            for frame in frames:
                if frame == "base" and who != "arm":
                    continue  # the reference shares its controller's base
                if plant.arm is not None and not chain.geometry.get(frame):
                    continue  # a URDF frame with nothing drawn in it (the tip)
                ent = update.entities.add()
                ent.frame_id = f"{label}/base" if frame == "base" else f"{prefix}{frame}"
                ent.id = ent.frame_id
                ent.frame_locked = True
                kv = ent.metadata.add()
                kv.key, kv.value = "controller", label
                if plant.arm is None:
                    _planar_shapes(ent, frame, chain, reach, color)
                else:
                    _urdf_shapes(ent, chain.geometry.get(frame, []), color, meshes)
    return update


def _planar_shapes(ent: Any, frame: str, chain: ArmChain, reach: float, color: Sequence[float]) -> None:
    d = 0.04 * reach  # m: the links' diameter (4 % of the reach: thin, but seen at the arm's scale)
    if frame == "base":
        cube = ent.cubes.add()
        cube.size.x, cube.size.y, cube.size.z = 2.5 * d, 2.5 * d, 2.5 * d
        cube.pose.orientation.w = 1.0
        _color(cube.color, (0.35, 0.35, 0.35, color[3]))
        return
    if frame == "tip":
        s = ent.spheres.add()
        s.size.x = s.size.y = s.size.z = 1.2 * d
        s.pose.orientation.w = 1.0
        _color(s.color, color)
        return
    j = chain.names.index(frame)
    length = float(chain.planar_lengths[j])  # type: ignore[index]
    cyl = ent.cylinders.add()
    cyl.size.x, cyl.size.y, cyl.size.z = d, d, length
    cyl.bottom_scale = cyl.top_scale = 1.0
    cyl.pose.position.x = length / 2
    # a cylinder's axis is its z: turned onto the link's x (+90° about y)
    cyl.pose.orientation.y, cyl.pose.orientation.w = math.sin(math.pi / 4), math.cos(math.pi / 4)
    _color(cyl.color, color)
    joint = ent.spheres.add()
    joint.size.x = joint.size.y = joint.size.z = 1.6 * d
    joint.pose.orientation.w = 1.0
    _color(joint.color, (0.85, 0.85, 0.85, color[3]) if color[3] == 1.0 else color)


def _urdf_shapes(ent: Any, shapes: list[Shape], color: Sequence[float], meshes: dict[Path, bytes]) -> None:
    for s in shapes:
        if s.kind == "box":
            prim = ent.cubes.add()
        elif s.kind == "cylinder":
            prim = ent.cylinders.add()
            prim.bottom_scale = prim.top_scale = 1.0
        elif s.kind == "sphere":
            prim = ent.spheres.add()
        else:
            assert s.mesh is not None
            prim = ent.models.add()
            prim.scale.x, prim.scale.y, prim.scale.z = s.size
            if s.mesh not in meshes:
                meshes[s.mesh] = s.mesh.read_bytes()
            prim.data = meshes[s.mesh]
            prim.media_type = _MEDIA.get(s.mesh.suffix.lower(), "model/stl")
            prim.override_color = True
            _pose(prim.pose, s.pose)
            _color(prim.color, color)
            continue
        prim.size.x, prim.size.y, prim.size.z = s.size
        _pose(prim.pose, s.pose)
        _color(prim.color, color)
