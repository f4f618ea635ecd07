"""The probe-greedy planner."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import tiny_config
from twin.planning import planning_config
from twin.planning.baselines import ProbePlanner
from twin.planning.env import PROBES, UavCoverageEnv
from twin.scenario import Scenario


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    """Two UAVs, 5 s decisions: the reach (150 m) is probe_m."""
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 5.0}), tiny_scenario.folder)


def observations(env: UavCoverageEnv, obs: dict) -> np.ndarray:
    return np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize("action", ["delta", "ball"])
def test_probe_planner_flies_to_the_best_probe_or_climbs(scn: Scenario, action: str) -> None:
    env = UavCoverageEnv(scn, planning_config(episode_steps=6, action=action, observe_walls=True), coverage="snapshot")
    obs, _ = env.reset(seed=3)
    planner, w = ProbePlanner(env), env.world
    rng = np.random.default_rng(0)
    moved = 0
    for _ in range(6):
        probes = env._probes()
        start = w.pos.copy()
        a = planner.act(observations(env, obs), env.state())
        d = env.displacement(a) * (w.v_max * w.dt_s)  # the commanded leg [m]
        for i in range(w.n_uavs):
            bearings = probes[i, 1:PROBES + 1]
            k = int(bearings.argmax())
            if bearings[k] > probes[i, 0]:
                moved += 1
                ang = 2 * np.pi * k / PROBES
                want = np.clip(start[i, :2] + env.config.probe_m * np.array([np.cos(ang), np.sin(ang)]),
                               w._lo[:2], w._hi[:2]) - start[i, :2]
                leg = np.append(want, w.h_max - start[i, 2])
                leg *= min(1.0, w.v_max * w.dt_s / np.linalg.norm(leg))
                np.testing.assert_allclose(d[i], leg, atol=1e-6)
            else:  # nothing better around: stay, climbing to h_max
                np.testing.assert_allclose(d[i, :2], 0.0, atol=1e-9)
                assert d[i, 2] >= -1e-9
        obs, *_ = env.step({ag: (a[i] if rng.random() < 0.5 else rng.uniform(-1, 1, 3)).astype(np.float32)
                            for i, ag in enumerate(env.possible_agents)})
    assert moved > 0  # the check above ran on real moves
