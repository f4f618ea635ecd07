"""Writing a file whole or not at all, and a full disk said in one line.

:func:`write_atomic` writes into a temporary file beside the target (a dot name of this process)
and renames it into place only once it is complete and on disk; whatever happens on the way (a
full disk, an error, Ctrl-C) the temporary file is removed and the previous file stays as it was.
A full disk (ENOSPC, or a used-up quota) becomes :func:`full_disk`'s line: the path, about how
much it needs and how much is free.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from twin.errors import TwinError

FULL = (errno.ENOSPC, errno.EDQUOT)


def is_full(e: BaseException) -> bool:
    """Whether ``e`` says the disk (or the quota) is full."""
    return isinstance(e, OSError) and e.errno in FULL


def _mb(n: float) -> str:
    return f"{n / 2**20:.1f} MB" if n >= 2**20 else f"{max(n, 1) / 1024:.0f} kB"


def full_disk(path: str | Path, need_bytes: int, *, more: bool = False) -> TwinError:
    """The one line for a write of about (``more``: more than) ``need_bytes`` to ``path`` that found
    the disk full."""
    path = Path(path)
    where = path if path.is_dir() else path.parent
    try:
        free = shutil.disk_usage(where).free
    except OSError:
        free = 0
    need = f"more than {_mb(need_bytes)}" if more else f"about {_mb(need_bytes)}"
    return TwinError(f"{path}: the disk is full (it needs {need}, {_mb(free)} free); free some space or choose "
                     "another place")


def nearly_full(path: Path, margin: int = 1 << 20) -> bool:
    """Whether the file system of ``path`` has less than ``margin`` bytes free."""
    try:
        return shutil.disk_usage(path).free < margin
    except OSError:
        return False


def temporary(path: Path) -> Path:
    """Where :func:`write_atomic` writes ``path`` before renaming it."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_atomic(path: str | Path, write: Callable[[BinaryIO], None], *, size_hint: int = 0) -> Path:
    """Write ``path`` through ``write(file)``: completely, or not at all (module doc). ``size_hint``
    (bytes) is what a full disk's message names as needed when it is more than was written."""
    path = Path(path)
    tmp = temporary(path)
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        written = 0
        with contextlib.suppress(OSError):
            written = tmp.stat().st_size
            tmp.unlink()
        if is_full(e):
            raise full_disk(path, max(size_hint, written + 1)) from None
        raise
    return path


def write_bytes(path: str | Path, data: bytes) -> Path:
    """:func:`write_atomic` of bytes known beforehand."""
    return write_atomic(path, lambda f: f.write(data), size_hint=len(data))


def append_whole(path: str | Path, data: bytes | Callable[[int], bytes], *, create: bool = False) -> None:
    """Append ``data`` to ``path`` in one write, on disk (fsync) before returning, or not at all:
    on any error (a full disk: :func:`full_disk`'s line) the file is cut back to its size before,
    so no torn tail is left. ``data`` may be a function of that size (a separator, say)."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | (os.O_CREAT if create else 0), 0o644)
    try:
        size = os.fstat(fd).st_size
        blob = data(size) if callable(data) else data
        try:
            if os.write(fd, blob) != len(blob):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            os.fsync(fd)
        except OSError as e:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, size)
            if is_full(e):
                raise full_disk(path, len(blob)) from None
            raise
    finally:
        os.close(fd)


def copy_atomic(src: str | Path, dst: str | Path) -> Path:
    """Copy ``src`` to ``dst`` through :func:`write_atomic`."""
    src = Path(src)

    def copy(f: BinaryIO) -> None:
        with open(src, "rb") as g:
            shutil.copyfileobj(g, f, 1 << 20)

    return write_atomic(dst, copy, size_hint=src.stat().st_size)


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Remove the ``.NAME.PID.tmp`` files of :func:`write_atomic` in ``folder`` whose process is gone."""
    gone = []
    for p in folder.glob(".*.tmp"):
        pid = p.name[: -len(".tmp")].rpartition(".")[2]
        if pid.isdigit() and not alive(int(pid)) and p.is_file():
            p.unlink(missing_ok=True)
            gone.append(p)
    return gone


def temp_dir(prefix: str) -> tempfile.TemporaryDirectory:
    """A ``tempfile.TemporaryDirectory`` named ``PREFIX-PID-...``, after removing the ones of that
    prefix whose process is gone (a SIGKILL leaves them in the system's temporary folder)."""
    for p in Path(tempfile.gettempdir()).glob(f"{prefix}-*-*"):
        pid = p.name[len(prefix) + 1:].partition("-")[0]
        if pid.isdigit() and not alive(int(pid)) and p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
    return tempfile.TemporaryDirectory(prefix=f"{prefix}-{os.getpid()}-")


def alive(pid: int) -> bool:
    """Whether a process ``pid`` exists."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def folder_bytes(folder: Path) -> int:
    """The bytes of the files under ``folder`` (what a failed write into it had written)."""
    total = 0
    for p in folder.rglob("*"):
        with contextlib.suppress(OSError):
            if p.is_file():
                total += p.stat().st_size
    return total
