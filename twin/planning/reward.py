"""The adaptive multi-objective reward (paper Sec. III-F): five normalised terms and the WeightNet.

``R_t = sum_j omega_j Phi_j`` over Phi = (thr, cov, bal, energy, coll), each in [0, 1], higher
is better (the two penalties enter as "1 - cost" utilities, as the paper normalises them).

WeightNet objective (the paper leaves it open). ``pi_omega`` maps the global state at the start
of an episode to the 5-simplex (Algorithm 2, line 3) and holds for the episode. Maximising the
reward itself over omega is degenerate (all weight goes to whichever Phi is largest, typically
Phi_coll or Phi_energy near 1), so omega is treated as a meta-action judged by a fixed,
omega-independent long-term utility: the discounted episode return of the *reference* reward
``U = sum_t gamma^t (w_ref . Phi_t)``, w_ref = the fixed weights of the config. The net is
trained by REINFORCE with a Gaussian on its logits and a running-mean baseline, once per episode;
``weight_prior`` > 0 adds a Gaussian prior on the mean logits centred on w_ref's, the restoring
force that the single-sample gradient lacks (without it the mean walks on noise, to the simplex's
faces on some 2000-episode runs, docs/PLANNING.md).
The weights then act as learned, state-dependent reward shaping towards the reference utility;
the fixed-weight option uses w_ref directly.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn

from twin.planning import PlanningConfig

EPS = 1e-9


def _unit(v: float) -> float:
    """v clipped to [0, 1] (NaN stays NaN, as with np.clip)."""
    return v if 0.0 <= v <= 1.0 or v != v else (0.0 if v < 0.0 else 1.0)


def phi_thr(snr_db: np.ndarray, n_users: int, snr_max_db: float) -> float:
    """Normalised throughput: sum_u log2(1 + SNR_u) / (N_users log2(1 + SNR_max)), clipped to [0, 1].

    ``snr_db`` (k,) holds the served users' link SNR [dB]; B cancels (each term is the user's own
    link capacity B log2(1 + SNR), as in the paper's Eq., not the load-shared rate).
    """
    if n_users <= 0:
        return 0.0
    se = np.log2(1.0 + np.power(10.0, np.asarray(snr_db, dtype=np.float64) / 10.0))
    return _unit(float(se.sum()) / (n_users * math.log2(1.0 + 10.0 ** (snr_max_db / 10.0))))


def phi_cov(q_u: np.ndarray, w_u: np.ndarray | None = None) -> float:
    """Weighted URLLC coverage quality sum w_u Q_u / sum w_u (1 when there is no URLLC user)."""
    q = np.asarray(q_u, dtype=np.float64)
    if q.size == 0:
        return 1.0
    w = np.ones_like(q) if w_u is None else np.asarray(w_u, dtype=np.float64)
    return float((w * q).sum() / max(w.sum(), EPS))


def phi_bal(load: np.ndarray) -> float:
    """Load balance (n_bar - sigma_n) / (n_bar + eps) over the per-UAV user counts, clipped to [0, 1]."""
    n = np.asarray(load, dtype=np.float64).ravel().tolist()  # one count per UAV: plain floats
    if not n:
        return 0.0
    mean = math.fsum(n) / len(n)
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in n) / len(n))
    return _unit((mean - std) / (mean + 1e-6))


def phi_energy(distance_m: np.ndarray, v_max_mps: float, dt_s: float) -> float:
    """1 - sum_i |dp_i| / (N_UAV v_max dt): 1 when hovering, 0 when all fly at full speed."""
    d = np.asarray(distance_m, dtype=np.float64)
    return _unit(1.0 - float(d.sum()) / (max(d.size, 1) * v_max_mps * dt_s))


def phi_coll(uav_xyz: np.ndarray, d_shift_m: float, k_scale_m: float) -> float:
    """1 - mean over UAV pairs of exp(-max(0, d_ij - d_shift) / k_scale) (1 with fewer than two UAVs).

    A penalty as a "1 - cost" utility, like Phi_energy: a pair closer than d_shift costs 1, the
    cost decays over k_scale beyond it. (The paper's exp(-|d_ij - d_shift| / k_scale) peaks at
    d_shift; as a utility it pays the fleet for holding a d_shift formation, which outweighed
    the whole coverage term between a learner and k-means, docs/PLANNING.md.)
    """
    p = np.asarray(uav_xyz, dtype=np.float64).tolist()  # a handful of UAVs: plain floats are faster
    m = len(p)
    if m < 2:
        return 1.0
    total = 0.0
    for i in range(m):
        xi, yi, zi = p[i]
        for j in range(i + 1, m):
            xj, yj, zj = p[j]
            d = math.sqrt((xi - xj) ** 2 + (yi - yj) ** 2 + (zi - zj) ** 2)
            total += math.exp(-max(0.0, d - d_shift_m) / k_scale_m)
    return 1.0 - total / (m * (m - 1) // 2)


def jain(x: np.ndarray) -> float:
    """Jain's fairness index (sum x)^2 / (n sum x^2) in [1/n, 1] (1 for an all-zero vector)."""
    x = np.asarray(x, dtype=np.float64)
    s2 = float((x * x).sum())
    return 1.0 if x.size == 0 or s2 <= 0 else float(min(1.0, x.sum() ** 2 / (x.size * s2)))


