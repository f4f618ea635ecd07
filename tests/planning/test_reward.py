"""The five Phi terms (each in [0, 1]), Jain's index, and the WeightNet's simplex and REINFORCE step."""

from __future__ import annotations

import math

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from twin.planning import planning_config
from twin.planning import reward as rw

finite = st.floats(-1e4, 1e4, allow_nan=False)


def test_known_values() -> None:
    assert rw.phi_thr(np.array([20.0]), 1, 20.0) == 1.0
    assert math.isclose(rw.phi_thr(np.array([20.0, 20.0]), 4, 20.0), 0.5)
    assert rw.phi_thr(np.array([40.0]), 1, 20.0) == 1.0  # fading above SNR_max is clipped
    assert rw.phi_cov(np.array([1, 0, 1, 1])) == 0.75
    assert rw.phi_cov(np.array([1, 0]), np.array([3.0, 1.0])) == 0.75
    assert rw.phi_cov(np.array([])) == 1.0
    assert math.isclose(rw.phi_bal(np.array([4, 4, 4])), 1.0, abs_tol=1e-5)
    assert rw.phi_bal(np.array([12, 0, 0])) == 0.0
    assert rw.phi_energy(np.zeros(5), 30.0, 10.0) == 1.0
    assert math.isclose(rw.phi_energy(np.full(5, 300.0), 30.0, 10.0), 0.0)
    p = np.array([[0.0, 0, 100], [10.0, 0, 100]])
    assert rw.phi_coll(p, 20.0, 30.0) == 0.0  # closer than d_shift: the full penalty
    assert math.isclose(rw.phi_coll(np.array([[0.0, 0, 100], [50.0, 0, 100]]), 20.0, 30.0), 1 - math.exp(-1))
    far = [rw.phi_coll(np.array([[0.0, 0, 100], [d, 0, 100]]), 20.0, 30.0) for d in (100.0, 300.0, 900.0)]
    assert far == sorted(far) and far[-1] > 1 - 1e-12  # never pays for a formation: farther is never worse
    assert rw.jain(np.array([1.0, 1.0, 1.0])) == 1.0
    assert math.isclose(rw.jain(np.array([1.0, 0.0, 0.0, 0.0])), 0.25)


@settings(max_examples=60, deadline=None)
@given(snr=arrays(np.float64, st.integers(0, 30), elements=st.floats(-50, 80)),
       load=arrays(np.int64, st.integers(1, 8), elements=st.integers(0, 300)),
       dist=arrays(np.float64, st.integers(1, 8), elements=st.floats(0, 300)),
       pos=arrays(np.float64, st.tuples(st.integers(1, 6), st.just(3)), elements=st.floats(0, 2000)))
def test_every_term_in_unit_interval(snr: np.ndarray, load: np.ndarray, dist: np.ndarray, pos: np.ndarray) -> None:
    vals = [rw.phi_thr(snr, max(len(snr), 1), 40.0), rw.phi_cov(snr > 0), rw.phi_bal(load),
            rw.phi_energy(dist, 30.0, 10.0), rw.phi_coll(pos, 350.0, 150.0), rw.jain(np.abs(snr))]
    assert all(0.0 <= v <= 1.0 for v in vals), vals


def test_weightnet_simplex_reference_start_and_update() -> None:
    cfg = planning_config()
    w = rw.AdaptiveWeights(20, cfg, torch.Generator().manual_seed(0))
    s = np.zeros(20, dtype=np.float32)
    mean = w.choose(s, None)
    assert mean.shape == (5,) and math.isclose(mean.sum(), 1.0) and (mean > 0).all()
    np.testing.assert_allclose(mean, cfg.fixed_weights, atol=0.01)  # starts at the reference weights
    rng = np.random.default_rng(0)
    before = [p.detach().clone() for p in w.net.parameters()]
    for u in (1.0, 2.0, 0.5):
        omega = w.choose(s, rng)
        assert math.isclose(omega.sum(), 1.0)
        loss = w.update(u)
        assert loss is not None and math.isfinite(loss)
    assert any(not torch.equal(a, b) for a, b in zip(before, w.net.parameters()))
    phis = np.tile([1.0, 0, 0, 0, 0], (3, 1))
    assert math.isclose(w.utility(phis, 0.5), cfg.fixed_weights[0] * 1.75)


