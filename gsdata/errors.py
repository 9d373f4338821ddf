"""The exceptions gsdata raises on purpose, each with the exit code the CLI returns for it."""

from __future__ import annotations


class GsdataError(Exception):
    """An error a user can act on: the message says what was wrong and where."""

    exit_code = 1


class ConfigError(GsdataError, ValueError):
    """A config file or option does not fit the stage's typed config."""

    exit_code = 2


class SchemaError(GsdataError, ValueError):
    """A metadata file violates its JSON Schema (names the file and the field)."""

    def __init__(self, path: str, violations: list[tuple[str, str]]):
        self.path = path
        self.violations = violations
        lines = [f"{path}: {field or '<document>'}: {message}" for field, message in violations]
        super().__init__("\n".join(lines))


class RootLockedError(GsdataError):
    """Another runner holds the dataset root."""

    exit_code = 3


class StepFailedError(GsdataError):
    """One or more step items failed during a run."""
