"""`twin experiment ladder [--rung K] [--json]`: the learnability ladder, from reward sanity to the paper's claim.

Each rung is a pass/fail check on a figure against a threshold; learning rungs run 3 seeds and
judge the lower (or upper) 95 % Student-t bound over the seeds (:func:`twin.experiments.writeup.mean_ci`),
each seed's value being the mean over the held-out evaluation windows of its deterministic policy
(``twin evaluate``). A rung's runs are jobs of the experiment runner
(:func:`twin.experiments.runner.run_local`, ``--jobs`` processes at a time): each trains a ``twin
train`` folder ``OUT/rung<K>/runs/<job id>/train`` (``--out`` OUT, default ``runs/learn``),
evaluates it and writes ``result.json`` beside it; a rung run again skips every job whose
``result.json`` exists, so an interrupted ladder resumes where it stopped.

The rungs are the table ``RUNGS``, one :class:`Rung` (name, check) per rung number; a check takes
the :class:`Ladder` and ``quick`` and returns the rung's record (:func:`_row`):

1. reward sanity (no training): on manhattan's training windows, paired episodes (same windows,
   same seeds), utility(oracle) > utility(k-means) > utility(hover) > utility(random), each
   difference over 2 standard errors, in snapshot and in PIS coverage mode;
2. tiny, 1 UAV, fixed weights, 150 episodes: MADDPG's utility >= climb-and-hover's (lower
   bound), < 20 % saturated action components, < 20 % of UAV-steps at the city edge;
3. manhattan, MADDPG, fixed weights, 250 episodes: URLLC CR above climb-and-hover's (lower
   bound), < 0.5 blocked UAVs per step;
4. manhattan, 2000 episodes: MADDPG and MADDPG-PIS at or above k-means on URLLC CR and utility
   (lower bounds);
5. manhattan and manhattan-sparse, MADDPG-PIS with the WeightNet, 2000 episodes: above k-means on
   URLLC CR and Jain's index with the intervals apart, and above MADDPG at equal budget;
6. manhattan, MADDPG-PIS as the student (``STUDENT``), fixed weights, ``STUDENT_EPISODES``
   episodes: URLLC CR above the probe rule's (lower bound);
7. the same runs: URLLC CR at or above the predictive planner's (upper bound), with the shares of
   the oracle's figure and of the ceiling (``urllc_bound``) they reach, and the look-ahead rule's
   figure beside them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twin.atomic import write_bytes
from twin.errors import TwinError
from twin.experiments.grid import Job
from twin.experiments.runner import run_dir, run_local
from twin.experiments.writeup import mean_ci
from twin.tomlfile import dumps

SEEDS = (0, 1, 2)
EVAL_EPISODES = 10
"""Held-out windows per learning run. manhattan holds out its last 24 min, where 10 windows of
250 s start 131 s apart (about six independent episodes); the earlier 5 windows over 7.5 min
were about two, and one episode's URLLC CR has an sd of 3-5 points, so a seed's score carried
~3 points of window noise and the 3-seed bounds judged the windows more than the learners."""
TINY_1UAV = {"uavs": {"count": 1, "decision_interval_s": 5.0}, "planning": {"episode_steps": 10, "train_fraction": 0.9},
             "demand": {"duration_s": 7200.0}}
"""Rung 2's world: tiny with one UAV, 5 s decisions and 10-step episodes, over 2 h of traffic
(108 min of training windows, 12 min held out, so the 5 evaluation windows of 50 s do not
overlap). With 30 min (27 min of training, 3 min held out) the learners fitted the crowds they
had seen: above the probe rule on training windows, below climb on the held-out ones
(docs/PLANNING.md), as manhattan's learners did on 30 min of traffic."""
TINY_ACTION = "action=ball"
"""Rung 2's action map, the learner's (in its preset) and the probe rule's beside it."""
SMALL_BUDGET = "small-budget"
"""Rung 2's learner: the preset twin/planning/presets/small-budget.toml, each key with the reason its
default failed on 1 500 transitions. The defaults it shares with every learner include no
density grids and one-step TD, which were chosen here first."""


def t_bound(values: list[float], lower: bool = True) -> float:
    """The lower (or upper) 95 % Student-t bound of the mean of ``values`` (the mean for one value)."""
    mean, half = mean_ci(values)
    if not np.isfinite(half):
        return float(mean)
    return float(mean - half if lower else mean + half)


