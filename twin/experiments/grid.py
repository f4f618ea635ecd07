"""The grid of runs behind `twin experiment paper`: one Job per (scenario, method, config, seed)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from twin.errors import TwinError
from twin.planning.algos import TABLE

METHODS = tuple(a.name for a in TABLE.values() if a.grid)
"""The comparison: the paper's method, its three baselines, and the non-learning planners that frame
them (twin.planning.baselines; kmeans and oracle read true user positions)."""
PLANNERS = tuple(a.name for a in TABLE.values() if a.grid and not a.learns)
"""Methods that do not learn: one episode stands for their run (k-means' altitude sweep runs first)."""

ABLATION = (  # (label, coverage alpha, samples N): the paper's Effect of PIS Parameters table
    ("PIS alpha=0.6, N=100", 0.6, 100),
    ("PIS alpha=0.9, N=100", 0.9, 100),
    ("PIS alpha=0.3, N=100", 0.3, 100),
    ("Uniform N=1000", 0.0, 1000),
)


@dataclass(frozen=True)
class Budget:
    """How much each run trains and is evaluated."""

    name: str
    episodes: int  # training episodes per learning run
    eval_episodes: int  # held-out evaluation windows per run
    planning: dict[str, Any] = field(default_factory=dict)  # [planning] overrides for every run


BUDGETS = {
    # smoke: seconds per run, for tests and a first look at the pipeline (numbers mean nothing)
    "smoke": Budget("smoke", episodes=2, eval_episodes=1,
                    planning={"episode_steps": 2, "warmup_steps": 2, "batch_size": 8, "bo.trials": 2,
                              "bo.episodes": 1, "checkpoint_every": 1}),
    # small: rung 3's budget for every learner (run time in docs/EXPERIMENTS.md)
    # (10 held-out windows, as `twin experiment ladder`: 5 overlapping windows left ~3 points of window
    # noise in one seed's URLLC CR on manhattan)
    "small": Budget("small", episodes=250, eval_episodes=10,
                    planning={"bo.trials": 3, "bo.episodes": 25}),
    # full: the paper's 2000 episodes
    "full": Budget("full", episodes=2000, eval_episodes=20, planning={}),
}


@dataclass(frozen=True)
class Job:
    """One run: train ``algo`` on ``scenario`` with ``seed`` and evaluate it."""

    group: str  # "comparison" | "ablation" | "rung<K>" (the learnability ladder's)
    scenario: str
    algo: str
    seed: int
    episodes: int
    eval_episodes: int
    label: str = ""
    coverage: dict[str, Any] = field(default_factory=dict)  # [coverage] overrides (alpha, samples)
    planning: dict[str, Any] = field(default_factory=dict)  # [planning] overrides
    eval_coverage: str | None = None
    """Score the run under this coverage check (``twin evaluate --coverage``); None: its own."""
    interval_s: float | None = None
    """Train and score at this decision interval [s] (:func:`twin.scenario.with_interval`); None: the
    scenario's own."""

    @property
    def id(self) -> str:
        """A stable, file-name-safe id: group, scenario, label/algo, seed and a short hash."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        tag = (self.label or self.algo).lower().replace(" ", "").replace(",", "_").replace("=", "")
        scn = Path(self.scenario).stem if self.scenario.endswith(".toml") else self.scenario
        return f"{self.group}-{scn}-{tag}-s{self.seed}-{hashlib.sha256(blob).hexdigest()[:8]}"

    def to_dict(self) -> dict[str, Any]:
        """The fields, ``eval_coverage`` and ``interval_s`` only when set: a job that scores by its
        own check at its scenario's interval has the id and digest of the fields it sets."""
        d = asdict(self)
        for key in ("eval_coverage", "interval_s"):
            if d[key] is None:
                del d[key]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Job:
        return cls(**d)


def paper_grid(scenario: str, others: str | list[str] | None, budget: str, seeds: int,
               interval_s: float | None = None) -> list[Job]:
    """The comparison on ``scenario`` and on each of ``others`` (one name or several), and the PIS
    ablation on ``scenario``; at decision interval ``interval_s`` (None: each scenario's own), with
    the budget's episodes scaled so that every learner takes as many env steps as at the scenario's
    own interval (episodes keep their length in seconds, so they have fewer, longer steps)."""
    if budget not in BUDGETS:
        raise TwinError(f"unknown budget {budget!r}; use one of {', '.join(BUDGETS)}")
    if seeds < 1:
        raise TwinError(f"--seeds {seeds} is not allowed; give at least 1 seed")
    if interval_s is not None and not interval_s > 0:  # (not a multiple of the store's step: with_interval says)
        raise TwinError(f"--interval {interval_s:g}: the decision interval must be positive; give a multiple of the "
                        "store's step, e.g. --interval 60")
    b = BUDGETS[budget]
    jobs: list[Job] = []
    names = [others] if isinstance(others, str) else list(others or [])
    for scn in dict.fromkeys([scenario] + [n for n in names if n]):  # in order, each once
        episodes = b.episodes if interval_s is None else same_steps(scn, b, interval_s)
        for algo in METHODS:
            for s in range(1 if algo in PLANNERS else seeds):  # planners are deterministic in evaluation
                jobs.append(Job("comparison", scn, algo, s, 1 if algo in PLANNERS else episodes,
                                b.eval_episodes, planning=dict(b.planning), interval_s=interval_s))
    episodes = b.episodes if interval_s is None else same_steps(scenario, b, interval_s)
    for label, alpha, n in ABLATION[1:]:  # alpha = 0.6, N = 100 is the comparison's maddpg-pis run
        for s in range(seeds):
            jobs.append(Job("ablation", scenario, "maddpg-pis", s, episodes, b.eval_episodes, label=label,
                            coverage={"alpha": alpha, "samples": n}, planning=dict(b.planning),
                            interval_s=interval_s))
    return jobs


def same_steps(scenario: str, budget: Budget, interval_s: float) -> int:
    """Training episodes at ``interval_s`` that take as many env steps as ``budget.episodes`` at the
    scenario's own interval (its config only; nothing is built)."""
    from twin.config import load_config
    from twin.scenario import resolve

    cfg = load_config(resolve(scenario))
    steps = int(budget.planning.get("episode_steps", cfg.planning.episode_steps))
    at = max(1, int(round(steps * cfg.uavs.decision_interval_s / float(interval_s))))
    return max(1, -(-budget.episodes * steps // at))


def grid_digest(jobs: list[Job]) -> str:
    """A hash of the whole grid: an output folder belongs to exactly one grid."""
    return hashlib.sha256(json.dumps([j.to_dict() for j in jobs], sort_keys=True).encode()).hexdigest()[:16]
