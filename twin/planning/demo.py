"""`twin demo` stage: a very short MADDPG-PIS training, its evaluation on held-out traffic, the report."""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any


def demo_config(quick: bool) -> tuple[int, Any]:
    """(episodes, PlanningConfig) of the demo's training: 30 episodes of 10 steps (3 of 5 quick)."""
    from twin.planning import planning_config, replace_config
    from twin.planning.train import planned_updates

    episodes, steps = (3, 5) if quick else (30, 10)
    config = planning_config(episode_steps=steps, warmup_steps=2 * steps, batch_size=32, checkpoint_every=episodes)
    # the default 500 critic-only updates are sized for 50 000 transitions: in a demo of a few hundred
    # the actor would never take a step, so the critic gets the first quarter of the updates alone
    return episodes, replace_config(config, critic_warmup_updates=planned_updates(episodes, config) // 4)


def demo_stage(scenario: Any, out_dir: Path, quick: bool) -> dict:
    """Train MADDPG-PIS briefly into out_dir/planning/run, evaluate it, write the report (< 1 min)."""
    import torch

    from twin.planning.evaluate import evaluate
    from twin.planning.report import report
    from twin.planning.train import train

    torch.set_num_threads(1)
    root = Path(out_dir) / "planning"
    run = root / "run"
    shutil.rmtree(root, ignore_errors=True)  # the demo's own folder, rewritten each time
    episodes, config = demo_config(quick)
    steps = config.episode_steps
    t0 = time.perf_counter()
    result = train(scenario, "maddpg-pis", episodes=episodes, seed=0, out=run, config=config)
    train_s = time.perf_counter() - t0
    ev = evaluate(run, scenario, episodes=2)
    files = report([run], root / "report")
    return {
        "algo": "maddpg-pis", "episodes": result.episodes_done, "episode_steps": steps,
        "train_s": round(train_s, 2), "throughput_mbps": ev["throughput_mbps"], "urllc_cr": ev["urllc_cr"],
        "embb_cr": ev["embb_cr"], "energy_kj": ev["energy_kj"], "jain": ev["jain"],
        "coverage_gap": ev["coverage_gap"], "run": str(run), "report": str(files[0]),
    }
