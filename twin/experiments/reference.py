"""`twin experiment reference [SCENARIO] [--json]`: TorchRL's MADDPG on the coverage game, beside the in-house learner.

A maintained library's MADDPG, set up as TorchRL's multi-agent DDPG tutorial sets it up, trained
with the budget and hyperparameters of the learnability ladder's rung 3 (``twin experiment ladder``)
and scored like ``twin evaluate``. The hyperparameters are read from the scenario's
:class:`~twin.config.PlanningConfig` (with ``weights = "fixed"``) at run time:

- ``torchrl.envs.PettingZooWrapper`` around ``UavCoverageEnv(..., coverage="snapshot")`` with one
  group holding every UAV and the global state returned (``return_state``);
- actor: ``MultiAgentMLP`` (shared parameters, decentralised: each UAV its own observation),
  two hidden layers of ``hidden`` ReLU units, into a ``ProbabilisticActor`` with a ``TanhDelta``
  distribution over the action box (deterministic);
- critic: ``MultiAgentMLP`` (shared parameters, centralised: every UAV's observation and action);
- exploration: ``AdditiveGaussianModule``, std from ``noise_start`` to ``noise_end`` over
  ``noise_decay_episodes`` episodes (stepped once per collected episode, so it is constant
  within an episode), actions projected onto the box; the first ``warmup_steps`` frames are
  uniform random actions (the collector's ``init_random_frames``);
- ``DDPGLoss`` (l2 value loss, target critic, TD(0) with ``gamma``), ``SoftUpdate`` with ``tau``,
  Adam with ``actor_lr`` / ``critic_lr``, gradient norms clipped at ``grad_clip``;
- a ``ReplayBuffer`` of ``buffer_size`` frames, minibatches of ``batch_size``; one update (actor
  and critic) per ``update_every`` frames after the warm-up, run after each collected episode.

The glue: the wrapper builds its info spec from the infos ``reset`` returns, and the env's
``step`` infos carry more keys (``phi``, the metrics), which the wrapper cannot place; the
training env therefore returns empty infos (nothing of them is learned from).

Each trained policy then plays the ladder's held-out evaluation windows (``EVAL_EPISODES``) with its
channel seeds (``EVAL_SEED``), deterministically, through ``play_episode``. Reported per seed
and as mean and 95 % Student-t interval over the seeds (:func:`twin.experiments.writeup.mean_ci`):
``urllc_cr``, ``utility``, ``reward``, ``saturated``, ``edge``, ``blocked`` (and the other ``twin
evaluate`` metrics of a record), plus
``action_std`` (std of every action component over the evaluation states, averaged: 0 for a
policy that collapsed to a constant action) and ``distinct_actions`` (share of distinct joint
actions over the evaluation states). ``--quick`` trains 2 episodes per seed with a warm-up of
one episode (a smoke test, not a figure).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from typing import Any

import numpy as np

from twin.errors import TwinError
from twin.experiments.ladder import EVAL_EPISODES  # the ladder's held-out windows: rung 3's yardstick

SEEDS = (0, 1, 2)
EPISODES = 250
GROUP = "uavs"
METRICS = ("urllc_cr", "utility", "reward", "saturated", "edge", "blocked", "throughput_mbps", "embb_cr", "jain",
           "energy_kj", "q_u_rate", "action_std", "distinct_actions", "uav_action_spread")


def require_torchrl(command: str) -> None:
    """One line naming the install when TorchRL (``twin[reference]``) is missing for ``command``."""
    try:
        import tensordict  # noqa: F401
        import torchrl  # noqa: F401
    except ModuleNotFoundError:
        raise TwinError(f"twin experiment {command} needs TorchRL; pip install 'twin[reference]'") from None


def _interval(values: list[float]) -> dict[str, Any]:
    """Mean and 95 % Student-t interval of ``values``."""
    from twin.experiments.writeup import mean_ci

    mean, half = mean_ci(values)
    half = 0.0 if not np.isfinite(half) else half
    return {"mean": round(mean, 6), "ci95": [round(mean - half, 6), round(mean + half, 6)]}


def _env_class() -> type:
    from twin.planning.env import UavCoverageEnv

    class InfolessEnv(UavCoverageEnv):
        """The env with empty infos (PettingZooWrapper specs infos from ``reset`` only)."""

        def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
            obs, _ = super().reset(seed=seed, options=options)
            return obs, {a: {} for a in self.agents}

        def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
            obs, rewards, terms, truncs, _ = super().step(actions)
            return obs, rewards, terms, truncs, {a: {} for a in rewards}

    return InfolessEnv


def _build(env: Any, cfg: Any, m: int, obs_dim: int) -> tuple[Any, Any, Any]:
    """(policy, exploration policy, DDPG loss) as TorchRL's multi-agent DDPG tutorial builds them."""
    import torch
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.modules import AdditiveGaussianModule, MultiAgentMLP, ProbabilisticActor, TanhDelta
    from torchrl.objectives import DDPGLoss, ValueEstimators

    spec = env.full_action_spec_unbatched[GROUP, "action"]
    actor_net = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=spec.shape[-1], n_agents=m, centralized=False,
                              share_params=True, depth=2, num_cells=cfg.training.hidden, activation_class=torch.nn.ReLU)
    policy = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "param")]),
        spec=spec, in_keys=[(GROUP, "param")], out_keys=[(GROUP, "action")], distribution_class=TanhDelta,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high}, return_log_prob=False)
    noise = AdditiveGaussianModule(spec=spec, annealing_num_steps=cfg.maddpg.noise_decay_episodes * cfg.episode_steps,
                                   action_key=(GROUP, "action"), sigma_init=float(cfg.maddpg.noise_start),
                                   sigma_end=float(min(cfg.maddpg.noise_end, cfg.maddpg.noise_start)))
    explore = TensorDictSequential(policy, noise)
    critic_net = MultiAgentMLP(n_agent_inputs=obs_dim + spec.shape[-1], n_agent_outputs=1, n_agents=m,
                               centralized=True, share_params=True, depth=2, num_cells=cfg.training.hidden,
                               activation_class=torch.nn.ReLU)
    critic = TensorDictSequential(
        TensorDictModule(lambda obs, action: torch.cat([obs, action], dim=-1),
                         in_keys=[(GROUP, "observation"), (GROUP, "action")], out_keys=[(GROUP, "obs_action")]),
        TensorDictModule(critic_net, in_keys=[(GROUP, "obs_action")], out_keys=[(GROUP, "state_action_value")]))
    loss = DDPGLoss(actor_network=policy, value_network=critic, delay_value=True, loss_function="l2")
    loss.set_keys(state_action_value=(GROUP, "state_action_value"), reward=(GROUP, "reward"),
                  done=(GROUP, "done"), terminated=(GROUP, "terminated"))
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.training.gamma)
    return policy, explore, loss


