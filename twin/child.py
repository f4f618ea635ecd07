"""Child processes: interpreters that import this very twin, and every child's tie to its parent.

``python -c`` and ``python -m`` put the working directory first on ``sys.path``, so a child
started from a checkout of another version (a repository's root, say) would import *that*
``twin`` and train or evaluate with its code and bundled scenarios. Children therefore start with
``-P`` (no such entry, Python 3.11+) and with the folder holding this package first on
``PYTHONPATH``.

Every child twin starts (SUMO's binaries and tools, child interpreters, the rerun CLI) gets
:func:`die_with_parent` as its ``preexec_fn``: Linux's ``PR_SET_PDEATHSIG`` sends it SIGKILL when
the thread that started it ends, however that ends (SIGKILL included), so nothing keeps running
or keeps its memory after twin is gone. A child that input can make grow (SUMO's tools) is also
bounded in memory: ``RLIMIT_AS`` at :func:`memory_limit` bytes, so that it fails, and twin says
so in one line, instead of taking the machine. The setting is not inherited by a grandchild;
SUMO's Python tools therefore run through :data:`TOOL_RUNNER`, which passes it on to what they
start themselves (randomTrips.py runs duarouter).
"""

from __future__ import annotations

import ctypes
import os
import resource
import signal
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

ROOT = str(Path(__file__).resolve().parent.parent)
"""The folder that holds this ``twin`` package."""

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def python(*args: str) -> list[str]:
    """The command line of a child interpreter: ``python -P ARGS``."""
    return [sys.executable, "-P", *args]


def env(base: Mapping[str, str] | None = None, **extra: str) -> dict[str, str]:
    """``base`` (default: this process's environment) plus ``extra``, with :data:`ROOT` first on
    ``PYTHONPATH``."""
    out = {**(os.environ if base is None else base), **extra}
    out["PYTHONPATH"] = os.pathsep.join([ROOT, *(p for p in out.get("PYTHONPATH", "").split(os.pathsep) if p)])
    return out


def memory_limit() -> int:
    """The address space a SUMO tool may take [bytes]: half of this machine's memory, at least 2 GiB.
    The scenario bounds (twin.config's MAX_* ) keep a tool's real need far below it."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError):
        total = 8 * 1024**3
    return max(2 * 1024**3, total // 2)


def _prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


def die_with_parent(memory_bytes: int | None = None) -> Callable[[], None]:
    """A ``preexec_fn``: the child gets SIGKILL when its parent (thread) ends, and at most
    ``memory_bytes`` of address space when given. Resolved here, in the parent; the returned
    function only makes two system calls in the forked child."""
    parent = os.getpid()
    prctl = _prctl()

    def setup() -> None:
        if prctl is not None:
            prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
            if os.getppid() != parent:  # the parent died before the call above took effect
                os._exit(137)
        if memory_bytes:
            resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))

    return setup


def reap(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Wait up to ``timeout_s`` for a child asked to stop, then kill it and wait."""
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


TOOL_RUNNER = """\
import ctypes, os, runpy, signal, subprocess, sys
_prctl = ctypes.CDLL(None, use_errno=True).prctl
_Popen = subprocess.Popen
class _Tied(_Popen):
    def __init__(self, *args, **kwargs):
        parent, inner = os.getpid(), kwargs.get("preexec_fn")
        def setup():
            _prctl(1, int(signal.SIGKILL), 0, 0, 0)
            if os.getppid() != parent:
                os._exit(137)
            if inner is not None:
                inner()
        kwargs["preexec_fn"] = setup
        super().__init__(*args, **kwargs)
subprocess.Popen = _Tied
script = sys.argv[1]
sys.argv = sys.argv[1:]
sys.path.insert(0, os.path.dirname(os.path.abspath(script)))
runpy.run_path(script, run_name="__main__")
"""
"""``python -c TOOL_RUNNER script.py ARGS``: runs a SUMO Python tool as ``python script.py ARGS``
would, with every process it starts tied to it by ``PR_SET_PDEATHSIG`` as well."""
