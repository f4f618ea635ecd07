"""The replay buffer's journal: each checkpoint appends what is new, a restore puts every
transition back in the slot it had (also after the ring wrapped), a torn tail is cut off, the file
stays under twice the capacity, and damage is said in one line."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from twin.errors import TwinError
from twin.planning.buffer import FIELDS, OPTIONAL, ReplayBuffer
from twin.planning.journal import HEADER, Journal


def fill(buf: ReplayBuffer, n: int, start: int) -> None:
    """``n`` transitions whose every number is the transition's own number (from ``start``)."""
    for g in range(start, start + n):
        buf.add(**{k: np.full(buf.data[k].shape[1:], float(g)) for k in FIELDS if k not in OPTIONAL})


def same(a: ReplayBuffer, b: ReplayBuffer) -> bool:
    return (a.size, a.pos, a.added) == (b.size, b.pos, b.added) and all(
        np.array_equal(a.data[k][:a.size], b.data[k][:b.size]) for k in FIELDS)


def test_appends_restore_the_ring_slot_for_slot(tmp_path: Path) -> None:
    buf, j = ReplayBuffer(7, 2, 3, 4), Journal(tmp_path / "b.journal")
    fill(buf, 3, 0)
    assert j.append(buf) == 3
    fill(buf, 6, 3)  # 9 taken: the ring wrapped
    assert j.append(buf) == 9
    size = (tmp_path / "b.journal").stat().st_size
    assert size == HEADER + 9 * j.record_bytes(buf)  # appended, not rewritten
    back = ReplayBuffer(7, 2, 3, 4)
    assert Journal(tmp_path / "b.journal").restore(back, 9, tmp_path / "ckpt")
    assert same(buf, back)
    assert back.data["obs"][1, 0, 0] == 8.0  # transition 8 in slot 1, where the run had it


def test_a_restore_to_an_earlier_count_cuts_the_tail(tmp_path: Path) -> None:
    buf, j = ReplayBuffer(5, 1, 2, 2), Journal(tmp_path / "b.journal")
    fill(buf, 4, 0)
    j.append(buf)
    then = ReplayBuffer(5, 1, 2, 2)
    fill(then, 4, 0)
    fill(buf, 3, 4)
    j.append(buf)
    with open(tmp_path / "b.journal", "ab") as f:
        f.write(b"\1" * 17)  # a record torn by a kill
    back, j2 = ReplayBuffer(5, 1, 2, 2), Journal(tmp_path / "b.journal")
    assert j2.restore(back, 4, tmp_path / "ckpt")
    assert same(then, back)
    assert (tmp_path / "b.journal").stat().st_size == HEADER + 4 * j2.record_bytes(back)
    fill(back, 3, 4)  # the run goes on from there, and its journal with it
    assert j2.append(back) == 7
    again = ReplayBuffer(5, 1, 2, 2)
    assert Journal(tmp_path / "b.journal").restore(again, 7, tmp_path / "ckpt")
    assert same(buf, again)


def test_the_file_stays_under_twice_the_capacity(tmp_path: Path, caplog) -> None:
    buf, j = ReplayBuffer(4, 1, 2, 2), Journal(tmp_path / "b.journal")
    rb = j.record_bytes(buf)
    old = 0
    for step in range(12):
        fill(buf, 3, buf.added)
        j.append(buf)
        held = ((tmp_path / "b.journal").stat().st_size - HEADER) // rb
        assert held <= 2 * 4 + 3 and j.first + held == buf.added
        if step == 1:
            old = buf.added  # 6: a checkpoint before the rewrites
    back = ReplayBuffer(4, 1, 2, 2)
    assert Journal(tmp_path / "b.journal").restore(back, buf.added, tmp_path / "ckpt")
    assert same(buf, back)
    with caplog.at_level(logging.WARNING):
        assert not Journal(tmp_path / "b.journal").restore(ReplayBuffer(4, 1, 2, 2), old, tmp_path / "ckpt")
    assert "no longer holds its first transitions" in caplog.text


def test_a_gap_in_the_ring_rewrites_rather_than_skipping(tmp_path: Path) -> None:
    buf, j = ReplayBuffer(4, 1, 2, 2), Journal(tmp_path / "b.journal")
    fill(buf, 2, 0)
    j.append(buf)
    fill(buf, 9, 2)  # more than the ring holds since the last append
    j.append(buf)
    assert j.first == 7
    back = ReplayBuffer(4, 1, 2, 2)
    assert Journal(tmp_path / "b.journal").restore(back, 11, tmp_path / "ckpt")
    assert same(buf, back)


def test_damage_is_one_line(tmp_path: Path, caplog) -> None:
    path = tmp_path / "b.journal"
    buf, j = ReplayBuffer(4, 1, 2, 2), Journal(path)
    fill(buf, 3, 0)
    j.append(buf)
    with pytest.raises(TwinError, match=r"short of the 5 .*delete it to resume with an empty buffer"):
        Journal(path).restore(ReplayBuffer(4, 1, 2, 2), 5, tmp_path / "ckpt")
    with pytest.raises(TwinError, match="another layout.*another run"):
        Journal(path).restore(ReplayBuffer(4, 1, 3, 2), 3, tmp_path / "ckpt")
    path.write_bytes(b"garbage" * 10)
    with pytest.raises(TwinError, match="not a replay buffer journal"):
        Journal(path).restore(ReplayBuffer(4, 1, 2, 2), 3, tmp_path / "ckpt")
    path.unlink()
    with caplog.at_level(logging.WARNING):
        assert not Journal(path).restore(ReplayBuffer(4, 1, 2, 2), 3, tmp_path / "ckpt")
    assert "missing" in caplog.text
