"""The exceptions ftclab raises for user errors; the CLI turns them into one-line messages."""

from __future__ import annotations


class FtclabError(Exception):
    """A user-facing error with context: the file, the field (dotted path) and/or the run id."""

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

    def __str__(self) -> str:
        where = []
        if self.file:
            where.append(str(self.file))
        if self.run:
            where.append(f"run {self.run}")
        if self.field:
            where.append(self.field)
        prefix = ": ".join(where)
        return f"{prefix}: {self.message}" if prefix else self.message


class ScenarioError(FtclabError):
    """A scenario file (or an override) is malformed, has unknown keys, or a value out of range."""


class RunError(FtclabError):
    """A run id or run directory is unknown, ambiguous or incomplete."""


class LogError(FtclabError):
    """A signal log is missing, corrupt or truncated beyond use."""
