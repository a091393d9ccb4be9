"""Native code for control laws: one numba ``cfunc`` per (law, joint count, array sizes).

The kernel compiles once per joint count and calls every law, built in or plugin, through one C
signature (:data:`SIGNATURE`), as it calls the scenario's expressions (:mod:`ftclab.sim.exprgen`).
For each law this module writes a small wrapper, compiled and cached on disk like the kernel: it
lays numpy arrays of fixed shapes over the kernel's pointers (so the law's loops over joints see a
compile-time n), zeroes ``dz`` and ``ub`` and calls the law, compiled in nopython mode with
numba's numpy error model (a division by zero gives inf or nan, as in the kernel).

A law that raises (its own ``raise``, or an index out of bounds: a plugin's law is compiled with
numba's bounds checks) does not print and carry on: the wrapper catches the exception in compiled
code and returns :data:`LAW_RAISED`, the kernel stops at that call (``STATUS_LAW_ERROR``), and
:func:`failure` calls the Python law once with the same inputs to name the exception, its message
and the plugin's line, as a :class:`PluginError`. (A numba ``cfunc`` cannot propagate an exception;
the law is called through a non-inlined ``body`` because numba's ``try`` does not catch a ``raise``
inlined into it.) The built-in laws keep no bounds checks: their indexing is tested, and the
paper's runs keep their speed.

The wrapper's text names the law and a digest of the file that defines it and of the modules that
file imports (:func:`code_digest`), so an edited plugin or helper module gets a new wrapper (and a
new compilation) instead of a stale cached one.

Calling convention::

    law(t: float64, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, ub, work: float64*) -> int64
    (0: returned, LAW_RAISED: raised)
"""

from __future__ import annotations

import hashlib
import tempfile
import traceback
from pathlib import Path
from typing import Any, Callable, Mapping

import numba
import numpy as np
from numba import types
from numba.core.extending import intrinsic
from numba.core.imputils import impl_ret_borrowed

import ftclab.sim.jit  # noqa: F401  (cache location; before any @njit)
from ftclab.sim.jit import local_sources_digest
from ftclab.sim import gains  # noqa: F401  (the wrappers' type of p: its sources key the cache)
from ftclab.errors import PluginError
from ftclab.sim.exprgen import load_generated
from ftclab.sim.law import LawSpec, Sizes
from ftclab.sim.registry import laws

_PTR = types.CPointer(types.float64)
SIGNATURE = types.int64(types.float64, *([_PTR] * 14))
"""``(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz, out, ub, work) -> status``; see the module docstring."""

LAW_RAISED = 1
"""What a wrapper returns when its law raised (0 when it returned)."""

_ARRAY_ARGS = ("q", "qd", "qr", "qdr", "qddr", "M", "h", "z", "p", "u", "dz", "out", "ub", "work")
#: The inputs a law reads only: they are the kernel's own arrays (M, h are the plant's when the model is
#: exact), so the wrapper hands them over read-only, and a law that writes one does not compile.
READ_ONLY = ("q", "qd", "qr", "qdr", "qddr", "M", "h", "z")


@intrinsic
def readonly(typingctx, arr):  # noqa: ANN001, ANN201 - a numba intrinsic
    """The same array typed read-only (no copy: the type forbids writes, the code is unchanged)."""
    if not isinstance(arr, types.Array):
        return None
    ro = arr.copy(readonly=True)

    def codegen(context, builder, sig, args):  # noqa: ANN001, ANN202
        return impl_ret_borrowed(context, builder, ro, args[0])

    return ro(arr), codegen

_JITTED: dict[str, tuple[str, Any]] = {}


def checked(spec: LawSpec) -> bool:
    """Whether the law is compiled with bounds checks: every plugin (an index out of bounds would
    silently write over the kernel's other arrays); the built-ins are not."""
    return not spec.builtin


def jitted(name: str, digest: str) -> Any:
    """The law ``name`` compiled for nopython calls (the generated wrappers import it from here)."""
    spec = laws().get(name)
    if spec is None or spec.digest != digest:
        raise PluginError(f"controller {name!r} of sha256 {digest[:12]} is not loaded (load its plugin first)")
    got = _JITTED.get(name)
    if got is None or got[0] != spec.digest:
        fn = numba.njit(error_model="numpy", inline="always", boundscheck=checked(spec))(spec.fn)
        got = _JITTED[name] = (spec.digest, fn)
    return got[1]


def code_digest(spec: LawSpec) -> str:
    """What a law's compiled code is made of: its file's digest and, for a plugin, the digest of the
    modules that file imports from outside installed packages (:func:`ftclab.sim.jit.local_sources_digest`),
    so that editing a helper module compiles anew. Built-ins: their sources key the cache directory."""
    if spec.builtin or not spec.origin:
        return spec.digest
    try:
        return f"{spec.digest}+{local_sources_digest(spec.origin)[:32]}"
    except OSError:  # the file went away since it was loaded: its digest is all there is
        return spec.digest


