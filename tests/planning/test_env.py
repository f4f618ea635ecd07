"""UavCoverageEnv: the PettingZoo contract, determinism, flight rules, disjoint train/eval windows."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from tests.conftest import tiny_config
from tests.planning.served import reset_until_served
from twin.errors import TwinError
from twin.planning import planning_config
from twin.planning.env import UavCoverageEnv
from twin.planning.world import UavWorld
from twin.scenario import Scenario

CFG = planning_config(episode_steps=5)


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    """The tiny scenario with a 2 s decision interval (UAV settings do not change the bundle)."""
    return Scenario(tiny_config(uavs={"count": 3, "decision_interval_s": 2.0}), tiny_scenario.folder)


def rollout(env: UavCoverageEnv, seed: int, steps: int = 5) -> list:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [np.stack(list(obs.values())), env.state()]
    for _ in range(steps):
        acts = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        out += [np.stack(list(obs.values())), env.state(), rew["uav_0"], info["uav_0"]["phi"], env.world.pos.copy()]
        if not env.agents:
            break
    return out


def test_parallel_api(scn: Scenario) -> None:
    parallel_api_test(UavCoverageEnv(scn, CFG), num_cycles=12)


def test_same_seed_same_rollout_and_other_seed_differs(scn: Scenario) -> None:
    a, b = UavCoverageEnv(scn, CFG), UavCoverageEnv(scn, CFG)
    ra, rb = rollout(a, 7), rollout(b, 7)
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb):
        np.testing.assert_array_equal(x, y)
    rc = rollout(UavCoverageEnv(scn, CFG), 8)
    assert not all(np.array_equal(x, y) for x, y in zip(ra, rc))


def test_spaces_and_episode_length(scn: Scenario) -> None:
    env = UavCoverageEnv(scn, CFG)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents) == set(infos)
    for a, o in obs.items():
        assert env.observation_space(a).contains(o)
        assert env.observation_space(a) is env.observation_space(a)
    assert env.state_space.contains(env.state())
    steps = 0
    while env.agents:
        _, rew, term, trunc, info = env.step({a: env.action_space(a).sample() for a in env.agents})
        steps += 1
        phi = info["uav_0"]["phi"]
        assert phi.shape == (5,) and (phi >= 0).all() and (phi <= 1).all()
        assert np.isclose(rew["uav_0"], env.omega @ phi)
    assert steps == CFG.episode_steps and all(trunc.values()) and not any(term.values())


def test_flight_rules_bounds_altitude_buildings(scn: Scenario) -> None:
    env = UavCoverageEnv(scn, CFG)
    w = env.world
    rng = np.random.default_rng(1)
    for ep in range(4):
        env.reset(seed=ep)
        while env.agents:
            before = w.pos.copy()
            acts = {a: rng.choice([-1.0, 1.0], 3).astype(np.float32) for a in env.agents}
            env.step(acts)
            p = w.pos
            x0, y0, x1, y1 = w.bounds
            assert (p[:, 0] >= x0).all() and (p[:, 0] <= x1).all() and (p[:, 1] >= y0).all() and (p[:, 1] <= y1).all()
            assert (p[:, 2] >= w.h_min - 1e-9).all() and (p[:, 2] <= w.h_max + 1e-9).all()
            assert (np.linalg.norm(p - before, axis=1) <= w.v_max * w.dt_s + 1e-6).all()
            assert (p[:, 2] >= w.heightmap.roof(p[:, :2]) + w.config.building_clearance_m - 1e-9).all()
            assert not any(w.los.uav_inside(u) for u in p)


def test_push_up_over_a_roof(scn: Scenario) -> None:
    w = UavWorld(scn, CFG)
    w.reset(np.random.default_rng(0))
    poly, h = scn.city.footprints[0], float(scn.city.heights[0])
    c = np.array(poly.representative_point().coords[0])
    out = w._push_up(np.array([[c[0], c[1], w.h_min]]))
    assert out[0, 2] >= h + CFG.building_clearance_m


def test_train_and_eval_windows_are_disjoint(scn: Scenario) -> None:
    tr, ev = UavWorld(scn, CFG, "train"), UavWorld(scn, CFG, "eval")
    need = (CFG.episode_steps + 1) * tr.stride
    assert tr.window_hi + need <= ev.window_lo
    rng = np.random.default_rng(0)
    for _ in range(20):
        tr.reset(rng)
        assert tr.window_lo <= tr.start <= tr.window_hi
    assert all(ev.window_lo <= s <= ev.window_hi for s in ev.eval_starts(5))


def test_bad_input(scn: Scenario) -> None:
    with pytest.raises(TwinError, match="split"):
        UavWorld(scn, CFG, "test")
    with pytest.raises(TwinError, match="episode_steps"):
        UavCoverageEnv(scn, planning_config(episode_steps=500))
    with pytest.raises(TwinError, match="episode_steps"):
        planning_config(episode_steps=0)
    with pytest.raises(TwinError, match="unknown key"):
        planning_config(nope=1)
    env = UavCoverageEnv(scn, CFG)
    env.reset(seed=0)
    with pytest.raises(TwinError, match="outside"):
        env.reset(options={"start": 10**6})


def test_pis_stricter_than_snapshot(scn: Scenario) -> None:
    """PIS checks the whole mobility disc, so it never verifies a user the instant check fails."""
    env = UavCoverageEnv(scn, CFG, coverage="pis")
    env.reset(seed=3)
    for _ in range(CFG.episode_steps):
        env.step({a: np.zeros(3, np.float32) for a in env.agents})
        svc = env.service
        assert not (svc.q_u & ~svc.los[svc.users.urllc]).any()


def test_fixed_and_random_allocation_agree(scn: Scenario) -> None:
    """pis_estimator builtin (fixed allocation) and coverage (a component per draw) are both
    unbiased for the same P_f: their means over many seeds agree."""
    env = UavCoverageEnv(scn, CFG, coverage="pis")
    sel = reset_until_served(env)
    svc, w = env.service, env.world
    pred = env.coverage.q_pred.advance(w.sample, svc.users.index[sel])
    runs = {}
    for allocation in ("fixed", "random"):
        env.coverage.allocation = allocation
        runs[allocation] = np.array([env.coverage(svc.users.xyz[sel, :2], w.pos[svc.uav[sel]],
                                                  np.random.default_rng(k), prediction=pred).p_fail
                                     for k in range(60)])
    a, b = runs["fixed"], runs["random"]
    se = np.sqrt(a.var(0) / len(a) + b.var(0) / len(b))
    assert (np.abs(a.mean(0) - b.mean(0)) <= 4 * se + 0.02).all()


def test_reset_and_step_infos_have_the_same_numeric_keys(tiny_scenario) -> None:
    """RL libraries' PettingZoo wrappers build their info specs from reset's infos and stack numbers."""
    from twin.planning import planning_config
    from twin.planning.env import UavCoverageEnv

    env = UavCoverageEnv(tiny_scenario, planning_config(episode_steps=3), coverage="snapshot")
    _, info = env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.zeros(3, np.float32) for a in env.agents})
    for agent in env.possible_agents:
        assert set(info[agent]) == set(infos[agent])
        for v in infos[agent].values():
            assert np.issubdtype(np.asarray(v).dtype, np.number)


def test_ball_action_maps_the_cube_onto_the_ball_one_to_one() -> None:
    from twin.planning.actions import ball_to_cube, cube_to_ball

    a = np.random.default_rng(3).uniform(-1.0, 1.0, (500, 3))
    b = cube_to_ball(a)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), np.abs(a).max(1))  # speed = max_i |a_i|
    np.testing.assert_allclose(b / np.linalg.norm(b, axis=1, keepdims=True),
                               a / np.linalg.norm(a, axis=1, keepdims=True))  # direction kept
    np.testing.assert_allclose(ball_to_cube(b), a, atol=1e-12)
    faces = np.array([[1.0, 0.3, -0.2], [1.0, 1.0, 1.0], [-0.5, -1.0, 0.0]])
    np.testing.assert_allclose(np.linalg.norm(cube_to_ball(faces), axis=1), 1.0)
    np.testing.assert_array_equal(cube_to_ball(np.zeros((1, 3))), np.zeros((1, 3)))


def test_ball_actions_fly_and_charge_max_abs_a_of_the_reach(scn: Scenario) -> None:
    env = UavCoverageEnv(scn, planning_config(episode_steps=5, action="ball"))
    env.reset(seed=2)
    w = env.world
    reach = w.v_max * w.dt_s
    a = np.array([[0.5, 0.5, 0.0], [0.2, -0.1, 0.0], [0.0, 0.0, 0.0]])
    move = w.move(env.displacement(a))
    np.testing.assert_allclose(move.commanded_m, np.abs(a).max(1) * reach)  # the norm clip would charge 0.71 reach
    # the planners' action_toward inverts the map: a target within reach is reached in one step
    start = w.pos.copy()
    target = start + np.array([[0.3, -0.2, 0.1]]) * reach
    move = w.move(env.displacement(env.action_toward(target)))
    ok = ~move.detoured & ~move.blocked & (np.clip(target, w._lo, w._hi) == target).all(1)
    assert ok.any()
    np.testing.assert_allclose(w.pos[ok], target[ok], atol=1e-6)
