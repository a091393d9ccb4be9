"""Replay a stored run into a Rerun recording (``.rrd``): the arm moving beside its error traces.

:func:`replay_run` reads only what the run directory holds: the signal log
(``signals.mcap``, via :func:`ftclab.store.mcaplog.read_log`) and the resolved ``scenario.toml`` (for
the link lengths and the fault definitions). It never looks at in-memory simulation state.

Timeline
--------
``sim_time``: a *duration* timeline, the simulated time in seconds from 0 (nanosecond values
equal the MCAP log times, ``round(t * 1e9)``). The time series carry every logged step (1 kHz
for ``log_period = 1e-3``); the arm is drawn at :data:`ARM_RATE` (100 Hz) plus every step at
which a fault switches on or off.

Entity tree (one subtree per controller label, in log order)
------------------------------------------------------------
::

    /<label>/arm/links                LineStrips2D  the arm: base -> joint 2 .. n -> tip, in the
                                                    controller's colour (per arm frame)
    /<label>/arm/joints               Points2D      n + 1 points: joint 1 (the base) .. joint n,
                                                    then the tip; the joint of an active fault
                                                    is red and larger (per arm frame)
    /<label>/arm/ghost                LineStrips2D  the reference pose FK(q_ref), faint grey
    /<label>/arm/path                 LineStrips2D  static: the whole end-effector path, faint
    /<label>/arm/trail                LineStrips2D  the end-effector path over the last second
    /<label>/plots/<signal>/joint<j>  Scalars       one series per joint j = 1..n; static
                                                    SeriesLines name "<symbol>[joint j]",
                                                    e.g. "e[joint 1]", "ė[joint 2]"
    /<label>/plots/<signal>/entry<j>  Scalars       a signal whose width is not n (e.g. a
                                                    shared Λ̂ of width 1: name "Λ̂", else "Λ̂[j]")
    /<label>/events                   TextLog       fault onsets (WARN) and clears (INFO), at the
                                                    step where faults_active changes

A 3D arm read from URDF (``plant.model = "urdf"``) is drawn from its URDF meshes instead, in the
URDF's frames (metres, z up), by Rerun's URDF support (``rerun.urdf.UrdfTree``, ``package://``
paths resolved through ``ROS_PACKAGE_PATH``, which replay points at example-robot-data's share
directory for the shipped arms)::

    /<label>/<robot>/visual_geometries/...  Asset3D  the URDF's meshes, in frames "<label>/<link>"
    /<label>/<robot>/collision_geometries/... the URDF's collision shapes (hidden in the view)
    /<label>/arm/joints/<joint>       Transform3D   each moving joint at the simulated q (not
                                                    clamped to the URDF limits: what was simulated),
                                                    per arm frame (locked joints: at the URDF's 0)
    /<label>/arm/ghost                LineStrips3D  the reference pose: the joint origins of FK(q_ref), grey
    /<label>/arm/target               Arrows3D      the end effector's reference pose, a frame triad (x, y, z
                                                    in yellow, green, blue: red marks faults)
    /<label>/arm/fault                Points3D      a red ball (9 cm) at each joint with an active fault
    /<label>/arm/path                 LineStrips3D  static: the whole end-effector path, faint
    /<label>/arm/trail                LineStrips3D  the end-effector path over the last second

``<signal>`` is the log's signal name (``e``, ``e_dot``, ``theta1``, ``theta2``, ``lambda_hat``,
``rho_hat``, ``u``, ``tau``; only those the controller logged) with the symbols
e, ė, ϑ1, ϑ2, Λ̂, ρ̂, u, τ (:data:`PLOT_SIGNALS`).

Coordinates: metres in the arm's plane, base at the origin. Rerun's 2D view has y pointing
down, so every stored y is the arm's y negated (``(x, -y)``): the arm is drawn the right way up.

Blueprint (sent with the recording, active and default): one column per controller, its
Spatial2DView of ``/<label>/arm`` on top (bounded to the arm's reach; a URDF arm: a Spatial3DView of
``/<label>`` showing the meshes and ``/<label>/arm``) and below it a tab
container of TimeSeriesViews (e first, then ė, u, τ, the adaptive estimates) plus a TextLogView
of the fault events; blueprint and selection panels hidden, time panel collapsed.

Speed: every entity is written with one ``rr.send_columns`` call (no per-step logging; the last
step's arm frame is one call more); a 3-controller x 10 s run at 1 kHz replays in well under a second.

The entities and the blueprint are made by :class:`ftclab.views.live.RunSender`, the sender of
``ftclab run --view / --connect`` too: a live recording holds what the replay of its stored run holds.
"""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any, Callable

