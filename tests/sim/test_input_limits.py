"""Bounded input and the validation gaps (issue "Hardening", items 5 and 6).

Scenario and sweep files are stat-checked before they are opened (a FIFO with no writer would block
``open``, ``/dev/zero`` never ends), read up to 1 MiB, and their TOML is scanned for nesting before
tomllib parses it (tomllib recurses per bracket, and a dotted key of n parts costs it n² memory).
``--set`` keys have at most 32 parts and no negative index; validation refuses a run of more than
1e10 steps, which ``run`` would not survive (1e-300 s steps overflow the kernel's int64 counters).

Cases that would hang or eat memory on a regression run the CLI in a subprocess with a timeout and
an address-space limit, so a failing test fails instead of taking the machine down.
"""

from __future__ import annotations

import os
import resource
import subprocess
from pathlib import Path

import pytest

from ftclab.cli import main
from ftclab.errors import ScenarioError
from ftclab.sim.scenario import MAX_DEPTH, MAX_FILE_BYTES, read_toml, set_override, toml_limit_error
from helpers import ftclab_process, single_error

ROOT = Path(__file__).resolve().parents[2]
FAULT = ROOT / "scenarios" / "fault.toml"
SWEEP = ROOT / "scenarios" / "sweeps" / "fault_time.toml"


def _one_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run the CLI in-process; it must exit 2 with exactly one ``error:`` line, which is returned."""
    code = main(argv)
    return single_error(code, capsys.readouterr().err)


def _limit_memory() -> None:
    # 2 GB of address space: plenty for validate (it needs no numba), far below what the old
    # readers took (/dev/zero grew ~450 MB/s, a 100k-part dotted key > 5.6 GB).
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """``python -m ftclab ARGS`` in a subprocess, bounded in time and memory (a hang fails the test)."""
    return ftclab_process(*args, env={"COLUMNS": "100"}, timeout=timeout, preexec_fn=_limit_memory)


def _one_line(p: subprocess.CompletedProcess[str]) -> str:
    return single_error(p.returncode, p.stderr)


# ----------------------------------------------------------------------------- item 5: what a file is


def test_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)  # no writer: open() without O_NONBLOCK would block forever
    line = _one_line(_cli("validate", str(fifo)))
    assert line == f"error: {fifo}: is a FIFO, not a scenario file"


def test_fifo_as_sweep_file(tmp_path: Path) -> None:
    fifo = tmp_path / "sw.toml"
    os.mkfifo(fifo)
    line = _one_line(_cli("sweep", str(fifo), "--dry-run", "--runs-dir", str(tmp_path / "runs")))
    assert line == f"error: {fifo}: is a FIFO, not a sweep file"


def test_dev_zero_is_refused() -> None:
    line = _one_line(_cli("run", "/dev/zero", "--runs-dir", "/nonexistent-ftclab-runs"))
    assert line == "error: /dev/zero: is a character device, not a scenario file"


def test_directory(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert _one_error(capsys, ["validate", str(tmp_path)]) == f"error: {tmp_path}: is a directory, not a scenario file"


def _padded(path: Path, size: int) -> Path:
    """The paper's fault scenario padded with a comment to exactly ``size`` bytes (valid TOML)."""
    text = FAULT.read_bytes() + b"\n#"
    path.write_bytes(text + b"x" * (size - len(text) - 1) + b"\n")
    assert path.stat().st_size == size
    return path


