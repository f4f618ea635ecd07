"""Multi-UAV planning: the PettingZoo env on the twin, the adaptive reward, MADDPG(-PIS), SAC, MADDPG-BO.

Layout (PettingZoo MPE's world / scenario / env split):

- :mod:`world`    UAV poses, flight dynamics, the traffic replay window (no rewards);
- :mod:`energy`   rotary-wing propulsion power (Zeng, Xu & Zhang 2019);
- :mod:`reward`   the five normalised Phi terms and the WeightNet;
- :mod:`env`      ``UavCoverageEnv`` (ParallelEnv) wiring world, radio, coverage and reward;
- :mod:`buffer`, :mod:`maddpg`, :mod:`sac`, :mod:`bo`, :mod:`heuristic`  the planners;
- :mod:`train`, :mod:`evaluate`, :mod:`report`, :mod:`commands`  runs, metrics and the CLI.

This module holds :class:`PlanningConfig`, the planning section of the configuration (frozen,
validated like every section of :mod:`twin.config`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from twin.config import _build, _f, to_dict
from twin.errors import TwinError

ALGOS = ("maddpg-pis", "maddpg", "sac", "maddpg-bo", "kmeans")
"""Planner names accepted by ``twin train --algo`` (kmeans: the non-learning centroid baseline)."""

TERMS = ("thr", "cov", "bal", "energy", "coll")
"""The reward components, in the order of every (5,) Phi / omega vector."""


@dataclass(frozen=True)
class PlanningConfig:
    """Planning: episodes, the reward, and the learners' hyperparameters."""

    episode_steps: int = _f(25, "decision steps per episode (25 x 10 s = 250 s of traffic)", lo=1, hi=100000)
    train_fraction: float = _f(0.75, "first share of the recorded traffic used for training windows; "
                               "evaluation windows lie in the rest [0-1]", lo=0.0, lo_open=True, hi=0.95)
    coverage: str = _f("pis", "Phi_cov source: pis (Algorithm 1 over the decision interval) | snapshot "
                       "(LoS at the decision instant only)", choices=("pis", "snapshot"))
    pis_estimator: str = _f("builtin", "PIS engine: builtin (this package's batched estimator) | coverage "
                            "(twin.coverage.estimators.pis with the same proposal)", choices=("builtin", "coverage"))
    grid_cells: int = _f(5, "egocentric observation grid: cells per side", lo=1, hi=32)
    grid_cell_m: float = _f(120.0, "egocentric observation grid cell size [m]", lo=1.0)
    state_cells: int = _f(6, "global-state density grid: cells per side (over the whole area)", lo=1, hi=64)
    building_clearance_m: float = _f(5.0, "a UAV keeps at least this far above any roof below it [m]", lo=0.0)
    snr_min_db: float = _f(0.0, "a served user counts as covered when its LoS link has at least this SNR [dB]",
                           lo=-50.0, hi=60.0)
    dense_substeps: int = _f(4, "coverage_gap: points per trajectory sample along the true path", lo=1, hi=100)
    # reward
    weights: str = _f("adaptive", "reward weights: adaptive (WeightNet) | fixed", choices=("adaptive", "fixed"))
    w_thr: float = _f(0.3, "fixed weight (and reference utility weight) of Phi_thr", lo=0.0)
    w_cov: float = _f(0.3, "fixed weight of Phi_cov", lo=0.0)
    w_bal: float = _f(0.15, "fixed weight of Phi_bal", lo=0.0)
    w_energy: float = _f(0.15, "fixed weight of Phi_energy", lo=0.0)
    w_coll: float = _f(0.1, "fixed weight of Phi_coll", lo=0.0)
    d_shift_m: float = _f(350.0, "Phi_coll: pair distance d_shift where the term peaks [m]", lo=0.0)
    k_scale_m: float = _f(150.0, "Phi_coll: decay length k_scale [m]", lo=0.0, lo_open=True)
    weight_lr: float = _f(3e-3, "WeightNet learning rate", lo=0.0, lo_open=True, hi=1.0)
    weight_sigma: float = _f(0.5, "WeightNet exploration: std of the Gaussian on its logits", lo=0.0, lo_open=True)
    # learners
    gamma: float = _f(0.95, "discount factor", lo=0.0, hi=1.0)
    tau: float = _f(0.01, "target network soft-update rate", lo=0.0, lo_open=True, hi=1.0)
    actor_lr: float = _f(1e-3, "actor learning rate", lo=0.0, lo_open=True, hi=1.0)
    critic_lr: float = _f(1e-3, "critic learning rate", lo=0.0, lo_open=True, hi=1.0)
    hidden: int = _f(64, "hidden units per layer (two layers) of actors and critics", lo=4, hi=4096)
    batch_size: int = _f(128, "minibatch size", lo=1, hi=65536)
    buffer_size: int = _f(50000, "replay buffer capacity [transitions]", lo=1, hi=10_000_000)
    warmup_steps: int = _f(500, "uniform-random actions and no updates for this many first transitions", lo=0)
    update_every: int = _f(1, "one gradient update of every network per this many env steps", lo=1, hi=1000)
    noise_start: float = _f(0.3, "Gaussian exploration std at episode 1 (fraction of the action bound)", lo=0.0)
    noise_end: float = _f(0.05, "exploration std after the decay", lo=0.0)
    noise_decay_episodes: int = _f(1000, "episodes of linear noise decay", lo=1)
    sac_alpha_lr: float = _f(1e-3, "SAC entropy-temperature learning rate", lo=0.0, lo_open=True, hi=1.0)
    bo_trials: int = _f(8, "MADDPG-BO: Bayesian-optimisation trials", lo=1, hi=1000)
    bo_episodes: int = _f(15, "MADDPG-BO: training episodes per trial", lo=1, hi=100000)
    checkpoint_every: int = _f(50, "write a checkpoint every this many episodes", lo=1)

    @property
    def fixed_weights(self) -> tuple[float, float, float, float, float]:
        """(5,) fixed weights normalised to sum to 1 (order of :data:`TERMS`)."""
        w = (self.w_thr, self.w_cov, self.w_bal, self.w_energy, self.w_coll)
        s = sum(w)
        return tuple(x / s for x in w)  # type: ignore[return-value]


