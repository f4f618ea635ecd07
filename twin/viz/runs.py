"""What the viz commands accept besides a scenario name: run folders (with a policy) and .rrd files."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinError

RRD_MAGIC = b"RRF2"
POLICY_PATTERNS = ("*.pt", "*.pth", "policy*", "actor*", "checkpoint*")


def check_rrd(path: str | Path) -> Path:
    """``path`` as an existing, readable .rrd file; TwinError naming the problem otherwise."""
    p = Path(path)
    if not p.is_file():
        raise TwinError(f"{p}: no such recording; check the path or make one with 'twin record NAME --out {p.name}'")
    with p.open("rb") as fh:
        head = fh.read(4)
    if head != RRD_MAGIC:
        raise TwinError(f"{p}: not a rerun recording (corrupt or another format); record it again with 'twin record'")
    return p


def rrd_hint(path: Path) -> str:
    """How to open a recording in Rerun."""
    return (f"{path} is a Rerun recording: open it with 'rerun {path}' (the rerun-sdk's viewer, 0.41), "
            f"or in a browser with 'rerun {path} --web-viewer'; check it with 'rerun rrd verify {path}'")


def _planning() -> Any:
    try:
        return importlib.import_module("twin.planning")
    except ImportError:
        raise TwinError("this install has no twin.planning, so it cannot fly a trained policy; "
                        "drop --policy to use the heuristic UAVs") from None


def check_run_dir(path: str | Path) -> Path:
    """``path`` as a run folder holding a policy; TwinError naming the problem otherwise."""
    p = Path(path)
    if not p.exists():
        raise TwinError(f"{p}: no such run folder; give a folder written by 'twin train' or a scenario name")
    if not p.is_dir():
        raise TwinError(f"{p}: not a run folder; give a folder written by 'twin train' or a scenario name")
    if not any(any(p.glob(pat)) for pat in POLICY_PATTERNS):
        raise TwinError(f"{p}: this run folder holds no policy (no checkpoint); train one with 'twin train' "
                        "or drop --policy to use the heuristic UAVs")
    return p


class PolicyPilot:
    """UAVs flown by a policy trained with twin.planning (loaded from its run folder)."""

    def __init__(self, run_dir: str | Path, scenario: Any) -> None:
        self.run_dir = check_run_dir(run_dir)
        planning = _planning()
        loader = getattr(planning, "load_pilot", None)
        if loader is None:
            raise TwinError("twin.planning offers no load_pilot(run_dir, scenario) yet; drop --policy to use "
                            "the heuristic UAVs")
        try:
            self._impl = loader(self.run_dir, scenario)
        except (OSError, ValueError, KeyError, RuntimeError) as e:
            raise TwinError(f"{self.run_dir}: cannot load its policy ({e}); retrain with 'twin train'") from None
        self.name = f"policy {self.run_dir.name}"

    def reset(self, scenario: Any) -> np.ndarray:
        return np.asarray(self._impl.reset(scenario), dtype=np.float64)

    def act(self, t_s: float, uavs: np.ndarray, users_xy: np.ndarray, user_class: np.ndarray) -> np.ndarray:
        return np.asarray(self._impl.act(t_s, uavs, users_xy, user_class), dtype=np.float64)


def run_scenario_name(run_dir: Path) -> str | None:
    """The scenario a run folder was trained on, when it says so (run.json / config.json)."""
    import json

    for name in ("run.json", "config.json", "manifest.json"):
        f = run_dir / name
        if f.is_file():
            try:
                d = json.loads(f.read_text())
            except ValueError:
                raise TwinError(f"{f}: damaged run file; retrain with 'twin train'") from None
            s = d.get("scenario") if isinstance(d, dict) else None
            if isinstance(s, dict):
                s = s.get("name")
            if isinstance(s, str):
                return s
    return None
