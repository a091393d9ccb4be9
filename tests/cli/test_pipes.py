"""A closed pipe ends quietly (issue 24, item 19): `ftclab show latest | head -c 10` was exit 1."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from helpers import cli_env


@pytest.mark.parametrize("args", [["--help"], ["controllers", "--json"]])
def test_a_pipe_closed_early_ends_quietly(args: list[str]) -> None:
    """Was exit 1 (ftclab's code for its own bugs): `ftclab --help | head -c 10`. A real pipe whose
    reader has gone before the command writes (closed before it starts: a reader that takes 10 bytes
    and closes races with how much the kernel lets the writer put in the pipe, which on this kernel
    took 200 kB with F_SETPIPE_SZ at 4096), for the help and a command of long output (20 kB of JSON:
    every law's parameters). 141 = 128 + SIGPIPE, what the shell reports for cat or yes there."""
    r, w = os.pipe()
    os.close(r)
    p = subprocess.Popen([sys.executable, "-m", "ftclab", *args], stdout=w, stderr=subprocess.PIPE, env=cli_env())
    os.close(w)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 141 and err == b"", (p.returncode, err)
