"""One tracked run: scenario -> build -> simulate -> metrics, streamed to an MCAP log, stored.

:func:`plan_run` reads and validates everything (it raises :class:`~ftclab.errors.FtclabError`
before anything is written); :func:`execute` reserves a run directory, simulates the controllers
one after the other while streaming their signals to ``signals.mcap`` (flushed after every
``chunk_time`` of simulated time), and renames the directory into place when the run is
finalised — complete, or interrupted by ``should_stop()``. On any other exception the partial
run is removed, so a failed run leaves nothing behind. No CLI code here: progress goes to a
:class:`Reporter`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shlex
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from ftclab.store import runstore as rs
from ftclab.store.provenance import PLUGINS_DIR, URDF_DIR, GitProbe, environment, plugin_files, urdf_files
from ftclab.store.stopper import GRACE, Stopper
from ftclab.errors import ScenarioError

# ----------------------------------------------------------------------------- planning


@dataclass
class Plan:
    """A validated run, not started: the scenario, the controllers to run, the resolved file."""

    path: str
    scenario: Any  # ftclab.sim.scenario.Scenario
    controllers: list[Any]  # ftclab.sim.scenario.ControllerConfig, in scenario order
    resolved: dict[str, Any]
    resolved_toml: str
    scenario_hash: str
    overrides: list[str] = field(default_factory=list)
    only: list[str] = field(default_factory=list)
    git: "GitProbe | None" = None

    @property
    def labels(self) -> list[str]:
        return [c.label for c in self.controllers]


def _override_key(assignment: str) -> str:
    return assignment.partition("=")[0].strip()


def _blame_override(err: ScenarioError, overrides: Sequence[str]) -> ScenarioError:
    """Say which --set produced a bad value (the file itself does not contain it)."""
    if len(err.errors) > 1:  # several errors of one scenario: blame each
        return ScenarioError.of([_blame_override(e, overrides) for e in err.errors])
    if not err.field:
        return err
    for ov in reversed(overrides):
        key = _override_key(ov)
        if err.field == key or err.field.startswith(key + ".") or key.startswith(err.field + "."):
            return ScenarioError(f"{err.message} (from --set {ov})", file=err.file, field=err.field)
    return err


def plan_run(path: str | os.PathLike[str], *, only: Sequence[str] = (), overrides: Sequence[str] = ()) -> Plan:
    """Read, override and validate a scenario; select controllers. Raises ScenarioError."""
    from ftclab.sim.scenario import load_scenario, resolved_dict, resolved_toml

    file = str(path)
    git = GitProbe(Path.cwd())  # runs in the background while we validate and simulate
    try:
        sc, ctrls, _ = load_scenario(path, list(overrides))
    except ScenarioError as err:
        raise _blame_override(err, overrides) from None
    if only:
        labels = [c.label for c in ctrls]
        for name in only:
            if name not in labels:
                import difflib

                near = difflib.get_close_matches(name, labels, n=3, cutoff=0.6)
                hint = f" (did you mean {', '.join(repr(x) for x in near)}?)" if near else ""
                raise ScenarioError(
                    f"--only {name}: no controller {name!r} in the scenario{hint}; "
                    f"its controllers: {', '.join(labels)}",
                    file=file,
                )
        wanted = set(only)
        ctrls = [c for c in ctrls if c.label in wanted]
    resolved = resolved_dict(sc, ctrls)
    text = resolved_toml(sc, ctrls)
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    return Plan(
        path=file, scenario=sc, controllers=ctrls, resolved=resolved, resolved_toml=text,
        scenario_hash=f"sha256:{digest}", overrides=list(overrides), only=list(dict.fromkeys(only)), git=git,
    )


# ----------------------------------------------------------------------------- executing


class Reporter:
    """Progress of a run; the command line draws it (``ftclab.cli.progress``). Every method is a no-op here."""

    def run_started(self, run_id: str, run_dir: Path, plan: Plan) -> None: ...

    def controller_started(self, label: str, index: int, total: int, duration: float) -> None: ...

    def controller_progress(self, label: str, t: float, duration: float) -> None: ...

    def controller_finished(self, label: str, status: str, t_stop: float, wall_time: float) -> None: ...

    def controller_skipped(self, label: str) -> None: ...

    def notice(self, text: str) -> None:
        """Something the user should know now (e.g. the run is stopping)."""

    def close(self) -> None:
        """The run is over: release the display."""


@dataclass
class Outcome:
    """A finalised run."""

    run_id: str
    run_dir: Path
    status: str  # "complete" | "interrupted"
    manifest: dict[str, Any]
    metrics: dict[str, Any]


def _command_line(argv: Sequence[str] | None) -> tuple[list[str], str]:
    args = list(sys.argv if argv is None else argv)
    if args:
        prog = os.path.basename(args[0])
        args = ["ftclab" if prog in ("ftclab", "__main__.py", "-m") else args[0], *args[1:]]
    return args, shlex.join(args)


def _write_record(run_dir: Path, run_id: str, manifest: bytes, scenario: str, metrics: bytes) -> None:
    """The run's record (:func:`ftclab.store.runstore.write_record`), its values made from the
    bytes of the files just written, read back as the index would read them from the files."""
    import tomllib

    from ftclab.store.index import run_values

    values = run_values(run_id, json.loads(manifest), tomllib.loads(scenario), json.loads(metrics))
    rs.write_record(run_dir, values, manifest)


def execute(
    plan: Plan,
    root: Path,
    *,
    reporter: Reporter | None = None,
    should_stop: Callable[[], bool] | None = None,
    argv: Sequence[str] | None = None,
    chunk_time: float = 0.1,
    stop_reason: Callable[[], str | None] | None = None,
    extra: dict[str, Any] | None = None,
    annotations: Any = None,
    stopper: Stopper | None = None,
    on_logged: Callable[[Any, Any, int, int], None] | None = None,
) -> Outcome:
    """Simulate every controller of the plan into a new run under ``root``; return it finalised.

    ``should_stop()`` is polled between chunks of ``chunk_time`` simulated seconds; once it is
    true the current controller ends "interrupted", the ones not started are "not run", and the
    run is finalised with status "interrupted". ``extra``: entries the caller adds to the manifest
    (``ftclab rerun``: ``rerun_of``). ``annotations``: the run's name, tags and note
    (:class:`ftclab.store.annotations.Annotations`), written beside the manifest from the start.
    ``stopper``: the signal handler the caller installed; with it, a law stuck in a call (which never
    polls ``should_stop``) is abandoned on a second signal: the run is kept, as streamed so far, marked
    interrupted, and the process ends (:meth:`ftclab.store.stopper.Stopper.guard`).
    ``on_logged(spec, result, i0, i1)``: sees each block of log rows once it is in the log (a live view:
    ``ftclab.views.live.LiveRun``); it must only read them.
    Raises FtclabError (nothing is left on disk) or any internal error (likewise).
    """
    # Heavy imports first: a failure here must not leave a directory behind.
    from ftclab.sim.build import build
    from ftclab.sim.engine import signal_names
    from ftclab.sim.metrics import result_metrics
    from ftclab.sim.session import not_run_metrics, simulate_all
    from ftclab.store.digest import DIGESTS_KEY, ChannelDigests
    from ftclab.store.mcaplog import SIGNALS, LogWriter

    rep = reporter or Reporter()
    stop = should_stop or (lambda: False)
    specs = build(plan.scenario, plan.controllers, file=plan.path)
    args, command = _command_line(argv)
    sc = plan.scenario

    # The log and the run's files are written under this lock, by this thread or, when a law is stuck in a
    # call, by the stopper's watchdog (abandon below), which then never gives it back (it ends the process).
    io_lock = threading.Lock()
    taken = threading.Event()  # the watchdog is keeping the run: this thread must not discard it
    pending = rs.reserve_run(root, sc.name)
    try:
        t_start = time.perf_counter()
        manifest: dict[str, Any] = {
            "format": rs.MANIFEST_FORMAT,
            "run_id": pending.run_id,
            "status": "running",
            "pid": os.getpid(),
            "scenario": {
                "name": sc.name,
                "description": sc.description,
                "file": plan.path,
                "file_abs": str(Path(plan.path).resolve()),
                "hash": plan.scenario_hash,
                "overrides": plan.overrides,
                "only": plan.only,
            },
            "seed": sc.sim.seed,
            "command": command,
            "argv": args,
            "cwd": str(Path.cwd()),
            "started_at": rs.now_iso(),
            "ended_at": None,
            "wall_time": None,
            "controllers": {
                c.label: {"type": c.type, "status": "pending", "duration": s.duration, "t_stop": 0.0,
                          "wall_time": None}
                for c, s in zip(plan.controllers, specs)
            },
        }
        manifest.update(environment())
        plugins = plugin_files(spec.law for spec in specs)
        if plugins:  # the code behind the signals: a copy of each plugin file, its sha256 in the manifest
            manifest["plugins"] = [entry for _, _, entry in plugins]
            for name, text, _ in plugins:
                if text is not None:
                    (pending.tmp_dir / PLUGINS_DIR).mkdir(exist_ok=True)
                    rs.write_bytes_atomic(pending.path(f"{PLUGINS_DIR}/{name}"), text, fsync=False)
        urdfs = urdf_files(sc)
        if urdfs:  # the user's URDF the plant was read from: a copy, so that the run can be re-run exactly
            manifest["urdf"] = [entry for _, _, entry in urdfs]
            (pending.tmp_dir / URDF_DIR).mkdir(exist_ok=True)
            for name, text, _ in urdfs:
                rs.write_bytes_atomic(pending.path(f"{URDF_DIR}/{name}"), text, fsync=False)
        manifest.update(extra or {})
        rs.write_text_atomic(pending.path(rs.SCENARIO_FILE), plan.resolved_toml, fsync=False)
        rs.write_json_atomic(pending.path(rs.MANIFEST_FILE), manifest, fsync=False)
        if annotations is not None and not annotations.empty:
            from ftclab.store.annotations import write_annotations

            write_annotations(pending.tmp_dir, annotations)
        rep.run_started(pending.run_id, pending.tmp_dir, plan)

        fault_labels = list(specs[0].fault_labels) if specs else []
        log = LogWriter(
            pending.path(rs.SIGNALS_FILE),
            metadata={"scenario": {"toml": plan.resolved_toml}, "manifest": {"json": json.dumps(manifest)}},
            fault_labels=fault_labels,
        )
        metrics: dict[str, Any] = {}
        # per-channel digests (ftclab.store.digest): fed the blocks the log is fed, kept in the manifest
        digests = ChannelDigests([spec.label for spec in specs])
        streamed: dict[str, Any] = {}  # label -> its Result as last streamed (rows final up to len(t))
        honoured = threading.Event()  # should_stop() said so: this thread is stopping by itself

        def polled_stop() -> bool:
            if stop():
                honoured.set()
                return True
            return False

        def finalise(interrupted: bool, by: str | None) -> Path:
            manifest["status"] = "interrupted" if interrupted else "complete"
            if interrupted and by is not None:
                manifest["interrupted_by"] = by
            manifest["ended_at"] = rs.now_iso()
            manifest["wall_time"] = time.perf_counter() - t_start
            git = plan.git.get() if plan.git is not None else {}
            manifest["git"] = git.get("cwd")
            if git.get("ftclab"):
                manifest["ftclab_git"] = git["ftclab"]
            manifest.pop("pid", None)
            manifest[DIGESTS_KEY] = digests.result()
            try:
                log.add_metadata("manifest", {"json": json.dumps(manifest)})
            finally:
                log.close()
            manifest["files"] = {
                name: pending.path(name).stat().st_size
                for name in (rs.SCENARIO_FILE, rs.SIGNALS_FILE)
            }
            # the bytes written are the bytes hashed: show/runs/compare notice a metrics.json edited afterwards
            written = rs.json_bytes(metrics)
            rs.write_bytes_atomic(pending.path(rs.METRICS_FILE), written, fsync=False)
            manifest["checksums"] = {rs.METRICS_FILE: rs.sha256_bytes(written)}
            manifest_bytes = rs.json_bytes(manifest)
            rs.write_bytes_atomic(pending.path(rs.MANIFEST_FILE), manifest_bytes, fsync=False)
            _write_record(pending.tmp_dir, pending.run_id, manifest_bytes, plan.resolved_toml, written)
            return pending.commit()

        def abandon(signame: str) -> str | None:
            """A law stuck in a call ignores the stop: keep the run as streamed so far, marked interrupted
            (called by the stopper's watchdog while this thread is inside the kernel)."""
            if honoured.is_set() or not io_lock.acquire(timeout=GRACE):
                return None
            if honoured.is_set():  # it came back meanwhile: it finishes the run itself
                io_lock.release()
                return None
            taken.set()
            stuck = next((s.label for s in specs if manifest["controllers"][s.label]["status"] == "running"), None)
            for spec in specs:
                entry = manifest["controllers"][spec.label]
                if entry["status"] not in ("pending", "running"):
                    continue
                r = streamed.get(spec.label)
                if entry["status"] == "running" and r is not None:
                    t_stop = float(r.t[-1])
                    r = dataclasses.replace(r, status="interrupted", t_stop=t_stop)
                    metrics[spec.label] = result_metrics(r, spec)
                    entry.update(status="interrupted", t_stop=t_stop)
                elif entry["status"] == "running":
                    metrics[spec.label] = {**not_run_metrics(spec), "status": "interrupted"}
                    entry.update(status="interrupted")
                else:
                    metrics[spec.label] = not_run_metrics(spec)
                    entry["status"] = "not run"
            why = f"{signame} (the law of {stuck} did not return from a call)" if stuck else signame
            run_dir = finalise(True, why)
            if stopper is not None:
                stopper.abandoned = Outcome(pending.run_id, run_dir, manifest["status"], manifest, metrics)
            t = manifest["controllers"][stuck]["t_stop"] if stuck else 0.0
            return (f"{signame}: the law of {stuck} did not return from a call for {GRACE:g} s: ended; run "
                    f"{pending.run_id} kept as interrupted (signals to t = {t:g} s) → {run_dir}")

        try:
            for spec in specs:  # a law's signals beyond ftclab.Step's fields go in extra fields
                log.add_channel(spec.label, extra=tuple(s for s in signal_names(spec) if s not in SIGNALS))

            def on_chunk(spec: Any, result: Any, i0: int, i1: int) -> None:
                fa = result.faults_active[i0:i1] if result.faults_active.shape[1] else None
                block = {k: v[i0:i1] for k, v in result.signals.items()}
                with io_lock:
                    log.write(spec.label, result.t[i0:i1], block, faults_active=fa)
                    digests.update(spec.label, result.t[i0:i1], block, fa)
                    log.flush()
                    streamed[spec.label] = dataclasses.replace(
                        result, t=result.t[:i1], signals={k: v[:i1] for k, v in result.signals.items()},
                        faults_active=result.faults_active[:i1])
                rep.controller_progress(spec.label, float(result.t[i1 - 1]), spec.duration)
                if on_logged is not None:
                    on_logged(spec, result, i0, i1)

            def on_start(spec: Any, i: int, total: int) -> None:
                manifest["controllers"][spec.label]["status"] = "running"
                rep.controller_started(spec.label, i, total, spec.duration)

            interrupted = False
            guard = stopper.guard(abandon) if stopper is not None else contextlib.nullcontext()
            # what a law prints (numba's print) goes to stderr: stdout carries the command's output (--json)
            with guard, contextlib.redirect_stdout(sys.stderr):
                for out in simulate_all(specs, chunk_time=chunk_time, on_chunk=on_chunk, should_stop=polled_stop,
                                        on_start=on_start):
                    entry = manifest["controllers"][out.label]
                    metrics[out.label] = out.metrics
                    if out.result is None:
                        interrupted = True
                        entry["status"] = "not run"
                        rep.controller_skipped(out.label)
                        continue
                    r = out.result
                    entry.update(status=r.status, t_stop=r.t_stop, wall_time=r.wall_time)
                    rep.controller_finished(out.label, r.status, r.t_stop, r.wall_time)
                    if r.status == "interrupted":
                        interrupted = True
                honoured.set()  # the simulation is over: nothing for the watchdog to abandon
            io_lock.acquire()  # (held for good by a watchdog that abandoned the run: it ends the process)
            run_dir = finalise(interrupted, stop_reason() if interrupted and stop_reason is not None else None)
        finally:
            log.close()
    except BaseException:
        if taken.is_set():  # the watchdog is keeping this run and ends the process: wait for it
            threading.Event().wait()
        pending.discard()
        raise
    return Outcome(pending.run_id, run_dir, manifest["status"], manifest, metrics)

