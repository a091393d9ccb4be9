"""Arms from URDF: Pinocchio reads the file once, at build time, into the flat arrays of :mod:`ftclab.sim.rigidbody`.

Pinocchio (PyPI ``pin``) and example-robot-data (the shipped arms, with meshes) are the optional extra
``ftclab[robots]``; nothing here runs in the simulation loop. What is modelled, and what is not, is in
docs/robots.md.

The arrays' joint frames are Pinocchio's, each turned by a constant rotation ``axis_turn[i]`` so that
its axis is +z (Pinocchio's frame i = ours · axis_turnᵀ); link inertias are expressed in the turned frames.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import math
import os
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field as _field
from pathlib import Path
from typing import Any

import numpy as np

from ftclab.errors import ScenarioError
from ftclab.sim.rigidbody import HEAD, STRIDE

INSTALL_HINT = "pip install 'ftclab[robots]' (Pinocchio, PyPI 'pin', and example-robot-data)"

#: The arms ``plant.robot`` names: name -> (path under example-robot-data's robots/, what it is).
ROBOTS: dict[str, tuple[str, str]] = {
    "panda": ("panda_description/urdf/panda.urdf", "Franka Emika Panda (fingers locked)"),
    "ur3": ("ur_description/urdf/ur3_robot.urdf", "Universal Robots UR3"),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "Universal Robots UR5"),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", "Universal Robots UR10"),
    "ur3_limited": ("ur_description/urdf/ur3_joint_limited_robot.urdf", "UR3, joint limits ±π"),
    "ur5_limited": ("ur_description/urdf/ur5_joint_limited_robot.urdf", "UR5, joint limits ±π"),
    "ur10_limited": ("ur_description/urdf/ur10_joint_limited_robot.urdf", "UR10, joint limits ±π"),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", "UFACTORY xArm 7"),
    "z1": ("z1_description/urdf/z1.urdf", "Unitree Z1 (its gripper is a revolute joint)"),
    "so100": ("so_arm_description/urdf/so100.urdf", "SO-100 arm (its jaw is a revolute joint)"),
    "so101": ("so_arm_description/urdf/so101.urdf", "SO-101 arm (its jaw is a revolute joint)"),
}

_REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")
_CONTINUOUS = ("JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned")
_PRISMATIC = ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")


@dataclass(frozen=True)
class UrdfArm:
    """An arm read from URDF, as the kernel and the views use it. n: moving joints.

    pp: the rigid-body array (ftclab.sim.rigidbody); joint_names: (n,); lower, upper: (n,) position
    limits, rad (±inf when unbounded); effort: (n,) N m; damping: (n,) N m s as simulated (0 when
    ``joint_damping`` is off); locked: the locked joints and their positions (rad or m);
    axis_turn: (n, 3, 3); continuous: (n,) bool, Pinocchio's (cos, sin) joints;
    ee_frame: the end-effector frame's name, ee_offset: (3,) its origin in the last joint's (turned) frame, m;
    urdf: the file; package_root: the directory ``package://`` paths resolve against (ROS_PACKAGE_PATH);
    text: the file's bytes as they were parsed, read once (a run keeps these, not the file as it is later:
    ``ftclab.store.provenance.urdf_files``).
    """

    name: str
    urdf: Path
    package_root: Path | None
    pp: np.ndarray
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    damping: np.ndarray
    locked: tuple[tuple[str, float], ...]
    axis_turn: np.ndarray
    continuous: np.ndarray
    ee_frame: str
    ee_offset: np.ndarray
    text: bytes = _field(default=b"", repr=False, compare=False)

    @property
    def n(self) -> int:
        return len(self.joint_names)


def import_pinocchio(field: str | None = "plant.model", file: str | None = None) -> Any:
    """The ``pinocchio`` module, or a one-line ScenarioError saying what to install."""
    try:
        import pinocchio
    except ImportError:
        raise ScenarioError(f"a urdf plant needs Pinocchio: {INSTALL_HINT}", file=file, field=field) from None
    return pinocchio


def robots_root() -> Path | None:
    """example-robot-data's ``robots/`` directory inside its wheel, or None when it is not installed."""
    rel = Path("cmeel.prefix", "share", "example-robot-data", "robots")
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        dist = None
    candidates = [Path(str(dist.locate_file(rel)))] if dist is not None else []
    candidates += [Path(p) / rel for p in sys.path if p]
    for c in candidates:
        if c.is_dir():
            return c
    return None


