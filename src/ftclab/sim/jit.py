"""Numba settings shared by the numeric modules; import it before any jitted function is defined.

The kernel inlines functions from several modules, and numba keys its on-disk cache by the calling
file alone, so an edit to a callee could leave a stale (and crashing) compiled kernel. The cache
directory is therefore keyed by the numba version and the sources of the code that compiles: every
module of ftclab.sim that imports this one (which every module with jitted code must, before its
first ``@njit``) and every ftclab module those import, found by following their import statements
(:func:`import_graph`). A module added to the kernel's imports is covered without anyone listing
it. A plugin's compiled law is keyed the same way by the files it imports (:func:`local_sources_digest`).
"""

from __future__ import annotations

import hashlib
import os
import re
import sys
import sysconfig
from pathlib import Path
from typing import Iterable, Sequence

import numba

__all__ = ["import_graph", "kernel_sources", "local_sources_digest"]

_PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # src/ftclab
_IMPORTS_JIT = re.compile(rb"^[ \t]*(?:import[ \t]+ftclab\.sim\.jit\b|from[ \t]+ftclab\.sim[ \t]+import[ \t]+jit\b)",
                          re.MULTILINE)


_IMPORT = re.compile(rb"^([ \t]*)(?:from[ \t]+(\.*[\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#;]+)|import[ \t]+([^\n#;]+))",
                     re.MULTILINE)
_TYPE_CHECKING = re.compile(rb"^([ \t]*)if[ \t]+(?:typing\.)?TYPE_CHECKING[ \t]*:", re.MULTILINE)


def _imports(path: Path, module: str, is_package: bool) -> list[str]:
    """Absolute names of the modules a file imports (``from a import b``: a, and a.b should b be a
    module), from a scan of its lines (parsing the kernel's sources into trees costs ~0.1 s a start).
    Imports under ``if TYPE_CHECKING:`` are left out, as they never run; an import-like line in a
    string may add a module, never lose one."""
    try:
        text = path.read_bytes()
    except OSError:
        return []
    package = module if is_package else module.rpartition(".")[0]
    skip = [(m.end(), len(m.group(1))) for m in _TYPE_CHECKING.finditer(text)]
    names: list[str] = []
    for m in _IMPORT.finditer(text):
        if any(_inside(text, start, indent, m.start()) for start, indent in skip):
            continue
        if m.group(4) is not None:
            names.extend(_words(m.group(4)))
            continue
        stem = m.group(2).decode()
        level = len(stem) - len(stem.lstrip("."))
        if level:
            base = package.rsplit(".", level - 1)[0] if level > 1 else package
            rest = stem[level:]
            stem = f"{base}.{rest}" if rest else base
        names.append(stem)
        names.extend(f"{stem}.{w}" for w in _words(m.group(3)) if w != "*")
    return names


def _words(chunk: bytes) -> list[str]:
    """The module names of an import list, aliases dropped (``a.b as c``: a.b)."""
    out = []
    for part in chunk.strip(b"() \t\\").replace(b"\n", b",").split(b","):
        word = part.split(b"#")[0].strip().split()
        if word:
            out.append(word[0].decode())
    return out


def _inside(text: bytes, block_start: int, indent: int, pos: int) -> bool:
    """Whether pos lies in the block opened at block_start whose header is indented ``indent``."""
    if pos < block_start:
        return False
    for line in text[block_start:pos].split(b"\n")[1:]:
        stripped = line.lstrip(b" \t")
        if stripped and not stripped.startswith(b"#") and len(line) - len(stripped) <= indent:
            return False
    return True


def _find(module: str, search: Sequence[Path]) -> tuple[Path, bool] | None:
    """The source file of a module on the given path entries, without importing it."""
    rel = Path(*module.split("."))
    for entry in search:
        pkg = entry / rel / "__init__.py"
        if pkg.is_file():
            return pkg, True
        mod = (entry / rel).with_suffix(".py")
        if mod.is_file():
            return mod, False
    return None


def import_graph(roots: Iterable[str], *, search: Sequence[Path], keep) -> list[Path]:  # noqa: ANN001
    """The source files of ``roots`` and of every module they import, transitively, that is found on
    ``search`` and for which ``keep(path)`` holds; sorted, each once."""
    seen: dict[str, Path] = {}
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in seen or not name:
            continue
        found = _find(name, search)
        if found is None or not keep(found[0]):
            continue
        path, is_package = found
        seen[name] = path
        todo.extend(_imports(path, name, is_package))
    return sorted(set(seen.values()))


def _digest(files: Iterable[Path], seed: bytes) -> str:
    digest = hashlib.sha1(seed)
    for path in files:
        digest.update(str(path.name).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def kernel_sources() -> list[Path]:
    """Every module of ftclab.sim that compiles code (it imports this module) and what it imports."""
    src = _PACKAGE_ROOT.parent
    roots = []
    for path in sorted((_PACKAGE_ROOT / "sim").rglob("*.py")):
        if _IMPORTS_JIT.search(path.read_bytes()):
            parts = path.relative_to(src).with_suffix("").parts
            roots.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return import_graph(roots, search=[src], keep=lambda p: _PACKAGE_ROOT in p.resolve().parents)


def _installed_dirs() -> tuple[Path, ...]:
    """Where the standard library and installed packages live: their code is versioned, not edited."""
    dirs = {sys.prefix, sys.base_prefix, sys.exec_prefix, *(sysconfig.get_paths().get(k, "") for k in
                                                           ("stdlib", "platstdlib", "purelib", "platlib"))}
    return tuple(Path(d).resolve() for d in dirs if d)


def local_sources_digest(path: str | os.PathLike[str], text: bytes | None = None) -> str:
    """sha256 of a plugin file and of every module it imports from files beside it or elsewhere on
    sys.path that are neither installed packages, the standard library nor ftclab itself (whose
    sources key the cache already): what a plugin's compiled law is made of."""
    here = Path(path).resolve()
    installed = _installed_dirs()

    def keep(p: Path) -> bool:
        r = p.resolve()
        return r != here and _PACKAGE_ROOT not in r.parents and not any(d in r.parents for d in installed)

    module = here.stem
    search = [here.parent] + [Path(e) for e in sys.path if e]
    helpers = import_graph(_imports(here, module, False), search=search, keep=keep)
    digest = hashlib.sha256(here.read_bytes() if text is None else text)
    for p in helpers:
        digest.update(str(p).encode() + b"\0")
        digest.update(p.read_bytes())
    return digest.hexdigest()


def _cache_dir() -> str:
    digest = _digest(kernel_sources(), numba.__version__.encode())
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return str(root / "ftclab" / "numba" / digest[:16])


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = _cache_dir()
