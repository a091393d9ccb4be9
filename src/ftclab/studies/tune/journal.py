"""The study storage of the process running a tune: Optuna's in-memory storage, each change a record of its journal.

The journal (``<tune>/study.journal``) is Optuna's own JournalStorage file: one JSON record a change,
the records Optuna's :class:`~optuna.storages.JournalStorage` writes (the same operation codes and
fields), so ``optuna.load_study`` on a JournalStorage of the file reads the study as ever (the tune's
outputs, ``--resume``, optuna-dashboard). Only the process holding the tune's lock writes it
(:func:`ftclab.studies.tune.study.run_tune`), and that process never needs to read it back: Optuna's
JournalStorage replays every record it writes (parses it, checks it, copies the trial) and looks for
new records before every operation, about a fifth of a trial's ask and tell (0.2 ms); here a change
goes to an :class:`~optuna.storages.InMemoryStorage` (Optuna's default storage) and its record to the
file. The study is read from the file once, by Optuna's reader, when the storage opens.

The sampler sees what it would see on the journal: a parameter is stored from its internal value as
on replay, and an attribute as a reader of the file gets it (through JSON): a tune's trials are those
Optuna proposes on its own storage when told the values the journal holds (tests/studies/test_tune.py).

Writing: no lock file and no fsync per record (Optuna's JournalFileBackend takes a lock, a symlink
made and removed, and fsyncs for every record: with ~9 records a trial that was a third of a 2 s
trial's time); the tune directory's flock keeps other writers out. A record is one ``write`` to an
O_APPEND file, in the OS's cache once it returns, so a ``kill -9`` loses nothing (only a power cut can
lose the last records: :func:`~ftclab.studies.tune.study.repair_journal` and ``--resume`` treat that as
a crash). :meth:`TuneJournal.held` writes a step's records (a round's asks, a trial's tell with its
attributes) in one ``write`` as the step ends: a kill within the step leaves the file as it was
before the step (a trial never created, or one still RUNNING that ``--resume`` fails and redoes),
never a trial told without its attributes.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import threading
import uuid
from collections.abc import Iterator, Sequence
from datetime import datetime, timezone
from typing import Any

from optuna.distributions import BaseDistribution, distribution_to_json
from optuna.storages import InMemoryStorage, JournalStorage
from optuna.storages.journal import JournalFileBackend
from optuna.study import StudyDirection
from optuna.trial import FrozenTrial, TrialState

# Optuna's journal operation codes (optuna.storages.journal._storage.JournalOperation: the file format)
CREATE_STUDY, DELETE_STUDY, SET_STUDY_USER_ATTR, SET_STUDY_SYSTEM_ATTR = 0, 1, 2, 3
CREATE_TRIAL, SET_TRIAL_PARAM, SET_TRIAL_STATE_VALUES, SET_TRIAL_INTERMEDIATE_VALUE = 4, 5, 6, 7
SET_TRIAL_USER_ATTR, SET_TRIAL_SYSTEM_ATTR = 8, 9
#: Optuna's name of a study created without one (optuna.storages._base)
NO_NAME_PREFIX = "no-name-"


def _now() -> str:
    return datetime.now(tz=timezone.utc).isoformat(timespec="microseconds")


def _iso(d: datetime) -> str:
    return d.astimezone(timezone.utc).isoformat(timespec="microseconds")


def _as_read(value: Any) -> Any:
    """``value`` as a reader of its JSON record gets it (TypeError, as Optuna's journal gives, when it is not JSON)."""
    if (type(value) in (str, bool) or value is None or (type(value) is int and -2**63 <= value < 2**63)
            or (type(value) is float and math.isfinite(value))):
        return value  # reads back as itself (a float by repr); nan, inf and huge ints take JSON's own path
    return json.loads(json.dumps(value))


class TuneJournal(InMemoryStorage):
    """The study of the journal at ``path`` in memory; each change appended to the file as Optuna's record.

    The journal holds the tune's one study, never deleted: a study's and a trial's id in the file are
    the next ones after the largest read (what JournalStorage gives them but after a deleted study)."""

    def __init__(self, path: str) -> None:
        super().__init__()
        self.path = path
        # as Optuna's JournalStorage names a writer (a reader only compares it with its own)
        self._worker_id = f"{uuid.uuid4()}-{threading.get_ident()}"
        self._held: list[str] | None = None
        self._study_ids: dict[int, int] = {}  # in memory -> in the file
        self._trial_ids: dict[int, int] = {}
        self._dist_json: dict[int, tuple[BaseDistribution, str]] = {}  # by id, the distribution kept alive
        self._read()
        self._next_study = max(self._study_ids.values(), default=-1) + 1
        self._next_trial = max(self._trial_ids.values(), default=-1) + 1

    def _read(self) -> None:
        """The journal's studies and trials, replayed by Optuna's reader, into memory (no record written)."""
        reader = JournalStorage(JournalFileBackend(self.path))
        for s in reader.get_all_studies():
            sid = InMemoryStorage.create_new_study(self, s.directions, s.study_name)
            self._study_ids[sid] = s._study_id
            for k, v in s.user_attrs.items():
                InMemoryStorage.set_study_user_attr(self, sid, k, v)
            for k, v in s.system_attrs.items():
                InMemoryStorage.set_study_system_attr(self, sid, k, v)
            for t in reader.get_all_trials(s._study_id, deepcopy=False):
                self._trial_ids[InMemoryStorage.create_new_trial(self, sid, template_trial=t)] = t._trial_id

    # the file

    @contextlib.contextmanager
    def held(self) -> Iterator[None]:
        """The records appended within, written at its end (also when it raises)."""
        if self._held is not None:  # nested: the outer one writes
            yield
            return
        self._held = []
        try:
            yield
        finally:
            lines, self._held = self._held, None
            if lines:
                self._write("".join(lines).encode("utf-8"))

    def _append(self, op: int, fields: dict[str, Any]) -> None:
        """One record, as Optuna's JournalFileBackend writes it (a change already made in memory)."""
        line = json.dumps({"op_code": op, "worker_id": self._worker_id, **fields}, separators=(",", ":")) + "\n"
        if self._held is not None:
            self._held.append(line)
        else:
            self._write(line.encode("utf-8"))

    def _write(self, data: bytes) -> None:
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            view = memoryview(data)
            while view:  # a short write (a signal, a full disk) goes on where it stopped
                view = view[os.write(fd, view):]
        finally:
            os.close(fd)

    # the changes: each made in memory first (Optuna's own checks raise there, nothing written), then recorded

    def create_new_study(self, directions: Sequence[StudyDirection], study_name: str | None = None) -> int:
        name = study_name if study_name is not None else NO_NAME_PREFIX + str(uuid.uuid4())
        sid = super().create_new_study(directions, name)
        self._study_ids[sid] = self._next_study
        self._next_study += 1
        self._append(CREATE_STUDY, {"study_name": name, "directions": list(directions)})
        return sid

    def delete_study(self, study_id: int) -> None:
        super().delete_study(study_id)
        self._append(DELETE_STUDY, {"study_id": self._study_ids.pop(study_id)})

    def set_study_user_attr(self, study_id: int, key: str, value: Any) -> None:
        super().set_study_user_attr(study_id, key, _as_read(value))
        self._append(SET_STUDY_USER_ATTR, {"study_id": self._study_ids[study_id], "user_attr": {key: value}})

    def set_study_system_attr(self, study_id: int, key: str, value: Any) -> None:
        super().set_study_system_attr(study_id, key, _as_read(value))
        self._append(SET_STUDY_SYSTEM_ATTR, {"study_id": self._study_ids[study_id], "system_attr": {key: value}})

    def create_new_trial(self, study_id: int, template_trial: FrozenTrial | None = None) -> int:
        fields: dict[str, Any] = {"study_id": self._study_ids[study_id], "datetime_start": _now()}
        if template_trial is not None:  # the fields of JournalStorage.create_new_trial
            t = template_trial
            fields["state"] = t.state
            if t.values is not None and len(t.values) > 1:
                fields["value"], fields["values"] = None, t.values
            else:
                fields["value"], fields["values"] = t.value, None
            fields["datetime_start"] = _iso(t.datetime_start) if t.datetime_start else None
            if t.datetime_complete:
                fields["datetime_complete"] = _iso(t.datetime_complete)
            fields["distributions"] = {k: distribution_to_json(d) for k, d in t.distributions.items()}
            fields["params"] = {k: t.distributions[k].to_internal_repr(v) for k, v in t.params.items()}
            fields["user_attrs"] = t.user_attrs
            fields["system_attrs"] = t.system_attrs
            fields["intermediate_values"] = t.intermediate_values
            template_trial = copy.copy(t)  # its attributes as a reader of the record gets them
            template_trial.user_attrs = _as_read(t.user_attrs)
            template_trial.system_attrs = _as_read(t.system_attrs)
        tid = super().create_new_trial(study_id, template_trial)
        self._trial_ids[tid] = self._next_trial
        self._next_trial += 1
        self._append(CREATE_TRIAL, fields)
        return tid

    def set_trial_param(self, trial_id: int, param_name: str, param_value_internal: float,
                        distribution: BaseDistribution) -> None:
        super().set_trial_param(trial_id, param_name, param_value_internal, distribution)
        got = self._dist_json.get(id(distribution))
        if got is None or got[0] is not distribution:  # the study asks with the same objects every trial
            got = self._dist_json[id(distribution)] = (distribution, distribution_to_json(distribution))
        self._append(SET_TRIAL_PARAM, {"trial_id": self._trial_ids[trial_id], "param_name": param_name,
                                       "param_value_internal": param_value_internal, "distribution": got[1]})

    def set_trial_state_values(self, trial_id: int, state: TrialState, values: Sequence[float] | None = None) -> bool:
        if not super().set_trial_state_values(trial_id, state, values):
            return False  # a waiting trial already taken: nothing changed (JournalStorage writes nothing either)
        fields: dict[str, Any] = {"trial_id": self._trial_ids[trial_id], "state": state, "values": values}
        if state == TrialState.RUNNING:
            fields["datetime_start"] = _now()
        elif state.is_finished():
            fields["datetime_complete"] = _now()
        self._append(SET_TRIAL_STATE_VALUES, fields)
        return True

    def set_trial_intermediate_value(self, trial_id: int, step: int, intermediate_value: float) -> None:
        super().set_trial_intermediate_value(trial_id, step, intermediate_value)
        self._append(SET_TRIAL_INTERMEDIATE_VALUE, {"trial_id": self._trial_ids[trial_id], "step": step,
                                                    "intermediate_value": intermediate_value})

    def set_trial_user_attr(self, trial_id: int, key: str, value: Any) -> None:
        super().set_trial_user_attr(trial_id, key, _as_read(value))
        self._append(SET_TRIAL_USER_ATTR, {"trial_id": self._trial_ids[trial_id], "user_attr": {key: value}})

    def set_trial_system_attr(self, trial_id: int, key: str, value: Any) -> None:
        super().set_trial_system_attr(trial_id, key, _as_read(value))
        self._append(SET_TRIAL_SYSTEM_ATTR, {"trial_id": self._trial_ids[trial_id], "system_attr": {key: value}})
