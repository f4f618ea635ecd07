"""Training runs: metrics.jsonl, resume with no episode lost or repeated, refusals, damaged checkpoints,
NaN losses, signals; every algorithm runs a couple of tiny episodes."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import tiny_config
from twin.errors import TwinError
from twin.planning import planning_config, replace_config
from twin.planning.train import METRIC_KEYS, RunDir, Trainer, train
from twin.scenario import Scenario

torch.set_num_threads(1)
CFG = planning_config(episode_steps=3, hidden=16, batch_size=8, warmup_steps=4, buffer_size=1000,
                      checkpoint_every=2, noise_decay_episodes=4)


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}), tiny_scenario.folder)


def strip(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.mark.parametrize("algo", ["maddpg-pis", "maddpg-fa", "maddpg", "sac", "kmeans", "climb", "probe", "oracle"])
def test_every_algorithm_trains_and_logs(scn: Scenario, tmp_path: Path, algo: str) -> None:
    r = train(scn, algo, episodes=3, seed=1, out=tmp_path / "run", config=CFG)
    assert r.episodes_done == 3 and not r.interrupted
    rows = RunDir(tmp_path / "run").read_metrics()
    assert [x["episode"] for x in rows] == [1, 2, 3]
    for x in rows:
        assert all(np.isfinite(x[k]) for k in METRIC_KEYS)
        assert 0 <= x["urllc_cr"] <= 100 and 0 <= x["jain"] <= 1 and x["energy_kj"] > 0
    if algo.startswith("maddpg") or algo == "sac":
        assert "critic_loss" in rows[-1]


def test_same_seed_same_metrics(scn: Scenario, tmp_path: Path) -> None:
    train(scn, "maddpg-pis", episodes=3, seed=5, out=tmp_path / "a", config=CFG)
    train(scn, "maddpg-pis", episodes=3, seed=5, out=tmp_path / "b", config=CFG)
    assert strip(RunDir(tmp_path / "a").read_metrics()) == strip(RunDir(tmp_path / "b").read_metrics())


def test_resume_continues_exactly(scn: Scenario, tmp_path: Path) -> None:
    train(scn, "maddpg", episodes=4, seed=2, out=tmp_path / "full", config=CFG)
    train(scn, "maddpg", episodes=2, seed=2, out=tmp_path / "part", config=CFG)
    # a killed process leaves an episode after the checkpoint in metrics.jsonl: it is dropped and redone
    with open(tmp_path / "part" / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"episode": 3, "reward": 0.0}) + "\n" + '{"episode": 4, "rew')
    train(scn, "maddpg", episodes=4, seed=2, out=tmp_path / "part", resume=True)
    full, part = RunDir(tmp_path / "full").read_metrics(), RunDir(tmp_path / "part").read_metrics()
    assert [x["episode"] for x in part] == [1, 2, 3, 4]
    assert strip(full) == strip(part)


def test_resume_after_the_ring_wraps_draws_the_same_minibatches(scn: Scenario, tmp_path: Path) -> None:
    """A buffer of 7 transitions, 3 a step: it has wrapped by the resume, and every transition must be
    back in its slot for the resumed run to draw the same minibatches."""
    cfg = replace_config(CFG, buffer_size=7, batch_size=4, checkpoint_every=1)
    train(scn, "maddpg", episodes=5, seed=3, out=tmp_path / "full", config=cfg)
    train(scn, "maddpg", episodes=3, seed=3, out=tmp_path / "part", config=cfg)
    train(scn, "maddpg", episodes=5, seed=3, out=tmp_path / "part", resume=True)
    full, part = RunDir(tmp_path / "full").read_metrics(), RunDir(tmp_path / "part").read_metrics()
    assert strip(full) == strip(part)


def test_refusals(scn: Scenario, tmp_path: Path) -> None:
    out = tmp_path / "run"
    with pytest.raises(TwinError, match="unknown algorithm"):
        train(scn, "dqn", episodes=1, seed=0, out=out, config=CFG)
    for bad in (0, -3):
        with pytest.raises(TwinError, match="episodes"):
            train(scn, "maddpg", episodes=bad, seed=0, out=out, config=CFG)
    with pytest.raises(TwinError, match="nothing|no run"):
        train(scn, "maddpg", episodes=1, seed=0, out=tmp_path / "empty", resume=True)
    train(scn, "kmeans", episodes=1, seed=0, out=out, config=CFG)
    with pytest.raises(TwinError, match="already holds a run.*--resume"):
        train(scn, "kmeans", episodes=1, seed=0, out=out, config=CFG)
    with pytest.raises(TwinError, match="kmeans run"):
        train(scn, "maddpg", episodes=2, seed=0, out=out, resume=True)


def test_corrupt_and_mismatched_checkpoints(scn: Scenario, tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(scn, "maddpg", episodes=4, seed=0, out=out, config=CFG)
    rd = RunDir(out)
    (e2, p2), (e4, p4) = rd.checkpoints()
    before = p2.read_bytes()
    p4.write_bytes(b"not a checkpoint at all")
    with pytest.raises(TwinError, match=r"ckpt-000004.pt: damaged.*delete it"):
        train(scn, "maddpg", episodes=6, seed=0, out=out, resume=True)
    assert p2.read_bytes() == before and p4.read_bytes() == b"not a checkpoint at all"
    # a checkpoint that would run code on load is refused by weights_only=True
    class Evil:
        def __reduce__(self):  # noqa: ANN204
            return (os.system, ("echo pwned",))
    torch.save({"format": 1, "x": Evil()}, p4)
    with pytest.raises(TwinError, match="damaged or foreign"):
        train(scn, "maddpg", episodes=6, seed=0, out=out, resume=True)
    # a checkpoint of another fleet size does not fit
    good = torch.load(p2, weights_only=True)
    good["n_agents"] = 7
    good["episode"] = e4  # (a payload must name the episode its file does)
    torch.save(good, p4)
    with pytest.raises(TwinError, match="does not fit"):
        train(scn, "maddpg", episodes=6, seed=0, out=out, resume=True)
    p4.unlink()  # the documented fix: fall back to the previous checkpoint
    r = train(scn, "maddpg", episodes=5, seed=0, out=out, resume=True)
    assert r.episodes_done == 5 and [x["episode"] for x in rd.read_metrics()] == [1, 2, 3, 4, 5]


def test_nan_loss_stops_and_keeps_last_good_checkpoint(scn: Scenario, tmp_path: Path) -> None:
    out = tmp_path / "run"
    t = Trainer(scn, "maddpg", episodes=6, seed=0, out=out, config=CFG)
    real = t.agent.update
    calls = {"n": 0}

    def poisoned(batch: dict) -> dict:
        calls["n"] += 1
        losses = real(batch)
        return {**losses, "critic_loss": float("nan")} if t.done >= 2 else losses

    t.agent.update = poisoned
    with pytest.raises(TwinError, match=r"critic_loss became NaN in episode 3.*ckpt-000002.pt"):
        t.run()
    assert [e for e, _ in RunDir(out).checkpoints()] == [2]
    assert [x["episode"] for x in RunDir(out).read_metrics()] == [1, 2]


def test_sigint_checkpoints_and_exits_cleanly(scn: Scenario, tmp_path: Path) -> None:
    out = tmp_path / "run"
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN in a background job, the default in a terminal

    def on_episode(rec: dict, total: int) -> None:
        if rec["episode"] == 1:
            os.kill(os.getpid(), signal.SIGINT)

    r = train(scn, "maddpg", episodes=5, seed=0, out=out, config=CFG, on_episode=on_episode)
    assert r.interrupted and r.episodes_done == 1
    assert [e for e, _ in RunDir(out).checkpoints()] == [1]
    r = train(scn, "maddpg", episodes=3, seed=0, out=out, resume=True)
    assert not r.interrupted and [x["episode"] for x in RunDir(out).read_metrics()] == [1, 2, 3]
    assert signal.getsignal(signal.SIGINT) is before  # train puts back the handler it found


def test_a_budget_inside_the_critic_warm_up_says_the_actor_will_not_train(caplog) -> None:
    from twin.planning.train import check_budget

    cfg = planning_config(episode_steps=10, warmup_steps=1000, critic_warmup_updates=500, update_every=2)
    with caplog.at_level("WARNING", logger="twin.planning.train"):
        check_budget("maddpg", 150, cfg)  # 250 updates, all critic-only
    assert "actor will not train" in caplog.text and "at least 201 episodes" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="twin.planning.train"):
        check_budget("maddpg", 250, cfg)
    assert caplog.text == ""


def test_updates_per_round_multiplies_the_updates_and_the_warm_up_advice(caplog) -> None:
    from twin.planning.train import check_budget

    cfg = planning_config(episode_steps=10, warmup_steps=1000, critic_warmup_updates=500, update_every=2,
                          updates_per_round=4)
    with caplog.at_level("WARNING", logger="twin.planning.train"):
        check_budget("maddpg", 150, cfg)  # 250 rounds x 4 = 1000 updates: past the 500 critic-only ones
    assert caplog.text == ""
    with caplog.at_level("WARNING", logger="twin.planning.train"):
        check_budget("maddpg", 120, cfg)  # 100 rounds x 4 = 400 updates
    assert "actor will not train" in caplog.text and "at least 126 episodes" in caplog.text


def test_updates_per_round_runs_that_many_updates(scn: Scenario, tmp_path: Path) -> None:
    counts = {}
    for k in (1, 3):
        trainer = Trainer(scn, "maddpg", episodes=3, seed=0, out=tmp_path / f"k{k}",
                          config=replace_config(CFG, updates_per_round=k))
        trainer.run()
        counts[k] = trainer.agent.updates
    assert counts[1] > 0 and counts[3] == 3 * counts[1]
