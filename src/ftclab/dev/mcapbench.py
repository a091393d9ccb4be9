"""Benchmark for ftclab.dev.bench: the `mcap` library against ftclab.store.mcaplog on one fault-run log.

Should ftclab write its MCAP container with the `mcap` library instead of doing it itself? The
rule (docs/mcap.md): yes if writing a fault run's log with the library costs less than 10% of that
run's wall time. Both sides write the same arrays, those of a real fault run of
scenarios/fault.toml (3 controllers x 10 s logged at 1 kHz: 30 003 messages), the way a run writes
them: per controller, blocks of 100 steps, the chunk closed and flushed after each block, zstd
level 3, chunk size 4 MiB.

- library: ``mcap.writer.Writer`` with one ``ftclab.Step`` protobuf message built and
  ``SerializeToString()``-ed per step; read back with ``mcap.reader.make_reader(...)
  .iter_messages()`` and ``ParseFromString`` into arrays;
- mcaplog: ``LogWriter`` (records encoded with numpy) and ``read_log``.

Both read-backs are checked bit for bit against the arrays written. `mcap` is a dev dependency
(``pip install -e ".[dev]"``); it is imported inside the functions that use it.
"""

from __future__ import annotations

import importlib.util
import json
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ftclab.sim import signals as sg
from ftclab.store.mcaplog import SCHEMA_DATA, SCHEMA_NAME, LogWriter, Step, read_log, topic_for

ROOT = Path(__file__).resolve().parents[3]
FAULT = ROOT / "scenarios" / "fault.toml"
BLOCK = 100  # messages per write and flush: a run's chunk_time 0.1 s at the 1 kHz log rate
CHUNK_SIZE = 4 * 1024 * 1024  # bytes, mcaplog's default; the per-block flush closes chunks first
#: The rule's threshold: the library is used if its writing costs less than this share of a run.
THRESHOLD = 0.10


@dataclass
class Channel:
    """One controller's logged arrays: t (k,) s; signals name -> (k, n); faults (k, m) bool or None."""

    t: np.ndarray
    signals: dict[str, np.ndarray]
    faults: np.ndarray | None

    def blocks(self) -> Iterator[Channel]:
        """The channel in blocks of :data:`BLOCK` steps, as a run hands them to the log."""
        for i in range(0, self.t.shape[0], BLOCK):
            j = i + BLOCK
            yield Channel(self.t[i:j], {k: v[i:j] for k, v in self.signals.items()},
                          None if self.faults is None else self.faults[i:j])


@dataclass
class FaultRun:
    """The arrays of one fault run and its fault labels; ``sim_wall`` is the simulation's wall time, s."""

    channels: dict[str, Channel]
    fault_labels: list[str]
    sim_wall: float

    @property
    def n_messages(self) -> int:
        return sum(c.t.shape[0] for c in self.channels.values())


def fault_run() -> FaultRun:
    """Simulate scenarios/fault.toml (its 3 controllers, warm kernel) and keep the logged arrays."""
    from ftclab.sim.build import build
    from ftclab.sim.scenario import load_scenario
    from ftclab.sim.session import simulate_all
    from ftclab.store.mcaplog import SIGNALS  # the core fields: the bench compares writers on those alone

    sc, ctrls, _ = load_scenario(FAULT, [])
    specs = build(sc, ctrls, str(FAULT))
    channels: dict[str, Channel] = {}
    wall = 0.0
    for out in simulate_all(specs):
        r = out.result
        assert r is not None and r.status == "ok", f"{out.label}: the fault run did not finish"
        fa = r.faults_active if r.faults_active.shape[1] else None
        channels[out.label] = Channel(r.t, {k: v for k, v in r.signals.items() if k in SIGNALS}, fa)
        wall += r.wall_time
    return FaultRun(channels, list(specs[0].fault_labels), wall)


# -- mcaplog ----------------------------------------------------------------------------------
def write_mcaplog(path: Path, run: FaultRun) -> None:
    """Write as ``ftclab run`` does: blocks of :data:`BLOCK` steps, a flush after each."""
    with LogWriter(path, fault_labels=run.fault_labels) as log:
        for label in run.channels:
            log.add_channel(label)
        for label, ch in run.channels.items():
            for b in ch.blocks():
                log.write(label, b.t, b.signals, faults_active=b.faults)
                log.flush()


def read_mcaplog(path: Path) -> dict[str, Channel]:
    log = read_log(path)
    return {label: Channel(d[sg.T.name], {k: v for k, v in d.items() if k not in (sg.T.name, sg.FAULTS_ACTIVE.name)},
                           d.get(sg.FAULTS_ACTIVE.name))
            for label, d in log.controllers.items()}