@dataclass(frozen=True)
class Run:
    """One trained-and-evaluated run of the ladder."""

    scenario: str  # a bundled name, or a TOML written under the ladder's folder
    algo: str
    seed: int
    episodes: int
    sets: tuple[str, ...] = ()
    label: str = ""
    coverage: str | None = None  # score under this coverage check (twin evaluate --coverage)


@dataclass
class Ladder:
    out: Path
    jobs: int = 2
    cache: str | None = None
    sets: tuple[str, ...] = ()
    """``--set KEY=VALUE`` planning overrides for every rung (rung 1's config, every run's job, after
    the run's own): the ladder under another reward or learner setting."""
    log: list[str] = field(default_factory=list)

    # ------------------------------------------------------------------ runs
    def job(self, rung: int, run: Run) -> Job:
        """``run`` as a job of the experiment runner: its ``--set`` items, then the ladder's."""
        from twin.planning import parse_overrides

        return Job(f"rung{rung}", run.scenario, run.algo, run.seed, run.episodes, EVAL_EPISODES, label=run.label,
                   planning=parse_overrides((*run.sets, *self.sets)), eval_coverage=run.coverage)

    def predictor(self, scenario: str) -> str:
        """Train ``scenario``'s LSTM-MDN unless its bundle has one, so that the PIS runs use the
        paper's q_pred rather than the constant-velocity fallback."""
        from twin.coverage.predictor import train_if_missing

        return str(train_if_missing(scenario, self.cache, announce=self.log.append,
                                    OMP_NUM_THREADS="1", MKL_NUM_THREADS="1"))

    def runs(self, rung: int, runs: list[Run]) -> dict[str, list[dict[str, Any]]]:
        """{label: [evaluation per seed]} for ``runs``, trained and evaluated by
        :func:`twin.experiments.runner.run_local` in ``jobs`` processes under ``OUT/rung<K>``."""
        folder = self.out / f"rung{rung}"
        jobs = [self.job(rung, r) for r in runs]
        failed = [o for o in run_local(jobs, folder, workers=self.jobs, cache=self.cache) if o.status == "failed"]
        if failed:
            o = failed[0]
            raise TwinError(f"ladder run {run_dir(folder, o.job)} failed ({o.error}); see its log-{o.attempts}.txt "
                            "there, then run the rung again (finished runs are kept)")
        out: dict[str, list[dict[str, Any]]] = {}
        for r, j in zip(runs, jobs):
            result = json.loads((run_dir(folder, j) / "result.json").read_text())
            out.setdefault(r.label or r.algo, []).append(result["metrics"])
        return out

    def scenario_file(self, base: str, name: str, overrides: dict[str, dict[str, Any]]) -> str:
        """A scenario TOML ``name`` = ``base`` with section ``overrides``, under the ladder's folder."""
        from twin.config import load_config, to_dict
        from twin.scenario import resolve

        path = self.out / "scenarios" / f"{name}.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        cfg = load_config(resolve(base))
        d = to_dict(cfg)
        d["name"] = name
        for sec, vals in overrides.items():
            d[sec].update(vals)
        d.pop("source_dir", None)
        text = dumps(d)
        if not path.is_file() or path.read_text() != text:
            write_bytes(path, text.encode())
        return str(path)


def _mean(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in rows]


def _row(rung: int, figure: float, threshold: float, ok: bool, **detail: Any) -> dict[str, Any]:
    return {"rung": rung, "name": RUNGS[rung].name, "figure": round(float(figure), 4),
            "threshold": round(float(threshold), 4), "pass": bool(ok), **detail}


