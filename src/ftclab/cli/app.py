"""The Typer application every command registers on, and the state of one invocation.

The commands are registered lazily: the group knows each command's name, module and one-line help
(:data:`LAZY`, filled by :mod:`ftclab.cli.root`) and imports a command's module only when that
command is run, completed or asked for its help. ``ftclab --help`` and the completion of command
names import no command module (they list the one-line helps), so they start with typer, rich and
the standard library alone. Two more costs of typer itself are avoided: its rich help module is
imported without the two rich modules the help never uses (:func:`import_help_renderer`), and
plain values (text, lists of text, flags, a number through its parser) are converted without the
pydantic layer typer checks every value with (:func:`_plain_values`; completion takes the values
as typed). What ``--help`` and completion import is pinned by tests/cli/test_startup.py; the
times are in ``make bench`` (:mod:`ftclab.dev.benchcli`).
"""

from __future__ import annotations

import errno
import importlib
import os
import sys
import types
from typing import Annotated, Any, NamedTuple

import typer
from typer.core import TyperCommand, TyperGroup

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


class Lazy(NamedTuple):
    """A command not imported yet: the module that registers it, and its help's first paragraph
    (what ``ftclab --help`` and the completion of command names show; tests/cli/test_startup.py
    checks it is the command's own)."""

    module: str
    help: str


LAZY: dict[str, Lazy] = {}
"""name -> the command's :class:`Lazy`, in the order of the help (filled by :mod:`ftclab.cli.root`)."""


class _Deferred:
    """Stands for a class of a rich module that typer's help module imports at its top but the help
    never uses (Markdown: rich_markup_mode is "rich"; Traceback: pretty exceptions are off): the real
    module is imported on first use."""

    def __init__(self, module: str, name: str) -> None:
        self._where = (module, name)

    def _target(self) -> Any:
        module, name = self._where
        return getattr(importlib.import_module(module), name)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._target()(*args, **kwargs)

    def __getattr__(self, attr: str) -> Any:
        if attr == "_where":  # not set yet (a copy being made): no look-up of the real class
            raise AttributeError(attr)
        return getattr(self._target(), attr)

    def __or__(self, other: Any) -> Any:  # an annotation typer evaluates at import (``Markdown | Text``)
        return Any

    __ror__ = __or__


# rich.markdown (markdown-it, pygments) and rich.traceback (pygments, attrs) are half of what typer's
# help module costs to import (~50 ms of ~80 ms, measured by ftclab.dev.benchcli's floor rows)
_DEFERRED = (("rich.markdown", "Markdown"), ("rich.traceback", "Traceback"))


def import_help_renderer() -> None:
    """Import typer's rich help module without the two rich modules the help does not use.

    Placeholder modules stand in for them during that one import only; they are then taken out of
    ``sys.modules``, so that any later ``import rich.markdown`` imports the real one. Should a typer
    release use them at import, the ordinary import is made instead.
    """
    if "typer.rich_utils" in sys.modules:
        return
    placed: dict[str, types.ModuleType] = {}
    for module, name in _DEFERRED:
        if module not in sys.modules:
            stub = types.ModuleType(module)
            setattr(stub, name, _Deferred(module, name))
            sys.modules[module] = placed[module] = stub
    try:
        importlib.import_module("typer.rich_utils")
    except Exception:  # noqa: BLE001 - a typer that needs them at import: the ordinary import below
        sys.modules.pop("typer.rich_utils", None)
    finally:
        for module, stub in placed.items():
            if sys.modules.get(module) is stub:
                del sys.modules[module]
    importlib.import_module("typer.rich_utils")


def _raw_value(ctx: Any, value: Any) -> Any:
    return value


def _as_typed(params: list[Any]) -> None:
    """Shell completion: the parameters' values as typed, unchecked (typer checks a value through a
    pydantic TypeAdapter, whose import costs a completion ~85 ms; a completion only reads them)."""
    for p in params:
        p.process_value = _raw_value


class _Plain:
    """A parameter's value converted as typer's pydantic adapter converts it, without pydantic
    (:func:`_plain_values`); the contract of ``typer._coercion.RuntimeParam.coerce``."""

    def __init__(self, convert: Any) -> None:
        self.convert = convert

    def coerce(self, value: Any, param: Any, ctx: Any) -> Any:
        many = param.multiple or param.nargs == -1
        if value is None:
            return () if many else None
        if many and isinstance(value, str):
            raise typer.BadParameter("Value must be an iterable.", ctx=ctx, param=param)
        out = self.convert(value)
        if out is _TYPERS:  # a kind typer checks its own way (a flag given as text, from a variable)
            param._runtime_param = None  # typer's own, from now on
            return param.get_runtime_param().coerce(value, param=param, ctx=ctx)
        return out


_TYPERS = object()


def _flag(value: Any) -> Any:
    return value if isinstance(value, bool) else _TYPERS


