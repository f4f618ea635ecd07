"""One grid run, in its own process: train, evaluate, write result.json (the 'done' mark) atomically.

Run as ``python -m twin.experiments.job SPEC.json CACHE_DIR``; exit status 0 means result.json exists.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from twin.atomic import write_bytes
from twin.errors import TwinError
from twin.experiments.grid import Job


def run_job(job: Job, run_dir: Path, cache: str | None = None) -> dict[str, Any]:
    """Train and evaluate one job into run_dir; returns (and writes) its result."""
    import torch

    from twin.planning import planning_config
    from twin.planning.evaluate import evaluate
    from twin.planning.train import train
    from twin.scenario import load_scenario, with_interval

    torch.set_num_threads(1)
    scn = with_interval(load_scenario(job.scenario, cache=cache), job.interval_s)
    if job.coverage:
        cov = dataclasses.replace(scn.config.coverage, **job.coverage)
        scn.config = dataclasses.replace(scn.config, coverage=cov)
    config = planning_config({**dataclasses.asdict(scn.config.planning), **job.planning}, origin=job.id)
    ref = str(Path(job.scenario).resolve()) if Path(job.scenario).is_file() else job.scenario  # as twin train's
    t0 = time.perf_counter()
    train(scn, job.algo, episodes=job.episodes, seed=job.seed, out=run_dir / "train",
          resume=(run_dir / "train" / "run.json").is_file(), config=config, scenario_ref=ref)
    train_s = time.perf_counter() - t0
    metrics = evaluate(run_dir / "train", scn, episodes=job.eval_episodes, coverage=job.eval_coverage)
    result = {"job": job.to_dict(), "id": job.id, "metrics": metrics, "train_s": train_s,
              "eval_s": time.perf_counter() - t0 - train_s}
    write_bytes(run_dir / "result.json", json.dumps(result, indent=2).encode())
    return result


def main(argv: list[str]) -> int:
    spec, cache = Path(argv[0]), (argv[1] if len(argv) > 1 and argv[1] else None)
    job = Job.from_dict(json.loads(spec.read_text()))
    try:
        run_job(job, spec.parent, cache)
    except TwinError as e:
        print(f"twin: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
