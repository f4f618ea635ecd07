"""What the sinks show: a short run of the twin turned into frames, with no rerun or viser inside.

An :class:`Episode` holds, for each recorded traffic sample, the users present, the UAV poses,
each served user's link (serving UAV, LoS or not, rate), and for each decision step the URLLC
users' mobility regions with their LoS samples and P_f estimates, and the step's metrics.
The recorder (rerun) and the viewer (viser) both draw an Episode; neither computes anything.

UAVs move by a :class:`Pilot`: a trained policy (``twin.planning``, when installed and given a
run folder) or :class:`CentroidPilot`, a deterministic heuristic that flies each UAV toward the
weighted centroid of the users nearest to it, at most ``v_max * dt`` per decision step, at mid
altitude. Between decision steps the UAVs move in straight lines.

Optional layers follow what is installed: radio (LoS, channel, association) from ``twin.radio``;
P_f from ``twin.coverage`` when it is importable (else a uniform Monte Carlo estimate on the
mobility disc, marked ``method = "mc"``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from twin.errors import TwinError
from twin.traffic.store import EMBB, URLLC
from twin.viz.coverage_layer import CoverageLayer

log = logging.getLogger(__name__)

# ---------------------------------------------------------------------- data
@dataclass(frozen=True)
class Frame:
    """One traffic sample. User arrays share the first axis n (all users present, served or not)."""

    t_s: float  # simulated time [s]
    step: int  # traffic step index
    decision: int  # index of the decision step this frame belongs to
    users: np.ndarray  # (n,) int64 column in the TrajectoryStore
    xy: np.ndarray  # (n, 2) float32 [m]
    kind: np.ndarray  # (n,) int8 0 pedestrian, 1 vehicle
    user_class: np.ndarray  # (n,) int8 -1 none, 0 urllc, 1 embb
    uavs: np.ndarray  # (m, 3) float64 [m]
    serving: np.ndarray  # (n,) int64 serving UAV, -1 = unserved (or not a served class)
    los: np.ndarray  # (n,) bool: LoS to the serving UAV (False where unserved)
    rate_bps: np.ndarray  # (n,) float64 [bit/s]


@dataclass(frozen=True)
class Verification:
    """The URLLC users' coverage check at one decision step (u users, N samples each)."""

    t_s: float
    users: np.ndarray  # (u,) int64 store columns
    center: np.ndarray  # (u, 2) float64 [m]
    radius: np.ndarray  # (u,) float64 [m]
    uav: np.ndarray  # (u,) int64 UAV the region was checked against
    samples: np.ndarray  # (u, N, 2) float32 [m]
    samples_los: np.ndarray  # (u, N) bool
    p_fail: np.ndarray  # (u,) float64 estimated failure (NLoS) probability
    q_u: np.ndarray  # (u,) bool: verified covered (p_fail < epsilon)
    method: str
    inside: np.ndarray  # (u, N) bool: sample inside the region (a Gaussian proposal may fall outside)


@dataclass
class Episode:
    """Frames, verifications and per-decision metrics of one run, plus what made them."""

    scenario_name: str
    pilot: str  # "heuristic" or the policy's description
    method: str  # coverage estimator used ("pis", "mc", ... or "none")
    dt_s: float  # traffic sample period [s]
    decision_s: float  # decision interval [s]
    user_height_m: float
    frames: list[Frame] = field(default_factory=list)
    checks: list[Verification] = field(default_factory=list)
    metrics: dict[str, list[float]] = field(default_factory=dict)  # name -> one value per decision
    metric_times: list[float] = field(default_factory=list)  # [s], one per decision

    @property
    def uav_count(self) -> int:
        return int(self.frames[0].uavs.shape[0]) if self.frames else 0

    def pf_history(self, user: int) -> tuple[np.ndarray, np.ndarray]:
        """(times [s], P_f) of one user (store column) over the decision steps where it was checked."""
        ts, ps = [], []
        for c in self.checks:
            hit = np.flatnonzero(c.users == user)
            if hit.size:
                ts.append(c.t_s)
                ps.append(float(c.p_fail[hit[0]]))
        return np.asarray(ts, dtype=np.float64), np.asarray(ps, dtype=np.float64)


# ---------------------------------------------------------------------- pilots
class Pilot(Protocol):
    """Decides the UAVs' next poses from what the UAVs see at a decision step."""

    name: str

    def reset(self, scenario: Any) -> np.ndarray:
        """The (m, 3) starting poses [m]."""
        ...

    def act(self, t_s: float, uavs: np.ndarray, users_xy: np.ndarray, user_class: np.ndarray) -> np.ndarray:
        """The (m, 3) poses [m] at the next decision step."""
        ...