def train_one(scenario: Any, cfg: Any, seed: int, episodes: int, *, log: Any = None) -> dict[str, Any]:
    """Train TorchRL's MADDPG for ``episodes`` episodes; returns the policy and training figures."""
    import torch
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, RandomSampler, ReplayBuffer
    from torchrl.envs import PettingZooWrapper
    from torchrl.objectives import SoftUpdate

    torch.manual_seed(seed)
    base = _env_class()(scenario, cfg, split="train", coverage="snapshot")
    m = len(base.possible_agents)
    env = PettingZooWrapper(base, return_state=True, group_map={GROUP: list(base.possible_agents)},
                            categorical_actions=False, seed=seed)
    policy, explore, loss = _build(env, cfg, m, base.obs_dim)
    updater = SoftUpdate(loss, tau=cfg.training.tau)
    optimisers = {"loss_actor": torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=cfg.training.actor_lr),
                  "loss_value": torch.optim.Adam(loss.value_network_params.flatten_keys().values(),
                                                 lr=cfg.training.critic_lr)}
    steps = cfg.episode_steps
    collector = Collector(env, explore, frames_per_batch=steps, total_frames=episodes * steps,
                          init_random_frames=cfg.training.warmup_steps, auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(cfg.training.buffer_size), sampler=RandomSampler(),
                          batch_size=cfg.training.batch_size)
    frames = updates = 0
    returns, losses = [], {"loss_actor": [], "loss_value": []}
    t0 = time.perf_counter()
    for batch in collector:
        data = batch.reshape(-1)
        buffer.extend(data)
        frames += data.numel()
        returns.append(float(data["next", GROUP, "reward"][:, 0].sum()))
        due = (frames // cfg.training.update_every - cfg.training.warmup_steps // cfg.training.update_every) * cfg.training.updates_per_round \
            if frames > cfg.training.warmup_steps else 0
        while updates < due and len(buffer) >= cfg.training.batch_size:
            vals = loss(buffer.sample())
            for name in ("loss_actor", "loss_value"):
                opt = optimisers[name]
                vals[name].backward()
                if cfg.training.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(opt.param_groups[0]["params"], cfg.training.grad_clip)
                opt.step()
                opt.zero_grad()
                losses[name].append(float(vals[name].detach()))
            updater.step()
            updates += 1
        explore[-1].step(data.numel())
        collector.update_policy_weights_()
        if log is not None and len(returns) % 25 == 0:
            log(f"seed {seed}: episode {len(returns)}/{episodes}, return {np.mean(returns[-25:]):.3f}, "
                f"updates {updates}, sigma {float(explore[-1].sigma):.3f}, {time.perf_counter() - t0:.0f} s")
    collector.shutdown()
    tail = {k: round(float(np.mean(v[-100:])), 6) if v else None for k, v in losses.items()}
    return {"policy": policy, "episodes": len(returns), "frames": frames, "updates": updates,
            "train_return_last25": round(float(np.mean(returns[-25:])), 6), "losses_last100": tail,
            "sigma_end": round(float(explore[-1].sigma), 6), "train_s": round(time.perf_counter() - t0, 1)}


class TorchRLPilot:
    """A TorchRL policy behind the ``act(obs, state, *, noise, rng) -> (m, 3)`` of the in-house agents;
    deterministic (``noise`` is ignored); keeps every action it returns in ``actions``."""

    learns = False

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.actions: list[np.ndarray] = []

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        o = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
        td = TensorDict({GROUP: TensorDict({"observation": o}, batch_size=[o.shape[0]])}, batch_size=[])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            a = self.policy(td).get((GROUP, "action")).numpy().astype(np.float64)
        self.actions.append(a.copy())
        return a


def action_stats(actions: list[np.ndarray]) -> dict[str, Any]:
    """The spread of a policy's (m, 3) actions over the evaluation states (the module doc's
    ``action_std``, ``distinct_actions``, ``uav_action_spread``), their range and mean."""
    acts = np.stack(actions)  # (N, m, 3)
    flat = np.round(acts.reshape(len(acts), -1), 4)
    return {"action_std": float(acts.std(axis=0).mean()),
            "distinct_actions": float(len(np.unique(flat, axis=0)) / len(flat)),
            "uav_action_spread": float(acts.std(axis=1).mean()) if acts.shape[1] > 1 else 0.0,
            "action_min": float(acts.min()), "action_max": float(acts.max()),
            "action_mean": np.round(acts.reshape(-1, acts.shape[-1]).mean(0), 4).tolist()}


def evaluate_policy(scenario: Any, cfg: Any, policy: Any, episodes: int = EVAL_EPISODES) -> dict[str, Any]:
    """``twin evaluate``'s windows and channel seeds, the deterministic ``policy``; the metrics means."""
    import torch

    from twin.planning.env import UavCoverageEnv
    from twin.planning.evaluate import EVAL_SEED
    from twin.planning.reward import AdaptiveWeights
    from twin.planning.train import play_episode

    env = UavCoverageEnv(scenario, cfg, split="eval", coverage="snapshot")
    weights = AdaptiveWeights(env.state_dim, cfg, torch.Generator().manual_seed(0))
    pilot = TorchRLPilot(policy)
    records = []
    starts = [int(s) for s in env.world.eval_starts(episodes)]
    for k, start in enumerate(starts):
        ss = np.random.SeedSequence(EVAL_SEED, spawn_key=(k,))
        rec, _ = play_episode(env, pilot, weights, env_seed=int(ss.generate_state(1)[0]), explore=False, noise=0.0,
                              rng=np.random.default_rng(ss), start=start)
        records.append(rec)
    out = {k: float(np.mean([r[k] for r in records])) for k in METRICS[:11]}
    out.update(action_stats(pilot.actions))
    out["per_episode_utility"] = [round(float(r["utility"]), 6) for r in records]
    out["windows"] = starts
    return out


def _log(msg: str) -> None:
    print(f"[reference] {msg}", file=sys.stderr, flush=True)


def run(scenario: Any, *, quick: bool = False, seed: int = 0) -> dict[str, Any]:
    """Train and evaluate TorchRL's MADDPG for seeds 0, 1, 2 (``seed`` offsets them) on ``scenario``."""
    require_torchrl("reference")
    import tensordict
    import torch
    import torchrl

    from twin.planning import replace_config, value_of

    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its INFO lines go to stdout, past --json
    cfg = replace_config(scenario.config.planning, weights="fixed")
    episodes = 2 if quick else EPISODES
    if quick:  # one episode of warm-up, so that the second one runs the update path
        warm = cfg.episode_steps
        cfg = replace_config(cfg, warmup_steps=warm, batch_size=min(cfg.training.batch_size, warm))
    load0, t0 = os.getloadavg(), time.perf_counter()
    per_seed = []
    for s in (seed + k for k in SEEDS):
        t = time.perf_counter()
        tr = train_one(scenario, cfg, s, episodes, log=_log)
        ev = evaluate_policy(scenario, cfg, tr.pop("policy"))
        row = {"seed": s, **{k: round(v, 6) if isinstance(v, float) else v for k, v in ev.items()}, "train": tr,
               "wall_s": round(time.perf_counter() - t, 1), "loadavg": [round(x, 2) for x in os.getloadavg()]}
        per_seed.append(row)
        _log("seed result " + json.dumps(row))
    keys = ("episodes", "action", "episode_steps", "warmup_steps", "update_every", "updates_per_round", "batch_size", "buffer_size",
            "gamma", "tau", "actor_lr", "critic_lr", "hidden", "grad_clip", "noise_start", "noise_end",
            "noise_decay_episodes", "train_fraction")
    hp = {k: (episodes if k == "episodes" else value_of(cfg, k)) for k in keys}
    return {
        "scenario": scenario.config.name, "algo": "torchrl-maddpg", "quick": bool(quick),
        "seeds": [r["seed"] for r in per_seed], "eval_episodes": EVAL_EPISODES, "coverage": "snapshot",
        "hyperparameters": hp, "summary": {k: _interval([r[k] for r in per_seed]) for k in METRICS},
        "per_seed": per_seed, "wall_s": round(time.perf_counter() - t0, 1),
        "loadavg_start": [round(x, 2) for x in load0], "loadavg_end": [round(x, 2) for x in os.getloadavg()],
        "cpus": os.cpu_count(), "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
        "torch": torch.__version__,
    }
