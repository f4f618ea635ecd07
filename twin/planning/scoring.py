"""The scoring actor: a deterministic policy that picks one of its UAV's candidate poses.

The candidates are those of a sensor with one reading per pose
(:func:`twin.planning.observations.scoring_layout`): with the look-ahead sensor in the observation
(``observe_ahead``: a reading per candidate pose of the UAV's grid,
:func:`twin.planning.observations.ahead`) its grid, whose first-best is the look-ahead rule's
choice; on the paper's observation the LoS probes (here and 8 bearings, flown to at h_max,
:func:`twin.planning.observations.probe_layout`), whose first-best is the probe rule's. MADDPG's
actor (``actor = "scores"``) scores every candidate from its reading, its geometry and the rest of
the observation,

    h_k  = relu(C(context) + G geo_k + u_1 r_k + u_2 (r_k - max_j r_j) + u_3 rank_k)   (SCORE_HIDDEN,)
    s_k  = g (v . h_k + b) - beta k             one score per candidate of the shortlist (k its place)
    a    = a_{argmax s}

over a shortlist of the candidates in the rule's order (the largest readings, ties to the shorter
leg, then the first; rank_k the place on it over its length; beta, learnt, starts at ``RULE_PRIOR``
and the gain g at 0, so the untrained actor plays the rule), with
r_k the reading (x ``READING_SCALE``), geo_k the candidate's offset and altitude, context
the observation without the sensor (plus the agent id) through two ReLU layers, and a_k the env
action that flies to candidate k (:meth:`twin.planning.observations.CandidateLayout.actions`). The
action taken is a candidate's exactly (so the policy can express the rule, the argmax of the
reading). RL trains the scores through p = softmax(s): MADDPG's actor loss is the
critic's expected value of the choice, sum_k p_k Q(a_k) (:mod:`twin.planning.maddpg`), over the
listed candidates and their readings that :meth:`ScoringActor.forward` leaves in ``listed`` and
``listed_reading``. One hidden layer over (candidate, context) pairs: the first layer is a sum
of per-context and per-candidate terms, so the cost is that of one elementwise pass over
B x m x n x hidden, not an MLP per candidate.

A teacher's label a* trains the scores by cross-entropy on the candidate whose action is
nearest a* (:meth:`ScoringActor.imitation`), the classification form of behaviour cloning.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

SHORTLIST = 32
"""Candidates scored per UAV: those with the largest readings, ties to the shorter leg (the rule's
order); the rest are never picked. The rule's choice is always on the list, first. The probes'
9 candidates are all listed."""
SCORE_HIDDEN = 32
"""Hidden units of the per-candidate layer (the context layers have ``planning.training.hidden``): the
B x m x n x SCORE_HIDDEN pass is the actor's whole cost."""
RULE_PRIOR = 1.0
"""The scores start at -RULE_PRIOR x the place on the shortlist (a learnt scale), the network's
term at zero (a learnt gain that starts at 0, ReZero, Bachlechner et al. 2021): the untrained
actor plays its sensor's rule, and imitation and the critic's gradient move it from there."""
READING_SCALE = 10.0
"""A reading enters the scores times this: the look-ahead sensor's share of the URLLC users (one
user of 30 -> 0.33), a probe's count over PROBE_SCALE = 10 (one user -> 1)."""


def flown_actions(offsets: torch.Tensor, altitudes: torch.Tensor, climb: float, z: torch.Tensor) -> torch.Tensor:
    """(..., k, 3) the env actions that fly to candidates of horizontal ``offsets`` (..., k, 2) and
    target ``altitudes`` (..., k) from altitude features ``z`` (..., 1), as
    :meth:`twin.planning.observations.CandidateLayout.actions` (clipped to [-1, 1])."""
    dz = (altitudes - z) * climb
    return torch.cat([offsets.expand(*dz.shape, 2), dz[..., None]], -1).clamp(-1.0, 1.0)


