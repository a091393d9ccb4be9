"""The architecture as a test: layers import only downwards, no import circles, no private names.

Every module of ``src/ftclab`` is parsed (not imported) and every ``import`` statement is collected,
including those inside functions, ``if TYPE_CHECKING:`` blocks and ``try:`` blocks: an import made
lazily for speed is still a dependency. So is a module named in a string (a forkserver's preload
list, ``importlib.import_module``), and so are the packages Python initialises on the way. The layers, lowest first::

    errors, version  →  sim  →  store  →  views  →  studies  →  ftclab (the public API)  →  cli
                                                                                   dev (beside: may import any)

A module may import its own layer and the layers below; only the command line itself imports
``ftclab.cli`` (``dev`` included: the benchmarks time the command line as a subprocess).
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "ftclab"

#: layer name -> rank; a module may import modules of rank <= its own (dev: any but cli).
RANKS = {"errors": 0, "version": 0, "sim": 1, "store": 2, "views": 3, "studies": 4, "api": 5, "cli": 6,
         "dev": 5}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


@functools.cache
def _tree(module: str) -> ast.Module:
    """The module's syntax tree, parsed once for every test here (the tests only read it)."""
    return ast.parse(MODULES[module].read_text(encoding="utf-8"))


def _layer(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1 or parts[1] in ("__main__",):
        return "api" if parts[-1] != "__main__" else "cli"
    return parts[1]


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if not MODULES[module].name == "__init__.py":
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str) -> list[tuple[str, str | None, int]]:
    """(imported ftclab module, imported name or None, line) for every import in the module.

    A string that names an ftclab module (``importlib.import_module("ftclab.x")``, a forkserver
    preload list, a lazy-attribute table) counts as an import of it: it is one, made later.
    """
    tree = _tree(module)
    out: list[tuple[str, str | None, int]] = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in MODULES
                and "." in node.value):
            out.append((node.value, None, node.lineno))
        elif isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names if a.name.split(".")[0] == "ftclab"]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, node)
            if target.split(".")[0] != "ftclab":
                continue
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((sub, None, node.lineno) if sub in MODULES else (target, a.name, node.lineno))
    return out


def _target_module(name: str) -> str:
    """The module file an imported dotted name lands in (``ftclab.sim.kernel`` or a package)."""
    while name not in MODULES and "." in name:
        name = name.rpartition(".")[0]
    return name


def _with_parents(module: str) -> set[str]:
    """The module and the packages Python initialises before it (``ftclab``, ``ftclab.sim``, ...)."""
    parts = module.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts) + 1)} & set(MODULES)


def _is_ancestor(package: str, module: str) -> bool:
    return module.startswith(package + ".")


# Edges to the packages on the way count too (an eager import in a package's __init__ runs for
# every module below it), except a module's own ancestors, which are initialised before it anyway.
GRAPH = {m: sorted({p for t, _, _ in _imports(m) for p in _with_parents(_target_module(t))
                    if p != m and not _is_ancestor(p, m)}) for m in MODULES}


def test_the_walk_sees_imports_inside_functions_and_in_strings() -> None:
    # known edges the walk must see: a lazy import inside a function (the runner loads the signal
    # log in execute), a module named in a string (the forkserver's preload list), a parent package
    assert "ftclab.store.mcaplog" in GRAPH["ftclab.store.runner"]
    assert "ftclab.studies.campaign.preload" in GRAPH["ftclab.studies.campaign.backends"]
    assert "ftclab.store" in GRAPH["ftclab.cli.runs"]
    assert len(MODULES) > 30


def test_no_import_circle() -> None:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for m in MODULES:
        if m not in index:
            visit(m)
    assert cycles == [], f"import circles: {cycles}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_down(module: str) -> None:
    here = _layer(module)
    upward = []
    for target, _, line in _imports(module):
        there = _layer(_target_module(target))
        if there == "cli" and here != "cli":
            upward.append(f"line {line}: {target} (the library never imports the command line)")
        elif here == "dev":
            continue
        elif RANKS[there] > RANKS[here] or (there == "dev"):
            upward.append(f"line {line}: {target} ({here} may not import {there})")
    assert upward == [], f"{module} imports upwards: {upward}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_private_name_from_another_package(module: str) -> None:
    package = module.rpartition(".")[0] if MODULES[module].name != "__init__.py" else module
    bad = []
    for target, name, line in _imports(module):
        target_module = _target_module(target)
        target_package = (target_module if MODULES[target_module].name == "__init__.py"
                          else target_module.rpartition(".")[0])
        if target_package == package:
            continue
        private_module = any(p.startswith("_") and not p.startswith("__") for p in target.split("."))
        private_name = name is not None and name.startswith("_") and not name.startswith("__")
        if private_module or private_name:
            bad.append(f"line {line}: {target}{'.' + name if name else ''}")
    assert bad == [], f"{module} imports private names of another package: {bad}"


def _dotted(node: ast.AST) -> str:
    """``a.b.c`` for a Name/Attribute chain, "" otherwise."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        head = _dotted(node.value)
        return f"{head}.{node.attr}" if head else ""
    return ""


def test_private_attribute_access_across_packages_is_absent() -> None:
    """``rs._pid_alive``-style use of another module's private function through a module alias."""
    bad = []
    for module, path in MODULES.items():
        tree = _tree(module)
        aliases: dict[str, str] = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and _resolve(module, node).split(".")[0] == "ftclab":
                for a in node.names:
                    sub = f"{_resolve(module, node)}.{a.name}"
                    if sub in MODULES:
                        aliases[a.asname or a.name] = sub
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in MODULES and a.asname:
                        aliases[a.asname] = a.name
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute):  # rs._x, ftclab.store.runstore._x
                owner, attr = _dotted(node.value), node.attr
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "getattr"
                  and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant)
                  and isinstance(node.args[1].value, str)):  # getattr(rs, "_x")
                owner, attr = _dotted(node.args[0]), node.args[1].value
            else:
                continue
            if not attr.startswith("_") or attr.startswith("__"):
                continue
            target = aliases.get(owner, owner)
            if target in MODULES and target.rpartition(".")[0] != package and target != package:
                bad.append(f"{module}:{node.lineno}: {target}.{attr}")
    assert bad == [], f"private names used through a module: {bad}"


def test_typer_is_used_through_its_public_api() -> None:
    bad = []
    for module in MODULES:
        for node in ast.walk(_tree(module)):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [f"{module}:{node.lineno}: {n}" for n in names
                    if n.split(".")[0] in ("typer", "click") and any(p.startswith("_") for p in n.split("."))]
    assert bad == []


def test_no_function_of_the_simulation_core_takes_more_than_16_parameters() -> None:
    # Beyond a handful of arguments a reader cannot tell which is which: the kernel takes typed records
    # (ftclab.sim.records). 16 leaves room for a law's 12 base arguments and its optional ones.
    long = []
    for module in MODULES:
        if not module.startswith("ftclab.sim"):
            continue
        for node in ast.walk(_tree(module)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                a = node.args
                count = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
                if count > 16:
                    long.append(f"{module}:{node.lineno}: {getattr(node, 'name', 'lambda')} takes {count}")
    assert long == []
