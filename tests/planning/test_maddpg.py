"""MADDPG's critic initialisation: ``critic_init = "return"`` starts every critic at the
minibatch's stationary per-term return; the default leaves PyTorch's near-zero values. Its
multi-tensor optimiser and target kernels compute what the per-tensor ones do, bit for bit."""

from __future__ import annotations

import numpy as np
import torch

from twin.planning import planning_config
from twin.planning.maddpg import Maddpg, adam, mlp, soft_update

M, OBS, STATE = 2, 6, 4
PHI = torch.tensor([0.1, 0.3, 1.0, 0.5, 1.0])
"""n-step per-term sums of the synthetic batch (constant, so the stationary return is exact)."""
DISCOUNT = 0.8


def batch(n: int = 64, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, M, OBS, generator=g) * 2 - 1
    state = torch.rand(n, STATE, generator=g) * 2 - 1
    return {"obs": obs, "state": state, "action": torch.rand(n, M, 3, generator=g) * 2 - 1,
            "phi": PHI.expand(n, 5).clone(), "omega": torch.full((n, 5), 0.2),
            "next_obs": obs.flip(0), "next_state": state.flip(0), "discount": torch.full((n,), DISCOUNT)}


def mean_values(agent: Maddpg, b: dict[str, torch.Tensor]) -> list[np.ndarray]:
    with torch.no_grad():
        return [q(b["state"], b["obs"], b["action"]).mean(0).numpy()
                for sets in (agent.critics, agent.target_critics) for pair in sets for q in pair]


def test_return_init_starts_every_critic_at_the_stationary_return() -> None:
    want = (PHI / (1 - DISCOUNT)).numpy()  # (0.5, 1.5, 5, 2.5, 5)
    cfg = planning_config(hidden=16, critic_init="return", critic_lr=1e-9)
    agent = Maddpg(M, OBS, STATE, cfg, torch.Generator().manual_seed(0))
    b = batch()
    before = mean_values(agent, b)
    assert all(np.abs(v).max() < 1.0 for v in before)  # PyTorch's init: near 0, far from want
    agent.update(b)
    for v in mean_values(agent, b):  # online and target critics, both of the twin pair
        np.testing.assert_allclose(v, want, atol=1e-3)


def test_default_init_leaves_the_values_alone() -> None:
    cfg = planning_config(hidden=16, critic_lr=1e-9)
    a = Maddpg(M, OBS, STATE, cfg, torch.Generator().manual_seed(0))
    b = batch()
    before = mean_values(a, b)
    a.update(b)
    for x, y in zip(before, mean_values(a, b)):
        np.testing.assert_allclose(x, y, atol=1e-3)


def test_return_init_without_discounting_keeps_the_start() -> None:
    cfg = planning_config(hidden=16, critic_init="return", critic_lr=1e-9, gamma=1.0)
    a = Maddpg(M, OBS, STATE, cfg, torch.Generator().manual_seed(0))
    b = {**batch(), "discount": torch.ones(64)}  # gamma^n = 1: no stationary level
    before = mean_values(a, b)
    a.update(b)
    for x, y in zip(before, mean_values(a, b)):
        np.testing.assert_allclose(x, y, atol=1e-3)


def test_multi_tensor_kernels_give_the_per_tensor_values_exactly() -> None:
    """foreach Adam, foreach gradient clipping and the two-kernel soft update against PyTorch's
    per-tensor defaults: 30 steps, every parameter equal to the bit (the speed-up changes no
    figure)."""

    def train(fast: bool) -> list[torch.Tensor]:
        torch.manual_seed(0)
        net, target = mlp(7, 5, 16), mlp(7, 5, 16)
        opt = adam(net.parameters(), 1e-2) if fast else torch.optim.Adam(net.parameters(), lr=1e-2, foreach=False)
        x = torch.randn(64, 7, generator=torch.Generator().manual_seed(1))
        for _ in range(30):
            opt.zero_grad()
            (net(x) ** 2).mean().backward()
            torch.nn.utils.clip_grad_norm_(list(net.parameters()), 0.05, foreach=fast)
            opt.step()
            if fast:
                soft_update(target, net, 0.01)
            else:
                with torch.no_grad():
                    for t, s in zip(target.parameters(), net.parameters()):
                        t.mul_(1.0 - 0.01).add_(s, alpha=0.01)
        return [p.detach().clone() for p in (*net.parameters(), *target.parameters())]

    for a, b in zip(train(True), train(False)):
        assert torch.equal(a, b)


def test_freezing_the_critics_in_the_actor_step_changes_nothing() -> None:
    """The actor's step runs with the critic's parameters frozen (no weight gradients computed and
    thrown away): 12 updates (6 actor steps) leave every parameter and optimiser moment equal to
    the bit to the same updates without freezing."""
    cfg = planning_config(hidden=16, critic_warmup_updates=0)

    def run(freeze: bool) -> list[torch.Tensor]:
        agent = Maddpg(M, OBS, STATE, cfg, torch.Generator().manual_seed(0))
        agent.freeze_critics = freeze
        for k in range(12):
            agent.update(batch(seed=k))
        opt = [t for o in agent.actor_optimizers + agent.critic_optimizers for s in o.state.values()
               for t in s.values()]
        return [p.detach().clone() for p in (*agent.actors.parameters(), *agent.critics.parameters(),
                                             *agent.target_actors.parameters())] + opt

    for a, b in zip(run(True), run(False), strict=True):
        assert torch.equal(a, b)
