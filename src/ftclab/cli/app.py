"""The Typer application every command registers on, and the state of one invocation."""

from __future__ import annotations

import errno
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from ftclab.version import __version__


class State:
    debug = False
    argv: list[str] | None = None
    fast_exit = False  # the run is stored: skip the interpreter's slow teardown of numba/LLVM


def _plain_flags(params: list[Any]) -> list[Any]:
    """Give on/off flags an empty metavar: typer's help would show ``<bool>`` as if they took a value."""
    for p in params:
        if getattr(p, "is_flag", False) and p.metavar is None:
            p.metavar = ""
    return params


class PipeClosed(Exception):
    """The reader of an output went away (EPIPE: ``ftclab runs | head``). Not an OSError, so that
    click's main does not turn it into ``exit 1`` (ftclab's code for its own bugs) as it does EPIPE."""


def closed_pipe(err: BaseException) -> bool:
    """Whether ``err`` says the reader of an output went away: EPIPE, or the ``SystemExit(1)`` a
    library raises while handling it (rich's Console.on_broken_pipe, click's main)."""
    if isinstance(err, SystemExit):
        err = err.__context__  # type: ignore[assignment]
    return isinstance(err, BrokenPipeError) or (isinstance(err, OSError) and err.errno == errno.EPIPE)


class _Group(TyperGroup):
    """The ftclab group: its own flags and every subcommand's flags shown without a value placeholder;
    a closed pipe, while the help is printed or a command runs, raised as :class:`PipeClosed`."""

    def get_params(self, ctx: Any) -> list[Any]:
        return _plain_flags(super().get_params(ctx))

    def make_context(self, *args: Any, **kwargs: Any) -> Any:  # ftclab --help is printed here
        try:
            return super().make_context(*args, **kwargs)
        except (OSError, SystemExit) as err:
            if closed_pipe(err):
                raise PipeClosed() from None
            raise

    def invoke(self, ctx: Any) -> Any:  # every command, and its --help
        try:
            return super().invoke(ctx)
        except (OSError, SystemExit) as err:
            if closed_pipe(err):
                raise PipeClosed() from None
            raise

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        cmd = super().get_command(ctx, cmd_name)
        if cmd is not None:
            _plain_flags(cmd.get_params(ctx))
        return cmd


app = typer.Typer(
    cls=_Group,
    name="ftclab",
    help="Fault-tolerant sliding-mode control lab: simulate robot arms under faults, keep every "
    "run (resolved scenario, manifest, metrics, MCAP signal log) and compare runs.",
    epilog="Examples:  ftclab run scenarios/fault.toml  ·  ftclab runs  ·  ftclab compare latest --plot e.png",
    no_args_is_help=True,
    add_completion=True,  # --install-completion, --show-completion: RUN arguments complete ids and names
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ftclab {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
    debug: Annotated[
        bool, typer.Option("--debug", help="Show the traceback of internal errors (also: FTCLAB_DEBUG=1).")
    ] = False,
) -> None:
    if debug:
        State.debug = True
