"""Processes: one writer per run folder (two resumes at once, a held lock, a stale lock) and signals
(SIGTERM during a build and during training), through real ``twin`` processes where it matters."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from tests.fuzz.helpers import SMALL, cli, refused, snapshot, tiny_world, twin_process, write_toml
from twin.planning.rundir import RunDir
from twin.scenario import Scenario

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def world(tiny_scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return tiny_world(tiny_scenario, tmp_path_factory, "fuzz-proc", episodes=2)


def _episodes(run: Path) -> list[int]:
    return [json.loads(line)["episode"] for line in (run / "metrics.jsonl").read_text().splitlines()]


def _copy_run(world: dict[str, Path], tmp_path: Path) -> Path:
    import shutil

    run = tmp_path / "run"
    shutil.copytree(world["run"], run)
    return run


def _train(world: dict[str, Path], run: Path, episodes: int, *extra: str) -> list[str]:
    return [sys.executable, "-m", "twin.cli", "train", str(world["toml"]), "--algo", "maddpg", "--episodes",
            str(episodes), "--seed", "0", "--out", str(run), "--cache-dir", str(world["cache"]), *extra]


def test_two_resumes_at_once_never_duplicate_an_episode(world: dict[str, Path], tmp_path: Path) -> None:
    run = _copy_run(world, tmp_path)
    procs = [subprocess.Popen(_train(world, run, 8, "--resume"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    results = [(p.wait(timeout=300), p.stderr.read()) for p in procs]
    for p in procs:
        p.stdout.close()
        p.stderr.close()
    assert sorted(rc for rc, _ in results)[0] == 0, results
    for rc, err in results:
        if rc != 0:  # the later one found the folder taken
            refused(rc, err, "is being written by process", str(run / "run.lock"))
    assert _episodes(run) == list(range(1, 9))
    assert not (run / "run.lock").exists()


def test_a_held_lock_names_its_process(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = _copy_run(world, tmp_path)
    holder = RunDir(run)
    holder.lock()
    try:
        before = {k: v for k, v in snapshot(run).items() if not k.endswith("run.lock")}
        rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "4", "--out", run,
                         "--resume", "--cache-dir", world["cache"])
        refused(rc, err, f"process {os.getpid()}", "run.lock", "wait for it")
        rc, _, err = cli(capsys, "train", world["toml"], "--algo", "kmeans", "--episodes", "4", "--out", run,
                         "--cache-dir", world["cache"], *SMALL)  # a new run in the same folder: the same answer
        refused(rc, err, "is being written by")
        assert {k: v for k, v in snapshot(run).items() if not k.endswith("run.lock")} == before
        assert RunDir(run).holder() == os.getpid()
    finally:
        holder.unlock()
    assert RunDir(run).holder() is None


def test_a_stale_lock_is_taken_over(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = _copy_run(world, tmp_path)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (run / "run.lock").write_text(f"{dead.pid}\n")  # left by a process killed with SIGKILL
    rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "3", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    assert rc == 0, err
    assert _episodes(run) == [1, 2, 3] and not (run / "run.lock").exists()


def _wait_for(cond, timeout: float = 300.0) -> None:  # noqa: ANN001
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out")
        time.sleep(0.05)


def test_sigterm_during_training_checkpoints_and_exits_143(world: dict[str, Path], tmp_path: Path) -> None:
    run = _copy_run(world, tmp_path)
    p = subprocess.Popen(_train(world, run, 100000, "--resume"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    _wait_for(lambda: len(RunDir(run).read_metrics()) >= 3)  # (tolerates a line being written)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and "interrupted: checkpoint written" in out
    eps = _episodes(run)
    assert eps == list(range(1, len(eps) + 1))
    assert RunDir(run).latest()[0] == eps[-1]  # the checkpoint holds every recorded episode


def _procs_mentioning(text: str) -> list[str]:
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if text in cmd:
                found.append(cmd)
    return found


def test_sigterm_during_a_build_cleans_up_and_exits_143(tmp_path: Path) -> None:
    toml = write_toml(tmp_path / "slow.toml", top={"name": "slow", "seed": 11},
                      extra={"demand": {"duration_s": 900.0, "pedestrian_period_s": 0.5}})
    cache = tmp_path / "cache"
    p = subprocess.Popen([sys.executable, "-m", "twin.cli", "build", str(toml), "--cache-dir", str(cache)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # SIGTERM once the network is written, while the demand tools or SUMO run
    _wait_for(lambda: any((d / "net.net.xml").is_file() for d in cache.glob(".tmp-*")) if cache.is_dir() else False)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "twin: terminated"
    assert list(cache.iterdir()) == []  # no .tmp-* folder, no half bundle
    time.sleep(0.2)
    assert _procs_mentioning(str(cache)) == []  # no orphan randomTrips.py / duarouter / sumo


def test_real_process_error_is_one_line(tmp_path: Path) -> None:
    r = twin_process("verify", "tiny", "--samples", "1000000000000")
    refused(r.returncode, r.stderr, "--samples")
    r = twin_process("train", "tiny", "--algo", "maddpg", "--episodes", "1", "--seed", str(2**64), "--out",
                     tmp_path / "r")
    refused(r.returncode, r.stderr, "--seed")
    assert not (tmp_path / "r").exists()