# ---------------------------------------------------------------------- rung 1
def rung1(ladder: Ladder, quick: bool = False) -> dict[str, Any]:
    """Reward sanity: paired utilities of oracle > k-means > hover > random, > 2 SE each, over 12
    episodes (4 when ``quick``)."""
    import torch

    from twin.planning import parse_overrides, planning_config
    from twin.planning.baselines import ClimbPlanner, HoverPlanner, KMeansPlanner, OraclePlanner, RandomPlanner
    from twin.planning.env import UavCoverageEnv
    from twin.planning.reward import AdaptiveWeights
    from twin.planning.train import episode_rngs, play_episode
    from twin.scenario import load_scenario

    episodes = 4 if quick else 12
    torch.set_num_threads(1)
    predictor = ladder.predictor("manhattan")
    scn = load_scenario("manhattan", cache=ladder.cache)
    cfg = planning_config({**_plain(scn.config.planning), **parse_overrides(ladder.sets), "weights": "fixed"})
    order = ("oracle", "kmeans", "hover", "random")
    detail, worst = {}, math.inf
    for mode in ("snapshot", "pis"):
        env = UavCoverageEnv(scn, cfg, split="train", coverage=mode)
        weights = AdaptiveWeights(env.state_dim, cfg, torch.Generator().manual_seed(0))
        km = KMeansPlanner(env)
        def sweep(agent: Any, k: int, env: Any = env, weights: Any = weights) -> dict[str, Any]:
            env_seed, rng, _ = episode_rngs(99, k)
            return play_episode(env, agent, weights, env_seed=env_seed, explore=True, noise=0.0, rng=rng)[0]

        km.fit(sweep, 0)
        planners = {"oracle": OraclePlanner(env), "kmeans": km, "climb": ClimbPlanner(env), "hover": HoverPlanner(env),
                    "random": RandomPlanner(env)}
        util, terms = {}, {}
        for name, planner in planners.items():
            util[name], phis, cr, per_step = [], [], [], []
            for e in range(1, episodes + 1):
                env_seed, rng, _ = episode_rngs(12345, e)
                rec, phi = play_episode(env, planner, weights, env_seed=env_seed, explore=True, noise=0.0, rng=rng)
                util[name].append(rec["utility"])
                phis.append(phi.mean(0))
                cr.append(rec["urllc_cr"])
                per_step.append(rec["reward"] / rec["steps"])
            terms[name] = {"phi": [round(float(x), 4) for x in np.mean(phis, 0)],
                           "urllc_cr": round(float(np.mean(cr)), 2), "reward_per_step": round(float(np.mean(per_step)), 4)}
        gaps = {}
        for a, b in zip(order, order[1:]):
            d = np.asarray(util[a]) - np.asarray(util[b])
            z = d.mean() / max(d.std(ddof=1) / math.sqrt(len(d)), 1e-12)
            gaps[f"{a}>{b}"] = round(float(z), 2)
            worst = min(worst, float(z))
        detail[mode] = {"utility": {k: round(float(np.mean(v)), 4) for k, v in util.items()}, "z": gaps,
                        "terms": terms, "kmeans_altitude_fraction": km.altitude_fraction}
    return _row(1, worst, 2.0, worst > 2.0, unit="smallest paired difference / SE", modes=detail,
                episodes=episodes, predictor=predictor)


def _plain(cfg: Any) -> dict[str, Any]:
    from twin.planning import config_dict

    return json.loads(json.dumps(config_dict(cfg)))


# ---------------------------------------------------------------------- rungs 2-5 (``quick`` changes nothing)
def rung2(ladder: Ladder, quick: bool = False) -> dict[str, Any]:
    scn = ladder.scenario_file("tiny", "tiny-1uav", TINY_1UAV)
    fixed = ("weights=fixed",)
    from twin.planning.preset import as_sets

    res = ladder.runs(2, [Run(scn, "maddpg", s, 150, (*fixed, *as_sets(SMALL_BUDGET))) for s in SEEDS]
                      + [Run(scn, "climb", 0, 1, fixed), Run(scn, "probe", 0, 1, (*fixed, TINY_ACTION))])
    lo = t_bound(_mean(res["maddpg"], "utility"))
    climb = res["climb"][0]["utility"]
    sat = max(_mean(res["maddpg"], "saturated"))
    edge = max(_mean(res["maddpg"], "edge"))
    ok = lo >= climb and sat < 0.2 and edge < 0.2
    return _row(2, lo, climb, ok, unit="utility, lower 95% bound (threshold: climb-and-hover)",
                saturated_max=round(sat, 4), edge_max=round(edge, 4),
                maddpg_utility=[round(x, 4) for x in _mean(res["maddpg"], "utility")],
                probe_utility=round(res["probe"][0]["utility"], 4))


