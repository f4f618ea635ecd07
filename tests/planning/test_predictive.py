"""The predictive planner, placement on candidate poses, the ceiling and continuous coverage."""

from __future__ import annotations

import itertools
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import tiny_config
from twin.planning import planning_config
from twin.planning.evaluate import evaluate_policy
from twin.planning.placement import Cover, best_cover, exact, greedy, improve
from twin.planning.reward import AdaptiveWeights
from twin.planning.train import make_agent, make_env
from twin.scenario import Scenario
from twin.traffic.store import TrajectoryStore

UAVS = {"count": 2, "decision_interval_s": 2.0}
CFG = planning_config(episode_steps=4, weights="fixed", train_fraction=0.5)


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs=UAVS), tiny_scenario.folder)


def with_store(scenario: Scenario, store: TrajectoryStore, folder: Path | None = None) -> Scenario:
    """The scenario with another traffic store (the same city and LoS engine)."""
    out = Scenario(scenario.config, folder or scenario.folder)
    out.__dict__["city"] = scenario.city
    out.__dict__["los"] = scenario.los
    out.__dict__["traffic"] = store
    return out


def changed_after(store: TrajectoryStore, step: int, seed: int = 1) -> TrajectoryStore:
    """The store with every position and velocity after ``step`` moved (who is present unchanged)."""
    xy, vel, heading = store.to_dense()
    rng = np.random.default_rng(seed)
    xy, vel = xy.copy(), vel.copy()
    xy[step + 1:] += rng.uniform(-40.0, 40.0, xy[step + 1:].shape).astype(np.float32)
    vel[step + 1:] += rng.uniform(-3.0, 3.0, vel[step + 1:].shape).astype(np.float32)
    return TrajectoryStore.from_dense(store.times, store.ids, store.kind, store.user_class, xy, vel, heading)


def standing_still(store: TrajectoryStore) -> TrajectoryStore:
    """Every user at its first position for its whole stay, velocity zero."""
    xy, vel, heading = store.to_dense()
    xy = xy.copy()
    for u in range(xy.shape[1]):
        f = store.first_step[u]
        if f >= 0:
            here = ~np.isnan(xy[:, u, 0])
            xy[here, u] = xy[f, u]
    return TrajectoryStore.from_dense(store.times, store.ids, store.kind, store.user_class, xy, np.zeros_like(vel),
                                      heading)


def actions(scenario: Scenario, algo: str, steps: int) -> list[np.ndarray]:
    """The planner's actions at decision steps 0 .. steps - 1 of one held-out window."""
    env = make_env(scenario, algo, CFG, split="eval")
    agent = make_agent(algo, env, CFG, 0)
    env.reset(seed=5, options={"start": int(env.world.eval_starts(1)[0])})
    rng = np.random.default_rng(3)
    out = []
    for _ in range(steps):
        a = agent.act(None, None, noise=0.0, rng=rng)
        out.append(a)
        env.step({ag: a[i].astype(np.float32) for i, ag in enumerate(env.possible_agents)})
    return out


def test_the_planner_reads_nothing_after_the_decision_instant(scn: Scenario) -> None:
    env = make_env(scn, "predictive", CFG, split="eval")
    start, stride = int(env.world.eval_starts(1)[0]), env.world.stride
    k = 2  # the decision at sample start + k stride sees the store up to there
    cut = start + k * stride
    future = with_store(scn, changed_after(scn.traffic, cut))
    for algo in ("predictive", "predictive-snapshot"):
        a, b = actions(scn, algo, k + 1), actions(future, algo, k + 1)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    # the oracle reads the next instant: the same change moves its last action (the test can fail)
    a, b = actions(scn, "oracle", k + 1), actions(future, "oracle", k + 1)
    assert not np.array_equal(a[-1], b[-1])


def test_the_mdn_planner_reads_nothing_after_the_decision_instant(scn: Scenario, tmp_path: Path) -> None:
    from twin.coverage.train import train_predictor

    torch.set_num_threads(1)
    one, two = tmp_path / "a" / Path(scn.folder).name, tmp_path / "b" / Path(scn.folder).name
    shutil.copytree(scn.folder, one)
    base = Scenario(scn.config, one)
    pred, _ = train_predictor(base, epochs=1, hidden=8, max_seconds=20.0)
    pred.save(one / "predictor.pt")
    shutil.copytree(one, two)  # its own q_pred table, computed from the changed store
    env = make_env(base, "predictive", CFG, split="eval")
    cut = int(env.world.eval_starts(1)[0]) + 2 * env.world.stride
    future = with_store(base, changed_after(base.traffic, cut), folder=two)
    planner = make_agent("predictive", env, CFG, 0)
    assert planner.engine == "mdn"
    for x, y in zip(actions(base, "predictive", 3), actions(future, "predictive", 3)):
        np.testing.assert_array_equal(x, y)


