"""Errors a user can cause. Each message says what to change; the CLI prints it without a traceback.

Exit codes of `fw` (documented in README.md):

- 0 success
- 1 ``fw data check`` found bad episodes (the list is the answer, not a failure of fw), or the command of
  ``fw monitor --on-detect`` failed (the monitor's log and summary are written; the robot was not stopped by it)
- 2 a usage error of the command line itself (argparse: unknown option, missing argument)
- 3 any error a user can fix (:class:`FwError`): a bad study, data set, model folder, store, disk
- 130 interrupted (Ctrl-C)
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Iterable

EXIT_OK, EXIT_BAD_EPISODES, EXIT_USAGE, EXIT_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
SHOWN = 120  # at most this many characters of a user's value go into a message


def shown(value: Any, limit: int = SHOWN) -> str:
    """``repr(value)``, cut to ``limit`` characters: a message never prints an unbounded value."""
    try:
        text = (
            repr(value)
            if not isinstance(value, (list, dict, tuple, set)) or _small(value)
            else f"a {type(value).__name__} of {len(value)} items"
        )
    except RecursionError:
        text = f"a nested {type(value).__name__}"
    return text if len(text) <= limit else text[: limit - 12] + f"... ({len(text)} chars)"


def first_line(message: object) -> str:
    """The first non-blank line of ``message`` (an exception's text, say), stripped; '' when it has none."""
    return next((line.strip() for line in str(message).splitlines() if line.strip()), "")


def cut(text: object, limit: int = SHOWN) -> str:
    """``text`` (as a str) as is when short, else its start and its length."""
    text = str(text)
    return text if len(text) <= limit else text[: limit - 12] + f"... ({len(text)} chars)"


def _small(value: Any, budget: int = 50) -> bool:
    """Whether a container has few items all the way down (so that its repr is cheap)."""
    stack, seen = [value], 0
    while stack:
        item = stack.pop()
        if isinstance(item, (list, tuple, set)):
            stack.extend(item)
            seen += len(item)
        elif isinstance(item, dict):
            stack.extend(item.values())
            seen += len(item)
        if seen > budget:
            return False
    return True


_CREDENTIAL = re.compile(r"(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*://)(?P<user>[^:/@\s]*):(?P<secret>[^@/\s]+)@")
_SECRET_PARAM = re.compile(r"(?i)\b(password|passwd|pwd|token|secret|api_key)=([^&\s]+)")


def redact(text: str) -> str:
    """``text`` with the passwords of its URLs (``postgresql://user:PASSWORD@host/db``) and ``password=...``
    parameters replaced by ``***``: a message, a printed address or a logged tag never shows a credential."""
    text = _CREDENTIAL.sub(lambda m: f"{m['scheme']}{m['user']}:***@", str(text))
    return _SECRET_PARAM.sub(lambda m: f"{m[1]}=***", text)


class FwError(Exception):
    """Base class of every error a user can cause and fix. Its message never shows a credential (:func:`redact`)."""

    def __str__(self) -> str:
        return redact(super().__str__())


class ArgumentError(FwError, TypeError):
    """A Python caller passed an argument of the wrong type (``fw.run(123)``): says what to pass."""


class StudyError(FwError):
    """A study file is wrong: names the file, the field path, the bad value and what is allowed."""

    def __init__(
        self,
        file: str | Path | None,
        path: str,
        problem: str,
        value: Any = None,
        allowed: str | Iterable[str] | None = None,
    ):
        self.file, self.path, self.problem, self.value, self.allowed = file, path, problem, value, allowed
        self.parts: list[StudyError] = [self]  # an error of several problems (one line each) lists them here
        parts = [f"{file}: " if file else "", f"{path}: " if path else "", problem]
        if value is not None:
            parts.append(f" (got {shown(value)})")
        if allowed:
            if not isinstance(allowed, str):
                allowed = ", ".join(str(a) for a in allowed)
            parts.append(f"; allowed: {allowed}")
        super().__init__("".join(parts))


class RegistryError(FwError):
    """An unknown, duplicate or unloadable component."""


class CompositionError(FwError):
    """Components that cannot work together in one study."""


class ComponentError(FwError):
    """A component gave, at run time, what the contract does not allow (NaN features, a sequence without one time
    per row, probabilities of the wrong shape): names the component, the stream and the episode."""


class DataError(FwError):
    """A data set or episode that cannot be read or is invalid."""

    def __init__(self, message: str, problems: list[tuple[str, str]] | None = None):
        self.problems = problems or []
        if self.problems:
            message += "\n" + "\n".join(f"  {ep}: {why}" for ep, why in self.problems)
        super().__init__(message)
