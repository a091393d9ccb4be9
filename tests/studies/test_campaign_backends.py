"""The campaign's two backends implement one interface (ftclab.studies.campaign.backends.Backend).

The loop of ftclab.studies.campaign.run drives a backend only through the Protocol's members, so
a backend that lacks one, or spells it or its parameters differently, fails here rather than in
the middle of a campaign on a cluster. Neither backend is started: a LocalBackend would start
processes and a DaskBackend needs a scheduler; the checks are of the classes (isinstance on an
instance made without __init__, whose attributes are the ones __init__ sets).
"""

from __future__ import annotations

import inspect
import typing

import pytest

from ftclab.studies.campaign.backends import Backend, DaskBackend, LocalBackend

BACKENDS = [LocalBackend, DaskBackend]
METHODS = ["submit", "wait", "request_stop", "close"]


def _bare(cls: type) -> object:
    """An instance without its __init__ (no processes, no cluster), its data members set as __init__ does."""
    obj = cls.__new__(cls)
    obj.workers = 1  # type: ignore[attr-defined]
    obj.label = "test"  # type: ignore[attr-defined]
    return obj


def _params(fn: object) -> list[tuple[str, object, object]]:
    sig = inspect.signature(fn)  # type: ignore[arg-type]
    return [(p.name, p.kind, p.default) for p in sig.parameters.values()]


def test_the_protocol_names_what_the_loop_uses() -> None:
    # the members the loop calls (ftclab.studies.campaign.run._execute, _stop, run_campaign): a
    # new call there without a member here would be duck typing again
    import ftclab.studies.campaign.run as run

    source = inspect.getsource(run)
    used = {name for name in ("workers", "label", *METHODS) if f"backend.{name}" in source}
    assert used == {"workers", "label", *METHODS}
    members = {n for n in dir(Backend) if not n.startswith("_")} | set(typing.get_type_hints(Backend))
    assert members == used


@pytest.mark.parametrize("cls", BACKENDS, ids=lambda c: c.__name__)
def test_each_backend_is_a_backend(cls: type) -> None:
    assert isinstance(_bare(cls), Backend)


@pytest.mark.parametrize("cls", BACKENDS, ids=lambda c: c.__name__)
def test_each_backend_has_the_protocols_signatures(cls: type) -> None:
    for name in METHODS:
        assert _params(getattr(cls, name)) == _params(getattr(Backend, name)), name
    hints = typing.get_type_hints(cls)
    for name, typ in typing.get_type_hints(Backend).items():
        assert hints.get(name) == typ, name  # declared on the class, with the Protocol's type


def test_a_misnamed_method_is_not_a_backend() -> None:
    # the negative control of the isinstance check: LocalBackend with wait() spelled wait_for()
    class Misnamed(LocalBackend):
        wait = None  # type: ignore[assignment]

        def wait_for(self, futures: object, timeout: float) -> set[object]:  # pragma: no cover
            return set()

    class Missing:
        workers, label = 1, "x"

        def submit(self, ctx: object, batch: object) -> object: ...  # pragma: no cover
        def wait(self, futures: object, timeout: float) -> set[object]: ...  # pragma: no cover
        def close(self, abandon: bool = False) -> None: ...  # pragma: no cover

    assert not isinstance(_bare(Misnamed), Backend)
    assert not isinstance(Missing(), Backend)  # no request_stop