def test_no_planner_covers_more_than_the_bound_on_any_step(scn: Scenario) -> None:
    results = {}
    for algo in ("oracle", "predictive", "predictive-snapshot", "probe", "random", "hover"):
        env = make_env(scn, algo, CFG, split="eval")
        agent = make_agent(algo, env, CFG, 0)
        w = AdaptiveWeights(env.state_dim, CFG, torch.Generator().manual_seed(0))
        results[algo] = m = evaluate_policy(env, agent, w, 3)
        assert m["bound_violations"] == 0
        assert m["urllc_bound"] <= m["urllc_coverable"] + 1e-9
        assert m["share_of_bound"] <= 1.0 + 1e-9
    assert results["oracle"]["urllc_bound"] > 0
    # the oracle's pooled coverage is at most its own steps' bound
    o = results["oracle"]
    assert o["share_of_bound"] * o["urllc_bound"] <= o["urllc_bound"] + 1e-9


def test_continuous_coverage_is_at_most_the_snapshot_and_equal_when_users_stand_still(scn: Scenario) -> None:
    from twin.planning.evaluate import GapCounter

    for store, still in ((scn.traffic, False), (standing_still(scn.traffic), True)):
        s = with_store(scn, store)
        env = make_env(s, "oracle", CFG, split="eval")
        agent = make_agent("oracle", env, CFG, 0)
        gap = GapCounter(env.config.dense_substeps)
        env.reset(seed=1, options={"start": int(env.world.eval_starts(1)[0])})
        while env.agents:
            a = agent.act(None, None)
            env.step({ag: a[i].astype(np.float32) for i, ag in enumerate(env.possible_agents)})
            gap(env)
        assert gap.snapshot_ok > 0
        assert gap.cont_ok <= gap.dense_ok <= gap.snapshot_ok
        if still:
            assert gap.cont_ok == gap.snapshot_ok


def random_covers(rng: np.random.Generator, m: int, c: int, n: int, p: float) -> list[Cover]:
    out = []
    for _ in range(m):
        d = rng.random((c, n)) < p
        ci, pj = np.nonzero(d)
        out.append(Cover(c, n, ci, pj))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_greedy_and_the_integer_program_against_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    covers = random_covers(rng, 3, 5, 12, 0.25)
    weight = rng.random(12)
    dense = [cv.dense() for cv in covers]
    best = max(weight[np.logical_or.reduce([dense[i][c] for i, c in enumerate(ch)])].sum()
               for ch in itertools.product(range(5), repeat=3))
    e = exact(covers, weight)
    assert e.optimal and e.value == pytest.approx(best) and e.bound == pytest.approx(best)
    g = greedy(covers, weight)
    assert 0.5 * best - 1e-9 <= g.value <= best + 1e-9  # the partition-matroid guarantee
    assert g.bound >= best - 1e-9  # greedy's online bound bounds
    unit = best_cover(covers)
    assert unit.bound == max(np.logical_or.reduce([dense[i][c] for i, c in enumerate(ch)]).sum()
                             for ch in itertools.product(range(5), repeat=3))
    assert unit.coverable == int(np.logical_or.reduce([d.any(0) for d in dense]).sum())


@pytest.mark.parametrize("seed", range(6))
def test_best_responses_end_where_no_uav_gains_alone_and_never_lose(seed: int) -> None:
    rng = np.random.default_rng(seed)
    covers = random_covers(rng, 3, 5, 12, 0.25)
    weight = rng.random(12)
    bonus = [rng.random(5) * 1e-3 for _ in range(3)]
    dense = [cv.dense() for cv in covers]

    def potential(ch: np.ndarray) -> float:
        hit = np.logical_or.reduce([dense[i][c] for i, c in enumerate(ch)])
        return float(weight[hit].sum() + sum(b[c] for b, c in zip(bonus, ch)))

    for start in (greedy(covers, weight).choice, rng.integers(0, 5, 3)):
        ch = improve(covers, weight, start, bonus=bonus)
        assert potential(ch) >= potential(start) - 1e-12
        for i, c in itertools.product(range(3), range(5)):  # no single UAV's move raises the potential
            alt = ch.copy()
            alt[i] = c
            assert potential(alt) <= potential(ch) + 1e-12


def test_best_responses_mend_a_greedy_placement() -> None:
    """UAV 0 takes the pair {0, 1} first (the tie goes to the lower UAV), so UAV 1, which reaches
    nothing else, adds nothing: 2 of 3 points. Against UAV 1 there, UAV 0 moves to point 2: all 3."""
    covers = [Cover(2, 3, np.array([0, 0, 1]), np.array([0, 1, 2])), Cover(2, 3, np.array([0, 0]), np.array([0, 1]))]
    weight = np.ones(3)
    g = greedy(covers, weight)
    assert g.value == 2.0 and list(g.choice) == [0, 0]
    assert list(improve(covers, weight, g.choice)) == [1, 0]


def test_bad_decision_intervals_are_refused_in_one_line(scn: Scenario) -> None:
    from twin.errors import TwinError
    from twin.scenario import with_interval

    with pytest.raises(TwinError, match="whole number of the store's"):
        with_interval(scn, 2.5)
    with pytest.raises(TwinError, match="whole number of the store's"):
        with_interval(scn, 0.0)
    longer = with_interval(scn, 4.0)
    assert longer.config.uavs.decision_interval_s == 4.0
    assert longer.config.planning.episode_steps == round(scn.config.planning.episode_steps * 2.0 / 4.0)  # seconds kept
    assert scn.config.uavs.decision_interval_s == 2.0  # the original is untouched
