"""P_f for the URLLC users of a decision step, with the samples behind it, for the sinks.

Uses ``twin.coverage`` when it is importable: mobility discs (``region.Discs``,
``region.mobility_radius``), and Algorithm 1 (``estimators.pis`` with the trained LSTM-MDN of the
scenario) or uniform Monte Carlo (``estimators.uniform_mc``). The estimate is the estimator's
own; the samples drawn for display are the estimator's draws, replayed from a copy of its
generator. Without twin.coverage (or a trained predictor for PIS) a plain uniform Monte Carlo
estimate on the mobility disc is computed here, and the method reads "mc".
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinError

log = logging.getLogger(__name__)

DEFAULT_PREDICTOR = "predictor.pt"
"""Where a scenario's trained LSTM-MDN is looked for, inside its bundle folder."""

MAX_SAMPLES = 200
"""Samples per user shown at most (the config's N when smaller)."""


class CoverageLayer:
    """Checks URLLC users' mobility regions against their serving UAV at decision steps."""

    def __init__(self, scenario: Any, method: str = "pis", predictor: str | Path | None = None) -> None:
        self.scenario = scenario
        cfg = scenario.config
        self.n = int(min(cfg.coverage.samples, MAX_SAMPLES))
        self.h = float(cfg.radio.user_height_m)
        self.eps = float(cfg.coverage.epsilon)
        self.alpha = float(cfg.coverage.alpha)
        self.interval = float(cfg.uavs.decision_interval_s)
        self.min_r = float(cfg.coverage.min_radius_m)
        self.history = int(cfg.coverage.history)
        self._cov: Any = None
        self._stream: Any = None
        try:
            from twin.coverage import estimators, region

            self._cov = (estimators, region)
        except ImportError:
            if method != "mc":
                log.warning("twin.coverage is not installed: P_f by uniform Monte Carlo on the mobility disc, not %r",
                            method)
        self.method = "mc"
        if method == "pis" and self._cov is not None:
            self._stream = self._load_predictor(predictor)
            self.method = "pis" if self._stream is not None else "mc"
        elif method not in ("pis", "mc", "uniform"):
            raise TwinError(f"--method {method!r}: use pis (Algorithm 1) or mc (uniform Monte Carlo)")

    def _load_predictor(self, path: str | Path | None) -> Any:
        scn = self.scenario
        p = Path(path) if path else scn.folder / DEFAULT_PREDICTOR
        if not p.is_file():  # checked before importing the predictor (and torch, ~2 s)
            if path:
                raise TwinError(f"{p}: no predictor checkpoint; train one with 'twin train-predictor {scn.config.name}'")
            log.warning("no trained predictor at %s: P_f by uniform Monte Carlo; for PIS run "
                        "'twin train-predictor %s'", p, scn.config.name)
            return None
        try:
            from twin.coverage import predictor as pm
        except ImportError:
            return None
        pred = pm.load_predictor(p, scenario=scn, hint=scn.config.name)
        stride = max(1, int(round(self.interval / scn.traffic.dt)))
        return pm.StreamingPredictor(pred, scn.traffic.n_users, stride)

    # ------------------------------------------------------------------ one decision step
    def check(self, step: int, t_s: float, users: np.ndarray, xy: np.ndarray, serving: np.ndarray,
              uavs: np.ndarray, rng: np.random.Generator) -> Any:
        """A :class:`twin.viz.episode.Verification` of ``users`` (store columns) at store ``step``."""
        from twin.viz.episode import Verification

        u = len(users)
        xy = np.asarray(xy, dtype=np.float64)
        near = ((xy[:, None, :] - uavs[None, :, :2]) ** 2).sum(-1).argmin(1) if u else np.zeros(0, np.int64)
        uav = np.where(serving >= 0, serving, near).astype(np.int64)
        hist, _ = self.scenario.traffic.velocity_history(users, step, self.history)
        speed = np.linalg.norm(hist.astype(np.float64), axis=-1)
        radius = np.maximum(self.interval * (speed.max(1) if u else np.zeros(0)), self.min_r)
        if u == 0:
            z = np.zeros((0, self.n, 2))
            return Verification(t_s, users, xy, radius, uav, z.astype(np.float32), np.zeros((0, self.n), bool),
                                np.zeros(0), np.zeros(0, bool), self.method, np.zeros((0, self.n), bool))
        los = self.scenario.los
        rows = uavs[uav]
        if self._cov is None:
            z, inside, p = self._plain_mc(xy, radius, rows, rng)
        else:
            z, inside, p = self._with_coverage(step, users, xy, radius, rows, rng)
        flat = z.reshape(-1, 2)
        pts = np.column_stack([flat, np.full(len(flat), self.h)])
        vis = np.zeros(len(flat), dtype=bool)
        rep = np.repeat(uav, self.n)
        for j in np.unique(uav):
            sel = np.flatnonzero(rep == j)
            vis[sel] = np.asarray(los.visible(pts[sel], uavs[j]), dtype=bool)
        vis = vis.reshape(u, self.n)
        if p is None:
            p = 1.0 - vis.mean(1)
        return Verification(t_s, np.asarray(users, np.int64), xy, radius, uav, z.astype(np.float32), vis,
                            np.asarray(p, np.float64), np.asarray(p) < self.eps, self.method, inside)

    def _plain_mc(self, xy: np.ndarray, radius: np.ndarray, rows: np.ndarray,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, None]:
        u = len(xy)
        r = radius[:, None] * np.sqrt(rng.random((u, self.n)))
        th = 2.0 * np.pi * rng.random((u, self.n))
        z = xy[:, None, :] + np.stack([r * np.cos(th), r * np.sin(th)], axis=-1)
        return z, np.ones((u, self.n), dtype=bool), None

    def _with_coverage(self, step: int, users: np.ndarray, xy: np.ndarray, radius: np.ndarray, rows: np.ndarray,
                       rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        est_mod, reg_mod = self._cov
        region = reg_mod.Discs(xy, radius)
        replay = copy.deepcopy(rng)  # the estimator's first draw is its samples: replay it for display
        if self._stream is not None:
            from twin.coverage.proposals import defensive_mixture

            params, _ = self._stream.advance(self.scenario.traffic, step, users)
            pred = params.proposal(xy)
            est = est_mod.pis(self.scenario.los, region, pred, self.alpha, self.n, rng, rows, self.h, epsilon=self.eps)
            z = defensive_mixture(pred, region, self.alpha).sample(self.n, replay)
        else:
            est = est_mod.uniform_mc(self.scenario.los, region, self.n, rng, rows, self.h, epsilon=self.eps)
            z = region.sample_uniform(self.n, replay)
        return np.asarray(z, np.float64), np.asarray(region.contains(z), bool), np.asarray(est.p_fail)
