"""Named planning presets: a few ``[planning]`` keys that belong together, one TOML file each.

``twin train ... --preset NAME`` applies ``twin/planning/presets/NAME.toml`` over the scenario's
``[planning]`` section and under ``--set`` (the file's ``[maddpg]`` table is ``[planning.maddpg]``); the run's ``run.json`` records the resulting config,
so a run never depends on the preset file again. Each file's comments say what it is for.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from twin.errors import TwinError

PRESETS_DIR = Path(__file__).with_name("presets")


def names() -> tuple[str, ...]:
    """The presets shipped with the package, sorted."""
    return tuple(sorted(p.stem for p in PRESETS_DIR.glob("*.toml")))


def load(name: str) -> dict[str, Any]:
    """The planning keys of preset ``name`` as ``--set`` keys (a sub-table's as ``maddpg.actor``);
    TwinError naming the presets for an unknown name."""
    path = PRESETS_DIR / f"{name}.toml"
    if not name or "/" in name or not path.is_file():
        raise TwinError(f"unknown preset {name!r}; use one of {', '.join(names())}")
    out: dict[str, Any] = {}
    for key, value in tomllib.loads(path.read_text()).items():
        if isinstance(value, dict):  # [maddpg] in the file is [planning.maddpg]
            out.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out


def as_sets(name: str) -> tuple[str, ...]:
    """Preset ``name`` as ``KEY=VALUE`` items (``--set``'s form: the ladder's runs take these)."""

    def text(v: Any) -> str:
        return ("true" if v else "false") if isinstance(v, bool) else (f'"{v}"' if isinstance(v, str) else repr(v))

    return tuple(f"{k}={text(v)}" for k, v in load(name).items())


__all__ = ["PRESETS_DIR", "as_sets", "load", "names"]
