"""What ``twin record`` and ``twin view`` play: one traced episode of a planner or a trained run's policy.

:func:`play` picks the env (:func:`fitting_env`: the held-out traffic when it is long enough), the
policy (:func:`planner` from the algorithm table, or :func:`policy_of_run` from a run folder) and
returns :func:`twin.planning.rollout.rollout`'s :class:`twin.planning.rollout.Trace`.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinError
from twin.planning import PlanningConfig, replace_config
from twin.planning.algos import make_agent
from twin.planning.env import UavCoverageEnv
from twin.planning.rollout import Trace, rollout

log = logging.getLogger(__name__)


def planner(algo: str, env: UavCoverageEnv, seed: int = 0) -> Any:
    """The planner ``algo`` of :data:`twin.planning.algos.TABLE` for ``env`` (a learner untrained)."""
    return make_agent(algo, env, env.config, seed)


def fitting_env(scenario: Any, config: PlanningConfig, coverage: str, steps: int) -> UavCoverageEnv:
    """An env of ``steps`` decision steps on the held-out traffic, else on the training traffic,
    else on as many steps as the training part holds (with a warning)."""
    for split in ("eval", "train"):
        try:
            return UavCoverageEnv(scenario, replace_config(config, episode_steps=int(steps)), split=split,
                                  coverage=coverage)
        except TwinError:
            continue
    tr = scenario.traffic
    stride = UavCoverageEnv(scenario, replace_config(config, episode_steps=1), coverage="snapshot").world.stride
    most = int(np.floor(config.train_fraction * (tr.n_steps - 1))) // stride - 1
    if most < 1:
        raise TwinError(f"the traffic of {scenario.config.name} holds no whole decision step; record longer traffic")
    log.warning("the traffic holds %d decision steps in one window; playing %d instead of %d", most, most, steps)
    return UavCoverageEnv(scenario, replace_config(config, episode_steps=most), split="train", coverage=coverage)


def policy_of_run(run_dir: str | Path, scenario: Any) -> tuple[str, Any, Any, str]:
    """(algo, policy, WeightNet, name) of a ``twin train`` run's latest checkpoint."""
    from twin.planning.evaluate import load_policy

    run, env, agent, weights, ckpt = load_policy(run_dir, scenario, split="train")
    return run["algo"], agent, weights, f"{run['algo']} policy ({Path(run_dir).name}/{ckpt.name})"


def play(scenario: Any, steps: int, *, run_dir: str | Path | None = None, algo: str = "kmeans",
         coverage: str | None = None, seed: int = 0) -> Trace:
    """One traced episode of ``steps`` decision steps: a trained run's policy (``run_dir``) or the
    planner ``algo``, on an env with the ``coverage`` check (default: the run's own check, or pis),
    over the first window of the held-out traffic (of the training traffic when that is short)."""
    from twin.planning.algos import TABLE

    if isinstance(steps, bool) or not isinstance(steps, int) or steps <= 0:
        raise TwinError(f"--steps {steps!r} is not allowed; give a positive number of decision steps")
    weights, name = None, None
    config = scenario.config.planning
    if run_dir is not None:
        algo, policy, weights, name = policy_of_run(run_dir, scenario)
        coverage = coverage or TABLE[algo].coverage
    coverage = coverage or "pis"
    env = fitting_env(scenario, config, coverage, steps)
    if run_dir is None:
        policy = planner(algo, env, seed)
    else:
        if hasattr(policy, "env"):  # a planner reads the world of the env it plays
            policy.env = env
    return rollout(env, policy, seed=seed, start=int(env.world.eval_starts(1)[0]), weights=weights, name=name)


__all__ = ["fitting_env", "planner", "play", "policy_of_run"]