def source(spec: LawSpec, n: int, sz: Sizes, fields: tuple[tuple[str, str, int], ...], digest: str) -> str:
    """The Python source of the native wrapper of ``spec`` for n joints; ``fields``: the layout of its
    gains (:func:`ftclab.sim.law.gain_fields`), which the law reads by name or by index."""
    n_params = sum(w for _, _, w in fields)
    shapes = {"q": (n,), "qd": (n,), "qr": (n,), "qdr": (n,), "qddr": (n,), "M": (n, n), "h": (n,),
              "z": (sz.state,), "p": (n_params,), "u": (n,), "dz": (sz.state,), "out": (sz.out,),
              "ub": (n,), "work": (sz.work, n)}
    used = [a for a in spec.args if a != "t"]
    body = [f"p = as_gains(carray(p_, {shapes['p']!r}))" if a == "p" else
            f"{a} = readonly(carray({a}_, {shapes[a]!r}))" if a in READ_ONLY else f"{a} = carray({a}_, {shapes[a]!r})"
            for a in used if a not in ("dz",)]
    body += [f"dz = carray(dz_, {shapes['dz']!r})", "for i in range(dz.shape[0]):", "    dz[i] = 0.0"]
    if "ub" in used:
        body += ["for i in range(ub.shape[0]):", "    ub[i] = 0.0"]
    else:
        body += [f"ub = carray(ub_, {shapes['ub']!r})", "for i in range(ub.shape[0]):", "    ub[i] = 0.0"]
    body.append(f"law({', '.join(spec.args)})")
    params = ", ".join(["t"] + [f"{a}_" for a in _ARRAY_ARGS])
    text = "\n".join(f"    {line}" for line in body)
    bounds = ", boundscheck=True" if checked(spec) else ""
    return (
        f"# Generated by ftclab.sim.lawgen: law {spec.name!r}, n = {n}, from sources of sha256 {digest}.\n"
        "from numba import carray, cfunc, njit\n\n"
        "from ftclab.sim.gains import layout_of, view\n"
        "from ftclab.sim.lawgen import LAW_RAISED, SIGNATURE, jitted, readonly\n\n"
        f"law = jitted({spec.name!r}, {spec.digest!r})\n"
        f"as_gains = view(layout_of({tuple(fields)!r}))\n\n\n"
        f'@njit(cache=True, error_model="numpy"{bounds})\n'
        f"def body({params}):\n"
        f"{text}\n\n\n"
        '@cfunc(SIGNATURE, cache=True, error_model="numpy")\n'
        f"def native({params}):\n"
        "    try:\n"
        f"        body({params})\n"
        "    except Exception:  # a cfunc cannot raise: the kernel stops on the status\n"
        "        return LAW_RAISED\n"
        "    return 0\n"
    )


_LOADED: dict[str, Any] = {}
# A loaded law's wrapper by its spec object (kept alive here, so its id is not reused): a tune's trials ask
# for the same wrapper hundreds of times, and its source (with a plugin's files hashed) need not be made again.
_BY_SPEC: dict[tuple[int, int, Sizes, tuple[tuple[str, str, int], ...]], tuple[LawSpec, Any]] = {}


def _key(text: str) -> str:
    return hashlib.sha1(text.encode()).hexdigest()[:20]


def _marker(key: str) -> Path:
    return Path(numba.config.CACHE_DIR or tempfile.gettempdir()) / "lawgen" / f"law_{key}.compiled"


def compiled(spec: LawSpec, n: int, params: Any) -> bool:
    """Whether the wrapper of ``spec`` for n joints and these parameters' sizes is on disk (else the first
    run compiles it, a few seconds). Told by a marker :func:`native` leaves beside the wrapper."""
    from ftclab.sim.law import gain_fields, sizes

    key = _key(source(spec, n, sizes(spec, n, params), gain_fields(spec, params, n), code_digest(spec)))
    return key in _LOADED or _marker(key).exists()


def native(spec: LawSpec, n: int, sz: Sizes, fields: tuple[tuple[str, str, int], ...]) -> Any:
    """The compiled wrapper of ``spec`` (a numba CFunc of :data:`SIGNATURE`); fields: its gains' layout.

    Raises :class:`PluginError` naming the law's file and function when numba cannot compile it.
    """
    memo = (id(spec), n, sz, fields)
    got = _BY_SPEC.get(memo)
    if got is not None and got[0] is spec:
        return got[1]
    text = source(spec, n, sz, fields, code_digest(spec))
    key = _key(text)
    fn = _LOADED.get(key)
    if fn is None:
        try:
            fn = _load(key, text)
        except PluginError:
            raise
        except numba.core.errors.NumbaError as exc:
            who = f"controller {spec.name!r} ({spec.function_name})"
            if "Cannot modify readonly array" in str(exc):
                raise PluginError(f"{who} writes into one of its inputs{_setitem_line(exc, spec)}; they are read-only "
                                  f"({', '.join(READ_ONLY)}: the kernel's own arrays, and the gains p): keep scratch values in "
                                  "work rows (work=rows)", file=spec.origin or None) from None
            raise PluginError(f"{who} does not compile in numba's nopython mode: {_first_line(exc)}",
                              file=spec.origin or None) from None
        _LOADED[key] = fn
        try:
            _marker(key).touch()
        except OSError:
            pass  # only a hint for the next run's message
    _BY_SPEC[memo] = (spec, fn)
    return fn


