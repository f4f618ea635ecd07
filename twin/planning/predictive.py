"""The predictive planner: plan on the twin (predict, ray-check, verify, place), with no training.

At decision time t_k it reads only what a deployed system has: the users present at t_k, their
observed past (through the scenario's q_pred source: the LSTM-MDN's table, which is computed
from each user's velocities up to t_k; constant velocity where no predictor is trained, with the
one-line notice ``twin verify`` gives), the city, the LoS engine and the UAVs' own poses. It
never reads the store after t_k (tested by perturbing the store's future).

For each decision:

1. **Predict** where each URLLC user will be when it is served (the interval after t_{k+1}):
   N draws of Algorithm 1's defensive mixture q_pis = alpha q_pred + (1 - alpha) U(C), q_pred
   the predicted position at t_{k+1}, C the user's disc of reach (its speed x Delta t around its
   position at t_k, cut to the street area where ``coverage.region = "street"``; draws off
   the street carry no weight). The mixture is the belief: alpha of it where the predictor
   expects the user, the rest anywhere the user can reach, so a pose scores by the share of the
   user's possible positions it covers (the paper's continuous-coverage region) rather than by one
   guessed point. eMBB users: one point, their constant-velocity position at t_{k+1}.
2. **Ray-check** every candidate pose of every UAV (:class:`twin.planning.placement.CandidateGrid`:
   the oracle's grid of reachable targets, the flight rule simulated) against every draw within
   radio range and the SNR threshold's distance: one LoS engine call per UAV.
3. **Place** the UAVs greedily (:func:`twin.planning.placement.greedy`: the best (UAV, pose) pair
   among the UAVs not yet placed, on the expected covered weight: a URLLC user weighs 1 split
   over its draws, an eMBB user the share of the reward an eMBB link earns against a URLLC one
   under the episode's weights).

The score variants, each its own algorithm name:

- ``predictive``: the defensive mixture's draws (N = ``coverage.samples``, alpha = ``coverage.alpha``);
- ``predictive-snapshot``: one point per URLLC user, the predicted mean (LoS at the mean: no verification);
- ``predictive-uniform``: 1000 uniform draws over C (the paper's uniform-1000 verification).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from twin.coverage.estimators import _defensive_draw
from twin.coverage.region import Discs
from twin.planning.baselines import Planner
from twin.planning.placement import CandidateGrid, cover, greedy

log = logging.getLogger(__name__)

SCORES = ("pis", "snapshot", "uniform")
"""How a pose scores a URLLC user (module doc)."""
UNIFORM_SAMPLES = 1000
"""Draws per user of the uniform verification (the paper's Uniform-1000)."""
LATENCY_FLOOR_S = 1.0
"""A decision slower than this (a tenth of the paper's Delta t) is reported once, with its time."""


class PredictivePlanner(Planner):
    """Plan on the twin (module doc). ``score``: pis | snapshot | uniform; ``estimator``: the q_pred
    rule of ``planning.pis_estimator`` (default: the env's; ``"mdn"`` refuses without the LSTM-MDN)."""

    name = "predictive"

    def __init__(self, env: Any, score: str = "pis", estimator: str | None = None) -> None:
        from twin.coverage.qpred import q_pred_source

        super().__init__(env)
        if score not in SCORES:
            raise ValueError(f"score {score!r}: use one of {SCORES}")
        self.score = score
        self.name = "predictive" if score == "pis" else f"predictive-{score}"
        w, cfg = env.world, env.config
        self.grid = CandidateGrid(w)
        estimator = cfg.pis_estimator if estimator is None else estimator
        choice = estimator if estimator in ("auto", "mdn") else "builtin"
        self.engine, self.q_pred = q_pred_source(env.scenario, choice, w.stride)
        cov = env.scenario.config.coverage
        self.alpha, self.samples = float(cov.alpha), int(cov.samples)
        self.street = None
        if cov.region == "street" and score != "snapshot":
            from twin.coverage.street import StreetMask

            self.street = StreetMask.of(env.scenario)
        self.reach_m = env.channel.los_range_m(cfg.snr_min_db)
        self.decisions = 0
        self._warned = False

    # ------------------------------------------------------------------ belief
    def _urllc_points(self, xy: np.ndarray, pred: Any, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(k, S, 2) points and (k, S) weights (each row sums to 1) of the k URLLC users."""
        k = len(xy)
        mix = pred.mixture
        if self.score == "snapshot":
            mean = (mix.weights[:, :, None] * mix.means).sum(1)
            return mean[:, None, :], np.ones((k, 1))
        region = Discs(xy, np.maximum(pred.radius, 1e-3))
        if self.score == "uniform":
            z = region.sample_uniform(UNIFORM_SAMPLES, rng)
        else:
            z = _defensive_draw(mix, region, self.alpha, self.samples, rng)
        wt = np.ones(z.shape[:2])
        if self.street is not None:
            on = self.street.contains(z)
            some = on.any(1)
            wt = np.where(some[:, None], on, 1.0).astype(np.float64)
        return z, wt / wt.sum(1, keepdims=True)

    def _embb_weight(self, n_urllc: int, n_all: int) -> float:
        """What an eMBB link earns against a URLLC one under the episode's weights: Phi_thr counts each
        user's rate over all users, Phi_cov each covered URLLC user over the URLLC users."""
        om = self.env.omega
        thr, cov = float(om[0]) / max(n_all, 1), float(om[1]) / max(n_urllc, 1)
        return thr / max(thr + cov, 1e-12)

    # ------------------------------------------------------------------ act
    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        w = self.env.world
        rng = rng if rng is not None else np.random.default_rng(0)
        users = w.users()  # the users present at t_k: observed now
        if len(users.index) == 0:
            return self._toward(w.pos)
        ur = users.urllc
        pts, wts = [], []
        if ur.any():
            pred = self.q_pred.advance(w.sample, users.index[ur])
            z, wt = self._urllc_points(users.xyz[ur, :2], pred, rng)
            pts.append(z.reshape(-1, 2))
            wts.append(wt.reshape(-1))
        if (~ur).any():
            e = users.xyz[~ur, :2] + users.velocity[~ur] * w.dt_s
            pts.append(np.clip(e, w._lo[:2], w._hi[:2]))
            wts.append(np.full(len(e), self._embb_weight(int(ur.sum()), len(ur))))
        xy = np.concatenate(pts)
        weight = np.concatenate(wts)
        points = np.column_stack([xy, np.full(len(xy), w.user_height)])
        covers, legs, cands = [], [], []
        for i in range(w.n_uavs):
            cand = self.grid.poses(w.pos[i])
            cands.append(cand)
            covers.append(cover(w.los, points, cand, self.reach_m))
            legs.append(np.linalg.norm(cand - w.pos[i], axis=1))
        choice = greedy(covers, weight, legs).choice
        target = np.stack([cands[i][choice[i]] for i in range(w.n_uavs)])
        dt = time.perf_counter() - t0
        self.decisions += 1
        if dt > LATENCY_FLOOR_S and self.decisions > 1 and not self._warned:  # the first compiles
            self._warned = True
            log.warning("%s: one decision took %.2f s, above the %.1f s floor (%d users, %d candidates per UAV, "
                        "%d points)", self.name, dt, LATENCY_FLOOR_S, len(users.index), len(self.grid), len(points))
        return self._toward(target)


__all__ = ["SCORES", "PredictivePlanner"]
