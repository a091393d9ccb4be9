"""A control law as ftclab sees it: its parameters, its sizes, and the ``@controller`` decorator.

Every law, built in or written by a user, is a plain Python function in numba's nopython subset,
registered with :func:`controller`::

    @controller("pd_gravity", params={"kp": Param(100.0, unit="1/s²", gt=0.0),
                                      "kd": Param(20.0, unit="1/s", gt=0.0, per_joint=True)}, doc="...")
    def pd_gravity(t, q, qd, qr, qdr, qddr, M, h, z, p, u, dz):
        for i in range(q.shape[0]):
            u[i] = h[i] - p.kp * (q[i] - qr[i]) - p.kd[i] * (qd[i] - qdr[i])  # (gravity only: M = I)

Arguments: ``t`` s; ``q, qd`` the measured joint positions and velocities (n,) rad, rad/s; ``qr, qdr,
qddr`` the reference (n,) rad, rad/s, rad/s²; ``M`` (n, n) kg m² and ``h`` (n,) N m = C(q, q̇)q̇ + G(q),
the controller's model at the measured state; ``z`` (state_size,) the law's state; ``p`` the gains,
read by name: ``p.kp`` a float, ``p.kd`` the (n,) array of a per-joint gain, a switch a bool, and the
law's ``constants`` by the names of the mapping it returns (:mod:`ftclab.sim.gains`). The same ``p``
still reads as the flat float64 vector of earlier plugins, ``p[0]``, ``p.shape[0]`` (declared order;
a per-joint parameter takes n entries, switches are 0.0/1.0, then the constants), with the same
numbers; outputs ``u`` (n,) commanded torque N m and ``dz`` = ż (state_size,).
Optional trailing arguments, in this order, when the law declares them: ``out`` (the law's own logged
signals, concatenated in declaration order), ``ub`` (n,) the backup actuators' torque N m (``backup=True``),
``work`` (rows, n) scratch memory (``work=rows``), zeroed once per run.

This module is pure data: it neither imports numba nor compiles anything (:mod:`ftclab.sim.lawgen` does).
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import math
import re
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence, Union

import numpy as np

from ftclab.errors import PluginError
from ftclab.sim.signals import RESERVED, Signal, law_signal

__all__ = ["Param", "LawSpec", "Sizes", "Size", "controller", "register", "registered", "unregister", "BASE_ARGS",
           "OPTIONAL_ARGS", "RESERVED_SIGNALS", "Signal"]

#: A size that may depend on the joint count n and the resolved parameters: an int, ``"n"``,
#: ``"2n"``-style text, or ``f(n, params) -> int``.
Size = Union[int, str, Callable[[int, Mapping[str, Any]], int]]

BASE_ARGS = ("t", "q", "qd", "qr", "qdr", "qddr", "M", "h", "z", "p", "u", "dz")
OPTIONAL_ARGS = ("out", "ub", "work")
# Signal names become protobuf field names in the MCAP log: lower-case snake_case words that each start
# with a letter never clash with the message API (CamelCase) nor with each other's JSON names.
_SIGNAL_RE = re.compile(r"[a-z][a-z0-9]*(?:_[a-z][a-z0-9]*)*")
#: Signals every run logs (and the fault flags): a law's own signals may not take these names.
RESERVED_SIGNALS = RESERVED


@dataclass(frozen=True)
class Param:
    """One parameter of a law: its default, unit, valid range and where it comes from.

    ``ge``/``gt``/``le``/``lt`` bound it (None: unbounded); a bool default makes it a switch; with
    ``per_joint=True`` a scenario may give one value per joint (a single number applies to all).
    ``name`` is filled in from the key of ``params`` when the law is registered.
    """

    default: float | bool
    unit: str = ""
    doc: str = ""
    source: str = ""
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    per_joint: bool = False
    name: str = ""

    @property
    def boolean(self) -> bool:
        return isinstance(self.default, bool)

    @property
    def low(self) -> float:
        return self.gt if self.gt is not None else (self.ge if self.ge is not None else -math.inf)

    @property
    def high(self) -> float:
        return self.lt if self.lt is not None else (self.le if self.le is not None else math.inf)

    @property
    def low_open(self) -> bool:
        return self.gt is not None

    @property
    def high_open(self) -> bool:
        return self.lt is not None

    def range_text(self) -> str:
        """The valid range as an interval, e.g. ``(1, 2)`` or ``[0, inf)``."""
        if self.boolean:
            return "true | false"
        lo = "(" if self.low_open or math.isinf(self.low) else "["
        hi = ")" if self.high_open or math.isinf(self.high) else "]"
        return f"{lo}{_num(self.low)}, {_num(self.high)}{hi}"

    def contains(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if value < self.low or (self.low_open and value == self.low):
            return False
        if value > self.high or (self.high_open and value == self.high):
            return False
        return True


def _num(x: float) -> str:
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:g}"


def size_of(size: Size, n: int, params: Mapping[str, Any]) -> int:
    """Evaluate a :data:`Size` for n joints."""
    if callable(size):
        value = size(n, params)
    elif isinstance(size, str):
        text = size.replace(" ", "")
        if text == "n":
            value = n
        elif text.endswith("n") and text[:-1].isdigit():
            value = int(text[:-1]) * n
        else:
            raise ValueError(f"size {size!r}: use an int, 'n', 'Kn' or a function of (n, params)")
    else:
        value = size
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"size {size!r} gave {value!r} for n = {n}: not a count")
    return int(value)


@dataclass(frozen=True)
class LawSpec:
    """A registered law: everything ftclab needs to validate, compile, run and log it.

    fn: the Python law (compiled by :mod:`ftclab.sim.lawgen`); signals: its own logged signals,
    name -> width; state_signals: parts of z logged as signals, name -> (offset, width);
    state_bounds: ``f(n, params) -> (lo, hi)`` (state_size,) arrays z is clipped to after every
    integration step; initial_state: ``f(n, params) -> z0``; constants: ``f(params) -> {name: float}``
    (or a sequence) appended to p; checks: ``(a, "<"|">", b)`` between parameters; origin: the file defining it;
    signal_records: a :class:`Signal` (unit, meaning) per name of :attr:`signal_names`, in that order
    (a signal declared by a plain name has neither).
    """

    name: str
    fn: Callable[..., None]
    summary: str
    params: tuple[Param, ...]
    state_size: Size = 0
    signals: tuple[tuple[str, Size], ...] = ()
    state_signals: tuple[tuple[str, Size, Size], ...] = ()
    backup: bool = False
    work: Size = 0
    initial_state: Callable[[int, Mapping[str, Any]], Sequence[float]] | None = None
    state_bounds: Callable[[int, Mapping[str, Any]], tuple[Sequence[float], Sequence[float]]] | None = None
    constants: Callable[[Mapping[str, Any]], Sequence[float] | Mapping[str, float]] | None = None
    checks: tuple[tuple[str, str, str], ...] = ()
    origin: str = ""
    digest: str = ""
    builtin: bool = False
    args: tuple[str, ...] = field(default=BASE_ARGS)
    signal_records: tuple[Signal, ...] = ()

    def param(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    @property
    def signal_names(self) -> tuple[str, ...]:
        """Every signal the law adds to a run's log, in log order."""
        return tuple(s for s, _ in self.signals) + tuple(s for s, _, _ in self.state_signals)

    @property
    def needs_backup(self) -> bool:
        return self.backup

    @property
    def function_name(self) -> str:
        return getattr(self.fn, "__name__", self.name)


