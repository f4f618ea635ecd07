"""``compiled``: numba's ``njit(cache=True, nogil=True)``, with in-memory compilation where no
cache directory is writable.

numba caches compiled loops next to their module (``__pycache__``) or in the user's cache
directory; where neither is writable (a read-only install and home), ``cache=True`` raises when
the function is decorated, i.e. on import. twin's loops then compile in memory in each process
instead (a fraction of a second each, on first use).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba import njit


def compiled(fn: Callable[..., Any]) -> Any:
    """Decorate ``fn`` as a GIL-free numba function, cached on disk where possible."""
    try:
        return njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return njit(cache=False, nogil=True)(fn)
