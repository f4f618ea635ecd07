"""Evaluate a trained run on held-out traffic: the Performance Comparison metrics and the coverage gap.

The deterministic policy (no noise, the WeightNet's mean weights) plays K episodes whose windows
are spread evenly over the evaluation part of the traffic (never used in training; ``split =
"train"`` spreads them over the training part instead, to compare the two); episode k
uses the channel seed ``SeedSequence(EVAL_SEED, spawn_key=(k,))`` for every run, so all
planners face the same traffic and the same fading draws.

Metrics (means over episodes; per-step values averaged over the episode's steps):

- ``throughput_mbps``: sum of the served users' load-shared rates at a decision instant [Mbps];
- ``urllc_cr`` / ``embb_cr``: share of user-steps covered (served, LoS to the serving UAV, SNR at
  least ``snr_min_db``) at the decision instant [%];
- ``energy_kj``: propulsion energy of the fleet over an episode (Zeng et al. 2019) [kJ];
- ``jain``: Jain's index over all served-class users' rates (unserved users count as 0);
- ``coverage_gap``: share of URLLC user-steps that the snapshot check calls covered (LoS at
  the decision instant) but whose true SUMO path has an NLoS moment before the next decision,
  checked densely: every trajectory sample plus ``dense_substeps`` interpolated points per
  sample gap, each a LoS ray to the serving UAV's waypoint [%]. ``dense_urllc_cr`` is the share
  covered at the instant *and* in LoS all through the interval [%];
- ``utility``: the discounted reference utility sum_t gamma^t w_ref . Phi_t (what the reward
  ranks policies by, whatever weights the WeightNet chose); ``reward``: the undiscounted return;
- ``phi``: each reward term's mean per step, ``{"thr", "cov", "bal", "energy", "coll"}`` (the
  per-term view of ``utility``: which term a planner gains or loses on);
- diagnostics: ``blocked`` / ``detoured`` UAVs per step, ``saturated`` share of action components
  at |a| >= 0.99, ``edge`` share of UAV-steps at the city's edge.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from twin.atomic import write_bytes
from twin.errors import TwinError
from twin.planning import TERMS, planning_config, replace_config
from twin.planning.env import UavCoverageEnv, segments_clear
from twin.planning.reward import AdaptiveWeights
from twin.planning.train import RunDir, make_agent, make_env, play_episode

EVAL_SEED = 20250101
KEYS = ("throughput_mbps", "urllc_cr", "embb_cr", "energy_kj", "jain", "coverage_gap")


class GapCounter:
    """Counts, per decision step, URLLC users whose dense true path loses LoS (``on_step`` hook)."""

    def __init__(self, substeps: int) -> None:
        self.substeps = substeps
        self.user_steps = 0
        self.snapshot_ok = 0
        self.missed = 0
        self.dense_ok = 0
        self.rays = 0

    def __call__(self, env: UavCoverageEnv) -> None:
        svc, w = env.service, env.world
        urllc = svc.users.urllc
        self.user_steps += int(urllc.sum())
        sel = np.flatnonzero(urllc & svc.covered)
        self.snapshot_ok += len(sel)
        if len(sel) == 0:
            return
        path = w.path(svc.users.index[sel], self.substeps)  # (S, k, 2)
        S, k = path.shape[:2]
        uav = np.broadcast_to(w.pos[svc.uav[sel]], (S, k, 3)).reshape(-1, 3)
        pts = np.empty((S * k, 3))
        pts[:, :2] = path.reshape(-1, 2)
        pts[:, 2] = w.user_height
        valid = np.isfinite(pts[:, 0])
        blocked = np.zeros(S * k, dtype=bool)
        blocked[valid] = ~segments_clear(w.los, pts[valid], np.ascontiguousarray(uav[valid]))
        self.rays += int(valid.sum())
        lost = blocked.reshape(S, k).any(0)
        self.missed += int(lost.sum())
        self.dense_ok += int((~lost).sum())


def load_policy(run_dir: str | Path, scenario: Any, split: str = "eval", coverage: str | None = None
                ) -> tuple[dict, UavCoverageEnv, Any, AdaptiveWeights, Path]:
    """(run.json, env, agent, weights, checkpoint path) of the latest checkpoint of a run; the env
    checks coverage as the run's algorithm does, or by ``coverage`` (pis | fa | snapshot)."""
    rd = RunDir(run_dir)
    run = rd.read_run()
    scfg = scenario.config
    if run.get("scenario") != scfg.name or run.get("scenario_hash") != scfg.build_hash():
        raise TwinError(f"{rd.root} was trained on scenario {run.get('scenario')!r} ({run.get('scenario_hash')}), "
                        f"not {scfg.name!r} ({scfg.build_hash()}); evaluate it on that scenario")
    algo = run["algo"]
    config = planning_config(run["config"], origin=f"{rd.run_json}: config")
    bo = rd.root / "bo.json"
    if algo == "maddpg-bo" and bo.is_file():
        try:
            best = json.loads(bo.read_text())["best"]
            if not isinstance(best, dict):
                raise TypeError("best is not a table")
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            raise TwinError(f"{bo}: damaged MADDPG-BO result; delete it and resume the run to search again") from None
        config = replace_config(config, **best)
    latest = rd.latest()
    if latest is None:
        raise TwinError(f"{rd.root}: the run has no checkpoint yet; train it first (twin train ... --resume)")
    payload = rd.load_checkpoint(latest[1])
    env = make_env(scenario, algo, config, split=split) if coverage is None else \
        UavCoverageEnv(scenario, config, split=split, coverage=coverage)
    agent = make_agent(algo, env, config, int(run.get("seed", 0)))
    weights = AdaptiveWeights(env.state_dim, config if algo != "kmeans" else replace_config(config, weights="fixed"),
                              torch.Generator().manual_seed(0))
    try:
        agent.load_state_dict(payload["agent"])
        weights.load_state_dict(payload["weights"])
    except (KeyError, RuntimeError, ValueError, TypeError) as e:
        raise TwinError(f"{latest[1]}: checkpoint does not fit run {rd.root} ({str(e).splitlines()[0][:120]}); "
                        "delete it to fall back to the previous one") from None
    return run, env, agent, weights, latest[1]


