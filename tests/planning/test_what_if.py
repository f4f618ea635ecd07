"""Counterfactual steps (``UavCoverageEnv.what_if``) and the transitions they give the learners
(``planning.training.counterfactuals``)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import tiny_config
from twin.errors import TwinError
from twin.planning import planning_config
from twin.planning.env import UavCoverageEnv
from twin.scenario import Scenario


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 5.0}), tiny_scenario.folder)


def stack(env: UavCoverageEnv, obs: dict) -> np.ndarray:
    return np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize("coverage,action", [("snapshot", "ball"), ("pis", "ball"), ("snapshot", "delta")])
def test_what_if_replays_the_step_and_leaves_the_episode_alone(scn: Scenario, coverage: str, action: str) -> None:
    cfg = planning_config(episode_steps=5, action=action, observe_walls=True)
    env, ref = (UavCoverageEnv(scn, cfg, coverage=coverage) for _ in range(2))
    env.reset(seed=5)
    ref.reset(seed=5)
    with pytest.raises(TwinError, match="call step first"):
        env.what_if(np.zeros((2, 3)))
    rng = np.random.default_rng(1)
    others = 0
    for _ in range(5):
        a = rng.uniform(-1.0, 1.0, (2, 3))
        obs, _, _, _, info = env.step({ag: a[i] for i, ag in enumerate(env.possible_agents)})
        o, s, phi = env.what_if(a)  # the same action: the same transition, draws included
        np.testing.assert_array_equal(o, stack(env, obs))
        np.testing.assert_array_equal(s, env.state())
        np.testing.assert_array_equal(phi, info["uav_0"]["phi"])
        o2, _, phi2 = env.what_if(-a)  # another action: another place, the same users
        others += int(not np.array_equal(o2, o))
        assert np.isfinite(phi2).all()
        # the real episode goes on as if no what_if had been asked
        robs, _, _, _, rinfo = ref.step({ag: a[i] for i, ag in enumerate(ref.possible_agents)})
        np.testing.assert_array_equal(stack(env, env.observations()), stack(ref, robs))
        np.testing.assert_array_equal(env.state(), ref.state())
        np.testing.assert_array_equal(info["uav_0"]["phi"], rinfo["uav_0"]["phi"])
    assert others == 5


def test_what_if_moves_only_the_uavs(scn: Scenario) -> None:
    env = UavCoverageEnv(scn, planning_config(episode_steps=3, action="ball"), coverage="snapshot")
    env.reset(seed=2)
    before = env.world.pos.copy()
    env.step({ag: np.zeros(3) for ag in env.possible_agents})
    users = env.service.users.index.copy()
    a = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    env.what_if(a)
    np.testing.assert_array_equal(env.service.users.index, users)  # restored
    np.testing.assert_array_equal(env.world.pos, before)  # the real action was to stay
    assert env.world.k == 1


def test_counterfactuals_add_transitions_not_steps(scn: Scenario, tmp_path) -> None:
    from twin.planning.train import RunDir, train

    base = dict(episode_steps=3, hidden=16, batch_size=8, warmup_steps=5, buffer_size=1000, checkpoint_every=2,
                noise_decay_episodes=4, critic_warmup_updates=2, action="ball")
    runs = {}
    for k in (0, 3):
        cfg = planning_config(**base, counterfactuals=k)
        res = train(scn, "maddpg", episodes=4, seed=2, out=tmp_path / f"k{k}", config=cfg)
        runs[k] = (res, RunDir(tmp_path / f"k{k}").read_metrics())
    sizes = {}
    for k in (0, 3):
        run = RunDir(tmp_path / f"k{k}")
        sizes[k] = run.load_checkpoint(run.latest()[1])["journal"]
    assert sizes[0] == 4 * 3 and sizes[3] == 4 * 3 * 4
    # the warm-up counts real steps: the first episode is random in both runs, and the same
    first = [{k: v for k, v in runs[k][1][0].items() if k in ("reward", "urllc_cr", "utility")} for k in (0, 3)]
    assert first[0] == first[1]
    # resuming a run with counterfactuals gives the same metrics
    cfg = planning_config(**base, counterfactuals=3)
    train(scn, "maddpg", episodes=2, seed=2, out=tmp_path / "part", config=cfg)
    train(scn, "maddpg", episodes=4, seed=2, out=tmp_path / "part", resume=True)
    strip = [[{k: v for k, v in r.items() if k != "wall_s"} for r in x]
             for x in (runs[3][1], RunDir(tmp_path / "part").read_metrics())]
    assert strip[0] == strip[1]


def test_a_buffer_from_before_the_labels_loads_unlabelled(tmp_path) -> None:
    from twin.planning.buffer import FIELDS, OPTIONAL, ReplayBuffer

    buf = ReplayBuffer(10, 2, 4, 3)
    rng = np.random.default_rng(0)
    for _ in range(3):
        buf.add(**{k: rng.random(buf.data[k].shape[1:]) for k in FIELDS if k not in OPTIONAL})
    old = {k: v[:3] for k, v in buf.data.items() if k not in OPTIONAL}
    np.savez(tmp_path / "old.npz", **old, capacity=10)
    again = ReplayBuffer(10, 2, 4, 3)
    again.load(tmp_path / "old.npz")
    assert len(again) == 3 and (again.data["has_best"][:3] == 0).all()
    np.testing.assert_array_equal(again.data["obs"][:3], buf.data["obs"][:3])
