"""Finding and running eclipse-sumo's binaries and Python tools (no side effects at import)."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from pathlib import Path

from twin.errors import TwinError


@functools.cache
def sumo_home() -> Path:
    """SUMO_HOME from the eclipse-sumo wheel, else from the environment."""
    try:
        import sumo  # the eclipse-sumo wheel

        return Path(sumo.SUMO_HOME)
    except ImportError:
        env = os.environ.get("SUMO_HOME")
        if env and Path(env).is_dir():
            return Path(env)
    raise TwinError("SUMO is not installed; run 'pip install eclipse-sumo libsumo sumolib' (or set SUMO_HOME)")


def sumo_version() -> str:
    try:
        from importlib.metadata import version

        return version("eclipse-sumo")
    except Exception:  # noqa: BLE001 - a version string is informational only
        return "unknown"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["SUMO_HOME"] = str(sumo_home())
    return env


def run_tool(name: str, args: list[str], *, python_tool: bool = False, timeout_s: float = 600,
             cwd: Path | None = None) -> str:
    """Run a SUMO binary (``netgenerate``) or tool script (``randomTrips.py``); raise TwinError on failure."""
    home = sumo_home()
    if python_tool:
        script = home / "tools" / name
        cmd = [sys.executable, str(script), *args]
    else:
        exe = home / "bin" / name
        if not exe.exists():
            raise TwinError(f"SUMO binary {exe} is missing; reinstall with 'pip install --force-reinstall eclipse-sumo'")
        cmd = [str(exe), *args]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=timeout_s,
                             check=False, cwd=cwd)
    except FileNotFoundError:
        raise TwinError(f"cannot run {cmd[0]}; reinstall with 'pip install --force-reinstall eclipse-sumo'") from None
    except subprocess.TimeoutExpired:
        raise TwinError(f"{name} ran longer than {timeout_s:.0f} s; make the scenario smaller") from None
    if res.returncode != 0:
        lines = [ln for ln in (res.stderr + res.stdout).splitlines() if ln.strip()]
        errs = [ln for ln in lines if "rror" in ln] or lines[-1:] or ["no output"]
        raise TwinError(f"{name} failed: {errs[0].strip()[:300]}; check the scenario's network and demand settings")
    return res.stdout
