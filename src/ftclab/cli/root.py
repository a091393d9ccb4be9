"""The ftclab command line's entry point: the commands registered in order, and ``main()``.

Startup is kept fast: only typer and the standard library are imported here; the numeric stack
(numpy, numba, pydantic, mcap, matplotlib) and rich are imported inside the commands that need
them. User errors (:class:`ftclab.errors.FtclabError`, bad command lines) print one line and exit
2; internal errors exit 1 with a short message (the traceback with ``--debug``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

from ftclab.cli.app import PipeClosed, State, app, closed_pipe
from ftclab.cli.common import error_line as _error_line
from ftclab.errors import FtclabError

EXIT_USER = 2
EXIT_INTERNAL = 1


# ----------------------------------------------------------------------------- entry point


# The command modules register on the app as they are imported, in the order of the help.
from ftclab.cli import runs as _runs  # noqa: E402,F401  (run, replay, validate, runs, show)
from ftclab.cli import compare as _compare  # noqa: E402,F401
from ftclab.cli import reproduce as _reproduce  # noqa: E402,F401
from ftclab.cli import sweep as _sweep  # noqa: E402,F401
from ftclab.cli import tune as _tune  # noqa: E402,F401
from ftclab.cli import rerun as _rerun  # noqa: E402,F401
from ftclab.cli import export as _export  # noqa: E402,F401
from ftclab.cli import robots as _robots  # noqa: E402,F401
from ftclab.cli import controllers as _controllers  # noqa: E402,F401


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
