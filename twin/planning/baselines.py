"""Non-learning planners that frame the learners: random, hover, climb-and-hover, k-means, a LoS oracle.

All share the learners' interface (``act(obs, state, *, noise, rng) -> (m, 3)`` actions in
[-1, 1], ``update``, ``state_dict``, ``load_state_dict``) and run through ``twin train --algo`` /
``twin evaluate`` like them. k-means and the oracle read the true user positions from the world:
references, not deployable policies.

- ``random``: uniform actions in [-1, 1]^3 (the floor any learner must clear; random waypoints in
  the default action mode).
- ``hover``: stays where the episode put it.
- ``climb``: climbs at full speed to h_max, then hovers (at h_max the UAV is above every roof of
  the bundled cities, so nothing blocks its links from above; its coverage is what altitude alone
  buys).
- ``kmeans``: flies towards the centroid of its users' k-means cluster (Lloyd from the UAVs' own
  x, y; URLLC users weigh 2) at an altitude picked by a sweep over ``KMEANS_ALTITUDES`` on the
  training windows (the best URLLC coverage; ``fit``), stored in its checkpoint.
- ``probe``: probe-greedy, the learners' own sensor used by a rule. Each step each UAV reads its
  LoS probes (``UavCoverageEnv._probes``: the URLLC users in range with LoS that no other UAV
  covers, at its pose and at ``probe_m`` on 8 bearings) and flies to the bearing probe that sees
  the most, at h_max, or stays (climbing to h_max) when none sees more than its own pose. It reads
  nothing a policy does not observe: a learner below it has not learnt to use its observation.
- ``ahead``: the look-ahead rule, the learners' look-ahead sensor (``observe_ahead``,
  :func:`twin.planning.observations.ahead`) used by a rule: each UAV flies to the candidate pose
  whose sensor reading is the largest (the predicted URLLC users it reaches with LoS that no
  other UAV reaches from its place in the twin's placement), ties to the shorter leg. Each UAV
  reads only its own sensor; the sensor is what coordinates them.
- ``oracle``: greedy LoS placement with privileged positions. Each step it places the UAVs one
  by one: for UAV i it simulates the flight rule (``fly``) to every candidate target of a grid
  within reach (``ORACLE_RINGS`` rings x ``ORACLE_ALTITUDES`` altitudes), traces real rays from
  the URLLC users' positions at the *next* decision instant (where they will be served) to the
  pose it would reach, and takes the candidate covering the most URLLC users not yet covered by
  UAVs 0..i-1 (in range, LoS, mean-channel SNR >= ``snr_min_db``); ties go to the shorter leg.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.geometry import URLLC_WEIGHT, kmeans
from twin.planning.placement import ALTITUDES, BEARINGS, RINGS, CandidateGrid

KMEANS_ALTITUDES = (0.0, 0.25, 0.5, 0.6, 0.75, 1.0)
"""k-means altitude sweep: fractions of [h_min, h_max]."""
KMEANS_SWEEP_EPISODES = 4
"""Training windows per altitude in the k-means sweep."""
ORACLE_RINGS, ORACLE_BEARINGS, ORACLE_ALTITUDES = RINGS, BEARINGS, ALTITUDES
"""The oracle's candidate grid (:class:`twin.planning.placement.CandidateGrid`'s default)."""


class Planner:
    """Shared no-op learning interface of the non-learning planners."""

    name = "planner"
    learns = False

    def __init__(self, env: Any) -> None:
        self.env = env

    def update(self, batch: Any) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        return None

    def _toward(self, target: np.ndarray) -> np.ndarray:
        """Env actions flying each UAV straight towards ``target`` (m, 3) [m], at most full speed."""
        return self.env.action_toward(target)


class RandomPlanner(Planner):
    name = "random"

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        rng = rng if rng is not None else np.random.default_rng(0)
        return rng.uniform(-1.0, 1.0, (self.env.world.n_uavs, 3))


class HoverPlanner(Planner):
    name = "hover"

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        return self._toward(self.env.world.pos)


class ClimbPlanner(Planner):
    name = "climb"

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        w = self.env.world
        target = w.pos.copy()
        target[:, 2] = w.h_max
        return self._toward(target)


class KMeansPlanner(Planner):
    """k-means centroids at ``altitude_fraction`` of [h_min, h_max] (``fit`` sweeps it)."""

    name = "kmeans"

    def __init__(self, env: Any, altitude_fraction: float = 0.6, urllc_weight: float = URLLC_WEIGHT) -> None:
        super().__init__(env)
        self.altitude_fraction = float(altitude_fraction)
        self.urllc_weight = float(urllc_weight)
        self.sweep: dict[str, float] = {}

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        w = self.env.world
        users = w.users()
        weights = np.where(users.urllc, self.urllc_weight, 1.0)
        c = kmeans(users.xyz[:, :2], weights, w.pos[:, :2])
        z = w.h_min + self.altitude_fraction * (w.h_max - w.h_min)
        return self._toward(np.column_stack([c, np.full(len(c), z)]))

    def fit(self, play: Any, seed: int) -> dict[str, float]:
        """Pick the altitude with the best mean URLLC CR over ``KMEANS_SWEEP_EPISODES`` training
        windows each (``play(agent, episode) -> record`` plays one exploring episode)."""
        scores = {}
        for f in KMEANS_ALTITUDES:
            self.altitude_fraction = f
            scores[f] = float(np.mean([play(self, e)["urllc_cr"] for e in range(1, KMEANS_SWEEP_EPISODES + 1)]))
        self.altitude_fraction = max(scores, key=lambda f: (scores[f], -f))
        self.sweep = {str(f): round(v, 4) for f, v in scores.items()}
        return self.sweep

    def state_dict(self) -> dict[str, Any]:
        return {"altitude_fraction": self.altitude_fraction}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        if "altitude_fraction" in d:
            self.altitude_fraction = float(d["altitude_fraction"])


class ProbePlanner(Planner):
    """Probe-greedy (module doc): the best of the observed LoS probes, else stay, at h_max."""

    name = "probe"

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        from twin.planning.env import PROBE_BEARINGS, PROBES

        env, w = self.env, self.env.world
        probes = env._probes()  # (m, PROBES + 2): here, the bearings, above at h_max
        offsets = env.config.probe_m * PROBE_BEARINGS
        target = w.pos.copy()
        best = probes[:, 1:PROBES + 1].argmax(1)
        move = probes[np.arange(w.n_uavs), 1 + best] > probes[:, 0]
        target[move, :2] += offsets[best[move]]
        target[:, 2] = w.h_max
        return self._toward(np.clip(target, w._lo, w._hi))


class AheadPlanner(Planner):
    """The look-ahead rule (module doc): argmax of the look-ahead sensor, ties to the shorter leg."""

    name = "ahead"

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        from twin.planning import observations as blocks

        env = self.env
        if env.ahead_layout is not None:  # the learners' own observation
            layout = env.ahead_layout
            o = np.asarray(obs, dtype=np.float32)
            reading, z = o[:, layout.start:layout.start + len(layout)], o[:, 2]
        else:  # the same sensor, read by the rule alone
            if env._ahead is None:
                env._ahead = blocks.AheadSensor(env)
            layout = env._ahead.layout(0)
            reading = blocks.ahead(env).astype(np.float32)  # as observed
            z = np.clip(blocks.pose_features(env, env.world.pos)[:, 2], -1.0, 1.0).astype(np.float32)
        acts = layout.actions(z)  # (m, n, 3)
        best = layout.order(reading, z)[:, 0]
        return acts[np.arange(len(acts)), best]


class OraclePlanner(Planner):
    """Greedy LoS placement with privileged positions (module doc)."""

    name = "oracle"

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self.grid = CandidateGrid(env.world, ORACLE_RINGS, ORACLE_BEARINGS, ORACLE_ALTITUDES)

    def _candidates(self, pos: np.ndarray) -> np.ndarray:
        """(c, 3) poses the flight rule reaches from ``pos`` (3,) for every candidate target."""
        return self.grid.poses(pos)

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        env, w = self.env, self.env.world
        nxt = min(w.sample + w.stride, w.traffic.n_steps - 1)
        users = w.users(nxt)
        u = users.xyz[users.urllc]
        target = w.pos.copy()
        if len(u) == 0:
            return self._toward(w.pos)
        from twin.planning.env import segments_clear

        covered = np.zeros(len(u), dtype=bool)
        rng_m = env.channel.radio.range_m
        snr_min = env.config.snr_min_db
        for i in range(w.n_uavs):
            cand = self._candidates(w.pos[i])  # (c, 3)
            d = np.sqrt(((u[None, :, :] - cand[:, None, :]) ** 2).sum(-1))  # (c, n)
            ok = (d <= rng_m) & ~covered[None, :]
            ci, uj = np.nonzero(ok)
            gain = np.zeros(len(cand))
            if len(ci):
                clear = segments_clear(w.los, u[uj], np.ascontiguousarray(cand[ci]))
                ci, uj = ci[clear], uj[clear]
                if len(ci):
                    snr = self._snr_pairs(u[uj], cand[ci])
                    good = snr >= snr_min
                    np.add.at(gain, ci[good], 1.0)
            leg = np.linalg.norm(cand - w.pos[i], axis=1)
            best = int(np.lexsort((leg, -gain))[0])
            target[i] = cand[best]
            if gain[best] > 0:
                dd = np.sqrt(((u - cand[best]) ** 2).sum(-1))
                hit = (dd <= rng_m) & ~covered
                idx = np.flatnonzero(hit)
                if len(idx):
                    c = np.ascontiguousarray(np.broadcast_to(cand[best], (len(idx), 3)))
                    clear = segments_clear(w.los, u[idx], c)
                    snr = self._snr_pairs(u[idx[clear]], c[clear])
                    covered[idx[clear][snr >= snr_min]] = True
        return self._toward(target)

    def _snr_pairs(self, users: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """(k,) mean-channel LoS SNR [dB] of the pairs users[j] -> uavs[j]."""
        d = np.sqrt(((users - uavs) ** 2).sum(-1))
        if len(d) == 0:
            return np.zeros(0)
        return self._budget_db() - self.env.channel.path_loss_db(d, np.ones(len(d), dtype=bool))

    def _budget_db(self) -> float:
        ch = self.env.channel
        # SNR = budget - path loss; recover the budget from the mean channel at one distance
        if not hasattr(self, "_budget"):
            p = np.array([[0.0, 0.0, 0.0]])
            q = np.array([[0.0, 0.0, 10.0]])
            snr = float(ch.snr_db(p, q, np.ones((1, 1), dtype=bool))[0, 0])
            self._budget = snr + float(ch.path_loss_db(np.array([10.0]), np.ones(1, dtype=bool))[0])
        return self._budget
