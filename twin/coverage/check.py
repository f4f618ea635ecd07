"""The coverage check: P_f, its standard error and Q_u for the URLLC users of a decision step.

One object, :class:`CoverageCheck`, answers for the planning env (every step), for ``twin
verify`` and, through the env's trace (``twin.planning.rollout``), for the recorder and the
viewer. Its parts:

- a q_pred source (:mod:`twin.coverage.qpred`): :class:`twin.coverage.qpred.ConstantVelocity` or
  :class:`twin.coverage.qpred.MdnTable`, answering ``advance(step, users) -> Prediction``: a
  :class:`twin.coverage.proposals.GaussianMixture` of end positions over Delta t and the radius
  of each user's mobility disc C;
- the estimator of ``method`` over the discs, with every ray of the step in one LoS call:
  ``"pis"`` (Algorithm 1, :func:`twin.coverage.estimators.pis`), ``"fa"`` (the failure-aware
  estimate, :func:`twin.coverage.estimators.failure_aware_is`, its guide from the scenario's
  coarse city), ``"uniform"`` (Monte Carlo) or ``"snapshot"`` (LoS at the decision instant, no
  samples: Q_u = LoS, P_f = 1 - LoS).

The estimators' compiled paths run unchanged behind it (``tests/coverage``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from twin.coverage.estimators import Estimate, check_samples, failure_aware_is, pis, uniform_mc
from twin.coverage.proposals import GaussianMixture, check_alpha
from twin.coverage.qpred import Prediction
from twin.coverage.region import Discs
from twin.errors import TwinError

METHODS = ("pis", "fa", "uniform", "snapshot")


class CoverageCheck:
    """P_f, std. error and Q_u of URLLC users against their serving UAVs (module doc).

    Args:
        los: the LoS engine (:class:`twin.radio.los.LosEngine`; the rays of a call go to its
            ``visible_segments`` together, a UAV per ray).
        coverage_cfg: the scenario's ``[coverage]`` (samples N, alpha, epsilon).
        user_height: user antenna height [m].
        method: pis | fa | uniform | snapshot.
        q_pred: the q_pred source (:mod:`twin.coverage.qpred`; it also gives C's radius) that
            :meth:`predict` advances; None where the caller brings its own predictions (``twin
            verify``) or in snapshot mode.
        allocation: ``pis``'s draws, "random" or "fixed" (:func:`twin.coverage.estimators.pis`).
        coarse: the scenario's :class:`twin.coverage.guide.CoarseCity` (method "fa").
        street: a :class:`twin.coverage.street.StreetMask`: C = disc ∩ street (None: the disc). A
            draw off the street raster is no failure and casts no ray; P_f and its standard error
            are divided by the disc's street share.
        samples, alpha: override N and alpha (default: ``coverage_cfg``'s).
    """

    def __init__(self, los: Any, coverage_cfg: Any, user_height: float, method: str, *, q_pred: Any = None,
                 allocation: str = "random", coarse: Any = None, street: Any = None, samples: int | None = None,
                 alpha: float | None = None) -> None:
        if method not in METHODS:
            raise TwinError(f"coverage {method!r} is not a check; use one of {', '.join(METHODS)}")
        if method == "fa" and coarse is None:
            raise TwinError("coverage 'fa' needs the scenario's coarse city; pass coarse=twin.coverage.guide.CoarseCity.of(scenario)")
        self.los, self.method, self.user_height = los, method, float(user_height)
        self.q_pred, self.allocation, self.coarse, self.street = q_pred, allocation, coarse, street
        self.n = check_samples(int(coverage_cfg.samples) if samples is None else samples)
        self.alpha = check_alpha(float(coverage_cfg.alpha) if alpha is None else alpha)
        self.epsilon = float(coverage_cfg.epsilon)

    def reset(self) -> None:
        """A new window: the q_pred source forgets its users."""
        if self.q_pred is not None:
            self.q_pred.reset()

    def predict(self, step: int, users: np.ndarray) -> Prediction | None:
        """Advance q_pred for ``users`` (store columns; every URLLC user present, served or not) to
        store step ``step``; None in snapshot mode."""
        if self.method == "snapshot":
            return None
        if self.q_pred is None:
            raise TwinError(f"coverage {self.method!r}: this check was made without a q_pred source; make it with one")
        return self.q_pred.advance(step, users)

    def __call__(self, xy: np.ndarray, uavs: np.ndarray, rng: np.random.Generator, *,
                 prediction: Prediction | None = None, los_now: np.ndarray | None = None) -> Estimate:
        """The check of k users at ``xy`` (k, 2) [m] against ``uavs`` (k, 3) [m] (each its serving
        UAV's waypoint), with their ``prediction`` (k rows; not in snapshot mode) and the LoS at the
        instant ``los_now`` (k,) bool (snapshot mode): an :class:`twin.coverage.estimators.Estimate`
        with C's ``radius`` (snapshot mode: Q_u = LoS at the instant, P_f = 1 - LoS, no draws)."""
        k = len(xy)
        if self.method == "snapshot" or k == 0:
            now = np.zeros(k, dtype=bool) if los_now is None else np.asarray(los_now, dtype=bool)
            r = prediction.radius if prediction is not None else np.zeros(k)
            return Estimate((~now).astype(np.float64), np.zeros(k), np.zeros(k, np.int64), now.copy(),
                            np.full(k, np.nan), radius=r)
        if prediction is None or len(prediction) != k:
            raise TwinError(f"coverage {self.method!r} needs a prediction for each of the {k} users; pass one per user")
        r = prediction.radius
        if self.street is None:
            est = self.estimate(Discs(xy, r), prediction.mixture, uavs, rng)
            return dataclasses.replace(est, radius=r)
        est = self.estimate(Discs(xy, r), prediction.mixture, uavs, rng, street=self.street)
        share = self.street.share(xy, r)
        scale = np.where(share > 0.0, 1.0 / np.where(share > 0.0, share, 1.0), 1.0)
        p = np.where(share > 0.0, est.p_fail / np.where(share > 0.0, share, 1.0), est.p_fail)
        rays = (est.inside & self.street.contains(est.samples)).sum(1, dtype=np.int64)  # the draws that cast a ray
        out = Estimate(p, est.std_err * scale, rays, p < self.epsilon, est.p_pred, est.samples, est.inside, est.nlos,
                       radius=r)
        off = np.flatnonzero(share <= 0.0)
        if len(off):  # no street cell in the disc (a user just off the raster): C is the whole disc
            whole = self.estimate(Discs(xy[off], r[off]), prediction.take(off).mixture,
                                  np.asarray(uavs)[off] if np.ndim(uavs) == 2 else uavs, rng)
            for name in ("p_fail", "std_err", "rays", "q_u", "p_pred", "samples", "inside", "nlos"):
                if getattr(out, name) is not None and getattr(whole, name) is not None:
                    getattr(out, name)[off] = getattr(whole, name)
        return out

    def estimate(self, region: Any, mixture: GaussianMixture | None, uavs: np.ndarray, rng: np.random.Generator,
                 *, truncation: str = "zero", path_points: int = 0, street: Any = None) -> Estimate:
        """The estimator of ``method`` over ``region`` (m rows) with q_pred ``mixture`` (pis):
        what :meth:`__call__` runs, open to other regions, truncations and path checks (``twin
        verify``); ``street``: draws off it are no failure and cast no ray
        (:mod:`twin.coverage.estimators`)."""
        h = self.user_height
        if self.method == "pis":
            return pis(self.los, region, mixture, self.alpha, self.n, rng, uavs, h, epsilon=self.epsilon,
                       truncation=truncation, path_points=path_points, allocation=self.allocation, street=street)
        if self.method == "fa":
            return failure_aware_is(self.los, region, self.coarse, self.n, rng, uavs, h, epsilon=self.epsilon,
                                    path_points=path_points, street=street)
        if self.method == "uniform":
            return uniform_mc(self.los, region, self.n, rng, uavs, h, epsilon=self.epsilon, path_points=path_points,
                              street=street)
        raise TwinError("the snapshot check has no estimator; use pis, fa or uniform")


__all__ = ["METHODS", "CoverageCheck"]
