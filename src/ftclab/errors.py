"""The exceptions ftclab raises for user errors; the CLI prints one line per error (:meth:`FtclabError.lines`).

::

    FtclabError          a user-facing error: .message, .file, .field, .run; .errors when it holds several
    ├── ScenarioError    a scenario file or override: malformed, unknown key, value out of range
    ├── SweepError       a sweep file, or a point it makes
    ├── TuneError        a tuning file: malformed, or names what the base scenario or the laws lack
    ├── RunError         a run id or directory: unknown, ambiguous, incomplete; a controller the run lacks
    ├── LogError         a signal log: missing, corrupt, truncated beyond use
    └── PluginError      a controller plugin: fails to import, wrong signature, bad parameters, does not compile
"""

from __future__ import annotations

from collections.abc import Sequence


class FtclabError(Exception):
    """A user-facing error with context: the file, the field (dotted path) and/or the run id.

    One instance may stand for several errors found in one pass (:meth:`of`): :attr:`errors` holds
    them all, ``message``, ``file`` and ``field`` are the first one's, and :meth:`lines` gives one
    line per error, at most :attr:`MAX_LINES` of them and then "and N more errors".
    """

    MAX_LINES = 10
    """Errors listed before the rest are only counted: the first ones are usually the cause."""

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        field: str | None = None,
        run: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.file = file
        self.field = field
        self.run = run
        self.errors: tuple[FtclabError, ...] = (self,)
        """Every error this one stands for, in the order found (just itself unless made by :meth:`of`)."""

    @classmethod
    def of(cls, errors: Sequence[FtclabError]) -> FtclabError:
        """One exception for ``errors`` (at least one), of the first one's class; the error itself if alone."""
        flat = tuple(e for err in errors for e in err.errors)
        if not flat:
            raise ValueError("FtclabError.of needs at least one error")
        if len(flat) == 1:
            return flat[0]
        first = flat[0]
        combined = type(first)(first.message, file=first.file, field=first.field, run=first.run)
        combined.errors = flat
        return combined

    def _where(self) -> str:
        where = []
        if self.file:
            where.append(str(self.file))
        if self.run:
            where.append(f"run {self.run}")
        if self.field:
            where.append(self.field)
        prefix = ": ".join(where)
        return f"{prefix}: {self.message}" if prefix else self.message

    def lines(self) -> list[str]:
        """What the user is told, one entry per line (one per error)."""
        if len(self.errors) == 1:
            return [self._where()]
        shown = [e._where() for e in self.errors[: self.MAX_LINES]]
        more = len(self.errors) - len(shown)
        if more:
            files = {e.file for e in self.errors}
            where = f"{self.file}: " if self.file and len(files) == 1 else ""
            shown.append(f"{where}and {more} more error{'s' if more > 1 else ''}")
        return shown

    def __str__(self) -> str:
        return "\n".join(self.lines())


class ScenarioError(FtclabError):
    """A scenario file (or an override) is malformed, has unknown keys, or a value out of range."""

class SweepError(FtclabError):
    """A sweep file (or a point it makes) is malformed or invalid."""


class RunError(FtclabError):
    """A run id or run directory is unknown, ambiguous or incomplete."""


class LogError(FtclabError):
    """A signal log is missing, corrupt or truncated beyond use."""


class PluginError(FtclabError):
    """A controller plugin fails to import, has the wrong signature, declares bad parameters or sizes,
    or does not compile in numba's nopython mode; ``file`` is the plugin file."""


class TuneError(FtclabError):
    """A tuning file is malformed or names something the base scenario or the laws do not have."""
