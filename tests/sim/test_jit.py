"""The compiled-code cache key (ftclab.sim.jit): derived from what the code imports, never from a list.

Checked against Python itself: every ftclab module that importing the kernel and the built-in laws
really loads is among the sources that key the cache. And end to end: after a plugin's helper
module is edited, the next process runs the new code (the cache cannot serve the old one).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from ftclab.sim import jit

ROOT = Path(__file__).resolve().parents[2]


def test_every_module_the_kernel_loads_keys_the_cache() -> None:
    # A fresh interpreter: what importing the numeric core loads, as Python (not a scan) sees it.
    code = ("import sys, ftclab.sim.kernel, ftclab.sim.lawgen, ftclab.sim.controllers, ftclab.sim.engine; "
            "print('\\n'.join(sorted(m.__file__ for n, m in sys.modules.items() "
            "if n.startswith('ftclab.sim') and getattr(m, '__file__', None))))")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                            check=True).stdout.split()
    keyed = {str(p) for p in jit.kernel_sources()}
    compiled = [f for f in loaded if "@njit" in Path(f).read_text() or "cfunc" in Path(f).read_text()]
    assert compiled and set(compiled) <= keyed, sorted(set(compiled) - keyed)
    # what compiles, and what it imports, is there; the scenario schema and the engine's Python are not
    assert {"kernel.py", "plants.py", "rigidbody.py", "linalg.py", "gains.py", "inftsmc.py", "common.py"} <= {
        Path(k).name for k in keyed}
    assert not {"scenario.py", "engine.py", "build.py"} & {Path(k).name for k in keyed}


def test_the_graph_follows_imports_in_functions_and_skips_type_checking(tmp_path: Path) -> None:
    pkg = tmp_path / "pk"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pk import b\nfrom .c import thing as other\n")
    (pkg / "b.py").write_text("def f():\n    import pk.d\n    return 1\n")
    (pkg / "c.py").write_text(textwrap.dedent("""
        from typing import TYPE_CHECKING
        if TYPE_CHECKING:
            from pk import never
        else:
            from pk import e
        thing = 1
        from pk import (
            f,  # a comment in a parenthesised list
        )
    """))
    for name in ("d", "e", "f", "never"):
        (pkg / f"{name}.py").write_text("")
    files = jit.import_graph(["pk.a"], search=[tmp_path], keep=lambda p: True)
    assert sorted(p.name for p in files) == ["__init__.py", "a.py", "b.py", "c.py", "d.py", "e.py", "f.py"]


def test_a_plugin_digest_covers_its_helper_modules_and_not_installed_packages(tmp_path: Path) -> None:
    (tmp_path / "helper_mod.py").write_text("X = 1\n")
    plugin = tmp_path / "plug.py"
    plugin.write_text("import numpy\nimport ftclab\nimport helper_mod\n")
    before = jit.local_sources_digest(plugin)
    (tmp_path / "helper_mod.py").write_text("X = 2\n")
    assert jit.local_sources_digest(plugin) != before
    lone = tmp_path / "lone.py"
    lone.write_text("import numpy\nimport ftclab\n")
    import hashlib

    assert jit.local_sources_digest(lone) == hashlib.sha256(lone.read_bytes()).hexdigest()


_PLUGIN = '''
import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).parent))
from gainhelper import offset
from ftclab import Param, controller

@controller("helped", params={"kp": Param(1.0, gt=0.0)})
def helped(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
    for i in range(q.shape[0]):
        u[i] = offset(p.kp)
'''

_RUN = ('import sys, ftclab; ftclab.load_plugin(sys.argv[1]); r = ftclab.run_scenario(sys.argv[2], runs_dir=sys.argv[3]); '
        'print(r.signals("helped")["u"][-1, 0])')


def test_editing_a_module_a_plugin_imports_compiles_the_law_anew(tmp_path: Path) -> None:
    # Two processes, as a user meets it: numba's cache outlives the first one.
    (tmp_path / "gainhelper.py").write_text("from numba import njit\n\n@njit(cache=True)\ndef offset(k):\n"
                                            "    return 1.5 * k\n")
    (tmp_path / "plug.py").write_text(textwrap.dedent(_PLUGIN))
    scenario = tmp_path / "s.toml"
    scenario.write_text(textwrap.dedent('''
        name = "helped"
        [sim]
        duration = 0.01
        [plant]
        model = "two_link_tool"
        [reference]
        kind = "setpoint"
        position = [0.0, 0.0]
        [controllers.helped]
    '''))
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    args = [sys.executable, "-c", _RUN, str(tmp_path / "plug.py"), str(scenario), str(tmp_path / "runs")]
    first = subprocess.run(args, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    (tmp_path / "gainhelper.py").write_text("from numba import njit\n\n@njit(cache=True)\ndef offset(k):\n"
                                            "    return 2.5 * k\n")
    second = subprocess.run(args, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    # u = offset(kp) with kp = 1: 1.5 N m before the edit, 2.5 N m after (a constant is logged exactly)
    assert float(first.stdout.split()[-1]) == 1.5 and float(second.stdout.split()[-1]) == 2.5
