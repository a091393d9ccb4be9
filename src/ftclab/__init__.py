"""ftclab: a lab for fault-tolerant sliding-mode control of robot manipulators.

The Python API, for notebooks and scripts (docs/api.md)::

    import ftclab
    run = ftclab.run_scenario("scenarios/fault.toml", overrides=["sim.duration=2"])
    e = run.signals("inftsmc")["e"]          # (T, n) tracking error [rad]

Your own control law, registered with a decorator (docs/controllers.md)::

    @ftclab.controller("pd", params={"kp": ftclab.Param(100.0, unit="1/s²", gt=0.0)})
    def pd(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz): ...

Every CLI start imports this package, so it imports nothing heavy: the names below are loaded
on first use (PEP 562), except the exceptions and the version (standard library only).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ftclab.errors import FtclabError, LogError, PluginError, RunError, ScenarioError, SweepError, TuneError
from ftclab.version import __version__

if TYPE_CHECKING:  # pragma: no cover
    import os
    from typing import Any, Sequence

    from ftclab.sim.law import Param, controller
    from ftclab.store.reader import Run
    from ftclab.store.resolve import find_runs, open_run
    from ftclab.store.runner import Plan

__all__ = [
    "__version__",
    "load_scenario",
    "run_scenario",
    "open_run",
    "find_runs",
    "Plan",
    "Run",
    "controller",
    "Param",
    "load_plugin",
    "FtclabError",
    "ScenarioError",
    "RunError",
    "LogError",
    "SweepError",
    "PluginError",
    "TuneError",
]

# name -> the module that defines it, imported by __getattr__ on first access
_LAZY = {
    "open_run": "ftclab.store.resolve",
    "find_runs": "ftclab.store.resolve",
    "Run": "ftclab.store.reader",
    "Plan": "ftclab.store.runner",
    "controller": "ftclab.sim.law",
    "Param": "ftclab.sim.law",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'ftclab' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


def load_plugin(path: str | os.PathLike[str]) -> tuple[str, ...]:
    """Import a plugin file, as ``--plugin FILE.py`` does; return the controller types it defines.

    Runs made afterwards keep a copy of the file and its sha256. Raises PluginError naming the file.
    """
    from ftclab.sim.registry import load_file

    return load_file(path).controllers


def load_scenario(path: str | os.PathLike[str], overrides: Sequence[str] | None = None) -> "Plan":
    """Read, override and validate a scenario file, as ``ftclab run`` does before simulating.

    ``overrides``: dotted ``key=value`` strings, as ``ftclab run --set`` takes them
    (``["sim.duration=2", "controllers.inftsmc.zeta=90"]``). Returns a :class:`Plan`:
    ``.scenario`` (the validated model), ``.controllers`` and ``.labels`` (scenario order),
    ``.resolved`` (the resolved scenario as a dict), ``.resolved_toml``, ``.path``. Pass it to
    :func:`run_scenario` to run it. Raises ScenarioError naming the file and field.
    """
    from ftclab.store.runner import plan_run

    return plan_run(path, overrides=list(overrides or ()))


def run_scenario(
    scenario: "str | os.PathLike[str] | Plan",
    *,
    overrides: Sequence[str] | None = None,
    only: Sequence[str] | None = None,
    runs_dir: str | os.PathLike[str] | None = None,
) -> "Run":
    """Run a scenario and store it exactly as ``ftclab run`` does; return the stored :class:`Run`.

    ``scenario``: a scenario file, or a :class:`Plan` from :func:`load_scenario` (run as loaded;
    with ``overrides`` or ``only`` it is planned again from its file: its overrides, then these,
    like ``ftclab run FILE --set ... --only ...``). ``only``: the controller labels to run
    (default all). ``runs_dir``: default ``$FTCLAB_RUNS_DIR``, else ``./runs``.

    Prints nothing. A KeyboardInterrupt propagates and leaves no run behind (the CLI, which
    handles the signal itself, keeps an interrupted run instead). Raises ScenarioError before
    anything is written, RunError when the runs directory cannot be used.
    """
    from ftclab.store import runstore as rs
    from ftclab.store.reader import Run
    from ftclab.store.runner import Plan, execute, plan_run

    if isinstance(scenario, Plan):
        plan = scenario
        if overrides or only:
            plan = plan_run(plan.path, only=list(only or plan.only),
                            overrides=[*plan.overrides, *(overrides or ())])
    else:
        plan = plan_run(scenario, only=list(only or ()), overrides=list(overrides or ()))
    outcome = execute(plan, rs.runs_dir(runs_dir))
    return Run(outcome.run_id, outcome.run_dir, manifest=rs.read_manifest(outcome.run_dir)).load()
