"""Argument types with ranges, and output-path checks, shared by the command modules.

A type here is an argparse ``type=``: a bad value ends in ``argument --x: <why>; <fix>`` through
the parser (one line, exit 2) before anything is loaded, built or written.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
from collections.abc import Callable
from pathlib import Path

from twin.config import SEED_MAX
from twin.errors import TwinError, clipped, shown


def int_range(lo: int | None = None, hi: int | None = None, what: str = "an integer") -> Callable[[str], int]:
    """An argparse type: a whole number in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            value = int(text.strip(), 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{shown(text)} is not a whole number; give {what}{_span(lo, hi)}") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{clipped(text)} is out of range; give {what}{_span(lo, hi)}")
        return value

    return parse


def float_range(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                what: str = "a number") -> Callable[[str], float]:
    """An argparse type: a finite number in [lo, hi] ((lo, hi] with ``lo_open``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        bad = (not math.isfinite(value) or (lo is not None and (value < lo or (lo_open and value == lo)))
               or (hi is not None and value > hi))
        if bad:
            raise argparse.ArgumentTypeError(f"{shown(text)} is not allowed; give {what}{_span(lo, hi, lo_open)}")
        return value

    return parse


def _span(lo: float | None, hi: float | None, lo_open: bool = False) -> str:
    if lo is not None and hi is not None:
        return f" from {lo} to {hi}" if not lo_open else f" above {lo} and at most {hi}"
    if lo is not None:
        return f" {'above' if lo_open else 'of at least'} {lo}"
    if hi is not None:
        return f" of at most {hi}"
    return ""


def field_range(cls: type, name: str, what: str) -> Callable[[str], int | float]:
    """An argparse type with the range of config field ``cls.name`` (its ``lo``/``hi`` metadata)."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    m = f.metadata
    if isinstance(f.default, int) and not isinstance(f.default, bool):
        return int_range(m.get("lo"), m.get("hi"), what)
    return float_range(m.get("lo"), m.get("hi"), lo_open=bool(m.get("lo_open")), what=what)


POSITIVE = int_range(1, None, "a positive whole number")
NONNEGATIVE = int_range(0, None, "a whole number")
SEED = int_range(0, SEED_MAX, "a seed")
STEPS = int_range(1, 1_000_000, "a positive number of steps")
THREADS = int_range(1, 1024, "a number of threads")
PORT = int_range(1, 65535, "a TCP port")


# ---------------------------------------------------------------------- outputs
def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p.parent != p:
        p = p.parent
    return p


def _probe(folder: Path, flag: str, shown: Path) -> None:
    """Create and remove a file in ``folder``: the one test that also catches read-only mounts,
    immutable folders and kernel pseudo-filesystems."""
    probe = folder / f".twin-probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        try:
            os.write(fd, b"x")
        finally:
            os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise TwinError(f"{flag} {shown}: cannot write in {folder} ({e.strerror}); choose a writable place") from None


def check_out_dir(path: str | Path, flag: str = "--out") -> Path:
    """An output folder: an existing folder or one that can be created, writable. Creates nothing."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise TwinError(f"{flag} {p}: is a file, not a folder; choose a folder")
    base = _nearest_existing(p)
    if not base.is_dir():
        raise TwinError(f"{flag} {p}: {base} is a file, not a folder; choose another {flag}")
    _probe(base, flag, p)
    return p.absolute()


def check_out_file(path: str | Path, flag: str = "--out") -> Path:
    """An output file: not a folder, in an existing writable folder. Creates nothing."""
    p = Path(path)
    if p.is_dir():
        raise TwinError(f"{flag} {p}: is a folder; give a file name, e.g. {flag} {p / 'out'}")
    if not p.parent.exists():
        raise TwinError(f"{flag} {p}: folder {p.parent} does not exist; create it or pick another {flag}")
    if not p.parent.is_dir():
        raise TwinError(f"{flag} {p}: {p.parent} is not a folder; pick another {flag}")
    if p.exists() and not p.is_file():
        raise TwinError(f"{flag} {p}: exists and is not a regular file; pick another {flag}")
    _probe(p.parent, flag, p)
    return p.absolute()
