"""The one exception type that reaches users, and how a message quotes what the user gave."""

from __future__ import annotations

from typing import Any

QUOTE_CHARS = 80
"""The most characters of one piece of user input that a message quotes (more ends in '...')."""


class TwinError(Exception):
    """A user-facing problem: bad input, a missing file, a failing tool.

    The message is one line that names the problem and the fix. The CLI prints it as
    ``twin: error: <message>`` and exits with status 2; library callers can catch it.
    """


def shown(value: Any, limit: int = QUOTE_CHARS) -> str:
    """``repr(value)`` cut to about ``limit`` characters: what a message quotes of user input."""
    text = repr(value) if not isinstance(value, str) else repr(value[: limit + 1])
    return text if len(text) <= limit else text[: limit - 3] + "..."


def clipped(text: str, limit: int = QUOTE_CHARS) -> str:
    """``text`` itself, cut to ``limit`` characters with '...' when longer."""
    return text if len(text) <= limit else text[: limit - 3] + "..."
