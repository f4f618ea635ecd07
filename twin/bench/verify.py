"""twin bench verify [NAME]: coverage-verification estimators against the exact P_f.

Cases: (URLLC user, UAV) pairs from decision steps of the scenario, the fleet UAVs and each
user's own nearby UAVs (:mod:`twin.coverage.cases`), screened with 64 uniform rays, given their
exact P_f (:class:`twin.radio.shadows.ShadowLos`) and stratified by it: 0, (0, 1e-3],
(1e-3, 1e-2], (1e-2, 0.1], > 0.1 (up to ``PER_STRATUM`` each, the rest filled from the others).
Each case is estimated R times by every method; per method and stratum the rows give bias
(``bias_z``: pooled bias over its standard error; ``within_3se``: the share of cases with
|mean - exact| <= 3 SE), variance, RMSE, relative error, Q_u agreement with the exact Q_u, rays
and the latency per user (all URLLC users of consecutive decision steps batched, MDN included).

The standard error of a case's mean uses the estimator's exact variance Var(I_F w) / N,
integrated over the exact failure polygon F (Var = P E_{U(F)}[p / q] - P^2, 2000 points in F),
because the sample variance is 0 whenever no repeat hits F; ``within_3se_sample`` uses the
sample SE instead. The cross-entropy IS's terms are not iid; its SE is the martingale bound
(each term is at most 1 / (1 - beta) and has mean P given the earlier ones, so
Var <= (P / (1 - beta) - P^2) / N), which is looser. Theorem 2's condition (q_pis >= p on F) is checked at the same points.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from twin.coverage.adaptive import cross_entropy
from twin.coverage.cases import Cases, decision_steps, step_cases
from twin.coverage.estimators import exact_path, failure_aware_is, pis, uniform_mc
from twin.coverage.guide import CoarseCity, Guide
from twin.coverage.predictor import Predictor, StreamingPredictor, load_predictor
from twin.coverage.proposals import GaussianMixture, defensive_mixture
from twin.coverage.region import Discs, PolygonRegions
from twin.coverage.verify import checkpoint_path, predicted_mixtures
from twin.radio.los import LosEngine
from twin.radio.shadows import ShadowLos
from twin.scenario import Scenario

log = logging.getLogger(__name__)
NEEDS_SCENARIO = True
STRATA = ((-1.0, 0.0), (0.0, 1e-3), (1e-3, 1e-2), (1e-2, 0.1), (0.1, 1.0))
STRATUM_NAMES = ("0", "(0,1e-3]", "(1e-3,1e-2]", "(1e-2,0.1]", ">0.1")
PER_STRATUM = 100
EXACT_TOL = 2e-5
"""|error| of the exact share itself: the 512-vertex polygon that stands in for the disc differs
from it by ~2e-5 of its area, so |mean - exact| <= 3 SE + EXACT_TOL counts as unbiased."""


def _stratum(p: np.ndarray) -> np.ndarray:
    return np.searchsorted([0.0, 1e-3, 1e-2, 0.1], p, side="left")


def _predictor(scn: Scenario, quick: bool, checkpoint: str | Path | None = None) -> tuple[Predictor, str]:
    path = checkpoint_path(scn, checkpoint)
    if path.is_file():
        return load_predictor(path, scenario=scn, hint=scn.config.name), str(path)
    from twin.coverage.train import train_predictor

    pred, _ = train_predictor(scn, epochs=1 if quick else 5)
    if not quick:
        pred.save(path)
        return pred, f"{path} (trained now)"
    return pred, "trained now for this run (quick; not saved)"


def _candidates(scn: Scenario, quick: bool) -> list[Cases]:
    """Every (URLLC user, UAV) case of a spread of decision steps."""
    steps = decision_steps(scn)
    lo = min(len(steps) - 1, 2)
    pick = steps[lo::max(1, (len(steps) - lo) // (6 if quick else 40))]
    parts = [step_cases(scn, int(k), all_uavs=True, uavs="both") for k in pick]
    return [c for c in parts if len(c)]


def _select(scn: Scenario, parts: list[Cases], per: int, seed: int) -> tuple[list[tuple[Cases, np.ndarray]], dict]:
    """Screen, compute exact P_f where useful, stratify. Returns [(cases, exact P)] per step."""
    rng = np.random.default_rng([scn.config.seed, 21, seed])
    ex_los = scn.los_engine("exact")
    pool = []
    for c in parts:
        scr = uniform_mc(scn.los, c.discs(), 64, rng, c.uavs, c.user_height)
        low = np.flatnonzero(scr.p_fail < 0.25)
        high = np.flatnonzero(scr.p_fail >= 0.25)
        high = rng.permutation(high)[:max(1, per // len(parts) + 1)]
        for idx in (low, high):
            pool.extend((c, int(i)) for i in idx)
    p = np.empty(len(pool))
    for j, (c, i) in enumerate(pool):
        p[j] = ex_los.nlos_fraction(c.discs().polygons()[i], c.uavs[i], c.user_height)
    st = _stratum(p)
    chosen = []
    for s in range(len(STRATA)):
        idx = np.flatnonzero(st == s)
        chosen.extend(rng.permutation(idx)[:per].tolist())
    want = per * len(STRATA)
    if len(chosen) < want:  # fill from the strata that have more
        rest = np.setdiff1d(np.arange(len(pool)), chosen)
        chosen.extend(rng.permutation(rest)[:want - len(chosen)].tolist())
    by_step: dict[int, list[int]] = {}
    for j in sorted(chosen):
        by_step.setdefault(id(pool[j][0]), []).append(j)
    out = []
    for js in by_step.values():
        c = pool[js[0]][0]
        rows = np.array([pool[j][1] for j in js])
        out.append((_take(c, rows), p[js]))
    counts = {STRATUM_NAMES[s]: int((st[chosen] == s).sum()) for s in range(len(STRATA))}
    return out, {"candidates": int(sum(len(c) for c in parts)), "exact_computed": len(pool), "strata": counts}


def _take(c: Cases, rows: np.ndarray) -> Cases:
    return Cases(c.step, c.users[rows], c.ids[rows], c.kind[rows], c.centers[rows], c.radii[rows], c.uavs[rows],
                 c.uav_index[rows], c.fleet, c.user_height)


def _concat_mix(mixes: list[GaussianMixture]) -> GaussianMixture:
    return GaussianMixture(np.concatenate([m.weights for m in mixes]), np.concatenate([m.means for m in mixes]),
                           np.concatenate([m.sigmas for m in mixes]))


def run(scenario: Scenario, *, quick: bool = False, seed: int = 0, checkpoint: str | Path | None = None,
        **_: Any) -> dict:
    """The benchmark (module docstring); ``quick``: a few cases and repeats (smoke tests).

    The LSTM-MDN comes from ``checkpoint`` (default ``<bundle>/predictor.pt``); without one it is
    trained first (and saved, except with ``quick``)."""
    scn = scenario
    cov = scn.config.coverage
    t_start = time.perf_counter()
    repeats = 40 if quick else 200
    per = 12 if quick else PER_STRATUM
    pred, pred_note = _predictor(scn, quick, checkpoint)
    groups, sel_info = _select(scn, _candidates(scn, quick), per, seed)
    h = scn.config.radio.user_height_m
    # per-case inputs, concatenated over the steps
    centers = np.concatenate([c.centers for c, _ in groups])
    radii = np.concatenate([c.radii for c, _ in groups])
    uavs = np.concatenate([c.uavs for c, _ in groups])
    p_exact = np.concatenate([p for _, p in groups])
    mix = _concat_mix([predicted_mixtures(scn, pred, c)[0] for c, _ in groups])
    discs = Discs(centers, radii)
    m = len(discs)
    ex_los = scn.los_engine("exact")
    fail = np.array([shapely.intersection(ex_los.shadow(uavs[i], h), discs.polygons()[i]) if p_exact[i] > 0
                     else shapely.Polygon() for i in range(m)], dtype=object)
    cc = CoarseCity.of(scn)
    methods = [("uniform", 100, None, "zero"), ("uniform", 1000, None, "zero"), ("pis", 100, 0.3, "zero"),
               ("pis", 100, 0.6, "zero"), ("pis", 100, 0.9, "zero"), ("pis", 100, 0.6, "renormalise"),
               ("fa", 100, None, "zero"), ("ce", 100, None, "zero")]
    rng = np.random.default_rng(seed)
    fa_guide = Guide(discs, cc, uavs, h, FA_BETA)
    theory = _theory(discs, mix, fa_guide, fail, p_exact, methods, np.random.default_rng([seed, 1]))
    est: dict[int, dict[str, np.ndarray]] = {}
    chunk = max(1, 4000 // repeats)
    for j, (name, n, a, tr) in enumerate(methods):
        res = {"p": np.empty((m, repeats)), "rays": np.empty((m, repeats)), "pp": np.empty((m, repeats))}
        for c0 in range(0, m, chunk):
            idx = np.repeat(np.arange(c0, min(m, c0 + chunk)), repeats)
            reg = discs.take(idx)
            if name == "uniform":
                e = uniform_mc(scn.los, reg, n, rng, uavs[idx], h, epsilon=cov.epsilon)
            elif name == "pis":
                e = pis(scn.los, reg, mix.take(idx), a, n, rng, uavs[idx], h, epsilon=cov.epsilon, truncation=tr)
            else:
                e = _adaptive(name, scn.los, reg, cc, n, rng, uavs[idx], h, cov.epsilon)
            k = len(idx) // repeats
            res["p"][c0:c0 + k] = e.p_fail.reshape(k, repeats)
            res["rays"][c0:c0 + k] = e.rays.reshape(k, repeats)
            res["pp"][c0:c0 + k] = e.p_pred.reshape(k, repeats)
        est[j] = res
    strata = _stratum(p_exact)
    latency = _latency(scn, pred, quick, seed)
    rows = []
    for j, (name, n, a, tr) in enumerate(methods):
        label = name + ("-renorm" if tr == "renormalise" else "")
        for s in [None, *range(len(STRATA))]:
            sel = np.ones(m, bool) if s is None else strata == s
            if not sel.any():
                continue
            rows.append(_row(label, n, a, STRATUM_NAMES[s] if s is not None else "all", est[j], theory[j], p_exact,
                             sel, repeats, cov.epsilon, latency.get(label, {}).get(n)))
        mid = (p_exact > 0) & (p_exact < 0.1)
        if mid.any():
            rows.append(_row(label, n, a, "(0,0.1)", est[j], theory[j], p_exact, mid, repeats, cov.epsilon,
                             latency.get(label, {}).get(n)))
    extra = _extras(scn, discs, uavs, mix, fail, p_exact, theory, methods, est, rng, repeats, quick, ex_los)
    match = _rays_to_match(scn, discs, uavs, cc, p_exact, theory, methods, est, rng, repeats, quick)
    return {"scenario": scn.config.name, "cases": m, "repeats": repeats, "predictor": pred_note,
            "selection": sel_info, "rows": rows, **extra, **match,
            "latency_us_per_user": {f"{k}-{n}": v for k, d in latency.items() for n, v in d.items()},
            "seconds": time.perf_counter() - t_start}


FA_BETA = 0.9
CE_BETA = 0.8
MATCH_GRID = (5, 10, 15, 20, 25, 30, 40, 50, 70, 100, 150, 200, 300, 500, 700, 1000)
"""The N tried for the adaptive methods' rays-to-match (their terms are not iid)."""


