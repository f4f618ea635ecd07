"""What an action in [-1, 1]^3 means (``planning.action``): one type per mode.

Every type maps the env's actions (m, 3) to the world's displacements (dp / (v_max Delta t)),
inverts that for the planners (:meth:`ActionType.toward`: the actions that fly each UAV straight
at a target), and says what a UAV missing from ``step``'s dict does (:meth:`ActionType.hold`).

- ``delta``: the paper's displacement, the action itself (the world clips its norm to 1);
- ``ball``: the cube mapped radially onto the unit ball (:func:`cube_to_ball`), so that no
  action flies as far as a smaller one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.errors import TwinError


def cube_to_ball(a: np.ndarray) -> np.ndarray:
    """(n, 3) points of the cube [-1, 1]^3 (clipped; NaN -> 0) -> the unit ball, radially: a * max_i |a_i| / |a|.

    A bijection that keeps directions and makes the length max_i |a_i|: the faces of the cube go
    to the sphere, so every action of the box has its own displacement (a norm clip instead maps
    the 48 % of the cube outside the ball onto the sphere, where a smaller action moves as far and
    a distance-charged energy term has no gradient)."""
    a = np.clip(np.nan_to_num(np.asarray(a, dtype=np.float64)), -1.0, 1.0)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return a * np.abs(a).max(axis=-1, keepdims=True) / np.maximum(n, 1e-12)


def ball_to_cube(d: np.ndarray) -> np.ndarray:
    """The inverse of :func:`cube_to_ball`: (n, 3) points of the unit ball -> the cube."""
    d = np.asarray(d, dtype=np.float64)
    m = np.abs(d).max(axis=-1, keepdims=True)
    return np.clip(d * np.linalg.norm(d, axis=-1, keepdims=True) / np.maximum(m, 1e-12), -1.0, 1.0)


class ActionType:
    """The map of one ``planning.action`` mode, for one env (module doc)."""

    name = "delta"

    def __init__(self, env: Any) -> None:
        self.env = env

    def displacement(self, actions: np.ndarray) -> np.ndarray:
        """(m, 3) displacements (dp / (v_max Delta t)) for env ``actions`` (m, 3)."""
        return actions

    def _straight(self, target: np.ndarray) -> np.ndarray:
        """(m, 3) displacements flying straight at ``target`` (m, 3) [m], at most the reach."""
        w = self.env.world
        d = (np.asarray(target, dtype=np.float64) - w.pos) / (w.v_max * w.dt_s)
        return d / np.maximum(1.0, np.linalg.norm(d, axis=1, keepdims=True))

    def toward(self, target: np.ndarray) -> np.ndarray:
        """(m, 3) env actions flying every UAV straight towards ``target`` (m, 3) [m] (at most v_max)."""
        return self._straight(target)

    def hold(self) -> np.ndarray:
        """(3,) the action of an agent missing from ``step``'s dict: stay."""
        return np.zeros(3)


class Delta(ActionType):
    name = "delta"


class Ball(ActionType):
    name = "ball"

    def displacement(self, actions: np.ndarray) -> np.ndarray:
        return cube_to_ball(actions)

    def toward(self, target: np.ndarray) -> np.ndarray:
        return ball_to_cube(self._straight(target))


ACTIONS = {t.name: t for t in (Delta, Ball)}


def action_type(env: Any) -> ActionType:
    """The :class:`ActionType` of ``env.config.action``."""
    name = env.config.action
    if name not in ACTIONS:
        raise TwinError(f"planning.action = {name!r} is not an action map; use one of {', '.join(ACTIONS)}")
    return ACTIONS[name](env)


__all__ = ["ACTIONS", "ActionType", "Ball", "Delta", "action_type", "ball_to_cube", "cube_to_ball"]