from ftclab.errors import LogError, RunError
from ftclab.sim import signals as sg
from ftclab.store import output
from ftclab.store import runstore as rs
from ftclab.store.output import Output
from ftclab.views import live
from ftclab.views.live import ARM_RATE, PLOT_SIGNALS, TIMELINE, TRAIL_SECONDS, arm_color, series_name

__all__ = ["ARM_RATE", "PLOT_SIGNALS", "TIMELINE", "TRAIL_SECONDS", "PointStream", "load_stored", "replay_run",
           "send_log", "series_name", "stream_stored", "arm_color"]


def _load(run_dir: Path, warn: Callable[[str], None]) -> tuple[Any, Any, Any]:
    """(log, plant model, scenario) of a run directory, with one-line errors."""
    from ftclab.store.reader import Run

    if not run_dir.exists():
        raise RunError("run directory not found", file=str(run_dir))
    if not run_dir.is_dir():
        raise RunError("not a run directory", file=str(run_dir))
    scenario_path = run_dir / rs.SCENARIO_FILE
    if not scenario_path.is_file():
        raise RunError(f"incomplete run: {rs.SCENARIO_FILE} is missing", file=str(scenario_path))
    # As compare reads it: a finalised run (no .tmp- prefix) whose log has no footer is damaged
    # (LogError); the log of an unfinished run (its writer was killed) is replayed up to its last
    # complete chunk, with a warning.
    name = run_dir.resolve().name
    unfinished = name.startswith(rs.TMP_PREFIX)
    run = Run(name[len(rs.TMP_PREFIX):] if unfinished else name, run_dir, unfinished=unfinished)
    log = run.log
    for w in run.warnings:
        warn(w)
    if not any(c[sg.T.name].shape[0] for c in log.controllers.values()):
        what = "is truncated before its first step" if log.truncated else "holds no steps"
        raise LogError(f"signal log {what}: nothing to replay", file=str(log.path))

    from ftclab.sim.build import build_plant

    sc = _drawn_scenario(scenario_path, _urdf_copy(run_dir))
    plant = build_plant(sc)
    return log, plant, sc


def _urdf_copy(run_dir: Path) -> Path | None:
    """The run's copy of its user URDF when the file its scenario names is gone or has changed since
    (its sha256 no longer the manifest's), else None: the original is drawn, with its meshes beside it."""
    import hashlib
    import json

    try:
        manifest = json.loads((run_dir / rs.MANIFEST_FILE).read_text(encoding="utf-8"))
        entry = (manifest.get("urdf") or [None])[0]
    except (OSError, ValueError, AttributeError, IndexError):
        return None
    if not isinstance(entry, dict) or not entry.get("file"):
        return None
    copy = run_dir / str(entry["file"])
    try:
        if hashlib.sha256(Path(str(entry.get("source"))).read_bytes()).hexdigest() == entry.get("sha256"):
            return None
    except OSError:
        pass
    return copy if copy.is_file() else None


def _drawn_scenario(path: Path, urdf: Path | None = None) -> Any:
    """The stored scenario, validated as the run's was, for what a replay draws: the plant and the faults.

    ``urdf``: the run's copy of its URDF, read instead of the file the scenario names. Its controllers
    are not resolved: a plugin's law need not be loaded to draw its run (the log holds every signal it
    produced), so each table is read as the built-in law ``zero``, whatever its type. The run's laws,
    gains and their checks do not enter the drawing.
    """
    from ftclab.sim.registry import builtins
    from ftclab.sim.scenario import parse_scenario, read_toml

    data = read_toml(path)
    if urdf is not None and isinstance(data.get("plant"), dict):
        data["plant"]["urdf"] = str(urdf.resolve())
    tables = data.get("controllers")
    if isinstance(tables, dict) and tables:
        known = builtins()
        stand_in = "zero" if "zero" in known else next(iter(known))  # zero: no gains, nothing to check
        data["controllers"] = {label: {"type": stand_in} for label in tables}
    sc, _ = parse_scenario(data, file=str(path))
    return sc