def _adaptive(name: str, los: LosEngine, reg: Discs, cc: CoarseCity, n: int, rng: np.random.Generator, uavs: np.ndarray,
              h: float, eps: float) -> Any:
    if name == "fa":
        return failure_aware_is(los, reg, cc, n, rng, uavs, h, beta=FA_BETA, epsilon=eps)
    return cross_entropy(los, reg, n, rng, uavs, h, beta=CE_BETA, epsilon=eps)


def _theory(discs: Discs, mix: GaussianMixture, fa_guide: Guide, fail: np.ndarray,
            p: np.ndarray, methods: list, rng: np.random.Generator,
            points: int = 2000) -> dict[int, dict[str, np.ndarray]]:
    """Per method and case: the exact variance of one term and Theorem 2's minimum q / p on F
    (NaN for the cross-entropy IS, whose terms are not iid)."""
    m = len(discs)
    has = shapely.area(fail) > 0
    zf = np.repeat(discs.centers[:, None, :], points, axis=1)  # (m, points, 2): uniform in F, the centre where F is empty
    if has.any():
        zf[has] = PolygonRegions(fail[has], discs.take(np.flatnonzero(has))).sample_uniform(points, rng)
    inside = discs.contains(zf) & has[:, None]
    pz = 1.0 / discs.area[:, None]
    out = {}
    for j, (name, _n, a, tr) in enumerate(methods):
        if name == "uniform":
            q = np.broadcast_to(pz, zf.shape[:2])
            scale = np.ones(m)
        elif name == "pis":
            qq = defensive_mixture(mix, discs, a)
            q = qq.pdf(zf, inside)
            scale = qq.mass(discs) if tr == "renormalise" else np.ones(m)
        elif name == "fa":
            q = fa_guide.pdf(zf, inside)
            scale = np.ones(m)
        else:  # the martingale bound: each term y <= 1 / (1 - beta) given the past, E[y | past] = P
            bound = np.where(p > 0, np.maximum(p / (1.0 - CE_BETA) - p**2, 0.0), 0.0)
            out[j] = {"var1": np.full(m, np.nan), "var1_bound": bound, "q_over_p_min": np.full(m, np.nan)}
            continue
        ratio = np.where(inside, pz / np.maximum(q, 1e-300), 0.0)
        ey2 = p * scale * ratio.mean(1)
        var1 = np.where(p > 0, np.maximum(ey2 - p**2, 0.0), 0.0)
        qmin = np.where(inside, q / pz, np.inf).min(1)
        out[j] = {"var1": var1, "q_over_p_min": qmin}
    out["pred_exact"] = np.where(has, p * (np.where(inside, mix.pdf(zf), 0.0).mean(1) / pz[:, 0])
                                 / np.maximum(mix.mass(discs), 1e-300), 0.0)
    return out


