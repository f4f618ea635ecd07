"""Where the updates run (``planning.training.learner``): a lagged learner's update process gives the
same run as the lagged learner in one process, resumes exactly, runs every update the cadence
calls for one episode late, and refuses what it cannot do."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
import torch

from tests.conftest import tiny_config
from twin.errors import TwinError
from twin.planning import planning_config, replace_config
from twin.planning.train import RunDir, Trainer, train
from twin.scenario import Scenario

torch.set_num_threads(1)
CFG = planning_config(episode_steps=3, hidden=16, batch_size=8, warmup_steps=4, buffer_size=1000,
                      checkpoint_every=2, noise_decay_episodes=4, update_every=1,
                      critic_warmup_updates=0)


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}), tiny_scenario.folder)


def rows(out: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in RunDir(out).read_metrics()]


def test_the_update_process_gives_the_lagged_run_exactly(scn: Scenario, tmp_path: Path) -> None:
    runs = {}
    for mode in ("inline", "lagged", "process"):
        t = Trainer(scn, "maddpg-pis", episodes=5, seed=3, out=tmp_path / mode,
                    config=replace_config(CFG, learner=mode))
        t.run()
        runs[mode] = (rows(tmp_path / mode), t.agent.updates,
                      [p.detach().clone() for p in t.agent.critics.parameters()])
    (lag, n_lag, crit_lag), (proc, n_proc, crit_proc) = runs["lagged"], runs["process"]
    assert lag == proc and n_lag == n_proc > 0
    assert all(torch.equal(a, b) for a, b in zip(crit_lag, crit_proc, strict=True))  # synced for the checkpoint
    inline, n_inline, _ = runs["inline"]
    assert inline[0] == lag[0]  # the warm-up episode: no update in either
    assert inline != lag  # the policy one episode behind acts otherwise
    # one update per stored transition once the buffer holds a minibatch (8 of 15); lagged, all
    # but the last episode's 3
    assert n_inline == 8 and n_lag == 8 - 3


def test_a_lagged_run_resumes_exactly(scn: Scenario, tmp_path: Path) -> None:
    cfg = replace_config(CFG, learner="process")  # the whole run in one process: the same (test above)
    train(scn, "maddpg", episodes=5, seed=2, out=tmp_path / "full", config=replace_config(CFG, learner="lagged"))
    before = signal.getsignal(signal.SIGINT)

    def on_episode(rec: dict, total: int) -> None:
        if rec["episode"] == 3:
            os.kill(os.getpid(), signal.SIGINT)

    r = train(scn, "maddpg", episodes=5, seed=2, out=tmp_path / "part", config=cfg, on_episode=on_episode)
    assert r.interrupted and r.episodes_done == 3  # a checkpoint between the checkpoint_every ones
    assert signal.getsignal(signal.SIGINT) is before
    train(scn, "maddpg", episodes=5, seed=2, out=tmp_path / "part", resume=True)
    assert rows(tmp_path / "full") == rows(tmp_path / "part")


def test_what_a_lagged_learner_refuses(scn: Scenario, tmp_path: Path) -> None:
    with pytest.raises(TwinError, match="learner = process.*sac.*set learner = inline"):
        train(scn, "sac", episodes=2, seed=0, out=tmp_path / "sac", config=replace_config(CFG, learner="process"))
    assert not (tmp_path / "sac").exists()


def test_a_dead_update_process_stops_the_run_with_one_line(scn: Scenario, tmp_path: Path) -> None:
    t = Trainer(scn, "maddpg", episodes=6, seed=0, out=tmp_path / "run", config=replace_config(CFG, learner="process"))
    real = t.learner.episode

    def kill_after_two(rng: object) -> None:
        real(rng)
        if t.done == 2 and t.learner._worker is not None:
            t.learner._worker._proc.kill()

    t.learner.episode = kill_after_two
    with pytest.raises(TwinError, match=r"update process died \(exit code -9\); resume the run with --resume"):
        t.run()
    assert [e for e, _ in RunDir(tmp_path / "run").checkpoints()] == [2]
    r = train(scn, "maddpg", episodes=4, seed=0, out=tmp_path / "run", resume=True)
    assert r.episodes_done == 4
