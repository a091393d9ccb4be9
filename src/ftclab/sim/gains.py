"""A law's gains as the law reads them: ``p.kp``, ``p.lam[i]``, and still ``p[0]``.

The kernel hands every law one float64 vector of its parameters (declared order, a per-joint
parameter n wide, switches 0/1, then the law's constants: :func:`ftclab.sim.law.parameter_vector`).
This module gives that vector a numba type, :class:`GainsType`, whose layout (which name sits at
which offset, how wide, whether a switch) is part of the type, so that in nopython code

- ``p.kp`` is the float at its offset, ``p.lam`` the (n,) read-only view of a per-joint gain,
  ``p.projection`` a bool, ``p.floor_s`` a named constant (a law whose ``constants`` returns a mapping);
- ``p[i]``, ``p.shape`` and ``len(p)`` read the flat vector as before, so a law written against the
  flat form keeps working unchanged, with the same numbers.

Each name lowers to a load at a compile-time offset, exactly what ``p[3]`` compiles to: the named
form costs nothing. Viewing the vector is allocation-free (no NRT), as the kernel requires.
"""

from __future__ import annotations

import operator
from typing import NamedTuple

from numba import types
from numba.core import cgutils
from numba.core.extending import (
    intrinsic,
    lower_getattr_generic,
    make_attribute_wrapper,
    models,
    overload,
    register_model,
)
from numba.core.typing.templates import AttributeTemplate, infer_getattr

__all__ = ["Field", "layout_of", "GainsType", "view"]

SCALAR = "scalar"
JOINT = "joint"
SWITCH = "switch"
ARRAY = "array"  # the constants as one vector (a law whose ``constants`` returns a sequence)


class Field(NamedTuple):
    """Where one gain sits in the vector: name, kind (scalar, joint, switch, array), offset, width."""

    name: str
    kind: str
    offset: int
    width: int


_ARRAY = types.Array(types.float64, 1, "C")
# What a per-joint gain reads as: the law may not write its gains (the next call would see the change).
_READONLY = types.Array(types.float64, 1, "C", readonly=True)


class GainsType(types.Type):
    """The numba type of a law's gains; ``fields`` is its layout (a tuple of :class:`Field`)."""

    def __init__(self, fields: tuple[Field, ...]):
        self.fields = tuple(Field(*f) for f in fields)
        self._by_name = {f.name: f for f in self.fields}
        body = ",".join(f"{f.name}:{f.kind}@{f.offset}+{f.width}" for f in self.fields)
        super().__init__(name=f"Gains({body})")

    def field(self, name: str) -> Field | None:
        return self._by_name.get(name)


@register_model(GainsType)
class _GainsModel(models.StructModel):
    def __init__(self, dmm, fe_type):  # noqa: ANN001 - numba's protocol
        super().__init__(dmm, fe_type, [("vector", _ARRAY)])


# A name no gain can take (gains are declared identifiers, and shape is resolved below).
make_attribute_wrapper(GainsType, "vector", "_ftclab_vector")


@infer_getattr
class _GainsAttributes(AttributeTemplate):
    key = GainsType

    def generic_resolve(self, typ, attr):  # noqa: ANN001, ANN201
        f = typ.field(attr)
        if f is None:
            # the flat vector's shape, unless a gain is called shape (len(p) still gives its length)
            return types.UniTuple(types.intp, 1) if attr == "shape" else None
        if f.kind == SWITCH:
            return types.boolean
        if f.kind == SCALAR:
            return types.float64
        return _READONLY


@lower_getattr_generic(GainsType)
def _lower_field(context, builder, typ, value, attr):  # noqa: ANN001, ANN201
    f = typ.field(attr)
    vector = cgutils.create_struct_proxy(typ)(context, builder, value=value).vector
    if f is None:  # shape
        return context.compile_internal(builder, lambda a: a.shape, types.UniTuple(types.intp, 1)(_ARRAY), [vector])
    lo, hi = f.offset, f.offset + f.width
    if f.kind == SCALAR:
        return context.compile_internal(builder, lambda a: a[lo], types.float64(_ARRAY), [vector])
    if f.kind == SWITCH:
        return context.compile_internal(builder, lambda a: a[lo] != 0.0, types.boolean(_ARRAY), [vector])
    # a read-only array has the same data model: the slice's value serves as one
    return context.compile_internal(builder, lambda a: a[lo:hi], _ARRAY(_ARRAY), [vector])


@overload(operator.getitem)
def _getitem(p, i):  # noqa: ANN001, ANN201
    if isinstance(p, GainsType):
        return lambda p, i: p._ftclab_vector[i]
    return None


@overload(len)
def _len(p):  # noqa: ANN001, ANN201
    if isinstance(p, GainsType):
        return lambda p: p._ftclab_vector.shape[0]
    return None


def layout_of(names: tuple[tuple[str, str, int], ...]) -> tuple[Field, ...]:
    """Offsets for (name, kind, width) entries laid one after another, as the vector holds them."""
    out = []
    off = 0
    for name, kind, width in names:
        out.append(Field(name, kind, off, width))
        off += width
    return tuple(out)


def view(fields: tuple[Field, ...]):  # noqa: ANN201 - a numba intrinsic
    """An intrinsic ``(vector: float64[::1]) -> GainsType(fields)`` for nopython code (lawgen's wrappers)."""
    gtype = GainsType(fields)

    @intrinsic
    def as_gains(typingctx, vector):  # noqa: ANN001, ANN202
        if vector != _ARRAY:
            return None

        def codegen(context, builder, sig, args):  # noqa: ANN001, ANN202
            g = cgutils.create_struct_proxy(gtype)(context, builder)
            g.vector = args[0]
            return g._getvalue()

        return gtype(vector), codegen

    return as_gains