def rung3(ladder: Ladder, quick: bool = False) -> dict[str, Any]:
    fixed = ("weights=fixed",)
    res = ladder.runs(3, [Run("manhattan", "maddpg", s, 250, fixed) for s in SEEDS]
                      + [Run("manhattan", "climb", 0, 1, fixed)])
    lo = t_bound(_mean(res["maddpg"], "urllc_cr"))
    climb = res["climb"][0]["urllc_cr"]
    blocked = max(_mean(res["maddpg"], "blocked"))
    return _row(3, lo, climb, lo > climb and blocked < 0.5, unit="URLLC CR %, lower 95% bound (threshold: climb)",
                blocked_max=round(blocked, 4), maddpg_urllc_cr=[round(x, 3) for x in _mean(res["maddpg"], "urllc_cr")])


def rung4(ladder: Ladder, quick: bool = False) -> dict[str, Any]:
    fixed = ("weights=fixed",)
    predictor = ladder.predictor("manhattan")
    res = ladder.runs(4, [Run("manhattan", a, s, 2000, fixed) for a in ("maddpg", "maddpg-pis") for s in SEEDS]
                      + [Run("manhattan", "kmeans", 0, 1, fixed),
                         Run("manhattan", "kmeans", 0, 1, fixed, label="kmeans-pis", coverage="pis"),
                         Run("manhattan", "probe", 0, 1, fixed)])
    # each learner against k-means scored by the learner's own reward (Phi_cov from its coverage
    # check): MADDPG-PIS's utility counts only the users that Algorithm 1 verifies
    kms = {"maddpg": res["kmeans"][0], "maddpg-pis": res["kmeans-pis"][0]}
    figures, ok, worst = {}, True, math.inf
    for a in ("maddpg", "maddpg-pis"):
        for key in ("urllc_cr", "utility"):
            lo = t_bound(_mean(res[a], key))
            figures[f"{a}.{key}"] = {"lower": round(lo, 4), "kmeans": round(kms[a][key], 4),
                                     "seeds": [round(x, 4) for x in _mean(res[a], key)]}
            ok = ok and lo >= kms[a][key]
        worst = min(worst, figures[f"{a}.urllc_cr"]["lower"] - kms[a]["urllc_cr"])
    return _row(4, worst, 0.0, ok, unit="lower 95% bound minus k-means, URLLC CR points (worst learner)",
                learners=figures, kmeans={k: round(kms["maddpg"][k], 4) for k in ("urllc_cr", "utility", "jain")},
                probe={k: round(res["probe"][0][k], 4) for k in ("urllc_cr", "utility", "jain")},
                kmeans_pis_utility=round(kms["maddpg-pis"]["utility"], 4), predictor=predictor)


def rung5(ladder: Ladder, quick: bool = False) -> dict[str, Any]:
    detail, ok, worst = {}, True, math.inf
    for scn in ("manhattan", "manhattan-sparse"):
        ladder.predictor(scn)
        res = ladder.runs(5, [Run(scn, "maddpg-pis", s, 2000, (), label=f"{scn}-pis") for s in SEEDS]
                          + [Run(scn, "maddpg", s, 2000, (), label=f"{scn}-maddpg") for s in SEEDS]
                          + [Run(scn, "kmeans", 0, 1, ("weights=fixed",), label=f"{scn}-kmeans")])
        km = res[f"{scn}-kmeans"][0]
        pis, mad = res[f"{scn}-pis"], res[f"{scn}-maddpg"]
        d = {}
        for key in ("urllc_cr", "jain"):
            lo = t_bound(_mean(pis, key))
            d[key] = {"pis_lower": round(lo, 4), "kmeans": round(km[key], 4),
                      "maddpg_upper": round(t_bound(_mean(mad, key), lower=False), 4)}
            ok = ok and lo > km[key]
            worst = min(worst, lo - km[key])
        d["pis_above_maddpg_urllc_cr"] = d["urllc_cr"]["pis_lower"] > d["urllc_cr"]["maddpg_upper"]
        detail[scn] = d
    return _row(5, worst, 0.0, ok, unit="MADDPG-PIS lower bound minus k-means (worst of URLLC CR, Jain)",
                scenarios=detail)


STUDENT = "student"
"""Rungs 6 and 7's learner: the preset (twin/planning/presets/student.toml): the look-ahead sensor
in the observation, the scoring actor, DAgger from the look-ahead rule for 200 episodes
(imitation alone), then TD3+BC fine-tuning."""
STUDENT_EPISODES = 500
"""200 DAgger episodes and 300 of fine-tuning (12 500 env steps of them)."""