def planning_config(data: dict[str, Any] | None = None, *, origin: str = "planning", **kwargs: Any) -> PlanningConfig:
    """A validated PlanningConfig from plain data (a ``[planning]`` TOML table) and/or keyword overrides.

    Unknown keys, wrong types and out-of-range values raise TwinError naming the key.
    """
    merged = {**(data or {}), **kwargs}
    cfg = _build(PlanningConfig, merged, origin)
    if cfg.w_thr + cfg.w_cov + cfg.w_bal + cfg.w_energy + cfg.w_coll <= 0:
        raise TwinError(f"{origin}: the fixed weights w_thr..w_coll are all 0; give at least one a positive value")
    if cfg.noise_end > cfg.noise_start:
        raise TwinError(f"{origin}: noise_end ({cfg.noise_end}) > noise_start ({cfg.noise_start}); "
                        "make the exploration noise decay")
    return cfg


def load_pilot(run_dir: Any, scenario: Any) -> Any:
    """A trained run as a ``twin.viz`` pilot (see :class:`twin.planning.evaluate.TrainedPilot`)."""
    from twin.planning.evaluate import load_pilot as _load

    return _load(run_dir, scenario)


def config_dict(cfg: PlanningConfig) -> dict[str, Any]:
    """The config as plain data (what run.json stores)."""
    return to_dict(cfg)


def replace_config(cfg: PlanningConfig, **kwargs: Any) -> PlanningConfig:
    """A validated copy of ``cfg`` with some fields changed."""
    return planning_config({**to_dict(cfg), **kwargs})


__all__ = ["ALGOS", "TERMS", "PlanningConfig", "planning_config", "config_dict", "replace_config", "load_pilot"]
