"""`twin experiment mappo [SCENARIO] [--algo mappo|ippo]`: TorchRL's MAPPO and IPPO on the coverage game.

Multi-agent PPO from TorchRL's own parts, set up as TorchRL's multi-agent PPO tutorial sets it up,
trained for a budget of env steps (50 000 by default: the learnability ladder's rung 4, 2000
episodes of 25 steps) and scored like ``twin evaluate`` on the ladder's held-out windows, beside
the in-house MADDPG of the same rung:

- ``torchrl.envs.PettingZooWrapper`` around ``UavCoverageEnv(..., coverage="snapshot")`` (the
  in-house MADDPG's check: Phi_cov is LoS at the decision instant) with fixed reward weights
  (``weights = "fixed"``), one group holding every UAV, empty infos (the env class of
  :mod:`twin.experiments.reference`);
- policy: ``MultiAgentMLP`` (shared parameters, decentralised: each UAV its own observation),
  ``depth`` hidden layers of ``hidden`` Tanh units, into ``NormalParamExtractor`` and a
  ``ProbabilisticActor`` with a ``TanhNormal`` over the action box, its log-probability kept for
  the loss; it acts on the mean through the tanh at evaluation (``ExplorationType.DETERMINISTIC``);
- critic: ``MultiAgentMLP`` (shared parameters, ``depth`` x ``hidden`` Tanh), one value per UAV.
  MAPPO: centralised, over every UAV's observation; IPPO: decentralised, each UAV's own;
- ``ClipPPOLoss`` (clip ``clip_epsilon``, entropy bonus ``entropy_coeff``, smooth-L1 value loss, no
  advantage normalisation, as the tutorial), ``GAE`` with ``gamma`` and ``lmbda`` computed once
  per batch; Adam over the loss's parameters at ``lr``, gradient norm clipped at ``max_grad_norm``;
- a ``Collector`` sampling the stochastic policy, ``episodes_per_batch`` episodes per batch; each
  batch goes into a ``ReplayBuffer`` with a ``SamplerWithoutReplacement`` and is consumed for
  ``epochs`` epochs of ``minibatch_size`` frames, then dropped.

The hyperparameters (``HYPERPARAMETERS``) are the tutorial's (frames per batch 6000, 10 batches,
30 epochs, minibatches of 400, lr 3e-4, gradient norm 1.0, clip 0.2, GAE lambda 0.9, entropy
1e-4, 2 x 256 Tanh), with two changes: a batch is 200 whole episodes (5000 frames on 25-step
episodes, so that ten batches are the 50 000-step budget), and ``gamma`` is the scenario's
``planning.training.gamma`` (0.95: the discount of the utility every planner is scored by; the
tutorial's is 0.9, the MAPPO paper's 0.99). ``--steps`` is rounded down to whole batches (at
least one; a budget under a batch is one batch of that many whole episodes).

The trained policy then plays the ladder's held-out windows (``EVAL_EPISODES``) with ``twin
evaluate``'s channel seeds, deterministically, through the project's episode loop
(:func:`twin.planning.evaluate.evaluate_policy`): ``urllc_cr``, ``urllc_cr_continuous``,
``utility`` and the other metrics of ``twin evaluate``, with the ceiling (``urllc_bound``,
``share_of_bound``), plus the action statistics of :func:`twin.experiments.reference.action_stats`.
``train`` records the batches' mean episode returns, the last batch's loss terms and how far the
policy's parameters moved (L2 norm). ``--quick`` trains 2 batches of 2 episodes, 2 epochs each (a
smoke test, not a figure).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from typing import Any

from twin.errors import TwinError
from twin.experiments.ladder import EVAL_EPISODES
from twin.experiments.reference import GROUP

ALGOS = ("mappo", "ippo")
STEPS = 50_000
HYPERPARAMETERS = {"episodes_per_batch": 200, "epochs": 30, "minibatch_size": 400, "lr": 3e-4, "max_grad_norm": 1.0,
                   "clip_epsilon": 0.2, "lmbda": 0.9, "entropy_coeff": 1e-4, "hidden": 256, "depth": 2}
QUICK = {"episodes_per_batch": 2, "epochs": 2}
METRICS = ("urllc_cr", "urllc_cr_continuous", "utility", "reward", "embb_cr", "throughput_mbps", "jain", "energy_kj",
           "coverage_gap", "q_u_rate", "urllc_bound", "share_of_bound", "saturated", "edge", "blocked", "action_std",
           "distinct_actions", "uav_action_spread")


def _require() -> None:
    from twin.experiments.reference import require_torchrl

    require_torchrl("mappo")


def check_algo(algo: str) -> str:
    if algo not in ALGOS:
        raise TwinError(f"--algo {algo!r} is not a multi-agent PPO; use one of {', '.join(ALGOS)}")
    return algo


def build(env: Any, m: int, obs_dim: int, centralised: bool, hp: dict[str, Any], gamma: float) -> tuple[Any, Any]:
    """(policy, ClipPPOLoss with its GAE) as TorchRL's multi-agent PPO tutorial builds them."""
    import torch
    from tensordict.nn import TensorDictModule
    from tensordict.nn.distributions import NormalParamExtractor
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    spec = env.full_action_spec_unbatched[GROUP, "action"]
    net = dict(n_agents=m, share_params=True, depth=hp["depth"], num_cells=hp["hidden"], activation_class=torch.nn.Tanh)
    actor_net = torch.nn.Sequential(
        MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=2 * spec.shape[-1], centralized=False, **net),
        NormalParamExtractor())
    policy = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "loc"), (GROUP, "scale")]),
        spec=spec, in_keys=[(GROUP, "loc"), (GROUP, "scale")], out_keys=[(GROUP, "action")],
        distribution_class=TanhNormal, distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
        return_log_prob=True, log_prob_key=(GROUP, "action_log_prob"))
    critic = TensorDictModule(
        MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=1, centralized=centralised, **net),
        in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "state_value")])
    loss = ClipPPOLoss(actor_network=policy, critic_network=critic, clip_epsilon=hp["clip_epsilon"],
                       entropy_coeff=hp["entropy_coeff"], normalize_advantage=False)
    loss.set_keys(reward=(GROUP, "reward"), action=(GROUP, "action"), sample_log_prob=(GROUP, "action_log_prob"),
                  value=(GROUP, "state_value"), done=(GROUP, "done"), terminated=(GROUP, "terminated"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=gamma, lmbda=hp["lmbda"])
    return policy, loss


def batches(steps: int, episode_steps: int, episodes_per_batch: int) -> tuple[int, int]:
    """(frames per batch, batches) for a budget of ``steps`` env steps: whole episodes, whole batches."""
    per = min(episodes_per_batch, max(1, math.ceil(steps / episode_steps))) * episode_steps
    return per, max(1, steps // per)


def train_one(scenario: Any, cfg: Any, algo: str, seed: int, steps: int, hp: dict[str, Any], *,
              log: Any = None) -> dict[str, Any]:
    """Train MAPPO or IPPO for ``steps`` env steps; returns the policy and training figures."""
    import torch
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
    from torchrl.envs import PettingZooWrapper

    from twin.experiments.reference import _env_class

    torch.manual_seed(seed)
    base = _env_class()(scenario, cfg, split="train", coverage="snapshot")
    m = len(base.possible_agents)
    env = PettingZooWrapper(base, return_state=True, group_map={GROUP: list(base.possible_agents)},
                            categorical_actions=False, seed=seed)
    policy, loss = build(env, m, base.obs_dim, algo == "mappo", hp, cfg.training.gamma)
    start = torch.nn.utils.parameters_to_vector(policy.parameters()).detach().clone()
    optimiser = torch.optim.Adam(loss.parameters(), lr=hp["lr"])
    per, n = batches(steps, cfg.episode_steps, hp["episodes_per_batch"])
    collector = Collector(env, policy, frames_per_batch=per, total_frames=per * n,
                          auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(per), sampler=SamplerWithoutReplacement(),
                          batch_size=min(hp["minibatch_size"], per))
    frames = updates = 0
    returns: list[float] = []
    last: dict[str, float] = {}
    t0 = time.perf_counter()
    for batch in collector:
        with torch.no_grad():
            loss.value_estimator(batch, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        data = batch.reshape(-1)
        frames += data.numel()
        returns.append(float(data["next", GROUP, "reward"][:, 0].sum()) * cfg.episode_steps / data.numel())
        buffer.empty()
        buffer.extend(data)
        sums = dict.fromkeys(("loss_objective", "loss_critic", "loss_entropy"), 0.0)
        count = 0
        for _ in range(hp["epochs"]):
            for _ in range(max(1, per // buffer.batch_size)):
                vals = loss(buffer.sample())
                total = vals["loss_objective"] + vals["loss_critic"] + vals["loss_entropy"]
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), hp["max_grad_norm"])
                optimiser.step()
                optimiser.zero_grad()
                for k in sums:
                    sums[k] += float(vals[k].detach())
                count += 1
        updates += count
        last = {k: round(v / count, 6) for k, v in sums.items()}
        collector.update_policy_weights_()
        if log is not None:
            log(f"{algo} seed {seed}: batch {len(returns)}/{n}, {frames} frames, return {returns[-1]:.3f}, "
                f"losses {last}, {time.perf_counter() - t0:.0f} s")
    collector.shutdown()
    moved = float((torch.nn.utils.parameters_to_vector(policy.parameters()).detach() - start).norm())
    return {"policy": policy, "frames": frames, "batches": len(returns), "frames_per_batch": per, "updates": updates,
            "returns": [round(r, 6) for r in returns], "losses_last_batch": last,
            "policy_moved": round(moved, 6), "train_s": round(time.perf_counter() - t0, 1)}


def evaluate(scenario: Any, cfg: Any, policy: Any, episodes: int = EVAL_EPISODES) -> dict[str, Any]:
    """``twin evaluate``'s metrics of the deterministic ``policy`` on the held-out windows."""
    import torch

    from twin.experiments.reference import TorchRLPilot, action_stats
    from twin.planning.env import UavCoverageEnv
    from twin.planning.evaluate import evaluate_policy
    from twin.planning.reward import AdaptiveWeights

    env = UavCoverageEnv(scenario, cfg, split="eval", coverage="snapshot")
    weights = AdaptiveWeights(env.state_dim, cfg, torch.Generator().manual_seed(0))
    pilot = TorchRLPilot(policy)
    out = evaluate_policy(env, pilot, weights, episodes)
    out.update(action_stats(pilot.actions))
    return out


def _log(msg: str) -> None:
    print(f"[mappo] {msg}", file=sys.stderr, flush=True)


def run(scenario: Any, *, algo: str = "mappo", seed: int = 0, steps: int = STEPS, quick: bool = False) -> dict[str, Any]:
    """Train and evaluate TorchRL's MAPPO or IPPO (``algo``) with ``seed`` on ``scenario``."""
    check_algo(algo)
    _require()
    import tensordict
    import torch
    import torchrl

    from twin.planning import replace_config

    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its INFO lines go to stdout, past --json
    cfg = replace_config(scenario.config.planning, weights="fixed")
    hp = {**HYPERPARAMETERS, **(QUICK if quick else {})}
    if quick:
        hp["minibatch_size"] = cfg.episode_steps
        steps = 2 * hp["episodes_per_batch"] * cfg.episode_steps
    load0, t0 = os.getloadavg(), time.perf_counter()
    tr = train_one(scenario, cfg, algo, seed, steps, hp, log=_log)
    ev = evaluate(scenario, cfg, tr.pop("policy"))
    metrics = {k: round(v, 6) if isinstance(v, float) else v for k, v in ev.items()}
    return {
        "scenario": scenario.config.name, "algo": f"torchrl-{algo}", "seed": seed, "steps": steps, "quick": bool(quick),
        **metrics, "eval_episodes": EVAL_EPISODES, "weights": "fixed",
        "hyperparameters": {**hp, "gamma": cfg.training.gamma, "episode_steps": cfg.episode_steps,
                            "action": cfg.action, "critic": "centralised" if algo == "mappo" else "decentralised"},
        "train": tr, "wall_s": round(time.perf_counter() - t0, 1),
        "loadavg_start": [round(x, 2) for x in load0], "loadavg_end": [round(x, 2) for x in os.getloadavg()],
        "cpus": os.cpu_count(), "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
        "torch": torch.__version__,
    }