class CentroidPilot:
    """Deterministic heuristic: each UAV flies toward the weighted centroid of its nearest users.

    A few Lloyd (k-means) iterations seeded with the current UAV positions give one centroid per
    UAV (URLLC users weigh ``urllc_weight``, eMBB users 1); each UAV then moves toward its
    centroid by at most ``v_max * decision_interval``, at the middle of [h_min, h_max].
    """

    name = "heuristic"

    def __init__(self, urllc_weight: float = 4.0, iterations: int = 4) -> None:
        self.urllc_weight = float(urllc_weight)
        self.iterations = int(iterations)

    def reset(self, scenario: Any) -> np.ndarray:
        u = scenario.config.uavs
        x0, y0, x1, y1 = scenario.city.bounds
        m = int(u.count)
        ang = 2.0 * np.pi * np.arange(m) / m
        r = 0.25 * min(x1 - x0, y1 - y0)
        self._alt = 0.5 * (u.altitude_min_m + u.altitude_max_m)
        self._step_m = u.max_speed_mps * u.decision_interval_s
        self._bounds = (x0, y0, x1, y1)
        return np.column_stack([0.5 * (x0 + x1) + r * np.cos(ang), 0.5 * (y0 + y1) + r * np.sin(ang),
                                np.full(m, self._alt)])

    def act(self, t_s: float, uavs: np.ndarray, users_xy: np.ndarray, user_class: np.ndarray) -> np.ndarray:
        served = user_class >= 0
        xy = np.asarray(users_xy, dtype=np.float64)[served]
        w = np.where(user_class[served] == URLLC, self.urllc_weight, 1.0)
        c = np.array(uavs[:, :2], dtype=np.float64)
        if len(xy):
            for _ in range(self.iterations):
                a = ((xy[:, None, :] - c[None, :, :]) ** 2).sum(-1).argmin(1)
                ws = np.bincount(a, weights=w, minlength=len(c))
                for d in range(2):
                    s = np.bincount(a, weights=w * xy[:, d], minlength=len(c))
                    c[:, d] = np.where(ws > 0, s / np.maximum(ws, 1e-12), c[:, d])
        move = c - uavs[:, :2]
        dist = np.linalg.norm(move, axis=1, keepdims=True)
        move *= np.minimum(1.0, self._step_m / np.maximum(dist, 1e-12))
        x0, y0, x1, y1 = self._bounds
        nxt = uavs[:, :2] + move
        nxt[:, 0] = np.clip(nxt[:, 0], x0, x1)
        nxt[:, 1] = np.clip(nxt[:, 1], y0, y1)
        return np.column_stack([nxt, np.full(len(nxt), self._alt)])