# -- the mcap library, one protobuf message per step --------------------------------------------
def _library_writer(path: Path, run: FaultRun, messages: Callable[[Channel], Iterator[tuple[int, bytes]]]) -> None:
    """The library's writer set up as mcaplog's file is (schema, one channel per controller, zstd chunks,
    the fault labels), fed ``messages(block)``: (log time ns, payload) per step; a flush per block."""
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        w.start(library="ftclab.dev.mcapbench")
        schema = w.register_schema(SCHEMA_NAME, "protobuf", SCHEMA_DATA)
        ids = {label: w.register_channel(topic_for(label), "protobuf", schema) for label in run.channels}
        w.add_metadata("ftclab", {"faults": json.dumps(run.fault_labels)})
        for label, ch in run.channels.items():
            cid, seq = ids[label], 0
            for b in ch.blocks():
                for ns, data in messages(b):
                    w.add_message(cid, log_time=ns, data=data, publish_time=ns, sequence=seq)
                    seq += 1
                w.flush()
        w.finish()


def write_library(path: Path, run: FaultRun) -> None:
    """Write with the library the way its user would: one protobuf message built and serialized per step."""

    def messages(b: Channel) -> Iterator[tuple[int, bytes]]:
        # one tolist() per block: per-element numpy scalars would only be slower
        cols = {k: v.tolist() for k, v in b.signals.items()}
        if b.faults is not None:
            cols[sg.FAULTS_ACTIVE.name] = b.faults.tolist()
        for i, ti in enumerate(b.t.tolist()):
            yield round(ti * 1e9), Step(t=ti, **{k: c[i] for k, c in cols.items()}).SerializeToString()

    _library_writer(path, run, messages)


def _payloads(ch: Channel) -> np.ndarray:
    """(k, L) uint8: each row one step's ``ftclab.Step`` wire bytes, encoded for all steps at once.

    The same canonical encoding as mcaplog's (t always present, packed fields in field order), so
    the library's container is measured with payloads that cost next to nothing.
    """
    from ftclab.store.mcaplog import SIGNALS

    names, formats, offsets, head = [sg.T.name], ["<f8"], [1], bytearray(b"\x09" + bytes(8))
    fields = [(name, 2 + i, ch.signals.get(name)) for i, name in enumerate(SIGNALS)]
    fields.append((sg.FAULTS_ACTIVE.name, 14, ch.faults))
    for name, number, a in fields:
        if a is None or a.shape[1] == 0:
            continue
        size = a.shape[1] * (8 if a.dtype == np.float64 else 1)
        assert size < 16384, "the length varint is written on at most 2 bytes"
        head += bytes([number << 3 | 2]) + (bytes([size]) if size < 128 else bytes([size & 0x7F | 0x80, size >> 7]))
        names.append(name)
        formats.append(("<f8" if a.dtype == np.float64 else "u1", (a.shape[1],)))
        offsets.append(len(head))
        head += bytes(size)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": len(head)})
    rows = np.empty((ch.t.shape[0], len(head)), dtype=np.uint8)
    rows[:] = np.frombuffer(bytes(head), dtype=np.uint8)
    rec = rows.reshape(-1).view(dtype)
    rec[sg.T.name] = ch.t
    for name, _, a in fields:
        if name in names:
            rec[name] = a
    return rows


def write_library_numpy(path: Path, run: FaultRun) -> None:
    """The library's container with payloads encoded by numpy per block: its own cost alone."""

    def messages(b: Channel) -> Iterator[tuple[int, bytes]]:
        data = _payloads(b).tobytes()
        size = len(data) // b.t.shape[0]
        for j, ns in enumerate(np.rint(b.t * 1e9).astype(np.uint64).tolist()):
            yield ns, data[j * size:(j + 1) * size]

    _library_writer(path, run, messages)


