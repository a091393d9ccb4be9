"""``ftclab controllers``: the known control laws, built in and loaded, with their parameters."""

from __future__ import annotations

import json
from typing import Any

import typer

from ftclab.cli.app import app
from ftclab.cli.common import JsonOpt
from ftclab.cli.plugins import with_plugins


def _source(spec: Any) -> str:
    return "built-in" if spec.builtin else spec.origin


@app.command("controllers")
@with_plugins
def controllers_cmd(as_json: JsonOpt = False) -> None:
    """List the known control laws: their parameters (default, unit, range, source) and logged signals."""
    from ftclab.sim.registry import builtins, laws

    known = {**builtins(), **laws()}  # the built-ins in the docs' order, then the plugins
    if as_json:
        out = {
            name: {
                "source": _source(s), "sha256": s.digest, "summary": s.summary, "backup": s.backup,
                "signals": list(s.signal_names),
                # each signal with its unit ("" when the law declared it by a plain name: no unit known)
                "signal_records": [{"name": r.name, "shape": r.shape, "unit": r.unit, "meaning": r.meaning}
                                   for r in _records(s)],
                "params": [{"name": p.name, "default": p.default, "unit": p.unit, "range": p.range_text(),
                            "per_joint": p.per_joint, "source": p.source, "doc": p.doc} for p in s.params],
            }
            for name, s in known.items()
        }
        typer.echo(json.dumps(out, indent=2, ensure_ascii=False))
        return
    lines: list[str] = []
    for name, s in known.items():
        lines.append(f"{name}  ({_source(s)})")
        if s.summary:
            lines.append(f"  {s.summary}")
        also = []
        if s.backup:
            also.append("drives the backup actuators (actuators.backup = true)")
        also += [f"requires {a} {op} {b}" for a, op, b in s.checks]
        if also:
            lines.append("  " + "; ".join(also))
        rows = [(p.name, _default(p), p.unit or "-", p.range_text(), p.source or "-") for p in s.params]
        widths = [max((len(r[i]) for r in rows), default=0) for i in range(5)]
        for r in rows:
            lines.append("    " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
        if s.signal_names:
            lines.append("  logs (name, shape, unit, meaning)")
            sig = [(r.name, r.shape or "-", r.unit or ("-" if r.meaning else "(not declared)"), r.meaning)
                   for r in _records(s)]
            sw = [max(len(r[i]) for r in sig) for i in range(3)]
            for r in sig:
                lines.append("    " + "  ".join(c.ljust(w) for c, w in zip(r, sw + [0])).rstrip())
        lines.append("")
    typer.echo("\n".join(lines).rstrip())


def _records(spec: Any) -> tuple[Any, ...]:
    """The law's signals as :class:`ftclab.sim.signals.Signal` records, in log order (a plain-named one
    gets a record without unit or meaning)."""
    from ftclab.sim.signals import law_signal

    records = {r.name: r for r in spec.signal_records}
    return tuple(records.get(n) or law_signal(n) for n in spec.signal_names)


def _default(p: Any) -> str:
    if p.boolean:
        return "true" if p.default else "false"
    text = f"{float(p.default):g}"
    return text + " (per joint)" if p.per_joint else text
