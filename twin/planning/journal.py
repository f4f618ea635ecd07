"""The replay buffer on disk: an append-only journal of the transitions it took.

``checkpoints/buffer.journal`` holds transitions oldest first as fixed-size records (every field
of :data:`twin.planning.buffer.FIELDS` as float32, in that order) after a header that names the
layout and the number of the file's first record. Transitions are numbered from 0 in the order
the buffer took them (``ReplayBuffer.added``); transition ``g`` lives in ring slot
``g % capacity``. A checkpoint names how many the buffer had taken; restoring reads the last
``capacity`` of them back into their slots, so that a resumed run draws the very minibatches the
uninterrupted one draws, also after the ring has wrapped.

A checkpoint appends only what came since the previous one (25 transitions, about 80 kB, for an
episode on manhattan, where the whole buffer is hundreds of MB), which is what lets a run write
one after every episode. A kill in the middle of an append leaves a tail past what the latest
checkpoint names; restoring cuts it off. Once the file holds more than twice the capacity it is
rewritten from the ring (temporary file, rename), so it stays under ``2 x capacity`` records; a
checkpoint older than the rewrite then finds its first records gone and resumes with an empty
buffer (said in a warning), as one whose buffer file is missing always has.

A teacher's demonstrations (:class:`twin.planning.buffer.Replay`) have a journal of their own,
``checkpoints/demos.journal``, in the same format; they never wrap, so it is never rewritten.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import struct
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from twin.atomic import append_whole, write_atomic
from twin.errors import TwinError

if TYPE_CHECKING:
    from twin.planning.buffer import ReplayBuffer

log = logging.getLogger(__name__)

NAME = "buffer.journal"
DEMOS = "demos.journal"
"""The journal of a teacher's demonstrations (:class:`twin.planning.buffer.Replay`), beside the ring's."""
MAGIC = b"TWINJRNL"
HEADER = 4096
"""Bytes before the first record: magic, a little-endian u32 length, then the layout as JSON."""


def _layout(buffer: ReplayBuffer) -> list[list]:
    return [[k, list(v.shape[1:])] for k, v in buffer.data.items()]


def _header(buffer: ReplayBuffer, first: int) -> bytes:
    meta = json.dumps({"version": 1, "fields": _layout(buffer), "first": int(first)}).encode()
    head = MAGIC + struct.pack("<I", len(meta)) + meta
    return head + b"\0" * (HEADER - len(head))


def _records(buffer: ReplayBuffer, start: int, stop: int) -> bytes:
    """Transitions ``start`` to ``stop`` (global numbers, all still in the ring) as journal records."""
    slots = np.arange(start, stop) % buffer.capacity
    parts = [v[slots].reshape(len(slots), int(np.prod(v.shape[1:], dtype=np.int64))) for v in buffer.data.values()]
    return np.ascontiguousarray(np.concatenate(parts, axis=1), dtype=np.float32).tobytes()


class Journal:
    """The journal file of one run's replay buffer (module doc)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.first = 0  # the number of the file's first record
        self.count: int | None = None  # the number one past its last trusted record; None: unknown

    def record_bytes(self, buffer: ReplayBuffer) -> int:
        return 4 * sum(int(np.prod(v.shape[1:], dtype=np.int64)) for v in buffer.data.values())

    # ------------------------------------------------------------------ writing
    def append(self, buffer: ReplayBuffer) -> int:
        """Put every transition the buffer took since the last call on disk; the number taken."""
        added = buffer.added
        if self.count is None or added - self.count > buffer.size or added < self.count \
                or added - self.first > 2 * buffer.capacity:
            self._rewrite(buffer)
            return added
        if added == self.count:
            return added
        append_whole(self.path, _records(buffer, self.count, added))  # a failed append leaves no torn record
        self.count = added
        return added

    def _rewrite(self, buffer: ReplayBuffer) -> None:
        """The file anew, holding what the ring holds."""
        first = buffer.added - buffer.size
        data = _records(buffer, first, buffer.added)

        def write(f) -> None:
            f.write(_header(buffer, first))
            f.write(data)

        write_atomic(self.path, write, size_hint=HEADER + len(data))
        self.first, self.count = first, buffer.added

    # ------------------------------------------------------------------ reading
    def restore(self, buffer: ReplayBuffer, count: int, checkpoint: Path) -> bool:
        """Refill ``buffer`` as it was when it had taken ``count`` transitions, and cut the file
        after them. False (and a warning) when the journal no longer holds them all; TwinError
        when it is damaged."""
        if not self.path.is_file():
            log.warning("%s: its replay buffer (%s) is missing; resuming with an empty buffer", checkpoint, self.path)
            return False
        fix = "delete it to resume with an empty buffer"
        rb = self.record_bytes(buffer)
        with open(self.path, "r+b") as f:
            head = f.read(HEADER)
            meta = None
            if len(head) == HEADER and head[:8] == MAGIC:
                (n,) = struct.unpack("<I", head[8:12])
                with contextlib.suppress(ValueError):
                    meta = json.loads(head[12:12 + n]) if 12 + n <= HEADER else None
            if not isinstance(meta, dict) or not isinstance(meta.get("first"), int) or meta["first"] < 0:
                raise TwinError(f"{self.path}: not a replay buffer journal (damaged header); {fix}")
            if meta.get("fields") != _layout(buffer):
                raise TwinError(f"{self.path}: its transitions have another layout than this run's; it belongs to "
                                f"another run; {fix}")
            first = meta["first"]
            held = (os.fstat(f.fileno()).st_size - HEADER) // rb
            start = max(count - buffer.capacity, 0)
            if count > first + held:
                raise TwinError(f"{self.path}: holds transitions {first}-{first + held}, short of the {count} that "
                                f"{checkpoint.name} names (damaged); {fix}")
            if start < first:
                log.warning("%s: the replay buffer journal no longer holds its first transitions (it starts at %d, "
                            "the checkpoint needs %d); resuming with an empty buffer", checkpoint, first, start)
                return False
            f.seek(HEADER + (start - first) * rb)
            raw = np.frombuffer(f.read((count - start) * rb), dtype=np.float32).reshape(count - start, rb // 4)
            f.truncate(HEADER + (count - first) * rb)
        slots = np.arange(start, count) % buffer.capacity
        col = 0
        for v in buffer.data.values():
            width = int(np.prod(v.shape[1:], dtype=np.int64))
            v[slots] = raw[:, col:col + width].reshape(len(slots), *v.shape[1:])
            col += width
        buffer.added, buffer.size, buffer.pos = count, count - start, count % buffer.capacity
        self.first, self.count = first, count
        return True
