"""The known control laws: the built-ins, installed plugins and plugin files loaded by path.

A scenario names a law by its ``type``; the law must have been registered with ``@controller`` by
code loaded before the scenario is validated: the built-ins (:mod:`ftclab.sim.controllers`), the
modules of installed packages under the entry-point group :data:`ENTRY_POINT_GROUP`, and files
given with ``--plugin FILE.py`` (:func:`load_file`). A scenario file alone never imports code.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import os
import re
import sys
import tempfile
import traceback
from dataclasses import dataclass
from pathlib import Path

from ftclab.errors import FtclabError, PluginError
from ftclab.sim.law import LawSpec, importing, registered, unregister

__all__ = ["ENTRY_POINT_GROUP", "PluginFile", "builtins", "laws", "law_source", "load_file", "load_text", "loaded_files",
           "how_to_load"]

ENTRY_POINT_GROUP = "ftclab.controllers"
MAX_PLUGIN_BYTES = 4 * 2**20
"""A plugin is one Python file; 4 MiB is far beyond any law and stops a wrong path (a log, a binary)."""


@dataclass(frozen=True)
class PluginFile:
    """A plugin file loaded in this process: where from, its sha256 and text, the laws it registered."""

    path: str
    sha256: str
    text: bytes
    controllers: tuple[str, ...]


_FILES: dict[str, PluginFile] = {}  # by sha256
_ENTRY_POINTS_LOADED = False


def how_to_load() -> str:
    """The hint given with an unknown controller type."""
    return f"load a plugin with --plugin FILE.py, or install a package that provides the entry point {ENTRY_POINT_GROUP!r}"


def laws() -> dict[str, LawSpec]:
    """Every law known to this process, by name: built-ins, entry points, then loaded files."""
    import ftclab.sim.controllers  # noqa: F401  (registers the built-ins)

    _load_entry_points()
    return registered()


def builtins() -> dict[str, LawSpec]:
    """The laws ftclab ships, in the order the docs list them."""
    from ftclab.sim.controllers import BUILTIN

    known = laws()
    return {name: known[name] for name in BUILTIN}


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(ep, "dist", None)
        where = f"entry point {ep.name!r} ({ep.value}" + (f", package {dist.name}" if dist is not None else "") + ")"
        try:
            ep.load()
        except FtclabError as exc:
            raise PluginError(f"{where}: {exc.lines()[0]}") from None
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # noqa: BLE001 - a broken installed plugin (SystemExit too): say which
            raise PluginError(f"{where} fails to import: {_exception(exc)}") from None


def loaded_files() -> tuple[PluginFile, ...]:
    """The plugin files loaded in this process, in load order."""
    return tuple(_FILES.values())



@contextlib.contextmanager
def _no_bytecode() -> Iterator[None]:
    """While a plugin file is imported: no ``__pycache__`` beside it (nor beside the modules it imports)."""
    before = sys.dont_write_bytecode
    sys.dont_write_bytecode = True
    try:
        yield
    finally:
        sys.dont_write_bytecode = before


def load_file(path: str | Path) -> PluginFile:
    """Import a plugin file, registering the laws it defines (loading the same text again is a no-op).

    Raises :class:`PluginError` (one line, naming the file) when the file cannot be read, fails to
    import, defines no law, or defines one badly.
    """
    laws()  # built-ins first: a plugin may not take their names
    p = Path(path)
    shown = str(path)
    try:
        if not p.is_file():
            raise PluginError("no such file" if not p.exists() else "not a regular file", file=shown)
        if p.suffix != ".py":
            raise PluginError("a plugin is a Python file (.py)", file=shown)
        with open(p, "rb") as fh:
            text = fh.read(MAX_PLUGIN_BYTES + 1)
    except OSError as exc:
        raise PluginError(f"cannot read: {exc.strerror or exc}", file=shown) from None
    if len(text) > MAX_PLUGIN_BYTES:
        raise PluginError(f"larger than {MAX_PLUGIN_BYTES // 2**20} MiB: not a plugin", file=shown)
    digest = hashlib.sha256(text).hexdigest()
    known = _FILES.get(digest)
    if known is not None:
        return known
    before = set(registered())
    stem = re.sub(r"\W", "_", p.stem)
    name = f"ftclab_plugin_{stem}_{digest[:12]}"
    spec = importlib.util.spec_from_file_location(name, p.resolve())
    if spec is None or spec.loader is None:
        raise PluginError("cannot be imported", file=shown)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        # What the file prints goes to stderr: stdout carries a command's output (--json). No bytecode is
        # written beside it: the file may be a run's stored copy, and nothing writes into a stored run.
        with importing(), contextlib.redirect_stdout(sys.stderr), _no_bytecode():
            spec.loader.exec_module(module)
    except PluginError as exc:
        _forget(name, before)
        exc.file = shown
        raise
    except KeyboardInterrupt:  # Ctrl-C during the import: the user's, not the file's
        _forget(name, before)
        raise
    except BaseException as exc:  # noqa: BLE001 - SystemExit too: a plugin may not end the command
        _forget(name, before)
        line = _line_in(exc, p)
        raise PluginError(f"fails to import{line}: {_exception(exc)}", file=shown) from None
    mine = tuple(n for n, s in registered().items() if n not in before or s.digest == digest)
    if not mine:
        raise PluginError("defines no controller (decorate a law with @ftclab.controller(...))", file=shown)
    pf = _FILES[digest] = PluginFile(str(p.resolve()), digest, text, mine)
    return pf


def _exception(exc: BaseException) -> str:
    """``Type: message`` of an exception raised by a plugin's import, on one line."""
    if isinstance(exc, SystemExit):
        return f"SystemExit({exc.code!r}): a plugin may not exit the command"
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _forget(module: str, before: set[str]) -> None:
    """Undo a failed import: its module and the laws it registered before failing."""
    sys.modules.pop(module, None)
    unregister([n for n in registered() if n not in before])


def _line_in(exc: BaseException, path: Path) -> str:
    """' (line N)' of the innermost frame in the plugin file, if any."""
    target = str(path.resolve())
    if isinstance(exc, SyntaxError) and exc.lineno:
        return f" (line {exc.lineno})"
    for frame in reversed(traceback.extract_tb(exc.__traceback__)):
        if str(Path(frame.filename).resolve()) == target:
            return f" (line {frame.lineno})"
    return ""


def load_text(filename: str, text: bytes) -> PluginFile:
    """Load a plugin shipped as text (a campaign worker, a stored run): written under a private folder
    named by its sha256, as ``filename``, then :func:`load_file`."""
    digest = hashlib.sha256(text).hexdigest()
    known = _FILES.get(digest)
    if known is not None:
        return known
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ftclab" / "plugins"
    name = Path(filename).name if Path(filename).name.endswith(".py") else "plugin.py"
    for root in (base, Path(tempfile.gettempdir()) / f"ftclab-plugins-{os.getuid()}"):
        folder = root / digest[:32]
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / name
            if not (path.is_file() and path.read_bytes() == text):
                fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
                with os.fdopen(fd, "wb") as fh:
                    fh.write(text)
                os.replace(tmp, path)
        except OSError:
            continue
        return load_file(path)
    raise PluginError("cannot write the plugin to a private folder to import it", file=filename)


def law_source(spec: LawSpec) -> bytes | None:
    """The text of the file that defined ``spec``, as it was when loaded (None if it has changed since)."""
    for pf in _FILES.values():
        if pf.sha256 == spec.digest:
            return pf.text
    try:
        text = Path(spec.origin).read_bytes()
    except OSError:
        return None
    return text if hashlib.sha256(text).hexdigest() == spec.digest else None
