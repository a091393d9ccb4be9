"""Per-channel digests of a run's signal log: one sha256 per controller × signal, kept in the manifest.

A digest is ``"sha256:<hex>"`` of the exact bytes of one logged array, in the order the steps were
logged: ``t`` (k,) as little-endian float64, every signal the controller logged (k, n) as
little-endian float64 in row-major order (step after step, joint after joint), ``faults_active``
(k, m) as one byte per entry (0 or 1). These are the values ``signals.mcap`` holds bit for bit
(:mod:`ftclab.store.mcaplog` writes float64 and bools as they are), so the digests computed while
a run writes its log (:class:`ChannelDigests`, fed the blocks the log is fed) equal those of the
arrays read back from it (:func:`log_digests`). A signal of width 0 is not logged and has no
digest; a controller that logged no step has an empty entry.

Manifest field ``digests`` (format 1, an added key: runs written before it have none)::

    "digests": {"inftsmc": {"t": "sha256:…", "q": "sha256:…", …, "faults_active": "sha256:…"}, …}

Used by ``ftclab rerun --verify`` (:mod:`ftclab.store.rerun`): two runs logged the same signals
exactly when their digests are equal, which needs neither log decoded.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ftclab.sim import signals as sg

__all__ = ["DIGESTS_KEY", "ChannelDigests", "array_bytes", "array_digest", "log_digests"]

DIGESTS_KEY = "digests"
"""The manifest key holding ``{controller label: {signal: "sha256:<hex>"}}``."""

_FAULTS = sg.FAULTS_ACTIVE.name


def array_bytes(name: str, a: Any) -> bytes | memoryview:
    """The bytes of one logged array that its digest is of (see the module docstring).

    ``name``: ``faults_active`` (bools, one byte each) or a float signal (``t``, ``q``, …: float64 LE).
    """
    arr = np.asarray(a)
    if name == _FAULTS:
        out = np.ascontiguousarray(arr, dtype=np.bool_).view(np.uint8)
    else:
        out = np.ascontiguousarray(arr, dtype="<f8")
    return memoryview(out).cast("B") if out.size else b""


def array_digest(name: str, a: Any) -> str:
    """``"sha256:<hex>"`` of :func:`array_bytes`."""
    return "sha256:" + hashlib.sha256(array_bytes(name, a)).hexdigest()


def _logged(name: str, a: Any) -> bool:
    """Whether the log holds this array: a signal of width 0 (or a 0-column faults_active) is left out."""
    arr = np.asarray(a)
    if arr.ndim == 1:  # t
        return name != _FAULTS
    return arr.ndim == 2 and arr.shape[1] > 0


class ChannelDigests:
    """Digests of the arrays a run writes to its log, fed block by block as they are written.

    Usage (what :func:`ftclab.store.runner.execute` does)::

        digests = ChannelDigests(labels)
        ...  # for each block handed to LogWriter.write(label, t, signals, faults_active):
        digests.update(label, t, signals, faults_active)
        manifest["digests"] = digests.result()

    Hashing blocks one after the other gives the digest of their concatenation (the whole array:
    blocks split the steps, and the bytes are row-major), so no block is kept.
    """

    def __init__(self, labels: Sequence[str] = ()) -> None:
        self._h: dict[str, dict[str, Any]] = {label: {} for label in labels}

    def update(self, label: str, t: Any, signals: Mapping[str, Any], faults_active: Any = None) -> None:
        """Add one block of ``k`` steps: ``t`` (k,) [s], ``signals`` name -> (k, n), ``faults_active`` (k, m) bool."""
        if np.asarray(t).shape[0] == 0:  # the log writes nothing for an empty block
            return
        hashes = self._h.setdefault(label, {})
        items: list[tuple[str, Any]] = [(sg.T.name, t), *signals.items()]
        if faults_active is not None:
            items.append((_FAULTS, faults_active))
        for name, a in items:
            if _logged(name, a):
                hashes.setdefault(name, hashlib.sha256()).update(array_bytes(name, a))

    def result(self) -> dict[str, dict[str, str]]:
        """``{label: {signal: "sha256:<hex>"}}`` of everything fed so far (labels in order)."""
        return {label: {name: "sha256:" + h.hexdigest() for name, h in hashes.items()}
                for label, hashes in self._h.items()}


def log_digests(controllers: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, str]]:
    """The digests of a decoded log (``LogData.controllers``: label -> {"t", signals, "faults_active"}).

    Equal to what :class:`ChannelDigests` computed while the log was written, when the file is intact.
    """
    out: dict[str, dict[str, str]] = {}
    for label, sig in controllers.items():
        t = np.asarray(sig.get(sg.T.name, np.empty(0)))
        out[label] = {} if t.shape[0] == 0 else {
            name: array_digest(name, a) for name, a in sig.items() if _logged(name, a)}
    return out