def _row(label: str, n: int, a: Any, stratum: str, e: dict, th: dict, p: np.ndarray, sel: np.ndarray, r: int,
         eps: float, lat: Any) -> dict:
    est = e["p"][sel]
    pe = p[sel]
    mean = est.mean(1)
    se_s = est.std(1, ddof=1) / np.sqrt(r)
    iid = not np.isnan(th["var1"]).any()
    se_t = np.sqrt((th["var1"] if iid else th["var1_bound"])[sel] / n / r)
    bias = mean - pe
    ok_t = np.abs(bias) <= 3 * se_t + EXACT_TOL
    ok_s = np.abs(bias) <= 3 * se_s + EXACT_TOL
    pooled_se = np.sqrt((se_t**2).sum()) / sel.sum()
    mse = ((est - pe[:, None]) ** 2).mean(1)
    pos = pe > 0
    rel = float(np.mean(np.sqrt(mse[pos]) / pe[pos])) if pos.any() else None
    return {"method": label, "n": n, "alpha": a, "stratum": stratum, "cases": int(sel.sum()),
            "latency_us_per_user": lat, "rays_mean": float(e["rays"][sel].mean()),
            "rmse": float(np.sqrt(mse.mean())), "variance": float(est.var(1, ddof=1).mean()),
            "variance_theory": float((th["var1"][sel] / n).mean()) if iid else None,
            "bias": float(bias.mean()), "bias_z": float(bias.mean() / pooled_se) if pooled_se > 0 else 0.0,
            "within_3se": float(ok_t.mean()), "within_3se_sample": float(ok_s.mean()), "rel_error": rel,
            "qu_agreement": float(((est < eps) == (pe < eps)[:, None]).mean())}


