"""`twin bench step [NAME]`: planning env steps per second (no learning) and training steps per second.

The env runs with the scenario's fleet (5 UAVs on manhattan) and every served user of each step
(230 or more), PIS coverage verification for every URLLC user at every step, random actions.
Training steps/s adds one MADDPG update per env step (batch ``batch_size``, 5 actors and 5
critics), after a short warm-up fills the buffer; ``train_2000_episodes_min`` extrapolates
a full run (2000 episodes of ``episode_steps`` decision steps) from it.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from twin.planning.env import UavCoverageEnv
from twin.scenario import Scenario


def _env_rate(env: UavCoverageEnv, steps: int, rng: np.random.Generator) -> tuple[float, dict[str, float]]:
    env.reset(seed=int(rng.integers(1 << 31)))
    users = rays = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        if not env.agents:
            env.reset()
        acts = {a: rng.uniform(-1.0, 1.0, 3).astype(np.float32) for a in env.agents}
        _, _, _, _, infos = env.step(acts)
        env.state()
        users += len(env.service.users.index)
        rays += infos[env.possible_agents[0]]["rays"]
    wall = time.perf_counter() - t0
    return steps / wall, {"users_per_step": users / steps, "pis_rays_per_step": rays / steps}


def run(scenario: Scenario, *, quick: bool = False, seed: int = 0, **_: Any) -> dict[str, Any]:
    import torch

    from twin.planning import planning_config
    from twin.planning.buffer import ReplayBuffer
    from twin.planning.train import Learner, make_agent

    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    config = planning_config()
    env = UavCoverageEnv(scenario, config, coverage="pis")
    n = 100 if quick else 1500
    _env_rate(env, 20, rng)  # warm caches
    pis_rate, extra = _env_rate(env, n, rng)
    snap_rate, _ = _env_rate(UavCoverageEnv(scenario, config, coverage="snapshot"), n, rng)
    fa_env = UavCoverageEnv(scenario, config, coverage="fa")
    _env_rate(fa_env, 20, rng)
    fa_rate, fa_extra = _env_rate(fa_env, n, rng)
    # training: env + one MADDPG update per step
    agent = make_agent("maddpg", env, config, seed)
    m = len(env.possible_agents)
    buffer = ReplayBuffer(config.buffer_size, m, env.obs_dim, env.state_dim)
    learner = Learner(agent, buffer, config)
    learner.config = planning_config(warmup_steps=0)
    learner.episode(rng)
    warm = config.batch_size
    k = 30 if quick else 300
    obs, _ = env.reset(seed=seed)
    state = env.state()
    t0 = 0.0
    for i in range(warm + k):
        if i == warm:
            t0 = time.perf_counter()
        if not env.agents:
            obs, _ = env.reset()
            state = env.state()
        o = np.stack([obs[a] for a in env.possible_agents])
        action = agent.act(o, state, noise=0.1, rng=rng)
        obs, _, _, _, infos = env.step({a: action[j].astype(np.float32) for j, a in enumerate(env.possible_agents)})
        nxt = env.state()
        learner.observe(rng, obs=o, state=state, action=action, phi=infos["uav_0"]["phi"], omega=env.omega,
                        next_obs=np.stack([obs[a] for a in env.possible_agents]), next_state=nxt, done=0.0)
        state = nxt
    train_rate = k / (time.perf_counter() - t0)
    total_steps = 2000 * config.episode_steps
    return {
        "scenario": scenario.config.name, "uavs": m, **extra,
        "env_steps_per_s_pis": pis_rate, "env_steps_per_s_snapshot": snap_rate,
        "env_steps_per_s_fa": fa_rate, "fa_rays_per_step": fa_extra["pis_rays_per_step"],
        "train_steps_per_s": train_rate, "episode_steps": config.episode_steps,
        "train_2000_episodes_min": total_steps / train_rate / 60.0,
        "target_env_steps_per_s": 500.0, "target_train_2000_min": 60.0,
    }