def _text(value: Any) -> str:
    return value if isinstance(value, str) else str(value)


def _texts(value: Any) -> list[str]:
    return [_text(v) for v in (value if isinstance(value, (list, tuple)) else [value])]


def _parsed(parser: Any) -> Any:
    def parse(value: Any) -> Any:
        try:
            return parser(value)
        except ValueError as err:  # as typer's adapter reports it: a bad value, exit 2 (ftclab's raise BadParameter)
            raise typer.BadParameter(str(err)) from None

    return parse


def _converter(desc: Any) -> Any:
    """How to convert a value of this kind without pydantic, or None (typer's own check then)."""
    if desc.file_annotation is not None:
        return None
    parser = desc.parameter_info.parser
    ann = desc.validation_annotation
    if parser is not None:
        return _parsed(parser) if ann in (int, str, float) else None
    if ann is str:
        return _text
    if ann is bool:
        return _flag
    if ann == list[str]:
        return _texts
    return None


def _plain_values(params: list[Any]) -> None:
    """typer (0.29) checks every value of a parameter that is not a plain flag through a pydantic
    TypeAdapter: importing pydantic for that costs a command ~85 ms before it starts. The plain kinds
    (text, lists of text, a number through the option's own parser: nearly all of ftclab's
    parameters) are converted here as typer's adapters convert them; the others (paths, floats,
    choices) keep typer's check. A typer without this layer (no ``_runtime_param``) is left alone."""
    for p in params:
        desc = getattr(p, "type_descriptor", None)
        if desc is None or getattr(p, "_runtime_param", False) is not None:  # not typer's, or made already
            continue
        convert = _converter(desc)
        if convert is not None:
            p._runtime_param = _Plain(convert)


def _light_help(cmd: Any) -> Any:
    """A command's help printed through :func:`import_help_renderer`; its plain values converted
    without pydantic (:func:`_plain_values`)."""
    _plain_values(cmd.params)
    if "format_help" in vars(cmd):
        return cmd
    format_help = cmd.format_help

    def light_format_help(ctx: Any, formatter: Any) -> Any:
        import_help_renderer()
        return format_help(ctx, formatter)

    cmd.format_help = light_format_help
    return cmd


class _Group(TyperGroup):
    """The ftclab group: its own flags and every subcommand's flags shown without a value placeholder;
    a closed pipe, while the help is printed or a command runs, raised as :class:`PipeClosed`; the
    commands of :data:`LAZY` imported when needed (see the module's doc)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        for name, lazy in LAZY.items():
            if name not in self.commands:  # a stand-in until the command is needed
                stand_in = TyperCommand(name, help=lazy.help)
                stand_in._ftclab_lazy = True  # type: ignore[attr-defined]
                self.commands[name] = _light_help(stand_in)

    def list_commands(self, ctx: Any) -> list[str]:
        return [*LAZY, *(name for name in self.commands if name not in LAZY)]

    def _load(self, name: str) -> Any:
        """The real command ``name``: its module imported (it registers on :data:`app`), then built."""
        cmd = self.commands.get(name)
        if cmd is None or not getattr(cmd, "_ftclab_lazy", False):
            return cmd
        import typer.main

        importlib.import_module(LAZY[name].module)
        for info in app.registered_commands:
            if info.callback is not None and (info.name or typer.main.get_command_name(info.callback.__name__)) == name:
                cmd = typer.main.get_command_from_info(info, pretty_exceptions_short=app.pretty_exceptions_short,
                                                       rich_markup_mode=app.rich_markup_mode)
                self.commands[name] = _light_help(cmd)
                return cmd
        raise RuntimeError(f"ftclab.cli.root names a command {name!r} that {LAZY[name].module} does not register")

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:
        if args and args[0] in LAZY:
            self._load(args[0])
        name, cmd, rest = super().resolve_command(ctx, args)
        if cmd is not None and ctx.resilient_parsing:
            _as_typed(cmd.get_params(ctx))
        return name, cmd, rest

    def main(self, args: Any = None, prog_name: str | None = None, complete_var: str | None = None,
             **kwargs: Any) -> Any:
        var = complete_var or f"_{(prog_name or 'ftclab').replace('-', '_').upper()}_COMPLETE"
        instruction = os.environ.get(var, "")
        if instruction and not instruction.endswith("bash"):  # zsh, fish, PowerShell: help texts through rich
            import_help_renderer()
        return super().main(args, prog_name, complete_var, **kwargs)

    def format_help(self, ctx: Any, formatter: Any) -> None:
        import_help_renderer()
        return super().format_help(ctx, formatter)

    def get_params(self, ctx: Any) -> list[Any]:
        params = _plain_flags(super().get_params(ctx))
        _plain_values(params)
        if ctx is not None and ctx.resilient_parsing:
            _as_typed(params)
        return params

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
            _light_help(cmd)
            _plain_values(_plain_flags(cmd.get_params(ctx)))  # with its help option (made once, kept)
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