def _extras(scn: Scenario, discs: Discs, uavs: np.ndarray, mix: GaussianMixture, fail: np.ndarray, p: np.ndarray,
            theory: dict, methods: list, est: dict, rng: np.random.Generator, repeats: int, quick: bool,
            ex_los: ShadowLos) -> dict:
    """Theorem 2, the predictive P_f and the continuous-time variant."""
    h = scn.config.radio.user_height_m
    uni = next(j for j, mm in enumerate(methods) if mm[:2] == ("uniform", 100))
    thm = []
    for j, (name, _n, a, tr) in enumerate(methods):
        if name != "pis" or tr != "zero":
            continue
        pos = p > 0
        holds = theory[j]["q_over_p_min"][pos] >= 1.0
        vr = est[j]["p"][pos].var(1) / np.maximum(est[uni]["p"][pos].var(1), 1e-300)
        tr_ = theory[j]["var1"][pos] / np.maximum(theory[uni]["var1"][pos], 1e-300)
        thm.append({"alpha": a, "cases_pf_pos": int(pos.sum()), "condition_holds_share": float(holds.mean()),
                    "var_ratio_theory_median_holds": float(np.median(tr_[holds])) if holds.any() else None,
                    "var_ratio_theory_max_holds": float(tr_[holds].max()) if holds.any() else None,
                    "var_ratio_theory_median_fails": float(np.median(tr_[~holds])) if (~holds).any() else None,
                    "var_ratio_empirical_median": float(np.median(vr))})
    j6 = next(j for j, mm in enumerate(methods) if mm == ("pis", 100, 0.6, "zero"))
    pp = est[j6]["pp"]
    pe = theory["pred_exact"]
    ok = ~np.isnan(pp).any(1)
    pred = {"mean_p_fail_uniform": float(p.mean()), "mean_p_fail_predictive_exact": float(pe.mean()),
            "predictive_snis_bias": float((np.nanmean(pp, 1) - pe)[ok].mean()),
            "predictive_snis_rmse": float(np.sqrt(np.nanmean((pp - pe[:, None]) ** 2, 1)[ok].mean())),
            "share_predictive_below_uniform": float((pe < p - 1e-12).mean())}
    k = min(len(p), 30 if quick else 150)
    sub = np.sort(np.random.default_rng(5).permutation(len(p))[:k])
    path = exact_path(ex_los, discs.take(sub), uavs[sub], h)
    idx = np.repeat(sub, max(10, repeats // 4))
    e = uniform_mc(scn.los, discs.take(idx), 100, rng, uavs[idx], h, path_points=10)
    pm = e.p_fail.reshape(k, -1)
    se = np.sqrt(np.maximum(path * (1 - path), 1e-300) / 100 / pm.shape[1]) + EXACT_TOL / 3
    cont = {"cases": int(k), "mean_p_fail_end": float(p[sub].mean()), "mean_p_fail_path_exact": float(path.mean()),
            "share_path_above_end": float((path > p[sub] + 1e-9).mean()),
            "share_end_zero_path_positive": float(((p[sub] == 0) & (path > 0)).mean()),
            "uniform_path_L10_within_3se": float((np.abs(pm.mean(1) - path) <= 3 * se).mean()),
            "uniform_path_L10_rays": 1000}
    return {"theorem2": thm, "predictive": pred, "continuous_time": cont}


def _latency(scn: Scenario, pred: Predictor, quick: bool, seed: int) -> dict[str, dict[int, float]]:
    """Median us per user over consecutive decision steps, all URLLC users of a step batched."""
    cov, tr = scn.config.coverage, scn.traffic
    steps = decision_steps(scn)
    s = int(steps[1] - steps[0]) if len(steps) > 1 else 1
    start = min(len(steps) - 1, 20)
    run_steps = steps[start:start + (6 if quick else 30)]
    stream = StreamingPredictor(pred, tr.n_users, s)
    first = step_cases(scn, int(run_steps[0]))
    stream.warm(tr, int(run_steps[0]), np.unique(first.users))
    rng = np.random.default_rng([seed, 3])
    cc = CoarseCity.of(scn)
    times: dict[str, dict[int, list[float]]] = {"uniform": {100: [], 1000: []}, "pis": {100: []}, "fa": {100: []},
                                                "ce": {100: []}}
    h = scn.config.radio.user_height_m
    for k in run_steps[1:]:
        c = step_cases(scn, int(k))
        if len(c) == 0:
            continue
        reg = c.discs()
        t0 = time.perf_counter()
        params, _ = stream.advance(tr, int(k), c.users)
        pis(scn.los, reg, params.proposal(c.centers), cov.alpha, 100, rng, c.uavs, h, epsilon=cov.epsilon)
        times["pis"][100].append((time.perf_counter() - t0) / len(c))
        for n in (100, 1000):
            t0 = time.perf_counter()
            uniform_mc(scn.los, reg, n, rng, c.uavs, h, epsilon=cov.epsilon)
            times["uniform"][n].append((time.perf_counter() - t0) / len(c))
        for name in ("fa", "ce"):  # the guide (fa) and the adaptation (ce) inside the clock
            t0 = time.perf_counter()
            _adaptive(name, scn.los, reg, cc, 100, rng, c.uavs, h, cov.epsilon)
            times[name][100].append((time.perf_counter() - t0) / len(c))
    return {k: {n: float(np.median(v) * 1e6) for n, v in d.items() if v} for k, d in times.items()}


def _rays_to_match(scn: Scenario, discs: Discs, uavs: np.ndarray, cc: CoarseCity, p: np.ndarray, theory: dict,
                   methods: list, est: dict, rng: np.random.Generator, repeats: int, quick: bool) -> dict:
    """Per method and stratum of exact P_f: the smallest N whose RMSE is at or below uniform
    N = 1000's. Fixed-N methods (iid terms, MSE = Var1 / N exactly): N = ceil(1000 sum Var1 /
    sum Var1_uniform) from the exact variances. The adaptive methods (fa, ce): the first N of
    MATCH_GRID whose RMSE over R / 2 repeats is at or below the yardstick (None: not within
    1000); for fa this also checks the exact-variance figure."""
    h = scn.config.radio.user_height_m
    eps = scn.config.coverage.epsilon
    strata = _stratum(p)
    groups = {STRATUM_NAMES[s]: strata == s for s in range(len(STRATA))}
    groups["(0,0.1)"] = (p > 0) & (p < 0.1)
    groups = {k: v for k, v in groups.items() if v.any()}
    uni = next(j for j, mm in enumerate(methods) if mm[:2] == ("uniform", 1000))
    yard = {k: float(np.sqrt((theory[uni]["var1"][sel] / 1000).mean())) for k, sel in groups.items()}
    yard_emp = {k: float(np.sqrt(((est[uni]["p"][sel] - p[sel, None]) ** 2).mean())) for k, sel in groups.items()}
    table: dict[str, dict[str, Any]] = {}
    for j, (name, _n, a, tr) in enumerate(methods):
        v = theory[j]["var1"]
        if np.isnan(v).any() or tr != "zero":
            continue
        label = name if a is None else f"{name}-{a}"
        if name == "uniform" and _n == 100:
            continue
        row = {}
        for k, sel in groups.items():
            su, sm = theory[uni]["var1"][sel].sum(), v[sel].sum()
            row[k] = 1 if sm <= 0 else (int(np.ceil(1000 * sm / su)) if su > 0 else None)
        table[label if name != "fa" else "fa (exact variance)"] = row
    r = max(10, repeats // 2)
    grid = MATCH_GRID[:10] if quick else MATCH_GRID
    for name in ("fa", "ce"):
        need = dict(groups)
        found: dict[str, Any] = {k: None for k in groups}
        rmse_at: dict[str, Any] = {}
        idx = np.repeat(np.arange(len(p)), r)
        reg = discs.take(idx)
        for n in grid:
            if not need:
                break
            e = _adaptive(name, scn.los, reg, cc, n, rng, uavs[idx], h, eps).p_fail.reshape(len(p), r)
            for k in list(need):
                sel = need[k]
                rm = float(np.sqrt(((e[sel] - p[sel, None]) ** 2).mean()))
                if rm <= yard[k]:
                    found[k], rmse_at[k] = n, rm
                    del need[k]
        table[name] = found
        table[f"{name} rmse at that N"] = rmse_at
    return {"rays_to_match": table, "rays_to_match_yardstick_rmse": {"uniform-1000 (exact variance)": yard,
                                                                     "uniform-1000 (measured)": yard_emp}}
