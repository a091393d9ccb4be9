"""The ftclab command line's entry point: the commands registered in order, and ``main()``.

Startup is kept fast: only typer and the standard library are imported here, and a command's
module only when that command is needed (:data:`ftclab.cli.app.LAZY`); the numeric stack (numpy,
numba, pydantic, mcap, matplotlib) and rich are imported inside the commands that need them
(tests/cli/test_startup.py pins what ``ftclab --help`` imports). User errors (:class:`ftclab.errors.FtclabError`, bad command lines) print one line and exit
2; internal errors exit 1 with a short message (the traceback with ``--debug``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

from ftclab.cli.app import LAZY, Lazy, PipeClosed, State, app, closed_pipe
from ftclab.errors import FtclabError

EXIT_USER = 2
EXIT_INTERNAL = 1


# ----------------------------------------------------------------------------- entry point


# Every command, in the order of the help: its module (which registers it on the app when imported,
# only once the command is needed) and its help's first paragraph (ftclab --help, completion).
_COMMANDS = (
    ("run", "runs", "Run every controller of a scenario (or those named) and store the run."),
    ("replay", "runs", "Replay a run's MCAP log into a Rerun recording: the arms moving beside their error traces."),
    ("validate", "runs", "Check a scenario file without running it."),
    ("runs", "runs", "List the runs, campaigns' included (oldest first): id, scenario, overrides, tags, controllers, "
                     "status."),
    ("show", "runs", "Print a run's manifest, its name, tags and note, and its metrics."),
    ("tag", "tracking", "Add or remove a run's tags (kept in its annotations.toml, beside the manifest)."),
    ("note", "tracking", "Set or print a run's note (and with --name its name), kept in its annotations.toml."),
    ("rm", "tracking", "Move runs to runs/.trash/ (one rename each: ftclab restore brings them back, ftclab gc "
                       "deletes them)."),
    ("restore", "tracking", "Move runs back from runs/.trash/ to where they were."),
    ("gc", "tracking", "Delete for good: the trash, and with the flags dead runs' leftovers and replays; prints each "
                       "and the bytes freed."),
    ("campaigns", "tracking", "List the campaigns (oldest first): points done of all, status, log, sweep file."),
    ("compare", "compare", "Compare metrics side by side with differences, then the scenario keys that differ."),
    ("reproduce", "reproduce", "Reproduce the paper: run its scenarios, check its claims with numbers, draw its "
                               "figures."),
    ("sweep", "sweep", "Run a sweep or Monte Carlo campaign: every point of SWEEP.toml, in parallel."),
    ("tune", "tune", "Tune a controller's gains (or any scenario key) with Optuna: see docs/tune.md."),
    ("rerun", "rerun", "Run a stored run again: its resolved scenario, with the same controllers, as a new run."),
    ("export", "export", "Export runs as a table (CSV, Parquet, JSON), to an MLflow tracking store, or one run for "
                         "Foxglove."),
    ("robots", "robots", "List the shipped arms (example-robot-data): their joints, locked joints and licence."),
    ("controllers", "controllers", "List the known control laws: their parameters (default, unit, range, source) "
                                   "and logged signals."),
)
LAZY.update((name, Lazy(f"ftclab.cli.{module}", text)) for name, module, text in _COMMANDS)


def load_commands() -> None:
    """Import every command module (each registers its commands on :data:`app`): for code that
    walks ``app.registered_commands`` (the docs generator, tests); the CLI itself needs none of it."""
    import importlib

    for lazy in LAZY.values():
        importlib.import_module(lazy.module)


def _error_line(message: str) -> None:
    from ftclab.cli.common import error_line

    error_line(message)


def _exit_now(code: int) -> None:
    """Exit without the interpreter teardown (~0.2 s with numba loaded); everything is written."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        return  # let the normal path report it
    os._exit(code)


EXIT_PIPE = 141
"""A closed pipe (``ftclab runs | head``): 128 + SIGPIPE, what the shell reports for ``cat`` or
``yes`` there (they die of the signal), so that ``set -o pipefail`` sees ftclab as it sees them;
not 0, which would say the whole output was delivered."""


def _pipe_closed() -> int:
    """End quietly when the reader of stdout went away, as Unix tools do (the recipe of Python's
    signal module documentation): stdout pointed at /dev/null, so that flushing what is left of its
    buffer at exit raises nothing; no message."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
    return EXIT_PIPE


def main(argv: list[str] | None = None) -> int:
    """Console entry point: returns the exit code (0 ok, 1 internal error, 2 user error, 130/143 signal)."""
    args = list(sys.argv[1:] if argv is None else argv)
    cut = args.index("--") if "--" in args else len(args)
    State.debug = os.environ.get("FTCLAB_DEBUG", "") not in ("", "0")
    if "--debug" in args[:cut]:
        State.debug = True
        args = [a for i, a in enumerate(args) if not (a == "--debug" and i < cut)]
    State.argv = ["ftclab", *args]
    try:
        rv = app(args=args, prog_name="ftclab", standalone_mode=False)
        code = rv if isinstance(rv, int) else 0
        sys.stdout.flush()  # here, not at the interpreter's exit, where a closed pipe is a traceback
        if argv is None and State.fast_exit:
            _exit_now(code)
        return code
    except FtclabError as err:
        for line in err.lines():  # a scenario may carry several errors: one line each
            _error_line(line)
        return EXIT_USER
    except typer.TyperException as err:  # click's usage errors, as typer exports them
        if not args:  # no command given: typer printed the help while raising this
            return EXIT_USER
        msg = err.format_message()
        ctx = getattr(err, "ctx", None)
        where = f"{ctx.command_path}: " if ctx is not None else ""
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        _error_line(f"{where}{msg.rstrip('.')}{hint}")
        return int(getattr(err, "exit_code", EXIT_USER) or EXIT_USER)
    except (KeyboardInterrupt, typer.Abort):
        sys.stderr.write("interrupted\n")
        return 130
    except (BrokenPipeError, PipeClosed):
        return _pipe_closed()
    except SystemExit as err:
        if closed_pipe(err):
            return _pipe_closed()
        return err.code if isinstance(err.code, int) else (0 if err.code is None else 1)
    except Exception as err:  # an internal error: short message, traceback with --debug
        if State.debug:
            import traceback

            traceback.print_exc()
        where = ""
        tb = err.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        if tb is not None:
            where = f" at {Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}"
        _error_line(f"internal error: {type(err).__name__}: {err}{where}")
        if not State.debug:
            sys.stderr.write("(this is a bug in ftclab; run again with --debug for the traceback)\n")
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