def _setitem_line(exc: Exception, spec: LawSpec) -> str:
    """' (line N)' of the write numba refused in the law's file, if its message names it."""
    import re

    for m in re.finditer(r"typing of (?:static )?setitem at (.+?) \((\d+)\)", _strip_ansi(str(exc))):
        if spec.origin and str(Path(m.group(1)).resolve()) == spec.origin:
            return f" (line {m.group(2)})"
    return ""


def _first_line(exc: Exception) -> str:
    """The informative line of a numba error (its messages run to dozens of lines)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    for ln in lines:
        if not ln.startswith(("Failed in", "During:", "File ", "[1m", "- Resolution", "^")) and len(ln) > 12:
            return _strip_ansi(ln)[:300]
    return _strip_ansi(lines[0])[:300] if lines else type(exc).__name__


def _strip_ansi(text: str) -> str:
    import re

    return re.sub(r"\x1b\[[0-9;]*m", "", text)


def _load(key: str, text: str) -> Callable[..., None]:
    return load_generated("lawgen", f"law_{key}", text).native


# ----------------------------------------------------------------------------- a law that raised


class PythonGains:
    """The gains as a law reads them, for a call of the Python law: ``p.kp`` a float, ``p.kd`` an (n,)
    array, a switch a bool, and ``p[i]``, ``p.shape``, ``len(p)`` the flat vector (as :mod:`ftclab.sim.gains`
    gives them to compiled code)."""

    def __init__(self, vector: np.ndarray, fields: tuple[tuple[str, str, int], ...]) -> None:
        from ftclab.sim.gains import layout_of

        self._vector = vector
        self._fields = {f.name: f for f in layout_of(fields)}

    def __getattr__(self, name: str) -> Any:
        f = self.__dict__.get("_fields", {}).get(name)
        if f is None:
            if name == "shape":
                return self._vector.shape
            raise AttributeError(name)
        if f.kind == "scalar":
            return float(self._vector[f.offset])
        if f.kind == "switch":
            return bool(self._vector[f.offset] != 0.0)
        return self._vector[f.offset:f.offset + f.width]

    def __getitem__(self, i: Any) -> Any:
        return self._vector[i]

    def __len__(self) -> int:
        return int(self._vector.shape[0])


def failure(spec: LawSpec, fields: tuple[tuple[str, str, int], ...], t: float,
            inputs: Mapping[str, np.ndarray]) -> PluginError:
    """The error of a law whose compiled call raised at time t (s): the Python law called once with
    copies of the same inputs (``inputs``: name -> array, every argument of :data:`_ARRAY_ARGS` but p
    as the vector), so that its exception, message and line in the plugin can be named."""
    args: dict[str, Any] = {"t": float(t)}
    for a in spec.args[1:]:
        args[a] = PythonGains(np.array(inputs["p"]), fields) if a == "p" else np.array(inputs[a])
    who = f"controller {spec.name!r} ({spec.function_name})"
    try:
        with np.errstate(all="ignore"):  # as compiled: numpy's error model
            spec.fn(*(args[a] for a in spec.args))
    except Exception as exc:  # noqa: BLE001 - the law's own error is the message
        line = _plugin_line(exc, spec)
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return PluginError(f"{who} raised at t = {t:.6g} s{line}: {type(exc).__name__}" + (f": {text}" if text else ""),
                           file=spec.origin or None)
    return PluginError(f"{who} raised at t = {t:.6g} s in compiled code, but not when called from Python "
                       "with the same inputs, so numba gives no message (an index out of bounds, or a "
                       "difference between numba and Python)", file=spec.origin or None)


def _plugin_line(exc: BaseException, spec: LawSpec) -> str:
    """' (line N)' of the innermost frame in the law's file, else ' (FILE line N)' of the innermost one
    outside ftclab, numpy and numba (a helper module), else ''."""
    frames = traceback.extract_tb(exc.__traceback__)
    origin = str(Path(spec.origin).resolve()) if spec.origin else ""
    for fr in reversed(frames):
        if origin and str(Path(fr.filename).resolve()) == origin:
            return f" (line {fr.lineno})"
    skip = (str(Path(__file__).resolve().parents[1]), str(Path(np.__file__).resolve().parent),
            str(Path(numba.__file__).resolve().parent))
    for fr in reversed(frames):
        if not str(Path(fr.filename).resolve()).startswith(skip):
            return f" ({fr.filename} line {fr.lineno})"
    return ""
