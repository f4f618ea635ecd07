"""`twin demo` stage: record a short .rrd of the scenario and verify it with `rerun rrd verify`."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

from twin.errors import TwinError


def verify_rrd(path: str | Path, timeout_s: float = 120.0) -> str:
    """Run ``rerun rrd verify`` on ``path``; returns its last line, TwinError if it rejects the file."""
    exe = shutil.which("rerun")
    if exe is None:
        raise TwinError("the 'rerun' command is not on PATH; install rerun-sdk (it ships the CLI) to verify .rrd files")
    try:
        r = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=timeout_s)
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
            "verify": verdict, "open_with": f"rerun {out}"}
