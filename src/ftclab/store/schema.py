"""The JSON types of the run files ftclab reads back (manifest.json, metrics.json).

Checked once where a file is read, so that no consumer meets a number where it expects an object:
a run with a wrong type is one error naming the file and the field, and ``ftclab runs`` lists it as
unreadable while listing the others.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ftclab.errors import RunError

# A spec: a tuple of Python types, a dict
# (an object: the keys listed are checked when present, others are let through for newer
# writers), _Each (an object of names, e.g. controller labels, each value to the spec), _List.


@dataclass(frozen=True)
class _Each:
    of: Any


@dataclass(frozen=True)
class _List:
    of: Any


@dataclass(frozen=True)
class _Opt:  # null or the spec
    of: Any


_STR = (str,)
_INT = (int,)
_NUM = (int, float)
_OPT_STR = (str, type(None))
_OPT_NUM = (int, float, type(None))
_GIT = _Opt({"root": _OPT_STR, "commit": _OPT_STR, "dirty": (bool, type(None))})

MANIFEST_SPEC: dict[str, Any] = {
    "format": _INT, "run_id": _STR, "status": _STR, "pid": _INT, "interrupted_by": _OPT_STR,
    "scenario": {"name": _STR, "description": _STR, "file": _STR, "file_abs": _STR, "hash": _STR,
                 "overrides": _List(_STR), "only": _List(_STR)},
    "seed": (int, type(None)), "command": _STR, "argv": _List(_STR), "cwd": _STR,
    "started_at": _OPT_STR, "ended_at": _OPT_STR, "wall_time": _OPT_NUM,
    "controllers": _Each({"type": _STR, "status": _STR, "duration": _NUM, "t_stop": _NUM, "wall_time": _OPT_NUM}),
    "versions": _Each(_OPT_STR),
    "python": {"version": _STR, "implementation": _STR, "executable": _OPT_STR},
    "platform": {"system": _STR, "release": _STR, "machine": _STR, "node": _STR, "platform": _STR,
                 "cpus": (int, type(None))},
    "git": _GIT, "ftclab_git": _GIT,
    "files": _Each(_INT),
    "checksums": _Each(_STR),
    # controller label -> signal -> "sha256:<hex>" of the logged array's bytes (ftclab.store.digest)
    "digests": _Each(_Each(_STR)),
    "rerun_of": _STR,  # ftclab rerun: the id of the run re-run (ftclab.store.rerun)
    # the plugin files behind the run's controllers (ftclab.store.provenance.plugin_files); file: the
    # copy in the run (null when the file had changed since it was loaded)
    "plugins": _List({"file": _OPT_STR, "sha256": _STR, "controllers": _List(_STR), "source": _STR}),
    # the user's URDF file the plant was read from (ftclab.store.provenance.urdf_files): file, its copy in the run
    "urdf": _List({"file": _STR, "sha256": _STR, "source": _STR,
                   "meshes": _List({"filename": _STR, "sha256": _OPT_STR})}),
}
"""manifest.json (format 1), as :mod:`ftclab.store.runner` writes it."""

_VALUE = (int, float, type(None))
METRICS_SPEC: Any = _Each({
    "status": _STR, "t_stop": _OPT_NUM, "duration": _OPT_NUM, "samples": _INT, "wall_time": _OPT_NUM,
    "per_joint": _Each(_List(_VALUE)),
    "overall": _Each((int, float, type(None), list)),  # a number, or one per joint (lambda_hat_final)
})
"""metrics.json: controller label → metrics (:func:`ftclab.sim.metrics.compute_metrics`). Its torque metrics
are of interval means: peak_u of the command u (each logged row its mean over the log interval), energy
and chattering of the torque τ the plant received (energy the logged tau_energy at the end, ∫τ² dt by the
RK4 quadrature). Runs whose log has no tau_energy (written before) computed all three from the samples of
u at the log times, energy by the trapezoid."""


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true/false"
    return {dict: "an object", list: "a list", str: "a string"}.get(type(v), "a number")


def _expected(types: tuple[type, ...]) -> str:
    names = {str: "a string", int: "a whole number", float: "a number", bool: "true/false", list: "a list",
             type(None): "null"}
    out = list(dict.fromkeys(names[t] for t in types))
    if "a whole number" in out and "a number" in out:
        out.remove("a whole number")
    return " or ".join(out)


def _type_error(value: Any, spec: Any, where: str) -> tuple[str, str] | None:
    """(field, reason) of the first value of ``value`` that does not fit ``spec``, else None."""
    if isinstance(spec, _Opt):
        return None if value is None else _type_error(value, spec.of, where)
    if isinstance(spec, tuple):
        if isinstance(value, bool) and bool not in spec:  # JSON true is not a number here
            return where, f"must be {_expected(spec)}, not {_kind(value)}"
        if isinstance(value, spec):
            if isinstance(value, list):  # a list in a tuple spec: its items are values
                for i, x in enumerate(value):
                    err = _type_error(x, _VALUE, f"{where}.{i}")
                    if err:
                        return err
            return None
        return where, f"must be {_expected(spec)}, not {_kind(value)}"
    if isinstance(spec, _List):
        if not isinstance(value, list):
            return where, f"must be a list, not {_kind(value)}"
        for i, x in enumerate(value):
            err = _type_error(x, spec.of, f"{where}.{i}")
            if err:
                return err
        return None
    if not isinstance(value, dict):
        return where, f"must be an object, not {_kind(value)}"
    items = value.items() if isinstance(spec, _Each) else ((k, value[k]) for k in spec if k in value)
    for k, x in items:
        err = _type_error(x, spec.of if isinstance(spec, _Each) else spec[k], f"{where}.{k}" if where else k)
        if err:
            return err
    return None


def check_types(data: dict[str, Any], spec: Any, path: Path) -> dict[str, Any]:
    """``data`` itself if it fits ``spec``, else RunError naming the file and the first field that does not."""
    err = _type_error(data, spec, "")
    if err:
        raise RunError(err[1], file=str(path), field=err[0] or None)
    return data
