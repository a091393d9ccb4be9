"""The campaign's two backends implement one interface (ftclab.studies.campaign.backends.Backend).

The loop of ftclab.studies.campaign.run drives a backend only through the Protocol's members, so
a backend that lacks one, or spells it or its parameters differently, fails here rather than in
the middle of a campaign on a cluster. Neither backend is started: a LocalBackend would start
processes and a DaskBackend needs a scheduler; the checks are of the classes (isinstance on an
instance made without __init__, whose attributes are the ones __init__ sets). The local workers'
preload is checked in a fresh process (only one shows what an import loads).
"""

from __future__ import annotations

import inspect
import typing

import pytest

from ftclab.studies.campaign.backends import Backend, DaskBackend, LocalBackend

BACKENDS = [LocalBackend, DaskBackend]
METHODS = ["submit", "wait", "request_stop", "close"]


def _bare(cls: type) -> object:
    """An instance without its __init__ (no processes, no cluster), its data members set as __init__ does."""
    obj = cls.__new__(cls)
    obj.workers = 1  # type: ignore[attr-defined]
    obj.label = "test"  # type: ignore[attr-defined]
    return obj


def _params(fn: object) -> list[tuple[str, object, object]]:
    sig = inspect.signature(fn)  # type: ignore[arg-type]
    return [(p.name, p.kind, p.default) for p in sig.parameters.values()]


def test_the_protocol_names_what_the_loop_uses() -> None:
    # the members the loop calls (ftclab.studies.campaign.run._execute, _stop, run_campaign): a
    # new call there without a member here would be duck typing again
    import ftclab.studies.campaign.run as run

    source = inspect.getsource(run)
    used = {name for name in ("workers", "label", *METHODS) if f"backend.{name}" in source}
    assert used == {"workers", "label", *METHODS}
    members = {n for n in dir(Backend) if not n.startswith("_")} | set(typing.get_type_hints(Backend))
    assert members == used


@pytest.mark.parametrize("cls", BACKENDS, ids=lambda c: c.__name__)
def test_each_backend_is_a_backend(cls: type) -> None:
    assert isinstance(_bare(cls), Backend)


@pytest.mark.parametrize("cls", BACKENDS, ids=lambda c: c.__name__)
def test_each_backend_has_the_protocols_signatures(cls: type) -> None:
    for name in METHODS:
        assert _params(getattr(cls, name)) == _params(getattr(Backend, name)), name
    hints = typing.get_type_hints(cls)
    for name, typ in typing.get_type_hints(Backend).items():
        assert hints.get(name) == typ, name  # declared on the class, with the Protocol's type


def test_a_misnamed_method_is_not_a_backend() -> None:
    # the negative control of the isinstance check: LocalBackend with wait() spelled wait_for()
    class Misnamed(LocalBackend):
        wait = None  # type: ignore[assignment]

        def wait_for(self, futures: object, timeout: float) -> set[object]:  # pragma: no cover
            return set()

    class Missing:
        workers, label = 1, "x"

        def submit(self, ctx: object, batch: object) -> object: ...  # pragma: no cover
        def wait(self, futures: object, timeout: float) -> set[object]: ...  # pragma: no cover
        def close(self, abandon: bool = False) -> None: ...  # pragma: no cover

    assert not isinstance(_bare(Misnamed), Backend)
    assert not isinstance(Missing(), Backend)  # no request_stop


# The scenario both processes simulate: the paper's arm and law (its Cholesky solve included), a
# fault, 0.2 s (short: one kernel load, a few hundred steps).
_PRELOAD_PROBE = """
import gc, hashlib, json, sys
import ftclab.studies.campaign.preload  # what the forkserver of the local workers imports
linalg_loaded = "scipy.linalg" in sys.modules
gc_on = gc.isenabled()  # the preload imports with collection off: the workers forked after it need it on
import numba.np.arraymath
from tests_probe_scenario import digest
print(json.dumps({"gc": gc_on, "linalg": linalg_loaded, "blas": numba.np.arraymath._HAVE_BLAS,
                  "blas_file": sys.modules["scipy.linalg.cython_blas"].__file__, "digest": digest()}))
"""

_SCENARIO = """
import hashlib
import numpy as np


def digest():
    from ftclab.sim.build import build
    from ftclab.sim.engine import simulate
    from ftclab.sim.scenario import parse_scenario

    data = {"name": "t", "sim": {"duration": 0.2}, "plant": {"model": "two_link_tool"},
            "reference": {"kind": "sinusoid", "offset": [0.33, 0.41], "amplitude": [0.1, 0.1],
                          "omega": [3.0, 3.0], "phase": [0.54, 2.1108]},
            "faults": [{"joint": 2, "kind": "additive_acceleration", "expression": "-0.2*u2", "start": 0.1}],
            "controllers": {"inftsmc": {}}}
    h = hashlib.sha256()
    for spec in build(*parse_scenario(data)):
        res = simulate(spec)
        for name in sorted(res.signals):
            h.update(name.encode() + np.ascontiguousarray(res.signals[name]).tobytes())
    return h.hexdigest()
"""


def test_the_workers_preload_gives_numba_its_blas_without_scipy_linalg_and_leaves_gc_on(tmp_path) -> None:
    # The preload loads scipy's cython_blas alone (scipy.linalg's __init__ is 0.2-0.3 s of every
    # campaign's start); numba must still find a BLAS, the module must be scipy's own extension,
    # and a simulation in that process must log exactly the signals of a normal process (this one,
    # where scipy.linalg is imported the usual way).
    import importlib.util
    import json
    import subprocess
    import sys

    from helpers import cli_env

    (tmp_path / "tests_probe_scenario.py").write_text(_SCENARIO)
    env = cli_env()
    env["PYTHONPATH"] = f"{env['PYTHONPATH']}:{tmp_path}"
    p = subprocess.run([sys.executable, "-c", _PRELOAD_PROBE], env=env, capture_output=True, text=True, check=True)
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert got["gc"] is True and got["linalg"] is False and got["blas"] is True
    import scipy.linalg.cython_blas

    assert got["blas_file"] == scipy.linalg.cython_blas.__file__
    spec = importlib.util.spec_from_file_location("tests_probe_scenario", tmp_path / "tests_probe_scenario.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    assert got["digest"] == mod.digest()