def read_library(path: Path) -> dict[str, Channel]:
    """Read back with the library, one ``ParseFromString`` per message, into arrays per controller."""
    from mcap.reader import make_reader

    per: dict[str, tuple[list[float], dict[str, list]]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            msg = Step()
            msg.ParseFromString(message.data)
            if channel.topic not in per:
                per[channel.topic] = ([], {})
            ts, cols = per[channel.topic]
            ts.append(msg.t)
            for fd, values in msg.ListFields():
                if fd.name != sg.T.name:
                    cols.setdefault(fd.name, []).extend(values)
    out: dict[str, Channel] = {}
    for topic, (ts, cols) in per.items():
        k = len(ts)
        arrays = {name: np.array(v).reshape(k, -1) for name, v in cols.items()}
        fa = arrays.pop(sg.FAULTS_ACTIVE.name, None)
        out[topic.split("/")[1]] = Channel(np.array(ts), arrays, fa)
    return out


# -- the bench ----------------------------------------------------------------------------------
def _check(got: dict[str, Channel], run: FaultRun, who: str) -> None:
    """The read-back must hold the written arrays bit for bit."""
    def same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
        if a is None or b is None:
            return a is b
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.tobytes() == b.astype(a.dtype).tobytes()

    for label, ch in run.channels.items():
        g = got.get(label)
        ok = (g is not None and same(g.t, ch.t) and same(g.faults, ch.faults)
              and g.signals.keys() == ch.signals.keys()
              and all(same(g.signals[k], v) for k, v in ch.signals.items()))
        if not ok:
            raise RuntimeError(f"{who}: {label} does not read back as written")


def _best(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def read_library_container(path: Path) -> dict[str, bytes]:
    """The library's reader alone: every message's bytes, joined per topic (no protobuf decoding)."""
    from mcap.reader import make_reader

    per: dict[str, list[bytes]] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            per.setdefault(channel.topic, []).append(message.data)
    return {topic: b"".join(parts) for topic, parts in per.items()}


def mcap_bench(run_wall: float | None = None, repeat: int = 5) -> list[tuple[str, float, str]]:
    """Rows (name, value, unit) of the library-vs-mcaplog bench, each time the best of ``repeat``.

    ``run_wall``: a warm ``ftclab run scenarios/fault.toml`` wall time, s (``cli.run_fault_warm``);
    without it, the warm simulation of the 3 controllers plus the mcaplog write stands in for it
    (smaller: no process start-up, imports or run directory). Shares are of that wall time, in %.
    ``mcap.decision`` applies the rule to the per-message library writer: 1 = library, 0 = mcaplog.
    """
    if importlib.util.find_spec("mcap") is None:
        raise RuntimeError('the MCAP bench needs `mcap`, of the dev extra: pip install -e ".[dev]"')
    run = fault_run()
    if run_wall is None:  # the first simulation above may have loaded or compiled the kernel
        run.sim_wall = min(fault_run().sim_wall for _ in range(3))
    n = run.n_messages
    with tempfile.TemporaryDirectory(prefix="ftclab-mcapbench-") as tmp:
        lib, raw, own = (Path(tmp) / f"{name}.mcap" for name in ("library", "library_numpy", "mcaplog"))
        write = {"library": _best(lambda: write_library(lib, run), repeat),
                 "library_numpy": _best(lambda: write_library_numpy(raw, run), repeat),
                 "mcaplog": _best(lambda: write_mcaplog(own, run), repeat)}
        read = {"library": _best(lambda: read_library(lib), repeat),
                "library_container": _best(lambda: read_library_container(lib), repeat),
                "mcaplog": _best(lambda: read_mcaplog(own), repeat)}
        _check(read_library(lib), run, "mcap library")
        _check(read_library(raw), run, "mcap library reading its numpy-encoded file")
        _check(read_mcaplog(own), run, "mcaplog")
        _check(read_mcaplog(lib), run, "mcaplog reading the library's file")
        sizes = {"library": lib.stat().st_size / 1e6, "mcaplog": own.stat().st_size / 1e6}
    wall = run_wall if run_wall is not None else run.sim_wall + write["mcaplog"]
    rows: list[tuple[str, float, str]] = [
        ("mcap.messages", float(n), "msg"),
        ("mcap.run_wall" if run_wall is not None else "mcap.run_wall (simulate_all + mcaplog write)", wall, "s"),
    ]
    for op, times in (("write", write), ("read", read)):
        for who, t in times.items():
            rows += [(f"mcap.{op}_{who}", t, "s"), (f"mcap.{op}_{who}_rate", n / t, "msg/s"),
                     (f"mcap.{op}_{who}_share", 100 * t / wall, "% of run")]
        rows.append((f"mcap.{op}_library_over_mcaplog", times["library"] / times["mcaplog"], "x"))
    rows += [(f"mcap.size_{who}", size, "MB") for who, size in sizes.items()]
    rows.append(("mcap.decision", float(write["library"] < THRESHOLD * wall), "1 = library, 0 = mcaplog"))
    return rows


def main(argv: list[str] | None = None) -> int:
    """``python -m ftclab.dev.mcapbench [RUN_WALL_S]``: this bench alone (``make bench`` runs it too)."""
    argv = sys.argv[1:] if argv is None else argv
    run_wall = float(argv[0]) if argv else None
    for name, value, unit in mcap_bench(run_wall):
        print(f"  {name:<44} {value:>10.3f} {unit}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