#: Where a recording never goes: kernel and device file systems.
def check_output(out: Path, run_dir: Path, runs_root: Path | None = None) -> Output:
    """Refuse an output path a recording must not be written to: :func:`ftclab.store.output.check_output`
    with no stream (a recording goes to a file) and ``run_dir`` the one run whose directory may hold it.

    Refused (RunError naming ``out``): a missing directory, a path in /proc, /sys or /dev, an
    existing directory or special file (FIFO, device, socket), and a path inside the directory of
    another run than ``run_dir`` (a run's directory holds that run's files only). An existing
    ``.rrd`` file is replaced; an existing symbolic link is replaced by the new file (its target is
    left as it is: the target may be anywhere, e.g. in another run). A path the system refuses
    (a name too long) is a RunError naming it and the cause. The Output's ``notice()`` says what
    replacing it means (None for a new file).
    """
    return output.check_output(out, streams=False, runs_root=runs_root, own_run=run_dir)


def replay_run(run_dir: Path, out: Path | None = None, *, runs_root: Path | None = None,
               warn: Callable[[str], None] | None = None) -> Path:
    """Write a Rerun recording of a stored run; returns the path written.

    Args:
        run_dir: the run directory (``runs/<run_id>/``) holding ``signals.mcap`` and the
            resolved ``scenario.toml``.
        out: the ``.rrd`` file to write; default ``run_dir / "replay.rrd"``; checked by
            :func:`check_output` (``runs_root``: the runs directory, whose run-id-named
            directories count as runs). The recording is encoded in memory, written to a temp
            file in the same directory and renamed into place, so a failure (a full disk)
            leaves no partial file and an existing file untouched.
        warn: receives what the user should know: a log without footer; an explicit ``out``
            that replaces a file ("replacing FILE") or a symbolic link.

    Raises:
        RunError: the run directory or its scenario.toml is missing; a refused output path; the
            output cannot be written (naming the file and the cause).
        LogError: signals.mcap is missing, corrupt, truncated (a finalised run), or does not
            match the scenario.
        ScenarioError: scenario.toml does not validate.
    """
    say = warn or (lambda text: None)
    run_dir = Path(run_dir)
    explicit = out is not None  # replacing the run's own replay.rrd goes without saying
    out = Path(out) if out is not None else run_dir / "replay.rrd"
    log, plant, sc = _load(run_dir, say)
    target = check_output(out, run_dir, runs_root)
    notice = target.notice()

    import rerun as rr  # here, not at module level: the CLI must start fast
    from rerun.error_utils import catch_and_log_exceptions

    rec = rr.RecordingStream(application_id="ftclab", recording_id=uuid.uuid4())
    try:
        # The SDK's own file sink reports a write error only as "File-writer thread shut down
        # prematurely": encode in memory and write the bytes here, where the OSError says why.
        stream = rec.binary_stream()
        # strict: a rerun usage error raises here instead of becoming a logged warning
        # (and a silently incomplete recording).
        with catch_and_log_exceptions(strict=True):
            rec.send_recording_name(run_dir.name)
            send_log(rec, log, plant, sc)
        data = stream.read(flush=True)
    finally:
        rec.disconnect()
        del rec
    if not data:
        raise RunError("rerun wrote no recording", file=str(out))
    if notice and explicit:
        say(notice)
    target.write(lambda tmp: tmp.write_bytes(data), what=" the recording")
    return out


def send_log(rec: Any, log: Any, plant: Any, sc: Any) -> None:
    """Send a stored log to the recording stream ``rec``: every controller's arm, plots and events (one
    block each, by the live sender), then the blueprint."""
    from ftclab.views.live import RunSender

    sender = RunSender(rec, plant, sc.faults, log.fault_labels, str(log.path))
    for label, data in log.controllers.items():
        t = data[sg.T.name]
        if t.shape[0] == 0:
            continue
        sender.send(label, t, data, data.get(sg.FAULTS_ACTIVE.name), 0, t.shape[0])
        sender.finish(label)
    sender.send_blueprint({label: data.keys() for label, data in log.controllers.items()})


def load_stored(run_dir: Path, warn: Callable[[str], None] | None = None) -> tuple[Any, Any, Any]:
    """(log, plant, scenario) of a stored run, as :func:`replay_run` reads them (and raises for them):
    what :func:`send_log` sends, to a file or a live stream (``ftclab replay RUN --view / --connect``)."""
    return _load(Path(run_dir), warn or (lambda text: None))


