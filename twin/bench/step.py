"""`twin bench step [NAME]`: planning env steps per second (no learning) and training steps per second.

The env runs with the scenario's fleet (5 UAVs on manhattan) and every served user of each step
(230 or more), PIS coverage verification for every URLLC user at every step, random actions.
Training steps/s runs the trainer's episode loop with MADDPG at the config's update ratio
(``twin.bench.train.train_rate``: 0.5 updates per env step by default, batch ``batch_size``),
after a few episodes fill the buffer; ``train_2000_episodes_min`` extrapolates a full run
(2000 episodes of ``episode_steps`` decision steps) from it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.bench.train import env_rate, train_rate
from twin.planning.env import UavCoverageEnv
from twin.scenario import Scenario


def run(scenario: Scenario, *, quick: bool = False, seed: int = 0, **_: Any) -> dict[str, Any]:
    import torch

    from twin.planning import planning_config

    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    config = planning_config()
    env = UavCoverageEnv(scenario, config, coverage="pis")
    n = 100 if quick else 1500
    env_rate(env, 20, rng)  # warm caches
    pis_rate, extra = env_rate(env, n, rng)
    snap_rate, _ = env_rate(UavCoverageEnv(scenario, config, coverage="snapshot"), n, rng)
    fa_env = UavCoverageEnv(scenario, config, coverage="fa")
    env_rate(fa_env, 20, rng)
    fa_rate, fa_extra = env_rate(fa_env, n, rng)
    # training: the trainer's episode loop at the config's update ratio
    train = train_rate(env, config.training.update_every, config.training.updates_per_round, 30 if quick else 300, seed)["steps_s"]
    total_steps = 2000 * config.episode_steps
    return {
        "scenario": scenario.config.name, "uavs": len(env.possible_agents), **extra,
        "env_steps_per_s_pis": pis_rate, "env_steps_per_s_snapshot": snap_rate,
        "env_steps_per_s_fa": fa_rate, "fa_rays_per_step": fa_extra["pis_rays_per_step"],
        "train_steps_per_s": train, "episode_steps": config.episode_steps,
        "train_2000_episodes_min": total_steps / train / 60.0,
        "target_env_steps_per_s": 500.0, "target_train_2000_min": 60.0,
    }
