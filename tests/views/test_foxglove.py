"""ftclab export --format foxglove: an MCAP that Foxglove and Lichtblick draw as a moving arm.

Read back only with independent readers: the official ``mcap`` reader, the official Foxglove
protobuf classes (``foxglove_schemas_protobuf``), the generic protobuf decoder of
``mcap-protobuf-support`` for the run's own signals, and the official TypeScript reader
(``@mcap/core``, tests/js). The frames are checked against the arm's own geometry: the paper's
arm by the law of cosines, the Panda by Pinocchio's forward kinematics.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("foxglove_schemas_protobuf")
pytest.importorskip("mcap_protobuf")

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms  # noqa: E402
from foxglove_schemas_protobuf.Log_pb2 import Log  # noqa: E402
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402

from ftclab.store.reader import Run  # noqa: E402
from ftclab.views.replay import arm_color  # noqa: E402
from helpers import ROOT, single_error  # noqa: E402
from store.test_mcaplog import node_check  # noqa: E402, F401  (the fixture: tests/js with @mcap/core)

FAULT = ROOT / "scenarios" / "fault.toml"
PANDA = ROOT / "scenarios" / "panda_fault.toml"
L1, TOOL = 1.0, 0.7  # m: the paper's l1 (Table 1) and a tool shorter than it, so that l1 and L cannot be swapped
#: 1.2 s: the faults switch on at 1 s (scenarios/fault.toml), so /events has onsets
DURATION = 1.2


def _messages(path: Path) -> dict[str, list[tuple[int, Any, bytes]]]:
    """topic -> [(log time ns, schema name, raw bytes)] as the official reader sees the file."""
    out: dict[str, list[tuple[int, Any, bytes]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((msg.log_time, schema.name, msg.data))
    return out


def _export(tmp: Path, scenario: Path, *sets: str) -> tuple[Run, Path, dict[str, Any]]:
    """Run ``scenario`` with ``sets`` into a fresh runs directory and export it (the CLI, in this process)."""
    from ftclab.cli import main

    runs = tmp / "runs"
    args = [a for s in sets for a in ("--set", s)]
    assert main(["run", str(scenario), *args, "--runs-dir", str(runs), "-q",
"--json"]) == 0
    (run_dir,) = [p for p in runs.iterdir() if not p.name.startswith(".")]
    target = tmp / "arm.mcap"
    assert main(["export", str(run_dir), "--format", "foxglove", "-o", str(target), "--runs-dir", str(runs),
                 "-q"]) == 0
    return Run(run_dir.name, run_dir).load(), target, _messages(target)


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> tuple[Run, Path, dict[str, Any]]:
    """The paper's fault case (three controllers), cut to DURATION, its tool TOOL long: exported once."""
    return _export(tmp_path_factory.mktemp("fox"), FAULT, f"sim.duration={DURATION}", f"plant.tool_length={TOOL}")


def _tf(messages: dict[str, Any]) -> list[tuple[int, FrameTransforms]]:
    return [(t, FrameTransforms.FromString(data)) for t, _, data in messages["/tf"]]


def _matrix(q: Any) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _compose(msg: FrameTransforms, frame: str, upto: str = "world") -> tuple[np.ndarray, np.ndarray]:
    """The pose (R, p) of ``frame`` in ``upto``, by walking the message's transforms child -> parent."""
    by_child = {tf.child_frame_id: tf for tf in msg.transforms}
    R, p = np.eye(3), np.zeros(3)
    while frame != upto:
        tf = by_child[frame]
        Rt = _matrix(tf.rotation)
        t = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
        R, p = Rt @ R, Rt @ p + t
        frame = tf.parent_frame_id
    return R, p


def _log_ns(t: np.ndarray) -> list[int]:
    return np.rint(t * 1e9).astype(np.int64).tolist()


# -------------------------------------------------------------------------------- the paper's arm


def test_channels_use_the_official_foxglove_schemas(paper: tuple[Run, Path, dict[str, Any]]) -> None:
    rd, path, msgs = paper
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None  # the summary section a seeking player reads
    schema_of = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert schema_of["/tf"] == "foxglove.FrameTransforms"
    assert schema_of["/arm"] == "foxglove.SceneUpdate"
    assert schema_of["/events"] == "foxglove.Log"
    assert {schema_of[f"/{c}/step"] for c in rd.controllers} <= {"ftclab.Step", *(
        s for s in schema_of.values() if s.startswith("ftclab.Step_"))}
    assert {ch.message_encoding for ch in summary.channels.values()} == {"protobuf"}
    # each schema is the class's own descriptor: the official class decodes every message
    for topic, cls in (("/tf", FrameTransforms), ("/arm", SceneUpdate), ("/events", Log)):
        for _, _, data in msgs[topic]:
            cls.FromString(data)


