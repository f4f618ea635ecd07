"""MADDPG (Lowe et al. 2017) as Algorithm 2 uses it, with the corrections the reference codes agree on.

Centralised training, decentralised execution: UAV i acts on its own observation o_i through an
actor mu(o_i) -> a_i in [-1, 1]^3; a centralised critic scores the global state and the joint
action. The critic is vector valued: Q(s, a) in R^5 estimates the discounted return of each
reward term Phi_j separately, and the scalar value is omega . Q with the omega stored in the
transition, so the targets stay valid whatever the WeightNet picks for an episode (omega is also
in o_i and s, so the policy can act on it).

    a'       = clip(mu'(o'_j) + clip(N(0, target_noise), +-target_noise_clip), -1, 1)   for every j
    Q'       = the target critic (of the twin pair) with the smaller omega . Q'(s', a')
    y        = Phi + gamma * (1 - done) * Q'                                                 (5,)
    L_critic = sum over the pair of mean || Q_k(s, a) - y ||^2
    L_actor  = -mean omega . Q_1(s, o, mu(o_1), .., mu(o_N)) + preact_penalty * mean(pre-tanh^2)

What is taken from where (and why):

- **Parameter sharing** (BenchMARL's default for MADDPG): one actor for every UAV with the
  agent's one-hot id appended to its input, and one critic pair: the reward is common to all UAVs, so per-UAV critics would all estimate the same return; sharing gives the
  actor m samples per transition. With a shared actor the policy gradient moves every UAV's
  action at once (FACMAC's centralised gradient): one critic pass per update instead of m.
- **The critic sees every observation** beside the global state (openai/maddpg feeds all
  observations): the local user counts around each UAV are what its value depends on. It is
  decomposed over the UAVs, :class:`FactoredCritic`.
- **Clipped double-Q, target smoothing, delayed policy updates** (TD3, Fujimoto et al. 2018;
  CleanRL's td3_continuous_action: noise 0.2 clipped at 0.5, policy delay 2): the plain critic
  overestimated (omega . Q above the bound 1 / (1 - gamma) times the best per-step reward).
- **Pre-activation penalty 1e-3 and gradient-norm clipping 0.5** (openai/maddpg): without them
  95 % of the action components saturated the tanh.
- **Critic start** (``critic_init``): PyTorch's near-zero values by default; ``"return"`` shifts
  the critics to the first minibatch's stationary per-term return, so that TD learns differences
  instead of climbing to returns of up to 1 / (1 - gamma) first (docs/PLANNING.md, rung 2).
- **Exploration** Gaussian noise on the action then clipped to the box (CleanRL's DDPG/TD3),
  std decaying linearly from noise_start to noise_end over noise_decay_episodes (:func:`noise_std`).
- **A scoring actor** (``actor = "scores"``, :mod:`twin.planning.scoring`) picks one of its
  shortlisted candidate poses (the look-ahead sensor's, or the LoS probes' on the paper's
  observation). Its critic also reads the reading of the candidate the action flies to (the
  nearest one), and it is trained on the expected critic value of its choice,
  L_actor = -mean omega . (sum_i sum_k p_ik q(o_i, i, a_ik, r_ik) + V(s)), p_i the softmax of
  UAV i's scores (the factored critic scores each UAV's candidates alone; the "all-action" policy
  gradient of mean actor-critic, Allen et al. 2017). Why: with the action as three numbers beside
  196 readings, the critic ranked the candidates worse than the rule does, and its gradient at the
  action moved the actor away from the rule (docs/EXPERIMENTS.md, "Learners that reach the
  planners").

MADDPG, MADDPG-PIS and MADDPG-BO share this code; MADDPG-PIS differs in where Phi_cov comes from
(the env's coverage mode), MADDPG-BO in its searched hyperparameters.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch import nn

from twin.errors import TwinError
from twin.planning import PlanningConfig
from twin.planning.device import resolve as resolve_device
from twin.planning.reward import init_uniform


def mlp(inp: int, out: int, hidden: int) -> nn.Sequential:
    """Two hidden ReLU layers."""
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, out))


class Actor(nn.Module):
    """mu: observation (in_dim,) -> (action in [-1, 1], pre-tanh activation), both (act_dim,)."""

    def __init__(self, in_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(in_dim, act_dim, hidden)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        pre = self.net(obs)
        return torch.tanh(pre), pre


class FactoredCritic(nn.Module):
    """Q(s, a) = sum_i q(o_i, id_i, a_i) + V(s), each (5,): a value-decomposition critic (VDN,
    Sunehag et al. 2018, with a state term as in QMIX/FACMAC's mixers).

    Most of the reward adds up over UAVs (Phi_thr and Phi_cov count each UAV's served users,
    Phi_energy each UAV's leg); one shared q learns what a UAV's own move is worth from m samples
    per transition, and o_i holds the other UAVs' poses for the pair terms (one MLP over the state,
    every observation and the joint action would have to find that structure first)."""

    def __init__(self, n_agents: int, obs_dim: int, state_dim: int, act_dim: int, hidden: int,
                 layout: Any = None) -> None:
        super().__init__()
        self.n, self.obs_dim = n_agents, obs_dim
        self.layout = layout
        self.q = mlp(obs_dim + n_agents + act_dim + (layout is not None), 5, hidden)
        self.v = mlp(state_dim, 5, hidden)
        self.register_buffer("ids", torch.eye(n_agents), persistent=False)
        if layout is not None:
            self.register_buffer("offsets", torch.as_tensor(np.asarray(layout.offsets), dtype=torch.float32),
                                 persistent=False)
            self.register_buffer("altitudes", torch.as_tensor(np.asarray(layout.altitudes), dtype=torch.float32),
                                 persistent=False)

    def reading(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(..., m, 1): with a candidate ``layout``, the reading (x ``READING_SCALE``) of the candidate
        nearest each action (..., m, 3), the one a scoring actor's action flies to."""
        from twin.planning.scoring import READING_SCALE, flown_actions

        lay = self.layout
        cand = flown_actions(self.offsets, self.altitudes, float(lay.climb), obs[..., 2:3])  # (..., m, n, 3)
        k = ((cand - actions[..., None, :]) ** 2).sum(-1).argmin(-1, keepdim=True)
        return obs[..., lay.start:lay.start + len(lay)].gather(-1, k) * READING_SCALE

    def forward(self, state: torch.Tensor, obs: torch.Tensor, actions: torch.Tensor,
                reading: torch.Tensor | None = None) -> torch.Tensor:
        """Q (..., 5); ``reading``: :meth:`reading` of (obs, actions), computed when not given (a
        twin pair shares one)."""
        ids = self.ids.expand(*obs.shape[:-1], self.n)
        if self.layout is not None and reading is None:
            reading = self.reading(obs, actions)
        extra = [reading] if self.layout is not None else []
        return self.q(torch.cat([obs, ids, actions, *extra], dim=-1)).sum(-2) + self.v(state)

    def candidate_values(self, obs: torch.Tensor, actions: torch.Tensor, reading: torch.Tensor) -> torch.Tensor:
        """(B, m, k, 5): each UAV's term q(o_i, i, a_ik, r_ik) at k candidate actions (B, m, k, 3) whose
        readings are ``reading`` (B, m, k) (a candidate ``layout``). The first layer's observation
        part is computed once per UAV: the cost is that of the k candidates' four inputs, not of k
        whole observations. Values only (no gradient: the scoring actor's loss weighs them by its
        choice's probabilities), with the ReLUs in place: the same values as ``q``'s layers,
        without a fresh B x m x k x hidden tensor per ReLU."""
        first, hidden, last = self.q[0], self.q[2], self.q[4]
        d = self.obs_dim + self.n
        with torch.no_grad():
            base = torch.cat([obs, self.ids.expand(*obs.shape[:-1], self.n)], -1) @ first.weight[:, :d].T + first.bias
            own = torch.cat([actions, reading[..., None]], -1) @ first.weight[:, d:].T
            h = nn.functional.linear((base[..., None, :] + own).relu_(), hidden.weight, hidden.bias).relu_()
            return nn.functional.linear(h, last.weight, last.bias)

    def shift(self, delta: torch.Tensor) -> None:
        """Add ``delta`` (5,) to every output (V's last bias: it enters Q once, the q_i m times)."""
        with torch.no_grad():
            self.v[-1].bias += delta


def noise_std(config: PlanningConfig, episode: int) -> float:
    """Exploration std at ``episode`` (1-based): linear from noise_start to noise_end."""
    f = min(1.0, max(0, episode - 1) / config.maddpg.noise_decay_episodes)
    return config.maddpg.noise_start + f * (config.maddpg.noise_end - config.maddpg.noise_start)


def soft_update(target: nn.Module | list[torch.Tensor], source: nn.Module | list[torch.Tensor], tau: float) -> None:
    """target <- tau * source + (1 - tau) * target (modules, or their parameter lists), in two
    multi-tensor kernels: the same arithmetic as one ``mul_``/``add_`` pair per tensor."""
    ts = list(target.parameters()) if isinstance(target, nn.Module) else target
    ss = list(source.parameters()) if isinstance(source, nn.Module) else source
    with torch.no_grad():
        torch._foreach_mul_(ts, 1.0 - tau)
        torch._foreach_add_(ts, ss, alpha=tau)


def adam(params: Any, lr: float) -> torch.optim.Adam:
    """Adam with the multi-tensor (``foreach``) kernels: on CPU PyTorch defaults to one kernel
    per tensor; the foreach form computes the same values with a fraction of the calls."""
    return torch.optim.Adam(params, lr=lr, foreach=True)


@contextlib.contextmanager
def frozen(params: list[torch.Tensor], on: bool = True) -> Iterator[None]:
    """``params`` without gradients inside the block (the actor's step through a critic: the
    critic's weight gradients would be computed and thrown away; the gradients that reach the
    actor are the same values either way)."""
    if not on:
        yield
        return
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def optimizer_step(optimizer: torch.optim.Optimizer, loss: torch.Tensor, params: Any, clip: float) -> None:
    """One gradient step of ``optimizer`` on ``loss``, the gradient norm of ``params`` clipped at
    ``clip`` first (0: no clipping). MADDPG's and SAC's networks all step through here."""
    optimizer.zero_grad()
    loss.backward()
    if clip > 0:
        nn.utils.clip_grad_norm_(params, clip, foreach=True)
    optimizer.step()


class Maddpg:
    """The learner for n_agents UAVs (observations obs_dim, global state state_dim, actions 3)."""

    name = "maddpg"
    learns = True

    def __init__(self, n_agents: int, obs_dim: int, state_dim: int, config: PlanningConfig,
                 generator: torch.Generator, act_dim: int = 3, layout: Any = None) -> None:
        self.n, self.act_dim, self.config = n_agents, act_dim, config
        self._spec = ((n_agents, obs_dim, state_dim), {"act_dim": act_dim, "layout": layout})
        self.generator = generator
        h = config.training.hidden
        in_dim = obs_dim + n_agents
        self.scoring = config.maddpg.actor == "scores"
        # one shared actor and one critic pair (clipped double-Q), each in a list of one set
        if self.scoring:
            if layout is None or act_dim != 3:
                raise TwinError("actor = scores picks one of the look-ahead sensor's or the LoS probes' candidates; "
                                "set observe_ahead = true or observe_probes = true, or actor = mlp")
            from twin.planning.scoring import ScoringActor

            self.actors = nn.ModuleList([ScoringActor(layout, in_dim, h)])
        else:
            self.actors = nn.ModuleList([Actor(in_dim, act_dim, h)])
        self.critics = nn.ModuleList([nn.ModuleList(FactoredCritic(n_agents, obs_dim, state_dim, act_dim, h,
                                                                   layout if self.scoring else None)
                                                    for _ in range(2))])
        init_uniform(self.actors, generator)
        init_uniform(self.critics, generator)
        self.target_actors = copy.deepcopy(self.actors)
        self.target_critics = copy.deepcopy(self.critics)
        self.device = resolve_device(config.training.device)
        for nets in (self.actors, self.critics, self.target_actors, self.target_critics):
            nets.to(self.device)
        self.actor_optimizers = [adam(a.parameters(), config.training.actor_lr) for a in self.actors]
        self.critic_optimizers = [adam(c.parameters(), config.training.critic_lr) for c in self.critics]
        # parameter lists, once (Module.parameters() walks the module tree on every call)
        self._actor_params = [list(a.parameters()) for a in self.actors]
        self._critic_params = [list(c.parameters()) for c in self.critics]
        self._actor_targets = (list(self.target_actors.parameters()), list(self.actors.parameters()))
        self._critic_targets = (list(self.target_critics.parameters()), list(self.critics.parameters()))
        self._ids = torch.eye(n_agents, device=self.device)
        self.updates = 0
        self.freeze_critics = True
        """Whether an actor step runs with the critics' parameters frozen (:func:`frozen`); off
        only to test that it changes nothing."""

    # ------------------------------------------------------------------ policy
    def _actor_input(self, obs: torch.Tensor) -> torch.Tensor:
        """The shared actor's input: observations (..., m, obs_dim) and the agents' one-hot ids."""
        return torch.cat([obs, self._ids.expand(*obs.shape[:-1], self.n)], dim=-1)

    def _policy(self, actors: nn.ModuleList, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(actions, pre-activations) (..., m, 3) for observations (..., m, obs_dim). A scoring
        actor's pre-activations are its scores (..., m, n)."""
        return actors[0](self._actor_input(obs))

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        """(m, 3) actions for observations ``obs`` (m, obs_dim); Gaussian noise of std ``noise``."""
        if self.scoring:  # one decision in numpy (ScoringActor.act), the same candidate as the torch pass
            o = np.asarray(obs, dtype=np.float32)
            a = self.actors[0].act(np.concatenate([o, np.eye(self.n, dtype=np.float32)[:len(o)]], -1))
            a = a.astype(np.float64)
        else:
            o = torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=self.device)
            with torch.inference_mode():
                a = self._policy(self.actors, o)[0].cpu().numpy().astype(np.float64)
        if noise > 0 and rng is not None:
            a = a + noise * rng.standard_normal(a.shape)
        return np.clip(a, -1.0, 1.0)

    def counterfactual_action(self, obs: np.ndarray, i: int, rng: np.random.Generator) -> np.ndarray:
        """UAV i's action in a counterfactual replay (``counterfactuals``): with a scoring actor one
        of the candidates on its shortlist for observations ``obs`` (m, obs_dim), uniformly (the
        critic then learns the values of the poses the actor chooses among); else uniform on
        [-1, 1]^3."""
        if not self.scoring:
            return rng.uniform(-1.0, 1.0, 3)
        actor = self.actors[0]
        x = self._actor_input(torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=self.device))[i]
        with torch.inference_mode():
            listed = actor.candidate_actions(x, actor.shortlist(x))
        return listed[int(rng.integers(len(listed)))].cpu().numpy().astype(np.float64)

    def _imitation(self, a_new: torch.Tensor, batch: dict[str, torch.Tensor], pre: torch.Tensor) -> torch.Tensor:
        """With a teacher, ``teacher_bc`` times the mean squared distance (over the labelled
        transitions, summed over the action's components, averaged over the UAVs) from the
        policy's actions to the teacher's; 0 without labels. A scoring actor's distance is the
        cross-entropy of its scores ``pre`` on the label's nearest candidate."""
        c = self.config
        weight = c.maddpg.teacher_bc if c.maddpg.teacher != "none" else 0.0
        if weight <= 0 or "has_best" not in batch:
            return torch.zeros(())
        has = batch["has_best"]
        label = batch["best_action"]
        if self.scoring:
            d = self.actors[0].imitation(pre, label).mean(-1)
        else:
            d = ((a_new - label) ** 2).sum(-1).mean(-1)  # (B,)
        return weight * (d * has).sum() / has.sum().clamp(min=1.0)

    def dagger_updates(self) -> int:
        """The updates that fall in the DAgger episodes (``teacher_episodes`` x ``episode_steps``
        transitions at the learner's cadence): the actor imitates alone meanwhile."""
        c = self.config
        if c.maddpg.teacher == "none":
            return 0
        return c.maddpg.teacher_episodes * c.episode_steps * c.training.updates_per_round // c.training.update_every

    def _penalty(self, pre: torch.Tensor) -> torch.Tensor:
        """``preact_penalty`` x mean(pre-tanh^2): keeps the tanh out of saturation (a scoring actor has
        no tanh, and its scores' scale is its sharpness: none)."""
        if self.scoring:
            return torch.zeros(())
        return self.config.maddpg.preact_penalty * (pre**2).mean()

    def _q_term(self, v: torch.Tensor) -> torch.Tensor:
        """The actor loss's -omega . Q from the values v = omega . Q (B,), scaled by TD3+BC's alpha /
        mean |omega . Q| with a teacher (0 in the DAgger episodes: behaviour cloning alone, then RL
        fine-tuning)."""
        if self.config.maddpg.teacher == "none":
            return -v.mean()
        if self.updates <= self.dagger_updates():
            return torch.zeros(())
        return -self.config.maddpg.teacher_alpha * v.mean() / v.abs().mean().detach().clamp(min=1e-6)

    # ------------------------------------------------------------------ learning
    @staticmethod
    def _reading(pair: nn.ModuleList, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor | None:
        """The flown candidates' reading that both critics of ``pair`` read (None without a layout)."""
        return pair[0].reading(obs, actions) if pair[0].layout is not None else None

    def _target(self, batch: dict[str, torch.Tensor]) -> list[torch.Tensor]:
        """y (B, 5) for every critic set."""
        c = self.config
        with torch.no_grad():
            a2 = self._policy(self.target_actors, batch["next_obs"])[0]
            if c.maddpg.target_noise > 0:
                eps = torch.randn(a2.shape, generator=self.generator).to(a2.device) * c.maddpg.target_noise
                a2 = (a2 + eps.clamp(-c.maddpg.target_noise_clip, c.maddpg.target_noise_clip)).clamp(-1.0, 1.0)
            omega = batch["omega"]
            out = []
            for pair in self.target_critics:
                r = self._reading(pair, batch["next_obs"], a2)
                qs = torch.stack([q(batch["next_state"], batch["next_obs"], a2, r) for q in pair])  # (k, B, 5)
                pick = (qs * omega).sum(-1).argmin(0)  # (B,) the pessimistic one
                q = qs.gather(0, pick[None, :, None].expand(1, *qs.shape[1:]))[0]
                out.append(batch["phi"] + batch["discount"][:, None] * q)
            return out

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One critic step (every set), and every ``policy_delay`` steps an actor step and the targets."""
        c = self.config
        if self.device.type != "cpu":
            batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        obs, state, action, omega = batch["obs"], batch["state"], batch["action"], batch["omega"]
        if self.updates == 0 and c.maddpg.critic_init == "return":
            self._init_values(batch)
        ys = self._target(batch)
        critic_losses, q_values = [], []
        for k, pair in enumerate(self.critics):
            r = self._reading(pair, obs, action)
            qs = [q(state, obs, action, r) for q in pair]
            loss = sum(((q - ys[k]) ** 2).mean() for q in qs)
            optimizer_step(self.critic_optimizers[k], loss, self._critic_params[k], c.training.grad_clip)
            critic_losses.append(float(loss.item()) / len(qs))
            q_values.append(float((qs[0].detach() * omega).sum(-1).mean()))
        self.updates += 1
        out = {"critic_loss": float(np.mean(critic_losses)), "q": float(np.mean(q_values))}
        if self.updates % c.maddpg.policy_delay or self.updates <= c.maddpg.critic_warmup_updates:
            if self.updates <= c.maddpg.critic_warmup_updates:  # the targets follow the critic meanwhile
                soft_update(*self._critic_targets, c.training.tau)
                if c.maddpg.teacher != "none" and self.updates % c.maddpg.policy_delay == 0:
                    # a teacher's labels train the actor meanwhile (behaviour cloning alone)
                    a_new, pre = self._policy(self.actors, obs)
                    loss = self._penalty(pre) + self._imitation(a_new, batch, pre)
                    optimizer_step(self.actor_optimizers[0], loss, self._actor_params[0], c.training.grad_clip)
                    soft_update(*self._actor_targets, c.training.tau)
                    out["actor_loss"] = float(loss.item())
            return out
        # every UAV's action from the current (shared) policy at once: the centralised policy
        # gradient of FACMAC (Peng et al. 2021), one critic pass instead of one per agent
        a_new, pre = self._policy(self.actors, obs)  # (B, m, 3)
        with frozen(self._critic_params[0], self.freeze_critics):
            critic = self.critics[0][0]
            if self.scoring:  # the expected value of the choice (module doc)
                actor = self.actors[0]
                q = critic.candidate_values(obs, actor.listed, actor.listed_reading)  # (B, m, k, 5)
                mine = (torch.softmax(pre, -1) * (q * omega[:, None, None, :]).sum(-1)).sum((-1, -2))
                v = mine + (critic.v(state) * omega).sum(-1)
            else:
                v = (critic(state, obs, a_new) * omega).sum(-1)
            loss = self._q_term(v) + self._penalty(pre) + self._imitation(a_new, batch, pre)
            optimizer_step(self.actor_optimizers[0], loss, self._actor_params[0], c.training.grad_clip)
        actor_losses = [float(loss.item())]
        soft_update(*self._actor_targets, c.training.tau)
        soft_update(*self._critic_targets, c.training.tau)
        if self.scoring:  # scores saturate nothing
            return {**out, "actor_loss": float(np.mean(actor_losses))}
        sat = float((pre.detach().abs() > 2.0).float().mean())  # tanh(2) = 0.96
        return {**out, "actor_loss": float(np.mean(actor_losses)), "preact_saturated": sat}

    def _init_values(self, batch: dict[str, torch.Tensor]) -> None:
        """``critic_init = "return"``: shift every critic's output (online and target, both of a
        twin pair) so that its mean over ``batch`` is the batch's stationary per-term return,
        mean(Phi_n) / (1 - mean(gamma^n)). Without discounting (gamma = 1) there is no such level
        and the critics keep their start."""
        with torch.no_grad():
            keep = 1.0 - float(batch["discount"].mean())
            if keep < 1e-3:
                return
            level = batch["phi"].mean(0) / keep
            for sets in (self.critics, self.target_critics):
                for pair in sets:
                    for q in pair:
                        q.shift(level - q(batch["state"], batch["obs"], batch["action"]).mean(0))

    # ------------------------------------------------------------------ checkpoints
    def spec(self) -> tuple[tuple, dict[str, Any]]:
        """The constructor's arguments but the config and the generator: (args, kwargs)."""
        return self._spec

    def policy_state(self) -> dict[str, np.ndarray]:
        """What acting needs (the actors' parameters), as arrays: what a lagged learner's update
        process sends back after each round."""
        return {k: v.cpu().numpy().copy() for k, v in self.actors.state_dict().items()}

    def load_policy_state(self, d: dict[str, np.ndarray]) -> None:
        self.actors.load_state_dict({k: torch.from_numpy(v) for k, v in d.items()})

    def state_dict(self) -> dict[str, Any]:
        return {
            "actors": self.actors.state_dict(), "critics": self.critics.state_dict(),
            "target_actors": self.target_actors.state_dict(), "target_critics": self.target_critics.state_dict(),
            "actor_optimizers": [o.state_dict() for o in self.actor_optimizers],
            "critic_optimizers": [o.state_dict() for o in self.critic_optimizers],
            "updates": self.updates, "generator": self.generator.get_state(),
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        for key in ("actors", "critics", "target_actors", "target_critics"):
            getattr(self, key).load_state_dict(d[key])
        for opt, sd in zip(self.actor_optimizers + self.critic_optimizers,
                           list(d["actor_optimizers"]) + list(d["critic_optimizers"])):
            opt.load_state_dict(sd)
        self.updates = int(d["updates"])
        self.generator.set_state(d["generator"])
