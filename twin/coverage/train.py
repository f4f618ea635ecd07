"""Training the LSTM-MDN on a scenario's own SUMO trajectories, and its held-out evaluation.

Data: for each phase p of the decision grid (store steps p, p + S, p + 2S, ..., S = Delta t / dt)
every user gives one sequence: its decision steps from its first to its last, input = the last H
velocity samples (:func:`twin.coverage.predictor.features`), target = the displacement over the
next S steps (where the user is still present). Users are split into train / validation / test
(70 / 15 / 15 %, by a seeded permutation of user ids): no user's steps are on both sides.

Evaluation on the test users' sequences, against two baselines on the same samples:
constant velocity (d = v_t Delta t) with a full-covariance Gaussian residual fitted per kind on the
training users, and the same LSTM with a single Gaussian (K = 1) trained the same way. Metrics:
NLL [nats, displacement in m], ADE / FDE of the most likely mode [m] (ADE over the interval's
store samples, the path taken as straight at constant speed), minADE / minFDE over K samples,
each overall, by kind, near intersections (within 20 m of a pedestrian crossing) and for the
users who turn within the interval (heading change > 30 degrees) against those who do not;
``mdn_minfde_modes_m`` is the FDE of the best of the K component means.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
import torch

from twin.coverage.cases import stride as decision_stride
from twin.coverage.predictor import MDN, VEL_SCALE, Predictor, features, mdn_nll
from twin.errors import TwinError

log = logging.getLogger(__name__)
NEAR_JUNCTION_M = 20.0
TURN_DEG = 30.0
"""A test sample is *turning* when the heading of its velocity at the end of the interval differs
from the one at its start by more than this (both speeds >= TURN_MIN_SPEED_MPS)."""
TURN_MIN_SPEED_MPS = 0.5


@dataclass
class Sequences:
    """Padded per-(user, phase) sequences: x (B, T, 2H) float32; y (B, T, 2) displacement [m];
    valid (B, T) bool target present; user (B,) store column; step (B, T) store step (-1 pad)."""

    x: np.ndarray
    y: np.ndarray
    valid: np.ndarray
    user: np.ndarray
    step: np.ndarray


def split_users(ids: np.ndarray, seed: int) -> dict[str, list[str]]:
    """Train / validation / test user ids (70 / 15 / 15 %)."""
    order = np.random.default_rng([seed, 11]).permutation(len(ids))
    n_tr, n_va = int(0.7 * len(ids)), int(0.15 * len(ids))
    parts = {"train": order[:n_tr], "val": order[n_tr:n_tr + n_va], "test": order[n_tr + n_va:]}
    return {k: sorted(str(ids[i]) for i in v) for k, v in parts.items()}


def build_sequences(store: Any, users: np.ndarray, history: int, stride: int, phases: list[int]) -> Sequences:
    """The sequences of ``users`` (store columns) on the given phases of the decision grid."""
    users = np.asarray(users, np.int64)
    first, last = store.first_step[users], store.last_step[users]
    parts = []
    for p in phases:
        grid = np.arange(p, store.n_steps, stride)
        a = np.searchsorted(grid, first)  # first grid row at or after the user's first step
        n = np.where(first >= 0, np.searchsorted(grid, last, side="right") - a, 0)
        keep = np.flatnonzero(n > 0)
        if len(keep) == 0:
            continue
        feats = np.zeros((len(grid), len(keep), 2 * history), np.float32)
        for gi, k in enumerate(grid):
            on = np.flatnonzero((a[keep] <= gi) & (gi < a[keep] + n[keep]))
            if len(on):
                feats[gi, on] = features(store, users[keep[on]], int(k), history)[0]
        t = int(n[keep].max())
        rows = np.minimum(a[keep, None] + np.arange(t)[None, :], len(grid) - 1)  # (b, t)
        inseq = np.arange(t)[None, :] < n[keep, None]
        steps = np.where(inseq, grid[rows], -1)
        x = feats[rows, np.arange(len(keep))[:, None]] * inseq[..., None]
        nxt = steps + stride
        u = users[keep, None]
        ok = inseq & (nxt <= last[keep, None])
        y = np.zeros((len(keep), t, 2), np.float32)
        sk, nk = np.where(ok, steps, 0), np.where(ok, nxt, 0)
        d = store.xy[nk, np.broadcast_to(u, ok.shape)] - store.xy[sk, np.broadcast_to(u, ok.shape)]
        ok &= np.isfinite(d).all(-1)  # a user absent at either end (a gap between first and last) has no target
        y[ok] = d[ok]
        parts.append(Sequences(x.astype(np.float32), y, ok, users[keep], steps))
    if not parts:
        raise TwinError("the traffic has no user with a full decision interval; record longer traffic "
                        "(demand.duration_s) or shorten uavs.decision_interval_s")
    t = max(q.x.shape[1] for q in parts)

    def pad(arr: np.ndarray, fill: Any) -> np.ndarray:
        width = [(0, 0), (0, t - arr.shape[1])] + [(0, 0)] * (arr.ndim - 2)
        return np.pad(arr, width, constant_values=fill)

    return Sequences(np.concatenate([pad(q.x, 0) for q in parts]), np.concatenate([pad(q.y, 0) for q in parts]),
                     np.concatenate([pad(q.valid, False) for q in parts]), np.concatenate([q.user for q in parts]),
                     np.concatenate([pad(q.step, -1) for q in parts]))


def _subset(seqs: Sequences, idx: np.ndarray) -> Sequences:
    return Sequences(seqs.x[idx], seqs.y[idx], seqs.valid[idx], seqs.user[idx], seqs.step[idx])


def _batches(seqs: Sequences, batch: int, rng: np.random.Generator) -> list[np.ndarray]:
    lengths = seqs.step.__ge__(0).sum(1)
    order = np.argsort(lengths + rng.random(len(lengths)), kind="stable")
    chunks = [order[i:i + batch] for i in range(0, len(order), batch)]
    rng.shuffle(chunks)
    return chunks


def _loss(model: MDN, seqs: Sequences, idx: np.ndarray, interval_s: float) -> tuple[torch.Tensor, int]:
    t = int((seqs.step[idx] >= 0).sum(1).max())
    x = torch.as_tensor(seqs.x[idx, :t])
    y = torch.as_tensor(seqs.y[idx, :t]) / model.disp_scale
    v = torch.as_tensor(seqs.valid[idx, :t])
    lg, mu, sg, _ = model(x, interval_s)
    nll = mdn_nll(lg, mu, sg, y)
    n = int(v.sum())
    return (nll * v).sum() / max(n, 1), n


def fit(model: MDN, train: Sequences, val: Sequences, interval_s: float, *, seed: int = 0,
        max_seconds: float | None = None, max_epochs: int = 40, batch: int = 64, lr: float = 3e-3,
        val_sequences: int = 150) -> dict:
    """Adam on the NLL, the best validation state kept; stops after ``max_epochs``, or at
    ``max_seconds`` of wall clock when given (then mid-epoch, and the result depends on the
    machine's speed: without it the same seed gives the same network anywhere)."""
    cap = math.inf if max_seconds is None else max_seconds
    torch.manual_seed(seed)
    rng = np.random.default_rng([seed, 12])
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    best, best_state, epochs, t0 = math.inf, None, 0, time.perf_counter()
    val_sub = _subset(val, np.random.default_rng([seed, 15]).permutation(len(val.user))[:val_sequences])
    while epochs < max_epochs and time.perf_counter() - t0 < cap:
        model.train()
        for idx in _batches(train, batch, rng):
            loss, n = _loss(model, train, idx, interval_s)
            if n == 0:
                continue
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            if time.perf_counter() - t0 > cap:
                break
        epochs += 1
        vl = evaluate_nll(model, val_sub, interval_s)
        log.debug("epoch %d: validation NLL %.3f", epochs, vl)
        if vl < best:
            best, best_state = vl, {k: v.detach().clone() for k, v in model.state_dict().items()}
    if best_state is not None:
        model.load_state_dict(best_state)
    return {"epochs": epochs, "val_nll": best, "seconds": time.perf_counter() - t0}


@torch.no_grad()
def evaluate_nll(model: MDN, seqs: Sequences, interval_s: float) -> float:
    """Mean NLL [nats, displacement in m] over the valid samples."""
    model.eval()
    tot, n = 0.0, 0
    for i in range(0, len(seqs.user), 256):
        idx = np.arange(i, min(i + 256, len(seqs.user)))
        loss, k = _loss(model, seqs, idx, interval_s)
        tot += float(loss) * k
        n += k
    return tot / max(n, 1) + 2 * math.log(model.disp_scale)


def _gauss_fit(res: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = res.mean(0)
    cov = np.cov(res.T) + np.eye(2) * 0.1**2
    return mean, cov


def _gauss_nll(res: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    d = res - mean
    inv = np.linalg.inv(cov)
    return 0.5 * np.einsum("ni,ij,nj->n", d, inv, d) + 0.5 * math.log(np.linalg.det(cov)) + math.log(2 * math.pi)


def train_predictor(scn: Any, *, seed: int = 0, epochs: int = 5, max_seconds: float | None = None,
                    hidden: int = 128, phases: int = 1, max_users: int | None = None) -> tuple[Predictor, dict]:
    """Train the LSTM-MDN and the single-Gaussian LSTM (``epochs`` each; when ``max_seconds`` is
    given, each is stopped early at half of it) on a scenario; evaluate both and the CV baseline
    on the test users. Returns (predictor, report)."""
    cov, tr = scn.config.coverage, scn.traffic
    interval = scn.config.uavs.decision_interval_s
    s = decision_stride(scn)
    split = split_users(tr.ids, seed)
    col = {str(u): i for i, u in enumerate(tr.ids)}
    cols = {k: np.array([col[u] for u in v], np.int64) for k, v in split.items()}
    if max_users is not None:
        cols = {k: v[:max_users] for k, v in cols.items()}
    ph = sorted(np.random.default_rng([seed, 13]).choice(s, size=min(phases, s), replace=False).tolist())
    t0 = time.perf_counter()
    data = {k: build_sequences(tr, v, cov.history, s, ph) for k, v in cols.items()}
    t_data = time.perf_counter() - t0
    disp_scale = 10.0
    mdn = MDN(cov.history, cov.components, hidden, 2, disp_scale)
    info_mdn = fit(mdn, data["train"], data["val"], interval, seed=seed, max_seconds=None if max_seconds is None else max_seconds / 2,
                   max_epochs=epochs)
    gauss = MDN(cov.history, 1, hidden, 2, disp_scale)
    info_g = fit(gauss, data["train"], data["val"], interval, seed=seed, max_seconds=None if max_seconds is None else max_seconds / 2,
                 max_epochs=epochs)
    meta = {"scenario": scn.config.name, "config_hash": scn.manifest.get("config_hash"), "interval_s": interval,
            "stride": s, "dt_s": tr.dt, "seed": seed, "phases": ph, "split": split,
            "train": {"mdn": info_mdn, "gauss": info_g, "data_s": t_data}}
    pred = Predictor(mdn, meta)
    report = evaluate(scn, pred, Predictor(gauss, meta), data["train"], data["test"], seed=seed)
    meta["metrics"] = {k: v for k, v in report.items() if isinstance(v, (int, float))}
    report.update({"epochs": info_mdn["epochs"], "gauss_epochs": info_g["epochs"],
                   "train_s": info_mdn["seconds"] + info_g["seconds"], "data_s": t_data,
                   "users": {k: len(v) for k, v in cols.items()},
                   "samples": {k: int(v.valid.sum()) for k, v in data.items()}})
    return pred, report


def _turning(tr: Any, steps: np.ndarray, users: np.ndarray, s: int) -> np.ndarray:
    """(n,) bool: the heading changes by more than TURN_DEG over the interval after each step."""
    v0 = tr.velocity[steps, users].astype(np.float64)
    v1 = tr.velocity[steps + s, users].astype(np.float64)
    n0, n1 = np.linalg.norm(v0, axis=1), np.linalg.norm(v1, axis=1)
    ok = (n0 >= TURN_MIN_SPEED_MPS) & (n1 >= TURN_MIN_SPEED_MPS)
    cos = np.einsum("ij,ij->i", v0, v1) / np.maximum(n0 * n1, 1e-12)
    return ok & (cos < math.cos(math.radians(TURN_DEG)))


def _near_junction(city: Any, xy: np.ndarray) -> np.ndarray:
    cross = [shapely.linestrings(ln.shape) for ln in city.lanes if ln.kind == "crossing" and len(ln.shape) >= 2]
    if not cross:
        return np.zeros(len(xy), bool)
    zone = shapely.union_all(shapely.buffer(np.array(cross, dtype=object), NEAR_JUNCTION_M))
    shapely.prepare(zone)
    return shapely.contains_xy(zone, xy[:, 0], xy[:, 1])


@torch.no_grad()
def evaluate(scn: Any, pred: Predictor, gauss: Predictor, train: Sequences, test: Sequences,
             *, seed: int = 0) -> dict:
    """Held-out metrics of the MDN against the CV + Gaussian and single-Gaussian LSTM baselines."""
    tr, s, interval = scn.traffic, pred.meta["stride"], pred.interval_s
    rng = np.random.default_rng([seed, 14])
    k = pred.components

    def flat(seqs: Sequences, p: Predictor) -> tuple[np.ndarray, ...]:
        lg, mu, sg, _ = p.model(torch.as_tensor(seqs.x), interval)
        v = seqs.valid
        sc = p.model.disp_scale
        nll = mdn_nll(lg, mu, sg, torch.as_tensor(seqs.y) / sc).numpy() + 2 * math.log(sc)
        return (nll[v], torch.softmax(lg, -1).numpy()[v], mu.numpy()[v] * sc, sg.numpy()[v] * sc)

    v = test.valid
    y, users, steps = test.y[v].astype(np.float64), np.broadcast_to(test.user[:, None], v.shape)[v], test.step[v]
    cv = test.x[v][:, -2:].astype(np.float64) * VEL_SCALE * interval
    kinds = tr.kind[users]
    tv = train.valid
    res_tr = train.y[tv] - train.x[tv][:, -2:] * VEL_SCALE * interval
    kind_tr = tr.kind[np.broadcast_to(train.user[:, None], tv.shape)[tv]]
    cv_nll = np.zeros(len(y))
    cv_samples = np.zeros((len(y), k, 2))
    for kk in (0, 1):
        sel, fsel = kinds == kk, kind_tr == kk
        if not sel.any():
            continue
        mean, c = _gauss_fit(res_tr[fsel] if fsel.sum() > 2 else res_tr)
        cv_nll[sel] = _gauss_nll(y[sel] - cv[sel], mean, c)
        cv_samples[sel] = cv[sel, None] + mean + rng.multivariate_normal(np.zeros(2), c, (int(sel.sum()), k))
    m_nll, m_w, m_mu, m_sg = flat(test, pred)
    g_nll, _, g_mu, g_sg = flat(test, gauss)
    # paths over the interval: store samples j = 1..S after each step
    j = np.arange(1, s + 1)
    path = tr.xy[steps[:, None] + j[None, :], users[:, None]] - tr.xy[steps, users][:, None, :]

    def ade_fde(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """d (n, 2) or (n, k, 2) predicted displacement -> ADE, FDE [m] per sample (per option)."""
        line = (j / s)[:, None] * d[..., None, :]  # (..., S, 2)
        p = path if d.ndim == 2 else path[:, None]
        err = np.linalg.norm(line - p, axis=-1)
        return err.mean(-1), err[..., -1]

    best = m_mu[np.arange(len(y)), m_w.argmax(1)]
    comp = np.array([rng.choice(k, size=k, p=w / w.sum()) for w in m_w]) if len(y) else np.zeros((0, k), int)
    m_samp = np.take_along_axis(m_mu, comp[..., None], 1) + np.take_along_axis(m_sg, comp[..., None], 1) * \
        rng.standard_normal((len(y), k, 2))
    g_samp = g_mu[:, :1] + g_sg[:, :1] * rng.standard_normal((len(y), k, 2))
    m_ade, m_fde = ade_fde(best)
    _, m_mode_fde = ade_fde(m_mu)  # each component's mean: the best of the K modes
    m_mnade, m_mnfde = ade_fde(m_samp)
    g_ade, g_fde = ade_fde(g_mu[:, 0])
    g_mnade, g_mnfde = ade_fde(g_samp)
    c_ade, c_fde = ade_fde(cv)
    c_mnade, c_mnfde = ade_fde(cv_samples)
    near = _near_junction(scn.city, tr.xy[steps, users].astype(np.float64))
    cols = {"mdn_nll": m_nll, "cv_nll": cv_nll, "lstm_gauss_nll": g_nll,
            "mdn_ade_m": m_ade, "mdn_fde_m": m_fde, "mdn_minade_m": m_mnade.min(1), "mdn_minfde_m": m_mnfde.min(1),
            "mdn_minfde_modes_m": m_mode_fde.min(1),
            "cv_ade_m": c_ade, "cv_fde_m": c_fde, "cv_minade_m": c_mnade.min(1), "cv_minfde_m": c_mnfde.min(1),
            "lstm_gauss_ade_m": g_ade, "lstm_gauss_fde_m": g_fde, "lstm_gauss_minade_m": g_mnade.min(1),
            "lstm_gauss_minfde_m": g_mnfde.min(1)}
    out: dict[str, Any] = {name: float(a.mean()) for name, a in cols.items()}
    turning = _turning(tr, steps, users, s)
    groups = {"pedestrian": kinds == 0, "vehicle": kinds == 1, "near_junction": near, "away_from_junction": ~near,
              "turning": turning, "straight": ~turning}
    out["by_group"] = {g: {"samples": int(sel.sum()), **{name: float(a[sel].mean()) for name, a in cols.items()}}
                       for g, sel in groups.items() if sel.any()}
    out["test_samples"] = int(len(y))
    out["components"] = k
    out["history"] = pred.history
    return out
