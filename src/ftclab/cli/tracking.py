"""Managing the run store: tag, note, rm, restore, gc, campaigns."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer
from typer.core import TyperCommand

from ftclab.cli.app import app
from ftclab.cli.common import JsonOpt, RunArg, RunsDir, complete_run, console, print_json, warn
from ftclab.errors import FtclabError, RunError
from ftclab.store import runstore as rs

if TYPE_CHECKING:  # pragma: no cover
    from ftclab.store.reader import Run


def _size(n: int) -> str:
    x = float(n)
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if x < 1000 or unit == "TB":
            return f"{x:.0f} {unit}" if unit == "B" else f"{x:.1f} {unit}"
        x /= 1000
    return f"{n} B"  # pragma: no cover


def _finished(spec: str, root: Path) -> "Run":
    from ftclab.store.resolve import resolve_run

    info = resolve_run(spec, root)
    if info.unfinished:
        raise RunError("is an unfinished run (its process was killed): it cannot be changed; "
                       "ftclab gc --unfinished removes it", file=str(info.path))
    return info


# ----------------------------------------------------------------------------- tag, note


class _LongHelpOnly(TyperCommand):
    """A command whose only help option is --help: ``ftclab tag RUN -h`` removes the tag h."""

    def get_help_option_names(self, ctx: Any) -> list[str]:
        return ["--help"]


# -TAG is an argument, not an option: no short option here and unknown ones are kept as arguments
@app.command("tag", cls=_LongHelpOnly, context_settings={"ignore_unknown_options": True})
def tag_cmd(
    run_: RunArg,
    changes: Annotated[Optional[list[str]], typer.Argument(
        metavar="[+TAG|-TAG]...", show_default=False,
        help="+TAG (or TAG) adds a tag, -TAG removes one; none: print the run's tags.")] = None,
    runs_dir: RunsDir = None,
    json_out: JsonOpt = False,
) -> None:
    """Add or remove a run's tags (kept in its annotations.toml, beside the manifest)."""
    from ftclab.store.annotations import check_tag, read_annotations, update_annotations

    root = rs.runs_dir(runs_dir)
    info = _finished(run_, root)
    add: list[str] = []
    drop: list[str] = []
    for c in changes or []:
        if c.startswith("-"):
            drop.append(check_tag(c[1:], what="tag -"))
        else:
            add.append(check_tag(c[1:] if c.startswith("+") else c, what="tag +"))
    both = sorted(set(add) & set(drop))
    if both:
        raise FtclabError(f"tag: {', '.join(both)} both added and removed")
    if add or drop:
        def change(a: Any) -> None:
            missing = [t for t in drop if t not in a.tags]
            for t in missing:
                warn(f"run {info.run_id} has no tag {t!r}")
            a.tags = [t for t in a.tags if t not in drop] + [t for t in add if t not in a.tags]

        notes = update_annotations(info.path, change)
    else:
        notes = read_annotations(info.path)
    if json_out:
        print_json({"run_id": info.run_id, "tags": notes.tags})
        return
    typer.echo(f"{info.run_id}: {' '.join(notes.tags) if notes.tags else '(no tags)'}")


@app.command("note")
def note_cmd(
    run_: RunArg,
    text: Annotated[Optional[str], typer.Argument(metavar="[TEXT]", show_default=False,
                                                  help="The note (replaces the run's note; '' removes it); "
                                                  "none: print it.")] = None,
    name: Annotated[Optional[str], typer.Option("--name", metavar="NAME", show_default=False,
                                                help="Also (re)name the run ('' removes its name).")] = None,
    runs_dir: RunsDir = None,
) -> None:
    """Set or print a run's note (and with --name its name), kept in its annotations.toml."""
    from ftclab.store.annotations import check_name, check_note, read_annotations, update_annotations

    root = rs.runs_dir(runs_dir)
    info = _finished(run_, root)
    if text is not None:
        check_note(text, what="note")
    if name:
        check_name(name)
    if text is None and name is None:
        notes = read_annotations(info.path)
    else:
        def change(a: Any) -> None:
            if text is not None:
                a.note = text or None
            if name is not None:
                a.name = name or None

        notes = update_annotations(info.path, change)
    head = f"{info.run_id}" + (f" ({notes.name})" if notes.name else "")
    typer.echo(f"{head}: {notes.note}" if notes.note else f"{head}: (no note)")


