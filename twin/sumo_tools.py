"""Finding and running eclipse-sumo's binaries and Python tools (no side effects at import)."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
from pathlib import Path

from twin import child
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
    """Run a SUMO binary (``netgenerate``) or tool script (``randomTrips.py``); raise TwinError on failure.

    The tool dies with this process and may take at most :func:`twin.child.memory_limit` bytes."""
    limit = child.memory_limit()
    home = sumo_home()
    if python_tool:
        script = home / "tools" / name
        cmd = [sys.executable, "-P", "-c", child.TOOL_RUNNER, str(script), *args]
    else:
        exe = home / "bin" / name
        if not exe.exists():
            raise TwinError(f"SUMO binary {exe} is missing; reinstall with 'pip install --force-reinstall eclipse-sumo'")
        cmd = [str(exe), *args]
    try:
        # its own process group: on any way out (an error, Ctrl-C, SIGTERM) the tool and whatever it
        # started itself (randomTrips.py runs duarouter) are stopped together; on SIGKILL, which
        # leaves no way out, PR_SET_PDEATHSIG stops them (twin.child)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
                                cwd=cwd, start_new_session=True, preexec_fn=child.die_with_parent(limit))
    except FileNotFoundError:
        raise TwinError(f"cannot run {cmd[0]}; reinstall with 'pip install --force-reinstall eclipse-sumo'") from None
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _kill_group(proc)
        raise TwinError(f"{name} ran longer than {timeout_s:.0f} s; make the scenario smaller") from None
    except BaseException:
        _kill_group(proc)
        raise
    res = subprocess.CompletedProcess(cmd, proc.returncode, out, err)
    if res.returncode != 0 and _out_of_memory(res):
        raise TwinError(f"{name} ran out of memory (a SUMO tool may take {limit / 1024**3:.1f} GiB); make the "
                        "scenario smaller (longer demand periods, a shorter window or a smaller area)")
    if res.returncode != 0:
        lines = [ln for ln in (res.stderr + res.stdout).splitlines() if ln.strip()]
        errs = [ln for ln in lines if "rror" in ln] or lines[-1:] or ["no output"]
        raise TwinError(f"{name} failed: {errs[0].strip()[:300]}; check the scenario's network and demand settings")
    return res.stdout


def _out_of_memory(res: subprocess.CompletedProcess) -> bool:
    text = (res.stderr or "")[-4000:] + (res.stdout or "")[-2000:]
    return any(m in text for m in ("MemoryError", "bad_alloc", "Cannot allocate memory", "out of memory"))


def _kill_group(proc: subprocess.Popen) -> None:
    """Stop a tool started by :func:`run_tool` and its own children; wait for it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()
    for f in (proc.stdout, proc.stderr):
        if f is not None:
            f.close()
