"""The action maps (twin.planning.actions), each on its own: a target within reach is reached in
one step through ``toward`` then ``displacement``, and a missing agent holds its pose."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import tiny_config
from twin.errors import TwinError
from twin.planning import planning_config
from twin.planning.actions import action_type
from twin.planning.env import UavCoverageEnv
from twin.scenario import Scenario


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}), tiny_scenario.folder)


@pytest.mark.parametrize("mode", ["ball", "delta"])
def test_each_map_reaches_a_target_within_reach_and_holds(scn: Scenario, mode: str) -> None:
    env = UavCoverageEnv(scn, planning_config(episode_steps=3, action=mode), coverage="snapshot")
    env.reset(seed=4)
    w = env.world
    assert env.actions.name == mode
    reach = w.v_max * w.dt_s
    start = w.pos.copy()
    target = start + np.array([[0.3, -0.2, 0.0], [-0.1, 0.25, 0.0]]) * reach
    target = np.clip(target, w._lo + 1.0, w._hi - 1.0)
    dp = env.actions.displacement(env.actions.toward(target)) * reach
    np.testing.assert_allclose(start + dp, target, atol=1e-6)
    hold = np.stack([env.actions.hold()] * w.n_uavs)
    np.testing.assert_allclose(env.actions.displacement(hold), 0.0, atol=1e-12)


def test_an_unknown_mode_is_refused_in_one_line(scn: Scenario) -> None:
    env = UavCoverageEnv(scn, planning_config(episode_steps=3), coverage="snapshot")
    env.config = planning_config(episode_steps=3).__class__.__new__(type(env.config))
    object.__setattr__(env.config, "action", "teleport")
    with pytest.raises(TwinError, match="use one of"):
        action_type(env)
