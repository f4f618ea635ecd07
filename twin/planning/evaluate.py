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
- ``urllc_cr_continuous``: the paper's "covered": a URLLC user-interval counts only if the user is
  covered at the decision instant and, at every stored sample of its true path until the next
  decision, is within radio range of the serving UAV's waypoint, in LoS and at a mean-channel
  SNR of at least ``snr_min_db`` [%] (at most ``urllc_cr``; equal when users stand still);
- ``urllc_bound`` / ``urllc_coverable``: the ceiling of each step, along the planner's own
  flight (:class:`CeilingCounter`): the most URLLC users any placement of the UAVs on their
  reachable candidate poses covers (the integer program of
  :func:`twin.planning.placement.best_cover`), and the URLLC users some reachable pose of some
  UAV covers, both as % of URLLC user-steps; ``share_of_bound`` = urllc_cr / urllc_bound;
- ``utility``: the discounted reference utility sum_t gamma^t w_ref . Phi_t (what the reward
  ranks policies by, whatever weights the WeightNet chose); ``reward``: the undiscounted return;
- ``phi``: each reward term's mean per step, ``{"thr", "cov", "bal", "energy", "coll"}`` (the
  per-term view of ``utility``: which term a planner gains or loses on);
- ``rule_share``, for a scoring actor only (``planning.maddpg.actor = "scores"``): the share of
  UAV-decisions on which it flies its sensor's rule's candidate, the first of its shortlist [%]:
  a student's agreement with the look-ahead (or probe) rule on held-out states;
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
from twin.planning.algos import make_agent, make_env
from twin.planning.env import UavCoverageEnv, segments_clear
from twin.planning.reward import AdaptiveWeights
from twin.planning.rollout import episode as play_episode
from twin.planning.rundir import RunDir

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
        self.cont_ok = 0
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
        # the stored samples (every substeps-th point of the dense path): LoS, range and SNR
        reach = env.channel.los_range_m(env.config.snr_min_db)
        stored = np.arange(0, S, self.substeps)
        d2 = ((pts.reshape(S, k, 3) - uav.reshape(S, k, 3)) ** 2).sum(-1)[stored]
        far = np.isfinite(d2) & (d2 > reach**2)
        self.cont_ok += int((~(blocked.reshape(S, k)[stored] | far).any(0)).sum())


class CeilingCounter:
    """The ceiling of every decision step along the planner's own flight (``on_step`` hook).

    For each UAV, its candidate poses are the reachable grid of
    :class:`twin.planning.placement.CandidateGrid` from where it stood before the step, plus the
    pose it actually flew to; a URLLC user at the new instant (its true position) counts as
    covered by a pose within radio range with LoS. ``bound`` sums the integer program's optimum
    over one-pose-per-UAV placements (:func:`twin.planning.placement.best_cover`) and
    ``coverable`` the users some pose of some UAV covers. The env's "covered" implies "served by
    a UAV within range, with LoS", and the placement flown is one of the candidates, so no
    planner covers more users on any step than ``bound``, the learners (which fly off the grid)
    included; ``violations`` counts the steps where one did (a bug if ever > 0)."""

    def __init__(self, env: UavCoverageEnv) -> None:
        from twin.planning.placement import CandidateGrid

        self.grid = CandidateGrid(env.world)
        self.bound = 0.0
        self.coverable = 0
        self.covered = 0
        self.user_steps = 0
        self.inexact = 0
        self.violations = 0

    def __call__(self, env: UavCoverageEnv) -> None:
        from twin.planning.placement import best_cover, cover

        svc, w = env.service, env.world
        u = svc.users
        pts = u.xyz[u.urllc]
        covered = int((svc.covered & u.urllc).sum())
        self.user_steps += len(pts)
        self.covered += covered
        if len(pts) == 0:
            return
        before = env._before[0] if env._before is not None else w.pos
        rng_m = float(env.channel.radio.range_m)
        covers = [cover(w.los, pts, np.vstack([self.grid.poses(before[i]), w.pos[i][None, :]]), rng_m)
                  for i in range(w.n_uavs)]
        c = best_cover(covers)
        self.bound += c.bound
        self.coverable += c.coverable
        self.inexact += int(not c.exact)
        self.violations += int(covered > c.bound + 1e-9)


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


