"""Running a grid of jobs in parallel: local worker processes, or tasks on a Ray cluster.

Every job writes its own run folder ``OUT/runs/<job id>/``; ``result.json`` there marks it done,
so a restarted grid never redoes a finished run. A job whose worker dies (killed, crashed) is
retried once; if it fails again, or fails with a TwinError (exit 2: retrying cannot help), it is
reported as failed and the rest of the grid goes on.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twin import child
from twin.atomic import write_bytes
from twin.errors import TwinError
from twin.experiments.grid import Job, grid_digest

log = logging.getLogger(__name__)


@dataclass
class Outcome:
    job: Job
    status: str  # "done" | "skipped" (already done) | "failed"
    attempts: int
    seconds: float
    error: str = ""


def prepare_out(out: Path, jobs: list[Job], resume: bool) -> None:
    """Claim ``out`` for this grid: refuse another grid's folder, and a rerun without --resume."""
    digest = grid_digest(jobs)
    grid_file = out / "grid.json"
    if grid_file.is_file():
        try:
            old = json.loads(grid_file.read_text())
            old = old.get("digest") if isinstance(old, dict) else None
        except ValueError:
            raise TwinError(f"{grid_file} is damaged; remove it or choose another --out") from None
        if old != digest:
            raise TwinError(f"{out} holds results of a different grid; choose another --out "
                            "(or the same --scenario/--budget/--seeds to resume it)")
        if not resume:
            raise TwinError(f"{out} already holds this grid's runs; add --resume to continue it")
    elif out.exists() and any(out.iterdir()) and not resume:
        raise TwinError(f"{out} is not empty and holds no grid; choose an empty or new --out")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    write_bytes(grid_file, json.dumps({"digest": digest, "jobs": [j.to_dict() for j in jobs]}, indent=1).encode())


def run_dir(out: Path, job: Job) -> Path:
    return out / "runs" / job.id


def is_done(out: Path, job: Job) -> bool:
    return (run_dir(out, job) / "result.json").is_file()


def run_local(jobs: list[Job], out: Path, *, workers: int | None = None, cache: str | None = None,
              retries: int = 1, on_event: Callable[[Outcome], None] | None = None,
              job_cmd: list[str] | None = None) -> list[Outcome]:
    """Run the jobs as separate processes, ``workers`` at a time (default: one per core)."""
    workers = max(1, workers or os.cpu_count() or 1)
    cmd = job_cmd or child.python("-m", "twin.experiments.job")
    say = on_event or (lambda o: None)
    outcomes: list[Outcome] = []
    pending: list[tuple[Job, int]] = []
    for job in jobs:
        if is_done(out, job):
            outcomes.append(Outcome(job, "skipped", 0, 0.0))
            say(outcomes[-1])
        else:
            pending.append((job, 1))
    running: list[tuple[Job, int, subprocess.Popen, float, Any]] = []
    env = child.env(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    while pending or running:
        while pending and len(running) < workers:
            job, attempt = pending.pop(0)
            rd = run_dir(out, job)
            rd.mkdir(parents=True, exist_ok=True)
            write_bytes(rd / "spec.json", json.dumps(job.to_dict(), indent=1).encode())
            logf = open(rd / f"log-{attempt}.txt", "w")  # noqa: SIM115 - closed when the job ends
            proc = subprocess.Popen([*cmd, str(rd / "spec.json"), cache or ""], stdout=logf,
                                    stderr=subprocess.STDOUT, env=env, preexec_fn=child.die_with_parent())
            running.append((job, attempt, proc, time.perf_counter(), logf))
        time.sleep(0.2)
        for item in list(running):
            job, attempt, proc, t0, logf = item
            rc = proc.poll()
            if rc is None:
                continue
            running.remove(item)
            logf.close()
            secs = time.perf_counter() - t0
            if rc == 0 and is_done(out, job):
                outcomes.append(Outcome(job, "done", attempt, secs))
            elif attempt <= retries and rc != 2:  # 2 = a TwinError: bad input, the same again
                log.warning("%s died (exit %s); retrying once", job.id, rc)
                pending.append((job, attempt + 1))
                continue
            else:
                tail = (run_dir(out, job) / f"log-{attempt}.txt").read_text(errors="replace").strip().splitlines()
                outcomes.append(Outcome(job, "failed", attempt, secs, tail[-1] if tail else f"exit {rc}"))
            say(outcomes[-1])
    return outcomes


def run_ray(jobs: list[Job], out: Path, address: str, *, cache: str | None = None, retries: int = 1,
            on_event: Callable[[Outcome], None] | None = None) -> list[Outcome]:
    """Run the jobs as tasks on the Ray cluster at ``address`` ("local" starts one here).

    Each task runs one job in a Ray worker and writes its own run folder: the folder ``out`` must
    be on a file system every node sees. A task whose worker dies is retried ``retries`` times
    by Ray; one that still fails is reported as failed.
    """
    try:
        import ray
    except ImportError:
        raise TwinError("--ray needs Ray; install it with pip install 'twin[ray]'") from None
    say = on_event or (lambda o: None)
    started_here = not ray.is_initialized()
    if started_here:
        try:
            if address == "local":
                ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        except Exception as e:  # noqa: BLE001 - ray raises many kinds of connection errors
            raise TwinError(f"cannot reach the Ray cluster at {address!r} ({str(e).splitlines()[0][:120]}); "
                            "check the address or use --ray local") from None
    task = ray.remote(num_cpus=1, max_retries=retries)(_ray_task)
    outcomes: list[Outcome] = []
    refs = {}
    for job in jobs:
        if is_done(out, job):
            outcomes.append(Outcome(job, "skipped", 0, 0.0))
            say(outcomes[-1])
            continue
        rd = run_dir(out, job)
        rd.mkdir(parents=True, exist_ok=True)
        write_bytes(rd / "spec.json", json.dumps(job.to_dict(), indent=1).encode())
        refs[task.remote(job.to_dict(), str(rd), cache)] = (job, time.perf_counter())
    try:
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            job, t0 = refs.pop(ready[0])
            try:
                ray.get(ready[0])
                outcomes.append(Outcome(job, "done", 1, time.perf_counter() - t0))
            except Exception as e:  # noqa: BLE001 - a task's failure is reported, the grid goes on
                outcomes.append(Outcome(job, "failed", 1 + retries, time.perf_counter() - t0,
                                        str(e).strip().splitlines()[-1][:300]))
            say(outcomes[-1])
    finally:
        if started_here:
            ray.shutdown()
    return outcomes


def _ray_task(job: dict[str, Any], rd: str, cache: str | None) -> str:
    import sys as _sys

    from twin.experiments.job import main

    spec = Path(rd) / "spec.json"
    rc = main([str(spec), cache or ""])
    if rc != 0:
        _sys.stderr.flush()
        raise RuntimeError(f"job {job['algo']} seed {job['seed']} failed (exit {rc})")
    return rd
