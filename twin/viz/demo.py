"""`twin demo` stage: record a short .rrd of the scenario and verify it with `rerun rrd verify`."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from twin import child
from twin.errors import TwinError


def rerun_command() -> list[str]:
    """The rerun CLI of this interpreter's rerun-sdk (its wheel ships the binary in ``rerun_cli``),
    not whichever ``rerun`` PATH finds first: twin run by a venv's full path, the venv not
    activated, has no ``rerun`` on PATH."""
    try:
        import rerun_cli
    except ImportError:
        exe = shutil.which("rerun")
        if exe is None:
            raise TwinError("the rerun CLI is missing; install rerun-sdk (it ships the CLI) to verify .rrd "
                            "files") from None
        return [exe]
    exe = Path(rerun_cli.__file__).parent / "rerun"
    return [str(exe)] if exe.is_file() and os.access(exe, os.X_OK) else [sys.executable, "-m", "rerun_cli"]


def verify_rrd(path: str | Path, timeout_s: float = 120.0) -> str:
    """Run ``rerun rrd verify`` on ``path``; returns its last line, TwinError if it rejects the file."""
    try:
        r = subprocess.run([*rerun_command(), "rrd", "verify", str(path)], capture_output=True, text=True,
                           timeout=timeout_s, preexec_fn=child.die_with_parent())
    except subprocess.TimeoutExpired:
        raise TwinError(f"rerun rrd verify {path} took over {timeout_s:.0f} s; try a shorter recording") from None
    lines = (r.stdout + r.stderr).strip().splitlines()
    last = lines[-1] if lines else ""
    if r.returncode != 0:
        raise TwinError(f"rerun rrd verify rejected {path}: {last}; record it again with 'twin record'")
    return last


def demo_stage(scenario: Any, out_dir: Path, quick: bool) -> dict:
    """Record ``scenario`` (k-means UAVs) to out_dir/NAME.rrd, verify it, report the facts."""
    from twin.viz.episode import run_episode
    from twin.viz.recorder import record

    steps = 10 if quick else 100
    t0 = time.perf_counter()
    ep = run_episode(scenario, steps)
    out = Path(out_dir) / f"{scenario.config.name}.rrd"
    facts = record(scenario, ep, out)
    total = time.perf_counter() - t0
    verdict = verify_rrd(out)
    return {"recording": str(out), "decision_steps": facts["decision_steps"], "frames": facts["frames"],
            "record_s": round(total, 2), "size_mb": facts["size_mb"], "pilot": ep.pilot, "p_f": ep.method,
            "verify": verdict, "open_with": f"rerun {shlex.quote(str(out))}"}