def licence(robot: str) -> str:
    """The licence example-robot-data's README of the arm's description states ('?' when it states none)."""
    root = robots_root()
    if root is None or robot not in ROBOTS:
        return "?"
    readme = root / ROBOTS[robot][0].split("/")[0] / "README.md"
    try:
        for line in readme.read_text(encoding="utf-8").splitlines():
            if line.lower().startswith("license:"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "?"


def robot_urdf(robot: str, file: str | None = None) -> Path:
    """The URDF of a shipped arm; ScenarioError naming ``plant.robot`` otherwise."""
    if robot not in ROBOTS:
        import difflib

        near = difflib.get_close_matches(robot, list(ROBOTS), n=3, cutoff=0.5)
        hint = f" (did you mean {', '.join(repr(x) for x in near)}?)" if near else ""
        raise ScenarioError(f"unknown robot {robot!r}{hint}; known: {', '.join(ROBOTS)} (ftclab robots)",
                            file=file, field="plant.robot")
    root = robots_root()
    if root is None:
        raise ScenarioError(f"robot {robot!r} needs example-robot-data: {INSTALL_HINT}", file=file, field="plant.robot")
    return root / ROBOTS[robot][0]


def _turn_to_z(axis: np.ndarray) -> np.ndarray:
    """A rotation T with T e_z = axis (unit): Rodrigues' formula about e_z × axis."""
    a = axis / np.linalg.norm(axis)
    ez = np.array([0.0, 0.0, 1.0])
    c = float(a @ ez)
    if c > 1.0 - 1e-15:
        return np.eye(3)
    if c < -1.0 + 1e-15:
        return np.diag([1.0, -1.0, -1.0])  # half a turn about x
    k = np.cross(ez, a)
    s = float(np.linalg.norm(k))
    k /= s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def _snapped(x: np.ndarray, tol: float) -> np.ndarray:
    """x with the entries within tol of 0, 1 or -1 made exact. A frame's rotation is mostly a turn by a
    multiple of 90°, which the URDF's rpy and the turns to +z give to within rounding (the Panda's
    rpy = -π/2 in double: entries of 2e-16); exact, its zeros and ones fold out of the generated
    dynamics (ftclab.sim.rigidgen). tol: 1e-14, a few rounding errors and no more, so that what the URDF
    says stays (the UR5's 1.570796325 rad gives 5e-12 and keeps it: Pinocchio, which reads the URDF
    as written, differs from the snapped frame by 2e-10 N m in h)."""
    out = x.copy()
    for v in (0.0, 1.0, -1.0):
        out[np.abs(x - v) <= tol] = v
    return out


def _axes(pin: Any, model: Any) -> list[tuple[np.ndarray, bool] | None]:
    """Per joint of the model: (axis in the joint frame, continuous) of a revolute joint, None for any
    other kind. The axis is the angular part of Pinocchio's motion subspace S = [0; axis]."""
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    out: list[tuple[np.ndarray, bool] | None] = []
    for j in range(1, model.njoints):
        name = model.joints[j].shortname()
        if name not in _REVOLUTE and name not in _CONTINUOUS:
            out.append(None)
            continue
        S = np.array(data.joints[j].S, dtype=float).reshape(6)
        out.append((S[3:], name in _CONTINUOUS))
    return out


@contextlib.contextmanager
def _stderr_captured() -> Iterator[list[str]]:
    """The process's fd 2 captured while the block runs: urdfdom (Pinocchio's URDF parser, C++) writes its
    reasons there, several lines each, whether or not it then refuses the file. Yields the lines, filled
    when the block ends."""
    lines: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:  # no fd 2 to capture: let the parser write where it would
        yield lines
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        sys.stderr.flush()
        os.dup2(tmp.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines += tmp.read(1 << 16).decode("utf-8", "replace").splitlines()


def _parser_reason(lines: list[str]) -> str | None:
    """The first reason urdfdom gave ("Error:   <reason>" then "at line ... in ...cpp"), None if none."""
    for line in lines:
        if line.strip().startswith("Error:"):
            return line.strip()[len("Error:"):].strip() or None
    return None


def read_urdf(path: Path, file: str | None = None, field: str = "plant.urdf") -> bytes:
    """The bytes of a URDF file, read once: every parser of :func:`load_arm` reads these, so that what
    was simulated is what a run keeps even when the file is edited meanwhile."""
    if not path.is_file():
        raise ScenarioError(f"{path}: no such URDF file", file=file, field=field)
    try:
        return path.read_bytes()
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read it: {err.strerror or err}", file=file, field=field) from None


def read_model(path: Path, file: str | None = None, field: str = "plant.urdf",
               text: bytes | None = None) -> tuple[Any, Any]:
    """(pinocchio, model) of a URDF file (parsed from ``text``, its bytes, when given); ScenarioError naming
    the field when it is not a physical arm (:func:`urdf_problems`, every problem found) or Pinocchio
    refuses it (with the parser's reason)."""
    pin = import_pinocchio(file=file)
    if text is None:
        text = read_urdf(path, file, field)
    problems = urdf_problems(path, text)
    if problems:
        raise ScenarioError.of([ScenarioError(f"{path}: {p}", file=file, field=field) for p in problems])
    with _stderr_captured() as said:
        try:
            model = pin.buildModelFromXML(text)
        except Exception as err:  # Pinocchio raises ValueError/RuntimeError with the parser's text
            model, why = None, str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    reason = _parser_reason(said)
    if model is None or reason is not None:  # urdfdom may skip an element it cannot read and go on
        raise ScenarioError(f"{path}: Pinocchio cannot read it: {reason or why}", file=file, field=field)
    return pin, model


# ----------------------------------------------------------------------------- a physical arm

#: Relative tolerance of the inertia checks: URDF numbers are printed to ~6 digits, so a body on a bound
#: (a thin rod's zero moment, a flat plate's I_zz = I_xx + I_yy) may miss it by that much.
INERTIA_RTOL = 1e-6


def _numbers(element: Any, attr: str, count: int, default: str | None, what: str) -> tuple[list[float] | None, str | None]:
    """``count`` finite numbers from an attribute (absent: ``default``); (values, None) or (None, problem)."""
    text = element.get(attr, default) if element is not None else default
    if text is None:
        return None, f"{what} is missing"
    try:
        values = [float(x) for x in text.split()]
    except ValueError:
        return None, f"{what} {text!r} is not {'a number' if count == 1 else f'{count} numbers'}"
    if len(values) != count:
        return None, f"{what} {text!r} is not {'a number' if count == 1 else f'{count} numbers'}"
    if not all(math.isfinite(v) for v in values):
        return None, f"{what} {text!r} is not finite"
    return values, None


def _link_problems(link: Any) -> list[str]:
    name = f"link {link.get('name')!r}"
    inertial = link.find("inertial")
    if inertial is None:
        return []  # a massless frame, as URDF means it
    out: list[str] = []
    origin = inertial.find("origin")
    for attr in ("xyz", "rpy"):
        _, bad = _numbers(origin, attr, 3, "0 0 0", f"{name}: inertial origin {attr}")
        if bad:
            out.append(bad)
    mass_el = inertial.find("mass")
    mass, bad = _numbers(mass_el, "value", 1, None, f"{name}: mass")
    if bad:
        out.append(bad)
    inertia_el = inertial.find("inertia")
    moments: dict[str, float] = {}
    for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
        v, bad = _numbers(inertia_el, key, 1, "0", f"{name}: inertia {key}")
        if bad:
            out.append(bad)
        else:
            moments[key] = v[0]  # type: ignore[index]
    if mass is not None and mass[0] < 0:
        out.append(f"{name}: mass {mass[0]:g} kg is negative")
    if len(moments) < 6:
        return out
    m = moments
    inertia = np.array([[m["ixx"], m["ixy"], m["ixz"]], [m["ixy"], m["iyy"], m["iyz"]], [m["ixz"], m["iyz"], m["izz"]]])
    lam = np.linalg.eigvalsh(inertia)  # principal moments, ascending
    tol = INERTIA_RTOL * float(np.abs(lam).max())
    moments_text = ", ".join(f"{x:.4g}" for x in lam)
    if mass is not None and mass[0] == 0 and np.abs(inertia).max() > 0:
        out.append(f"{name}: mass 0 kg with a non-zero inertia: a body without mass has no inertia (omit "
                   "<inertial> for a massless frame, or give its mass)")
    elif lam[0] < -tol:
        out.append(f"{name}: inertia has a negative principal moment: its principal moments are {moments_text} kg m²")
    elif lam[0] + lam[1] < lam[2] - tol:
        out.append(f"{name}: inertia's principal moments {moments_text} kg m² break the triangle inequality "
                   "(the two smaller add up to at least the largest, for every rigid body)")
    return out


_MOVING = ("revolute", "continuous", "prismatic")


def _joint_problems(joint: Any) -> list[str]:
    name = f"joint {joint.get('name')!r}"
    kind = joint.get("type")
    out: list[str] = []
    origin = joint.find("origin")
    for attr in ("xyz", "rpy"):
        _, bad = _numbers(origin, attr, 3, "0 0 0", f"{name}: origin {attr}")
        if bad:
            out.append(bad)
    if kind in _MOVING:
        axis, bad = _numbers(joint.find("axis"), "xyz", 3, "1 0 0", f"{name}: axis")
        if bad:
            out.append(bad)
        elif not sum(a * a for a in axis) > 0:  # type: ignore[union-attr]  # as Pinocchio normalises it
            out.append(f"{name}: axis {' '.join(f'{a:g}' for a in axis)} has no direction")  # type: ignore[union-attr]
    limit = joint.find("limit")
    if limit is not None and kind in _MOVING:
        values: dict[str, float] = {}
        for attr in ("lower", "upper", "effort", "velocity"):
            if limit.get(attr) is None:
                continue
            v, bad = _numbers(limit, attr, 1, None, f"{name}: limit {attr}")
            if bad:
                out.append(bad)
            else:
                values[attr] = v[0]  # type: ignore[index]
        unit = "m" if kind == "prismatic" else "rad"
        if kind != "continuous" and "lower" in values and "upper" in values and values["lower"] > values["upper"]:
            out.append(f"{name}: lower limit {values['lower']:g} {unit} is above its upper limit "
                       f"{values['upper']:g} {unit}")
        for attr, what in (("effort", "N m" if kind != "prismatic" else "N"), ("velocity", f"{unit}/s")):
            if values.get(attr, 0.0) < 0:
                out.append(f"{name}: {attr} limit {values[attr]:g} {what} is negative")
    dynamics = joint.find("dynamics")
    if dynamics is not None:
        units = {"damping": "N s/m" if kind == "prismatic" else "N m s", "friction": "N" if kind == "prismatic" else "N m"}
        for attr in ("damping", "friction"):
            if dynamics.get(attr) is None:
                continue
            v, bad = _numbers(dynamics, attr, 1, None, f"{name}: {attr}")
            if bad:
                out.append(bad)
            elif v[0] < 0:  # type: ignore[index]
                out.append(f"{name}: {attr} {v[0]:g} {units[attr]} is negative: it would feed energy to the arm")  # type: ignore[index]
    return out


def urdf_problems(path: Path, text: bytes | None = None) -> list[str]:
    """What makes a URDF file not a physical arm, one entry per problem, each naming its link or joint:
    a mass that is negative (or 0 with an inertia), an inertia that is not positive (semi-)definite or
    breaks the triangle inequality of principal moments, a moving joint's axis of no direction, a
    lower limit above the upper, a negative effort or velocity limit, damping or friction, and any of
    these numbers not finite. A link without <inertial> is a massless frame (the shipped Panda's and
    UR's tool frames), a point mass (inertia 0) is allowed: whether the arm as a whole moves some inertia
    about every joint is :func:`_mass_matrix_problems`'. An unreadable file is left to Pinocchio.
    text: the file's bytes when already read (else the file is read)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text) if text is not None else ET.parse(path).getroot()
    except (ET.ParseError, OSError):
        return []
    out: list[str] = []
    for link in root.iter("link"):
        out += _link_problems(link)
    for joint in root.iter("joint"):
        out += _joint_problems(joint)
    return out


def _mimics(text: bytes) -> dict[str, str]:
    """The URDF's mimic joints (``text``: its bytes): name -> the joint it mimics."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return {}
    return {str(j.get("name")): str(m.get("joint")) for j in root.iter("joint") if (m := j.find("mimic")) is not None}


def _mass_matrix_problems(pin: Any, model: Any) -> list[str]:
    """M(q) at the neutral configuration must be positive definite: a joint whose diagonal entry is 0 moves
    no inertia (nothing after it has mass away from its axis), and the arm's acceleration is undefined."""
    data = model.createData()
    M = np.array(pin.crba(model, data, pin.neutral(model)), dtype=float)
    M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle
    scale = max(float(np.abs(np.diag(M)).max()), 1e-300)
    dead = [model.names[j] for j in range(1, model.njoints) if not M[j - 1, j - 1] > 1e-12 * scale]
    if dead:
        return [f"joint {nm!r} moves no inertia: the links after it have no mass off its axis (M(q) is singular)"
                for nm in dead]
    if not np.linalg.eigvalsh(M).min() > 1e-12 * scale:
        return ["M(q) at q = 0 is not positive definite: some joints move the same inertia the same way"]
    return []


def load_arm(
    *,
    robot: str | None = None,
    urdf: str | Path | None = None,
    base_dir: Path | None = None,
    g: float = 9.81,
    locked_joints: list[str] | None = None,
    joint_damping: bool = True,
    payload_mass: float = 0.0,
    payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0),
    file: str | None = None,
) -> UrdfArm:
    """Build the arm of ``plant.robot`` or ``plant.urdf`` (relative to base_dir, the scenario's folder).

    locked_joints: joint names locked at 0, or at the limit nearest 0 (default: the prismatic joints
    with no moving joint after them, a gripper's fingers, locked at their lower limit);
    every other joint must be revolute. g: gravity along the URDF's -z, m/s². The payload, a point
    mass payload_mass kg at payload_com (m, in the last moving joint's URDF frame), is added to the
    last link. Errors are ScenarioError naming the plant field.
    """
    if robot is not None:
        path = robot_urdf(robot, file)
        name = robot
        package_root = path.parents[4]  # .../share, so that package://example-robot-data/... resolves
    else:
        assert urdf is not None
        path = Path(urdf)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        name = path.stem
        package_root = None
    text = read_urdf(path, file)
    pin, model = read_model(path, file, text=text)
    kinds = {model.names[j]: model.joints[j].shortname() for j in range(1, model.njoints)}
    children: dict[int, list[int]] = {}
    for j in range(1, model.njoints):
        children.setdefault(model.parents[j], []).append(j)
    if locked_joints is None:
        locked_names = [model.names[j] for j in range(1, model.njoints)
                        if kinds[model.names[j]] in _PRISMATIC and not children.get(j)]
    else:
        unknown = [x for x in locked_joints if x not in kinds]
        if unknown:
            raise ScenarioError(f"no joint {unknown[0]!r} in {path.name}; its joints: {', '.join(kinds)}",
                                file=file, field="plant.locked_joints")
        twice = [x for i, x in enumerate(locked_joints) if x in locked_joints[:i]]
        if twice:  # Pinocchio's buildReducedModel raises ValueError on a repeated joint
            raise ScenarioError(f"joint {twice[0]!r} is named twice", file=file, field="plant.locked_joints")
        locked_names = list(locked_joints)
    q_lock = pin.neutral(model)
    locked: list[tuple[str, float]] = []
    for nm in locked_names:
        j = model.getJointId(nm)
        jm = model.joints[j]
        if jm.nq != 1:
            raise ScenarioError(f"joint {nm!r} ({kinds[nm]}) cannot be locked: one coordinate only",
                                file=file, field="plant.locked_joints")
        lo = float(model.lowerPositionLimit[jm.idx_q])
        hi = float(model.upperPositionLimit[jm.idx_q])
        if locked_joints is None and math.isfinite(lo) and abs(lo) < 1e10:
            value = lo  # a gripper's finger: at its lower limit (the Panda's: closed)
        else:
            value = min(max(0.0, lo), hi) if lo <= hi else 0.0
        q_lock[jm.idx_q] = value
        locked.append((nm, value))
    if locked:
        ids = [model.getJointId(nm) for nm, _ in locked]
        model = pin.buildReducedModel(model, ids, q_lock)
    n = model.njoints - 1
    if n < 1:
        raise ScenarioError(f"{path.name} has no moving joint left", file=file, field="plant.locked_joints")
    if payload_mass > 0.0:  # on the last moving joint's body, after the locked joints merged into it
        model.inertias[n] = model.inertias[n] + pin.Inertia(
            float(payload_mass), np.array(payload_com, dtype=float), np.zeros((3, 3)))
    singular = _mass_matrix_problems(pin, model)
    if singular:
        raise ScenarioError.of([ScenarioError(f"{path}: {p}", file=file, field="plant.urdf") for p in singular])
    turns = np.empty((n, 3, 3))
    continuous = np.zeros(n, dtype=bool)
    for j, found in enumerate(_axes(pin, model), start=1):
        if found is None:
            nm = model.names[j]
            raise ScenarioError(
                f"joint {nm!r} is {kinds.get(nm, model.joints[j].shortname())}: ftclab simulates revolute joints "
                "only; lock it with plant.locked_joints", file=file, field="plant.locked_joints")
        turns[j - 1] = _turn_to_z(found[0])
        continuous[j - 1] = found[1]
    mimics = _mimics(text)
    for j in range(1, model.njoints):
        if model.names[j] in mimics:  # Pinocchio reads <mimic> as an independent joint: not what the URDF says
            raise ScenarioError(
                f"joint {model.names[j]!r} mimics {mimics[model.names[j]]!r} in {path.name}: ftclab moves every joint "
                "on its own; lock it with plant.locked_joints", file=file, field="plant.locked_joints")
    pp = np.zeros(HEAD + STRIDE * n)
    pp[0:3] = (0.0, 0.0, float(g))  # a₀ = -g with g along -z
    pp[3] = n
    damping = np.array(model.damping, dtype=float).copy() if joint_damping else np.zeros(n)
    for j in range(1, model.njoints):
        i = j - 1
        o = HEAD + STRIDE * i
        parent = model.parents[j] - 1
        T = turns[i]
        Tp = turns[parent] if parent >= 0 else np.eye(3)
        X = model.jointPlacements[j]
        pp[o] = parent
        pp[o + 1 : o + 10] = _snapped((Tp.T @ X.rotation @ T).reshape(9), 1e-14)
        pp[o + 10 : o + 13] = _snapped(Tp.T @ X.translation, 1e-14)
        Y = model.inertias[j]
        m = float(Y.mass)
        c = T.T @ Y.lever
        Ic = T.T @ Y.inertia @ T
        IO = Ic + m * (float(c @ c) * np.eye(3) - np.outer(c, c))
        pp[o + 13] = m
        pp[o + 14 : o + 17] = m * c
        pp[o + 17 : o + 23] = (IO[0, 0], IO[1, 1], IO[2, 2], IO[0, 1], IO[0, 2], IO[1, 2])
        pp[o + 23] = damping[model.joints[j].idx_v]
    lower = np.empty(n)
    upper = np.empty(n)
    effort = np.empty(n)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if continuous[j - 1]:
            lower[j - 1], upper[j - 1] = -math.inf, math.inf
        else:
            lower[j - 1] = model.lowerPositionLimit[jm.idx_q]
            upper[j - 1] = model.upperPositionLimit[jm.idx_q]
        effort[j - 1] = model.effortLimit[jm.idx_v]
    lower[~np.isfinite(lower) | (lower < -1e10)] = -math.inf  # Pinocchio's "no limit" is ±1.8e308
    upper[~np.isfinite(upper) | (upper > 1e10)] = math.inf
    ee_name, ee_offset = _end_effector(pin, model, turns[n - 1])
    return UrdfArm(
        name=name, urdf=path.resolve(), package_root=package_root, pp=pp,
        joint_names=tuple(model.names[j] for j in range(1, model.njoints)), lower=lower, upper=upper,
        effort=effort, damping=np.array([pp[HEAD + STRIDE * i + 23] for i in range(n)]), locked=tuple(locked),
        axis_turn=turns, continuous=continuous, ee_frame=ee_name, ee_offset=ee_offset, text=text,
    )


def _end_effector(pin: Any, model: Any, turn: np.ndarray) -> tuple[str, np.ndarray]:
    """The last body frame on the last moving joint (Panda: panda_hand_tcp, UR: tool0), and its
    origin in that joint's turned frame, m."""
    last = model.njoints - 1
    best = None
    for f in model.frames:
        if f.parentJoint == last and f.type == pin.FrameType.BODY:
            best = f
    if best is None:
        return model.names[last], np.zeros(3)
    return best.name, turn.T @ best.placement.translation


def pinocchio_q(arm: UrdfArm, model: Any, q: np.ndarray) -> np.ndarray:
    """Pinocchio's configuration vector of joint angles q: (n,) rad (continuous joints as cos, sin)."""
    out = np.empty(model.nq)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if arm.continuous[j - 1]:
            out[jm.idx_q] = math.cos(q[j - 1])
            out[jm.idx_q + 1] = math.sin(q[j - 1])
        else:
            out[jm.idx_q] = q[j - 1]
    return out


def reduced_model(arm: UrdfArm, pin: Any | None = None) -> Any:
    """Pinocchio's model of the arm as simulated (locked joints removed, payload and damping as built)
    without the gravity change: the tests' second implementation."""
    pin = pin or import_pinocchio()
    model = pin.buildModelFromUrdf(str(arm.urdf))
    if arm.locked:
        q = pin.neutral(model)
        for nm, value in arm.locked:
            q[model.joints[model.getJointId(nm)].idx_q] = value
        model = pin.buildReducedModel(model, [model.getJointId(nm) for nm, _ in arm.locked], q)
    return model


def robot_table() -> list[dict[str, Any]]:
    """The shipped arms as ``ftclab robots`` lists them: name, what, joints (moving), locked (names),
    effort (N m per joint), licence, urdf (path). ScenarioError naming the extra when it is missing."""
    if robots_root() is None:
        raise ScenarioError(f"the shipped arms need example-robot-data: {INSTALL_HINT}")
    import_pinocchio(field=None)
    rows = []
    for name, (_, what) in ROBOTS.items():
        arm = load_arm(robot=name)
        rows.append({"name": name, "what": what, "joints": arm.n, "locked": [nm for nm, _ in arm.locked],
                     "effort": arm.effort.tolist(), "licence": licence(name), "urdf": str(arm.urdf)})
    return rows
