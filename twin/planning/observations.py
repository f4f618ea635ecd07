"""The agents' observations and the critics' global state, block by block.

Observation of UAV i (all in [-1, 1]; see docs/PLANNING.md):

- own pose: zeros for x, y (a policy places itself relative to users and UAVs, it cannot
  memorise places), altitude over [h_min, h_max]                           (3)
- every other UAV's pose relative to i, same scaling, in agent order      (3 (m - 1))
- the share of the users that i serves                                    (1)
- its K nearest URLLC users: offset over the radio range, covered by i, covered by another (4 K)
- the episode's reward weights omega (the WeightNet's choice; the reference weights until
  ``set_weights``)                                                         (5)
- the offset to its own demand cluster's centre and the cluster's share (:func:`cluster`)  (3)
- ``observe_probes``: LoS probes around and above it (:func:`probes`)  (10)
- ``observe_walls``: its distance to the flight box's four side walls over one step's reach (4)
- ``observe_ahead``: the look-ahead sensor on the candidate grid (:func:`ahead`)  (``AHEAD``)

``state()`` (critics): all poses (3 m), global S x S grids of URLLC, eMBB and uncovered URLLC
users (3 S^2), every UAV's load share (m), the episode's elapsed fraction (1) and omega (5).
Omega is an input of both so that the policy (and its critic) can act on the weights it is
rewarded by: the WeightNet's choice changes behaviour, which is what gives its update a signal.

Each block is a function of the env (its world, service and config) returning (m, k); the env's
observation is their concatenation in the order above (:func:`observations`), clipped to
[-1, 1] and cast to float32.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from twin.geometry import URLLC_WEIGHT, kmeans, nearest_k
from twin.planning.placement import ALTITUDES, BEARINGS, RINGS, CandidateGrid, cover, greedy, improve, segments_clear

PROBES = 8
"""Bearings of the LoS probes in the observation (``observe_probes``)."""
PROBE_BEARINGS = np.column_stack([np.cos(2.0 * np.pi * np.arange(PROBES) / PROBES),
                                  np.sin(2.0 * np.pi * np.arange(PROBES) / PROBES)])
"""(PROBES, 2) unit vectors of the probe bearings, in observation order."""
AHEAD = len(RINGS[1:]) * BEARINGS * len(ALTITUDES) + len(ALTITUDES)
"""Candidates of the look-ahead sensor (``observe_ahead``): the default candidate grid."""
PROBE_SCALE = 10.0
"""A probe's user count is observed over this many users (clipped to 1)."""
TIE_BREAK = 1e-3
"""Each user a look-ahead candidate reaches adds TIE_BREAK x the probability that its link clears
the SNR threshold under shadowing and fading (:meth:`twin.radio.channel.Channel.los_link_probability`)
to the candidate's reading: never enough to outweigh one more user left to it (30 users add at most
0.03), so among poses that leave a UAV as many users the one whose links are surer reads higher."""