class ScoringActor(nn.Module):
    """mu: actor input (in_dim,) -> (action (3,), scores (n,)) over the candidates of ``layout``
    (:class:`twin.planning.observations.CandidateLayout`; its indices are into the actor's input)."""

    def __init__(self, layout: Any, in_dim: int, hidden: int) -> None:
        super().__init__()
        self.start, self.n = int(layout.start), len(layout)
        self.climb = float(layout.climb)
        geo = np.column_stack([layout.offsets, layout.altitudes])
        self.register_buffer("geo", torch.as_tensor(geo, dtype=torch.float32), persistent=False)
        self.register_buffer("offsets", torch.as_tensor(np.asarray(layout.offsets), dtype=torch.float32),
                             persistent=False)
        self.register_buffer("altitudes", torch.as_tensor(np.asarray(layout.altitudes), dtype=torch.float32),
                             persistent=False)
        self.register_buffer("offsets2", torch.as_tensor(np.asarray(layout.legs), dtype=torch.float32),
                             persistent=False)
        self.context = nn.Sequential(nn.Linear(in_dim - self.n, hidden), nn.ReLU(), nn.Linear(hidden, SCORE_HIDDEN))
        self.candidate = nn.Linear(3, SCORE_HIDDEN, bias=False)
        self.reading = nn.Linear(3, SCORE_HIDDEN, bias=False)
        k = min(SHORTLIST, self.n)
        place = torch.arange(k, dtype=torch.float32)
        self.register_buffer("place", place, persistent=False)  # 0 the rule's choice, k - 1 the last listed
        self.register_buffer("rank", place / max(k - 1, 1), persistent=False)  # the place over the list's length
        self.out = nn.Linear(SCORE_HIDDEN, 1)
        self.prior = nn.Parameter(torch.tensor(RULE_PRIOR))
        self.gain = nn.Parameter(torch.zeros(()))  # ReZero: the network's term starts at 0
        self.listed: torch.Tensor | None = None
        self.listed_reading: torch.Tensor | None = None
        self.last_places: np.ndarray | None = None
        """(m,) each UAV's place on its shortlist that the last :meth:`act` flew to (0: the rule's
        choice)."""

    def shortlist(self, x: torch.Tensor) -> torch.Tensor:
        """(..., k) indices of the candidates scored: the head of the rule's order
        (:meth:`twin.planning.observations.CandidateLayout.order`, the same sorts in torch)."""
        dz = ((self.altitudes - x[..., 2:3]) * self.climb).clamp(-1.0, 1.0)
        leg2 = (self.offsets2 + dz * dz).clamp(max=1.0)  # the squared leg over the reach, as the rule's
        # the rule's order: reading down, then leg up, then grid order (two stable sorts)
        by_leg = torch.sort(leg2, dim=-1, stable=True).indices
        r = x[..., self.start:self.start + self.n].gather(-1, by_leg)
        by_reading = torch.sort(r, dim=-1, descending=True, stable=True).indices
        return by_leg.gather(-1, by_reading[..., :min(SHORTLIST, self.n)])

    def candidate_actions(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """(..., k, 3) the env action of candidates ``idx`` (..., k) for inputs ``x`` (..., in_dim)."""
        return flown_actions(self.offsets[idx], self.altitudes[idx], self.climb, x[..., 2:3])

    def listed_readings(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """(..., k) the readings (x ``READING_SCALE``) of candidates ``idx`` (..., k)."""
        return x[..., self.start:self.start + self.n].gather(-1, idx) * READING_SCALE

    def scores(self, x: torch.Tensor, idx: torch.Tensor, r: torch.Tensor | None = None) -> torch.Tensor:
        """(..., k) the scores of candidates ``idx`` (..., k), whose readings are ``r``
        (:meth:`listed_readings`, computed when not given)."""
        r = self.listed_readings(x, idx) if r is None else r
        ctx = self.context(torch.cat([x[..., :self.start], x[..., self.start + self.n:]], -1))
        rank = self.rank.expand(r.shape)
        rd = torch.stack([r, r - r[..., :1], rank], -1)  # (..., k, 3); the list is sorted, r[0] the largest
        h = torch.relu(ctx[..., None, :] + self.candidate(self.geo)[idx] + self.reading(rd))
        return self.gain * self.out(h)[..., 0] - self.prior * self.place

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        idx = self.shortlist(x)
        r = self.listed_readings(x, idx)
        s = self.scores(x, idx, r)
        acts = self.candidate_actions(x, idx)
        # what :meth:`imitation` labels against and the critic values (the same minibatch's forward)
        self.listed = acts.detach()
        self.listed_reading = r.detach()
        return acts.gather(-2, s.argmax(-1)[..., None, None].expand(*s.shape[:-1], 1, 3))[..., 0, :], s

    def act(self, x: np.ndarray) -> np.ndarray:
        """(m, 3) float32 the action :meth:`forward` takes for inputs ``x`` (m, in_dim), in numpy:
        one decision's forward pass without torch's per-operation overhead (its latency:
        docs/EXPERIMENTS.md). The same sorts, gathers and float32 products as
        :meth:`forward` (tested: the same candidate). It reads the parameters' storage each call,
        so an update in place or a loaded state is what it plays."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        p = {k: v.detach().cpu().numpy() for k, v in self.named_parameters()}
        alt, off = self.altitudes.cpu().numpy(), self.offsets.cpu().numpy()
        reading = x[:, self.start:self.start + self.n]
        dz = np.clip((alt - x[:, 2:3]) * np.float32(self.climb), -1.0, 1.0)
        leg2 = np.minimum(self.offsets2.cpu().numpy() + dz * dz, np.float32(1.0))
        by_leg = np.argsort(leg2, axis=-1, kind="stable")
        r = np.take_along_axis(reading, by_leg, -1)
        k = min(SHORTLIST, self.n)
        idx = np.take_along_axis(by_leg, np.argsort(-r, axis=-1, kind="stable")[:, :k], -1)
        r = np.take_along_axis(reading, idx, -1) * np.float32(READING_SCALE)
        c = np.concatenate([x[:, :self.start], x[:, self.start + self.n:]], -1)
        c = np.maximum(c @ p["context.0.weight"].T + p["context.0.bias"], 0.0)
        ctx = c @ p["context.2.weight"].T + p["context.2.bias"]
        rd = np.stack([r, r - r[:, :1], np.broadcast_to(self.rank.cpu().numpy(), r.shape)], -1)
        geo = self.geo.cpu().numpy() @ p["candidate.weight"].T
        h = np.maximum(ctx[:, None, :] + geo[idx] + rd @ p["reading.weight"].T, 0.0)
        sc = p["gain"] * (h @ p["out.weight"][0] + p["out.bias"][0]) - p["prior"] * self.place.cpu().numpy()
        self.last_places = sc.argmax(-1)
        best = idx[np.arange(len(idx)), self.last_places]
        dz = (alt[best] - x[:, 2]) * np.float32(self.climb)
        return np.clip(np.column_stack([off[best], dz]), -1.0, 1.0).astype(np.float32)

    def imitation(self, scores: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
        """(...,) cross-entropy of ``scores`` (over the shortlist), the last forward pass's, on the
        listed candidate nearest each label action (..., 3)."""
        acts = self.listed
        if acts is None or acts.shape[:-1] != scores.shape:
            raise ValueError("imitation scores the candidates of the forward pass that made the scores; run it first")
        with torch.no_grad():
            target = ((acts - label[..., None, :]) ** 2).sum(-1).argmin(-1)
        return nn.functional.cross_entropy(scores.reshape(-1, scores.shape[-1]), target.reshape(-1),
                                           reduction="none").reshape(target.shape)


__all__ = ["flown_actions", "RULE_PRIOR", "SHORTLIST", "SCORE_HIDDEN", "READING_SCALE", "ScoringActor"]
