"""A scenario table: the strict pydantic base every section of a scenario file derives from.

Strict: an unknown key is an error (with the closest valid key, :func:`close_names`), and so is a
non-finite number; :func:`check_name` is the rule for a name that goes into run and campaign ids.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=False, validate_assignment=False, allow_inf_nan=False)


FloatList = list[float]


def check_name(v: str) -> str:
    """A name that goes into run and campaign ids."""
    if not v or not all(c.isalnum() or c in "-_." for c in v):
        raise ValueError("name must be non-empty and use only letters, digits, '-', '_', '.'")
    return v


def close_names(name: str, options: list[str]) -> str:
    """`` (did you mean 'a', 'b'?)`` for the options close to a misspelt name; empty when none is."""
    import difflib

    near = difflib.get_close_matches(name, options, n=3, cutoff=0.5)
    return f" (did you mean {', '.join(repr(x) for x in near)}?)" if near else ""
