"""The episode loop, and the trace of what the env computed at every step.

:func:`episode` is the one episode loop: training (exploration, warm-up, a teacher, the learner's
cadence), evaluation, MADDPG-BO's trials and the benchmarks call it, and :func:`rollout` plays
it with a :class:`Trace` for ``twin record`` and ``twin view`` (:mod:`twin.planning.playback`);
its metric sums are per-step accumulators, so an untraced episode keeps nothing per step but the
Phi terms. Any planner with ``act(obs, state, *, noise, rng)`` plays: a learner (MADDPG, SAC,
...), a baseline, the predictive planner or a trained run's policy. A :class:`Trace` holds, per decision step (step 0 is the state after ``reset``): the UAV poses,
the users present, the association (serving UAV, SNR, load-shared rate, LoS at the instant,
covered), the coverage check of the served URLLC users (C's radius, the draws and their LoS,
P_f, std. error, Q_u), the Phi terms, the reward and the step's metrics. The recorder and the
viewer (:mod:`twin.viz`) draw a trace; they compute none of it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twin.coverage.estimators import Estimate
from twin.planning.env import UavCoverageEnv
from twin.planning.reward import utility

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
    check: Estimate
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
    """Play ``policy`` (deterministic: no exploration noise) on ``env`` for one episode (:func:`episode`).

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
    trace = Trace(env.scenario.config.name, name or getattr(policy, "name", type(policy).__name__),
                  env.coverage.method, env.pis_estimator, int(seed), int(env.world.stride),
                  float(env.world.traffic.dt), float(env.world.dt_s), float(env.world.user_height))
    episode(env, policy, weights, env_seed=int(seed), explore=False, noise=0.0, rng=rng, start=start, trace=trace)
    return trace


def episode(env: UavCoverageEnv, agent: Any, weights: Any, *, env_seed: int,
            explore: bool, noise: float, rng: np.random.Generator, learner: Any = None,
            sample_rng: np.random.Generator | None = None, start: int | None = None,
            on_step: Callable[[UavCoverageEnv], None] | None = None, teacher: Any = None,
            beta: float = 0.0, trace: Trace | None = None) -> tuple[dict[str, Any], np.ndarray]:
    """One episode; returns (metrics record, (T, 5) Phi terms). Learns when ``learner`` is given.

    ``explore`` samples the WeightNet's weights, uses uniform actions during the learner's warm-up
    and Gaussian action noise of std ``noise`` (SAC: samples its policy); without it the
    deterministic policy plays with the WeightNet's mean weights. With a ``teacher`` (a planner
    on the same env, DAgger) every step's transition carries the teacher's action at its state as
    its label, and the behaviour is the teacher's action with probability ``beta``, else the
    student's (no uniform warm-up actions). ``weights`` None: the config's fixed weights. With a
    ``trace`` every decision step's env values are appended to it (step 0: after the reset).

    This is the one episode loop: training, evaluation, MADDPG-BO's trials, the benchmarks,
    ``twin record`` and ``twin view`` (:func:`rollout`) all play through it.
    """
    obs, infos = env.reset(seed=env_seed, options={"start": start} if start is not None else None)
    if weights is not None:
        omega = weights.choose(env.state(), rng if explore else None)
        env.set_weights(omega)
        obs = env.observations()
    else:
        omega = env.omega.copy()
    state = env.state()
    agents = env.possible_agents
    m = len(agents)
    if trace is not None:
        info0 = infos[agents[0]]
        trace.steps.append(_step_trace(env, 0, np.full((m, 3), np.nan), info0["phi"], float("nan"), info0))
    if learner is not None:
        learner.episode(sample_rng)
    # counterfactual actions (planning.training.counterfactuals) from a stream of their own, so that the
    # episode's own draws do not depend on how many there are
    what_rng = np.random.default_rng([env_seed, 1])
    teacher_rng, pick_rng = np.random.default_rng([env_seed, 2]), np.random.default_rng([env_seed, 3])
    sums = dict.fromkeys(("reward", "throughput_mbps", "urllc_cr", "embb_cr", "energy_j", "jain", "q_u_rate",
                          "blocked", "detoured", "saturated", "edge"), 0.0)
    w = env.world
    lo, hi = np.array(w.bounds[:2]) + 1.0, np.array(w.bounds[2:]) - 1.0
    phis = []
    steps = 0
    while env.agents:
        o = np.stack([obs[a] for a in agents])
        warm = learner is not None and learner.warming_up
        label = None if teacher is None else teacher.act(o, state, noise=0.0, rng=teacher_rng)
        if label is not None and pick_rng.random() < beta:
            action = label
        elif warm and explore and teacher is None:
            action = rng.uniform(-1.0, 1.0, (m, 3))
        else:
            action = agent.act(o, state, noise=noise if explore else 0.0, rng=rng)
        obs, rewards, terms, truncs, infos = env.step({a: action[i].astype(np.float32) for i, a in enumerate(agents)})
        next_state = env.state()
        info = infos[agents[0]]
        if trace is not None:
            trace.steps.append(_step_trace(env, steps + 1, np.asarray(action, dtype=np.float64).reshape(m, 3),
                                           info["phi"], rewards[agents[0]], info))
        if on_step is not None:
            on_step(env)
        if learner is not None:
            done = float(terms[agents[0]])
            real = dict(obs=o, state=state, action=action, phi=info["phi"], omega=omega,
                        next_obs=np.stack([obs[a] for a in agents]), next_state=next_state, done=done)
            if label is not None:
                real.update(best_action=label, has_best=1.0)
            if explore and learner.config.training.counterfactuals:
                real = learner.what_ifs(env, real, what_rng)
            learner.observe(sample_rng, **real, last=not env.agents)
        state = next_state
        sums["reward"] += rewards[agents[0]]
        for k in ("throughput_mbps", "urllc_cr", "embb_cr", "energy_j", "jain", "q_u_rate", "blocked", "detoured"):
            sums[k] += info[k]
        sums["saturated"] += float((np.abs(action) >= 0.99).mean())
        sums["edge"] += float(((w.pos[:, :2] <= lo) | (w.pos[:, :2] >= hi)).any(1).mean())
        phis.append(info["phi"])
        steps += 1
    if learner is not None:
        learner.finish()
    phis_arr = np.asarray(phis)
    record = {
        "reward": sums["reward"],
        "throughput_mbps": sums["throughput_mbps"] / steps,
        "urllc_cr": sums["urllc_cr"] / steps,
        "embb_cr": sums["embb_cr"] / steps,
        "energy_kj": sums["energy_j"] / 1000.0,
        "jain": sums["jain"] / steps,
        "q_u_rate": sums["q_u_rate"] / steps,
        "blocked": sums["blocked"] / steps,
        "detoured": sums["detoured"] / steps,
        "saturated": sums["saturated"] / steps,
        "edge": sums["edge"] / steps,
        "utility": weights.utility(phis_arr, env.config.training.gamma) if weights is not None
        else utility(phis_arr, env.config.fixed_weights, env.config.training.gamma),
        "phi": phis_arr.mean(0).round(6).tolist(),
        "omega": np.round(omega, 6).tolist(),
        "steps": steps,
    }
    return record, phis_arr


__all__ = ["StepTrace", "Trace", "episode", "rollout"]
