"""The probe-greedy planner and the residual actor built on it (``policy_base = "probe"``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.conftest import tiny_config
from twin.errors import TwinError
from twin.planning import planning_config, replace_config
from twin.planning.baselines import ProbePlanner
from twin.planning.env import PROBES, UavCoverageEnv
from twin.planning.maddpg import Maddpg, ProbeBase
from twin.scenario import Scenario


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    """Two UAVs, 5 s decisions: the reach (150 m) is probe_m, so every wall nearer than a probe is
    within the observed reach."""
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 5.0}), tiny_scenario.folder)


def observations(env: UavCoverageEnv, obs: dict) -> np.ndarray:
    return np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize("action", ["delta", "ball"])
def test_probe_planner_flies_to_the_best_probe_or_climbs(scn: Scenario, action: str) -> None:
    env = UavCoverageEnv(scn, planning_config(episode_steps=6, action=action, observe_walls=True), coverage="snapshot")
    obs, _ = env.reset(seed=3)
    planner, w = ProbePlanner(env), env.world
    rng = np.random.default_rng(0)
    moved = 0
    for _ in range(6):
        probes = env._probes()
        start = w.pos.copy()
        a = planner.act(observations(env, obs), env.state())
        d = env.displacement(a) * (w.v_max * w.dt_s)  # the commanded leg [m]
        for i in range(w.n_uavs):
            bearings = probes[i, 1:PROBES + 1]
            k = int(bearings.argmax())
            if bearings[k] > probes[i, 0]:
                moved += 1
                ang = 2 * np.pi * k / PROBES
                want = np.clip(start[i, :2] + env.config.probe_m * np.array([np.cos(ang), np.sin(ang)]),
                               w._lo[:2], w._hi[:2]) - start[i, :2]
                leg = np.append(want, w.h_max - start[i, 2])
                leg *= min(1.0, w.v_max * w.dt_s / np.linalg.norm(leg))
                np.testing.assert_allclose(d[i], leg, atol=1e-6)
            else:  # nothing better around: stay, climbing to h_max
                np.testing.assert_allclose(d[i, :2], 0.0, atol=1e-9)
                assert d[i, 2] >= -1e-9
        obs, *_ = env.step({ag: (a[i] if rng.random() < 0.5 else rng.uniform(-1, 1, 3)).astype(np.float32)
                            for i, ag in enumerate(env.possible_agents)})
    assert moved > 0  # the check above ran on real moves


@pytest.mark.parametrize("action", ["delta", "ball"])
def test_probe_base_is_the_planner_from_the_observation_alone(scn: Scenario, action: str) -> None:
    env = UavCoverageEnv(scn, planning_config(episode_steps=8, action=action, observe_walls=True), coverage="snapshot")
    obs, _ = env.reset(seed=5)
    base, planner = ProbeBase(env.probe_layout), ProbePlanner(env)
    rng = np.random.default_rng(1)
    for _ in range(8):
        o = observations(env, obs)
        want = planner.act(o, env.state())
        np.testing.assert_allclose(base(torch.as_tensor(o)).numpy(), want, atol=1e-5)
        obs, *_ = env.step({ag: rng.uniform(-1, 1, 3).astype(np.float32) for ag in env.possible_agents})
        if not env.agents:
            break


def test_residual_actor_starts_near_the_base_and_stays_in_the_box(scn: Scenario) -> None:
    cfg = planning_config(episode_steps=4, action="ball", observe_walls=True, policy_base="probe")
    env = UavCoverageEnv(scn, cfg, coverage="snapshot")
    obs, _ = env.reset(seed=2)
    agent = Maddpg(2, env.obs_dim, env.state_dim, cfg, torch.Generator().manual_seed(0), probe_layout=env.probe_layout)
    o = observations(env, obs)
    a = agent.act(o, env.state())
    base = ProbeBase(env.probe_layout)(torch.as_tensor(o)).numpy()
    with torch.no_grad():
        residual = agent.actors[0](torch.cat([torch.as_tensor(o), torch.eye(2)], -1))[0].numpy()
    np.testing.assert_allclose(a, np.clip(base + residual, -1, 1), atol=1e-6)
    assert np.abs(a).max() <= 1.0


def test_residual_actor_needs_probes_and_a_displacement_action(scn: Scenario) -> None:
    for bad in ({"observe_probes": False}, {"action": "waypoint"}):
        cfg = replace_config(planning_config(policy_base="probe", episode_steps=3), **bad)
        env = UavCoverageEnv(scn, cfg, coverage="snapshot")
        with pytest.raises(TwinError, match="policy_base = probe needs"):
            Maddpg(2, env.obs_dim, env.state_dim, cfg, torch.Generator(), probe_layout=env.probe_layout)


def test_observe_density_false_drops_the_grids(scn: Scenario) -> None:
    assert planning_config().observe_density is False  # the default since it covered more (docs/PLANNING.md)
    full = UavCoverageEnv(scn, planning_config(episode_steps=3, observe_density=True), coverage="snapshot")
    slim = UavCoverageEnv(scn, planning_config(episode_steps=3), coverage="snapshot")
    g = full.config.grid_cells
    assert full.obs_dim - slim.obs_dim == 3 * g * g + 2 * 16
    a, _ = full.reset(seed=4)
    b, _ = slim.reset(seed=4)
    for ag in full.possible_agents:
        assert a[ag].shape == (full.obs_dim,) and b[ag].shape == (slim.obs_dim,)
        np.testing.assert_array_equal(a[ag][-(slim.obs_dim - 3 - 3):], b[ag][-(slim.obs_dim - 3 - 3):])


def test_residual_learner_trains_and_resumes_exactly(scn: Scenario, tmp_path) -> None:
    from twin.planning.train import RunDir, train

    cfg = planning_config(episode_steps=3, hidden=16, batch_size=8, warmup_steps=4, buffer_size=1000,
                          checkpoint_every=2, noise_decay_episodes=4, critic_warmup_updates=2,
                          action="ball", observe_walls=True, policy_base="probe")
    train(scn, "maddpg", episodes=4, seed=2, out=tmp_path / "full", config=cfg)
    train(scn, "maddpg", episodes=2, seed=2, out=tmp_path / "part", config=cfg)
    train(scn, "maddpg", episodes=4, seed=2, out=tmp_path / "part", resume=True)
    rows = [RunDir(tmp_path / d).read_metrics() for d in ("full", "part")]
    strip = [[{k: v for k, v in r.items() if k != "wall_s"} for r in x] for x in rows]
    assert strip[0] == strip[1] and "critic_loss" in rows[0][-1]
