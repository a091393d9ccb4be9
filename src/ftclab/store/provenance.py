"""Provenance of a run or campaign: git state, package versions, Python and platform.

Recorded in every manifest so that a run can be traced to the code and machine that made it.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from ftclab.version import __version__

#: Dependencies whose versions go into the manifest: distribution name -> module name.
DEPENDENCIES = {"numpy": "numpy", "numba": "numba", "llvmlite": "llvmlite", "scipy": "scipy",
                "pydantic": "pydantic", "protobuf": "google.protobuf",
                "zstandard": "zstandard", "tomli-w": "tomli_w", "typer": "typer", "rich": None}


def git_info(where: Path) -> dict[str, Any] | None:
    """Top folder, commit and dirty flag of the git work tree holding ``where`` (None outside one)."""
    def git(*args: str) -> str | None:
        try:
            p = subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return p.stdout.strip() if p.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    if top is None:
        return None
    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"root": top, "commit": commit, "dirty": None if status is None else bool(status)}


def git_state(where: Path) -> dict[str, Any]:
    """``{"cwd": git of where, "ftclab": git of ftclab's own source if that is another repository}``."""
    cwd = git_info(where)
    src = git_info(Path(__file__).resolve().parent)
    return {"cwd": cwd, "ftclab": src if src and (not cwd or src["root"] != cwd["root"]) else None}


class GitProbe:
    """Git commit and dirty flag of a directory (and of ftclab's source), found in a thread."""

    def __init__(self, where: Path) -> None:
        self.where = where
        self._result: dict[str, Any] = {}
        self._thread = threading.Thread(target=self._probe, daemon=True)
        self._thread.start()

    def _probe(self) -> None:
        self._result = git_state(self.where)

    def get(self) -> dict[str, Any]:
        self._thread.join(timeout=15)
        return self._result


def versions() -> dict[str, str | None]:
    """Versions of ftclab and its dependencies (from loaded modules; else package metadata)."""
    out: dict[str, str | None] = {"ftclab": __version__}
    for dist, module in DEPENDENCIES.items():
        mod = sys.modules.get(module) if module else None
        version = getattr(mod, "__version__", None)
        if not isinstance(version, str):
            from importlib import metadata

            try:
                version = metadata.version(dist)
            except metadata.PackageNotFoundError:
                version = None
        out[dist] = version
    return out


def environment() -> dict[str, Any]:
    return {
        "versions": versions(),
        "python": {
            "version": platform.python_version(),
            "implementation": platform.python_implementation(),
            "executable": sys.executable,
        },
        "platform": {
            "system": platform.system(),
            "release": platform.release(),
            "machine": platform.machine(),
            "node": platform.node(),
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
        },
    }


PLUGINS_DIR = "plugins"
"""The folder of a run (or campaign) that holds a copy of each plugin file its controllers came from."""


def plugin_files(laws: Any) -> list[tuple[str, bytes | None, dict[str, Any]]]:
    """The plugin files behind ``laws`` (LawSpecs; built-ins skipped), one per file.

    Each: (the copy's name under :data:`PLUGINS_DIR`, its text or None when the file changed after it
    was loaded, the manifest entry {file, sha256, controllers, source}).
    """
    from ftclab.sim.registry import law_source

    by_digest: dict[str, list[Any]] = {}
    for law in laws:
        if not law.builtin:
            by_digest.setdefault(law.digest, []).append(law)
    out: list[tuple[str, bytes | None, dict[str, Any]]] = []
    names: set[str] = set()
    for digest, group in by_digest.items():
        law = group[0]
        name = Path(law.origin).name or f"{law.name}.py"
        if name in names:  # two files of one name: keep both
            name = f"{Path(name).stem}-{digest[:8]}.py"
        names.add(name)
        text = law_source(law)
        entry = {"file": f"{PLUGINS_DIR}/{name}" if text is not None else None, "sha256": digest,
                 "controllers": sorted({x.name for x in group}), "source": law.origin}
        out.append((name, text, entry))
    return out


URDF_DIR = "urdf"
"""The folder of a run that holds a copy of the user's URDF file its plant was read from."""


def urdf_files(scenario: Any) -> list[tuple[str, bytes, dict[str, Any]]]:
    """The user's URDF file behind a scenario's plant (none for a shipped robot or a planar arm).

    Each: (the copy's name under :data:`URDF_DIR`, its text as parsed (``UrdfArm.text``), the manifest entry {file, sha256, source,
    meshes}); meshes: each ``<mesh filename>`` the URDF names, with the sha256 of the file it resolves
    to beside the URDF (None when it cannot be found: a ``package://`` path, or missing). The meshes
    only draw the arm (``ftclab replay``); the simulation reads the URDF alone, so a copy of it is what
    ``ftclab rerun`` needs.
    """
    import hashlib

    plant = getattr(scenario, "plant", None)
    if getattr(plant, "model", None) != "urdf" or getattr(plant, "urdf", None) is None:
        return []
    arm = plant.arm
    path = Path(arm.urdf)  # the file the arm was read from
    # the bytes that were parsed and simulated, not the file now: it may have been edited since
    text = arm.text or path.read_bytes()
    meshes = []
    for name in _mesh_names(text):
        where = name[len("file://"):] if name.startswith("file://") else name
        digest = None
        if "://" not in where:
            f = Path(where) if Path(where).is_absolute() else path.parent / where
            try:
                digest = hashlib.sha256(f.read_bytes()).hexdigest()
            except OSError:
                digest = None
        meshes.append({"filename": name, "sha256": digest})
    entry = {"file": f"{URDF_DIR}/{path.name}", "sha256": hashlib.sha256(text).hexdigest(), "source": str(path),
             "meshes": meshes}
    return [(path.name, text, entry)]


def _mesh_names(text: bytes) -> list[str]:
    """The distinct ``filename`` of every ``<mesh>`` of a URDF, in order (none if it does not parse)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return []
    names = [m.get("filename") for m in root.iter("mesh")]
    return list(dict.fromkeys(n for n in names if n))


def plugin_code(laws: Any) -> dict[str, dict[str, str]]:
    """What each plugin law behind ``laws`` (LawSpecs; built-ins skipped) is made of, by controller type:
    {file, sha256 of the file, code: the digest of the file and of the modules it imports from beside it
    (:func:`ftclab.sim.lawgen.code_digest`)}. A campaign keeps it, and refuses to resume once it changed."""
    from ftclab.sim.lawgen import code_digest

    return {law.name: {"file": law.origin, "sha256": law.digest, "code": code_digest(law)}
            for law in laws if not law.builtin}


def changed_plugin(recorded: Any, now: dict[str, dict[str, str]]) -> tuple[str, str] | None:
    """(the file, one sentence) of the first law whose code differs from what ``recorded`` (a
    :func:`plugin_code` of earlier) says, or None when every law recorded there is the same code."""
    if not isinstance(recorded, dict):
        return None
    for name, cur in now.items():
        old = recorded.get(name)
        if not isinstance(old, dict) or old.get("code") == cur["code"]:
            continue
        what = ("the file" if old.get("sha256") != cur["sha256"] else "a module it imports")
        return cur["file"], (f"controller {name!r}: {what} changed since the campaign started (code "
                             f"{str(old.get('code'))[:12]}… then, {cur['code'][:12]}… now)")
    return None
