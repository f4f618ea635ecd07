"""The rotary-wing propulsion power model against Zeng, Xu & Zhang 2019 (Table I and Fig. 2)."""

from __future__ import annotations

import math

import numpy as np

from twin.planning import energy


def test_paper_constants() -> None:
    assert math.isclose(energy.BLADE_PROFILE_W, 79.86, abs_tol=0.01)
    assert math.isclose(energy.INDUCED_W, 88.63, abs_tol=0.01)
    assert math.isclose(energy.MEAN_INDUCED_VELOCITY_MPS, 4.03, abs_tol=0.01)
    assert math.isclose(energy.hover_power_w(), 168.48, abs_tol=0.01)


def test_power_curve_shape() -> None:
    v = np.linspace(0, 30, 301)
    p = energy.propulsion_power_w(v)
    best = v[p.argmin()]
    assert 9.0 < best < 11.5  # the paper's maximum-endurance speed V_me is about 10.2 m/s
    assert p.min() < energy.hover_power_w() < p[-1]


def test_step_energy_hover_climb_descend() -> None:
    dt = 10.0
    hover = energy.step_energy_j(np.zeros((1, 3)), dt)[0]
    assert math.isclose(hover, energy.hover_power_w() * dt)
    climb = energy.step_energy_j(np.array([[0.0, 0.0, 50.0]]), dt)[0]
    assert math.isclose(climb - hover, energy.WEIGHT_N * 50.0)
    assert math.isclose(energy.step_energy_j(np.array([[0.0, 0.0, -50.0]]), dt)[0], hover)
