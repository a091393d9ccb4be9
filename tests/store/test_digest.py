"""Per-channel digests (ftclab.store.digest): written in the manifest by a run, equal to the digests of
the log read back, and to hashlib's digest of the arrays' bytes written by hand."""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import numpy as np

from ftclab.store import runstore as rs
from ftclab.store.digest import ChannelDigests, array_digest, log_digests
from ftclab.store.mcaplog import read_log

ROOT = Path(__file__).resolve().parents[2]


def test_a_run_stores_one_digest_per_controller_and_logged_signal(fault_run: Path) -> None:
    manifest = rs.read_manifest(fault_run)
    log = read_log(fault_run / rs.SIGNALS_FILE)
    assert manifest["digests"] == log_digests(log.controllers)
    assert list(manifest["digests"]) == list(manifest["controllers"])
    for label, sig in log.controllers.items():
        assert set(manifest["digests"][label]) == set(sig)  # t, every logged signal, faults_active
        # the digest is sha256 of the values as little-endian float64, row-major: hashlib by hand
        e = sig["e"]
        by_hand = hashlib.sha256(b"".join(struct.pack("<d", x) for row in e.tolist() for x in row)).hexdigest()
        assert manifest["digests"][label]["e"] == "sha256:" + by_hand
        fa = sig["faults_active"]
        assert manifest["digests"][label]["faults_active"] == \
            "sha256:" + hashlib.sha256(bytes(int(b) for row in fa.tolist() for b in row)).hexdigest()


def test_the_log_copy_of_the_manifest_holds_the_digests_too(fault_run: Path) -> None:
    log = read_log(fault_run / rs.SIGNALS_FILE)
    assert json.loads(log.metadata["manifest"]["json"])["digests"] == rs.read_manifest(fault_run)["digests"]


def test_blocks_hash_like_the_whole_array() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(250) * 1e-3
    q = rng.standard_normal((250, 3))
    fa = rng.random((250, 2)) < 0.5
    d = ChannelDigests(["a", "idle"])
    for i0 in range(0, 250, 100):  # blocks of 100, 100, 50 steps, as a run hands them over
        sl = slice(i0, i0 + 100)
        d.update("a", t[sl], {"q": q[sl], "theta1": np.empty((len(t[sl]), 0))}, fa[sl])
    out = d.result()
    assert out == {"a": {"t": array_digest("t", t), "q": array_digest("q", q),
                         "faults_active": array_digest("faults_active", fa)}, "idle": {}}
    # a width-0 signal is not logged and has no digest; one changed value changes the digest
    q2 = q.copy()
    q2[137, 1] = np.nextafter(q2[137, 1], np.inf)
    assert array_digest("q", q2) != out["a"]["q"]
