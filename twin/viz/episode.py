"""What the sinks show: the env's trace (:mod:`twin.planning.rollout`) turned into frames.

An :class:`Episode` holds, for each traffic sample of the run, the users present, the UAV poses
and each served user's link, and for each decision step the URLLC users' mobility discs with the
coverage check's draws, their LoS and the P_f estimates, and the step's metrics. Every value is
the env's: :func:`episode_of` only rearranges a trace. Between decision steps the UAVs fly their
leg in a straight line at constant speed (as the env's energy model assumes), the users are at
their recorded positions, and the links are the association of the decision step (the env
serves the interval from it). The recorder (rerun) and the viewer (viser) both draw an Episode.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twin.coverage.check import METHODS
from twin.errors import TwinError
from twin.traffic.store import EMBB, URLLC

METHOD_ALIASES = {"mc": "uniform"}
"""``--method`` spellings kept for the env's checks (``mc``: uniform Monte Carlo)."""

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
    users: np.ndarray  # (u,) int64 store columns (the served URLLC users)
    center: np.ndarray  # (u, 2) float64 [m]
    radius: np.ndarray  # (u,) float64 [m]
    uav: np.ndarray  # (u,) int64 serving UAV the region was checked against
    samples: np.ndarray  # (u, N, 2) float32 [m]
    samples_los: np.ndarray  # (u, N) bool
    p_fail: np.ndarray  # (u,) float64 estimated failure (NLoS) probability
    q_u: np.ndarray  # (u,) bool: verified covered (p_fail < epsilon)
    method: str
    inside: np.ndarray  # (u, N) bool: sample inside the region (a Gaussian proposal may fall outside)
    std_err: np.ndarray  # (u,) float64 standard error of p_fail


@dataclass
class Episode:
    """Frames, verifications and per-decision metrics of one run, plus what made them."""

    scenario_name: str
    pilot: str  # the policy that flew (a planner's name or a run's description)
    method: str  # the env's coverage check: pis | fa | uniform | snapshot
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


# ---------------------------------------------------------------------- a trace as frames
def episode_of(trace: Any, traffic: Any, frames_per_decision: int | None = None) -> Episode:
    """The frames of ``trace`` (a :class:`twin.planning.rollout.Trace`) over ``traffic`` (the
    scenario's TrajectoryStore): ``frames_per_decision`` traffic samples per decision step
    (default: all of them); the last decision step gets one frame."""
    stride = int(trace.stride)
    per = stride if frames_per_decision is None else max(1, min(stride, int(frames_per_decision)))
    sub = np.unique(np.linspace(0, stride, per, endpoint=False).astype(int))
    ep = Episode(trace.scenario, trace.policy, trace.coverage, trace.sample_dt_s, trace.interval_s,
                 trace.user_height_m)
    names = ("throughput_mbps", "served_urllc", "served_embb", "los_share", "verified_urllc", "mean_pf_urllc",
             "urllc_cr", "reward")
    ep.metrics = {k: [] for k in names}
    steps = trace.steps
    for i, st in enumerate(steps):
        nxt = steps[i + 1] if i + 1 < len(steps) else None
        cols = np.full(traffic.n_users, -1, np.int64)
        cols[st.users] = np.arange(len(st.users))
        for s in (sub if nxt is not None else sub[:1]):
            k = st.sample + int(s)
            sn = traffic.snapshot(k)
            pose = st.uavs if nxt is None else st.uavs + (nxt.uavs - st.uavs) * (float(s) / stride)
            row = cols[sn.index]
            known = row >= 0
            serving = np.where(known, st.serving[np.maximum(row, 0)], -1).astype(np.int64)
            los = known & st.los[np.maximum(row, 0)]
            rate = np.where(known, st.rate_bps[np.maximum(row, 0)], 0.0)
            ep.frames.append(Frame(sn.time_s, k, i, sn.index, sn.xy, sn.kind, sn.user_class, pose, serving, los,
                                   rate))
        ep.checks.append(_verification(st, trace.coverage))
        _decision_metrics(ep, st, traffic)
    return ep


def _verification(st: Any, method: str) -> Verification:
    c, rows = st.check, st.checked
    u = len(rows)
    if c.samples is None:
        z, none = np.zeros((u, 0, 2), np.float32), np.zeros((u, 0), bool)
        samples, seen, inside = z, none, none
    else:
        samples, seen, inside = c.samples.astype(np.float32), ~c.nlos, c.inside
    return Verification(st.t_s, st.users[rows].astype(np.int64), st.xy[rows], c.radius, st.serving[rows].astype(np.int64),
                        samples, seen, c.p_fail, c.q_u, method, inside, c.std_err)


def _decision_metrics(ep: Episode, st: Any, traffic: Any) -> None:
    cls = traffic.user_class[st.users]
    ur, em = cls == URLLC, cls == EMBB
    served = st.serving >= 0
    m, c = ep.metrics, st.check
    m["throughput_mbps"].append(st.metrics["throughput_mbps"])
    m["served_urllc"].append(float(served[ur].mean()) if ur.any() else 0.0)
    m["served_embb"].append(float(served[em].mean()) if em.any() else 0.0)
    m["los_share"].append(float(st.los[served].mean()) if served.any() else 0.0)
    m["verified_urllc"].append(st.metrics["q_u_rate"] / 100.0)
    m["mean_pf_urllc"].append(float(c.p_fail.mean()) if len(c) else 0.0)
    m["urllc_cr"].append(st.metrics["urllc_cr"] / 100.0)
    m["reward"].append(st.reward)
    ep.metric_times.append(st.t_s)


def run_episode(scenario: Any, steps: int, *, policy: str | Path | None = None, algo: str = "kmeans",
                method: str | None = None, seed: int = 0, frames_per_decision: int | None = None) -> Episode:
    """Play ``steps`` decision steps on the planning env (:func:`twin.planning.playback.play`: a
    trained run's policy from the folder ``policy``, else the planner ``algo``; the env's coverage
    check ``method``, default the run's own or pis) and turn its trace into an Episode."""
    from twin.planning.playback import play

    method = METHOD_ALIASES.get(method, method)
    if method is not None and method not in METHODS:
        raise TwinError(f"--method {method!r} is not a method; use pis, fa, uniform (mc) or snapshot")
    trace = play(scenario, steps, run_dir=policy, algo=algo, coverage=method, seed=seed)
    return episode_of(trace, scenario.traffic, frames_per_decision)