def stream_stored(run_dir: Path, view: bool, connect: str | None, *, warn: Callable[[str], None]) -> str:
    """Send a stored run to a viewer (``ftclab replay RUN --view / --connect URL``), as
    :func:`replay_run` writes it to a file; returns the viewer's URL.

    The run is read and the target checked before anything is sent (errors: one line)."""
    from rerun.error_utils import catch_and_log_exceptions

    log, plant, sc = load_stored(run_dir, warn)
    target = live.live_target(view, connect)
    rec = live.open_recording(target, Path(run_dir).name)
    stream = live.Stream(target, rec, warn)
    with catch_and_log_exceptions(strict=True):
        send_log(rec, log, plant, sc)
    stream.close()
    return target.url


class PointStream:
    """A campaign's points sent to a viewer as they are stored (``ftclab sweep --view / --connect``).

    Each point is a recording of its own (application ``ftclab``, recording id its run id, named
    ``<campaign> point N: key=value ...``) holding what ``ftclab replay`` of its run holds: the points
    run in worker processes (or on a cluster), and each is sent once its run is stored, by a thread of
    the command's process. Call :meth:`started` with the campaign's directory, then :meth:`point_done`
    after each point is recorded in its ``points.jsonl``; :meth:`close` at the end.
    """

    def __init__(self, target: live.Target, warn: Callable[[str], None]) -> None:
        import queue
        import threading

        rr = live.import_rerun()
        if target.spawned and target.executable is not None:  # one viewer for every point
            rr.spawn(port=target.port, executable_path=target.executable, connect=False, hide_welcome_screen=True)
            target = live.Target(target.url, target.host, target.port, spawned=True)
        self.target = target
        self.warn = warn
        self.lost = False
        self.sent = 0
        self._cdir: Path | None = None
        self._campaign = ""
        self._offset = 0
        self._queue: "queue.SimpleQueue[tuple[Path, str, str] | None]" = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._send_loop, name="ftclab-live-points", daemon=True)
        self._thread.start()

    def started(self, campaign_id: str, cdir: Path) -> None:
        self._campaign, self._cdir = campaign_id, Path(cdir)
        try:
            self._offset = (self._cdir / _POINTS_FILE).stat().st_size  # --resume: the points done before
        except OSError:
            self._offset = 0

    def point_done(self) -> None:
        """Queue the points recorded since the last call (those with a stored run)."""
        import json

        if self._cdir is None or self.lost:
            return
        try:
            with open(self._cdir / _POINTS_FILE, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except OSError:
            return
        end = data.rfind(b"\n") + 1  # whole lines only
        self._offset += end
        for line in data[:end].splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue  # a torn line (read_records skips it too)
            if rec.get("status") == "complete" and rec.get("run_id"):
                overrides = " ".join(str(o) for o in rec.get("overrides") or [])
                name = f"{self._campaign} point {rec.get('point')}" + (f": {overrides}" if overrides else "")
                self._queue.put((self._cdir / str(rec["run_id"]), name, str(rec["run_id"])))

    def close(self) -> None:
        """Send the points queued, then end (never raises)."""
        self._queue.put(None)
        self._thread.join()

    def _send_loop(self) -> None:
        from rerun.error_utils import catch_and_log_exceptions

        while (item := self._queue.get()) is not None:
            if self.lost:
                continue
            run_dir, name, run_id = item
            try:
                log, plant, sc = load_stored(run_dir, self.warn)
                rec = live.open_recording(self.target, name, recording_id=run_id)
                stream = live.Stream(self.target, rec, self.warn)
                with catch_and_log_exceptions(strict=True):
                    send_log(rec, log, plant, sc)
                stream.close()
                self.lost = stream.lost
                self.sent += 0 if stream.lost else 1
            except Exception as err:  # noqa: BLE001 - the campaign, not the view, is what must survive
                self.lost = True
                self.warn(f"streaming {name} to {self.target.url} failed ({type(err).__name__}: {err}): not "
                          "streaming any more; the campaign goes on and is stored")


_POINTS_FILE = "points.jsonl"  # ftclab.studies.campaign.layout.POINTS_FILE (views do not import studies)
