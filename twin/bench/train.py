"""`twin bench train [NAME] [--json]`: env steps per second alone and with learning, and where the time goes.

One env copy, the scenario's own planning config and coverage check of MADDPG-PIS
(Algorithm 1 for every served URLLC user at every step; q_pred from the LSTM-MDN when the bundle
has a trained predictor, else constant velocity: ``q_pred`` says which ran). The figures:

- ``env_steps_s``: the env alone (random actions; ``step`` plus ``state``, as training calls them);
- ``train_steps_s``: env steps per second of the trainer's episode loop (``play_episode`` with a
  ``Learner``: actor inference, exploration noise, transitions, replay sampling and MADDPG
  updates) at the reference update ratio ``REFERENCE_RATIO`` updates per env step, the updates
  in a second process (``planning.training.learner = "process"``, twin.planning.learner);
- ``train_steps_s_inline``: the same with the updates inline (one process, the default loop);
- ``train_steps_s_benchmarl``: as ``train_steps_s`` at BenchMARL's ratio (1 update per 6 steps);
- ``train_steps_s_config``: the scenario's own ratio (``updates_per_round / update_every``, 0.5
  by default) and ``learner``.

The LSTM-MDN's q_pred table is built first (``q_pred_table_s``), as a training run builds it
once; its build is not in the step rates.

``env_step_ms`` (the env and the loop's bookkeeping), ``act_ms``, ``wait_ms`` (waiting for the
update process) and ``update_ms`` (per update, timed inline) split one training step's time, so
that the floor (``FLOOR_STEPS_S`` env steps/s with learning,
and at least half the env's own rate) can be read against what each part costs. The load
average is in the result: state a speed beside it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from twin.planning.env import UavCoverageEnv
from twin.scenario import Scenario

REFERENCE_RATIO = 0.25
"""Updates per env step the floor is judged at (the references use ~0.1-0.25)."""
BENCHMARL_EVERY = 6
"""BenchMARL's off-policy default, 1000 optimiser steps of 128 per 6000 collected frames: one
update per 6 env steps (also reported, ``train_steps_s_benchmarl``)."""
FLOOR_STEPS_S = 300.0
"""Env steps per second with learning that a million-step run needs (under an hour)."""


class _Timed:
    """A callable that adds the seconds spent in ``fn`` to ``seconds``."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t


def train_rate(env: UavCoverageEnv, update_every: int, updates_per_round: int, steps: int,
               seed: int, mode: str = "inline") -> dict[str, float]:
    """MADDPG trained on ``env`` by the trainer's own episode loop (:func:`twin.planning.train.play_episode`
    with a :class:`~twin.planning.train.Learner`) at ``updates_per_round / update_every`` updates per
    env step, after enough episodes to fill one minibatch: env steps per second over whole episodes
    of at least ``steps`` steps, and the split of a step into actor, updates and the rest (the env
    and the loop's bookkeeping)."""
    import torch

    from twin.planning import replace_config
    from twin.planning.buffer import ReplayBuffer
    from twin.planning.reward import AdaptiveWeights
    from twin.planning.train import Learner, episode_rngs, make_agent, play_episode

    config = replace_config(env.config, update_every=update_every, updates_per_round=updates_per_round,
                            warmup_steps=0, critic_warmup_updates=0, weights="fixed", learner=mode)
    agent = make_agent("maddpg", env, config, seed)
    learner = Learner(agent, ReplayBuffer(config.training.buffer_size, len(env.possible_agents), env.obs_dim, env.state_dim),
                      config)
    weights = AdaptiveWeights(env.state_dim, config, torch.Generator().manual_seed(seed + 1))

    def episodes(first: int, n: int) -> None:
        for k in range(first, first + n):
            env_seed, rng, sample_rng = episode_rngs(seed, k)
            play_episode(env, agent, weights, env_seed=env_seed, explore=True, noise=0.1, rng=rng, learner=learner,
                         sample_rng=sample_rng)

    ep = config.episode_steps
    fill = -(-config.training.batch_size // ep) + 2  # whole episodes until updates run at every step (lagged: one more)
    try:
        episodes(1, fill)
        act, update, finish = _Timed(agent.act), _Timed(agent.update), _Timed(learner.finish)
        agent.act, agent.update, learner.finish = act, update, finish
        n_ep = -(-steps // ep)
        updates0 = agent.updates
        t0 = time.perf_counter()
        episodes(fill + 1, n_ep)
        wall = time.perf_counter() - t0
    finally:
        learner.close()
    n, updates = n_ep * ep, agent.updates - updates0
    # inline, the updates run inside the step; lagged, inside finish; process, finish waits for them
    waits = update.seconds if mode == "inline" else finish.seconds
    return {"steps_s": n / wall, "ratio": updates_per_round / update_every, "steps": n, "updates": updates,
            "env_step_ms": 1e3 * (wall - act.seconds - waits) / n, "act_ms": 1e3 * act.seconds / n,
            "update_ms": 1e3 * update.seconds / max(1, updates) if mode != "process" else None,
            "wait_ms": 1e3 * finish.seconds / n if mode == "process" else None}


def env_rate(env: UavCoverageEnv, steps: int, rng: np.random.Generator) -> tuple[float, dict[str, float]]:
    """Env steps per second of ``env`` alone (random actions; ``step`` plus ``state``, as training
    calls them) over ``steps`` steps, and the served users and PIS rays per step."""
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

    torch.set_num_threads(1)
    rng = np.random.default_rng(seed)
    config = scenario.config.planning
    env = UavCoverageEnv(scenario, config, coverage="pis")
    t0 = time.perf_counter()
    table = getattr(env.coverage.q_pred, "build", None)
    if table is not None:  # the LSTM-MDN's table: computed once per scenario run, not per step
        table()
    table_s = time.perf_counter() - t0
    n = 100 if quick else 1000
    env_rate(env, 20, rng)  # warm caches and compiled kernels
    env_s, _ = env_rate(env, n, rng)
    every = round(1 / REFERENCE_RATIO)
    steps = 40 if quick else 400
    ref = train_rate(env, every, 1, steps, seed, mode="process")
    inline = train_rate(env, every, 1, steps, seed, mode="inline")
    bench = train_rate(env, BENCHMARL_EVERY, 1, steps, seed, mode="process")
    own = train_rate(env, config.training.update_every, config.training.updates_per_round, steps, seed, mode=config.training.learner)
    floor = max(FLOOR_STEPS_S, 0.5 * env_s)
    return {
        "scenario": scenario.config.name, "uavs": len(env.possible_agents), "q_pred": env.pis_estimator,
        "q_pred_table_s": table_s if table is not None else None,
        "copies": 1, "env_steps_s": env_s, "train_steps_s": ref["steps_s"], "update_ratio": ref["ratio"],
        "learner": "process", "train_steps_s_inline": inline["steps_s"],
        "train_steps_s_benchmarl": bench["steps_s"], "update_ratio_benchmarl": bench["ratio"],
        "train_steps_s_config": own["steps_s"], "update_ratio_config": own["ratio"], "learner_config": config.training.learner,
        "env_step_ms": ref["env_step_ms"], "act_ms": ref["act_ms"], "wait_ms": ref["wait_ms"],
        "update_ms": inline["update_ms"], "env_step_ms_inline": inline["env_step_ms"],
        "timed_steps": ref["steps"], "updates": ref["updates"], "updates_config": own["updates"],
        "train_floor_steps_s": floor, "floor_met": bool(ref["steps_s"] >= floor),
        "million_steps_h": 1e6 / ref["steps_s"] / 3600.0, "load_average": round(os.getloadavg()[0], 2),
    }
