"""What the commands share: the common options, the consoles, and how numbers and tables are printed."""

from __future__ import annotations

import json
import os
import sys
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from ftclab.store import runstore as rs

if TYPE_CHECKING:  # pragma: no cover
    from rich.console import Console


RunsDir = Annotated[
    Optional[str],
    typer.Option(
        "--runs-dir", metavar="DIR", envvar=rs.ENV_RUNS_DIR, show_envvar=True,
        help="Directory of the runs \\[default: ./runs].",
    ),
]


def complete_run(ctx: typer.Context, incomplete: str) -> list[tuple[str, str]]:
    """Shell completion of a RUN argument: run ids (campaigns' included), ``name:N``, ``tag:T``, latest.

    Read from the index (fast: no run file is parsed unless the index is out of date); completion
    never fails the shell: any error completes nothing.
    """
    try:
        from ftclab.store.index import open_index

        opt = (ctx.params.get("runs_dir") if ctx is not None else None) or None
        root = rs.runs_dir(opt)
        with open_index(root) as idx:
            values = idx.values(["name", "tags", "_scenario"])
            entries = idx.entries
        out: list[tuple[str, str]] = []
        seen: set[str] = set()
        for e in reversed(entries):  # the most recent first
            v = values[e.rel]
            if e.path.name.startswith(incomplete):
                out.append((e.path.name, " ".join(filter(None, [v.get("name"), v.get("_scenario")]))))
            cands = ([f"name:{v['name']}"] if v.get("name") else []) + [f"tag:{t}" for t in v.get("tags") or []]
            for c in cands:
                if c.startswith(incomplete) and c not in seen:
                    seen.add(c)
                    out.append((c, e.path.name))
        if "latest".startswith(incomplete):
            out.insert(0, ("latest", "the most recent run"))
        return out
    except Exception:  # noqa: BLE001 - a completion that fails must not print a traceback into the shell
        return []


RunArg = Annotated[
    str,
    typer.Argument(metavar="RUN", autocompletion=complete_run, show_default=False,
                   help="Run id, unique prefix, run directory, 'latest', name:NAME or tag:TAG."),
]
RunsArg = Annotated[
    list[str],
    typer.Argument(metavar="RUN", autocompletion=complete_run, show_default=False,
                   help="Run ids, unique prefixes, run directories, 'latest', name:NAME or tag:TAG."),
]


def whole_number(value: str) -> int:
    """The parser of integer options: the message names the value (typer's own comes from pydantic)."""
    try:
        return int(value)
    except (TypeError, ValueError):
        raise typer.BadParameter(f"{value!r} is not a whole number") from None


JsonOpt = Annotated[bool, typer.Option("--json", help="Print machine-readable JSON on stdout.")]


def live_options(what: str, note: str = "") -> tuple[Any, Any]:
    """The ``--view`` and ``--connect URL`` options of a command that streams to Rerun
    (``ftclab.views.live.live_target``), as ``(view, connect)`` for ``Annotated[bool, view]`` and
    ``Annotated[Optional[str], connect]``: what the command streams (``what``) and how (``note``) are
    its own, the rest of the help is shared (both options take the same targets in every command)."""
    tail = f", {note}" if note else ""
    view = typer.Option("--view", help=f"Stream {what} to the Rerun viewer, opened for it "
                        f"(or the one already on port 9876){tail}.")
    connect = typer.Option("--connect", metavar="URL", show_default=False,
                           help=f"Stream {what} to a Rerun viewer or receiver already running at URL, "
                           f"e.g. rerun+http://127.0.0.1:9876/proxy{tail}.")
    return view, connect
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress output.")]


def console(stderr: bool = False) -> "Console":
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    width = None
    if not isatty(stream):
        width = int(os.environ.get("COLUMNS", 0) or 100)
    return Console(file=stream, highlight=False, width=width, soft_wrap=False)