# ---------------------------------------------------------------------- radio layer
class _Radio:
    """LoS, channel and association for one frame, or nothing when twin.radio is missing."""

    def __init__(self, scenario: Any) -> None:
        self.ok = False
        try:
            from twin.radio.channel import Channel
        except ImportError:
            log.warning("twin.radio is not installed: no LoS links or association layers")
            return
        self.los = scenario.los
        self.channel = Channel(scenario.config.radio)
        self.h = float(scenario.config.radio.user_height_m)
        self.ok = True

    def link(self, xy: np.ndarray, served: np.ndarray, uavs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(xy)
        serving = np.full(n, -1, dtype=np.int64)
        los_s = np.zeros(n, dtype=bool)
        rate = np.zeros(n, dtype=np.float64)
        idx = np.flatnonzero(served)
        if not self.ok or not idx.size:
            return serving, los_s, rate
        pts = np.column_stack([xy[idx].astype(np.float64), np.full(idx.size, self.h)])
        los = np.asarray(self.los.visible_pairs(pts, uavs), dtype=bool)
        snr = self.channel.snr_db(pts, uavs, los)
        a = self.channel.associate(snr, self.channel.in_range(pts, uavs))
        serving[idx] = a.uav
        ok = a.uav >= 0
        los_s[idx[ok]] = los[np.flatnonzero(ok), a.uav[ok]]
        rate[idx] = a.rate_bps
        return serving, los_s, rate


# ---------------------------------------------------------------------- building an episode
def run_episode(scenario: Any, steps: int, *, pilot: Pilot | None = None, method: str = "pis",
                seed: int = 0, frames_per_decision: int | None = None, predictor: str | None = None) -> Episode:
    """Fly ``steps`` decision steps over the scenario's traffic and collect what the sinks draw.

    Args:
        scenario: a loaded :class:`twin.scenario.Scenario`.
        steps: decision steps (each ``uavs.decision_interval_s`` long); clipped to the traffic.
        pilot: moves the UAVs; :class:`CentroidPilot` by default.
        method: coverage estimator for P_f: "pis" (Algorithm 1, needs twin.coverage and a trained
            predictor) or "mc" (uniform Monte Carlo); see :mod:`twin.viz.coverage_layer`.
        seed: seeds the coverage samples.
        frames_per_decision: traffic samples drawn per decision step (default: all of them).
        predictor: an LSTM-MDN checkpoint for PIS (default: the scenario's trained one, if any).
    """
    if steps <= 0:
        raise TwinError(f"--steps {steps}: give a positive number of decision steps")
    tr = scenario.traffic
    cfg = scenario.config
    pilot = pilot or CentroidPilot()
    stride = max(1, int(round(cfg.uavs.decision_interval_s / tr.dt)))
    start = int(getattr(pilot, "start_step", 0) or 0)
    max_steps = max(1, (tr.n_steps - 1 - start) // stride)
    if hasattr(pilot, "steps"):
        max_steps = min(max_steps, int(pilot.steps))
    if steps > max_steps:
        log.warning("the run holds %d decision steps; recording %d instead of %d", max_steps, max_steps, steps)
        steps = max_steps
    per = stride if frames_per_decision is None else max(1, min(stride, int(frames_per_decision)))
    sub = np.unique(np.linspace(0, stride, per, endpoint=False).astype(int))
    radio = _Radio(scenario)
    coverage = CoverageLayer(scenario, method, predictor) if radio.ok else None
    used = coverage.method if coverage is not None else "none"
    rng = np.random.default_rng([seed, 6])
    ep = Episode(cfg.name, pilot.name, used, tr.dt, cfg.uavs.decision_interval_s, float(cfg.radio.user_height_m))
    uavs = np.asarray(pilot.reset(scenario), dtype=np.float64)
    names = ("throughput_mbps", "served_urllc", "served_embb", "los_share", "verified_urllc", "mean_pf_urllc")
    ep.metrics = {k: [] for k in names}
    for d in range(steps):
        k0 = start + d * stride
        snap = tr.snapshot(k0)
        nxt = np.asarray(pilot.act(snap.time_s, uavs, snap.xy, snap.user_class), dtype=np.float64)
        for s in sub:
            k = k0 + int(s)
            sn = snap if s == 0 else tr.snapshot(k)
            pose = uavs + (nxt - uavs) * (float(s) / stride)
            served = sn.user_class >= 0
            serving, los_s, rate = radio.link(sn.xy, served, pose)
            ep.frames.append(Frame(sn.time_s, k, d, sn.index, sn.xy, sn.kind, sn.user_class, pose,
                                   serving, los_s, rate))
        f0 = ep.frames[-len(sub)]
        _decision_metrics(ep, f0, uavs, coverage, rng)
        rewards = getattr(pilot, "rewards", None)
        if rewards is not None and d < len(rewards):
            ep.metrics.setdefault("reward", []).append(float(rewards[d]))
        uavs = nxt
    return ep


def _decision_metrics(ep: Episode, f: Frame, uavs: np.ndarray, coverage: CoverageLayer | None,
                      rng: np.random.Generator) -> None:
    cls = f.user_class
    ur, em = cls == URLLC, cls == EMBB
    served = f.serving >= 0
    m = ep.metrics
    m["throughput_mbps"].append(float(f.rate_bps.sum()) / 1e6)
    m["served_urllc"].append(float(served[ur].mean()) if ur.any() else 0.0)
    m["served_embb"].append(float(served[em].mean()) if em.any() else 0.0)
    m["los_share"].append(float(f.los[served].mean()) if served.any() else 0.0)
    ep.metric_times.append(f.t_s)
    if coverage is not None:
        sel = np.flatnonzero(ur)
        chk = coverage.check(f.step, f.t_s, f.users[sel], f.xy[sel], f.serving[sel], uavs, rng)
        ep.checks.append(chk)
        m["verified_urllc"].append(float(chk.q_u.mean()) if len(chk.q_u) else 0.0)
        m["mean_pf_urllc"].append(float(chk.p_fail.mean()) if len(chk.p_fail) else 0.0)
    else:
        m["verified_urllc"].append(0.0)
        m["mean_pf_urllc"].append(0.0)