def _identifier(name: object) -> bool:
    return isinstance(name, str) and name.isidentifier() and name.isascii()


def controller(
    name: str,
    *,
    params: Mapping[str, Param] | None = None,
    state_size: Size = 0,
    doc: str = "",
    signals: Mapping[str | Signal, Size] | None = None,
    state_signals: Mapping[str | Signal, tuple[Size, Size]] | None = None,
    backup: bool = False,
    work: Size = 0,
    initial_state: Callable[[int, Mapping[str, Any]], Sequence[float]] | None = None,
    state_bounds: Callable[[int, Mapping[str, Any]], tuple[Sequence[float], Sequence[float]]] | None = None,
    constants: Callable[[Mapping[str, Any]], Sequence[float] | Mapping[str, float]] | None = None,
    checks: Sequence[tuple[str, str, str]] = (),
) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Register the decorated function as the control law ``name`` (a scenario's ``type``).

    ``signals`` (name -> width, out) and ``state_signals`` (name -> (offset, width), z) are keyed by the
    signal's name, or by a :class:`Signal` that also gives its unit and meaning (the docs show them).

    Returns the function unchanged, so it stays callable from Python (tests). A definition that is
    unusable raises :class:`PluginError` naming the function and the reason; so does a name that
    other code registered already (see :func:`register`).
    """

    def decorate(fn: Callable[..., None]) -> Callable[..., None]:
        spec = make_spec(name, fn, params=params or {}, state_size=state_size, doc=doc, signals=signals or {},
                         state_signals=state_signals or {}, backup=backup, work=work,
                         initial_state=initial_state, state_bounds=state_bounds, constants=constants,
                         checks=tuple(checks))
        register(spec)
        return fn

    return decorate


_REGISTERED: dict[str, LawSpec] = {}
_IMPORTING: list[set[str]] = []  # the names registered by each plugin file being imported (innermost last)


@contextlib.contextmanager
def importing() -> Iterator[None]:
    """While a plugin file is imported (:func:`ftclab.sim.registry.load_file`): a name it registers twice
    is an error, even from one line (a loop)."""
    _IMPORTING.append(set())
    try:
        yield
    finally:
        _IMPORTING.pop()


def _line(fn: Callable[..., Any]) -> int:
    code = getattr(fn, "__code__", None)
    return int(getattr(code, "co_firstlineno", 0) or 0)


def register(spec: LawSpec) -> None:
    """Add a law to the process's registry. The same code (by file digest) may register a name again
    (the file imported again); one file registering a name twice is an error, as is a name taken by
    other code."""
    old = _REGISTERED.get(spec.name)
    who = f"controller {spec.name!r} ({spec.function_name})"
    if old is not None and old.digest != spec.digest:
        where = "built in" if old.builtin else f"defined in {old.origin}"
        raise PluginError(f"{who}: the name is taken (already {where})", file=spec.origin or None)
    again = _IMPORTING and spec.name in _IMPORTING[-1]
    if old is not None and old.origin == spec.origin and (
            _line(old.fn) != _line(spec.fn) or old.function_name != spec.function_name):
        again = True
    if again and old is not None:
        raise PluginError(f"{who}: the name is registered twice in this file (first by {old.function_name}, "
                          f"line {_line(old.fn)}; again at line {_line(spec.fn)})", file=spec.origin or None)
    if _IMPORTING:
        _IMPORTING[-1].add(spec.name)
    _REGISTERED[spec.name] = spec


def unregister(names: Sequence[str]) -> None:
    """Forget laws (a plugin file that failed half-way through its import)."""
    for name in names:
        _REGISTERED.pop(name, None)


def registered() -> dict[str, LawSpec]:
    """The laws registered so far in this process, by name (a copy)."""
    return dict(_REGISTERED)


def make_spec(name: str, fn: Callable[..., None], **kw: Any) -> LawSpec:
    """Check a law's declaration and return its :class:`LawSpec` (raises :class:`PluginError`)."""
    origin = _origin(fn)
    where = f"{getattr(fn, '__name__', '?')}"

    def fail(reason: str) -> PluginError:
        return PluginError(f"controller {name!r} ({where}): {reason}", file=origin or None)

    if not isinstance(name, str) or not name or not all(c.isalnum() or c == "_" for c in name) or not name.isascii():
        raise fail("the name must be letters, digits and '_'")
    if not callable(fn) or not inspect.isfunction(fn):
        raise fail("@controller decorates a plain Python function")
    params: dict[str, Param] = {}
    for key, p in kw["params"].items():
        if not _identifier(key):
            raise fail(f"parameter name {key!r} is not an identifier")
        if not isinstance(p, Param):
            raise fail(f"parameter {key!r} must be a Param(...), got {type(p).__name__}")
        if p.ge is not None and p.gt is not None or p.le is not None and p.lt is not None:
            raise fail(f"parameter {key!r}: give at most one lower (ge/gt) and one upper (le/lt) bound")
        bounds = [b for b in (p.ge, p.gt, p.le, p.lt) if b is not None]
        if any(isinstance(b, bool) or not isinstance(b, (int, float)) or math.isnan(b) for b in bounds):
            raise fail(f"parameter {key!r}: bounds must be numbers")
        if p.boolean:
            if bounds or p.per_joint:
                raise fail(f"parameter {key!r}: a switch (bool default) takes no bounds and is not per joint")
        elif not isinstance(p.default, (int, float)) or not Param(0.0, ge=p.ge, gt=p.gt, le=p.le, lt=p.lt).contains(
            float(p.default)
        ):
            raise fail(f"parameter {key!r}: default {p.default!r} is not a number in {p.range_text()}")
        params[key] = replace(p, name=key, default=p.default if p.boolean else float(p.default))
    # a signal is keyed by its name or by its Signal record: from here on by name, the records kept aside
    def record(key: object, width: object) -> Signal:
        return key if isinstance(key, Signal) else law_signal(key, width)  # type: ignore[arg-type]

    records = [record(k, w) for k, w in kw["signals"].items()]
    records += [record(k, v[1] if isinstance(v, tuple) and len(v) == 2 else "") for k, v in kw["state_signals"].items()]
    kw["signals"] = {k.name if isinstance(k, Signal) else k: w for k, w in kw["signals"].items()}
    kw["state_signals"] = {k.name if isinstance(k, Signal) else k: v for k, v in kw["state_signals"].items()}
    sig_names: list[str] = []
    for s in [r.name for r in records]:
        if not isinstance(s, str) or not _SIGNAL_RE.fullmatch(s):
            raise fail(f"signal name {s!r}: use snake_case words that start with a letter (e.g. s, k_hat)")
        if s in RESERVED_SIGNALS or s in sig_names:
            raise fail(f"signal name {s!r} is used twice or is one ftclab logs itself "
                       f"({', '.join(sorted(RESERVED_SIGNALS))})")
        sig_names.append(s)
    for key, value in kw["state_signals"].items():
        if not (isinstance(value, tuple) and len(value) == 2):
            raise fail(f"state signal {key!r} must be (offset, width)")
    for a, op, b in kw["checks"]:
        if a not in params or b not in params or op not in ("<", ">"):
            raise fail(f"check {(a, op, b)!r}: use (param, '<' or '>', param)")
    args = BASE_ARGS + tuple(
        a for a, on in zip(OPTIONAL_ARGS, (bool(kw["signals"]), bool(kw["backup"]), kw["work"] != 0)) if on
    )
    try:
        got = tuple(inspect.signature(fn).parameters)
    except (TypeError, ValueError):
        got = ()
    if got != args:
        raise fail(f"wrong signature ({', '.join(got)}); it must take ({', '.join(args)})")
    spec = LawSpec(
        name=name,
        fn=fn,
        summary=" ".join((kw["doc"] or inspect.getdoc(fn) or "").split()),
        params=tuple(params.values()),
        state_size=kw["state_size"],
        signals=tuple(kw["signals"].items()),
        state_signals=tuple((k, v[0], v[1]) for k, v in kw["state_signals"].items()),
        backup=bool(kw["backup"]),
        work=kw["work"],
        initial_state=kw["initial_state"],
        state_bounds=kw["state_bounds"],
        constants=kw["constants"],
        checks=kw["checks"],
        origin=origin,
        digest=_digest(origin, name),
        builtin=origin.startswith(str(Path(__file__).resolve().parent)),
        args=args,
        signal_records=tuple(records),
    )
    try:  # the sizes must make sense for the arms ftclab simulates
        for n in (1, 2, 7):
            sizes(spec, n, defaults(spec, n))
    except (ValueError, TypeError, KeyError) as exc:
        raise fail(f"sizes: {exc}") from None
    return spec


def _origin(fn: object) -> str:
    try:
        return str(Path(inspect.getfile(fn)).resolve())  # type: ignore[arg-type]
    except (TypeError, OSError):
        return ""


def _digest(origin: str, name: str) -> str:
    try:
        return hashlib.sha256(Path(origin).read_bytes()).hexdigest()
    except OSError:  # defined interactively: the name is all there is
        return hashlib.sha256(name.encode()).hexdigest()


def defaults(spec: LawSpec, n: int) -> dict[str, Any]:
    """The law's parameters at their defaults (per-joint ones as n values)."""
    return {p.name: ([p.default] * n if p.per_joint else p.default) for p in spec.params}


@dataclass(frozen=True)
class Sizes:
    """A law's array sizes for n joints and given parameters."""

    state: int
    out: int
    work: int
    signals: tuple[tuple[str, int, int], ...]  # name, offset into out, width
    state_signals: tuple[tuple[str, int, int], ...]  # name, offset into z, width


def sizes(spec: LawSpec, n: int, params: Mapping[str, Any]) -> Sizes:
    """Evaluate every size of ``spec`` (raises ValueError when one does not fit, PluginError when a size
    function raises something else)."""
    try:
        return _sizes(spec, n, params)
    except (ValueError, TypeError, KeyError, PluginError):
        raise
    except Exception:  # noqa: BLE001 - a size function of the plugin: named by plugin_call
        return plugin_call(spec, "size function", _sizes, spec, n, params)


def _sizes(spec: LawSpec, n: int, params: Mapping[str, Any]) -> Sizes:
    nz = size_of(spec.state_size, n, params)
    sig = []
    off = 0
    for name, w in spec.signals:
        width = size_of(w, n, params)
        sig.append((name, off, width))
        off += width
    zsig = []
    for name, o, w in spec.state_signals:
        start, width = size_of(o, n, params), size_of(w, n, params)
        if start + width > nz:
            raise ValueError(f"state signal {name!r} [{start}, {start + width}) lies outside z ({nz},)")
        zsig.append((name, start, width))
    return Sizes(nz, off, size_of(spec.work, n, params), tuple(sig), tuple(zsig))


def plugin_call(spec: LawSpec, what: str, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``, a function the law declared (``what``: "initial_state", ...), whose exception is a
    :class:`PluginError` naming the law, the function's line in its file and the exception."""
    try:
        return fn(*args)
    except PluginError:
        raise
    except Exception as exc:  # noqa: BLE001 - the plugin's own error is the message
        line = ""
        for fr in reversed(traceback.extract_tb(exc.__traceback__)):
            if spec.origin and str(Path(fr.filename).resolve()) == spec.origin:
                line = f" (line {fr.lineno})"
                break
        text = " ".join(str(exc).split())
        raise PluginError(f"controller {spec.name!r} ({spec.function_name}): its {what} raised{line}: "
                          f"{type(exc).__name__}" + (f": {text}" if text else ""), file=spec.origin or None) from None


def _constants(spec: LawSpec, params: Mapping[str, Any]) -> Mapping[str, float] | Sequence[float]:
    if spec.constants is None:
        return ()
    got = plugin_call(spec, "constants", spec.constants, params)
    return got if isinstance(got, Mapping) else tuple(got)


def parameter_vector(spec: LawSpec, params: Mapping[str, Any], n: int) -> np.ndarray:
    """p: the parameters in declared order (per-joint ones n wide, switches 0/1), then the constants."""
    values: list[float] = []
    for p in spec.params:
        v = params[p.name]
        if p.per_joint:
            values += [float(x) for x in (v if isinstance(v, (list, tuple)) else [v] * n)]
        else:
            values.append(float(v))
    consts = _constants(spec, params)
    values += [float(c) for c in (consts.values() if isinstance(consts, Mapping) else consts)]
    return np.array(values, dtype=np.float64)


def gain_fields(spec: LawSpec, params: Mapping[str, Any], n: int) -> tuple[tuple[str, str, int], ...]:
    """How :func:`parameter_vector` lays out p, as (name, kind, width) in order, for the law's named
    reads (``p.kp``: :mod:`ftclab.sim.gains`). kind: "scalar", "joint" (n wide), "switch" (0/1);
    constants given as a mapping are scalars by their names, as a sequence one "array" named
    ``constants``."""
    fields = [(p.name, "switch" if p.boolean else "joint" if p.per_joint else "scalar", n if p.per_joint else 1)
              for p in spec.params]
    consts = _constants(spec, params)
    if isinstance(consts, Mapping):
        for k in consts:
            if not _identifier(k) or k in spec.param_names:
                raise PluginError(f"controller {spec.name!r} ({spec.function_name}): constant {k!r} must be an "
                                  "identifier that no parameter takes", file=spec.origin or None)
            fields.append((k, "scalar", 1))
    elif consts:
        fields.append(("constants", "array", len(consts)))
    return tuple(fields)


def state_arrays(spec: LawSpec, n: int, params: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """z0, lo, hi: (state,) the initial state and the bounds z is kept in (±inf when none)."""
    nz = sizes(spec, n, params).state
    z0 = (np.zeros(nz) if spec.initial_state is None else
          np.array(plugin_call(spec, "initial_state", spec.initial_state, n, params), dtype=np.float64))
    if spec.state_bounds is None:
        lo, hi = np.full(nz, -np.inf), np.full(nz, np.inf)
    else:
        b = plugin_call(spec, "state_bounds", spec.state_bounds, n, params)
        lo, hi = np.array(b[0], dtype=np.float64), np.array(b[1], dtype=np.float64)
    for label, arr in (("initial_state", z0), ("state_bounds", lo), ("state_bounds", hi)):
        if arr.shape != (nz,):
            raise PluginError(f"controller {spec.name!r} ({spec.function_name}): {label} gave shape {arr.shape}, "
                              f"expected ({nz},)", file=spec.origin or None)
    return z0, lo, hi
