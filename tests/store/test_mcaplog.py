"""Tests of the signal log (ftclab.store.mcaplog): round trip, self-description, truncation, errors.

Independent checks: the real protobuf library (the hand-encoded bytes are the canonical
encoding), the official Python MCAP reader with the generic protobuf decoder of
mcap-protobuf-support, and (if node/npm are available) the official TypeScript reader
@mcap/core with protobufjs (tests/js).
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from ftclab.errors import LogError
from ftclab.store import mcaplog
from ftclab.store.mcaplog import SCHEMA_DATA, SIGNALS, LogData, LogWriter, Step, read_log, step_schema

JS_DIR = Path(__file__).resolve().parents[1] / "js"
SRC_DIR = Path(__file__).resolve().parents[2] / "src"

# widths of the signals for the test controllers; a missing name is absent
WIDTHS = {
    "pd": {"q": 2, "q_dot": 2, "q_ref": 2, "q_dot_ref": 2, "e": 2, "e_dot": 2, "u": 2, "tau": 2},
    "smc": {name: 2 for name in SIGNALS} | {"theta1": 20, "theta2": 1},  # 160 B: 2-byte varint
    "afsmc": {name: 3 for name in SIGNALS},
}
FAULTS = ["j1_loss", "j2_bias", "sensor"]

# Controllers with extra signals (plugins): their names, in field order, and widths. "wide": 160
# bytes, a 2-byte length varint; "seq": also a column name of the writer's record dtype;
# "unused": declared but never written (empty in every message). From the 2nd extra (field 16)
# on, the field tag itself takes 2 bytes.
PLUGIN_EXTRA = ("s", "k_hat", "wide", "seq", "unused")
EXTRA_WIDTHS = {
    "pd": ((), {"q": 2, "e": 2, "u": 2}),
    "plug": (PLUGIN_EXTRA, {"q": 2, "e": 2, "u": 2, "s": 2, "k_hat": 1, "wide": 20, "seq": 3}),
    "plug_b": (PLUGIN_EXTRA, {"e": 3, "s": 3, "k_hat": 1}),  # same extras: shares plug's schema
    "rev": (("k_hat", "s"), {"q": 2, "k_hat": 1, "s": 2}),  # other order: another schema
}


def make_runs(k: int, seed: int = 0, special: bool = True) -> dict[str, dict]:
    """Random per-controller data: {"t", "signals", "faults"}; with special float values."""
    rng = np.random.default_rng(seed)
    t = np.arange(k) * 1e-3
    runs = {}
    for i, (label, widths) in enumerate(WIDTHS.items()):
        sig = {name: rng.standard_normal((k, n)) * 10.0 ** rng.integers(-300, 300, (k, n)) for name, n in widths.items()}
        if special and k >= 4:
            sig["q"][0] = [np.nan, -0.0][: sig["q"].shape[1]] + [0.0] * (sig["q"].shape[1] - 2)
            sig["q"][1, 0] = np.inf
            sig["q"][2, 0] = -np.inf
            sig["q"][3, 0] = 5e-324  # subnormal
        faults = rng.random((k, len(FAULTS))) < 0.3 if label != "pd" else None
        runs[label] = {"t": t + i * 0.0, "signals": sig, "faults": faults}
    return runs


def make_extra_runs(k: int, seed: int = 0) -> dict[str, dict]:
    """Like make_runs, for the controllers of EXTRA_WIDTHS; each run also has its "extra" names."""
    rng = np.random.default_rng(seed)
    t = np.arange(k) * 1e-3
    runs = {}
    for label, (extra, widths) in EXTRA_WIDTHS.items():
        sig = {name: rng.standard_normal((k, n)) for name, n in widths.items()}
        faults = rng.random((k, len(FAULTS))) < 0.3 if label != "pd" else None
        runs[label] = {"t": t, "signals": sig, "faults": faults, "extra": extra}
    return runs


def write_runs(path: Path, runs: dict[str, dict], block: int = 100, module=mcaplog, **kw) -> list[int]:
    """Write runs in blocks (all controllers, then flush); return the file size after each flush.
    A run with "extra" names gets a channel with those extras; ``module``: the mcaplog to use."""
    sizes = []
    w = module.LogWriter(path, fault_labels=FAULTS, **kw)
    for label, r in runs.items():
        if "extra" in r:
            w.add_channel(label, extra=r["extra"])
        else:
            w.add_channel(label)
    k = len(next(iter(runs.values()))["t"])
    for i in range(0, k, block):
        for label, r in runs.items():
            fa = None if r["faults"] is None else r["faults"][i : i + block]
            w.write(label, r["t"][i : i + block], {n: v[i : i + block] for n, v in r["signals"].items()}, fa)
        w.flush()
        sizes.append(path.stat().st_size)
    w.close()
    return sizes


def assert_bits(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype, (a.shape, b.shape, a.dtype, b.dtype)
    if a.dtype == np.float64:
        assert np.array_equal(a.view(np.uint64), b.view(np.uint64))
    else:
        assert np.array_equal(a, b)


def assert_prefix(log: LogData, runs: dict[str, dict], n: int) -> None:
    """The log holds exactly the first n steps of every run, bit for bit."""
    assert list(log.controllers) == list(runs)
    for label, r in runs.items():
        got = log.controllers[label]
        expected_keys = {"t", *r["signals"]} | ({"faults_active"} if r["faults"] is not None else set())
        assert set(got) == expected_keys
        assert_bits(got["t"], r["t"][:n])
        for name, v in r["signals"].items():
            assert_bits(got[name], v[:n].astype(np.float64))
        if r["faults"] is not None:
            assert_bits(got["faults_active"], r["faults"][:n])


@pytest.fixture(scope="module")
def runs() -> dict[str, dict]:
    return make_runs(1000)


@pytest.fixture(scope="module")
def log_file(tmp_path_factory: pytest.TempPathFactory, runs: dict[str, dict]) -> Path:
    path = tmp_path_factory.mktemp("log") / "signals.mcap"
    write_runs(path, runs, metadata={"scenario": {"toml": 'name = "x"\n'}})
    return path


# -- round trip ------------------------------------------------------------------------------


def test_schema_fields_match_signals() -> None:
    fields = {f.name: (f.number, f.is_repeated) for f in Step.DESCRIPTOR.fields}
    assert Step.DESCRIPTOR.full_name == "ftclab.Step"
    assert fields["t"][0] == 1
    assert [fields[s][0] for s in SIGNALS] == list(range(2, 14))
    assert fields["faults_active"][0] == 14
    assert len(SIGNALS) == 12 and len(fields) == 14


def test_round_trip_bit_exact(log_file: Path, runs: dict[str, dict]) -> None:
    log = read_log(log_file)
    assert not log.truncated
    assert log.path == log_file
    assert_prefix(log, runs, 1000)
    assert log.fault_labels == FAULTS
    assert log.extra == {label: () for label in runs}


def test_absent_signals_stay_absent(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    t = np.linspace(0.0, 1.0, 7)
    with LogWriter(path) as w:
        w.add_channel("only_q_u")
        w.add_channel("empty")  # never written
        w.add_channel("zero_width")
        w.write("only_q_u", t, {"q": np.ones((7, 2)), "u": np.zeros((7, 2))})
        w.write("zero_width", t, {"q": np.ones((7, 1)), "e": np.zeros((7, 0))}, np.zeros((7, 0), bool))
    log = read_log(path)
    assert set(log.controllers["only_q_u"]) == {"t", "q", "u"}
    assert set(log.controllers["zero_width"]) == {"t", "q"}
    assert set(log.controllers["empty"]) == {"t"} and log.controllers["empty"]["t"].shape == (0,)
    assert log.fault_labels is None


def test_metadata_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    toml = 'title = "Fehlertoleranz – ÄÖÜ λ"\n[plant]\nn = 2\n'
    with LogWriter(path, metadata={"scenario": {"toml": toml}}, fault_labels=["a", "b"]) as w:
        w.add_metadata("manifest", {"json": json.dumps({"status": "running"})})
        w.add_channel("c")
        w.write("c", np.array([0.0, 0.5]), {"q": np.ones((2, 1))}, np.array([[True, False], [False, True]]))
        w.flush()
        w.add_metadata("manifest", {"json": json.dumps({"status": "done"}), "extra": ""})
    log = read_log(path)
    assert log.metadata == {
        "scenario": {"toml": toml},
        "ftclab": {"faults": '["a", "b"]'},
        "manifest": {"json": '{"status": "done"}', "extra": ""},  # the last record wins
    }
    assert log.fault_labels == ["a", "b"]
    # the official reader sees every record, in order
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        names = [m.name for m in make_reader(f).iter_metadata()]
    assert names == ["ftclab", "scenario", "manifest", "manifest"]


# -- independent decoders ----------------------------------------------------------------------


def test_bytes_are_canonical_protobuf(log_file: Path, runs: dict[str, dict]) -> None:
    """Every hand-encoded message parses with the protobuf library to the written values, and
    (t != 0) is byte-identical to the library's own serialization."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with open(log_file, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            label = channel.topic.split("/")[1]
            i = counts.get(label, 0)
            counts[label] = i + 1
            r = runs[label]
            msg = Step.FromString(message.data)
            ref = Step(t=r["t"][i], **{n: v[i] for n, v in r["signals"].items()})
            if r["faults"] is not None:
                ref.faults_active.extend(r["faults"][i].tolist())
            assert msg.t == r["t"][i]
            for name in SIGNALS:
                want = r["signals"][name][i] if name in r["signals"] else np.zeros(0)
                assert_bits(np.array(getattr(msg, name), dtype=np.float64), want)
            if r["t"][i] != 0.0:
                assert message.data == ref.SerializeToString()
            assert message.log_time == message.publish_time == round(r["t"][i] * 1e9)
            assert message.sequence == i
    assert counts == {label: 1000 for label in runs}


