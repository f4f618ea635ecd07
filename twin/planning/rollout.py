"""One rollout: a policy plays the env, and the trace keeps what the env computed at every step.

Any planner with ``act(obs, state, *, noise, rng)`` plays: a learner (MADDPG, SAC, ...), a
baseline of :mod:`twin.planning.baselines` or the oracle (the :data:`twin.planning.ALGOS`
registry, :func:`planner`), or a trained run's policy (:func:`policy_of_run`). A
:class:`Trace` holds, per decision step (step 0 is the state after ``reset``): the UAV poses,
the users present, the association (serving UAV, SNR, load-shared rate, LoS at the instant,
covered), the coverage check of the served URLLC users (C's radius, the draws and their LoS,
P_f, std. error, Q_u), the Phi terms, the reward and the step's metrics. The recorder and the
viewer (:mod:`twin.viz`) draw a trace; they compute none of it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twin.coverage.check import Check
from twin.errors import TwinError
from twin.planning import ALGOS, PlanningConfig, replace_config
from twin.planning.env import UavCoverageEnv

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StepTrace:
    """The env at decision step ``k`` (n users present, m UAVs, c checked URLLC users).

    sample: traffic sample (store step); t_s [s]; uavs (m, 3) [m]: the waypoints; action (m, 3):
    the actions that flew the UAVs there (NaN at k = 0); users (n,) store columns; xy (n, 2) [m];
    urllc (n,) bool; serving (n,) UAV, -1 unserved; snr_db (n,); rate_bps (n,); los (n,) LoS to
    the serving UAV; covered (n,); checked (c,) rows of ``users`` in the check's order; check:
    their coverage check; phi (5,); reward (NaN at k = 0); metrics: the step's info numbers.
    """

    k: int
    sample: int
    t_s: float
    uavs: np.ndarray
    action: np.ndarray
    users: np.ndarray
    xy: np.ndarray
    urllc: np.ndarray
    serving: np.ndarray
    snr_db: np.ndarray
    rate_bps: np.ndarray
    los: np.ndarray
    covered: np.ndarray
    checked: np.ndarray
    check: Check
    phi: np.ndarray
    reward: float
    metrics: dict[str, float]


@dataclass
class Trace:
    """A rollout: what played, on what, and the env's values at every decision step."""

    scenario: str
    policy: str
    coverage: str  # the env's coverage check: pis | fa | uniform | snapshot
    q_pred: str  # mdn | builtin | coverage | none
    seed: int
    stride: int  # traffic samples per decision step
    sample_dt_s: float  # traffic sample period [s]
    interval_s: float  # decision interval [s]
    user_height_m: float
    steps: list[StepTrace] = field(default_factory=list)

    def p_fail(self, user: int) -> tuple[np.ndarray, np.ndarray]:
        """(decision steps, P_f) of one user (store column) where the env checked it."""
        ks, ps = [], []
        for st in self.steps:
            hit = np.flatnonzero(st.users[st.checked] == user)
            if hit.size:
                ks.append(st.k)
                ps.append(float(st.check.p_fail[hit[0]]))
        return np.asarray(ks, dtype=np.int64), np.asarray(ps, dtype=np.float64)


def _step_trace(env: UavCoverageEnv, k: int, action: np.ndarray, phi: np.ndarray, reward: float,
                metrics: dict[str, Any]) -> StepTrace:
    w, svc = env.world, env.service
    u = svc.users
    return StepTrace(k, int(w.sample), float(w.traffic.times[w.sample]), w.pos.copy(), action, u.index.copy(),
                     u.xyz[:, :2].copy(), u.urllc.copy(), svc.uav.copy(), svc.snr_db.copy(), svc.rate_bps.copy(),
                     svc.los.copy(), svc.covered.copy(), svc.checked.copy(), svc.check, np.asarray(phi, np.float64),
                     float(reward), {key: float(v) for key, v in metrics.items() if key != "phi"})


def rollout(env: UavCoverageEnv, policy: Any, *, seed: int, start: int | None = None, weights: Any = None,
            name: str | None = None, rng: np.random.Generator | None = None) -> Trace:
    """Play ``policy`` (deterministic: no exploration noise) on ``env`` for one episode.

    Args:
        env: the env (its config fixes the episode length and the coverage check).
        policy: anything with ``act(obs (m, d), state, *, noise, rng) -> (m, 3)`` actions.
        seed: the env's seed (window, poses, fading, coverage draws).
        start: the window's first traffic sample (default: drawn from ``seed``).
        weights: a WeightNet (:class:`twin.planning.reward.AdaptiveWeights`) whose mean weights set
            omega for the episode (default: the config's fixed weights).
        name: the policy's name in the trace (default: its ``name`` attribute or class).
        rng: the policy's generator (default: one from ``seed``).
    Same arguments, same trace.
    """
    rng = rng if rng is not None else np.random.default_rng([int(seed), 1])
    obs, infos = env.reset(seed=int(seed), options={"start": int(start)} if start is not None else None)
    if weights is not None:
        env.set_weights(weights.choose(env.state(), None))
        obs = env.observations()
    agents = env.possible_agents
    m = len(agents)
    info0 = infos[agents[0]]
    cov = env.coverage.method
    trace = Trace(env.scenario.config.name, name or getattr(policy, "name", type(policy).__name__), cov,
                  env.pis_estimator, int(seed), int(env.world.stride), float(env.world.traffic.dt),
                  float(env.world.dt_s), float(env.world.user_height))
    trace.steps.append(_step_trace(env, 0, np.full((m, 3), np.nan), info0["phi"], float("nan"), info0))
    state = env.state()
    k = 0
    while env.agents:
        action = np.asarray(policy.act(np.stack([obs[a] for a in agents]), state, noise=0.0, rng=rng),
                            dtype=np.float64).reshape(m, 3)
        obs, rewards, _, _, infos = env.step({a: action[i].astype(np.float32) for i, a in enumerate(agents)})
        state = env.state()
        k += 1
        info = infos[agents[0]]
        trace.steps.append(_step_trace(env, k, action, info["phi"], rewards[agents[0]], info))
    return trace


def planner(algo: str, env: UavCoverageEnv, seed: int = 0) -> Any:
    """The planner ``algo`` of :data:`twin.planning.ALGOS` for ``env`` (a learner untrained)."""
    if algo not in ALGOS:
        raise TwinError(f"unknown algorithm {algo!r}; use one of {', '.join(ALGOS)}")
    from twin.planning.train import make_agent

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
    from twin.planning.train import COVERAGE

    if isinstance(steps, bool) or not isinstance(steps, int) or steps <= 0:
        raise TwinError(f"--steps {steps!r} is not allowed; give a positive number of decision steps")
    weights, name = None, None
    config = scenario.config.planning
    if run_dir is not None:
        algo, policy, weights, name = policy_of_run(run_dir, scenario)
        coverage = coverage or COVERAGE.get(algo, "snapshot")
    coverage = coverage or "pis"
    env = fitting_env(scenario, config, coverage, steps)
    if run_dir is None:
        policy = planner(algo, env, seed)
    else:
        if hasattr(policy, "env"):  # a planner reads the world of the env it plays
            policy.env = env
    return rollout(env, policy, seed=seed, start=int(env.world.eval_starts(1)[0]), weights=weights, name=name)


__all__ = ["StepTrace", "Trace", "fitting_env", "planner", "play", "policy_of_run", "rollout"]
