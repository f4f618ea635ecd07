"""`twin bench plan [NAME] [--json] [--runs DIR...]`: every planner on held-out traffic, beside the ceiling.

Each planner plays the same ``EPISODES`` held-out windows as ``twin evaluate`` (the channel seeds
of :data:`twin.planning.evaluate.EVAL_SEED`, fixed reward weights), and a row reports:

- ``urllc_cr``: URLLC users covered at the decision instants [%] (the Performance Comparison's);
- ``urllc_cr_continuous``: covered at every stored sample until the next decision [%];
- ``bound``: the ceiling along the planner's own flight (the integer program over the UAVs'
  reachable candidate poses, :class:`twin.planning.evaluate.CeilingCounter`) [% of URLLC
  user-steps], ``coverable`` the users some reachable pose covers, and ``share_of_bound``;
  ``bound_violations`` must be 0;
- ``latency_ms_per_decision``: the median time of one ``act`` call (all UAVs, the LSTM-MDN's
  lookup included), and ``latency_per_ray_call``: the same over one raw 100-ray Embree call
  timed in the same run (``ray_call_us``): state speeds as that ratio, beside ``load_average``
  (torch runs on one thread meanwhile: two threads on a loaded 2-core machine made a 0.14 ms
  actor pass take 4.6 ms); ``sensor_ms_per_decision``, where the row's env reads the look-ahead
  sensor (``observe_ahead``, or the ``ahead`` rule), the median time of one reading: a policy that
  acts on it pays both figures per decision (the rule's ``act`` includes its reading);
- ``vs_probe``: the row's URLLC CR minus the probe rule's on the same windows, [mean, 95 %
  Student-t half-width] (apart from zero when |mean| > half-width).

The planners: hover, k-means (its altitude swept on training windows first, as ``twin train``
does), the probe rule, the look-ahead rule, the predictive planner and its two score ablations, the greedy LoS
oracle, and any trained run given with ``--runs`` (its latest checkpoint, as ``twin evaluate``).
``--interval S`` replans every S seconds instead of the scenario's Delta t (a whole number of the
store's steps; an episode keeps its length in seconds, so the same traffic is scored). The
LSTM-MDN predicts over the Delta t it was trained for, so at another interval q_pred is constant
velocity (with ``twin verify``'s one-line notice).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from twin.errors import TwinError
from twin.experiments.writeup import mean_ci
from twin.scenario import with_interval

DEFAULT_SCENARIO = "manhattan"
PLANNERS = ("hover", "kmeans", "probe", "ahead", "predictive", "predictive-snapshot", "predictive-uniform", "oracle")
EPISODES = 10
PAIRED_WITH = "probe"
"""Each row's URLLC CR minus this planner's, window by window: ``vs_probe`` = [mean, 95 % half-width]."""


def ray_call_us(scenario: Any) -> float:
    """Median time of one raw 100-ray Embree segment call on the scenario's city [us]."""
    from twin.bench.los import make_segments
    from twin.bench.timing import per_call_s

    pts, uavs, _ = make_segments(scenario, 100)
    pts, uavs = np.ascontiguousarray(pts[:100]), np.ascontiguousarray(uavs[:100])
    los = scenario.los
    return 1e6 * per_call_s(lambda: los.visible_segments_unchecked(pts, uavs), repeats=5, min_time_s=0.1)


class _Timed:
    """``inner`` with the calls of its method ``method`` timed (everything else passes through):
    a planner's ``act``, the look-ahead sensor's ``read``."""

    def __init__(self, inner: Any, method: str = "act") -> None:
        self.inner, self.method = inner, method
        self.seconds: list[float] = []

    def _timed(self, *a: Any, **k: Any) -> Any:
        t = time.perf_counter()
        out = getattr(self.inner, self.method)(*a, **k)
        self.seconds.append(time.perf_counter() - t)
        return out

    def __getattr__(self, name: str) -> Any:
        return self._timed if name == self.method else getattr(self.inner, name)


def _median_ms(seconds: list[float]) -> float:
    """The median of ``seconds`` without the first call (which compiles), in ms."""
    return round(1000.0 * float(np.median(seconds[1:] or seconds)), 3)


def _fit_kmeans(env: Any, agent: Any, weights: Any, seed: int, scenario: Any, config: Any) -> None:
    """k-means' altitude sweep on the training windows, as ``twin train`` runs it."""
    from twin.planning.train import fit_planner, make_env

    train_env = make_env(scenario, "kmeans", config, split="train")
    agent.env = train_env
    fit_planner(agent, train_env, weights, seed)
    agent.env = env


def _row(name: str, env: Any, agent: Any, weights: Any, episodes: int, bound: bool) -> dict[str, Any]:
    from twin.planning.evaluate import evaluate_policy

    timed = _Timed(agent)
    sensor = None
    if env._ahead is not None or name == "ahead":  # the look-ahead sensor the policy (or the rule) reads
        from twin.planning.observations import AheadSensor

        env._ahead = sensor = _Timed(env._ahead or AheadSensor(env), "read")
    t = time.perf_counter()
    m = evaluate_policy(env, timed, weights, episodes, bound=bound)
    row = {"planner": name, "urllc_cr": round(m["urllc_cr"], 2),
           "urllc_cr_continuous": round(m["urllc_cr_continuous"], 2),
           "coverage_gap": round(m["coverage_gap"], 2), "embb_cr": round(m["embb_cr"], 2),
           "utility": round(m["utility"], 3), "throughput_mbps": round(m["throughput_mbps"], 1),
           "per_episode_urllc_cr": [round(x, 2) for x in m["per_episode"]["urllc_cr"]],
           "per_episode_urllc_cr_continuous": [round(x, 2) for x in m["per_episode"]["urllc_cr_continuous"]]}
    if bound:
        row.update({"bound": round(m["urllc_bound"], 2), "coverable": round(m["urllc_coverable"], 2),
                    "share_of_bound": round(m["share_of_bound"], 4), "bound_violations": m["bound_violations"],
                    "bound_inexact_steps": m["bound_inexact_steps"]})
    row["latency_ms_per_decision"] = _median_ms(timed.seconds)
    if sensor is not None and sensor.seconds:
        row["sensor_ms_per_decision"] = _median_ms(sensor.seconds)
    row["wall_s"] = round(time.perf_counter() - t, 1)
    return row


