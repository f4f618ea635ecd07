"""A test helper: an env reset until some URLLC user is served."""

from __future__ import annotations

import numpy as np


def reset_until_served(env, tries: int = 20) -> np.ndarray:
    """Reset ``env`` with seeds 0, 1, ... until a URLLC user is served; the served URLLC users'
    indices into ``env.service.users``."""
    for seed in range(tries):
        env.reset(seed=seed)
        svc = env.service
        sel = np.flatnonzero(svc.users.urllc & (svc.uav >= 0))
        if len(sel):
            return sel
    raise AssertionError(f"no served URLLC user in {tries} resets")