def evaluate_policy(env: UavCoverageEnv, agent: Any, weights: AdaptiveWeights, episodes: int, *,
                    bound: bool = True) -> dict[str, Any]:
    """The metrics (module doc) of ``agent`` playing deterministically on ``episodes`` windows spread
    evenly over ``env``'s split, the channel seeds of :data:`EVAL_SEED`; ``bound`` adds the ceiling."""
    gap = GapCounter(env.config.dense_substeps)
    ceiling = CeilingCounter(env) if bound else None
    scoring = agent.actors[0] if getattr(agent, "scoring", False) else None
    rule = [0, 0]  # a scoring actor's decisions on its rule's candidate, all its decisions

    def hook(e: UavCoverageEnv) -> None:
        gap(e)
        if ceiling is not None:
            ceiling(e)
        if scoring is not None and scoring.last_places is not None:  # the decision just flown
            rule[0] += int((scoring.last_places == 0).sum())
            rule[1] += scoring.last_places.size

    records, phis, cont = [], [], []
    for k, start in enumerate(env.world.eval_starts(episodes)):
        ss = np.random.SeedSequence(EVAL_SEED, spawn_key=(k,))
        before = (gap.cont_ok, gap.user_steps)
        rec, phi = play_episode(env, agent, weights, env_seed=int(ss.generate_state(1)[0]), explore=False, noise=0.0,
                                rng=np.random.default_rng(ss), start=int(start), on_step=hook)
        cont.append(100.0 * (gap.cont_ok - before[0]) / max(gap.user_steps - before[1], 1))
        records.append(rec)
        phis.append(phi)
    out: dict[str, Any] = {k: float(np.mean([r[k] for r in records])) for k in KEYS if k != "coverage_gap"}
    n = max(gap.user_steps, 1)
    out["coverage_gap"] = 100.0 * gap.missed / n
    out["dense_urllc_cr"] = 100.0 * gap.dense_ok / n
    out["urllc_cr_continuous"] = 100.0 * gap.cont_ok / n
    if ceiling is not None:
        m = max(ceiling.user_steps, 1)
        out["urllc_bound"] = 100.0 * ceiling.bound / m
        out["urllc_coverable"] = 100.0 * ceiling.coverable / m
        out["share_of_bound"] = ceiling.covered / max(ceiling.bound, 1e-12)
        out["bound_violations"] = ceiling.violations
        out["bound_inexact_steps"] = ceiling.inexact
    for k in ("reward", "utility", "blocked", "detoured", "saturated", "edge", "q_u_rate"):
        out[k] = float(np.mean([r[k] for r in records]))
    if rule[1]:
        out["rule_share"] = 100.0 * rule[0] / rule[1]
    out["phi"] = dict(zip(TERMS, (float(x) for x in np.concatenate(phis).mean(0))))
    out["per_episode"] = {k: [round(float(r[k]), 6) for r in records] for k in (*KEYS[:-1], "utility")}
    out["per_episode"]["urllc_cr_continuous"] = [round(c, 6) for c in cont]
    out.update({"coverage": env.coverage.method, "episodes": len(records), "episode_steps": env.config.episode_steps,
                "windows": [int(s) for s in env.world.eval_starts(episodes)], "dense_rays": gap.rays})
    return out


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
    out = evaluate_policy(env, agent, weights, episodes)
    out.update({"algo": run["algo"], "split": split, "checkpoint": ckpt.name})
    path = Path(run_dir) / evaluation_file(coverage, split)
    write_bytes(path, json.dumps(out, indent=2).encode())
    return out
