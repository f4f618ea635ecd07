"""SIGKILL, which gives twin no way out: a build, a training run and an import, each killed at three
moments by real ``kill -9``. Afterwards no process twin started is left running (SUMO's tools, their
own children, the update process), and the next run neither stumbles over nor keeps what the
killed one left (``.tmp-*`` build folders, temporary files, the run lock)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.city.test_osm import small_city
from tests.fuzz.helpers import SMALL, tiny_world, write_toml
from twin.cli import main
from twin.planning.rundir import RunDir
from twin.scenario import Scenario

POLL_S = 0.01
GRACE_S = 2.0  # how long the processes of a killed twin may take to end [s]


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process, None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rfind(")") + 2:].split()
    return fields[0], int(fields[1])


def descendants(pid: int) -> dict[int, str]:
    """Every live process below ``pid``: pid -> command line."""
    parent_of = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and (st := _stat(int(d.name))) is not None and st[0] != "Z":
            parent_of[int(d.name)] = st[1]
    out, todo = {}, [pid]
    while todo:
        p = todo.pop()
        for child, parent in parent_of.items():
            if parent == p and child not in out:
                try:
                    out[child] = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                except OSError:
                    continue
                todo.append(child)
    return out


def running(pids: set[int]) -> set[int]:
    """Those of ``pids`` still running (a zombie has ended: nothing reaps an orphan here)."""
    return {p for p in pids if (st := _stat(p)) is not None and st[0] != "Z"}


def kill_when(argv: list[str], moment: Callable[[subprocess.Popen], bool], *, env: dict | None = None,
              cwd: Path | None = None, timeout: float = 300.0) -> dict[int, str]:
    """Start ``twin ARGV``; SIGKILL it as soon as ``moment(proc)`` holds. Returns the processes it had
    started by then, after checking that every one of them has ended within a few seconds."""
    p = subprocess.Popen([sys.executable, "-m", "twin.cli", *map(str, argv)], stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, env={**os.environ, **(env or {})}, cwd=cwd)
    t0 = time.monotonic()
    try:
        while not moment(p):
            if p.poll() is not None:
                raise AssertionError(f"exited ({p.returncode}) before the moment: {p.stderr.read().decode()[-800:]}")
            if time.monotonic() - t0 > timeout:
                raise AssertionError("the moment never came")
            time.sleep(POLL_S)
        kids = descendants(p.pid)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p.stderr.close()
    t1 = time.monotonic()  # PR_SET_PDEATHSIG acts at once; a child without it lives on (until it writes
    while running(set(kids)) and time.monotonic() - t1 < GRACE_S:  # to the dead parent's pipe, or ends)
        time.sleep(0.02)
    left = {pid: kids[pid] for pid in running(set(kids))}
    for pid in left:  # (do not leave them to the rest of the suite)
        os.kill(pid, signal.SIGKILL)
    assert not left, f"still running after SIGKILL of twin: {left}"
    return kids


def _tmp_has(cache: Path, name: str) -> bool:
    return cache.is_dir() and any((d / name).is_file() for d in cache.glob(".tmp-*"))


def _child_running(text: str) -> Callable[[subprocess.Popen], bool]:
    return lambda p: any(text in cmd for cmd in descendants(p.pid).values())


# ---------------------------------------------------------------------- the tie itself
PARENT = """
import subprocess, sys
from twin import child
cmd = sys.argv[1:]
p = subprocess.Popen(cmd, preexec_fn=child.die_with_parent())
print(p.pid, flush=True)
p.wait()
"""
TOOL = "import subprocess, sys\nsubprocess.call([sys.executable, '-c', 'import time; time.sleep(60)'])\n"


@pytest.mark.parametrize("how", ["a binary", "a Python tool and its own child"])
def test_children_die_with_a_killed_parent(tmp_path: Path, how: str) -> None:
    """twin (here a small parent using twin.child) SIGKILLed: its child, and the child's own child
    when it runs through TOOL_RUNNER, end at once (a plain child would sleep its 60 s)."""
    from twin import child

    if how == "a binary":
        cmd = ["sleep", "60"]
    else:
        (tmp_path / "tool.py").write_text(TOOL)
        cmd = [sys.executable, "-P", "-c", child.TOOL_RUNNER, str(tmp_path / "tool.py")]
    parent = subprocess.Popen([sys.executable, "-c", PARENT, *cmd], stdout=subprocess.PIPE, text=True,
                              env=child.env())
    kid = int(parent.stdout.readline())
    t0 = time.monotonic()
    while len(descendants(parent.pid)) < (1 if how == "a binary" else 2):
        assert time.monotonic() - t0 < 30
        time.sleep(POLL_S)
    kids = set(descendants(parent.pid))
    assert kid in kids
    parent.kill()
    parent.wait()
    parent.stdout.close()
    t1 = time.monotonic()
    while running(kids) and time.monotonic() - t1 < GRACE_S:
        time.sleep(0.02)
    left = running(kids)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left


def test_a_tool_is_bounded_in_memory() -> None:
    """RLIMIT_AS on a child: asking for more ends in its MemoryError, which run_tool names."""
    from twin import child
    from twin.sumo_tools import _out_of_memory

    r = subprocess.run([sys.executable, "-c", "b = bytearray(1 << 30)"], capture_output=True, text=True,
                       preexec_fn=child.die_with_parent(512 * 2**20), check=False)
    assert r.returncode != 0 and _out_of_memory(r), r.stderr[-300:]
    assert child.memory_limit() >= 2 * 1024**3


# ---------------------------------------------------------------------- a build
BUILD_MOMENTS = {
    "network written": (lambda cache: lambda p: _tmp_has(cache, "net.net.xml"), None),
    "randomTrips.py running": (lambda cache: _child_running("randomTrips.py"), "randomTrips.py"),
    "SUMO recording": (lambda cache: lambda p: _tmp_has(cache, "sumo.log"), None),
}


@pytest.mark.parametrize("moment", list(BUILD_MOMENTS))
def test_sigkill_during_a_build(tmp_path: Path, moment: str) -> None:
    toml = write_toml(tmp_path / "slow.toml", top={"name": "slow", "seed": 11},
                      extra={"demand": {"duration_s": 600.0, "pedestrian_period_s": 0.5}})
    cache = tmp_path / "cache"
    when, child = BUILD_MOMENTS[moment]
    kids = kill_when(["build", toml, "--cache-dir", cache], when(cache))
    if child:  # the children were there, and are gone
        assert any(child in cmd for cmd in kids.values()), kids
    left = [p.name for p in cache.iterdir()]
    assert len(left) == 1 and left[0].startswith(".tmp-slow-"), left  # what SIGKILL leaves
    assert main(["build", str(toml), "--cache-dir", str(cache)]) == 0  # the next build: not blocked
    left = sorted(p.name for p in cache.iterdir())
    assert len(left) == 1 and left[0].startswith("slow-"), left  # ... and it removed the dead one's folder


def test_a_live_build_folder_is_not_removed(tmp_path: Path, tiny_scenario: Scenario) -> None:
    """Only a folder whose build is gone is stale: one held by a live build stays."""
    from twin.scenario import _hold, remove_stale

    final = tmp_path / "cache" / tiny_scenario.folder.name
    live = final.parent / f".tmp-{final.name}-{os.getpid()}"
    dead = final.parent / f".tmp-{final.name}-999999999"
    live.mkdir(parents=True)
    dead.mkdir()
    fd = _hold(live)
    try:
        assert remove_stale(final) == [dead]
        assert live.is_dir() and not dead.exists()
    finally:
        os.close(fd)
    assert remove_stale(final) == [live]


# ---------------------------------------------------------------------- a training run
@pytest.fixture(scope="module")
def world(tiny_scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return tiny_world(tiny_scenario, tmp_path_factory, "fuzz-kill")


def _episodes(run: Path) -> list[int]:
    return [r["episode"] for r in RunDir(run).read_metrics()]


TRAIN_MOMENTS = {
    "mid-episodes": ([], lambda run: lambda p: len(_episodes(run)) >= 3),
    "mid-episodes, a checkpoint each (the default)": (["--set", "checkpoint_every=1"],
                                                       lambda run: lambda p: len(_episodes(run)) >= 4),
    "a checkpoint written": ([], lambda run: lambda p: RunDir(run).latest() is not None),
    "the update process running": (["--set", "learner=process"],
                                   lambda run: lambda p: len(_episodes(run)) >= 1
                                   and _child_running("twin.planning.learner")(p)),
}


@pytest.mark.parametrize("moment", list(TRAIN_MOMENTS))
def test_sigkill_during_training(world: dict[str, Path], tmp_path: Path, moment: str) -> None:
    extra, when = TRAIN_MOMENTS[moment]
    run = tmp_path / "run"
    base = ["train", world["toml"], "--algo", "maddpg", "--seed", "0", "--out", run, "--cache-dir", world["cache"]]
    kids = kill_when([*base, "--episodes", "100000", *SMALL, *extra], when(run))
    if "learner=process" in extra:
        assert any("twin.planning.learner" in cmd for cmd in kids.values()), kids
    assert (run / "run.lock").exists()  # left by the killed writer, taken over below
    done = RunDir(run).latest()[0] if RunDir(run).latest() else 0
    if "checkpoint_every=1" in extra:  # at most the episode in progress is lost
        assert len(_episodes(run)) - done <= 1 and done >= 3
    rc = main([*map(str, base), "--episodes", str(done + 2), "--resume"])
    assert rc == 0
    assert _episodes(run) == list(range(1, done + 3))
    assert not (run / "run.lock").exists()
    stray = [p.name for p in run.rglob("*") if ".tmp" in p.name]
    assert stray == [], stray


# ---------------------------------------------------------------------- an import
IMPORT_MOMENTS = {
    "netconvert running": _child_running("netconvert"),
    "randomTrips.py running": _child_running("randomTrips.py"),
    "SUMO recording": None,  # (the bundle's temporary folder holds sumo.log)
}


@pytest.mark.parametrize("moment", list(IMPORT_MOMENTS))
def test_sigkill_during_an_import(tmp_path: Path, moment: str) -> None:
    src = small_city(tmp_path / "small.osm")
    cache = tmp_path / "cache"
    scen = Path(os.environ["TWIN_SCENARIO_DIR"])
    when = IMPORT_MOMENTS[moment] or (lambda p: _tmp_has(cache, "sumo.log"))
    argv = ["import-osm", src, "--name", "smallcity", "--duration-s", "900", "--cache-dir", cache]
    kill_when(argv, when)
    assert not (scen / "smallcity.toml").exists()  # no scenario file of a build that never finished
    rc = main([*map(str, argv), "--json"])
    assert rc == 0
    assert (scen / "smallcity.toml").is_file()
    assert [p.name for p in cache.iterdir() if p.name.startswith(".")] == []
    copies = sorted(p.name for p in (scen / "osm").iterdir())
    assert len(copies) == 1 and copies[0].startswith("smallcity-"), copies  # one copy, no temporary file


def test_temporary_folders_of_dead_processes_are_removed() -> None:
    import tempfile

    from twin.atomic import temp_dir

    base = Path(tempfile.gettempdir())
    dead, live = base / "twin-fuzzt-999999999-x", base / f"twin-fuzzt-{os.getpid()}-y"
    dead.mkdir(exist_ok=True)
    live.mkdir(exist_ok=True)
    try:
        with temp_dir("twin-fuzzt") as tmp:
            assert Path(tmp).name.startswith(f"twin-fuzzt-{os.getpid()}-")
        assert not dead.exists() and live.is_dir()
    finally:
        shutil.rmtree(live, ignore_errors=True)
        shutil.rmtree(dead, ignore_errors=True)
