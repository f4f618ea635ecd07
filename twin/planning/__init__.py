"""Multi-UAV planning: the PettingZoo env on the twin, the adaptive reward, MADDPG(-PIS), SAC, MADDPG-BO.

Layout (PettingZoo MPE's world / scenario / env split):

- :mod:`world`    UAV poses, flight dynamics, the traffic replay window (no rewards);
- :mod:`energy`   rotary-wing propulsion power (Zeng, Xu & Zhang 2019);
- :mod:`reward`   the five normalised Phi terms and the WeightNet;
- :mod:`env`      ``UavCoverageEnv`` (ParallelEnv) wiring world, radio, coverage and reward;
- :mod:`buffer`, :mod:`maddpg`, :mod:`sac`, :mod:`bo`, :mod:`baselines`  the planners;
- :mod:`rollout`  one traced episode of any planner (what the recorder and the viewer draw);
- :mod:`train`, :mod:`evaluate`, :mod:`report`, :mod:`commands`  runs, metrics and the CLI.

:class:`PlanningConfig` is the ``[planning]`` section of a scenario file (defined in
:mod:`twin.config` with the other sections); :func:`planning_config` validates overrides of it.
"""

from __future__ import annotations

import tomllib
from typing import Any

from twin.config import PlanningConfig, _build, to_dict
from twin.errors import TwinError, shown
from twin.tomlfile import scan

TERMS = ("thr", "cov", "bal", "energy", "coll")
"""The reward components, in the order of every (5,) Phi / omega vector."""


def planning_config(data: dict[str, Any] | None = None, *, origin: str = "planning", **kwargs: Any) -> PlanningConfig:
    """A validated PlanningConfig from plain data (a ``[planning]`` TOML table) and/or keyword overrides.

    Unknown keys, wrong types and out-of-range values raise TwinError naming the key.
    """
    merged = {**(data or {}), **kwargs}
    cfg = _build(PlanningConfig, merged, origin)
    if cfg.w_thr + cfg.w_cov + cfg.w_bal + cfg.w_energy + cfg.w_coll <= 0:
        raise TwinError(f"{origin}: the fixed weights w_thr..w_coll are all 0; give at least one a positive value")
    if cfg.noise_end > cfg.noise_start:
        raise TwinError(f"{origin}: noise_end ({cfg.noise_end}) > noise_start ({cfg.noise_start}); "
                        "make the exploration noise decay")
    return cfg


def config_dict(cfg: PlanningConfig) -> dict[str, Any]:
    """The config as plain data (what run.json stores)."""
    return to_dict(cfg)


def parse_overrides(items: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """``["a=1", "b=x"]`` -> {"a": 1, "b": "x"} (``--set KEY=VALUE``: values read as TOML, bare words
    as strings); TwinError on an item without ``=``."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise TwinError(f"--set {shown(item)}: expected KEY=VALUE; write it like --set episode_steps=20")
        text = f"v = {value.strip()}"
        scan(text, f"--set {shown(item)}")
        try:
            out[key.strip()] = tomllib.loads(text)["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value.strip()
    return out


def replace_config(cfg: PlanningConfig, **kwargs: Any) -> PlanningConfig:
    """A validated copy of ``cfg`` with some fields changed."""
    return planning_config({**to_dict(cfg), **kwargs})


__all__ = ["TERMS", "PlanningConfig", "planning_config", "config_dict", "parse_overrides", "replace_config"]
