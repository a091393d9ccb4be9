"""The compare command: controllers or runs side by side, campaigns' paired statistics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from ftclab.cli.app import app
from ftclab.cli.common import JsonOpt, RunsDir, complete_run, console, fmt, print_json, status_text, warn
from ftclab.errors import FtclabError
from ftclab.store import runstore as rs


@app.command()
def compare(
    runs: Annotated[
        list[str],
        typer.Argument(metavar="RUN", help="One run (its controllers), or several (the same controllers "
                       "across runs), or a campaign. Run id, unique prefix, run directory, 'latest', "
                       "'latest~N', name:NAME, tag:TAG or 'campaign:latest'.",
                       show_default=False, autocompletion=complete_run),
    ],
    plot: Annotated[
        Optional[str],
        typer.Option("--plot", metavar="FILE.png", help="Overlay e and ė per joint, fault onsets marked.",
                     show_default=False),
    ] = None,
    only: Annotated[
        Optional[list[str]],
        typer.Option("--only", "-o", metavar="NAME", help="Only this controller (repeatable).", show_default=False),
    ] = None,
    joints: Annotated[bool, typer.Option("--joints", "-j", help="Also per-joint metrics.")] = False,
    log: Annotated[bool, typer.Option("--log", help="Plot |e| and |ė| on a log scale.")] = False,
    runs_dir: RunsDir = None,
    json_out: JsonOpt = False,
) -> None:
    """Compare metrics side by side with differences, then the scenario keys that differ."""
    from ftclab.views import compare as cmp

    target = None
    if plot is not None:
        from ftclab.store.output import check_output

        if Path(plot).suffix.lower() not in (".png", ".pdf", ".svg"):
            raise FtclabError("--plot: the file must end in .png, .pdf or .svg", file=plot)
        target = check_output(plot, runs_root=rs.runs_dir(runs_dir), field="--plot")  # before any run is read
    root = rs.runs_dir(runs_dir)
    if len(runs) == 1:
        from ftclab.studies.campaign.layout import find_campaign
        from ftclab.studies.campaign.report import compare_campaign

        camp = find_campaign(runs[0], root)
        if camp is not None:
            compare_campaign(camp, controllers=only or None, json_out=json_out, console=console())
            return
    from ftclab.store.resolve import resolve_run

    data = [resolve_run(r, root).load(signals=True) for r in runs]
    comp = cmp.build_comparison(data, controllers=only or None, joints=joints)
    for rd in data:
        for w in rd.warnings:
            warn(w)
        if rd.info.unfinished:
            warn(f"{rd.info.path}: an unfinished run (its process was killed)")
    if target is not None and target.kind == "link":
        warn(str(target.notice()))
    plotted = cmp.plot(comp, target, log=log) if target is not None else None
    if json_out:
        out = cmp.to_json(comp)
        out["plot"] = str(plotted) if plotted else None
        print_json(out)
        return
    _print_comparison(comp)
    if plotted:
        console(stderr=target is not None and target.to_stdout).print(f"plot → {plotted}")


def _print_comparison(comp: Any) -> None:
    from rich import box
    from rich.table import Table

    from ftclab.views.compare import differences

    con = console()
    if not comp.single:
        legend = Table.grid(padding=(0, 2))
        for i, r in enumerate(comp.runs):
            m = r.info.manifest
            legend.add_row(f"[bold]{comp.letters[i]}[/]", f"[cyan]{r.run_id}[/]", str(r.resolved.get("name", "")),
                           " ".join((m.get("scenario") or {}).get("overrides") or []))
        con.print(legend)
    for g in comp.groups:
        two = len(g.columns) == 2
        table = Table(title=f"[bold]{g.title}[/]", title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
        table.add_column("metric", no_wrap=True)
        table.add_column("unit", style="dim", no_wrap=True)
        for c in g.columns:
            table.add_column(c.title, justify="right", no_wrap=True)
        if two:
            table.add_column(f"Δ {g.columns[1].title}−{g.columns[0].title}", justify="right", no_wrap=True)
            table.add_column("Δ %", justify="right", no_wrap=True)
        for row in g.rows:
            diffs = differences(row)
            nums = row.numbers()
            cells = []
            best = None
            if row.lower_better and len([x for x in nums if x is not None]) > 1:
                cand = [x for x in nums if x is not None]
                best = min(cand) if len(set(cand)) > 1 else None
            for j, v in enumerate(row.values):
                text = status_text({"status": v, "t_stop": _stop_of(comp, g, j)}) if row.key == "status" else fmt(v, row.sci)
                if best is not None and nums[j] == best:
                    text = f"[bold green]{text}[/]"
                if not two and j > 0 and diffs[j][1] is not None and row.key not in ("status", "t_stop"):
                    text += f" [dim]{_pct(diffs[j][1])}[/]"
                cells.append(text)
            if two:
                d, r = diffs[1]
                if row.key in ("status",) or d is None:
                    cells += ["", ""]
                else:
                    cells += [fmt(d, row.sci) if d != 0 else "0", _pct(r)]
            table.add_row(row.label, row.unit, *cells)
        con.print(table)
    for lab, where in comp.unpaired:
        con.print(f"[dim]{lab}: only in run {', '.join(where)} (nothing to compare it with)[/]")
    if not comp.single:
        if comp.scenario_diff:
            table = Table(title="[bold]scenario keys that differ[/]", title_justify="left", box=box.SIMPLE_HEAD,
                          pad_edge=False)
            table.add_column("key", no_wrap=True)
            for i in range(len(comp.runs)):
                table.add_column(comp.letters[i], justify="right")
            for key, values in comp.scenario_diff:
                table.add_row(key, *[("[dim]absent[/]" if v is None else _shown(v)) for v in values])
            con.print(table)
        else:
            con.print("[dim]the resolved scenarios are identical[/]")


def _pct(r: float | None) -> str:
    if r is None:
        return "—"
    a = abs(r) * 100
    if a == 0:
        return "0%"
    if a >= 1000:  # a ratio reads better than +13635788%
        return f"×{1 + r:.3g}"
    if a < 0.01:
        return f"{r * 100:+.1e}%"
    if a < 10:
        return f"{r * 100:+.2f}%"
    return f"{r * 100:+.0f}%"


def _stop_of(comp: Any, g: Any, j: int) -> Any:
    c = g.columns[j]
    m = comp.runs[c.run].metrics.get(c.label) or {}
    return m.get("t_stop")


def _shown(v: Any) -> str:
    """A scenario value as the table shows it (TOML-like; a table as its summary)."""
    from ftclab.views.compare import TableSummary

    if isinstance(v, TableSummary):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}" if abs(v) < 1e16 else repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_shown(x) for x in v) + "]"
    return str(v)