def test_generic_protobuf_decoder(log_file: Path, runs: dict[str, dict]) -> None:
    """The file is self-describing: mcap + mcap-protobuf-support decode it with no ftclab code."""
    pytest.importorskip("mcap_protobuf", reason="mcap-protobuf-support is not installed")
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    decoded: dict[str, list] = {}
    with open(log_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 3000
        assert [c.topic for c in summary.channels.values()] == ["/pd/step", "/smc/step", "/afsmc/step"]
        assert [s.name for s in summary.schemas.values()] == ["ftclab.Step"]
        for schema, channel, _message, proto in reader.iter_decoded_messages(log_time_order=False):
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            decoded.setdefault(channel.topic.split("/")[1], []).append(proto)
    for label, r in runs.items():
        msgs = decoded[label]
        assert len(msgs) == 1000
        assert_bits(np.array([m.t for m in msgs]), r["t"])
        for name, v in r["signals"].items():
            assert_bits(np.array([list(getattr(m, name)) for m in msgs], dtype=np.float64), v)
        for name in set(SIGNALS) - set(r["signals"]):
            assert all(len(getattr(m, name)) == 0 for m in msgs)
        if r["faults"] is not None:
            assert_bits(np.array([list(m.faults_active) for m in msgs], dtype=bool), r["faults"])


def test_official_stream_reader_validates_crcs(log_file: Path) -> None:
    from mcap.records import Footer, Message
    from mcap.stream_reader import StreamReader

    with open(log_file, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)
    assert sum(isinstance(r, Message) for r in records) == 3000
    assert isinstance(records[-1], Footer)


def test_reads_files_of_the_official_writer(tmp_path: Path) -> None:
    """Schema/channels inside chunks, library serialization (t = 0 omitted): fallback decoder."""
    from mcap.writer import Writer

    path = tmp_path / "other.mcap"
    rng = np.random.default_rng(3)
    q = rng.standard_normal((50, 2))
    fa = rng.random((50, 1)) < 0.5
    t = np.arange(50) * 0.01
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("ftclab.Step", "protobuf", SCHEMA_DATA)
        cid = w.register_channel("/x/step", "protobuf", sid)
        for i in range(50):
            data = Step(t=t[i], q=q[i], faults_active=fa[i].tolist()).SerializeToString()
            w.add_message(cid, round(t[i] * 1e9), data, round(t[i] * 1e9))
            if i == 20:
                w.flush()
        w.finish()
    log = read_log(path)
    assert not log.truncated and set(log.controllers["x"]) == {"t", "q", "faults_active"}
    assert_bits(log.controllers["x"]["t"], t)
    assert_bits(log.controllers["x"]["q"], q)
    assert_bits(log.controllers["x"]["faults_active"], fa)


# -- extra signals (controller plugins) --------------------------------------------------------


@pytest.fixture(scope="module")
def extra_runs() -> dict[str, dict]:
    return make_extra_runs(1000, seed=11)


@pytest.fixture(scope="module")
def extra_file(tmp_path_factory: pytest.TempPathFactory, extra_runs: dict[str, dict]) -> Path:
    path = tmp_path_factory.mktemp("extra") / "signals.mcap"
    write_runs(path, extra_runs)
    return path


def _sha8(names: tuple[str, ...]) -> str:
    """docs/mcap.md: the schema's name is ftclab.Step_ + 8 hex digits of SHA-256("a,b,...")."""
    return hashlib.sha256(",".join(names).encode()).hexdigest()[:8]


def test_extra_schema_fields() -> None:
    schema = step_schema(("s", "k_hat"))
    assert schema.name == f"ftclab.Step_{_sha8(('s', 'k_hat'))}" == schema.message.DESCRIPTOR.full_name
    fields = [(f.name, f.number, f.is_repeated) for f in schema.message.DESCRIPTOR.fields]
    base = [(f.name, f.number, f.is_repeated) for f in Step.DESCRIPTOR.fields]
    assert fields == base + [("s", 15, True), ("k_hat", 16, True)]
    for f in schema.message.DESCRIPTOR.fields[14:]:
        assert f.type == f.TYPE_DOUBLE and f.GetOptions().packed
    assert step_schema(()).name == "ftclab.Step" and step_schema(()).data == SCHEMA_DATA


def test_extras_round_trip_bit_exact(extra_file: Path, extra_runs: dict[str, dict]) -> None:
    log = read_log(extra_file)
    assert not log.truncated and log.fault_labels == FAULTS
    assert_prefix(log, extra_runs, 1000)  # "unused" is absent, like an unwritten base signal
    assert log.extra == {label: r["extra"] for label, r in extra_runs.items()}
    assert list(log.controllers["plug"]) == ["t", "q", "e", "u", "faults_active", "s", "k_hat", "wide", "seq"]


def test_extras_share_schemas(extra_file: Path) -> None:
    """Schema 1 is ftclab.Step (the channel without extras); one schema per extras list."""
    from mcap.reader import make_reader

    with open(extra_file, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    names = {sid: s.name for sid, s in summary.schemas.items()}
    assert names == {1: "ftclab.Step", 2: f"ftclab.Step_{_sha8(PLUGIN_EXTRA)}", 3: f"ftclab.Step_{_sha8(('k_hat', 's'))}"}
    assert {c.topic: c.schema_id for c in summary.channels.values()} == {
        "/pd/step": 1, "/plug/step": 2, "/plug_b/step": 2, "/rev/step": 3}
    assert summary.statistics.schema_count == 3
    assert {s.encoding for s in summary.schemas.values()} == {"protobuf"}


def test_extras_fast_and_fallback_decoders(
    extra_file: Path, extra_runs: dict[str, dict], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Our files take the numpy decoder (the protobuf one is never called); forced onto the
    protobuf decoder, the same file gives the same values."""

    def no_slow(*args: object) -> None:
        raise AssertionError("the protobuf fallback decoder was used")

    with monkeypatch.context() as m:
        m.setattr(mcaplog, "_decode_slow", no_slow)
        assert_prefix(read_log(extra_file), extra_runs, 1000)
    with monkeypatch.context() as m:
        m.setattr(mcaplog, "_decode_fast", lambda *args: None)
        log = read_log(extra_file)
    assert_prefix(log, extra_runs, 1000)
    assert log.extra["plug"] == PLUGIN_EXTRA


def test_extras_bytes_are_canonical_protobuf(extra_file: Path, extra_runs: dict[str, dict]) -> None:
    """Each message is the protobuf library's own serialization of the written values (t != 0)."""
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with open(extra_file, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            label = channel.topic.split("/")[1]
            i = counts.get(label, 0)
            counts[label] = i + 1
            r = extra_runs[label]
            cls = step_schema(r["extra"]).message
            ref = cls(t=r["t"][i], **{n: v[i] for n, v in r["signals"].items()})
            if r["faults"] is not None:
                ref.faults_active.extend(r["faults"][i].tolist())
            if i:
                assert message.data == ref.SerializeToString(), (label, i)
            else:  # t = 0: protobuf leaves the field out, mcaplog writes it
                assert cls.FromString(message.data) == ref
    assert counts == {label: 1000 for label in extra_runs}


def test_extras_generic_protobuf_decoder(extra_file: Path, extra_runs: dict[str, dict]) -> None:
    """mcap + mcap-protobuf-support decode the extras from the embedded schemas, without ftclab."""
    pytest.importorskip("mcap_protobuf", reason="mcap-protobuf-support is not installed")
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    decoded: dict[str, list] = {}
    with open(extra_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, proto in reader.iter_decoded_messages(log_time_order=False):
            decoded.setdefault(channel.topic.split("/")[1], []).append(proto)
    for label, r in extra_runs.items():
        msgs = decoded[label]
        assert len(msgs) == 1000
        assert_bits(np.array([m.t for m in msgs]), r["t"])
        for name, v in r["signals"].items():
            assert_bits(np.array([list(getattr(m, name)) for m in msgs], dtype=np.float64), v)
        for name in set(r["extra"]) - set(r["signals"]):  # declared, never written: empty
            assert all(len(getattr(m, name)) == 0 for m in msgs)
        if r["faults"] is not None:
            assert_bits(np.array([list(m.faults_active) for m in msgs], dtype=bool), r["faults"])


def test_reads_extras_files_of_the_official_writer(tmp_path: Path) -> None:
    """The official writer, protobuf's serialization, schema and channel inside chunks."""
    from mcap.writer import Writer

    path = tmp_path / "other.mcap"
    schema = step_schema(("s", "k_hat"))
    rng = np.random.default_rng(4)
    sv, kv = rng.standard_normal((50, 3)), rng.standard_normal((50, 1))
    t = np.arange(50) * 0.01
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(schema.name, "protobuf", schema.data)
        cid = w.register_channel("/x/step", "protobuf", sid)
        for i in range(50):
            w.add_message(cid, i, schema.message(t=t[i], s=sv[i], k_hat=kv[i]).SerializeToString(), i)
        w.finish()
    log = read_log(path)
    assert set(log.controllers["x"]) == {"t", "s", "k_hat"} and log.extra == {"x": ("s", "k_hat")}
    assert_bits(log.controllers["x"]["s"], sv)
    assert_bits(log.controllers["x"]["k_hat"], kv)


def _pre_extras_mcaplog(tmp_path: Path):
    """mcaplog as committed before extra signals existed (7d44370), imported from git."""
    commit = "7d44370e085697dce5151bc47f17bb11704dd92d"
    root = SRC_DIR.parent
    try:
        src = subprocess.run(["git", "-C", str(root), "show", f"{commit}:src/ftclab/store/mcaplog.py"],
                             check=True, capture_output=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f"no git history with commit {commit[:7]} (not a clone of the repository?)")
    path = tmp_path / "mcaplog_7d44370.py"
    path.write_bytes(src)
    spec = importlib.util.spec_from_file_location("mcaplog_7d44370", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while it executes
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[spec.name]
    return module


def test_without_extras_bytes_are_unchanged(tmp_path: Path) -> None:
    """A log without extras is byte for byte what the writer before extras wrote (same data:
    several channels, an unwritten one, faults, metadata, chunks closed by flush and by size)."""
    old = _pre_extras_mcaplog(tmp_path)
    runs = make_runs(1000, seed=9)
    files = {}
    for name, module in (("old", old), ("new", mcaplog)):
        files[name] = tmp_path / f"{name}.mcap"
        # 64 KiB chunks: smc's 1000 steps overrun one within a block, so a chunk also closes by size
        write_runs(files[name], runs, module=module, chunk_size=64 * 1024, metadata={"scenario": {"toml": "a = 1"}})
    assert files["old"].read_bytes() == files["new"].read_bytes()
    with old.LogWriter(tmp_path / "o2.mcap") as a, LogWriter(tmp_path / "n2.mcap") as b:
        for w in (a, b):
            w.add_channel("never_written")
            w.add_metadata("manifest", {"json": "{}"})
    assert (tmp_path / "o2.mcap").read_bytes() == (tmp_path / "n2.mcap").read_bytes()


def test_writer_rejects_bad_extras(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with LogWriter(path) as w:
        for bad, match in [
            (("q",), "field of ftclab.Step"),
            (("t",), "field of ftclab.Step"),
            (("faults_active",), "field of ftclab.Step"),
            (("1x",), "not an identifier"),
            (("a-b",), "not an identifier"),
            (("λ",), "not an identifier"),  # a Python identifier, not a protobuf field name
            (("",), "not an identifier"),
            ((1,), "not an identifier"),
            (("s", "s"), "twice"),
            (("a_b", "aB"), "not valid protobuf fields"),  # one JSON name, "aB"
            (("a_1", "a1"), "not valid protobuf fields"),  # one JSON name, "a1"
            (("ParseFromString",), "method of protobuf messages"),  # breaks mcap-protobuf-support
            (("__proto__",), "not an identifier"),  # protobufjs drops it
            ("s", "sequence of names"),  # a str is a sequence of 1-letter names: refused
        ]:
            with pytest.raises(ValueError, match=match):
                w.add_channel("c", extra=bad)  # type: ignore[arg-type]
        assert w.labels == []  # a refused channel leaves nothing behind
        w.add_channel("c", extra=("s",))
        w.add_channel("plain")
        t = np.zeros(2)
        with pytest.raises(ValueError, match="unknown signal 'k'"):
            w.write("c", t, {"k": np.zeros((2, 1))})
        with pytest.raises(ValueError, match="unknown signal 's'"):
            w.write("plain", t, {"s": np.zeros((2, 1))})
        w.write("c", t, {"s": np.zeros((2, 1))})
        with pytest.raises(ValueError, match="differ from the first write"):
            w.write("c", t, {"s": np.zeros((2, 2))})
    log = read_log(path)
    assert log.extra == {"c": ("s",), "plain": ()}
    assert_bits(log.controllers["c"]["s"], np.zeros((2, 1)))


def test_extras_schema_must_match_its_name(tmp_path: Path) -> None:
    """A Step_<h> schema is checked: h the hash of its extras, extras repeated doubles from 15 on."""
    from google.protobuf import descriptor_pb2
    from mcap.writer import Writer

    good = step_schema(("s", "k_hat"))
    swapped = f"Step_{_sha8(('k_hat', 's'))}"  # the name of the other order's schema
    fds = descriptor_pb2.FileDescriptorSet.FromString(good.data)
    fds.file[0].message_type[0].name = swapped
    gap = descriptor_pb2.FileDescriptorSet.FromString(good.data)
    gap.file[0].message_type[0].field[-1].number = 17  # 15, 17
    typ = descriptor_pb2.FileDescriptorSet.FromString(good.data)
    typ.file[0].message_type[0].field[-1].type = descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT
    for name, data, match in [
        (f"ftclab.{swapped}", fds.SerializeToString(), "does not match its extra fields"),
        (good.name, gap.SerializeToString(), "not numbered 15, 16"),
        (good.name, typ.SerializeToString(), "not a repeated double"),
        ("ftclab.Step_0000000g", good.data, "not ftclab.Step or ftclab.Step_<hash>"),
    ]:
        path = tmp_path / "bad.mcap"
        with open(path, "wb") as f:
            w = Writer(f)
            w.start()
            cid = w.register_channel("/x/step", "protobuf", w.register_schema(name, "protobuf", data))
            w.add_message(cid, 0, b"", 0)
            w.finish()
        _log_error(path, match)


# -- truncation --------------------------------------------------------------------------------


def test_truncated_file_reads_complete_chunks(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    runs = make_runs(1000, seed=1)
    path = tmp_path / "full.mcap"
    sizes = write_runs(path, runs, block=100)
    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunk_starts = [c.chunk_start_offset for c in summary.chunk_indexes]
    chunk_ends = [c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes]
    assert len(chunk_ends) == 10
    data_end = sizes[-1]
    cuts = {8, 20, 200, chunk_starts[0], chunk_ends[0] - 1, chunk_ends[0], chunk_ends[0] + 1, sizes[0], sizes[0] + 9}
    cuts |= {(chunk_ends[3] + chunk_ends[4]) // 2, chunk_ends[7] - 1, chunk_ends[9]}
    cuts |= {data_end + 5, len(data) - 30, len(data) - 1}
    for cut in sorted(cuts):
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        log = read_log(cut_path)
        assert log.truncated, cut
        n_chunks = sum(end <= cut for end in chunk_ends)
        if n_chunks == 0:  # nothing complete yet; channels appear once their records are
            assert all(c["t"].shape == (0,) for c in log.controllers.values())
            if cut >= chunk_starts[0]:
                assert list(log.controllers) == list(runs)
            continue
        assert_prefix(log, runs, 100 * n_chunks)


def test_killed_writer(tmp_path: Path) -> None:
    """A writer process killed with SIGKILL after 5 flushed blocks (a 6th pending)."""
    path = tmp_path / "killed.mcap"
    child = textwrap.dedent(
        """
        import sys, time
        import numpy as np
        from ftclab.store.mcaplog import LogWriter
        rng = np.random.default_rng(7)
        q = rng.standard_normal((600, 2))
        w = LogWriter(sys.argv[1], metadata={"scenario": {"toml": "x = 1"}})
        w.add_channel("a")
        for i in range(6):
            w.write("a", np.arange(i * 100, i * 100 + 100) * 1e-3, {"q": q[i * 100 : i * 100 + 100]})
            if i < 5:
                w.flush()
        print("ready", flush=True)
        time.sleep(60)
        """
    )
    env = dict(os.environ, PYTHONPATH=str(SRC_DIR))
    with subprocess.Popen([sys.executable, "-c", child, str(path)], stdout=subprocess.PIPE, env=env, text=True) as proc:
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
    log = read_log(path)
    assert log.truncated and log.metadata == {"scenario": {"toml": "x = 1"}}
    q = np.random.default_rng(7).standard_normal((600, 2))
    assert_bits(log.controllers["a"]["q"], q[:500])
    assert_bits(log.controllers["a"]["t"], np.arange(500) * 1e-3)


# -- errors ------------------------------------------------------------------------------------


def _log_error(path: Path, match: str) -> LogError:
    with pytest.raises(LogError, match=match) as info:
        read_log(path)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg, msg
    return info.value


def test_missing_empty_garbage(tmp_path: Path) -> None:
    _log_error(tmp_path / "nope.mcap", "not found")
    (tmp_path / "empty.mcap").write_bytes(b"")
    _log_error(tmp_path / "empty.mcap", "empty")
    (tmp_path / "garbage.mcap").write_bytes(b"PK\x03\x04 this is not mcap at all" * 10)
    _log_error(tmp_path / "garbage.mcap", "not an MCAP file")
    (tmp_path / "short.mcap").write_bytes(b"\x89MCA")
    _log_error(tmp_path / "short.mcap", "magic")
    (tmp_path / "dir.mcap").mkdir()
    _log_error(tmp_path / "dir.mcap", "directory")


def test_wrong_schema_or_encoding(tmp_path: Path) -> None:
    from mcap.writer import Writer

    for name, schema_enc, msg_enc, match in [
        ("foo.Bar", "protobuf", "protobuf", "foo.Bar"),
        ("ftclab.Step", "jsonschema", "json", "jsonschema"),
    ]:
        path = tmp_path / f"{schema_enc}.mcap"
        with open(path, "wb") as f:
            w = Writer(f)
            w.start()
            sid = w.register_schema(name, schema_enc, b"{}")
            cid = w.register_channel("/x/step", msg_enc, sid)
            w.add_message(cid, 0, b"{}", 0)
            w.finish()
        _log_error(path, match)


def test_inconsistent_lengths(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "incons.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("ftclab.Step", "protobuf", SCHEMA_DATA)
        cid = w.register_channel("/x/step", "protobuf", sid)
        for i, n in enumerate([2, 2, 3, 2]):
            w.add_message(cid, i, Step(t=i * 1.0, q=[1.0] * n).SerializeToString(), i)
        w.finish()
    _log_error(path, "inconsistent lengths")


def test_corrupt_chunk(tmp_path: Path, log_file: Path) -> None:
    from mcap.reader import make_reader

    with open(log_file, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[2]  # type: ignore[union-attr]
    data = bytearray(log_file.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length - 40] ^= 0xFF
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(data))
    _log_error(path, "corrupt")


def test_undecodable_message(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("ftclab.Step", "protobuf", SCHEMA_DATA)
        cid = w.register_channel("/x/step", "protobuf", sid)
        w.add_message(cid, 0, b"\x12\x10\x00", 0)  # packed q claiming 16 bytes, 1 present
        w.finish()
    _log_error(path, "not a valid ftclab.Step")


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    t = np.zeros(3)
    with LogWriter(tmp_path / "w.mcap", fault_labels=["f"]) as w:
        w.add_channel("a")
        with pytest.raises(ValueError, match="already"):
            w.add_channel("a")
        for bad in ("", "a/b"):
            with pytest.raises(ValueError, match="label"):
                w.add_channel(bad)
        with pytest.raises(ValueError, match="unknown controller"):
            w.write("b", t, {})
        with pytest.raises(ValueError, match="unknown signal"):
            w.write("a", t, {"qq": np.zeros((3, 1))})
        with pytest.raises(ValueError, match="shape"):
            w.write("a", t, {"q": np.zeros(3)})
        with pytest.raises(ValueError, match="fault labels"):
            w.write("a", t, {"q": np.zeros((3, 1))}, np.zeros((3, 2), bool))
        with pytest.raises(ValueError, match="bool"):
            w.write("a", t, {"q": np.zeros((3, 1))}, np.zeros((3, 1)))
        with pytest.raises(ValueError, match=">= 0"):
            w.write("a", np.array([-1.0, 0, 1]), {"q": np.zeros((3, 1))})
        w.write("a", t, {"q": np.zeros((3, 1))})
        with pytest.raises(ValueError, match="differ from the first write"):
            w.write("a", t, {"q": np.zeros((3, 2))})
        with pytest.raises(ValueError, match="metadata"):
            w.add_metadata("x", {"k": 1})  # type: ignore[dict-item]
    assert w.closed
    with pytest.raises(ValueError, match="closed"):
        w.write("a", t, {"q": np.zeros((3, 1))})
    w.close()  # idempotent
    with pytest.raises(LogError, match="cannot create"):
        LogWriter(tmp_path / "no" / "such" / "dir.mcap")


# -- speed -------------------------------------------------------------------------------------


def test_throughput(tmp_path: Path) -> None:
    """3 controllers x 10k steps, n = 2, in blocks of 100 with a flush after each block."""
    k, n = 10_000, 2
    rng = np.random.default_rng(5)
    t = np.arange(k) * 1e-3
    data = {lab: {s: rng.standard_normal((k, n)) for s in SIGNALS} for lab in ("a", "b", "c")}
    fa = rng.random((k, 2)) < 0.5
    path = tmp_path / "speed.mcap"
    t0 = time.perf_counter()
    with LogWriter(path, fault_labels=["x", "y"]) as w:
        for lab in data:
            w.add_channel(lab)
        for i in range(0, k, 100):
            for lab, d in data.items():
                w.write(lab, t[i : i + 100], {s: v[i : i + 100] for s, v in d.items()}, fa[i : i + 100])
            w.flush()
    t_write = time.perf_counter() - t0
    t0 = time.perf_counter()
    log = read_log(path)
    t_read = time.perf_counter() - t0
    size = path.stat().st_size
    print(
        f"\nwrite {3 * k / t_write:,.0f} msg/s ({size / t_write / 1e6:.0f} MB/s), "
        f"read {3 * k / t_read:,.0f} msg/s ({size / t_read / 1e6:.0f} MB/s), {size / 1e6:.2f} MB"
    )
    assert_bits(log.controllers["c"]["tau"], data["c"]["tau"])  # speed itself is reported by make bench


# -- the official TypeScript reader --------------------------------------------------------------


@pytest.fixture(scope="module")
def node_check() -> Path:
    node, npm = shutil.which("node"), shutil.which("npm")
    if not node or not npm:
        pytest.skip("node/npm not available")
    if not (JS_DIR / "node_modules" / "@mcap" / "core").is_dir():
        try:
            subprocess.run(
                [npm, "install", "--prefix", str(JS_DIR), "--no-audit", "--no-fund", "--no-package-lock"],
                check=True,
                capture_output=True,
                timeout=300,
            )
        except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
            pytest.skip(f"npm install of tests/js failed (registry unreachable?): {exc}")
    return JS_DIR / "check_mcap.mjs"


def test_official_typescript_reader(node_check: Path, tmp_path: Path) -> None:
    runs = make_runs(500, seed=2, special=False)  # finite values: they travel as JSON numbers
    path = tmp_path / "ts.mcap"
    sizes = write_runs(path, runs, metadata={"scenario": {"toml": "a = 1"}})
    cut = tmp_path / "ts_cut.mcap"
    cut.write_bytes(path.read_bytes()[: (sizes[2] + sizes[3]) // 2])
    prefix = read_log(cut)
    out = subprocess.run(
        ["node", str(node_check), str(path), str(cut)],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    # JS prints big doubles as integers (1e20 -> 100000000000000000000): read them as floats
    res = json.loads(out.stdout, parse_int=float)
    ix = res["indexed"]
    assert ix["schemas"] == [{"id": 1, "name": "ftclab.Step", "encoding": "protobuf"}]
    assert [c["topic"] for c in ix["channels"]] == [f"/{lab}/step" for lab in runs]
    assert {c["messageEncoding"] for c in ix["channels"]} == {"protobuf"}
    assert ix["statistics"]["messageCount"] == 1500
    assert ix["statistics"]["channelMessageCounts"] == {"1": 500, "2": 500, "3": 500}
    assert ix["metadata"] == {"ftclab": {"faults": json.dumps(FAULTS)}, "scenario": {"toml": "a = 1"}}
    for label, r in runs.items():
        topic = ix["topics"][f"/{label}/step"]
        assert topic["count"] == 500 and topic["lastSequence"] == 499
        assert topic["firstLogTime"] == "0" and topic["lastLogTime"] == str(round(r["t"][-1] * 1e9))
        for idx, decoded in ((0, topic["first"]), (-1, topic["last"])):
            assert decoded["t"] == r["t"][idx]
            for name in SIGNALS:
                want = r["signals"][name][idx].tolist() if name in r["signals"] else []
                assert decoded[name] == want, (label, name)
            want_f = [] if r["faults"] is None else r["faults"][idx].tolist()
            assert decoded["faults_active"] == want_f
    assert res["stream"]["done"] is True
    assert res["stream"]["messages"] == {f"/{lab}/step": 500 for lab in runs}
    assert res["truncated"]["done"] is False
    assert res["truncated"]["messages"] == {
        f"/{lab}/step": c["t"].shape[0] for lab, c in prefix.controllers.items()
    }
    assert prefix.truncated and prefix.controllers["pd"]["t"].shape == (300,)



def test_official_typescript_reader_extras(node_check: Path, tmp_path: Path) -> None:
    """@mcap/core + protobufjs decode the extras from the schemas embedded in the file."""
    runs = make_extra_runs(300, seed=12)
    path = tmp_path / "ts_extra.mcap"
    write_runs(path, runs)
    out = subprocess.run(["node", str(node_check), str(path)], check=True, capture_output=True, text=True,
                         timeout=120)
    ix = json.loads(out.stdout, parse_int=float)["indexed"]
    assert ix["schemas"] == [
        {"id": 1, "name": "ftclab.Step", "encoding": "protobuf"},
        {"id": 2, "name": f"ftclab.Step_{_sha8(PLUGIN_EXTRA)}", "encoding": "protobuf"},
        {"id": 3, "name": f"ftclab.Step_{_sha8(('k_hat', 's'))}", "encoding": "protobuf"},
    ]
    assert [c["schemaId"] for c in ix["channels"]] == [1, 2, 2, 3]
    for label, r in runs.items():
        topic = ix["topics"][f"/{label}/step"]
        assert topic["count"] == 300
        for idx, decoded in ((0, topic["first"]), (-1, topic["last"])):
            assert decoded["t"] == r["t"][idx]
            for name in (*SIGNALS, *r["extra"]):
                want = r["signals"][name][idx].tolist() if name in r["signals"] else []
                assert decoded[name] == want, (label, name)
            assert set(decoded) == {"t", *SIGNALS, "faults_active", *r["extra"]}


def test_library_never_imports_mcap() -> None:
    """docs/mcap.md: ftclab writes and reads the container itself; `mcap` is a dev dependency
    (tests, and the bench in ftclab.dev that measured the decision), so no other module may import it."""
    import ast

    found = []
    for path in sorted((SRC_DIR / "ftclab").rglob("*.py")):
        if path.parent.name == "dev":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            found += [f"{path.relative_to(SRC_DIR)}: {n}" for n in names if n.split(".")[0] in ("mcap", "mcap_protobuf")]
    assert found == []


def test_a_fifo_named_like_a_log_is_refused_without_blocking(tmp_path: Path) -> None:
    """Opening a FIFO with no writer blocks forever: read_log must refuse it by its type first."""
    fifo = tmp_path / "signals.mcap"
    os.mkfifo(fifo)
    code = ("import sys\nfrom ftclab.store.mcaplog import read_log\nfrom ftclab.errors import LogError\n"
            f"try:\n    read_log({str(fifo)!r})\nexcept LogError as e:\n    print(e)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "signal log is not a regular file (a FIFO)" in p.stdout, p.stderr