def run(scenario: Any, *, quick: bool = False, seed: int = 0, cache: Any = None, planners: tuple[str, ...] | None = None,
        runs: tuple[str, ...] = (), interval_s: float | None = None, episodes: int | None = None,
        bound: bool = True) -> dict[str, Any]:
    """The rows of the module doc (``quick``: 2 windows instead of 10)."""
    episodes = episodes or (2 if quick else EPISODES)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a policy's forward pass on one core: the deployed latency, no thread contention
    try:
        return _run(scenario, seed, planners, runs, interval_s, episodes, bound)
    finally:
        torch.set_num_threads(threads)


def _run(scenario: Any, seed: int, planners: tuple[str, ...] | None, runs: tuple[str, ...], interval_s: float | None,
         episodes: int, bound: bool) -> dict[str, Any]:
    from twin.planning import replace_config
    from twin.planning.evaluate import load_policy
    from twin.planning.reward import AdaptiveWeights
    from twin.planning.train import check_algo, make_agent, make_env

    names = tuple(planners) if planners else PLANNERS
    for n in names:
        check_algo(n)
    scn = with_interval(scenario, interval_s)
    config = replace_config(scn.config.planning, weights="fixed")
    ray_us = ray_call_us(scn)
    rows = []
    for name in names:
        env = make_env(scn, name, config, split="eval")
        agent = make_agent(name, env, config, seed)
        weights = AdaptiveWeights(env.state_dim, config, torch.Generator().manual_seed(0))
        if name == "kmeans":
            _fit_kmeans(env, agent, weights, seed, scn, config)
        rows.append(_row(name, env, agent, weights, episodes, bound))
    for run_dir in runs:
        if interval_s is not None:
            raise TwinError("--runs with --interval: a trained policy acts at the interval it was trained at; "
                            "evaluate runs without --interval")
        run, env, agent, weights, _ = load_policy(run_dir, scenario)
        rows.append(_row(f"{run['algo']} ({Path(run_dir).name})", env, agent, weights, episodes, bound))
    ref = next((r for r in rows if r["planner"] == PAIRED_WITH), None)
    for r in rows:
        r["latency_per_ray_call"] = round(1000.0 * r["latency_ms_per_decision"] / ray_us, 1)
        if ref is not None and r is not ref:
            d = np.subtract(r["per_episode_urllc_cr"], ref["per_episode_urllc_cr"])
            mean, half = mean_ci(list(d))
            r[f"vs_{PAIRED_WITH}"] = [round(mean, 2), round(half, 2)]
    return {"scenario": scenario.config.name, "interval_s": float(scn.config.uavs.decision_interval_s),
            "episodes": episodes, "ray_call_us": round(ray_us, 2), "load_average": round(os.getloadavg()[0], 2),
            "rows": rows}


def interval_figure(results: list[dict[str, Any]], path: str | Path) -> Path:
    """One PNG from several ``run`` results (each city at several ``--interval``): per city, the
    coverage gap (URLLC CR at the instants minus the continuous one) and the continuous URLLC CR
    of every planner against Delta t."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    cities = sorted({r["scenario"] for r in results})
    fig, axes = plt.subplots(2, len(cities), figsize=(5.2 * len(cities), 7.0), squeeze=False)
    for j, city in enumerate(cities):
        runs = sorted((r for r in results if r["scenario"] == city), key=lambda r: r["interval_s"])
        names = [row["planner"] for row in runs[0]["rows"]]
        for name in names:
            pts = [(r["interval_s"], row) for r in runs for row in r["rows"] if row["planner"] == name]
            dts = [p[0] for p in pts]
            axes[0, j].plot(dts, [p[1]["urllc_cr"] - p[1]["urllc_cr_continuous"] for p in pts], "o-", label=name)
            axes[1, j].plot(dts, [p[1]["urllc_cr_continuous"] for p in pts], "o-", label=name)
        axes[0, j].set_title(f"{city}: coverage gap (instant - continuous)")
        axes[1, j].set_title(f"{city}: continuous URLLC CR")
        for ax, unit in ((axes[0, j], "points"), (axes[1, j], "%")):
            ax.set_xscale("log")
            ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
            ax.set_xticks([5, 10, 30, 60], ["5", "10", "30", "60"])
            ax.set_xlabel("decision interval Delta t [s]")
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
    axes[1, 0].legend(fontsize=8)
    fig.suptitle("Held-out windows (10 per point): URLLC users covered at the decision instant vs at every "
                 "stored sample until the next", fontsize=10)
    fig.tight_layout()
    from twin.atomic import write_atomic

    try:
        return write_atomic(Path(path), lambda f: fig.savefig(f, dpi=110, format="png"))
    finally:
        plt.close(fig)


if __name__ == "__main__":  # python -m twin.bench.plan FIGURE.png RESULT.json ...
    import json
    import sys

    print(interval_figure([json.loads(Path(p).read_text()) for p in sys.argv[2:]], sys.argv[1]))
