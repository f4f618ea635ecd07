"""SAC baseline (Haarnoja et al. 2018, with automatic entropy tuning), joint control of the fleet.

The paper's SAC baseline (after Qin et al. 2025) is a single-agent method: one policy controls
every UAV. Here one actor maps the global state s to the joint action (m x 3, tanh-squashed
Gaussian) and twin critics Q_1, Q_2 score (s, omega, joint action). The reward is the scalar
omega . Phi stored with the transition, so omega is part of the critics' input. Execution is
centralised (it reads ``env.state()``): an advantage over the decentralised MADDPG actors that
the comparison should keep in mind (docs/PLANNING.md).

    y       = r + gamma (min_k target_critic_k(s', a') - alpha log pi(a'|s')),  a' ~ pi(.|s')
    L_q     = sum_k mean (critic_k(s, a) - y)^2
    L_pi    = mean (alpha log pi(a|s) - min_k critic_k(s, a)),                  a ~ pi(.|s)
    L_alpha = -mean log_alpha (log pi(a|s) + target_entropy),  target_entropy = sac.target_entropy dim(a)

CleanRL's sac_continuous_action starts at alpha = 1 with target entropy -dim(a) for MuJoCo
rewards of order 1-10 per step; here a step's reward is ~0.3, so alpha = 1 made the entropy
bonus ~50x the reward and the policy stayed near-random: twin starts at ``sac.alpha_init`` = 0.05
(the target entropy stays CleanRL's -1 per action dimension) and clips gradients like MADDPG.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import torch
from torch import nn

from twin.planning import PlanningConfig
from twin.planning.device import resolve as resolve_device
from twin.planning.maddpg import adam, mlp, optimizer_step, soft_update
from twin.planning.reward import init_uniform

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class GaussianActor(nn.Module):
    """pi(a | s): a tanh-squashed diagonal Gaussian over the joint action."""

    def __init__(self, state_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(state_dim, 2 * act_dim, hidden)

    def forward(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(state).chunk(2, dim=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1.0)
        return mean, log_std

    def sample(self, state: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """(action in [-1, 1], log pi(action)) with the reparameterisation trick."""
        mean, log_std = self(state)
        std = log_std.exp()
        eps = torch.randn(mean.shape, generator=generator).to(mean.device)
        u = mean + std * eps
        a = torch.tanh(u)
        log_prob = (-0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - torch.log(1.0 - a.pow(2) + 1e-6).sum(-1)
        return a, log_prob


class Sac:
    """Joint SAC over ``n_agents`` UAVs (actions 3 each)."""

    name = "sac"

    def __init__(self, n_agents: int, obs_dim: int, state_dim: int, config: PlanningConfig,
                 generator: torch.Generator, act_dim: int = 3) -> None:
        self.n, self.act_dim, self.config = n_agents, act_dim, config
        self.generator = generator
        joint = n_agents * act_dim
        h = config.training.hidden
        self.actor = GaussianActor(state_dim, joint, h)
        self.critics = nn.ModuleList(mlp(state_dim + 5 + joint, 1, h) for _ in range(2))
        init_uniform(self.actor, generator)
        init_uniform(self.critics, generator)
        self.target_critics = copy.deepcopy(self.critics)
        self.device = resolve_device(config.training.device)
        for nets in (self.actor, self.critics, self.target_critics):
            nets.to(self.device)
        self.log_alpha = torch.full((1,), math.log(config.sac.alpha_init), device=self.device, requires_grad=True)
        self.target_entropy = float(config.sac.target_entropy) * joint
        self.actor_optimizer = adam(self.actor.parameters(), config.training.actor_lr)
        self.critic_optimizer = adam(self.critics.parameters(), config.training.critic_lr)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=config.sac.alpha_lr)

    def _q(self, critics: nn.ModuleList, state: torch.Tensor, omega: torch.Tensor,
           action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([state, omega, action], dim=-1)
        return torch.minimum(critics[0](x), critics[1](x)).squeeze(-1)

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        """(m, 3) joint action from the global ``state``: sampled when ``noise`` > 0, else tanh(mean)."""
        s = torch.as_tensor(state, dtype=torch.float32, device=self.device)[None]
        with torch.no_grad():
            if noise > 0:
                a, _ = self.actor.sample(s, self.generator)
            else:
                a = torch.tanh(self.actor(s)[0])
        return a.cpu().numpy().astype(np.float64).reshape(self.n, self.act_dim)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        if self.device.type != "cpu":
            batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        state, omega = batch["state"], batch["omega"]
        B = state.shape[0]
        action = batch["action"].reshape(B, -1)
        reward = (batch["phi"] * omega).sum(-1)
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = self.actor.sample(batch["next_state"], self.generator)
            y = reward + batch["discount"] * (
                self._q(self.target_critics, batch["next_state"], omega, a2) - alpha * logp2)
        x = torch.cat([state, omega, action], dim=-1)
        critic_loss = sum(((c(x).squeeze(-1) - y) ** 2).mean() for c in self.critics)
        optimizer_step(self.critic_optimizer, critic_loss, self.critics.parameters(), self.config.training.grad_clip)

        a, logp = self.actor.sample(state, self.generator)
        actor_loss = (alpha * logp - self._q(self.critics, state, omega, a)).mean()
        optimizer_step(self.actor_optimizer, actor_loss, self.actor.parameters(), self.config.training.grad_clip)

        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        optimizer_step(self.alpha_optimizer, alpha_loss, [self.log_alpha], 0.0)
        soft_update(self.target_critics, self.critics, self.config.training.tau)
        return {"critic_loss": float(critic_loss.item()), "actor_loss": float(actor_loss.item()),
                "alpha": float(alpha.item())}

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "critics": self.critics.state_dict(),
                "target_critics": self.target_critics.state_dict(), "log_alpha": self.log_alpha.detach().clone(),
                "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict(),
                "alpha_optimizer": self.alpha_optimizer.state_dict(),
                "generator": self.generator.get_state()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.actor.load_state_dict(d["actor"])
        self.critics.load_state_dict(d["critics"])
        self.target_critics.load_state_dict(d["target_critics"])
        with torch.no_grad():
            self.log_alpha.copy_(d["log_alpha"])
        self.actor_optimizer.load_state_dict(d["actor_optimizer"])
        self.critic_optimizer.load_state_dict(d["critic_optimizer"])
        self.alpha_optimizer.load_state_dict(d["alpha_optimizer"])
        self.generator.set_state(d["generator"])