def test_tf_at_every_logged_time_with_its_own_timestamp_and_unit_quaternions(
        paper: tuple[Run, Path, dict[str, Any]]) -> None:
    rd, _, msgs = paper
    tf = _tf(msgs)
    t = rd.signals("inftsmc")["t"]
    assert [ns for ns, _ in tf] == _log_ns(t)  # one message per logged step, at its sim time
    n = 2
    for ns, msg in tf:
        # per controller: world->base, then links 1..n and the tip, for the arm and for the reference
        assert len(msg.transforms) == len(rd.controllers) * (1 + 2 * (n + 1))
        for x in msg.transforms:
            assert x.timestamp.seconds * 1_000_000_000 + x.timestamp.nanos == ns
            q = np.array([x.rotation.x, x.rotation.y, x.rotation.z, x.rotation.w])
            assert abs(np.linalg.norm(q) - 1.0) < 1e-12  # unit to rounding


def test_tip_frame_is_the_arms_forward_kinematics(paper: tuple[Run, Path, dict[str, Any]]) -> None:
    rd, _, msgs = paper
    tf = _tf(msgs)
    rows = (0, len(tf) // 3, len(tf) - 1)
    for label in rd.controllers:
        sig = rd.signals(label)
        for i in rows:
            msg = tf[i][1]
            for prefix, qname in ((f"{label}/", "q"), (f"reference/{label}/", "q_ref")):
                q1, q2 = sig[qname][i]
                R, p = _compose(msg, f"{prefix}tip", upto=f"{label}/base")
                # the law of cosines: |base->tip|² = l1² + L² + 2 l1 L cos q2; 1e-12: a few roundings of m-sized
                # values composed through a handful of transforms (doubles carry ~1e-16 relative)
                assert abs(p @ p - (L1**2 + TOOL**2 + 2 * L1 * TOOL * math.cos(q2))) < 1e-12
                # and the position itself: the arm's plane is the base's x-y, q from +x
                want = [L1 * math.cos(q1) + TOOL * math.cos(q1 + q2), L1 * math.sin(q1) + TOOL * math.sin(q1 + q2), 0]
                assert np.abs(p - want).max() < 1e-12
                assert abs(math.atan2(R[1, 0], R[0, 0]) - math.remainder(q1 + q2, 2 * math.pi)) < 1e-12
            # in the world the plane stands up: the base's y (against gravity) is the world's z
            Rb, _ = _compose(msg, f"{label}/base")
            assert np.abs(Rb @ [0, 1, 0] - [0, 0, 1]).max() < 1e-12


def test_controllers_stand_apart(paper: tuple[Run, Path, dict[str, Any]]) -> None:
    rd, _, msgs = paper
    msg = _tf(msgs)[0][1]
    bases = [_compose(msg, f"{c}/base")[1] for c in rd.controllers]
    for a, b in zip(bases, bases[1:]):
        # more than two reaches (l1 + L each way) apart, so that no two arms overlap
        assert np.linalg.norm(b - a) > 2 * (L1 + TOOL)


def test_scene_has_each_controllers_arm_in_its_colour_and_a_ghost(paper: tuple[Run, Path, dict[str, Any]]) -> None:
    rd, _, msgs = paper
    (arm,) = msgs["/arm"]
    assert arm[0] == 0  # once, at the start
    scene = SceneUpdate.FromString(arm[2])
    frames = {x.child_frame_id for x in _tf(msgs)[0][1].transforms}
    by_controller: dict[str, list[Any]] = {}
    for ent in scene.entities:
        assert ent.frame_id in frames and ent.frame_locked  # attached to a frame /tf moves
        assert not ent.lifetime.seconds and not ent.lifetime.nanos  # forever
        (kv,) = ent.metadata
        assert kv.key == "controller"
        by_controller.setdefault(kv.value, []).append(ent)
    assert list(by_controller) == rd.controllers  # one group of entities per controller, in log order
    assert len({e.id for e in scene.entities}) == len(scene.entities)
    for index, (label, ents) in enumerate(by_controller.items()):
        arm_ents = [e for e in ents if not e.id.startswith("reference/")]
        ghost = [e for e in ents if e.id.startswith("reference/")]
        # base, links 1 and 2, tip: each in its own frame
        assert {e.frame_id for e in arm_ents} == {f"{label}/{f}" for f in ("base", "link1", "link2", "tip")}
        want = tuple(c / 255 for c in arm_color(index))
        cyl = [c for e in arm_ents for c in e.cylinders]
        assert len(cyl) == 2 and all(
            np.allclose((c.color.r, c.color.g, c.color.b, c.color.a), (*want, 1.0)) for c in cyl)
        # the links' lengths: l1 and the tool
        assert sorted(round(c.size.z, 12) for c in cyl) == sorted([L1, TOOL])
        gcyl = [c for e in ghost for c in e.cylinders]
        assert len(gcyl) == 2 and all(c.color.a < 0.5 for c in gcyl)  # translucent


def test_every_signal_plots_by_name_at_its_sim_time(paper: tuple[Run, Path, dict[str, Any]]) -> None:
    rd, path, _ = paper
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        got: dict[str, list[tuple[int, Any]]] = {}
        for _, channel, msg, dec in reader.iter_decoded_messages(topics=[f"/{c}/step" for c in rd.controllers]):
            got.setdefault(channel.topic, []).append((msg.log_time, dec))
    for label in rd.controllers:
        sig = rd.signals(label)
        rows = got[f"/{label}/step"]
        assert [t for t, _ in rows] == _log_ns(sig["t"])
        for name, arr in sig.items():
            if name == "t":
                continue
            vals = np.array([list(getattr(d, name)) for _, d in rows])
            assert vals.shape == arr.shape and (vals == arr).all(), (label, name)  # bit for bit


def test_fault_onsets_are_log_messages(paper: tuple[Run, Path, dict[str, Any]]) -> None:
    rd, _, msgs = paper
    events = [(t, Log.FromString(d)) for t, _, d in msgs["/events"]]
    # two faults, each switching on once (t = 1 s) and not off, per controller
    assert len(events) == 2 * len(rd.controllers)
    for t, m in events:
        assert t == 1_000_000_000 and m.level == Log.WARNING and "active" in m.message
        assert m.timestamp.seconds == 1 and m.timestamp.nanos == 0


def test_official_typescript_reader(paper: tuple[Run, Path, dict[str, Any]], node_check: Path) -> None:
    rd, path, msgs = paper
    out = subprocess.run(["node", str(node_check), str(path)], check=True, capture_output=True, text=True,
                         timeout=120)
    res = json.loads(out.stdout)
    ix = res["indexed"]
    names = {s["name"] for s in ix["schemas"]}
    assert {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log"} <= names
    assert ix["statistics"]["messageCount"] == sum(len(v) for v in msgs.values())
    assert ix["topics"]["/tf"]["count"] == len(msgs["/tf"])
    first = ix["topics"]["/tf"]["first"]["transforms"]
    assert first[0]["parent_frame_id"] == "world" and first[0]["child_frame_id"] == f"{rd.controllers[0]}/base"
    last = ix["topics"]["/tf"]["last"]["transforms"]
    want = _tf(msgs)[-1][1].transforms
    assert [x["child_frame_id"] for x in last] == [x.child_frame_id for x in want]
    for got, x in zip(last, want):  # the same doubles, through protobufjs and JSON
        assert [got["translation"][k] for k in "xyz"] == [x.translation.x, x.translation.y, x.translation.z]
        assert [got["rotation"][k] for k in "xyzw"] == [x.rotation.x, x.rotation.y, x.rotation.z, x.rotation.w]
    assert len(ix["topics"]["/arm"]["first"]["entities"]) == len(SceneUpdate.FromString(msgs["/arm"][0][2]).entities)
    assert res["stream"]["done"] is True


def _leaves(node: Any) -> list[str]:
    return [node] if isinstance(node, str) else _leaves(node["first"]) + _leaves(node["second"])


def test_shipped_layout_names_what_the_file_has(paper: tuple[Run, Path, dict[str, Any]]) -> None:
    """docs/foxglove/ftclab-layout.json (Foxglove's layout format: configById, layout tree): every panel
    of the tree is configured, and every topic, field, joint and frame it names is in an export of
    scenarios/fault.toml."""
    rd, path, msgs = paper
    layout = json.loads((ROOT / "docs" / "foxglove" / "ftclab-layout.json").read_text())
    assert set(layout) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    panels = _leaves(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])
    kinds = {p.split("!")[0] for p in panels}
    assert kinds == {"3D", "Plot", "Log"}
    three_d = layout["configById"]["3D!arm"]
    frames = {x.parent_frame_id for x in _tf(msgs)[0][1].transforms}
    assert three_d["followTf"] in frames and three_d["followTf"] == "world"
    assert set(three_d["topics"]) <= set(msgs) and three_d["topics"]["/arm"]["visible"]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        first = {}
        for _, channel, _, dec in reader.iter_decoded_messages():
            first.setdefault(channel.topic, dec)
    plotted = set()
    for pid in panels:
        if not pid.startswith("Plot!"):
            continue
        for entry in layout["configById"][pid]["paths"]:
            topic, rest = entry["value"].split(".", 1)
            name, index = rest.rstrip("]").split("[")
            assert topic in first, entry["value"]
            assert int(index) < len(getattr(first[topic], name)), entry["value"]  # a joint the arm has
            plotted.add((name, int(index), topic))
    # e and u of both joints, for each of the three controllers
    assert plotted == {(s, j, f"/{c}/step") for s in ("e", "u") for j in (0, 1) for c in rd.controllers}
    assert layout["configById"]["Log!events"]["topicToRender"] in msgs


# -------------------------------------------------------------------------------- the Panda


@pytest.fixture(scope="module")
def panda(tmp_path_factory: pytest.TempPathFactory) -> tuple[Run, Path, dict[str, Any]]:
    pytest.importorskip("pinocchio")
    # 0.05 s: 51 logged steps are enough frames to check; two controllers give two arms
    return _export(tmp_path_factory.mktemp("foxpanda"), PANDA, "sim.duration=0.05")


def test_panda_frames_are_pinocchios_forward_kinematics(panda: tuple[Run, Path, dict[str, Any]]) -> None:
    import pinocchio as pin

    from ftclab.sim.build import build_plant
    from ftclab.sim.scenario import load_scenario
    from ftclab.sim.urdf import pinocchio_q, reduced_model

    rd, _, msgs = panda
    sc, _, _ = load_scenario(rd.path / "scenario.toml")
    arm = build_plant(sc).arm
    model = reduced_model(arm, pin)
    data = model.createData()
    tf = _tf(msgs)
    links = [model.frames[model.getFrameId(n)].name for n in
             (f.name for f in model.frames if f.type == pin.FrameType.BODY and f.parentJoint >= 1
              and f.placement.isIdentity())]
    assert len(links) == 7  # panda_link1..7, the frames the seven joints move
    for label in rd.controllers:
        sig = rd.signals(label)
        for i in (0, len(tf) - 1):
            msg = tf[i][1]
            for prefix, qname in ((f"{label}/", "q"), (f"reference/{label}/", "q_ref")):
                pin.framesForwardKinematics(model, data, pinocchio_q(arm, model, sig[qname][i]))
                _, p = _compose(msg, f"{prefix}tip", upto=f"{label}/base")
                ee = data.oMf[model.getFrameId(arm.ee_frame)]
                assert np.abs(p - ee.translation).max() < 1e-12  # the end effector, to rounding
                for link in links:  # every moving link's frame, rotation too
                    R, p = _compose(msg, f"{prefix}{link}", upto=f"{label}/base")
                    want = data.oMf[model.getFrameId(link)]
                    assert np.abs(p - want.translation).max() < 1e-12
                    assert np.abs(R - want.rotation).max() < 1e-12


def test_panda_scene_embeds_the_urdf_meshes(panda: tuple[Run, Path, dict[str, Any]]) -> None:
    rd, _, msgs = panda
    scene = SceneUpdate.FromString(msgs["/arm"][0][2])
    models = [(e.frame_id, m) for e in scene.entities for m in e.models if not e.id.startswith("reference/")]
    label = rd.controllers[0]
    mine = [(f, m) for f, m in models if f.startswith(f"{label}/")]
    # panda_link0..7 and the hand: the URDF's collision meshes (STL); the fingers are boxes/spheres or meshes
    frames = {f for f, _ in mine}
    assert {f"{label}/base", *(f"{label}/panda_link{j}" for j in range(1, 8))} <= frames
    for _, m in mine:
        # a whole binary STL: an 80-byte header, a uint32 triangle count, 50 bytes per triangle
        assert m.media_type == "model/stl"
        assert len(m.data) == 84 + 50 * int.from_bytes(m.data[80:84], "little")
        assert m.override_color
    # the hand (panda_link8 -> panda_hand: fixed joints) is drawn in link 7's frame
    assert sum(1 for f, _ in mine if f == f"{label}/panda_link7") >= 2


# -------------------------------------------------------------------------------- refusals


def test_without_the_schemas_one_line_and_exit_2(cli: Any, fault_run: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove_schemas_protobuf", None)  # import fails as if not installed
    out = tmp_path / "arm.mcap"
    code, _, err = cli("export", str(fault_run), "--format", "foxglove", "-o", out)
    assert "ftclab[foxglove]" in single_error(code, err, "--format")
    assert not out.exists()


def test_one_run_only(cli: Any, fault_run: Path, tmp_path: Path) -> None:
    code, _, err = cli("export", str(fault_run), str(fault_run.parent / "x"), "--format", "foxglove",
                       "-o", tmp_path / "a.mcap", "--runs-dir", fault_run.parent)
    single_error(code, err, "one run")


def test_output_inside_the_run_is_refused(cli: Any, fault_run: Path) -> None:
    code, _, err = cli("export", str(fault_run), "--format", "foxglove", "-o", fault_run / "arm.mcap")
    single_error(code, err, "inside the directory of a run")
    assert not (fault_run / "arm.mcap").exists()