# ---------------------------------------------------------------------- WeightNet
class WeightNet(nn.Module):
    """pi_omega: global state (d,) -> logits (5,); ``softmax`` gives a point of the 5-simplex."""

    def __init__(self, state_dim: int, hidden: int = 64) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(state_dim, hidden), nn.ReLU(), nn.Linear(hidden, 5))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state)


def utility(phis: np.ndarray, reference: np.ndarray, gamma: float) -> float:
    """Discounted reference utility sum_t gamma^t (w_ref . Phi_t) of an episode's (T, 5) terms."""
    phis = np.asarray(phis, dtype=np.float64).reshape(-1, 5)
    return float((gamma ** np.arange(len(phis)) * (phis @ np.asarray(reference, dtype=np.float64))).sum())


class AdaptiveWeights:
    """The reward weights of a run: fixed, or the WeightNet trained by REINFORCE (module doc).

    Args:
        state_dim: global state size.
        config: planning config (``weights``, the fixed/reference weights, ``weight_lr``, ``weight_sigma``).
        generator: torch generator for the net's initialisation.
    """

    def __init__(self, state_dim: int, config: PlanningConfig, generator: torch.Generator) -> None:
        self.adaptive = config.weights == "adaptive"
        self.reference = np.asarray(config.fixed_weights, dtype=np.float64)
        self.sigma = float(config.weight_sigma)
        self.prior = float(config.weight_prior)
        self.net = WeightNet(state_dim)
        init_uniform(self.net, generator)
        ref = torch.log(torch.as_tensor(self.reference, dtype=torch.float32) + 1e-3)  # the reference's logits
        with torch.no_grad():  # start at the reference weights
            self.net.net[-1].weight.mul_(0.01)
            self.net.net[-1].bias.copy_(ref)
        self._ref_logits = ref - ref.mean()  # softmax ignores a common shift: compare centred logits
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=config.weight_lr)
        self.baseline = 0.0
        self.episodes = 0
        self._episode: tuple[torch.Tensor, torch.Tensor] | None = None

    def choose(self, state: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """omega (5,) for an episode starting in ``state``; explores with ``rng``, the mean without."""
        if not self.adaptive:
            return self.reference.copy()
        s = torch.as_tensor(state, dtype=torch.float32)
        with torch.no_grad():
            mean = self.net(s)
        logits = mean
        if rng is not None:
            logits = mean + torch.as_tensor(rng.standard_normal(5) * self.sigma, dtype=torch.float32)
            self._episode = (s, logits)
        return torch.softmax(logits.double(), dim=-1).numpy()

    def utility(self, phis: np.ndarray, gamma: float) -> float:
        """Discounted reference utility sum_t gamma^t (w_ref . Phi_t) of an episode's (T, 5) terms."""
        return utility(phis, self.reference, gamma)

    def update(self, utility: float) -> float | None:
        """One REINFORCE step for the episode just played; returns the loss (None when fixed)."""
        if not self.adaptive or self._episode is None:
            return None
        s, logits = self._episode
        self._episode = None
        self.episodes += 1
        if self.episodes == 1:
            self.baseline = utility
        advantage = utility - self.baseline
        self.baseline += 0.05 * (utility - self.baseline)
        mean = self.net(s)
        log_prob = -0.5 * (((logits - mean) / self.sigma) ** 2).sum()
        loss = -advantage * log_prob
        if self.prior > 0:  # a Gaussian prior on the mean logits, centred on the reference weights'
            loss = loss + self.prior * ((mean - mean.mean() - self._ref_logits) ** 2).sum()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return float(loss.detach())

    def state_dict(self) -> dict[str, Any]:
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
                "baseline": self.baseline, "episodes": self.episodes}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.net.load_state_dict(d["net"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.baseline, self.episodes = float(d["baseline"]), int(d["episodes"])


def init_uniform(module: nn.Module, generator: torch.Generator) -> None:
    """PyTorch's default Linear initialisation (U(+-1/sqrt(fan_in))), drawn from ``generator``."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            bound = 1.0 / math.sqrt(layer.in_features)
            with torch.no_grad():
                layer.weight.uniform_(-bound, bound, generator=generator)
                if layer.bias is not None:
                    layer.bias.uniform_(-bound, bound, generator=generator)