def test_larger_than_1_mib(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    big = _padded(tmp_path / "big.toml", 2 << 20)
    line = _one_error(capsys, ["validate", str(big)])
    assert line == (f"error: {big}: is larger than 1 MiB (2097152 bytes), the most ftclab reads from a "
                    "scenario file")


def test_exactly_1_mib_is_read(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    ok = _padded(tmp_path / "ok.toml", MAX_FILE_BYTES)
    assert main(["validate", str(ok)]) == 0, capsys.readouterr().err
    assert capsys.readouterr().out.startswith(f"OK {ok}: fault,")
    # One byte more is refused: the limit is the documented 1 MiB, not roughly it.
    over = _padded(tmp_path / "over.toml", MAX_FILE_BYTES + 1)
    assert "is larger than 1 MiB (1048577 bytes)" in _one_error(capsys, ["validate", str(over)])


def test_sweep_file_larger_than_1_mib(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    big = tmp_path / "sw.toml"
    big.write_bytes(SWEEP.read_bytes() + b"\n#" + b"x" * (2 << 20) + b"\n")
    line = _one_error(capsys, ["sweep", str(big), "--dry-run", "--runs-dir", str(tmp_path / "runs")])
    assert line.startswith(f"error: {big}: is larger than 1 MiB (") and line.endswith("from a sweep file")


# ----------------------------------------------------------------------------- item 5: nesting


def test_100k_nested_arrays(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    f = tmp_path / "deep.toml"
    f.write_text('name = "x"\nv = ' + "[" * 100_000 + "]" * 100_000 + "\n")  # was a RecursionError, exit 1
    assert _one_error(capsys, ["validate", str(f)]) == f"error: {f}: line 2: nests more than 32 levels deep"


def test_5000_nested_inline_tables(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    f = tmp_path / "deep.toml"
    f.write_text("v = " + "{a = " * 5000 + "1" + "}" * 5000 + "\n")
    assert _one_error(capsys, ["run", str(f)]) == f"error: {f}: line 1: nests more than 32 levels deep"


def test_1000_part_dotted_key(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    f = tmp_path / "key.toml"
    f.write_text(".".join(["k"] * 1000) + " = 1\n")
    assert _one_error(capsys, ["validate", str(f)]) == f"error: {f}: line 1: a dotted key of more than 32 parts"


def test_100k_part_dotted_key_is_quick(tmp_path: Path) -> None:
    f = tmp_path / "key.toml"
    f.write_text("[t]\n" + ".".join(["k"] * 100_000) + " = 1\n")  # tomllib took > 5.6 GB for this
    assert _one_line(_cli("validate", str(f))) == f"error: {f}: line 2: a dotted key of more than 32 parts"


def test_depth_limit_is_exact(tmp_path: Path) -> None:
    """A value 32 keys and indices deep is read, 33 is not: arrays, inline tables and dotted keys alike."""
    f = tmp_path / "d.toml"
    for inner, outer in (("[", "]"), ("{a = ", "}")):
        f.write_text("v = " + inner * (MAX_DEPTH - 1) + "1" + outer * (MAX_DEPTH - 1) + "\n")
        read_toml(f)  # the path to 1: v and 31 indices or keys
        f.write_text("v = " + inner * MAX_DEPTH + "1" + outer * MAX_DEPTH + "\n")
        with pytest.raises(ScenarioError, match="nests more than 32 levels"):
            read_toml(f)
    f.write_text(".".join(["k"] * MAX_DEPTH) + " = 1\n")
    read_toml(f)
    f.write_text(".".join(["k"] * (MAX_DEPTH + 1)) + " = 1\n")
    with pytest.raises(ScenarioError, match="a dotted key of more than 32 parts"):
        read_toml(f)


def test_depth_adds_up_across_headers_and_keys(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """Each key within its limit, together too deep: the parsed data is checked as well."""
    f = tmp_path / "d.toml"
    f.write_text("[" + ".".join(["a"] * 20) + "]\n" + ".".join(["b"] * 20) + " = 1\n")
    assert _one_error(capsys, ["validate", str(f)]) == (
        f"error: {f}: nests more than 32 levels deep (tables, arrays and dotted keys)")


@pytest.mark.parametrize("text", [
    'x = "[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[a.b.c.d.e.f.g.h.i.j.k.l.m.n.o.p.q.r.s.t.u.v.w.x.y.z.a.b.c.d.e.f.g"',
    "x = '{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{'",
    'x = """\n' + "[" * 40 + '\\""" still in the string\n"""',
    "x = '''\n" + "{" * 40 + "\n'''",
    "# " + "[" * 40 + "." * 40,
    "x = [" + "1.5, " * 1000 + "]",
    "x = 1979-05-27T07:32:00.999999-07:00",
])
def test_brackets_and_dots_in_strings_comments_and_values_do_not_count(text: str) -> None:
    assert toml_limit_error(text) is None


def test_scan_is_linear_on_unterminated_strings(tmp_path: Path) -> None:
    """A 1 MiB line of unterminated strings: a regex that fails after scanning to the end of the line
    at every quote took minutes; validate answers at once (the syntax error, exit 2)."""
    for unit in ('"\\', '"""\\', "'''x", "'x"):
        f = tmp_path / "s.toml"
        f.write_text("x = " + unit * ((MAX_FILE_BYTES - 8) // len(unit)))
        line = _one_line(_cli("validate", str(f), timeout=60))
        assert line.startswith(f"error: {f}: TOML syntax error:"), line


# ----------------------------------------------------------------------------- item 5: --set keys and values


def test_set_key_parts(capsys: pytest.CaptureFixture[str]) -> None:
    key = ".".join(["k"] * 100_000)
    line = _one_error(capsys, ["validate", str(FAULT), "--set", f"{key}=1"])
    # The key is cut in the message (at 200 characters): the line stays one readable line.
    assert line == f"error: {FAULT}: --set {key[:199]}…: a key has at most 32 parts, this one has 100000"
    # 32 parts are a key like any other (here an unknown one).
    data: dict = {}
    set_override(data, ".".join(["k"] * MAX_DEPTH) + "=1")


def test_set_value_nesting(capsys: pytest.CaptureFixture[str]) -> None:
    line = _one_error(capsys, ["validate", str(FAULT), "--set", "x=" + "[" * 100_000 + "]" * 100_000])
    assert line == f"error: {FAULT}: --set x: nests more than 32 levels deep in the value"
    # An inline table's dotted keys nest deeper than its braces: 31 braces of 31 parts each.
    deep = "{" + "a." * 30 + "b = " + "{c = " * 31 + "1" + "}" * 31 + "}"
    line = _one_error(capsys, ["validate", str(FAULT), "--set", f"x={deep}"])
    assert line == f"error: {FAULT}: --set x: nests more than 32 levels deep in the value"


# ----------------------------------------------------------------------------- item 6: negative indices


def test_negative_index_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    line = _one_error(capsys, ["validate", str(FAULT), "--set", "faults.-1.start=2"])
    assert "faults.-1: --set faults.-1.start: negative index -1: list elements are addressed from 0" in line
    line = _one_error(capsys, ["validate", str(FAULT), "--set", "reference.offset.-2=0.1"])
    assert "negative index -2: list elements are addressed from 0" in line


def test_index_from_0_still_works() -> None:
    data = read_toml(FAULT)
    before = [f.get("start") for f in data["faults"]]
    set_override(data, "faults.1.start=2.5")
    set_override(data, "reference.offset.0=0.2")
    assert [f.get("start") for f in data["faults"]] == [before[0], 2.5]
    assert data["reference"]["offset"][0] == 0.2


# ----------------------------------------------------------------------------- item 6: the number of steps


STEP_ERROR = ("sim.step: 1e-300 s makes 1e+301 steps over duration = 10 s, more than the 1e10 a run may take "
              "(the paper's 10 s run takes 1e5) (from --set sim.step=1e-300)")


@pytest.mark.parametrize("command", ["validate", "run"])
def test_step_too_small(capsys: pytest.CaptureFixture[str], tmp_path: Path, command: str) -> None:
    """Once for the step: the periods' step counts are just as large, but the step is the cause."""
    extra = ["--runs-dir", str(tmp_path / "runs")] if command == "run" else []
    line = _one_error(capsys, [command, str(FAULT), "--set", "sim.step=1e-300", *extra])
    assert line == f"error: {FAULT}: {STEP_ERROR}"
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_steps_bound_is_1e10(capsys: pytest.CaptureFixture[str]) -> None:
    # 1 s at 1e-10 s is exactly 1e10 steps (1 / 1e-10 == 1e10 in float64): accepted.
    assert main(["validate", str(FAULT), "--set", "sim.duration=1", "--set", "sim.step=1e-10",
                 "--set", "sim.log_period=1e-3", "--set", "sim.control_period=1e-3"]) == 0
    capsys.readouterr()
    line = _one_error(capsys, ["validate", str(FAULT), "--set", "sim.duration=2", "--set", "sim.step=1e-10"])
    assert "sim.step: 1e-10 s makes 2e+10 steps over duration = 2 s, more than the 1e10" in line


def test_period_of_too_many_steps(capsys: pytest.CaptureFixture[str]) -> None:
    line = _one_error(capsys, ["validate", str(FAULT), "--set", "sim.log_period=1e300"])
    assert line == (f"error: {FAULT}: sim.log_period: 1e+300 s is 1e+304 steps of 0.0001 s, more than 1e10 "
                    "(from --set sim.log_period=1e300)")


def test_a_run_whose_buffers_would_not_fit_is_refused_at_validation(capsys: pytest.CaptureFixture[str]) -> None:
    """1e5 s logged at 1 kHz is 1e8 rows. inftsmc's row: t, the kernel's 9 signals of 2 joints, its state (4)
    and signals (4), 8 B each, and 2 fault flags of 1 B: 218 B, 20.3 GiB; nftsmc (no state, no signals of its
    own) runs while inftsmc's log is still held: 154 B a row, 14.3 GiB, and its metrics' 3 arrays of
    2 joints, 4.47 GiB: 39.1 GiB, the most at any time."""
    fault = Path(__file__).resolve().parents[2] / "scenarios" / "fault.toml"
    assert main(["validate", str(fault), "--set", "sim.duration=1e5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("sim.log_period: the run would hold 39.1 GiB of buffers while nftsmc runs, more than "
                              "the 2 GiB a run may hold; the biggest: 20.3 GiB of inftsmc's logs") in err[0], err
    assert main(["validate", str(fault), "--set", "sim.duration=1e5", "--set", "sim.log_period=1"]) == 0
    # noise is drawn per step in continuous mode: 1e4 s / 1e-4 s = 1e8 rows x 4 x 8 B = 2.98 GiB
    assert main(["validate", str(fault), "--set", "sim.duration=1e4", "--set", "sim.log_period=1",
                 "--set", "sensor.noise_q=1e-4"]) == 2
    assert "sensor: the run would hold 2.98 GiB of buffers" in capsys.readouterr().err


# ----------------------------------------------------------------------------- integers beyond int()'s 4300 digits


def test_a_5000_digit_integer_in_a_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    f = tmp_path / "seed.toml"
    f.write_text(FAULT.read_text().replace("[sim]\n", f"[sim]\nseed = {'9' * 5000}\n", 1))
    line = _one_error(capsys, ["validate", str(f)])  # was: ValueError from tomllib, exit 1
    n = f.read_text().splitlines().index(f"seed = {'9' * 5000}") + 1
    assert line == f"error: {f}: line {n}: an integer of more than 4300 digits"


def test_a_5000_digit_integer_in_set(capsys: pytest.CaptureFixture[str]) -> None:
    line = _one_error(capsys, ["validate", str(FAULT), "--set", "sim.seed=" + "9" * 5000])
    assert line == f"error: {FAULT}: --set sim.seed: an integer of more than 4300 digits in the value"


def test_a_5000_digit_index_in_set(capsys: pytest.CaptureFixture[str]) -> None:
    part = "9" * 5000
    key = f"plant.q0.{part}"
    line = _one_error(capsys, ["validate", str(FAULT), "--set", f"{key}=1"])  # was: int(part) raised
    assert line == f"error: {FAULT}: {key[:199]}…: --set {key[:199]}…: no element {part[:199]}…"
    data = read_toml(FAULT)
    set_override(data, "reference.offset.00=0.2")  # leading zeros are still the index they were
    assert data["reference"]["offset"][0] == 0.2
