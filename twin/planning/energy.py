"""Rotary-wing UAV propulsion power and energy (Zeng, Xu & Zhang, IEEE TWC 18(4), 2019, Eq. 12).

Level flight at horizontal speed V [m/s] needs

    P(V) = P0 (1 + 3 V^2 / U_tip^2)                                  blade profile
         + Pi (sqrt(1 + V^4 / (4 v0^4)) - V^2 / (2 v0^2))^(1/2)      induced
         + 1/2 d0 rho s A V^3                                        parasite

with P0 = delta/8 rho s A Omega^3 R^3 and Pi = (1 + k) W^(3/2) / sqrt(2 rho A). The constants are
the paper's Table I (a ~2 kg quadrotor-class aircraft): hover power P(0) = P0 + Pi = 168.5 W.

Vertical motion is outside that model (level flight only). We add the rate of work against
gravity for climbing, W * max(v_z, 0), and recover nothing when descending: a conservative,
standard simplification. A decision step flies its leg at constant speed for the whole interval
Delta t, so its energy is ``P(V_h) * dt + W * max(dz, 0)`` with V_h = |dp_xy| / dt.
"""

from __future__ import annotations

import math

import numpy as np

# Zeng, Xu & Zhang 2019, Table I
WEIGHT_N = 20.0
"""Aircraft weight W [N]."""
AIR_DENSITY = 1.225
"""Air density rho [kg/m^3]."""
ROTOR_RADIUS_M = 0.4
"""Rotor radius R [m]."""
DISC_AREA_M2 = 0.503
"""Rotor disc area A = pi R^2 [m^2]."""
BLADE_RAD_S = 300.0
"""Blade angular velocity Omega [rad/s]."""
TIP_SPEED_MPS = 120.0
"""Rotor blade tip speed U_tip = Omega R [m/s]."""
SOLIDITY = 0.05
"""Rotor solidity s (blade area / disc area)."""
FUSELAGE_DRAG = 0.6
"""Fuselage drag ratio d0."""
INDUCED_CORRECTION = 0.1
"""Incremental correction factor k of the induced power."""
PROFILE_DRAG = 0.012
"""Profile drag coefficient delta."""

BLADE_PROFILE_W = PROFILE_DRAG / 8.0 * AIR_DENSITY * SOLIDITY * DISC_AREA_M2 * BLADE_RAD_S**3 * ROTOR_RADIUS_M**3
"""P0 [W] (79.86 W)."""
INDUCED_W = (1.0 + INDUCED_CORRECTION) * WEIGHT_N**1.5 / math.sqrt(2.0 * AIR_DENSITY * DISC_AREA_M2)
"""Pi [W], induced power in hover (88.63 W)."""
MEAN_INDUCED_VELOCITY_MPS = math.sqrt(WEIGHT_N / (2.0 * AIR_DENSITY * DISC_AREA_M2))
"""v0 [m/s], mean rotor induced velocity in hover (4.03 m/s)."""


def propulsion_power_w(speed_mps: np.ndarray | float) -> np.ndarray:
    """Level-flight propulsion power P(V) [W] at horizontal speed ``speed_mps`` [m/s] (any shape)."""
    v = np.abs(np.asarray(speed_mps, dtype=np.float64))
    v2 = v * v
    v0 = MEAN_INDUCED_VELOCITY_MPS
    profile = BLADE_PROFILE_W * (1.0 + 3.0 * v2 / TIP_SPEED_MPS**2)
    induced = INDUCED_W * np.sqrt(np.sqrt(1.0 + v2 * v2 / (4.0 * v0**4)) - v2 / (2.0 * v0**2))
    parasite = 0.5 * FUSELAGE_DRAG * AIR_DENSITY * SOLIDITY * DISC_AREA_M2 * v2 * v
    return profile + induced + parasite


def hover_power_w() -> float:
    """P(0) [W]."""
    return float(propulsion_power_w(0.0))


def step_energy_j(dp: np.ndarray, dt_s: float) -> np.ndarray:
    """Energy [J] of flying legs ``dp`` (m, 3) [m] at constant speed over ``dt_s`` [s]: (m,)."""
    dp = np.asarray(dp, dtype=np.float64).reshape(-1, 3)
    v_h = np.hypot(dp[:, 0], dp[:, 1]) / dt_s
    return propulsion_power_w(v_h) * dt_s + WEIGHT_N * np.maximum(dp[:, 2], 0.0)
