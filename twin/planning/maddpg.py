"""MADDPG (Lowe et al. 2017) as Algorithm 2 uses it: per-UAV actors, centralised critics.

Each UAV i has an actor mu_i(o_i) -> a_i in [-1, 1]^3 and a critic Q_i(s, a_1..a_N) on the
global state and the joint action, each with a target copy updated by Polyak averaging (tau).
The critic is vector valued: Q_i(s, a) in R^5 estimates the discounted return of each reward
term Phi_j separately, and the scalar value is omega . Q_i (the weights stored with the
transition). This keeps the critic's targets valid whatever the WeightNet picks for an episode.

    y        = Phi + gamma * target_critic_i(s', mu'_1(o'_1), ..., mu'_N(o'_N))       (5,)
    L_critic = mean || critic_i(s, a) - y ||^2
    L_actor  = -mean omega . critic_i(s, a_1, .., mu_i(o_i), .., a_N)

Exploration: Gaussian noise on the actions, std decaying linearly from noise_start to noise_end
over noise_decay_episodes (:func:`noise_std`). MADDPG-PIS and MADDPG share this code; they differ
only in where Phi_cov comes from (the env's coverage mode).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from torch import nn

from twin.planning import PlanningConfig
from twin.planning.reward import init_uniform


def mlp(inp: int, out: int, hidden: int) -> nn.Sequential:
    """Two hidden ReLU layers."""
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, out))


class Actor(nn.Module):
    """mu_i: observation (obs_dim,) -> action (3,) in [-1, 1]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(obs_dim, act_dim, hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class Critic(nn.Module):
    """Q_i: (global state, joint action) -> (5,) per-term values."""

    def __init__(self, state_dim: int, joint_act_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(state_dim + joint_act_dim, 5, hidden)

    def forward(self, state: torch.Tensor, joint_action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([state, joint_action], dim=-1))


def noise_std(config: PlanningConfig, episode: int) -> float:
    """Exploration std at ``episode`` (1-based): linear from noise_start to noise_end."""
    f = min(1.0, max(0, episode - 1) / config.noise_decay_episodes)
    return config.noise_start + f * (config.noise_end - config.noise_start)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- tau * source + (1 - tau) * target."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.mul_(1.0 - tau).add_(s, alpha=tau)


class Maddpg:
    """The learner for n_agents UAVs (observations obs_dim, global state state_dim, actions 3)."""

    name = "maddpg"

    def __init__(self, n_agents: int, obs_dim: int, state_dim: int, config: PlanningConfig,
                 generator: torch.Generator, act_dim: int = 3) -> None:
        self.n, self.act_dim, self.config = n_agents, act_dim, config
        h = config.hidden
        self.actors = nn.ModuleList(Actor(obs_dim, act_dim, h) for _ in range(n_agents))
        self.critics = nn.ModuleList(Critic(state_dim, n_agents * act_dim, h) for _ in range(n_agents))
        init_uniform(self.actors, generator)
        init_uniform(self.critics, generator)
        self.target_actors = copy.deepcopy(self.actors)
        self.target_critics = copy.deepcopy(self.critics)
        self.actor_optimizers = [torch.optim.Adam(a.parameters(), lr=config.actor_lr) for a in self.actors]
        self.critic_optimizers = [torch.optim.Adam(c.parameters(), lr=config.critic_lr) for c in self.critics]

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        """(m, 3) actions for observations ``obs`` (m, obs_dim); Gaussian noise of std ``noise``."""
        o = torch.as_tensor(obs, dtype=torch.float32)
        with torch.no_grad():
            a = torch.stack([actor(o[i]) for i, actor in enumerate(self.actors)]).numpy().astype(np.float64)
        if noise > 0 and rng is not None:
            a = a + noise * rng.standard_normal(a.shape)
        return np.clip(a, -1.0, 1.0)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step of every critic and actor, then the target networks."""
        obs, state, action = batch["obs"], batch["state"], batch["action"]
        B = state.shape[0]
        joint = action.reshape(B, -1)
        gamma, tau = self.config.gamma, self.config.tau
        with torch.no_grad():
            next_action = torch.cat([mu(batch["next_obs"][:, j]) for j, mu in enumerate(self.target_actors)], dim=-1)
        critic_losses, actor_losses = [], []
        for i in range(self.n):
            with torch.no_grad():
                y = batch["phi"] + gamma * (1.0 - batch["done"])[:, None] * \
                    self.target_critics[i](batch["next_state"], next_action)
            critic_loss = ((self.critics[i](state, joint) - y) ** 2).mean()
            self.critic_optimizers[i].zero_grad()
            critic_loss.backward()
            self.critic_optimizers[i].step()

            acts = [action[:, j] if j != i else self.actors[i](obs[:, i]) for j in range(self.n)]
            q = self.critics[i](state, torch.cat(acts, dim=-1))
            actor_loss = -(batch["omega"] * q).sum(-1).mean()
            self.actor_optimizers[i].zero_grad()
            actor_loss.backward()
            self.actor_optimizers[i].step()
            critic_losses.append(critic_loss.item())
            actor_losses.append(actor_loss.item())
        for i in range(self.n):
            soft_update(self.target_actors[i], self.actors[i], tau)
            soft_update(self.target_critics[i], self.critics[i], tau)
        return {"critic_loss": float(np.mean(critic_losses)), "actor_loss": float(np.mean(actor_losses))}

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "actors": self.actors.state_dict(), "critics": self.critics.state_dict(),
            "target_actors": self.target_actors.state_dict(), "target_critics": self.target_critics.state_dict(),
            "actor_optimizers": [o.state_dict() for o in self.actor_optimizers],
            "critic_optimizers": [o.state_dict() for o in self.critic_optimizers],
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        for key in ("actors", "critics", "target_actors", "target_critics"):
            getattr(self, key).load_state_dict(d[key])
        for opt, sd in zip(self.actor_optimizers + self.critic_optimizers,
                           list(d["actor_optimizers"]) + list(d["critic_optimizers"])):
            opt.load_state_dict(sd)
