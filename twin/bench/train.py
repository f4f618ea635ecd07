"""`twin bench train [NAME] [--json]`: env steps per second alone and with learning, and where the time goes.

One process, one env copy, the scenario's own planning config and coverage check of MADDPG-PIS
(Algorithm 1 for every served URLLC user at every step; q_pred from the LSTM-MDN when the bundle
has a trained predictor, else constant velocity: ``q_pred`` says which ran). Three figures:

- ``env_steps_s``: the env alone (random actions; ``step`` plus ``state``, as training calls them);
- ``train_steps_s``: env steps per second of the training loop (:class:`twin.planning.train.Learner`,
  actor inference, exploration noise, n-step transitions, replay sampling and MADDPG updates) at
  the reference update ratio ``REFERENCE_RATIO`` updates per env step;
- ``train_steps_s_config``: the same at the scenario's own ratio (``updates_per_round /
  update_every``, 0.5 by default).

``env_step_ms``, ``act_ms`` and ``update_ms`` split one training step's time, so that the floor
(``FLOOR_STEPS_S`` env steps/s with learning, and at least half the env's own rate) can be read
against what each part costs. The load average is in the result: state a speed beside it.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from twin.bench.step import _env_rate
from twin.planning.env import UavCoverageEnv
from twin.scenario import Scenario

REFERENCE_RATIO = 0.25
"""Updates per env step the floor is judged at (the references use ~0.1-0.25)."""
FLOOR_STEPS_S = 300.0
"""Env steps per second with learning that a million-step run needs (under an hour)."""


def _loop(env: UavCoverageEnv, agent: Any, learner: Any, steps: int, rng: np.random.Generator,
          clock: dict[str, float]) -> None:
    """``steps`` training steps; adds the seconds of env, actor and learner parts to ``clock``."""
    agents = env.possible_agents
    if not env.agents:
        env.reset(seed=int(rng.integers(1 << 31)))
    obs, state = env.observations(), env.state()
    for _ in range(steps):
        t0 = time.perf_counter()
        o = np.stack([obs[a] for a in agents])
        action = agent.act(o, state, noise=0.1, rng=rng)
        t1 = time.perf_counter()
        obs, _, _, _, infos = env.step({a: action[j].astype(np.float32) for j, a in enumerate(agents)})
        nxt = env.state()
        last = not env.agents
        t2 = time.perf_counter()
        learner.observe(rng, obs=o, state=state, action=action, phi=infos[agents[0]]["phi"], omega=env.omega,
                        next_obs=np.stack([obs[a] for a in agents]), next_state=nxt, done=0.0, last=last)
        t3 = time.perf_counter()
        if last:
            env.reset(seed=int(rng.integers(1 << 31)))
            learner.episode(rng)
            obs, nxt = env.observations(), env.state()
        t4 = time.perf_counter()
        state = nxt
        clock["act"] += t1 - t0
        clock["env"] += (t2 - t1) + (t4 - t3)
        clock["learn"] += t3 - t2


def _train_rate(env: UavCoverageEnv, scenario: Scenario, ratio_every: int, rounds: int, steps: int,
                seed: int) -> dict[str, float]:
    from twin.planning import replace_config
    from twin.planning.buffer import ReplayBuffer
    from twin.planning.train import Learner, make_agent

    config = replace_config(env.config, update_every=ratio_every, updates_per_round=rounds, warmup_steps=0,
                            critic_warmup_updates=0)
    rng = np.random.default_rng(seed)
    agent = make_agent("maddpg", env, config, seed)
    m = len(env.possible_agents)
    learner = Learner(agent, ReplayBuffer(config.buffer_size, m, env.obs_dim, env.state_dim), config)
    learner.episode(rng)
    env.reset(seed=seed)
    warm = {"act": 0.0, "env": 0.0, "learn": 0.0}
    _loop(env, agent, learner, config.batch_size + 2 * ratio_every, rng, warm)  # fill one minibatch
    updates0 = agent.updates
    clock = {"act": 0.0, "env": 0.0, "learn": 0.0}
    t0 = time.perf_counter()
    _loop(env, agent, learner, steps, rng, clock)
    wall = time.perf_counter() - t0
    updates = max(1, agent.updates - updates0)
    return {"steps_s": steps / wall, "ratio": rounds / ratio_every, "env_step_ms": 1e3 * clock["env"] / steps,
            "act_ms": 1e3 * clock["act"] / steps, "update_ms": 1e3 * clock["learn"] / updates,
            "updates": agent.updates - updates0}


def run(scenario: Scenario, *, quick: bool = False, seed: int = 0, **_: Any) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    config = scenario.config.planning
    env = UavCoverageEnv(scenario, config, coverage="pis")
    n = 100 if quick else 1000
    _env_rate(env, 20, rng)  # warm caches and compiled kernels
    env_rate, _ = _env_rate(env, n, rng)
    every = round(1 / REFERENCE_RATIO)
    steps = 40 if quick else 400
    ref = _train_rate(env, scenario, every, 1, steps, seed)
    own = _train_rate(env, scenario, config.update_every, config.updates_per_round, steps, seed)
    floor = max(FLOOR_STEPS_S, 0.5 * env_rate)
    return {
        "scenario": scenario.config.name, "uavs": len(env.possible_agents), "q_pred": env.pis_estimator,
        "copies": 1, "env_steps_s": env_rate, "train_steps_s": ref["steps_s"], "update_ratio": ref["ratio"],
        "train_steps_s_config": own["steps_s"], "update_ratio_config": own["ratio"],
        "env_step_ms": ref["env_step_ms"], "act_ms": ref["act_ms"], "update_ms": ref["update_ms"],
        "timed_steps": steps, "updates": ref["updates"], "updates_config": own["updates"],
        "train_floor_steps_s": floor, "floor_met": bool(ref["steps_s"] >= floor),
        "million_steps_h": 1e6 / ref["steps_s"] / 3600.0, "load_average": round(os.getloadavg()[0], 2),
    }
