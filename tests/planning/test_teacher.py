"""Distilling a planner into MADDPG's shared actor (planning.maddpg.teacher): DAgger labels, the TD3+BC actor
loss, resume, a student that sees only its observation, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import tiny_config
from tests.planning.test_predictive import changed_after, with_store
from twin.errors import TwinError
from twin.planning import planning_config, replace_config
from twin.planning.buffer import Replay, ReplayBuffer
from twin.planning.train import RunDir, Trainer, make_agent, make_env, train
from twin.scenario import Scenario

torch.set_num_threads(1)
CFG = planning_config(episode_steps=3, hidden=16, batch_size=8, warmup_steps=4, buffer_size=1000,
                      checkpoint_every=2, noise_decay_episodes=4, critic_warmup_updates=2, teacher="oracle",
                      teacher_episodes=2)


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}), tiny_scenario.folder)


def strip(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_dagger_labels_the_first_episodes_and_the_behaviour_starts_at_the_teacher(scn: Scenario,
                                                                                   tmp_path: Path) -> None:
    tr = Trainer(scn, "maddpg", episodes=3, seed=1, out=tmp_path / "run", config=CFG)
    tr.run()
    buf: Replay = tr.learner.buffer
    steps = CFG.episode_steps
    has = buf.held("has_best")
    assert has[:2 * steps].tolist() == [1.0] * (2 * steps) and not has[2 * steps:].any()
    assert len(buf.demos) == 2 * steps and not buf.online.data["has_best"].any()  # the labels kept apart
    # episode 1 flies the teacher's actions (beta = 1): each stored action is its label
    np.testing.assert_allclose(buf.held("action")[:steps], buf.held("best_action")[:steps], atol=1e-6)
    # the labels are the oracle's actions at the stored states
    assert np.abs(buf.held("best_action")[:2 * steps]).max() > 0


def test_behaviour_cloning_pulls_the_actor_to_the_teacher(scn: Scenario, tmp_path: Path) -> None:
    cfg = replace_config(CFG, teacher_alpha=0.0, teacher_bc=1.0, actor_lr=3e-3, updates_per_round=8,
                         teacher_episodes=4)
    tr = Trainer(scn, "maddpg", episodes=4, seed=3, out=tmp_path / "run", config=cfg)
    buf = tr.learner.buffer
    tr.run()
    assert tr.agent.updates >= 16
    obs = buf.held("obs")
    label = buf.held("best_action")
    fresh = make_agent("maddpg", tr.env, cfg, 3)  # the same initial networks
    before = np.mean([((fresh.act(o, None) - a) ** 2).sum(-1).mean() for o, a in zip(obs, label)])
    after = np.mean([((tr.agent.act(o, None) - a) ** 2).sum(-1).mean() for o, a in zip(obs, label)])
    assert after < 0.8 * before


def test_a_teacher_run_resumes_exactly(scn: Scenario, tmp_path: Path) -> None:
    train(scn, "maddpg", episodes=4, seed=2, out=tmp_path / "full", config=CFG)
    train(scn, "maddpg", episodes=2, seed=2, out=tmp_path / "part", config=CFG)
    train(scn, "maddpg", episodes=4, seed=2, out=tmp_path / "part", resume=True)
    full, part = RunDir(tmp_path / "full").read_metrics(), RunDir(tmp_path / "part").read_metrics()
    assert strip(full) == strip(part)


def test_the_demonstrations_outlive_the_ring_and_a_run_resumes_exactly_after_it_wrapped(scn: Scenario,
                                                                                         tmp_path: Path) -> None:
    cfg = replace_config(CFG, buffer_size=4)  # 2 DAgger episodes x 3 steps = 6 labels, then a 4-transition ring
    train(scn, "maddpg", episodes=6, seed=2, out=tmp_path / "full", config=cfg)
    train(scn, "maddpg", episodes=3, seed=2, out=tmp_path / "part", config=cfg)
    tr = Trainer(scn, "maddpg", episodes=6, seed=2, out=tmp_path / "part", resume=True)
    tr.run()
    replay: Replay = tr.learner.buffer
    assert replay.online.added == 12 > replay.online.capacity  # the ring has wrapped
    assert len(replay.demos) == 6 and replay.demos.data["has_best"].all()
    assert (tmp_path / "part" / "checkpoints" / "demos.journal").is_file()
    drawn = replay.sample(256, np.random.default_rng(0))["has_best"]
    assert 0.2 < float(drawn.mean()) < 0.8  # 6 of the 10 held, uniformly
    full, part = RunDir(tmp_path / "full").read_metrics(), RunDir(tmp_path / "part").read_metrics()
    assert strip(full) == strip(part)


def test_a_replay_draws_what_one_ring_holding_everything_draws_until_it_wraps() -> None:
    rng = np.random.default_rng(5)
    ring, replay = ReplayBuffer(10, 2, 3, 4), Replay(ReplayBuffer(6, 2, 3, 4), ReplayBuffer(4, 2, 3, 4))
    for t in range(10):
        x = {k: rng.standard_normal(v.shape[1:]).astype(np.float32) for k, v in ring.data.items()}
        x["has_best"] = np.float32(t < 4)
        ring.add(**x)
        replay.add(**x)
    a, b = ring.sample(64, np.random.default_rng(1)), replay.sample(64, np.random.default_rng(1))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_the_student_acts_on_its_observation_alone(scn: Scenario, tmp_path: Path) -> None:
    tr = Trainer(scn, "maddpg", episodes=2, seed=4, out=tmp_path / "run", config=CFG)
    tr.run()
    student = tr.agent
    cfg = replace_config(CFG, episode_steps=4, teacher="none", train_fraction=0.5)
    runs = []
    env = make_env(scn, "maddpg", cfg, split="eval")
    cut = int(env.world.eval_starts(1)[0]) + 2 * env.world.stride
    for s in (scn, with_store(scn, changed_after(scn.traffic, cut))):
        env = make_env(s, "maddpg", cfg, split="eval")
        obs, _ = env.reset(seed=5, options={"start": int(env.world.eval_starts(1)[0])})
        acts = []
        for _ in range(3):  # decisions at samples start, start + stride, start + 2 stride = cut
            a = student.act(np.stack([obs[ag] for ag in env.possible_agents]), env.state())
            acts.append(a)
            obs, *_ = env.step({ag: a[i].astype(np.float32) for i, ag in enumerate(env.possible_agents)})
        runs.append(acts)
    for x, y in zip(*runs):
        np.testing.assert_array_equal(x, y)


def test_teacher_refusals(scn: Scenario, tmp_path: Path) -> None:
    with pytest.raises(TwinError, match="distils into MADDPG"):
        train(scn, "sac", episodes=3, seed=0, out=tmp_path / "a", config=CFG)
    with pytest.raises(TwinError, match="DAgger episodes"):
        train(scn, "maddpg", episodes=1, seed=0, out=tmp_path / "b", config=CFG)
    with pytest.raises(TwinError, match="train-predictor"):  # the tiny bundle has no LSTM-MDN
        train(scn, "maddpg", episodes=3, seed=0, out=tmp_path / "c", config=replace_config(CFG, teacher="predictive"))
    for p in ("a", "b", "c"):
        assert not (tmp_path / p / "run.json").exists()