@dataclass(frozen=True)
class CandidateLayout:
    """Where an observation holds a sensor with one reading per candidate pose, and what each
    candidate is, read by an actor that scores them (``actor = "scores"``): the look-ahead sensor
    (``observe_ahead``, :meth:`AheadSensor.layout`) or, without it, the LoS probes
    (:func:`probe_layout`). Candidate k's env action is ``clip((offsets[k], (altitudes[k] - z) *
    climb), -1, 1)``, z the observed altitude feature (index 2): for the look-ahead sensor the
    action :meth:`twin.planning.placement.CandidateGrid.poses` flies, for the probes the probe rule's."""

    start: int  # index of candidate 0's feature
    offsets: np.ndarray  # (n, 2): horizontal offsets over one step's reach (v_max dt)
    altitudes: np.ndarray  # (n,): target altitudes as fractions of [h_min, h_max]
    climb: float  # (h_max - h_min) over the reach
    legs: np.ndarray  # (n,) float32: the squared horizontal leg over the reach's, as the rules order ties

    def __len__(self) -> int:
        return len(self.altitudes)

    def order(self, reading: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(..., n) the candidates in the look-ahead rule's order for readings (..., n) and altitude
        features (...,): reading down, then the leg up, then grid order; in float32, as observed
        (the scoring actor's shortlist is this order's head, computed the same way)."""
        r = np.asarray(reading, dtype=np.float32)
        z = np.asarray(z, dtype=np.float32)
        dz = np.clip((self.altitudes.astype(np.float32) - z[..., None]) * np.float32(self.climb), -1.0, 1.0)
        leg2 = np.minimum(self.legs + dz * dz, np.float32(1.0))
        by_leg = np.argsort(leg2, axis=-1, kind="stable")
        by_reading = np.argsort(-np.take_along_axis(r, by_leg, -1), axis=-1, kind="stable")
        return np.take_along_axis(by_leg, by_reading, -1)

    def actions(self, z: np.ndarray) -> np.ndarray:
        """(..., n, 3) candidate actions for altitude features ``z`` (...,)."""
        z = np.asarray(z, dtype=np.float64)
        dz = (self.altitudes - z[..., None]) * self.climb
        off = np.broadcast_to(self.offsets, (*dz.shape, 2))
        return np.clip(np.concatenate([off, dz[..., None]], -1), -1.0, 1.0)


class AheadSensor:
    """The look-ahead sensor's parts, made once per env: the candidate grid (the oracle's and the
    predictive planner's :class:`twin.planning.placement.CandidateGrid`), the q_pred source
    (``planning.pis_estimator``: the LSTM-MDN's table where one is trained, constant velocity
    otherwise) and the reach (radio range and the SNR threshold's distance)."""

    def __init__(self, env: Any) -> None:
        from twin.coverage.qpred import q_pred_source

        w, cfg = env.world, env.config
        self.grid = CandidateGrid(w)
        choice = cfg.pis_estimator if cfg.pis_estimator in ("auto", "mdn") else "builtin"
        self.engine, self.q_pred = q_pred_source(env.scenario, choice, w.stride)
        self.reach_m = env.channel.los_range_m(cfg.snr_min_db)
        reach = w.v_max * w.dt_s
        n_alt = len(self.grid.altitudes)
        self.offsets = np.repeat(self.grid.offsets / reach, n_alt, axis=0)
        self.altitudes = np.tile((self.grid.altitudes - w.h_min) / max(w.h_max - w.h_min, 1e-9), len(self.grid.offsets))
        self.climb = (w.h_max - w.h_min) / reach
        self.placement = np.full(w.n_uavs, -1, dtype=np.int64)

    def layout(self, start: int) -> CandidateLayout:
        """The sensor's candidates as an observation holds them from index ``start``."""
        legs = (self.offsets.astype(np.float32) ** 2).sum(-1)
        return CandidateLayout(start, self.offsets, self.altitudes, self.climb, legs)

    def read(self, env: Any) -> np.ndarray:
        """(m, AHEAD) the reading of every UAV of ``env`` (:func:`ahead`); the placement it is read
        against is left in ``self.placement`` (m,) (the pose index of each UAV, -1 none)."""
        w, svc = env.world, env._service
        m = w.n_uavs
        out = np.zeros((m, len(self.grid)))
        self.placement = np.full(m, -1, dtype=np.int64)
        u = svc.users
        sel = np.flatnonzero(u.urllc)
        if len(sel) == 0:
            return out
        mix = self.q_pred.advance(w.sample, u.index[sel]).mixture
        xy = (mix.weights[:, :, None] * mix.means).sum(1)
        points = np.column_stack([xy, np.full(len(xy), w.user_height)])
        snr_min = env.config.snr_min_db
        covers, sure, legs = [], [], []
        for i in range(m):
            poses = self.grid.poses(w.pos[i])
            c = cover(w.los, points, poses, self.reach_m)
            covers.append(c)
            sure.append(env.channel.los_link_probability(np.linalg.norm(poses[c.pose] - points[c.point], axis=1),
                                                         snr_min))
            legs.append(np.linalg.norm(poses - w.pos[i], axis=1))
        ones = np.ones(len(sel))
        bonus = [np.bincount(c.pose, weights=TIE_BREAK * p, minlength=len(self.grid)) for c, p in zip(covers, sure)]
        place = improve(covers, ones, greedy(covers, ones, legs).choice, legs, bonus)
        reached = np.zeros((m, len(sel)), dtype=bool)
        for i, c in enumerate(covers):
            reached[i, c.point[c.pose == place[i]]] = True
        for i, c in enumerate(covers):
            free = ~np.delete(reached, i, axis=0).any(0)
            out[i] = np.bincount(c.pose, weights=free[c.point], minlength=len(self.grid)) + bonus[i]
        self.placement = place
        return out / len(sel)


def ahead(env: Any) -> np.ndarray:
    """(m, AHEAD): the twin's look-ahead as a sensor (``env._ahead``, an :class:`AheadSensor`).

    The twin predicts every URLLC user's position at the next decision instant (q_pred's mean)
    and ray-checks it from every pose of every UAV's candidate grid (the targets one step can
    reach, flown by the flight rule; a user counts where it is within reach of the pose with LoS,
    a real ray). It places the UAVs on those poses, greedily and then by best responses
    (:func:`twin.planning.placement.greedy`, :func:`twin.planning.placement.improve`) until no
    single UAV reaches more users that no other one reaches. UAV i's reading of candidate k is
    then: the predicted users pose k reaches that no other UAV reaches from its place, plus
    ``TIE_BREAK`` x the probability that the link of each user pose k reaches clears the SNR
    threshold, as a share of the URLLC users. The argmax over it (the ``ahead`` rule) is UAV
    i's place, or a pose worth as much: the readings tell each UAV what the others leave to it,
    so the UAVs do not crowd the same users (docs/EXPERIMENTS.md measures the alternatives). The
    tie-break counts every user the pose reaches, those another UAV also reaches too: where
    every pose reaches every user (braunschweig), it sends the UAVs to the surest links instead
    of leaving them where they start, at 150 m, their links at the edge of the threshold. Reads
    the users present and their past (through q_pred), the UAVs' poses and the city, nothing after
    t_k and not the service of the moment, so a learner reads the same sensor whatever its reward
    verifies."""
    return env._ahead.read(env)


def ahead_layout(env: Any) -> CandidateLayout | None:
    """Where an observation holds the look-ahead sensor (``observe_ahead``, else None): its last block."""
    if not env.config.observe_ahead:
        return None
    return env._ahead.layout(env.obs_dim - len(env._ahead.grid))


def probe_layout(env: Any) -> CandidateLayout | None:
    """The LoS probes (``observe_probes``, else None) as candidates: the UAV's own place and the
    PROBES bearings at ``probe_m`` (the probe above is not one: the rule reads it, never picks it),
    every one flown to at h_max. Their first-best is the probe rule's choice
    (:class:`twin.planning.baselines.ProbePlanner`: the best bearing if it sees more than here,
    ties to the first, else stay; the look-ahead rule's order puts "here", the shortest leg, first
    among equal readings, and the bearings' legs are equal, so the first of tied bearings), so a
    scoring actor over them starts at that rule. The actions are the rule's while one step reaches
    the probe (``probe_m`` and the climb to h_max within v_max Delta t, as at the defaults); beyond
    that the candidate's action is clipped per axis where the rule's is scaled down whole."""
    c, w = env.config, env.world
    if not c.observe_probes:
        return None
    reach = w.v_max * w.dt_s
    start = _probes_start(c, w.n_uavs)
    offsets = np.vstack([np.zeros((1, 2)), c.probe_m / reach * PROBE_BEARINGS])
    legs = np.full(PROBES + 1, np.float32((c.probe_m / reach) ** 2), dtype=np.float32)
    legs[0] = 0.0
    return CandidateLayout(start, offsets, np.ones(PROBES + 1), (w.h_max - w.h_min) / reach, legs)


def scoring_layout(env: Any) -> CandidateLayout | None:
    """The candidates a scoring actor picks from: the look-ahead sensor's where it is observed, else
    the LoS probes' (None without either)."""
    layout = ahead_layout(env)
    return layout if layout is not None else probe_layout(env)


def nearest_urllc(env: Any) -> np.ndarray:
    """(m, 4 K): each UAV's K nearest URLLC users: offset (dx, dy) over the radio range (clipped
    to [-1, 1]), whether this UAV covers it (Q_u = 1 through it), whether another UAV does; rows
    of zeros where there are fewer than K URLLC users."""
    w, svc, K = env.world, env._service, env.config.near_users
    m = w.n_uavs
    out = np.zeros((m, K, 4))
    if K == 0:
        return out.reshape(m, 0)
    u = svc.users
    sel = np.flatnonzero(u.urllc)
    if len(sel):
        xy = u.xyz[sel, :2]
        d = xy[None, :, :] - w.pos[:, None, :2]  # (m, n, 2)
        k = min(K, len(sel))
        near = nearest_k((d * d).sum(-1), k)  # (m, k)
        rows = np.arange(m)[:, None]
        out[:, :k, :2] = np.clip(d[rows, near] / env.channel.radio.range_m, -1.0, 1.0)
        owner = np.where(svc.q_u, svc.uav[sel], -1)[near]  # (m, k) the UAV covering it, -1 none
        out[:, :k, 2] = owner == rows
        out[:, :k, 3] = (owner >= 0) & (owner != rows)
    return out.reshape(m, 4 * K)



def cluster(env: Any) -> np.ndarray:
    """(m, 3): each UAV's offset to its own demand cluster (the weighted k-means centroid of
    :func:`twin.geometry.kmeans` from the UAVs' positions, the k-means planner's
    target) over the city's larger side, and the cluster's share of the users' weight."""
    w, u = env.world, env._service.users
    m = w.n_uavs
    if len(u.index) == 0:
        return np.zeros((m, 3))
    wt = np.where(u.urllc, URLLC_WEIGHT, 1.0)
    c = kmeans(u.xyz[:, :2], wt, w.pos[:, :2])
    label = ((u.xyz[:, None, :2] - c[None, :, :]) ** 2).sum(-1).argmin(1)
    share = np.bincount(label, weights=wt, minlength=m) / wt.sum()
    return np.column_stack([(c - w.pos[:, :2]) / max(w.size), share])



def probes(env: Any) -> np.ndarray:
    """(m, PROBES + 2): the twin's ray casting as a sensor. For each UAV, at its own pose, at
    ``probe_m`` along PROBES bearings (same altitude) and straight above at h_max: the URLLC
    users in radio range of that point with LoS to it that no other UAV covers now, over
    PROBE_SCALE (clipped to 1). Relative to the UAV, so a policy learns where LoS is better
    from geometry it can see, not from places it remembers."""
    w, svc, c = env.world, env._service, env.config
    m = w.n_uavs
    out = np.zeros((m, PROBES + 2))
    u = svc.users
    sel = np.flatnonzero(u.urllc)
    if len(sel) == 0:
        return out
    off = np.zeros((PROBES + 2, 3))
    off[1:PROBES + 1, :2] = c.probe_m * PROBE_BEARINGS
    cand = w.pos[:, None, :] + off[None, :, :]  # (m, P, 3)
    cand[:, -1, 2] = w.h_max
    cand = np.clip(cand, w._lo, w._hi)
    xyz = u.xyz[sel]
    owner = np.where(svc.q_u, svc.uav[sel], -1)
    d = np.sqrt(((cand[:, :, None, :] - xyz[None, None, :, :]) ** 2).sum(-1))  # (m, P, n)
    want = (d <= env.channel.radio.range_m) & ~((owner >= 0) & (owner != np.arange(m)[:, None]))[:, None, :]
    mi, pi, ui = np.nonzero(want)
    if len(mi):
        ok = segments_clear(w.los, xyz[ui], cand[mi, pi])
        np.add.at(out, (mi[ok], pi[ok]), 1.0)
    return np.minimum(out / PROBE_SCALE, 1.0)



def walls(env: Any) -> np.ndarray:
    """(m, 4): each UAV's distance to the flight box's west, east, south and north walls over one
    step's reach (v_max Delta t), clipped to 1 (``observe_walls``)."""
    w = env.world
    xy = w.pos[:, :2]
    d = np.concatenate([xy - w._lo[None, :2], w._hi[None, :2] - xy], axis=1)[:, [0, 2, 1, 3]]
    return np.clip(d / (w.v_max * w.dt_s), 0.0, 1.0)



def pose_features(env: Any, pos: np.ndarray) -> np.ndarray:
    w = env.world
    lo = np.array([w.bounds[0], w.bounds[1], w.h_min])
    span = np.array([w.size[0], w.size[1], max(w.h_max - w.h_min, 1e-9)])
    return (pos - lo) / span



def global_cells(env: Any, xy: np.ndarray, S: int) -> np.ndarray:
    w = env.world
    f = (xy - np.array(w.bounds[:2])) / w.size
    ij = np.minimum(np.maximum((f * S).astype(np.int64), 0), S - 1)
    return ij[:, 0] * S + ij[:, 1]



def density(cells: np.ndarray, n_cells: int, area_cells: float) -> np.ndarray:
    """Counts per cell over the count expected in a cell under a uniform spread, / 4, clipped."""
    counts = np.bincount(cells, minlength=n_cells).astype(np.float64)
    total = max(len(cells), 1)
    return np.minimum(counts * area_cells / (4.0 * total), 1.0)



def uncovered_mask(env: Any) -> np.ndarray:
    svc = env._service
    mask = np.zeros(len(svc.users.index), dtype=bool)
    mask[np.flatnonzero(svc.users.urllc)] = ~svc.q_u
    return mask



def observations(env: Any) -> dict[str, np.ndarray]:
    w, c, svc = env.world, env.config, env._service
    m, u = w.n_uavs, svc.users
    pose = pose_features(env, w.pos)
    pose[:, :2] = 0.0
    rel = w.pos[None, :, :] - w.pos[:, None, :]  # (m, m, 3): j relative to i
    rel /= np.array([w.size[0], w.size[1], max(w.h_max - w.h_min, 1e-9)])
    off = ~np.eye(m, dtype=bool)
    rel = rel[off].reshape(m, m - 1, 3)
    load = svc.load / max(1, len(u.index))
    extra = [cluster(env)]
    if c.observe_probes:
        extra.append(probes(env))
    if c.observe_walls:
        extra.append(walls(env))
    if c.observe_ahead:
        extra.append(ahead(env))
    out = np.concatenate([pose, rel.reshape(m, -1), load[:, None], nearest_urllc(env),
                          np.broadcast_to(env.omega, (m, 5)), *extra], axis=1)
    out = np.minimum(np.maximum(out, -1.0), 1.0).astype(np.float32)
    return {ag: out[i] for i, ag in enumerate(env.possible_agents)}



def global_state(env: Any) -> np.ndarray:
    """(state_dim,) float32 global state for the centralised critics."""
    w, svc = env.world, env._service
    S = env.config.state_cells
    u = svc.users
    cells = global_cells(env, u.xyz[:, :2], S)
    uncovered = uncovered_mask(env)
    grids = [density(cells[m], S * S, S * S) for m in (u.urllc, ~u.urllc, uncovered)]
    load = svc.load / max(1, len(u.index))
    out = np.concatenate([pose_features(env, w.pos).ravel(), *grids, load, [w.time_fraction], env.omega])
    return np.minimum(np.maximum(out, -1.0), 1.0).astype(np.float32)


def _probes_start(config: Any, n_uavs: int) -> int:
    """Where the optional blocks start (the LoS probes first): after the pose, the others' poses, the
    load share, the nearest URLLC users, omega and the cluster."""
    return 3 + 3 * (n_uavs - 1) + 1 + 4 * config.near_users + 5 + 3


def obs_dim(config: Any, n_uavs: int) -> int:
    """The length of one UAV's observation under ``config``."""
    d = _probes_start(config, n_uavs) + (PROBES + 2 if config.observe_probes else 0)
    return d + (4 if config.observe_walls else 0) + (AHEAD if config.observe_ahead else 0)


__all__ = ["AHEAD", "AheadSensor", "CandidateLayout", "ahead", "ahead_layout", "probe_layout", "scoring_layout",
           "PROBES", "PROBE_BEARINGS", "PROBE_SCALE", "nearest_urllc", "cluster", "probes", "walls", "pose_features",
           "global_cells", "density", "uncovered_mask", "observations", "global_state", "obs_dim"]
