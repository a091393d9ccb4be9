"""What a user types for a stored run (a RUN argument, ``ftclab.open_run``'s ref) → the one :class:`Run`.

Every command that takes a RUN, and the Python API, resolve it here, and only here:

- a path to a run directory (``runs/<id>``, ``./copy``; ``.tmp-<id>`` for a killed run's leftovers);
- a run id, or a unique prefix of one (the runs directly in the runs directory, then campaigns' runs);
- ``latest``, ``latest~N`` (the N-th before the latest);
- ``name:N``, ``tag:T``: the one run with that name or tag (read from the index).

Every refusal is one RunError line (the CLI exits 2): an empty ref, no such run (with the ids
it resembles), an ambiguous prefix, name or tag (the matches listed), an unfinished run given by
id, a run whose manifest cannot be read. A mistyped id changes nothing on disk: only ``name:``
and ``tag:`` open the index (which may update it, as ``ftclab runs`` does).

Light at import, like :mod:`ftclab.store.reader`: the index (sqlite3) is imported for ``name:``,
``tag:`` and :func:`find_runs` only.
"""

from __future__ import annotations

import difflib
import os
import re
from pathlib import Path

from ftclab.errors import RunError
from ftclab.store import runstore as rs
from ftclab.store.reader import Run, list_runs

_LATEST_RE = re.compile(r"^latest(?:~(\d+))?$")

_UNFINISHED = ("is unfinished (still running, or its process was killed); "
               "to read what it logged, pass its directory: {path}")


def resolve_run(spec: str, root: Path) -> Run:
    """The run a RUN argument names (see the module's doc), its manifest read; nothing else is read.

    ``root``: the runs directory ids are looked up in. RunError when nothing or more than one run
    fits (the matches listed), or the run's manifest cannot be read.
    """
    text = spec.strip()
    for prefix, key in (("name:", "name"), ("tag:", "tags")):
        if text.startswith(prefix):
            return _by_annotation(text[len(prefix):], key, root, spec)
    if not text:
        raise RunError("empty run id")
    m = _LATEST_RE.match(text)
    if m:
        return _latest(int(m.group(1) or 0), root, text)
    looks_like_path = os.sep in text or text.startswith(".") or (os.altsep and os.altsep in text)
    if looks_like_path or (rs.is_dir(Path(text)) and not rs.is_dir(root / text)):
        return _by_path(text)
    try:
        run = _by_id(text, root)
    except RunError as err:
        if not err.message.startswith("no such run in"):
            raise
        found = _campaign_run(text, root)
        if found is None:
            raise
        return found
    if text != run.id and not os.path.isdir(text):
        # a prefix of a top-level run: campaign runs that share it make it ambiguous too
        others = _campaign_hits(text, root)
        if others:
            raise RunError(f"ambiguous: {1 + len(others)} runs start with it: "
                           f"{_shown([run.id] + [f'{h.parent.name}/{h.name}' for h in others])}", run=text)
    return run


def _checked(run: Run) -> Run:
    if run.failure is not None:
        raise run.failure
    return run


def _latest(back: int, root: Path, text: str) -> Run:
    runs = list_runs(root)
    if not runs:
        raise RunError(f"no runs yet in {root}/ (start one with: ftclab run SCENARIO.toml)", run=text)
    if back >= len(runs):
        raise RunError(f"only {len(runs)} run(s) in {root}/", run=text)
    return _checked(runs[-1 - back])


def _by_path(text: str, *, campaign: str | None = None) -> Run:
    """A run directory given by its path: its manifest must be readable; a ``.tmp-`` one must be dead."""
    p = Path(text)
    if not rs.exists(p):
        raise RunError("no such run directory", file=text)
    if not rs.is_dir(p):
        raise RunError("is not a run directory", file=text)
    name = p.resolve().name
    manifest = rs.read_manifest(p)
    if name.startswith(rs.TMP_PREFIX):
        pid = manifest.get("pid")
        if pid != os.getpid() and rs.pending_alive(p, pid if isinstance(pid, int) else None):
            raise RunError(f"is a run still in progress (pid {pid})", file=text)
        return Run(name[len(rs.TMP_PREFIX):], p, manifest=manifest, unfinished=True)
    rel = name if campaign is None else f"{campaign}/{name}"
    return Run(name, p, manifest=manifest, rel=rel, campaign=campaign)


def _by_id(text: str, root: Path) -> Run:
    """A run directly in ``root`` by its id or a unique prefix of it."""
    if text.startswith(rs.TMP_PREFIX) or rs.is_dir(root / f"{rs.TMP_PREFIX}{text}"):
        raise RunError(_UNFINISHED.format(path=root / (text if text.startswith(rs.TMP_PREFIX)
                                                        else rs.TMP_PREFIX + text)), run=text)
    runs = list_runs(root)
    exact = [r for r in runs if r.id == text]
    if exact:
        return _checked(exact[0])
    matches = [r for r in runs if r.id.startswith(text)]
    if len(matches) == 1:
        return _checked(matches[0])
    if len(matches) > 1:
        shown = ", ".join(r.id for r in matches[:5]) + (", ..." if len(matches) > 5 else "")
        raise RunError(f"ambiguous: {len(matches)} runs start with it: {shown}", run=text)
    pending = [p for p in rs.list_pending(root) if p.run_id.startswith(text)]
    if pending:
        raise RunError(_UNFINISHED.format(path=pending[0].path), run=pending[0].run_id)
    if not rs.is_dir(root):
        raise RunError(f"no such run: {root}/ does not exist (set --runs-dir or ${rs.ENV_RUNS_DIR})", run=text)
    shown = text if len(text) <= 80 else f"{text[:60]}… ({len(text)} characters)"
    ids = [r.id for r in runs]
    raise RunError(f"no such run in {root}/{_close_ids(text, ids) or ' (ftclab runs lists them)'}", run=shown)


