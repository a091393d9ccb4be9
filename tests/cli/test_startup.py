"""Start-up (issue 23, item 3): what ``ftclab --help`` and shell completion import, and that the lazily
registered commands show exactly the help and options of the real ones.

Only a process shows what a start imports (this test process has imported everything): one
subprocess prints its ``sys.modules`` after ``--help``, another after completing a RUN argument. The
time figures are in ``make bench`` (ftclab.dev.benchcli), not here.
"""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
from pathlib import Path

from helpers import cli_env

# what a start must not load: the numeric stack, the log and viewer libraries, typer's pydantic
# coercion, and the two rich modules the help never uses (markdown-it, pygments, attrs behind them)
HEAVY = ("pydantic", "numpy", "numba", "scipy", "mcap", "rerun", "typer._adapters", "rich.markdown",
         "rich.traceback", "markdown_it", "pygments", "attr")

HELP_PROBE = """
import contextlib, io, json, sys
from ftclab.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = main(["--help"])
LOADED = sorted(sys.modules)  # what printing the help imported
import rich.markdown, typer.rich_utils  # the real module now, and typer's name for it works
real = isinstance(typer.rich_utils.Markdown("*x*"), rich.markdown.Markdown)
print(json.dumps({"code": code, "help": out.getvalue(), "modules": sorted(sys.modules), "real": real,
                  "loaded_before": LOADED}))
"""


def _loaded(modules: list[str]) -> list[str]:
    return [m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY)]


def test_help_imports_no_command_module_and_nothing_heavy(tmp_path: Path) -> None:
    p = subprocess.run([sys.executable, "-c", HELP_PROBE], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                       env=cli_env(COLUMNS="100"))
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    assert got["code"] == 0 and "Usage: ftclab" in got["help"]
    before = got["loaded_before"]
    assert _loaded(before) == []
    ftclab_modules = {m for m in before if m == "ftclab" or m.startswith("ftclab.")}
    # the package, its errors and version, and the command line's entry: no command module, no store
    assert ftclab_modules == {"ftclab", "ftclab.errors", "ftclab.version", "ftclab.cli", "ftclab.cli.app",
                              "ftclab.cli.root"}
    assert got["real"]  # the stand-in typer kept for Markdown makes the real thing

    # the same help as with every command module imported (the stand-ins' texts are the commands' own)
    from ftclab.cli.root import load_commands

    load_commands()
    q = subprocess.run([sys.executable, "-c", "from ftclab.cli.root import load_commands, main\n"
                        "load_commands()\nmain(['--help'])"], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120, env=cli_env(COLUMNS="100"))
    assert q.returncode == 0, q.stderr
    assert q.stdout == got["help"]


def test_completing_a_run_imports_nothing_heavy(tmp_path: Path) -> None:
    """``ftclab show <TAB>`` (bash) in an empty directory: 'latest' only, without pydantic or numpy."""
    probe = ("import json, sys\nfrom ftclab.cli import main\ntry:\n    main()\nexcept SystemExit:\n    pass\n"
             "print(json.dumps(sorted(sys.modules)))")
    p = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                       env=cli_env(_FTCLAB_COMPLETE="complete_bash", COMP_WORDS="ftclab show l", COMP_CWORD="2"))
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert lines[0] == "latest"  # the one completion of an empty store
    assert _loaded(json.loads(lines[-1])) == []
    assert not (tmp_path / "runs").exists()


def test_every_command_is_registered_lazily_with_its_own_help() -> None:
    """The table of ftclab.cli.root against the commands the modules register (all imported here)."""
    import typer.main

    from ftclab.cli.app import LAZY, app
    from ftclab.cli.root import load_commands

    load_commands()
    registered = {}
    for info in app.registered_commands:
        name = info.name or typer.main.get_command_name(info.callback.__name__)
        doc = inspect.getdoc(info.callback) if info.help is None else inspect.cleandoc(info.help)
        registered[name] = (info.callback.__module__, doc.split("\n\n")[0].replace("\n", " "))
    assert set(registered) == set(LAZY)
    for name, lazy in LAZY.items():
        assert (lazy.module, lazy.help) == registered[name], name


def test_a_command_is_loaded_when_run_and_its_options_are_the_real_ones(capsys) -> None:
    """``runs --help`` through a fresh group: the real command's options, not a stand-in's."""
    from helpers import run_cli

    code, out, _ = run_cli(capsys, "runs", "--help")
    assert code == 0
    for opt in ("--where", "--sort", "--columns", "--limit", "--campaign", "--json", "--runs-dir"):
        assert opt in out


def test_runs_on_an_empty_store_imports_nothing_heavy(tmp_path: Path) -> None:
    """``ftclab runs --json --limit 5`` with no runs/: its options parsed without typer's pydantic layer
    (text and a number through its parser), an index in memory without the metric names (numpy)."""
    probe = ("import json, sys\nfrom ftclab.cli import main\ncode = main(['runs', '--json', '--limit', '5'])\n"
             "print(json.dumps([code, sorted(sys.modules)]))")
    p = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                       env=cli_env())
    assert p.returncode == 0, p.stderr
    code, modules = json.loads(p.stdout.strip().splitlines()[-1])
    assert code == 0 and json.loads("".join(p.stdout.strip().splitlines()[:-1])) == []
    assert _loaded(modules) == []
