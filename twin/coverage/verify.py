"""One decision step's coverage verification, as `twin verify` and the demo run it."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from twin.coverage.adaptive import cross_entropy
from twin.coverage.cases import Cases, decision_steps, step_cases, store_step, stride
from twin.coverage.check import CoverageCheck
from twin.coverage.estimators import check_samples, exact, exact_path, importance_sampling
from twin.coverage.guide import CoarseCity
from twin.coverage.predictor import Predictor, StreamingPredictor, auto_predictor, checkpoint_file, load_predictor
from twin.coverage.proposals import check_alpha
from twin.coverage.qpred import ConstantVelocity
from twin.coverage.region import Discs, Region, street_regions
from twin.errors import TwinError

METHODS = ("uniform", "is", "pis", "fa", "ce", "exact")
log = logging.getLogger(__name__)


def checkpoint_path(scn: Any, explicit: str | Path | None = None) -> Path:
    """The predictor checkpoint: ``explicit``, else ``<bundle>/predictor.pt``."""
    return Path(explicit) if explicit else checkpoint_file(scn)


def make_region(scn: Any, cases: Cases, kind: str | None = None) -> Region:
    """The cases' mobility regions (coverage.region): discs, or discs within the street area
    (walkable ∪ drivable, every user: the planning env's region, :mod:`twin.coverage.street`)."""
    kind = kind or scn.config.coverage.region
    discs = cases.discs()
    if kind == "disc":
        return discs
    if kind == "street":
        return street_regions(discs, scn.city.streets)
    raise TwinError(f"region {kind!r} is not allowed; use 'disc' or 'street'")


def resolve_predictor(scn: Any, checkpoint: str | Path | None = None, hint: str = "NAME") -> Predictor | None:
    """q_pred's source: an explicit ``checkpoint`` must load (TwinError otherwise); by default the
    LSTM-MDN of ``<bundle>/predictor.pt`` when it loads for the scenario, else None (constant
    velocity, :func:`twin.coverage.proposals.constant_velocity`) with one notice line."""
    if checkpoint:
        return load_predictor(checkpoint_path(scn, checkpoint), scenario=scn, hint=hint)
    pred, notice = auto_predictor(checkpoint_path(scn), scn, hint)
    if notice:
        log.warning("%s", notice)
    return pred


def predicted_mixtures(scn: Any, predictor: Predictor | None, cases: Cases) -> tuple[Any, np.ndarray]:
    """The end-position mixtures for the cases: the LSTM-MDN's (state replayed up to their step),
    or the constant-velocity Gaussian when ``predictor`` is None (no short histories then)."""
    if predictor is None:
        cv = ConstantVelocity(scn.traffic, scn.config.uavs.decision_interval_s, scn.config.coverage.min_radius_m)
        return cv.advance(cases.step, cases.users).mixture, np.zeros(len(cases), bool)
    sp = StreamingPredictor(predictor, scn.traffic.n_users, stride(scn))
    users, inv = np.unique(cases.users, return_inverse=True)
    params, short = sp.warm(scn.traffic, cases.step, users)
    prop = params.proposal(scn.traffic.xy[cases.step, users].astype(np.float64))
    return prop.take(inv.reshape(-1)), short[inv.reshape(-1)]


def run_verify(scn: Any, *, method: str = "pis", samples: int | None = None, alpha: float | None = None,
               users: int | None = None, step: int | None = None, seed: int = 0, region: str | None = None,
               truncation: str = "zero", checkpoint: str | Path | None = None, compare: bool = False,
               path_points: int = 0, uavs: str = "fleet", hint: str = "NAME") -> dict:
    """Verify the URLLC users of decision step ``step``: {"users": [...], "summary": {...}}."""
    cov = scn.config.coverage
    if method not in METHODS:
        raise TwinError(f"--method {method!r} is not a method; use one of {', '.join(METHODS)}")
    n = check_samples(cov.samples if samples is None else samples)
    a = check_alpha(cov.alpha if alpha is None else alpha)
    if method == "fa" and truncation != "zero":
        raise TwinError("--truncation renormalise applies to the Gaussian proposals (is, pis), not to fa; use "
                        "--truncation zero (fa counts its few draws outside C as zero)")
    if path_points < 0:
        raise TwinError(f"--continuous {path_points} is not allowed; give the number of points along the path (>= 1), or 0")
    if step is None:  # decision step 10 (100 s into the default traffic), or the last one
        step = min(10, len(decision_steps(scn)) - 1)
    k = store_step(scn, step)
    pred = None
    if method in ("is", "pis"):
        pred = resolve_predictor(scn, checkpoint, hint)
    cases = step_cases(scn, k, users=users, uavs=uavs)
    if len(cases) == 0:
        raise TwinError(f"no URLLC user is present at decision step {step}; pick another --step")
    reg = make_region(scn, cases, region)
    rng = np.random.default_rng(seed)
    h = cases.user_height
    los = scn.los  # engines are built before the clock starts
    exact_los = scn.los_engine("exact") if (compare or method == "exact") else None
    coarse = CoarseCity.of(scn) if method == "fa" else None
    short = np.zeros(len(cases), bool)
    checked = method in ("uniform", "pis", "fa")  # the coverage check the planner runs
    check = CoverageCheck(los, cov, h, method, coarse=coarse, samples=n, alpha=a) if checked else None
    t0 = time.perf_counter()
    if method in ("uniform", "fa"):
        est = check.estimate(reg, None, cases.uavs, rng, path_points=path_points)
    elif method in ("is", "pis"):
        mix, short = predicted_mixtures(scn, pred, cases)
        if method == "pis":
            est = check.estimate(reg, mix, cases.uavs, rng, truncation=truncation, path_points=path_points)
        else:
            est = importance_sampling(los, reg, mix, n, rng, cases.uavs, h, epsilon=cov.epsilon,
                                      truncation=truncation, target=mix, path_points=path_points)
    elif method == "ce":
        if not isinstance(reg, Discs):
            raise TwinError("--method ce needs disc regions; use --region disc")
        est = cross_entropy(los, reg, n, rng, cases.uavs, h, epsilon=cov.epsilon, path_points=path_points)
    else:
        est = exact(exact_los, reg, cases.uavs, h, epsilon=cov.epsilon)
    elapsed = time.perf_counter() - t0
    ex = exact(exact_los, reg, cases.uavs, h, epsilon=cov.epsilon) if compare else None
    ex_path = None
    if method == "exact" and path_points > 0:
        ex_path = exact_path(exact_los, reg, cases.uavs, h)
    rows = []
    for i in range(len(cases)):
        row = {"user": str(cases.ids[i]), "kind": ("pedestrian", "vehicle")[int(cases.kind[i])],
               "center_m": [float(v) for v in cases.centers[i]], "radius_m": float(cases.radii[i]),
               "user_height_m": float(h), "uav_m": [float(v) for v in cases.uavs[i]],
               "uav": int(cases.uav_index[i]), "p_fail": float(ex_path[i] if ex_path is not None else est.p_fail[i]),
               "std_err": float(est.std_err[i]), "rays": int(est.rays[i]), "q_u": int(est.q_u[i])}
        if ex_path is not None:
            row["q_u"] = int(ex_path[i] < cov.epsilon)
        if not np.isnan(est.p_pred[i]):
            row["p_fail_predictive"] = float(est.p_pred[i])
        if method in ("is", "pis"):
            row["short_history"] = bool(short[i])
        if ex is not None:
            row["p_fail_exact"] = float(ex.p_fail[i])
        rows.append(row)
    summary = {"scenario": scn.config.name, "method": method, "samples": n if method != "exact" else 0,
               "alpha": a if method == "pis" else None, "step": int(step), "store_step": int(cases.step),
               "time_s": float(scn.traffic.times[cases.step]), "users": len(cases), "seed": int(seed),
               "epsilon": cov.epsilon, "region": region or cov.region, "truncation": truncation,
               "continuous_points": int(path_points),
               "rays": int(est.rays.sum()), "covered": int(sum(r["q_u"] for r in rows)),
               "mean_p_fail": float(np.mean([r["p_fail"] for r in rows])),
               "elapsed_ms": 1e3 * elapsed, "latency_us_per_user": 1e6 * elapsed / len(cases),
               "uavs_m": cases.fleet.tolist()}
    if method in ("is", "pis"):
        summary["q_pred"] = "lstm-mdn" if pred is not None else "constant-velocity"
        summary["checkpoint"] = str(checkpoint_path(scn, checkpoint)) if pred is not None else None
        summary["short_history"] = int(short.sum())
    if ex is not None:
        summary["qu_agreement"] = float(np.mean(ex.q_u == est.q_u))
        summary["mean_abs_error"] = float(np.mean(np.abs(ex.p_fail - est.p_fail)))
    return {"users": rows, "summary": summary}