def isatty(stream: Any) -> bool:
    """Whether ``stream`` is a terminal (False for closed or fake streams); :func:`ftclab.cli.progress.isatty`
    without importing that module (the run's reporter and its imports) into every command."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def print_json(data: Any) -> None:
    sys.stdout.write(json.dumps(data, indent=2, ensure_ascii=False, default=str) + "\n")
    sys.stdout.flush()


def warn(message: str) -> None:
    prefix = "\x1b[33mwarning:\x1b[0m " if isatty(sys.stderr) else "warning: "
    sys.stderr.write(f"{prefix}{message}\n")
    sys.stderr.flush()


def error_line(message: str) -> None:
    prefix = "\x1b[1;31merror:\x1b[0m " if isatty(sys.stderr) else "error: "
    sys.stderr.write(f"{prefix}{' '.join(message.split())}\n")
    sys.stderr.flush()


def fmt(x: Any, sci: bool = False) -> str:
    """A number for a table: scientific for errors and very small or large values."""
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, (list, tuple)):
        return ", ".join(fmt(v, sci) for v in x) if x else "—"
    if isinstance(x, (int, float)):
        if x != x:
            return "nan"
        if x == 0:
            return "0"
        a = abs(x)
        if sci or a < 1e-2 or a >= 1e5:
            return f"{x:.2e}"
        return f"{x:.4g}"
    return str(x)


def compact(x: Any) -> str:
    """A number for the narrow metrics table: 3 significant digits, scientific outside [0.01, 1e5)."""
    if isinstance(x, (list, tuple)):
        return ", ".join(compact(v) for v in x) if x else "—"
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return fmt(x)
    a = abs(x)
    if x == 0 or x != x:
        return fmt(x)
    if a < 1e-2 or a >= 1e5:
        return f"{x:.2e}"
    return f"{x:.3g}" if a < 1e4 else f"{x:.0f}"


def status_text(m: dict[str, Any]) -> str:
    status = m.get("status", "?")
    t_stop = m.get("t_stop")
    if status == "ok":
        return "[green]ok[/]"
    if status == "diverged":
        return f"[bold red]diverged[/] {compact(t_stop)} s"
    if status == "interrupted":
        return f"[yellow]interrupted[/] {compact(t_stop)} s"
    if status == "limit":
        return f"[bold red]limit[/] {compact(t_stop)} s"
    if status == "not run":
        return "[dim]not run[/]"
    return status


def limits_text(lim: dict[str, Any] | None) -> str:
    """A run's position-limit events (ftclab.sim.metrics.limit_events) in a table cell."""
    if not lim or not lim.get("first"):
        return "[green]within[/]" if lim is not None else "—"
    f, w = lim["first"], lim.get("worst") or lim["first"]
    first = f"[red]j{f['joint']} {compact(f['by'])} rad at {compact(f['t'])} s[/]"
    return first if w == f else f"{first}; j{w['joint']} {compact(w['by'])}"


def when(iso: str | None) -> str:
    if not iso:
        return "—"
    return iso[:19].replace("T", " ")


def duration(s: float | None) -> str:
    if s is None:
        return "—"
    if s < 60:
        return f"{s:.2f} s" if s < 10 else f"{s:.1f} s"
    m, sec = divmod(int(round(s)), 60)
    return f"{m} min {sec:02d} s" if m < 60 else f"{m // 60} h {m % 60:02d} min"


def metrics_table(metrics: dict[str, Any], title: str | None = None, late_window: float | None = None,
                  settle_band: float | None = None) -> Any:
    """The compact per-controller table of run and show (fits 100 columns)."""
    from rich import box
    from rich.table import Table

    ov = {k: (v.get("overall") or {}) for k, v in metrics.items()}
    has_fault = any("max_abs_e_after_fault" in o for o in ov.values())
    has_rho = any("rho_hat_final" in o for o in ov.values())
    has_lam = any("lambda_hat_final" in o for o in ov.values())
    has_limits = any("limits" in m for m in metrics.values())
    late = f"the last {late_window:g} s" if late_window else "the late window"
    band = f"|e| < {settle_band:g} rad" if settle_band else "|e| in the band"
    caption = (f"RMSE over all joints; late: over {late}; max|e| fault: after the first fault onset; "
               f"settle: {band} for good (— never); peak|u|: commanded torque; Λ̂, ρ̂: final estimates"
               + ("; limits: the first time q left the URDF's position limits (joint, by how much, when; "
                  "worst: the most beyond)" if has_limits else ""))
    table = Table(box=box.SIMPLE_HEAD, show_edge=False, padding=0)  # the box puts one space between columns
    table.add_column("controller", style="bold", no_wrap=True)
    table.add_column("status", no_wrap=True)
    num = dict(justify="right", no_wrap=True)
    table.add_column("RMSE\nrad", **num)
    table.add_column("late\nrad", **num)
    if has_fault:
        table.add_column("max|e|\nfault", **num)
    table.add_column("settle\ns", **num)
    table.add_column("peak|u|\nN m", **num)
    if has_lam:
        table.add_column("Λ̂\nend", **num)
    if has_rho:
        table.add_column("ρ̂\nend", **num)
    if has_limits:
        table.add_column("limits\nfirst; worst", no_wrap=True)
    for label, m in metrics.items():
        o = ov[label]
        row = [label, status_text(m), fmt(o.get("rmse"), True), fmt(o.get("rmse_late"), True)]
        if has_fault:
            row.append(fmt(o.get("max_abs_e_after_fault"), True))
        row += [compact(o.get("settling_time")), compact(o.get("peak_u"))]
        if has_lam:
            row.append(compact(o.get("lambda_hat_final")))
        if has_rho:
            row.append(compact(o.get("rho_hat_final")))
        if has_limits:
            row.append(limits_text(m.get("limits")))
        table.add_row(*row)
    from rich.console import Group
    from rich.text import Text

    parts: list[Any] = [Text.from_markup(title)] if title else []
    return Group(*parts, table, Text(caption, style="dim"))
