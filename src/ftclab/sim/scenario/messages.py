"""Pydantic's errors in ftclab's words: one :class:`ScenarioError` per error, naming the dotted field
(without pydantic's union tags), the valid range, or the closest valid key."""

from __future__ import annotations

import typing
from typing import Any

from pydantic import BaseModel, ValidationError

from ftclab.errors import ScenarioError
from ftclab.sim.scenario.table import close_names


def pydantic_errors(err: ValidationError, file: str | None, root: type[BaseModel] | None = None) -> ScenarioError:
    """Every error pydantic found, in its order (the fields' order in the schema). root: the model that was
    validated, whose tables' keys an unknown key's error lists."""
    return ScenarioError.of([pydantic_error(e, file, root) for e in err.errors()])


def pydantic_error(e: Any, file: str | None, root: type[BaseModel] | None = None) -> ScenarioError:
    """One pydantic error (an ``ErrorDetails`` mapping) in ftclab's words, naming the dotted field."""
    loc = [str(x) for x in e.get("loc", ())]
    # Drop pydantic's union tags (e.g. 'two_link_tool') from the dotted path.
    # (only right after its union's key: plant.urdf is also a field of the urdf plant)
    tags = {"plant": ("two_link_tool", "planar", "urdf"), "reference": ("sinusoid", "setpoint")}
    loc = [x for i, x in enumerate(loc) if not (i > 0 and x in tags.get(loc[i - 1], ()))]
    field = ".".join(loc) or None
    kind = e.get("type", "")
    ctx = e.get("ctx") or {}
    if kind == "extra_forbidden":
        msg = f"unknown key {loc[-1]!r}" if loc else "unknown key"
        parent = _model_at(root, loc[:-1])
        if parent is not None:
            names = list(parent.model_fields)
            msg += f"{close_names(loc[-1], names)}; valid keys: {', '.join(names)}"
    elif kind == "missing":
        msg = "is required"
    elif kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        sym = {"greater_than": ">", "greater_than_equal": "≥", "less_than": "<", "less_than_equal": "≤"}[kind]
        bound = next(iter(ctx.values())) if ctx else "?"
        msg = f"{e.get('input')!r} is outside its valid range: must be {sym} {bound}"
    elif kind == "union_tag_invalid":
        disc = str(ctx.get("discriminator", "kind")).strip("'")
        field = ".".join(loc + [disc])
        msg = f"{ctx.get('tag')!r} is not valid; expected {ctx.get('expected_tags')}"
    elif kind == "literal_error":
        msg = f"{e.get('input')!r} is not valid; expected {ctx.get('expected_tags') or ctx.get('expected')}"
    elif kind == "union_tag_not_found":
        msg = f"needs a '{ctx.get('discriminator', 'kind').strip(chr(39))}' key"
    else:
        msg = e.get("msg", "invalid value")
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if "input" in e and kind.endswith("_type") or kind.endswith("_parsing"):
            msg += f" (got {e.get('input')!r})"
    return ScenarioError(msg, file=file, field=field)


def _model_at(root: type[BaseModel] | None, loc: list[str]) -> type[BaseModel] | None:
    """The table at a dotted path below ``root`` whose keys an unknown key's error lists: a table or an
    element of a list of tables; None for a union (the plant, the reference), a mapping or no root."""
    model: Any = root
    i = 0
    while model is not None and i < len(loc):
        fields = getattr(model, "model_fields", None)
        if not fields or loc[i] not in fields:
            return None
        ann = fields[loc[i]].annotation
        i += 1
        if typing.get_origin(ann) is list and i < len(loc) and loc[i].isdigit():
            ann = typing.get_args(ann)[0]
            i += 1
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    return model
