"""Errors a user can cause. Each message says what to change; the CLI prints it without a traceback."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable


class FwError(Exception):
    """Base class of every error a user can cause and fix."""


class StudyError(FwError):
    """A study file is wrong: names the file, the field path, the bad value and what is allowed."""

    def __init__(self, file: str | Path | None, path: str, problem: str, value: Any = None,
                 allowed: str | Iterable[str] | None = None):
        self.file, self.path, self.problem, self.value = file, path, problem, value
        parts = [f"{file}: " if file else "", f"{path}: " if path else "", problem]
        if value is not None:
            parts.append(f" (got {value!r})")
        if allowed:
            if not isinstance(allowed, str):
                allowed = ", ".join(str(a) for a in allowed)
            parts.append(f"; allowed: {allowed}")
        super().__init__("".join(parts))


class RegistryError(FwError):
    """An unknown, duplicate or unloadable component."""


class CompositionError(FwError):
    """Components that cannot work together in one study."""


class DataError(FwError):
    """A data set or episode that cannot be read or is invalid."""

    def __init__(self, message: str, problems: list[tuple[str, str]] | None = None):
        self.problems = problems or []
        if self.problems:
            message += "\n" + "\n".join(f"  {ep}: {why}" for ep, why in self.problems)
        super().__init__(message)