def _close_ids(text: str, ids: list[str]) -> str:
    near = difflib.get_close_matches(text, ids, n=3, cutoff=0.5)
    if not near:
        # ids are long: also try matching against the part after the timestamp
        tails = {i.split("-", 2)[-1]: i for i in ids}
        near = [tails[t] for t in difflib.get_close_matches(text, list(tails), n=3, cutoff=0.5)]
    return f" (did you mean {', '.join(near)}?)" if near else ""


def _shown(ids: list[str]) -> str:
    return ", ".join(ids[:5]) + (f", ... ({len(ids)} in all)" if len(ids) > 5 else "")


def _by_annotation(value: str, key: str, root: Path, spec: str) -> Run:
    from ftclab.store.index import open_index

    what = "name" if key == "name" else "tag"
    if not value:
        raise RunError(f"empty {what} after '{what}:'", run=spec)
    with open_index(root) as idx:
        values = idx.values([key])
        runs = idx.entries
    hits = [r for r in runs
            if (values[r.rel].get(key) == value if key == "name" else value in (values[r.rel].get(key) or []))]
    if len(hits) == 1:
        return _checked(hits[0])
    if hits:
        raise RunError(f"ambiguous: {len(hits)} runs have the {what} {value!r}: {_shown([r.rel for r in hits])}"
                       + (" (use a run id)" if key == "name" else " (use a run id, or --where 'tags has ...')"),
                       run=spec)
    known = sorted({v for r in runs for v in ([values[r.rel].get(key)] if key == "name"
                                              else values[r.rel].get(key) or []) if isinstance(v, str)})
    near = difflib.get_close_matches(value, known, n=3, cutoff=0.6)
    hint = f" (did you mean {', '.join(near)}?)" if near else (
        f"; {what}s: {_shown(known)}" if known else f"; no run has a {what} yet")
    raise RunError(f"no run has the {what} {value!r} in {root}/{hint}", run=spec)


def _campaign_hits(text: str, root: Path) -> list[Path]:
    """The campaign runs whose id starts with ``text`` (campaign directories' listings only)."""
    if os.sep in text or not rs.is_dir(root):
        return []
    hits: list[Path] = []
    try:
        camps = [Path(e.path) for e in os.scandir(root)
                 if not e.name.startswith(".") and e.is_dir() and os.path.isfile(os.path.join(e.path, rs.CAMPAIGN_MARK))]
        for c in camps:
            hits += [Path(e.path) for e in os.scandir(c) if e.name.startswith(text) and rs.looks_like_run_id(e.name)
                     and e.is_dir()]
    except OSError:
        return []
    return hits


def _campaign_run(text: str, root: Path) -> Run | None:
    """The one campaign run whose id is ``text`` or starts with it (None when none or several).

    Reads the campaign directories' listings only (no index: a mistyped id changes nothing on disk).
    """
    if os.sep in text or not rs.is_dir(root):
        return None
    hits = _campaign_hits(text, root)
    exact = [h for h in hits if h.name == text]
    if len(exact) == 1 or len(hits) == 1:
        hit = (exact or hits)[0]
        return _by_path(str(hit), campaign=hit.parent.name)
    if hits:
        raise RunError(f"ambiguous: {len(hits)} campaign runs start with it: "
                       f"{_shown([f'{h.parent.name}/{h.name}' for h in hits])}", run=text)
    return None


# ----------------------------------------------------------------------------- the Python API


def open_run(ref: str | os.PathLike[str], runs_dir: str | os.PathLike[str] | None = None) -> Run:
    """A stored run by id, unique id prefix, ``latest``, ``latest~N``, run directory path,
    ``name:N`` or ``tag:T`` (see :func:`resolve_run`), its scenario and metrics read.

    ``runs_dir``: where ids are looked up; default ``$FTCLAB_RUNS_DIR``, else ``./runs`` (like
    the CLI). A ``pathlib.Path`` is always taken as a run directory. Raises RunError (unknown,
    ambiguous or incomplete run) or LogError (its log is unreadable and metrics.json missing).
    """
    text = os.fspath(ref)
    if not isinstance(ref, str) and not os.path.dirname(text):
        text = os.path.join(os.curdir, text)  # a bare Path("name") is a directory, not an id
    return resolve_run(text, rs.runs_dir(runs_dir)).load()


def find_runs(where: str | None = None, *, sort: str | None = None, limit: int | None = None,
              campaign: str | None = None, runs_dir: str | os.PathLike[str] | None = None) -> list[Run]:
    """The runs that fit a query, as ``ftclab runs --where/--sort/--limit/--campaign`` selects them
    (the language: docs/runs.md), campaigns' runs included; each a :class:`Run`, loaded like
    :func:`open_run`'s (its ``.campaign`` says which campaign it belongs to).

    ``campaign``: a campaign's id (exact). Raises QueryError (a FtclabError) for a malformed
    expression or an unknown key, RunError for a run that cannot be read.
    """
    from ftclab.store.index import open_index, select_runs

    root = rs.runs_dir(runs_dir)
    with open_index(root) as idx:
        runs = select_runs(idx, where=where, sort=sort, limit=limit, campaign=campaign)
    return [r.load() for r in runs]


__all__ = ["resolve_run", "open_run", "find_runs"]