# ----------------------------------------------------------------------------- rm, restore, gc


def _cited(cdir: Path) -> set[str]:
    """The run ids a campaign's points.jsonl names."""
    from ftclab.studies.campaign.layout import read_records

    return {str(r["run_id"]) for r in read_records(cdir).values() if r.get("run_id")}


@app.command("rm")
def rm_cmd(
    runs: Annotated[Optional[list[str]], typer.Argument(
        metavar="[RUN]...", show_default=False, autocompletion=complete_run,
        help="Runs to move to the trash: ids, unique prefixes, name:NAME, tag:TAG.")] = None,
    where: Annotated[Optional[str], typer.Option("--where", "-w", metavar="EXPR", show_default=False,
                                                 help="Every run that fits (as for ftclab runs).")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print what would move; move nothing.")] = False,
    runs_dir: RunsDir = None,
) -> None:
    """Move runs to runs/.trash/ (one rename each: ftclab restore brings them back, ftclab gc deletes them)."""
    from ftclab.store.index import open_index, select_runs
    from ftclab.store.trash import TRASH_DIR, trash_run

    root = rs.runs_dir(runs_dir)
    if runs and where is not None:
        raise FtclabError("rm: give RUN arguments or --where, not both")
    if not runs and where is None:
        raise FtclabError("rm: which runs? give RUN arguments or --where EXPR (see ftclab rm --help)")
    if where is not None:
        with open_index(root) as idx:
            dirs = [e.path for e in select_runs(idx, where=where)]
    else:
        dirs = []
        for spec in runs or []:
            info = _finished(spec, root)
            if info.path not in dirs:
                dirs.append(info.path)
    if not dirs:
        console().print("no run fits: nothing moved")
        return
    cited: dict[Path, set[str]] = {}
    moved = 0
    for d in dirs:
        camp = d.parent if (d.parent / rs.CAMPAIGN_MARK).is_file() else None
        note = ""
        if camp is not None:
            if camp not in cited:
                cited[camp] = _cited(camp)
            if d.name in cited[camp]:
                note = f"  (campaign {camp.name} cites it: gc keeps it unless --force)"
        if dry_run:
            typer.echo(f"would move {d} to {root / TRASH_DIR}/{note}")
            continue
        dest = trash_run(root, d)
        moved += 1
        typer.echo(f"moved {d} → {dest}{note}")
    if not dry_run:
        typer.echo(f"{moved} run{'s' if moved != 1 else ''} in the trash: ftclab restore RUN brings one back, "
                   "ftclab gc deletes them")


@app.command("restore")
def restore_cmd(
    runs: Annotated[list[str], typer.Argument(metavar="RUN...", show_default=False,
                                              help="Trashed runs: ids, unique prefixes, name:NAME, tag:TAG.")],
    runs_dir: RunsDir = None,
) -> None:
    """Move runs back from runs/.trash/ to where they were."""
    from ftclab.store.trash import find_trashed, restore_run

    root = rs.runs_dir(runs_dir)
    items = [find_trashed(root, spec) for spec in runs]  # all found before any moves
    for item in dict.fromkeys(items):
        dest = restore_run(root, item)
        typer.echo(f"restored {dest}")


@app.command("gc")
def gc_cmd(
    older_than: Annotated[Optional[str], typer.Option(
        "--older-than", metavar="AGE", show_default=False,
        help="Only what has been in the trash (or unfinished, or written) that long: 30d, 12h, 90m, 2w.")] = None,
    unfinished: Annotated[bool, typer.Option(
        "--unfinished", help="Also the .tmp- directories of runs whose process is gone.")] = False,
    replays: Annotated[bool, typer.Option(
        "--replays", help="Also every run's replay.rrd (regenerable with ftclab replay).")] = False,
    force: Annotated[bool, typer.Option(
        "--force", help="Also trashed runs that a campaign cites.")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print what would be removed; remove nothing.")] = False,
    runs_dir: RunsDir = None,
    json_out: JsonOpt = False,
) -> None:
    """Delete for good: the trash, and with the flags dead runs' leftovers and replays; prints each and the bytes freed."""
    from ftclab.store.index import open_index
    from ftclab.store.trash import gc, parse_age

    root = rs.runs_dir(runs_dir)
    if root.exists() and not root.is_dir():
        raise FtclabError("is not a directory", file=str(root))
    age = parse_age(older_than) if older_than is not None else None
    run_dirs: list[Path] = []
    if replays:
        with open_index(root) as idx:
            run_dirs = [e.path for e in idx.entries]
    verb = "would remove" if dry_run else "removed"

    def say(r: Any) -> None:
        if not json_out:
            typer.echo(f"{verb} {r.path}  ({r.kind}, {_size(r.bytes)})")

    rep = gc(root, older_than=age, unfinished=unfinished, replays=replays, force=force, cited=_cited,
             dry_run=dry_run, runs=run_dirs, say=say)
    if json_out:
        print_json({"removed": [{"kind": r.kind, "path": str(r.path), "bytes": r.bytes} for r in rep.removed],
                    "kept": [{"path": str(p), "why": why} for p, why in rep.kept], "freed": rep.freed,
                    "dry_run": dry_run})
        return
    for p, why in rep.kept:
        typer.echo(f"kept {p}: {why}")
    n = len(rep.removed)
    if n == 0:
        hint = ("" if unfinished or replays else
                f" ({len(rep.kept)} kept, see above)" if rep.kept else
                " (the trash is empty; --unfinished, --replays for more)")
        typer.echo("nothing to remove" + hint)
    else:
        typer.echo(f"{'would free' if dry_run else 'freed'} {_size(rep.freed)} ({rep.freed} bytes) in {n} "
                   f"item{'s' if n != 1 else ''}")


# ----------------------------------------------------------------------------- campaigns


def _held(lock: Path) -> bool:
    """Whether a campaign's .lock is flock'ed by a live process (the campaign is running)."""
    try:
        import fcntl

        fd = os.open(lock, os.O_RDONLY)
    except (ImportError, OSError):
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


@app.command("campaigns")
def campaigns_cmd(runs_dir: RunsDir = None, json_out: JsonOpt = False) -> None:
    """List the campaigns (oldest first): points done of all, status, log, sweep file."""
    from ftclab.studies.campaign.layout import list_campaigns, read_campaign

    root = rs.runs_dir(runs_dir)
    if root.exists() and not root.is_dir():
        raise FtclabError("is not a directory", file=str(root))
    rows = []
    for cdir in list_campaigns(root):
        try:
            m = read_campaign(cdir)
            err = None
        except RunError as e:
            m, err = {}, e
        counts = m.get("counts") if isinstance(m.get("counts"), dict) else {}
        if m.get("status") == "running" and not _held(cdir / ".lock"):
            m["status"] = "interrupted (its process is gone: ftclab sweep --resume)"
        rows.append({"id": cdir.name, "path": str(cdir), "name": m.get("name"), "status": m.get("status"),
                     "points": m.get("points"), "done": counts.get("done"), "failed": counts.get("failed"),
                     "not_run": counts.get("not_run"), "log": m.get("log"),
                     "controllers": m.get("controllers"), "sweep": (m.get("sweep") or {}).get("file")
                     if isinstance(m.get("sweep"), dict) else None,
                     "updated_at": m.get("updated_at"), "error": str(err) if err else None})
    if json_out:
        print_json(rows)
        return
    con = console()
    if not rows:
        con.print(f"no campaigns in {root}/ yet: start one with  ftclab sweep SWEEP.toml")
        return
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    table = Table(box=box.SIMPLE_HEAD, show_edge=False, padding=(0, 1, 0, 0))
    table.add_column("campaign", style="cyan", no_wrap=True)
    table.add_column("points", justify="right", no_wrap=True)
    table.add_column("status")
    table.add_column("log")
    table.add_column("controllers", overflow="fold")
    table.add_column("sweep", overflow="fold")
    for r in rows:
        if r["error"]:
            table.add_row(escape(r["id"]), "—", f"[red]unreadable: {escape(r['error'])}[/]", "", "", "")
            continue
        pts = f"{r['done'] if r['done'] is not None else '?'}/{r['points'] if r['points'] is not None else '?'}"
        if r["failed"]:
            pts += f" ({r['failed']} failed)"
        style = {"complete": "green", "running": "cyan"}.get(str(r["status"]),
                                                             "yellow" if str(r["status"]).startswith("interrupted") else "red")
        table.add_row(escape(r["id"]), pts, f"[{style}]{escape(str(r['status']))}[/]", escape(str(r["log"] or "")),
                      escape(", ".join(r["controllers"] or [])), escape(str(r["sweep"] or "")))
    con.print(table)