def _student(ladder: Ladder) -> dict[str, list[dict[str, Any]]]:
    """Rungs 6 and 7's runs (trained once, under ``OUT/rung6``): the student on seeds 0-2, and the
    rules and planners it is judged against, each on the same held-out windows."""
    from twin.planning.preset import as_sets

    fixed = ("weights=fixed",)
    ladder.predictor("manhattan")
    student = (*fixed, *as_sets(STUDENT))
    return ladder.runs(6, [Run("manhattan", "maddpg-pis", s, STUDENT_EPISODES, student, label="student")
                           for s in SEEDS]
                       + [Run("manhattan", a, 0, 1, fixed) for a in ("probe", "ahead", "predictive", "oracle")])


def rung6(ladder: Ladder, quick: bool = False) -> dict[str, Any]:
    res = _student(ladder)
    lo = t_bound(_mean(res["student"], "urllc_cr"))
    probe = res["probe"][0]["urllc_cr"]
    return _row(6, lo, probe, lo > probe, unit="URLLC CR %, lower 95% bound (threshold: the probe rule)",
                student_urllc_cr=[round(x, 3) for x in _mean(res["student"], "urllc_cr")],
                ahead_rule=round(res["ahead"][0]["urllc_cr"], 3))


def rung7(ladder: Ladder, quick: bool = False) -> dict[str, Any]:
    res = _student(ladder)
    cr = _mean(res["student"], "urllc_cr")
    hi = t_bound(cr, lower=False)
    pred, oracle = res["predictive"][0]["urllc_cr"], res["oracle"][0]["urllc_cr"]
    mean = float(np.mean(cr))
    bound = float(np.mean(_mean(res["student"], "urllc_bound")))
    return _row(7, hi, pred, hi >= pred, unit="URLLC CR %, upper 95% bound (threshold: the predictive planner)",
                student_mean=round(mean, 3), share_of_oracle=round(mean / oracle, 4),
                share_of_ceiling=round(mean / bound, 4), oracle=round(oracle, 3),
                ahead_rule=round(res["ahead"][0]["urllc_cr"], 3),
                continuous=[round(x, 3) for x in _mean(res["student"], "urllc_cr_continuous")],
                predictive_continuous=round(res["predictive"][0]["urllc_cr_continuous"], 3))


@dataclass(frozen=True)
class Rung:
    """One rung of the ladder: its name and its check, ``check(ladder, quick) -> record``."""

    name: str
    check: Callable[[Ladder, bool], dict[str, Any]]


RUNGS = {  # one entry per rung, in the order they run
    1: Rung("reward sanity", rung1),
    2: Rung("tiny, 1 UAV, 150 episodes", rung2),
    3: Rung("manhattan MADDPG, 250 episodes", rung3),
    4: Rung("manhattan, 2000 episodes", rung4),
    5: Rung("WeightNet MADDPG-PIS vs k-means and MADDPG", rung5),
    6: Rung("manhattan, the student above the probe rule", rung6),
    7: Rung("manhattan, the student at the predictive planner", rung7),
}


def run(*, rung: int | None = None, out: str | None = None, jobs: int = 2, cache: str | None = None,
        quick: bool = False, sets: tuple[str, ...] = ()) -> dict[str, Any]:
    """The ladder's rungs (all, or ``rung``) as ``{"rungs": [{"rung", "name", "figure", "threshold",
    "pass", ...}, ...]}``; ``sets`` are planning overrides (``KEY=VALUE``) for every rung."""
    from twin.planning import parse_overrides, planning_config

    if rung is not None and rung not in RUNGS:
        raise TwinError(f"unknown rung {rung}; choose one of {', '.join(map(str, RUNGS))}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise TwinError(f"--jobs {jobs!r} must be a positive integer; give at least 1")
    sets = tuple(sets)
    planning_config(parse_overrides(sets), origin="--set")  # a bad item, key or value: one line, now
    ladder = Ladder(Path(out or "runs/learn"), jobs=jobs, cache=cache, sets=sets)
    rows = [RUNGS[k].check(ladder, quick) for k in ([rung] if rung is not None else sorted(RUNGS))]
    summary = {f"rung{r['rung']}": f"{'pass' if r['pass'] else 'FAIL'}: {r['figure']} vs {r['threshold']}"
               for r in rows}
    return {**summary, "rungs": rows, "out": str(ladder.out)}