COVERAGES = ("pis", "fa", "snapshot")
EVAL_SPLITS = ("eval", "train")
"""Where evaluation windows lie: the held-out traffic (the default), or the run's own training
traffic (how far the held-out figures fall from what the policy does on traffic it has seen)."""


def evaluation_file(coverage: str | None = None, split: str = "eval") -> str:
    """The file an evaluation writes into the run folder: ``evaluation.json`` with the run's own
    coverage check on held-out windows, ``evaluation-<coverage>.json`` with another check,
    ``evaluation[-<coverage>]-train.json`` on training windows."""
    return "evaluation" + ("" if coverage is None else f"-{coverage}") + ("" if split == "eval" else f"-{split}") \
        + ".json"


def evaluate(run_dir: str | Path, scenario: Any, *, episodes: int = 10, coverage: str | None = None,
             split: str = "eval") -> dict[str, Any]:
    """The metrics (module doc) of a run's latest checkpoint over ``episodes`` windows spread
    evenly over ``split`` (held-out traffic by default; ``"train"``: the run's training traffic).

    ``coverage`` scores the same policy under another coverage check (Phi_cov from pis, fa or the
    snapshot LoS), so that planners trained on different checks are compared by one reward; the
    result goes to :func:`evaluation_file` of both."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes <= 0:
        raise TwinError(f"--episodes {episodes!r} must be a positive integer; evaluate at least 1 episode")
    if coverage is not None and coverage not in COVERAGES:
        raise TwinError(f"--coverage {coverage!r} is not a coverage check; use one of {', '.join(COVERAGES)}")
    if split not in EVAL_SPLITS:
        raise TwinError(f"--split {split!r} is not an evaluation split; use one of {', '.join(EVAL_SPLITS)}")
    run, env, agent, weights, ckpt = load_policy(run_dir, scenario, split=split, coverage=coverage)
    gap = GapCounter(env.config.dense_substeps)
    records, phis = [], []
    for k, start in enumerate(env.world.eval_starts(episodes)):
        ss = np.random.SeedSequence(EVAL_SEED, spawn_key=(k,))
        rec, phi = play_episode(env, agent, weights, env_seed=int(ss.generate_state(1)[0]), explore=False, noise=0.0,
                                rng=np.random.default_rng(ss), start=int(start), on_step=gap)
        records.append(rec)
        phis.append(phi)
    out: dict[str, Any] = {k: float(np.mean([r[k] for r in records])) for k in KEYS if k != "coverage_gap"}
    n = max(gap.user_steps, 1)
    out["coverage_gap"] = 100.0 * gap.missed / n
    out["dense_urllc_cr"] = 100.0 * gap.dense_ok / n
    for k in ("reward", "utility", "blocked", "detoured", "saturated", "edge", "q_u_rate"):
        out[k] = float(np.mean([r[k] for r in records]))
    out["phi"] = dict(zip(TERMS, (float(x) for x in np.concatenate(phis).mean(0))))
    out["per_episode"] = {k: [round(float(r[k]), 6) for r in records] for k in (*KEYS[:-1], "utility")}
    out.update({"algo": run["algo"], "coverage": env.coverage.method, "split": split, "episodes": len(records),
                "checkpoint": ckpt.name,
                "episode_steps": env.config.episode_steps, "windows": [int(s) for s in env.world.eval_starts(episodes)],
                "dense_rays": gap.rays})
    path = Path(run_dir) / evaluation_file(coverage, split)
    write_bytes(path, json.dumps(out, indent=2).encode())
    return out
