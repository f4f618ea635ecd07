"""MADDPG-BO: MADDPG whose hyperparameters are tuned by Bayesian optimisation (after Kumar et al. 2025).

Library: Optuna's ``GPSampler`` (Gaussian-process BO with a log-EI acquisition; Optuna >= 3.6),
chosen because Optuna is actively maintained, runs in memory with no database or server,
is seeded and deterministic, handles log-scaled and integer parameters natively, and its GP is
built on torch and scipy, which twin already depends on (bayes_opt would add scikit-learn;
BoTorch/Ax are heavier). Imported lazily: only MADDPG-BO needs it.

Search space: actor_lr, critic_lr in [1e-4, 3e-3] (log), tau in [1e-3, 5e-2] (log), noise_start
in [0.05, 0.5], batch_size in {64, 128, 256} (as an integer power of two). Budget: ``bo.trials``
trials, each a fresh MADDPG trained for ``bo.episodes`` episodes on the *fit* windows (the first
80 % of the training traffic; snapshot coverage, as for MADDPG; the warm-up capped at half the
trial so every trial learns), scored by its deterministic policy's mean reference utility on
``bo.eval_episodes`` *val* windows (the last 20 % of the training traffic, never trained on).
The best parameters then train the real run on all training windows.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinError
from twin.planning import PlanningConfig, replace_config

BO_KEYS = ("actor_lr", "critic_lr", "tau", "noise_start", "batch_size")
VAL_SEED_OFFSET = 9_000_011
"""Channel seeds of the validation episodes lie apart from the training episodes' seeds."""


def _suggest(trial: Any, base: PlanningConfig) -> dict[str, Any]:
    noise_start = trial.suggest_float("noise_start", 0.05, 0.5)
    return {
        "actor_lr": trial.suggest_float("actor_lr", 1e-4, 3e-3, log=True),
        "critic_lr": trial.suggest_float("critic_lr", 1e-4, 3e-3, log=True),
        "tau": trial.suggest_float("tau", 1e-3, 5e-2, log=True),
        "noise_start": noise_start,
        "noise_end": min(base.maddpg.noise_end, noise_start),
        "batch_size": 2 ** trial.suggest_int("log2_batch", 6, 8),
    }


def trial_config(config: PlanningConfig) -> PlanningConfig:
    """A trial's config: the warm-up shortened to half the trial's transitions when it would
    take more (a trial that never leaves its warm-up would rank untrained policies)."""
    steps = config.bo.episodes * config.episode_steps
    return replace_config(config, warmup_steps=min(config.training.warmup_steps, steps // 2),
                          critic_warmup_updates=min(config.maddpg.critic_warmup_updates, steps // 4))


def search(scenario: Any, config: PlanningConfig, seed: int, *,
           objective: Callable[[Any, PlanningConfig, int], float], failures: tuple[type[BaseException], ...] = (),
           trials_log: Path | None = None,
           on_trial: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run the BO search; returns the best config overrides (keys of :data:`BO_KEYS` + noise_end).

    ``objective(scenario, trial config, trial seed)`` scores one trial (the trainer's
    :func:`twin.planning.train.trial_utility`); an exception in ``failures`` scores it -inf."""
    try:
        import optuna
    except ModuleNotFoundError:
        raise TwinError("MADDPG-BO needs optuna; install it with 'pip install \"optuna>=3.6\"'") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.GPSampler(seed=seed, n_startup_trials=min(3, config.bo.trials))
    study = optuna.create_study(direction="maximize", sampler=sampler)
    if trials_log is not None:
        Path(trials_log).write_text("")

    def score(trial: Any) -> float:
        params = _suggest(trial, config)
        try:
            value = objective(scenario, replace_config(config, **params), seed * 1000 + trial.number)
        except failures:
            value = float("-inf")
        row = {"trial": trial.number, "value": value, **params}
        if trials_log is not None:
            with open(trials_log, "a") as f:
                f.write(json.dumps(row) + "\n")
        if on_trial is not None:
            on_trial(row)
        return value if np.isfinite(value) else -1e9

    study.optimize(score, n_trials=config.bo.trials)
    return _suggest(optuna.trial.FixedTrial(study.best_trial.params), config)
