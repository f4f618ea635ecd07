"""Multi-UAV planning: the PettingZoo env on the twin, the adaptive reward, MADDPG(-PIS), SAC, MADDPG-BO.

Layout (PettingZoo MPE's world / scenario / env split):

- :mod:`world`    UAV poses, flight dynamics, the traffic replay window (no rewards);
- :mod:`energy`   rotary-wing propulsion power (Zeng, Xu & Zhang 2019);
- :mod:`reward`   the five normalised Phi terms and the WeightNet;
- :mod:`env`      ``UavCoverageEnv`` (ParallelEnv) wiring world, radio, coverage and reward;
- :mod:`buffer`, :mod:`maddpg`, :mod:`sac`, :mod:`bo`, :mod:`baselines`  the planners;
- :mod:`rollout`  one traced episode of any planner (what the recorder and the viewer draw);
- :mod:`train`, :mod:`evaluate`, :mod:`report`  runs, metrics and reports (the CLI: twin.cli.planning).

:class:`PlanningConfig` is the ``[planning]`` section of a scenario file (defined in
:mod:`twin.config` with the other sections), with one sub-table per owner of the learners' keys:
``[planning.training]`` (every learner's), ``[planning.maddpg]``, ``[planning.sac]`` and
``[planning.bo]``; :func:`planning_config` validates overrides of it, ``--set maddpg.policy_delay=3``
or, a bare name being unique, ``--set policy_delay=3``.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from typing import Any

from twin.config import PLANNING_SECTIONS, PlanningConfig, _build, check_planning, to_dict
from twin.errors import TwinError, shown
from twin.tomlfile import scan

TERMS = ("thr", "cov", "bal", "energy", "coll")
"""The reward components, in the order of every (5,) Phi / omega vector."""


def _fields(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


OWN_KEYS = tuple(k for k in _fields(PlanningConfig) if k not in PLANNING_SECTIONS)
"""``[planning]``'s own keys (episode, observation, action, reward, runs)."""
SECTION_KEYS = {s: _fields(typing.get_type_hints(PlanningConfig)[s]) for s in PLANNING_SECTIONS}
"""Each sub-table's keys; a key's bare name is unique across them and ``[planning]``'s own (tested),
so ``--set gamma=0.9`` means ``--set training.gamma=0.9``."""


def section_of(key: str, origin: str = "--set") -> tuple[str | None, str]:
    """(sub-table or None for ``[planning]``'s own, field) of a ``--set`` key: ``maddpg.policy_delay``,
    or a bare name that one table holds."""
    head, dot, tail = key.partition(".")
    if dot:
        if head not in SECTION_KEYS:
            raise TwinError(f"{origin}: unknown section {shown(head)} in {shown(key)}; the sections of [planning] "
                            f"are {', '.join(PLANNING_SECTIONS)}")
        if tail not in SECTION_KEYS[head]:
            raise TwinError(f"{origin}: unknown key {shown(key)}; [planning.{head}] holds "
                            f"{', '.join(SECTION_KEYS[head])}")
        return head, tail
    if key in OWN_KEYS:
        return None, key
    owners = [s for s, keys in SECTION_KEYS.items() if key in keys]
    if owners:
        return owners[0], key
    raise TwinError(f"{origin}: unknown key {shown(key)}; known keys: {', '.join(OWN_KEYS)}, and "
                    + "; ".join(f"{s}.{{{', '.join(k)}}}" for s, k in SECTION_KEYS.items()))


def value_of(cfg: PlanningConfig, key: str) -> Any:
    """The value ``cfg`` holds for a ``--set`` key (``maddpg.actor`` or ``actor``)."""
    section, name = section_of(key)
    return getattr(cfg if section is None else getattr(cfg, section), name)


def nest(data: dict[str, Any], origin: str = "--set") -> dict[str, Any]:
    """``data`` in the nested form of ``[planning]``: sub-tables as dicts, and every dotted or bare
    key of a sub-table (``--set``'s forms) moved into its table, in order (a later entry wins)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in PLANNING_SECTIONS and isinstance(value, dict):
            out[key] = {**out.get(key, {}), **value}
            continue
        section, name = section_of(key, origin)
        if section is None:
            out[name] = value
        else:
            out[section] = {**out.get(section, {}), name: value}
    return out


def planning_config(data: dict[str, Any] | None = None, *, origin: str = "planning", **kwargs: Any) -> PlanningConfig:
    """A validated PlanningConfig from plain data (a ``[planning]`` table, its sub-tables nested or
    named by ``--set``'s dotted or bare keys) and/or keyword overrides (bare keys).

    Unknown keys, wrong types and out-of-range values raise TwinError naming the key.
    """
    merged = nest({**(data or {}), **kwargs}, origin)
    cfg = _build(PlanningConfig, merged, origin)
    check_planning(cfg, origin)
    return cfg


def config_dict(cfg: PlanningConfig, sections: tuple[str, ...] | None = None) -> dict[str, Any]:
    """The config as plain data (what run.json stores): ``[planning]``'s own keys and the sub-tables
    in ``sections`` (every one when None; an algorithm's: ``twin.planning.algos.Algo.sections``)."""
    d = to_dict(cfg)
    return d if sections is None else {k: v for k, v in d.items() if k not in PLANNING_SECTIONS or k in sections}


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
    """A validated copy of ``cfg`` with some fields changed (bare keys, as ``--set``'s)."""
    return planning_config(to_dict(cfg), **kwargs)


__all__ = ["OWN_KEYS", "SECTION_KEYS", "TERMS", "PlanningConfig", "config_dict", "nest", "parse_overrides",
           "planning_config", "replace_config", "section_of", "value_of"]
