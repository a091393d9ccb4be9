"""The signal log of a run: every signal of every controller in one MCAP file.

File layout (``signals.mcap``)
------------------------------
* Schema 1 is ``ftclab.Step`` (protobuf, proto3, schema encoding ``"protobuf"``), embedded
  as a serialized ``FileDescriptorSet`` built in code, so any MCAP/protobuf tool can decode
  the file without ftclab. A controller with extra signals (see below) has its channel on a
  schema ``ftclab.Step_<h>``, written (ids 2, 3, ...) when its first channel is added.
* One channel per controller, topic ``/<label>/step``, message encoding ``"protobuf"``.
  One message per simulation step.
* Log time = publish time = simulated time ``t`` in integer nanoseconds from 0
  (``round(t * 1e9)``); the sequence number counts the channel's messages from 0.
* Messages live in zstd-compressed chunks. :meth:`LogWriter.flush` closes the current chunk
  and hands it to the OS, so a run that is killed loses only what came after the last flush.
  Schema and channel records are written outside chunks as soon as they are known.
* Metadata records (name -> {key: value}, strings only), e.g. ``scenario`` {"toml": ...},
  ``manifest`` {"json": ...} and ``ftclab`` {"faults": JSON list of fault labels, the
  meaning of the entries of ``faults_active``}.
* A full summary (schemas, channels, statistics, chunk and metadata indexes, summary
  offsets) and the footer are written by :meth:`LogWriter.close`.

Message ``ftclab.Step`` (proto3; every signal's unit and meaning is declared in :mod:`ftclab.sim.signals`,
listed in docs/signals.md)::

    double t = 1;                         // simulated time [s]
    repeated double q = 2;                // joint positions [rad], (n,)
    repeated double q_dot = 3;            // joint velocities [rad/s], (n,)
    repeated double q_ref = 4;            // reference positions [rad], (n,)
    repeated double q_dot_ref = 5;        // reference velocities [rad/s], (n,)
    repeated double e = 6;                // tracking error [rad], (n,)
    repeated double e_dot = 7;            // tracking error rate [rad/s], (n,)
    repeated double theta1 = 8;           // adaptive estimate 1 (controller-defined), (n_1,)
    repeated double theta2 = 9;           // adaptive estimate 2 (controller-defined), (n_2,)
    repeated double lambda_hat = 10;      // adaptive switching gain Λ̂ [1], (1,) or (n,)
    repeated double rho_hat = 11;         // estimated effectiveness ρ̂ of the primary actuators [1], (n,)
    repeated double u = 12;               // commanded torque [N m], (n,): mean over the log interval
    repeated double tau = 13;             // torque applied to the plant [N m], (n,): mean, the same way
    repeated bool faults_active = 14;     // per fault label (see metadata "ftclab"), (m,)

``u`` and ``tau`` are not samples: the message at t_k (k ≥ 1) holds their mean over the logging
interval [t_{k-1}, t_k], each RK4 step in it weighted by the quadrature (1/6, 1/3, 1/3, 1/6 of its
four stages) that integrates the state, i.e. the torque the plant received over the interval; the
message at t = 0 holds the values at t = 0. The other signals are the values at t_k. Files that
ftclab wrote before this rule logged the values at t_k (their channels have no ``tau_energy``).

All repeated fields are packed. A signal a controller does not produce is empty in every
message of its channel (and is absent from :func:`read_log`'s result).

Extra signals (``LogWriter.add_channel(label, extra=("s", "k_hat"))``, e.g. those a controller
plugin declares): the channel's message is ``ftclab.Step_<h>`` (file ``ftclab/step_<h>.proto``,
package ``ftclab``), the 14 fields above plus one packed ``repeated double <name> = 15 + i;``
per extra, in the order given::

    repeated double s = 15;               // extra signal 1, (n_s,)
    repeated double k_hat = 16;           // extra signal 2, (n_k_hat,)

A run's channels always have extras (:func:`ftclab.sim.engine.signal_names`, the order of the
fields): the controller's reading ``q_meas``, ``q_dot_meas`` [rad, rad/s] (n,) when it differs from
the truth, the law's signals that are not fields of Step, and last ``tau_energy`` (n,) [N² m² s]:
∫_0^t τ² dt per joint (τ the applied torque), by the same quadrature over every step (0 at t = 0),
from which the ``energy`` metric is read.

``h`` (:func:`extra_hash`) is the first 8 hex digits of the SHA-256 of the names joined by
commas (``"s,k_hat"``): the schema name says which extras its fields are, channels with the
same extras in the same order share one schema, and a reader checks the name against the
fields. (Each schema record is checked on its own, so even two lists with one ``h`` would be
read right.) A name is an ASCII identifier starting with a letter, not a field of Step, not
a method of protobuf messages, not twice in the list (:func:`step_schema` says the rule);
widths are fixed per channel by its first write, like the base signals'. Without extras a
channel uses ``ftclab.Step``, and the file is byte for byte what ftclab wrote before extras.

Speed: messages are hand-encoded with numpy (a structured dtype laid over the exact bytes of
the MCAP message records, i.e. opcode, record length, channel id, sequence, log/publish time
and the protobuf wire format: field tag, varint byte length, little-endian float64 values), and
decoded the same way when all messages of a run of records share one layout; anything else
(e.g. files written by other protobuf serializers) is decoded with the real protobuf class of
the channel's schema (:data:`Step`, or :func:`step_schema`'s ``message`` with extras). The
MCAP container is written and read by this module directly (it follows the
MCAP specification; the tests check the files with the official Python and TypeScript readers).
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf import message as message_mod

from ftclab.errors import LogError
from ftclab.sim import signals as sg
from ftclab.store.runstore import os_cause

__all__ = [
    "SIGNALS",
    "SCHEMA_NAME",
    "SCHEMA_DATA",
    "Step",
    "EXTRA_FIRST_FIELD",
    "StepSchema",
    "step_schema",
    "extra_hash",
    "LogWriter",
    "LogData",
    "read_log",
    "topic_for",
]

#: The per-step signals of ``ftclab.Step`` (protobuf field numbers 2..13, in this order; names, units
#: and meanings: :mod:`ftclab.sim.signals`).
SIGNALS: tuple[str, ...] = tuple(
    s.name for s in (sg.Q, sg.Q_DOT, sg.Q_REF, sg.Q_DOT_REF, sg.E, sg.E_DOT, *sg.STEP_LAW, sg.U, sg.TAU)
)
#: Field 1 of ftclab.Step, the simulated time [s].
TIME = sg.T.name

SCHEMA_NAME = "ftclab.Step"
SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"
FAULTS = sg.FAULTS_ACTIVE.name
#: The protobuf field number of a channel's first extra signal (the next ones follow: 16, 17...).
EXTRA_FIRST_FIELD = 15

_T_FIELD = 1
_FIELD_OF: dict[str, int] = {name: i + 2 for i, name in enumerate(SIGNALS)}
_FAULTS_FIELD = 14
_NAME_OF: dict[int, str] = {v: k for k, v in _FIELD_OF.items()}
# protobuf reserves field numbers 19000..19999 for itself: extras stop below them
_MAX_EXTRA = 19000 - EXTRA_FIRST_FIELD
# an extra is a protobuf field name (ASCII identifier), and must not shadow a field of ftclab.Step
_EXTRA_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_BASE_NAMES = frozenset((*SIGNALS, TIME, FAULTS))
_EXTRA_SCHEMA_RE = re.compile(r"ftclab\.Step_([0-9a-f]{8})")


def extra_hash(extra: Sequence[str]) -> str:
    """The 8 hex digits naming the schema of a list of extra signals: the start of the SHA-256
    of the names joined by commas (ASCII), in field order; e.g. ``("s", "k_hat")`` -> the
    schema ``ftclab.Step_<extra_hash(("s", "k_hat"))>``."""
    return hashlib.sha256(",".join(extra).encode("ascii")).hexdigest()[:8]


def _build_file_descriptor(extra: tuple[str, ...] = ()) -> descriptor_pb2.FileDescriptorProto:
    """Build the file descriptor of the message: ``ftclab/step.proto`` (message ``Step``) without
    extras, else ``ftclab/step_<h>.proto`` (message ``Step_<h>``, h = :func:`extra_hash`) with
    the 14 fields of Step and one packed ``repeated double`` per extra from field 15 on."""
    suffix = f"_{extra_hash(extra)}" if extra else ""
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"ftclab/step{suffix}.proto", package="ftclab", syntax="proto3"
    )
    msg = fdp.message_type.add(name=f"Step{suffix}")
    fd = descriptor_pb2.FieldDescriptorProto
    msg.field.add(name=TIME, number=_T_FIELD, type=fd.TYPE_DOUBLE, label=fd.LABEL_OPTIONAL)
    for name in SIGNALS:
        f = msg.field.add(
            name=name, number=_FIELD_OF[name], type=fd.TYPE_DOUBLE, label=fd.LABEL_REPEATED
        )
        f.options.packed = True
    f = msg.field.add(
        name=FAULTS, number=_FAULTS_FIELD, type=fd.TYPE_BOOL, label=fd.LABEL_REPEATED
    )
    f.options.packed = True
    for i, name in enumerate(extra):
        f = msg.field.add(
            name=name, number=EXTRA_FIRST_FIELD + i, type=fd.TYPE_DOUBLE, label=fd.LABEL_REPEATED
        )
        f.options.packed = True
    return fdp


@dataclass(frozen=True, eq=False)
class StepSchema:
    """The protobuf schema of a channel: ``ftclab.Step``, or ``ftclab.Step_<h>`` with extras.

    Attributes:
        extra: the extra signal names, in field order (field numbers 15, 16, ...); () for Step.
        name: the full message name, which is the MCAP schema name.
        data: the MCAP schema data, a serialized ``FileDescriptorSet`` of one file.
        message: the protobuf message class (built in code from the same descriptor).
        doubles: field number -> name of every ``repeated double`` field (2..13 and the extras).
    """

    extra: tuple[str, ...]
    name: str
    data: bytes
    message: Any
    doubles: Mapping[int, str]

    @property
    def signals(self) -> tuple[str, ...]:
        """The signal names of a message besides ``t``, in field order (faults before extras)."""
        return (*SIGNALS, FAULTS, *self.extra)


def _check_extra(extra: Any) -> tuple[str, ...]:
    if isinstance(extra, (str, bytes)) or not isinstance(extra, Sequence):
        raise ValueError(f"extra signals must be a sequence of names, got {extra!r}")
    names = tuple(extra)
    if len(names) > _MAX_EXTRA:
        raise ValueError(f"{len(names)} extra signals; at most {_MAX_EXTRA} (protobuf field numbers)")
    seen: set[str] = set()
    for name in names:
        if not isinstance(name, str) or not _EXTRA_RE.fullmatch(name):
            raise ValueError(
                f"extra signal name {name!r} is not an identifier (A-Z a-z 0-9 _, a letter first)"
            )
        if name in _BASE_NAMES:
            raise ValueError(f"extra signal name {name!r} is a field of {SCHEMA_NAME}")
        if name in _MESSAGE_API:
            raise ValueError(f"extra signal name {name!r} is a method of protobuf messages")
        if name in seen:
            raise ValueError(f"extra signal name {name!r} given twice")
        seen.add(name)
    return names


@functools.lru_cache(maxsize=256)  # a few schemas a file; reading many files reuses them
def _schema(extra: tuple[str, ...]) -> StepSchema:
    fdp = _build_file_descriptor(extra)
    pool = descriptor_pool.DescriptorPool()  # one pool a schema: a refused one leaves no trace
    try:
        pool.Add(fdp)
    except TypeError as exc:  # e.g. "a_b" and "aB" share the JSON name "aB" (proto3 refuses)
        raise ValueError(f"extra signals {list(extra)} are not valid protobuf fields: {exc}") from None
    full = f"{fdp.package}.{fdp.message_type[0].name}"
    data = descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString(deterministic=True)
    doubles = dict(_NAME_OF) | {EXTRA_FIRST_FIELD + i: n for i, n in enumerate(extra)}
    return StepSchema(
        extra=extra,
        name=full,
        data=data,
        message=message_factory.GetMessageClass(pool.FindMessageTypeByName(full)),
        doubles=doubles,
    )


def step_schema(extra: Sequence[str] = ()) -> StepSchema:
    """The schema of a channel with these extra signals (see the module docstring).

    The rule for extra signal names (a scenario layer that validates them can call this):
    an ASCII identifier starting with a letter; not a field of ``ftclab.Step``
    (:data:`SIGNALS`, ``t``, ``faults_active``); not a method of protobuf messages
    (``Clear``, ``ParseFromString``...: a field would shadow it in Python decoders); not twice;
    no two with one protobuf JSON name (``a_b`` and ``aB``, ``a_1`` and ``a1``: proto3
    refuses them).

    Raises:
        ValueError: a name or list breaking that rule (the message says which and why).
    """
    return _schema(_check_extra(extra))


_STEP = _schema(())
# A field of a generated message class shadows the method of the same name (upb): an extra called
# ParseFromString breaks every Python decoder, mcap-protobuf-support's too. (A leading "_" is
# refused by _EXTRA_RE: dunders, and "__proto__", which protobufjs drops.)
_MESSAGE_API = frozenset(
    a for a in (*dir(_STEP.message), *dir(message_mod.Message)) if not a.startswith("_")
) - _BASE_NAMES
_FILE_DESCRIPTOR = _build_file_descriptor()
#: The MCAP schema data: a serialized ``FileDescriptorSet`` holding ``ftclab/step.proto``.
SCHEMA_DATA: bytes = _STEP.data
#: The protobuf message class of ``ftclab.Step`` (built in code from the same descriptor).
Step: Any = _STEP.message

# --------------------------------------------------------------------------------------------
# MCAP container primitives (https://mcap.dev/spec)
# --------------------------------------------------------------------------------------------

MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER = 0x01
_OP_FOOTER = 0x02
_OP_SCHEMA = 0x03
_OP_CHANNEL = 0x04
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_MESSAGE_INDEX = 0x07
_OP_CHUNK_INDEX = 0x08
_OP_STATISTICS = 0x0B
_OP_METADATA = 0x0C
_OP_METADATA_INDEX = 0x0D
_OP_SUMMARY_OFFSET = 0x0E
_OP_DATA_END = 0x0F

_MSG_HEAD = 31  # opcode(1) + record length(8) + channel(2) + sequence(4) + log(8) + publish(8)
_TOPIC_RE = re.compile(r"^/([^/]+)/step$")
_INDEX_DTYPE = np.dtype([("time", "<u8"), ("offset", "<u8")])
_U8 = struct.Struct("<Q")


def topic_for(label: str) -> str:
    """The MCAP topic of a controller's channel: ``/<label>/step``."""
    return f"/{label}/step"


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