def test_fixed_weights_never_change() -> None:
    cfg = planning_config(weights="fixed", w_thr=1, w_cov=1, w_bal=0, w_energy=0, w_coll=0)
    w = rw.AdaptiveWeights(4, cfg, torch.Generator().manual_seed(0))
    np.testing.assert_allclose(w.choose(np.zeros(4), np.random.default_rng(0)), [0.5, 0.5, 0, 0, 0])
    assert w.update(3.0) is None


def test_weightnet_update_moves_omega_towards_the_utility() -> None:
    """A synthetic meta-problem: an episode's utility is omega . c, c favouring the coverage weight.
    REINFORCE on the sampled logits must move the mean omega towards it, in every state, and
    the opposite c must move it away; the same noise drives both runs."""
    cfg = planning_config(weights="adaptive")
    states = np.random.default_rng(0).uniform(-1, 1, (4, 12)).astype(np.float32)
    means = {}
    for sign in (1.0, -1.0):
        c = sign * np.array([0.0, 1.0, 0.0, 0.0, 0.0])
        w = rw.AdaptiveWeights(12, cfg, torch.Generator().manual_seed(0))
        before = np.stack([w.choose(s, None) for s in states])
        rng = np.random.default_rng(1)
        for k in range(400):
            omega = w.choose(states[k % 4], rng)
            w.update(float(omega @ c))
        means[sign] = (before, np.stack([w.choose(s, None) for s in states]))
    up_before, up_after = means[1.0]
    down_before, down_after = means[-1.0]
    assert np.allclose(up_before, down_before)
    assert np.all(up_after[:, 1] > up_before[:, 1] + 0.1)
    assert np.all(down_after[:, 1] < down_before[:, 1])


def test_weightnet_prior_bounds_the_drift_on_noise_and_keeps_the_signal() -> None:
    """An utility that ignores omega (pure noise) walks the prior-free mean omega away from the
    reference; the prior holds it near. With a signal in the utility, the prior's omega still
    moves the right way. Same noise in every run."""
    states = np.random.default_rng(0).uniform(-1, 1, (16, 12)).astype(np.float32)
    c = np.array([0.0, 1.0, 0.0, 0.0, 0.0])

    def run(prior: float, signal: float) -> tuple[np.ndarray, np.ndarray]:
        w = rw.AdaptiveWeights(12, planning_config(weights="adaptive", weight_prior=prior),
                               torch.Generator().manual_seed(0))
        ref = w.choose(states[0], None)
        rng, noise = np.random.default_rng(1), np.random.default_rng(2)
        for k in range(1000):
            omega = w.choose(states[k % 16], rng)
            w.update(4.5 + 0.4 * noise.standard_normal() + signal * float(omega @ c))
        return ref, np.stack([w.choose(s, None) for s in states])

    ref, free = run(0.0, 0.0)
    _, held = run(0.1, 0.0)
    drift_free, drift_held = np.abs(free - ref).sum(1), np.abs(held - ref).sum(1)
    # (seeds 0-3 over 1000 episodes: free 0.45-1.28 mean L1 distance, held 0.10-0.24, at most 0.37)
    assert drift_free.mean() > 0.3 and drift_held.mean() < drift_free.mean() / 2 and drift_held.max() < 0.5
    _, pulled = run(0.1, 0.5)
    assert np.all(pulled[:, 1] > ref[1]) and (pulled[:, 1] - ref[1]).mean() > 0.03


def test_step_energy_prefers_cruising_to_hovering_and_charges_climbs() -> None:
    from twin.planning.energy import hover_power_w, propulsion_power_w, step_energy_j

    cruise = step_energy_j(np.array([[100.0, 0.0, 0.0]]), 10.0)  # 10 m/s, near V_me
    hover = step_energy_j(np.zeros((1, 3)), 10.0)
    climb = step_energy_j(np.array([[0.0, 0.0, 300.0]]), 10.0)
    assert math.isclose(hover[0], hover_power_w() * 10.0)
    assert cruise[0] < hover[0] < propulsion_power_w(30.0) * 10.0 < climb[0]


def test_env_energy_term_is_one_when_hovering(tiny_scenario) -> None:
    from twin.planning.env import UavCoverageEnv

    env = UavCoverageEnv(tiny_scenario, planning_config(episode_steps=3), coverage="snapshot")
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.zeros(3, np.float32) for a in env.agents})  # hover
    assert infos["uav_0"]["phi"][3] == 1.0
