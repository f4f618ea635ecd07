"""A full disk under every writer: a small tmpfs with a filler file leaving a given number of bytes
free. Each write that does not fit ends in one line naming the path and the space it needs, leaves
no temporary file, and leaves the previous file as it was; freed again, the work goes on."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz.helpers import cli, refused, snapshot, tiny_world
from twin.atomic import write_bytes
from twin.errors import TwinError
from twin.planning.rundir import RunDir
from twin.scenario import Scenario

torch.set_num_threads(1)
DISK_BYTES = 16 * 2**20


class Disk:
    """A mounted tmpfs; :meth:`leave` fills it up to ``free`` bytes (to the page)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.filler = root / "filler"

    def free(self) -> int:
        return shutil.disk_usage(self.root).free

    def leave(self, free: int) -> None:
        self.filler.unlink(missing_ok=True)
        with open(self.filler, "wb") as f:
            f.write(b"\0" * max(0, self.free() - free - 4096))
        while self.free() > free + 4096:  # (whatever the first write's own blocks took)
            with open(self.filler, "ab") as f:
                f.write(b"\0" * 4096)

    def files(self) -> list[str]:
        return sorted(str(p.relative_to(self.root)) for p in self.root.rglob("*") if p != self.filler)


@pytest.fixture()
def disk(tmp_path: Path):  # noqa: ANN201 - a generator fixture
    root = tmp_path / "disk"
    root.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root (CAP_SYS_ADMIN); the full-disk cases need one")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={DISK_BYTES}", "tmpfs", str(root)], capture_output=True,
                       text=True, check=False)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()[:120]}); the full-disk cases need one")
    try:
        yield Disk(root)
    finally:
        subprocess.run(["umount", "-l", str(root)], check=False)


def no_temporaries(root: Path) -> None:
    stray = [str(p) for p in root.rglob("*") if ".tmp" in p.name]
    assert stray == [], stray


@settings(max_examples=20, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(size=st.integers(0, 400_000), free=st.integers(0, 300_000))
def test_an_atomic_write_is_whole_or_absent(disk: Disk, size: int, free: int) -> None:
    target = disk.root / "data.bin"
    write_bytes(target, b"previous")
    disk.leave(free)
    data = bytes(range(256)) * (size // 256) + b"x" * (size % 256)
    try:
        write_bytes(target, data)
    except TwinError as e:
        msg = str(e)
        assert msg.startswith(f"{target}: the disk is full") and "needs about" in msg and "; " in msg, msg
        assert target.read_bytes() == b"previous"
    else:
        assert target.read_bytes() == data
    no_temporaries(disk.root)
    disk.filler.unlink()


@pytest.fixture(scope="module")
def world(tiny_scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return tiny_world(tiny_scenario, tmp_path_factory, "fuzz-disk", episodes=4)


@pytest.mark.parametrize("free", [0, 8 * 1024, 14 * 1024, 20 * 1024, 40 * 1024, 160 * 1024])
def test_training_on_a_full_disk(world: dict[str, Path], disk: Disk, capsys: pytest.CaptureFixture, free: int) -> None:
    run = disk.root / "run"
    shutil.copytree(world["run"], run)
    before = snapshot(run)
    disk.leave(free)
    argv = ["train", world["toml"], "--algo", "maddpg", "--episodes", "12", "--seed", "0", "--out", run, "--resume",
            "--cache-dir", world["cache"]]
    rc, _, err = cli(capsys, *argv)
    msg = refused(rc, err, str(run), "the disk is full", "needs")  # (12 episodes never fit in 160 kB)
    no_temporaries(run)
    rd = RunDir(run)
    latest = rd.latest()
    for path, content in before.items():  # what was there is intact, unless a later checkpoint replaced it
        if content is not None and path.endswith("buffer.journal"):  # append-only: what was there is its head
            assert Path(path).read_bytes()[:len(content)] == content, (path, msg)
        elif content is not None and Path(path).exists() and not path.endswith(("metrics.jsonl", "run.json")):
            assert Path(path).read_bytes() == content, (path, msg)
    eps = [r["episode"] for r in rd.read_metrics()]
    assert rd.torn_lines == [] and eps == list(range(1, len(eps) + 1))  # no torn line
    disk.filler.unlink()  # space again: the run goes on from its last checkpoint
    rc, _, err = cli(capsys, *argv)
    assert rc == 0, err
    assert [r["episode"] for r in rd.read_metrics()] == list(range(1, 13)) and latest[0] >= 4
    no_temporaries(run)


def test_recording_on_a_full_disk(world: dict[str, Path], disk: Disk, capsys: pytest.CaptureFixture) -> None:
    out = disk.root / "x.rrd"
    out.write_bytes(b"an older recording")
    disk.leave(16 * 1024)
    rc, _, err = cli(capsys, "record", world["toml"], "--steps", "3", "--out", out, "--cache-dir", world["cache"])
    refused(rc, err, str(out), "the disk is full", "needs about")
    assert out.read_bytes() == b"an older recording"
    assert disk.files() == ["x.rrd"]
    disk.filler.unlink()
    rc, _, err = cli(capsys, "record", world["toml"], "--steps", "3", "--out", out, "--cache-dir", world["cache"])
    assert rc == 0, err


def test_building_on_a_full_disk(world: dict[str, Path], disk: Disk, capsys: pytest.CaptureFixture) -> None:
    cache = disk.root / "cache"
    disk.leave(64 * 1024)
    rc, _, err = cli(capsys, "build", world["toml"], "--cache-dir", cache)
    refused(rc, err, str(cache), "the disk is full")
    assert list(cache.iterdir()) == []  # no half bundle, no .tmp-* folder


def test_a_metrics_line_that_does_not_fit_is_not_torn(disk: Disk) -> None:
    rd = RunDir(disk.root / "run")
    rd.root.mkdir()
    rd.append_metrics({"episode": 1, "reward": 0.5})
    before = rd.metrics.read_bytes()
    disk.leave(0)
    big = {"episode": 2, "pad": "x" * 50_000}
    with pytest.raises(TwinError, match=r"metrics.jsonl: the disk is full \(it needs about 49 kB"):
        rd.append_metrics(big)
    assert rd.metrics.read_bytes() == before
    disk.filler.unlink()
    rd.append_metrics(big)
    assert [r["episode"] for r in rd.read_metrics()] == [1, 2]