def _string_map(d: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def varint(n: int) -> bytes:
    """A protobuf varint: 7 bits a byte, low first, the high bit set on all but the last."""
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _check_metadata(name: Any, data: Any) -> dict[str, str]:
    if not isinstance(name, str) or not name:
        raise ValueError(f"metadata name must be a non-empty string, got {name!r}")
    if not isinstance(data, Mapping):
        raise ValueError(f"metadata {name!r} must be a mapping of str to str")
    out: dict[str, str] = {}
    for k, v in data.items():
        if not isinstance(k, str) or not isinstance(v, str):
            raise ValueError(f"metadata {name!r}: keys and values must be str, got {k!r}: {v!r}")
        out[k] = v
    return out


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------


@dataclass
class _Layout:
    """The fixed byte layout of one channel's message records."""

    widths: dict[str, int]  # signal -> number of values (only present signals)
    n_faults: int
    record_size: int  # bytes of one whole MCAP message record
    template: np.ndarray  # (record_size,) uint8: the constant bytes of a record
    dtype: np.dtype  # structured dtype over one record (seq, log, pub, t, signals, faults, extras)
    keys: dict[str, str]  # signal -> its field in dtype (an extra may be called "seq": prefixed)


@dataclass
class _WChannel:
    id: int
    label: str
    topic: str
    schema: StepSchema
    schema_id: int
    layout: _Layout | None = None
    count: int = 0


def _make_layout(
    channel_id: int, widths: dict[str, int], n_faults: int, extra: tuple[str, ...] = ()
) -> _Layout:
    """The record layout of a channel: fields in field-number order (t, SIGNALS, faults_active,
    extras), as protobuf serializes them; a signal of width 0 is left out."""
    names = ["seq", "log", "pub", TIME]
    formats: list[Any] = ["<u4", "<u8", "<u8", "<f8"]
    offsets = [11, 15, 23, _MSG_HEAD + 1]
    keys: dict[str, str] = {}
    payload = bytearray(b"\x09" + bytes(8))  # field 1, wire type 1 (fixed64)

    def packed(name: str, key: str, field: int, fmt: Any, nbytes: int) -> None:
        nonlocal payload
        payload += varint((field << 3) | 2) + varint(nbytes)  # wire type 2 (length-delimited)
        names.append(key)
        formats.append(fmt)
        offsets.append(_MSG_HEAD + len(payload))
        keys[name] = key
        payload += bytes(nbytes)

    for name in SIGNALS:
        n = widths.get(name, 0)
        if n:
            packed(name, name, _FIELD_OF[name], ("<f8", (n,)), 8 * n)
    if n_faults:
        packed(FAULTS, FAULTS, _FAULTS_FIELD, ("u1", (n_faults,)), n_faults)
    for i, name in enumerate(extra):
        n = widths.get(name, 0)
        if n:
            packed(name, f"+{name}", EXTRA_FIRST_FIELD + i, ("<f8", (n,)), 8 * n)
    size = _MSG_HEAD + len(payload)
    head = struct.pack("<BQH", _OP_MESSAGE, size - 9, channel_id) + bytes(20)
    template = np.frombuffer(head + bytes(payload), dtype=np.uint8)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": size})
    return _Layout(
        widths={k: v for k, v in widths.items() if v},
        n_faults=n_faults,
        record_size=size,
        template=template,
        dtype=dtype,
        keys=keys,
    )


class LogWriter:
    """Write the signal log of a run (see the module docstring for the file layout).

    Usage::

        with LogWriter(run_dir / "signals.mcap", fault_labels=["j1_loss"]) as log:
            log.add_metadata("scenario", {"toml": toml_text})
            log.add_channel("smc")
            log.add_channel("plug", extra=("s", "k_hat"))  # a plugin's own signals
            for block in blocks:                      # ~100 steps each
                log.write("smc", t, {"q": q, "u": u}, faults_active=fa)
                log.write("plug", t, {"q": q, "s": s, "k_hat": k_hat}, faults_active=fa)
                log.flush()
            log.add_metadata("manifest", {"json": manifest_json})

    Args:
        path: file to create (truncated if it exists).
        metadata: metadata records to write right away, ``{name: {key: value}}``.
        fault_labels: if given, writes the metadata record ``ftclab`` {"faults": JSON list}
            and every ``faults_active`` block must have ``len(fault_labels)`` columns.
        chunk_size: a chunk is also closed when its uncompressed size exceeds this [bytes].
        compression_level: zstd level of the chunks.

    Raises:
        LogError: the file cannot be created or written.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        fault_labels: Sequence[str] | None = None,
        chunk_size: int = 4 * 1024 * 1024,
        compression_level: int = 3,
    ) -> None:
        self.path = Path(path)
        self._chunk_size = int(chunk_size)
        self._zstd = zstandard.ZstdCompressor(level=compression_level)
        self._channels: dict[str, _WChannel] = {}
        self._schemas: dict[tuple[str, ...], tuple[int, bytes]] = {}  # extras -> (id, record)
        self._metadata_index: list[tuple[int, int, str]] = []
        self._chunk_indexes: list[bytes] = []
        self._n_messages = 0
        self._t_min: int | None = None
        self._t_max = 0
        self._pos = 0
        self._crc = 0
        self._closed = False
        self._fault_labels = None if fault_labels is None else [str(x) for x in fault_labels]
        self._reset_chunk()
        try:
            self._f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise LogError(f"cannot create signal log: {os_cause(exc)}", file=str(path)) from None
        try:  # a failure here (a full disk) must not leave the file open
            library = "ftclab.mcaplog"  # the writer's name in every file's header: a format constant, not a module path
            self._emit(MAGIC + _record(_OP_HEADER, _string("") + _string(library)))
            # ftclab.Step is schema 1 of every file, used or not (files without extras stay
            # as they were); a schema with extras follows when its first channel is added
            self._add_schema(_STEP)
            if self._fault_labels is not None:
                self.add_metadata("ftclab", {"faults": json.dumps(self._fault_labels)})
            for name, data in (metadata or {}).items():
                self.add_metadata(name, data)
        except BaseException:
            self._closed = True
            try:
                self._f.close()
            except OSError:  # its buffer cannot be flushed either: the error raised says why
                pass
            raise

    # -- context manager ----------------------------------------------------------------------
    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- public API ---------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return self._closed

    @property
    def labels(self) -> list[str]:
        """The controller labels added so far, in order."""
        return list(self._channels)

    def add_channel(self, label: str, extra: Sequence[str] = ()) -> None:
        """Add the channel ``/<label>/step`` for one controller.

        Args:
            label: the controller's label.
            extra: names of the controller's extra signals, logged besides :data:`SIGNALS`
                (e.g. ``("s", "k_hat")``); their widths are fixed by the first :meth:`write`.
                Without extras the channel's schema is ``ftclab.Step``; with them it is
                ``ftclab.Step_<h>`` (:func:`step_schema`), shared by the channels with the
                same extras in the same order.

        Raises:
            ValueError: empty label, a label with ``/``, a label added before, or an extra
                name :func:`step_schema` refuses.
        """
        self._check_open()
        if not isinstance(label, str) or not label or "/" in label:
            raise ValueError(f"controller label must be a non-empty string without '/', got {label!r}")
        if label in self._channels:
            raise ValueError(f"channel for controller {label!r} already added")
        try:
            schema = step_schema(extra)
        except ValueError as exc:
            raise ValueError(f"controller {label!r}: {exc}") from None
        schema_id = self._add_schema(schema)
        ch = _WChannel(
            id=len(self._channels) + 1,
            label=label,
            topic=topic_for(label),
            schema=schema,
            schema_id=schema_id,
        )
        self._channels[label] = ch
        self._emit(self._channel_record(ch))

    def write(
        self,
        label: str,
        t: np.ndarray,
        signals: Mapping[str, np.ndarray],
        faults_active: np.ndarray | None = None,
    ) -> None:
        """Append ``k`` steps (messages) to the channel of ``label``.

        Args:
            label: a controller added with :meth:`add_channel`.
            t: (k,) simulated time [s], finite and >= 0.
            signals: name (one of :data:`SIGNALS` or of the channel's extras) -> (k, n_i)
                float values. A signal absent from the mapping is empty in every message.
            faults_active: (k, m) bool, or None (then the field is empty).

        The set of signals, their widths ``n_i`` and ``m`` are fixed by the first write of a
        channel; later writes must match.

        Raises:
            ValueError: unknown label or signal name, wrong shapes, invalid times, or widths
                that differ from the channel's first write.
            LogError: the file cannot be written.
        """
        self._check_open()
        ch = self._channels.get(label)
        if ch is None:
            raise ValueError(f"unknown controller label {label!r}; call add_channel first")
        tt = np.asarray(t, dtype=np.float64)
        if tt.ndim != 1:
            raise ValueError(f"t must have shape (k,), got {tt.shape}")
        k = tt.shape[0]
        arrays: dict[str, np.ndarray] = {}
        extra = ch.schema.extra
        for name, value in signals.items():
            if name not in _FIELD_OF and name not in extra:
                known = ", ".join((*SIGNALS, *extra))
                raise ValueError(f"unknown signal {name!r} for {label!r}; expected one of {known}")
            a = np.asarray(value, dtype=np.float64)
            if a.ndim != 2 or a.shape[0] != k:
                raise ValueError(f"signal {name!r} must have shape (k={k}, n), got {a.shape}")
            if a.shape[1]:
                arrays[name] = a
        fa: np.ndarray | None = None
        if faults_active is not None:
            fa = np.asarray(faults_active)
            if fa.ndim != 2 or fa.shape[0] != k:
                raise ValueError(f"faults_active must have shape (k={k}, m), got {fa.shape}")
            if fa.dtype != np.bool_:
                raise ValueError(f"faults_active must be a bool array, got dtype {fa.dtype}")
            if fa.shape[1] == 0:
                fa = None
        n_faults = 0 if fa is None else fa.shape[1]
        if self._fault_labels is not None and fa is not None and n_faults != len(self._fault_labels):
            raise ValueError(
                f"faults_active has {n_faults} columns but {len(self._fault_labels)} fault labels"
            )
        widths = {name: a.shape[1] for name, a in arrays.items()}
        if ch.layout is None:
            ch.layout = _make_layout(ch.id, widths, n_faults, extra)
        elif ch.layout.widths != widths or ch.layout.n_faults != n_faults:
            raise ValueError(
                f"controller {label!r}: signals {widths} / {n_faults} faults differ from the "
                f"first write ({ch.layout.widths} / {ch.layout.n_faults} faults)"
            )
        if k == 0:
            return
        if not np.all(np.isfinite(tt)) or tt.min() < 0.0 or tt.max() * 1e9 >= 2.0**64:
            raise ValueError("t must be finite, >= 0 and < 1.8e10 s")
        log_time = np.rint(tt * 1e9).astype(np.uint64)

        lay = ch.layout
        rows = np.empty((k, lay.record_size), dtype=np.uint8)
        rows[:] = lay.template
        rec = rows.reshape(-1).view(lay.dtype)
        rec["seq"] = (np.arange(ch.count, ch.count + k, dtype=np.uint64) & 0xFFFFFFFF).astype(np.uint32)
        rec["log"] = log_time
        rec["pub"] = log_time
        rec[TIME] = tt
        keys = lay.keys
        for name, a in arrays.items():
            rec[keys[name]] = a
        if fa is not None:
            rec[FAULTS] = fa

        offsets = self._chunk_len + np.arange(k, dtype=np.uint64) * np.uint64(lay.record_size)
        self._chunk_parts.append(rows)
        self._chunk_len += rows.nbytes
        self._chunk_index.setdefault(ch.id, []).append((log_time, offsets))
        lo, hi = int(log_time.min()), int(log_time.max())
        self._chunk_start = lo if self._chunk_start is None else min(self._chunk_start, lo)
        self._chunk_end = max(self._chunk_end, hi)
        ch.count += k
        if self._chunk_len >= self._chunk_size:
            self._finalize_chunk()

    def flush(self, fsync: bool = False) -> None:
        """Close the current chunk (if it holds messages) and flush the file to the OS.

        Args:
            fsync: also ``os.fsync`` the file (survives a machine crash, not only a kill).
        """
        self._check_open()
        self._finalize_chunk()
        try:
            self._f.flush()
            if fsync:
                os.fsync(self._f.fileno())
        except OSError as exc:
            raise LogError(f"cannot write signal log: {os_cause(exc)}", file=str(self.path)) from None

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record ``name`` -> {key: value} (strings) now.

        May be called at any time before :meth:`close` (e.g. the final manifest at the end).
        A later record with the same name replaces an earlier one for :func:`read_log`.
        """
        self._check_open()
        clean = _check_metadata(name, data)
        rec = _record(_OP_METADATA, _string(name) + _string_map(clean))
        self._metadata_index.append((self._pos, len(rec), name))
        self._emit(rec)

    def close(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file (idempotent)."""
        if self._closed:
            return
        try:
            self._finalize_chunk()
            self._emit(_record(_OP_DATA_END, struct.pack("<I", self._crc)))
            summary_start = self._pos
            groups: list[tuple[int, bytes]] = [
                (_OP_SCHEMA, b"".join(rec for _, rec in self._schemas.values())),
                (_OP_CHANNEL, b"".join(self._channel_record(ch) for ch in self._channels.values())),
                (_OP_STATISTICS, self._statistics_record()),
                (_OP_CHUNK_INDEX, b"".join(self._chunk_indexes)),
                (
                    _OP_METADATA_INDEX,
                    b"".join(
                        _record(_OP_METADATA_INDEX, struct.pack("<QQ", off, ln) + _string(nm))
                        for off, ln, nm in self._metadata_index
                    ),
                ),
            ]
            summary = bytearray()
            offsets = bytearray()
            for opcode, data in groups:
                if data:
                    offsets += _record(
                        _OP_SUMMARY_OFFSET,
                        struct.pack("<BQQ", opcode, summary_start + len(summary), len(data)),
                    )
                    summary += data
            summary_offset_start = summary_start + len(summary)
            summary += offsets
            footer_head = struct.pack("<BQQQ", _OP_FOOTER, 20, summary_start, summary_offset_start)
            summary_crc = zlib.crc32(footer_head, zlib.crc32(summary))
            self._emit(bytes(summary) + footer_head + struct.pack("<I", summary_crc) + MAGIC)
            self._f.close()
        except OSError as exc:
            raise LogError(f"cannot write signal log: {os_cause(exc)}", file=str(self.path)) from None
        finally:
            self._closed = True
            if not self._f.closed:
                try:
                    self._f.close()
                except OSError:  # the buffer of a failed write cannot be flushed: LogError says why
                    pass

    # -- internals ----------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"signal log {self.path} is closed")

    def _emit(self, data: bytes | bytearray) -> None:
        try:
            self._f.write(data)
        except OSError as exc:
            raise LogError(f"cannot write signal log: {os_cause(exc)}", file=str(self.path)) from None
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _add_schema(self, schema: StepSchema) -> int:
        """The id of ``schema`` in this file; its record is written the first time."""
        known = self._schemas.get(schema.extra)
        if known is not None:
            return known[0]
        sid = len(self._schemas) + 1
        rec = _record(
            _OP_SCHEMA,
            struct.pack("<H", sid)
            + _string(schema.name)
            + _string(SCHEMA_ENCODING)
            + struct.pack("<I", len(schema.data))
            + schema.data,
        )
        self._emit(rec)
        self._schemas[schema.extra] = (sid, rec)
        return sid

    def _channel_record(self, ch: _WChannel) -> bytes:
        return _record(
            _OP_CHANNEL,
            struct.pack("<HH", ch.id, ch.schema_id)
            + _string(ch.topic)
            + _string(MESSAGE_ENCODING)
            + _string_map({}),
        )

    def _statistics_record(self) -> bytes:
        counts = b"".join(struct.pack("<HQ", ch.id, ch.count) for ch in self._channels.values())
        return _record(
            _OP_STATISTICS,
            struct.pack(
                "<QHIIIIQQ",
                self._n_messages,
                len(self._schemas),
                len(self._channels),
                0,
                len(self._metadata_index),
                len(self._chunk_indexes),
                self._t_min or 0,
                self._t_max,
            )
            + struct.pack("<I", len(counts))
            + counts,
        )

    def _reset_chunk(self) -> None:
        self._chunk_parts: list[np.ndarray] = []
        self._chunk_len = 0
        self._chunk_index: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._chunk_start: int | None = None
        self._chunk_end = 0

    def _finalize_chunk(self) -> None:
        if not self._chunk_parts:
            return
        records = b"".join(self._chunk_parts)
        compressed = self._zstd.compress(records)
        start, end = self._chunk_start or 0, self._chunk_end
        chunk = _record(
            _OP_CHUNK,
            struct.pack("<QQQI", start, end, len(records), zlib.crc32(records))
            + _string("zstd")
            + _U8.pack(len(compressed))
            + compressed,
        )
        chunk_offset = self._pos
        self._emit(chunk)
        index_start = self._pos
        index_offsets: list[tuple[int, int]] = []
        n_messages = 0
        for channel_id, parts in sorted(self._chunk_index.items()):
            times = np.concatenate([p[0] for p in parts])
            offs = np.concatenate([p[1] for p in parts])
            order = np.argsort(times, kind="stable")
            entries = np.empty(times.shape[0], dtype=_INDEX_DTYPE)
            entries["time"] = times[order]
            entries["offset"] = offs[order]
            index_offsets.append((channel_id, self._pos))
            self._emit(
                _record(
                    _OP_MESSAGE_INDEX,
                    struct.pack("<HI", channel_id, entries.nbytes) + entries.tobytes(),
                )
            )
            n_messages += times.shape[0]
        self._chunk_indexes.append(
            _record(
                _OP_CHUNK_INDEX,
                struct.pack("<QQQQ", start, end, chunk_offset, len(chunk))
                + struct.pack("<I", 10 * len(index_offsets))
                + b"".join(struct.pack("<HQ", c, o) for c, o in index_offsets)
                + _U8.pack(self._pos - index_start)
                + _string("zstd")
                + struct.pack("<QQ", len(compressed), len(records)),
            )
        )
        self._n_messages += n_messages
        self._t_min = start if self._t_min is None else min(self._t_min, start)
        self._t_max = max(self._t_max, end)
        self._reset_chunk()


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


@dataclass
class LogData:
    """The content of a signal log.

    Attributes:
        controllers: label -> {"t": (k,) float64 [s], each non-empty signal of
            :data:`SIGNALS` and each non-empty extra signal: (k, n) float64,
            "faults_active": (k, m) bool if present}. Labels in channel order; steps in file
            (= write) order.
        extra: label -> the names of the channel's extra signals declared by its schema, in
            field order (also those empty in every message, absent from ``controllers``);
            () for a channel of ``ftclab.Step``.
        metadata: name -> {key: value}; for repeated names the last record wins.
        truncated: True when the footer was missing (writer killed): the file was read up to
            its last complete record (chunk).
        path: the file that was read.
    """

    controllers: dict[str, dict[str, np.ndarray]]
    metadata: dict[str, dict[str, str]]
    truncated: bool
    path: Path
    extra: dict[str, tuple[str, ...]] = dataclass_field(default_factory=dict)

    @property
    def fault_labels(self) -> list[str] | None:
        """The fault labels from metadata ``ftclab`` / ``faults`` (columns of faults_active)."""
        raw = self.metadata.get("ftclab", {}).get("faults")
        if raw is None:
            return None
        try:
            labels = json.loads(raw)
        except ValueError:
            labels = None
        if not isinstance(labels, list) or not all(isinstance(x, str) for x in labels):
            raise LogError("metadata ftclab.faults is not a JSON list of strings", file=str(self.path))
        return labels


class _Corrupt(Exception):
    """Internal: a structural problem; turned into LogError with the file name."""


def _read_string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    raw = bytes(buf[pos : pos + n])
    if len(raw) != n:
        raise _Corrupt("string runs past its record")
    return raw.decode("utf-8"), pos + n


def _read_map(buf: bytes | memoryview, pos: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    end = pos + n
    out: dict[str, str] = {}
    while pos < end:
        k, pos = _read_string(buf, pos)
        v, pos = _read_string(buf, pos)
        out[k] = v
    if pos != end:
        raise _Corrupt("map runs past its length")
    return out, pos


def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf) or shift > 63:
            raise _Corrupt("bad varint")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7


def _wire_layout(msg: bytes, doubles: Mapping[int, str]) -> list[tuple[int, int, int, int]] | None:
    """Segments (field, header_start, payload_start, payload_end) of one encoded message whose
    packed double fields are ``doubles`` (number -> name), or None if it is not the simple form
    the fast decoder handles (each known field once, packed)."""
    segs: list[tuple[int, int, int, int]] = []
    seen: set[int] = set()
    pos, n = 0, len(msg)
    try:
        while pos < n:
            start = pos
            key, pos = _read_varint(msg, pos)
            field, wire = key >> 3, key & 7
            if field in seen:
                return None
            seen.add(field)
            if field == _T_FIELD and wire == 1:
                segs.append((field, start, pos, pos + 8))
                pos += 8
            elif (field in doubles or field == _FAULTS_FIELD) and wire == 2:
                ln, pos = _read_varint(msg, pos)
                if field != _FAULTS_FIELD and ln % 8:
                    return None
                segs.append((field, start, pos, pos + ln))
                pos += ln
            else:
                return None
    except _Corrupt:
        return None
    if pos != n:
        return None
    return segs


def _decode_fast(data: np.ndarray, schema: StepSchema) -> dict[str, np.ndarray] | None:
    """Decode (N, L) uint8 rows of encoded messages of ``schema`` sharing one layout, or return None."""
    first = data[0].tobytes()
    doubles = schema.doubles
    segs = _wire_layout(first, doubles)
    if segs is None:
        return None
    head_cols = np.concatenate(
        [np.arange(h, p, dtype=np.intp) for _, h, p, _ in segs] or [np.zeros(0, np.intp)]
    )
    if data.shape[0] > 1 and head_cols.size:
        if not (data[1:, head_cols] == data[0, head_cols]).all():
            return None
    n = data.shape[0]
    out: dict[str, np.ndarray] = {TIME: np.zeros(n, dtype=np.float64)}
    for field, _, p, e in segs:
        block = np.ascontiguousarray(data[:, p:e])
        if field == _T_FIELD:
            out[TIME] = block.view("<f8").reshape(n).astype(np.float64)
        elif field == _FAULTS_FIELD:
            if (block >= 0x80).any():  # a multi-byte varint: leave it to protobuf
                return None
            if block.shape[1]:
                out[FAULTS] = block != 0
        elif e > p:
            out[doubles[field]] = block.view("<f8").astype(np.float64)
    return out


def _decode_slow(data: list[bytes], where: str, schema: StepSchema) -> dict[str, np.ndarray]:
    """Decode encoded messages one by one with the protobuf class of ``schema``."""
    n = len(data)
    names = schema.signals
    values: dict[str, list[list[float]]] = {name: [] for name in names}
    t = np.empty(n, dtype=np.float64)
    msg = schema.message()
    for i, raw in enumerate(data):
        try:
            msg.ParseFromString(raw)
        except Exception as exc:  # google.protobuf.message.DecodeError
            raise _Corrupt(f"message {i} on {where} is not a valid {schema.name}: {exc}") from None
        t[i] = msg.t
        for name in names:
            values[name].append(list(getattr(msg, name)))
    out: dict[str, np.ndarray] = {TIME: t}
    for name, rows in values.items():
        widths = {len(r) for r in rows}
        if len(widths) > 1:
            raise _Corrupt(
                f"signal {name!r} on {where} has inconsistent lengths {sorted(widths)}"
            )
        if widths and widths != {0}:
            out[name] = np.asarray(rows, dtype=np.bool_ if name == FAULTS else np.float64)
    return out


class _Parser:
    def __init__(self, data: bytes) -> None:
        self.data = data
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, tuple[str, str, int]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.runs: dict[int, list[np.ndarray]] = {}
        self.statistics: dict[int, int] | None = None
        self.extra: dict[str, tuple[str, ...]] = {}  # label -> its schema's extras, by parse()
        self.total_in_stats: int | None = None

    # records shared by the data section and chunks
    def _simple(self, op: int, buf: bytes, p: int, end: int) -> None:
        if op == _OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", buf, p)
            name, q = _read_string(buf, p + 2)
            enc, q = _read_string(buf, q)
            (ln,) = struct.unpack_from("<I", buf, q)
            if q + 4 + ln > end:
                raise _Corrupt("schema record too short")
            self.schemas[sid] = (name, enc, bytes(buf[q + 4 : q + 4 + ln]))
        elif op == _OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", buf, p)
            topic, q = _read_string(buf, p + 4)
            enc, q = _read_string(buf, q)
            self.channels[cid] = (topic, enc, sid)

    def _message_run(self, buf: bytes, u: np.ndarray, pos: int, hi: int) -> int:
        """Collect the run of consecutive message records with the same length and channel
        starting at ``pos``; return the position after it."""
        (ln,) = _U8.unpack_from(buf, pos + 1)
        size = 9 + ln
        if ln < 22:
            raise _Corrupt(f"message record too short at offset {pos}")
        nmax = (hi - pos) // size
        rows = u[pos : pos + nmax * size].reshape(nmax, size)
        head = rows[0, :11]
        n, step = 1, 8
        while n < nmax:
            m = min(nmax, n + step)
            ok = (rows[n:m, :11] == head).all(axis=1)
            if not ok.all():
                n += int(ok.argmin())
                break
            n, step = m, step * 4
        (cid,) = struct.unpack_from("<H", buf, pos + 9)
        self.runs.setdefault(cid, []).append(rows[:n, _MSG_HEAD:])
        return pos + n * size

    def _chunk(self, buf: bytes, p: int, end: int, offset: int) -> None:
        _start, _end, usize, crc = struct.unpack_from("<QQQI", buf, p)
        comp, q = _read_string(buf, p + 28)
        (clen,) = _U8.unpack_from(buf, q)
        q += 8
        if q + clen > end:
            raise _Corrupt(f"chunk at offset {offset} is shorter than its data")
        raw = memoryview(buf)[q : q + clen]
        try:
            if comp == "zstd":
                records = zstandard.decompress(raw, usize)
            elif comp == "":
                records = bytes(raw)
            elif comp == "lz4":
                import lz4.frame  # type: ignore[import-not-found]  # optional

                records = lz4.frame.decompress(bytes(raw))
            else:
                raise _Corrupt(f"chunk at offset {offset} uses unsupported compression {comp!r}")
        except ImportError:
            raise _Corrupt("lz4 chunks need the lz4 package") from None
        except zstandard.ZstdError as exc:
            raise _Corrupt(f"chunk at offset {offset} does not decompress: {exc}") from None
        if len(records) != usize:
            raise _Corrupt(f"chunk at offset {offset} has a wrong uncompressed size")
        if crc and zlib.crc32(records) != crc:
            raise _Corrupt(f"chunk at offset {offset} fails its CRC check")
        self._records(records, 0, len(records), in_chunk=True)

    def _records(self, buf: bytes, pos: int, hi: int, in_chunk: bool) -> tuple[int, bool]:
        """Parse records in buf[pos:hi]. Returns (position reached, footer seen)."""
        u = np.frombuffer(buf, dtype=np.uint8)
        while pos + 9 <= hi:
            op = buf[pos]
            (ln,) = _U8.unpack_from(buf, pos + 1)
            p, end = pos + 9, pos + 9 + ln
            if end > hi:
                if in_chunk:
                    raise _Corrupt("record runs past the end of its chunk")
                return pos, False  # cut mid-record: truncated
            if op == _OP_MESSAGE:
                pos = self._message_run(buf, u, pos, hi)
                continue
            if op in (_OP_SCHEMA, _OP_CHANNEL):
                self._simple(op, buf, p, end)
            elif in_chunk:
                pass  # unknown record inside a chunk: skip
            elif op == _OP_CHUNK:
                self._chunk(buf, p, end, pos)
            elif op == _OP_METADATA:
                name, q = _read_string(buf, p)
                self.metadata[name], _ = _read_map(buf, q)
            elif op == _OP_STATISTICS:
                (total,) = _U8.unpack_from(buf, p)
                (ln_counts,) = struct.unpack_from("<I", buf, p + 42)
                counts = {}
                for q in range(p + 46, p + 46 + ln_counts, 10):
                    cid, cnt = struct.unpack_from("<HQ", buf, q)
                    counts[cid] = cnt
                self.statistics, self.total_in_stats = counts, total
            elif op == _OP_DATA_END:
                (crc,) = struct.unpack_from("<I", buf, p)
                if crc and zlib.crc32(memoryview(buf)[:pos]) != crc:
                    raise _Corrupt("the data section fails its CRC check")
            elif op == _OP_FOOTER:
                return end, True
            pos = end
        return pos, False

    def parse(self) -> tuple[dict[str, dict[str, np.ndarray]], bool]:
        pos, footer = self._records(self.data, len(MAGIC), len(self.data), in_chunk=False)
        truncated = not (footer and self.data[pos : pos + 8] == MAGIC)
        controllers: dict[str, dict[str, np.ndarray]] = {}
        labels: dict[int, str] = {}
        for cid, (topic, enc, sid) in sorted(self.channels.items()):
            schema = self.schemas.get(sid)
            if (
                schema is None
                or not (schema[0] == SCHEMA_NAME or _EXTRA_SCHEMA_RE.fullmatch(schema[0]))
                or schema[1] != SCHEMA_ENCODING
            ):
                got = "no schema" if schema is None else f"schema {schema[0]!r} ({schema[1] or 'none'})"
                raise _Corrupt(
                    f"channel {topic!r} has {got}, not {SCHEMA_NAME} or {SCHEMA_NAME}_<hash> (protobuf)"
                )
            if enc != MESSAGE_ENCODING:
                raise _Corrupt(f"channel {topic!r} has message encoding {enc!r}, not protobuf")
            m = _TOPIC_RE.match(topic)
            if m is None:
                raise _Corrupt(f"channel topic {topic!r} is not /<label>/step")
            if m.group(1) in controllers:
                raise _Corrupt(f"two channels for controller {m.group(1)!r}")
            labels[cid] = m.group(1)
            controllers[m.group(1)] = {TIME: np.zeros(0, dtype=np.float64)}
        schemas = {
            sid: _check_schema(self.schemas[sid][0], self.schemas[sid][2])
            for sid in sorted({sid for _, _, sid in self.channels.values()})
        }
        self.extra = {labels[cid]: schemas[sid].extra for cid, (_, _, sid) in sorted(self.channels.items())}
        unknown = set(self.runs) - set(labels)
        if unknown:
            raise _Corrupt(f"messages on unknown channel id(s) {sorted(unknown)}")
        for cid, runs in self.runs.items():
            schema = schemas[self.channels[cid][2]]
            controllers[labels[cid]] = _decode_channel(runs, topic_for(labels[cid]), schema)
        if not truncated and self.total_in_stats is not None:
            total = sum(c[TIME].shape[0] for c in controllers.values())
            if total != self.total_in_stats:
                raise _Corrupt(f"{total} messages but the summary says {self.total_in_stats}")
        if not truncated and self.statistics is not None:
            for cid, cnt in self.statistics.items():
                got = controllers[labels[cid]][TIME].shape[0] if cid in labels else 0
                if got != cnt:
                    raise _Corrupt(
                        f"channel {cid} has {got} messages but the summary says {cnt}"
                    )
        return controllers, truncated


def _check_schema(name: str, data: bytes) -> StepSchema:
    """The schema of a channel, from its MCAP schema name and data (a FileDescriptorSet).

    ``ftclab.Step``: the message ``Step`` of package ``ftclab`` must give fields 1..14 our names
    and types (other fields are left to protobuf, which skips them). ``ftclab.Step_<h>``: the
    same, plus every field from 15 on a ``repeated double``, numbered 15, 16, ... without gaps,
    and ``h`` the :func:`extra_hash` of their names; those are the channel's extras.
    """
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    except Exception:
        raise _Corrupt(f"the {name} schema is not a FileDescriptorSet") from None
    message = name.split(".", 1)[1]
    ours = {f.number: (f.name, f.type, f.label) for f in _FILE_DESCRIPTOR.message_type[0].field}
    for fd in fds.file:
        if fd.package != "ftclab":
            continue
        for mt in fd.message_type:
            if mt.name != message:
                continue
            for f in mt.field:
                if f.number in ours and ours[f.number] != (f.name, f.type, f.label):
                    raise _Corrupt(f"the embedded {name} schema differs in field {f.name!r}")
            if name == SCHEMA_NAME:
                return _STEP
            extras = sorted((f for f in mt.field if f.number >= EXTRA_FIRST_FIELD), key=lambda f: f.number)
            double = (descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
                      descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED)
            for i, f in enumerate(extras):
                if f.number != EXTRA_FIRST_FIELD + i:
                    raise _Corrupt(
                        f"the extra fields of {name} are not numbered {EXTRA_FIRST_FIELD}, "
                        f"{EXTRA_FIRST_FIELD + 1}, ... (field {f.name!r} is {f.number})"
                    )
                if (f.type, f.label) != double:
                    raise _Corrupt(f"extra field {f.name!r} of {name} is not a repeated double")
            names = tuple(f.name for f in extras)
            try:
                schema = step_schema(names)
            except ValueError as exc:
                raise _Corrupt(f"the {name} schema: {exc}") from None
            if schema.name != name:
                raise _Corrupt(f"schema {name!r} does not match its extra fields ({schema.name} expected)")
            return schema
    raise _Corrupt(f"the embedded schema does not define {name}")


def _decode_channel(runs: list[np.ndarray], where: str, schema: StepSchema) -> dict[str, np.ndarray]:
    """Decode the runs (each (N, L) uint8 message data) of one channel, merging runs of equal
    length first, and check that every signal has one width across all messages."""
    groups: list[list[np.ndarray]] = []
    for r in runs:
        if groups and groups[-1][0].shape[1] == r.shape[1]:
            groups[-1].append(r)
        else:
            groups.append([r])
    parts: list[dict[str, np.ndarray]] = []
    for g in groups:
        data = g[0] if len(g) == 1 else np.concatenate(g)
        dec = _decode_fast(data, schema)
        if dec is None:
            dec = _decode_slow([row.tobytes() for row in data], where, schema)
        parts.append(dec)
    out: dict[str, np.ndarray] = {TIME: np.concatenate([p[TIME] for p in parts])}
    for name in schema.signals:
        widths = {p[name].shape[1] if name in p else 0 for p in parts}
        if len(widths) > 1:
            raise _Corrupt(f"signal {name!r} on {where} has inconsistent lengths {sorted(widths)}")
        if widths != {0}:
            out[name] = np.concatenate([p[name] for p in parts])
    return out


def read_log(path: str | os.PathLike[str]) -> LogData:
    """Read a signal log written by :class:`LogWriter` (or any MCAP file of ftclab.Step and
    ftclab.Step_<h> channels); extra signals come back by name beside the base signals.

    A file without footer (writer killed) is read up to its last complete chunk and returned
    with ``truncated=True``.

    Raises:
        LogError: missing, unreadable or empty file; not an MCAP file; a channel whose schema
            is not ftclab.Step or a valid ftclab.Step_<h>; corrupt records; signals with
            inconsistent lengths.
    """
    from ftclab.sim.tomlinput import NotRegular, open_regular

    name = str(path)
    try:
        with os.fdopen(open_regular(path), "rb") as f:  # a FIFO named signals.mcap cannot block
            data = f.read()
    except FileNotFoundError:
        raise LogError("signal log not found", file=name) from None
    except NotRegular as exc:
        if exc.what == "a directory":
            raise LogError("signal log is a directory, not a file", file=name) from None
        raise LogError(f"signal log is {exc.reason}", file=name) from None
    except OSError as exc:
        raise LogError(f"cannot read signal log: {exc.strerror or exc}", file=name) from None
    if not data:
        raise LogError("signal log is empty", file=name)
    if data[: len(MAGIC)] != MAGIC:
        if MAGIC.startswith(data):
            raise LogError("signal log is cut inside its MCAP magic (no data)", file=name)
        raise LogError("not an MCAP file (bad magic bytes)", file=name)
    parser = _Parser(data)
    try:
        controllers, truncated = parser.parse()
    except _Corrupt as exc:
        raise LogError(f"corrupt signal log: {exc}", file=name) from None
    except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
        raise LogError(f"corrupt signal log: {type(exc).__name__}: {exc}", file=name) from None
    return LogData(
        controllers=controllers,
        metadata=parser.metadata,
        truncated=truncated,
        path=Path(path),
        extra=parser.extra,
    )
