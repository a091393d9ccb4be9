"""What a run keeps of its sources: the user's URDF file is kept as it was parsed and simulated."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

import ftclab
from helpers import run_cli

ROOT = Path(__file__).resolve().parents[2]
SEVEN = "[0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]"  # the tilted arm has 7 moving joints (its finger is locked)


def test_a_urdf_edited_after_it_was_parsed_is_stored_as_parsed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    # Before: the run store read the file again to copy it, after the arm had been built from it: an edit
    # in between gave a run whose stored URDF (and its sha256) was not the arm it simulated.
    pytest.importorskip("pinocchio", reason="a urdf plant needs Pinocchio (ftclab[robots])")
    import ftclab.sim.urdf as urdf_mod

    urdf = tmp_path / "tilted_arm.urdf"
    original = (ROOT / "tests" / "data" / "tilted_arm.urdf").read_bytes()
    urdf.write_bytes(original)
    edited = original.replace(b'<mass value="2.5"/>', b'<mass value="2.9"/>', 1)  # a heavier first link
    assert edited != original
    real = urdf_mod.load_arm
    calls: list[int] = []

    def load_then_edit(**kw: Any) -> Any:
        arm = real(**kw)
        if not calls:  # the file changes once the arm is built, before the run is stored
            urdf.write_bytes(edited)
        calls.append(1)
        return arm

    monkeypatch.setattr(urdf_mod, "load_arm", load_then_edit)
    scenario = tmp_path / "u.toml"
    scenario.write_text(f'name = "tilted"\n[sim]\nduration = 0.1\n[plant]\nmodel = "urdf"\nurdf = "tilted_arm.urdf"\n'
                        f'[reference]\nkind = "sinusoid"\noffset = {SEVEN}\namplitude = {SEVEN}\nomega = {SEVEN}\n'
                        f'phase = {SEVEN}\n[controllers.computed_torque]\n', encoding="utf-8")
    runs = tmp_path / "runs"
    run = ftclab.run_scenario(scenario, runs_dir=runs)
    assert calls and urdf.read_bytes() == edited  # the edit happened during the run
    (entry,) = json.loads((run.path / "manifest.json").read_text())["urdf"]
    assert (run.path / entry["file"]).read_bytes() == original
    assert entry["sha256"] == hashlib.sha256(original).hexdigest()
    # and the stored copy is the arm simulated: simulated again (from the copy), the signals are the same
    monkeypatch.setattr(urdf_mod, "load_arm", real)
    code, out, err = run_cli(capsys, "rerun", run.id, "--verify", "--runs-dir", runs, "-q")
    assert code == 0 and "reproduced exactly" in out, out + err
