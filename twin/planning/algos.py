"""The algorithm table: every planner ``twin train --algo`` knows, how to make it, and what it is.

One entry per name; every list of algorithms in the package (the CLI's choices, the learners, the
coverage check each trains with, the teachable learners, the paper's comparison grid) is read
from :data:`TABLE`, and :func:`make_env` / :func:`make_agent` build a run's env and planner from
it. Adding a planner is one entry here and its class.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from twin.errors import TwinError


def _maddpg(env: Any, config: Any, generator: Any) -> Any:
    from twin.planning.maddpg import Maddpg

    return Maddpg(len(env.possible_agents), env.obs_dim, env.state_dim, config, generator,
                  layout=env.scoring_layout)


def _sac(env: Any, config: Any, generator: Any) -> Any:
    from twin.planning.sac import Sac

    return Sac(len(env.possible_agents), env.obs_dim, env.state_dim, config, generator)


def _baseline(cls: str) -> Callable[[Any, Any, Any], Any]:
    def make(env: Any, config: Any, generator: Any) -> Any:
        from twin.planning import baselines

        return getattr(baselines, cls)(env)

    return make


def _predictive(score: str) -> Callable[[Any, Any, Any], Any]:
    def make(env: Any, config: Any, generator: Any) -> Any:
        from twin.planning.predictive import PredictivePlanner

        return PredictivePlanner(env, score=score, estimator=config.pis_estimator)

    return make


@dataclass(frozen=True)
class Algo:
    """One planner: ``make(env, config, generator)`` builds it; ``coverage`` is the env's Phi_cov
    check it trains and is evaluated with (pis | fa | snapshot); ``family`` maddpg | sac | planner;
    ``learns`` (a learner with a replay buffer); ``teachable`` (``planning.maddpg.teacher`` distils into
    it); ``privileged`` (reads the users' true positions); ``grid`` (a row of the paper's
    comparison, ``twin experiment paper``); :attr:`sections`, the sub-tables of ``[planning]`` it
    reads (what its run.json stores)."""

    name: str
    make: Callable[[Any, Any, Any], Any]
    family: str = "planner"
    coverage: str = "snapshot"
    learns: bool = False
    teachable: bool = False
    privileged: bool = False
    grid: bool = False

    @property
    def sections(self) -> tuple[str, ...]:
        if self.name == "maddpg-bo":
            return ("training", "maddpg", "bo")
        return {"maddpg": ("training", "maddpg"), "sac": ("training", "sac")}.get(self.family, ())


_ENTRIES = (
    Algo("maddpg-pis", _maddpg, "maddpg", "pis", learns=True, teachable=True, grid=True),
    Algo("maddpg-fa", _maddpg, "maddpg", "fa", learns=True, teachable=True, grid=True),
    Algo("maddpg", _maddpg, "maddpg", learns=True, teachable=True, grid=True),
    Algo("sac", _sac, "sac", learns=True, grid=True),
    Algo("maddpg-bo", _maddpg, "maddpg", learns=True, grid=True),
    Algo("kmeans", _baseline("KMeansPlanner"), privileged=True, grid=True),
    Algo("climb", _baseline("ClimbPlanner"), grid=True),
    Algo("hover", _baseline("HoverPlanner"), grid=True),
    Algo("random", _baseline("RandomPlanner"), grid=True),
    Algo("probe", _baseline("ProbePlanner")),
    Algo("ahead", _baseline("AheadPlanner")),
    Algo("oracle", _baseline("OraclePlanner"), privileged=True, grid=True),
    Algo("predictive", _predictive("pis"), grid=True),
    Algo("predictive-snapshot", _predictive("snapshot")),
    Algo("predictive-uniform", _predictive("uniform")),
)
TABLE: dict[str, Algo] = {a.name: a for a in _ENTRIES}
"""Name -> :class:`Algo`, in the order the CLI lists them."""
NAMES = tuple(TABLE)
LEARNERS = tuple(a.name for a in _ENTRIES if a.learns)
TEACHABLE = tuple(a.name for a in _ENTRIES if a.teachable)

def check_algo(algo: str) -> str:
    """``algo`` when the table has it; TwinError naming the choices otherwise."""
    if algo not in TABLE:
        raise TwinError(f"unknown algorithm {algo!r}; use one of {', '.join(NAMES)}")
    return algo


def make_env(scenario: Any, algo: str, config: Any, split: str = "train") -> Any:
    """The env for ``algo``: the coverage check its table entry trains with."""
    from twin.planning.env import UavCoverageEnv

    return UavCoverageEnv(scenario, config, split=split, coverage=TABLE[check_algo(algo)].coverage)


def make_agent(algo: str, env: Any, config: Any, seed: int) -> Any:
    """The learner (or planner) ``algo`` for ``env``; networks initialised from ``seed``."""
    entry = TABLE[check_algo(algo)]
    if config.maddpg.teacher != "none" and not entry.teachable:
        raise TwinError(f"planning.maddpg.teacher = {config.maddpg.teacher} distils into MADDPG's shared actor, which {algo} "
                        f"does not train that way; use --algo {' or '.join(TEACHABLE)} or teacher = none")
    import torch

    return entry.make(env, config, torch.Generator().manual_seed(int(seed)))


__all__ = ["Algo", "LEARNERS", "NAMES", "TABLE", "TEACHABLE", "check_algo", "make_agent", "make_env"]
