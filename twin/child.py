"""Child Python processes that import this very twin.

``python -c`` and ``python -m`` put the working directory first on ``sys.path``, so a child
started from a checkout of another version (a repository's root, say) would import *that*
``twin`` and train or evaluate with its code and bundled scenarios. Children therefore start with
``-P`` (no such entry, Python 3.11+) and with the folder holding this package first on
``PYTHONPATH``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path

ROOT = str(Path(__file__).resolve().parent.parent)
"""The folder that holds this ``twin`` package."""


def python(*args: str) -> list[str]:
    """The command line of a child interpreter: ``python -P ARGS``."""
    return [sys.executable, "-P", *args]


def env(base: Mapping[str, str] | None = None, **extra: str) -> dict[str, str]:
    """``base`` (default: this process's environment) plus ``extra``, with :data:`ROOT` first on
    ``PYTHONPATH``."""
    out = {**(os.environ if base is None else base), **extra}
    out["PYTHONPATH"] = os.pathsep.join([ROOT, *(p for p in out.get("PYTHONPATH", "").split(os.pathsep) if p)])
    return out
