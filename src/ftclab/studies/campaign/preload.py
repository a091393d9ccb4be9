"""Preloaded by the forkserver of a campaign's local workers: the numeric stack and the kernel.

The forkserver is a fresh, single-threaded process; it imports this module once, then forks every
worker process from itself, so the workers start with numba, pydantic and the compiled kernel
already loaded (forking a process without threads is safe with numba; forking the campaign's own
process, which has threads, would not be). Nothing here may raise: a failure only means the
workers load what they need themselves.
"""

from __future__ import annotations

import gc
import sys

#: The extension modules numba's BLAS/LAPACK bindings import (scipy's Fortran-free C API to them).
_BLAS_MODULES = ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack")


def _blas_alone() -> None:
    """Load scipy's cython_blas and cython_lapack without running ``scipy.linalg/__init__``.

    numba imports ``scipy.linalg.cython_blas`` when its first cached function is loaded (it checks
    that a BLAS is there); the package's ``__init__`` costs ~0.2-0.3 s of the preload (scipy's
    array-API layer, numpy.f2py), and no ftclab kernel needs the rest of scipy.linalg. The two
    extension modules are loaded by the loader a normal import would use, under their own names,
    so numba (and a later ``import scipy.linalg.cython_blas``) find the same module objects (only
    the ``cython_blas`` attribute of a later-imported scipy.linalg is missing). Any failure
    leaves sys.modules as it was: numba then imports them the usual way.
    """
    import importlib.machinery
    import importlib.util
    from pathlib import Path

    loaded: list[str] = []
    try:
        import scipy

        linalg = Path(scipy.__file__).parent / "linalg"
        for name in _BLAS_MODULES:
            if name in sys.modules:
                continue
            stem = name.rpartition(".")[2]
            files = [linalg / (stem + suffix) for suffix in importlib.machinery.EXTENSION_SUFFIXES
                     if (linalg / (stem + suffix)).is_file()]  # the .so, not the .pxd beside it
            spec = importlib.util.spec_from_file_location(name, files[0]) if files else None
            if spec is None or spec.loader is None:
                raise ImportError(name)
            module = importlib.util.module_from_spec(spec)
            sys.modules[name] = module
            loaded.append(name)
            spec.loader.exec_module(module)
    except Exception:
        for name in loaded:
            sys.modules.pop(name, None)


def _warm() -> None:
    from ftclab.sim.scenario import parse_scenario
    from ftclab.studies.campaign.workers import prepare

    data = {
        "name": "preload",
        "sim": {"duration": 0.001},
        "plant": {"model": "two_link_tool"},
        "reference": {"kind": "sinusoid", "offset": [0.33, 0.41], "amplitude": [0.1, 0.1],
                      "omega": [3.0, 3.0], "phase": [0.54, 2.1108]},
        "disturbance": {"kind": "paper_eq40"},
        "faults": [{"joint": 2, "kind": "additive_acceleration", "expression": "-0.2*u2", "start": 0.0}],
        "controllers": {"inftsmc": {}},
    }
    sc, ctrls = parse_scenario(data)
    # Not full: the forkserver's preload is the campaign's critical path (every worker waits for it)
    # and most campaigns log metrics only; a log = "full" worker imports the run writer and MCAP
    # (~0.05 s) in its own initializer, in parallel with the other workers.
    prepare((sc, ctrls, ()), full=False)


# No collection while importing: the imports make many objects and few cycles, and gen-0 collections
# in the middle of them cost ~0.1 s of this preload (the workers' critical path); one collection at
# the end, then the survivors are frozen and collection is back on for the workers forked from here.
gc.disable()
try:
    _blas_alone()
    _warm()
except Exception:  # pragma: no cover - the workers will load the kernel themselves
    pass
finally:
    gc.collect()
    gc.freeze()
    gc.enable()
