"""`twin experiment curve`: a learning curve, held-out URLLC CR against env steps, for one run.

One ``twin train`` run (``OUT/train``) is trained in legs: to each milestone of ``MILESTONES``
env steps (up to ``--steps``), then its latest checkpoint is scored on the held-out windows
(:func:`twin.planning.evaluate.evaluate_policy`, ``EVAL_EPISODES`` windows, without the ceiling's
integer programs) and the row is appended to ``OUT/curve.json``. A leg resumes the run, and a
resumed run replays exactly what an uninterrupted one does (the exploration schedule is fixed in
episodes, the random streams per episode), so the curve is the curve of one long run; a curve run
again skips its finished milestones and continues the run from its last checkpoint.

``python -m twin.experiments.curve FIG.png OUT... [--ref NAME=PERCENT]...`` draws the curves of one or
more such folders, with reference figures (a rule's, a planner's) as horizontal lines.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from twin.atomic import write_bytes
from twin.errors import TwinError

MILESTONES = (12_500, 25_000, 50_000, 100_000, 200_000, 400_000, 800_000, 1_500_000)
"""Env steps at which the curve scores the run: doubling from rung 6's 500 episodes x 25 steps,
past the paper's 50 000 (2000 episodes), to openai/maddpg's 60 000 x 25 = 1.5 M."""
EVAL_EPISODES = 10
"""Held-out windows per point, as the ladder's (twin.experiments.ladder.EVAL_EPISODES)."""
KEYS = ("urllc_cr", "urllc_cr_continuous", "embb_cr", "jain", "reward", "utility", "rule_share")
"""Each point's figures (twin.planning.evaluate; ``rule_share`` only for a scoring actor)."""


def milestones(steps: int, episode_steps: int) -> list[int]:
    """The episode counts of the curve's points: ``MILESTONES`` below ``steps``, then ``steps``."""
    if steps < episode_steps:
        raise TwinError(f"--steps {steps} is less than one episode of {episode_steps} steps; ask for more steps")
    eps = [m // episode_steps for m in MILESTONES if m < steps] + [steps // episode_steps]
    return sorted(set(e for e in eps if e > 0))


def spec_of(scenario: str, algo: str, seed: int, planning: dict[str, Any]) -> dict[str, Any]:
    return {"scenario": scenario, "algo": algo, "seed": seed, "planning": planning}


def read_curve(out: Path) -> dict[str, Any] | None:
    path = out / "curve.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or not isinstance(data.get("rows"), list):
            raise ValueError
        return data
    except (ValueError, UnicodeDecodeError):
        raise TwinError(f"{path} is damaged; remove it (the run in {out / 'train'} is kept) and run the curve "
                        "again") from None


def run(scenario: Any, algo: str, *, seed: int, out: str | Path, steps: int, planning: dict[str, Any],
        cache_ref: str, eval_episodes: int = EVAL_EPISODES, points: list[int] | None = None,
        say: Any = print) -> dict[str, Any]:
    """Train ``algo`` (``planning`` over the scenario's section) to each milestone up to ``steps``
    env steps (or to each of ``points`` episodes) in ``out/train``, scoring each on the held-out
    windows; returns the curve."""
    import dataclasses

    from twin.planning import planning_config
    from twin.planning.evaluate import evaluate_policy, load_policy
    from twin.planning.train import Trainer, check_budget

    out = Path(out)
    config = planning_config({**dataclasses.asdict(scenario.config.planning), **planning}, origin="--set")
    spec = spec_of(scenario.config.name, algo, seed, planning)
    curve = read_curve(out)
    if curve is None:
        if out.exists() and any(out.iterdir()):
            raise TwinError(f"{out} is not empty and holds no curve; choose an empty or new --out")
        curve = {"spec": spec, "rows": []}
    elif curve.get("spec") != spec:
        raise TwinError(f"{out} holds the curve of {curve.get('spec')}, not of this run; choose another --out")
    points = sorted(points) if points else milestones(steps, config.episode_steps)
    try:
        check_budget(algo, points[0], config)
    except TwinError as e:
        raise TwinError(f"the curve's first point, {points[0]} episodes of {config.episode_steps} steps, is refused; "
                        f"{e}") from None
    done = {r["episodes"] for r in curve["rows"]}
    for episodes in points:
        if episodes in done:
            continue
        t0 = time.perf_counter()
        trainer = Trainer(scenario, algo, episodes=episodes, seed=seed, out=out / "train",
                          resume=(out / "train" / "run.json").is_file(), config=config, scenario_ref=cache_ref)
        result = trainer.run()
        if result.interrupted:
            raise TwinError(f"training interrupted at episode {result.episodes_done} (checkpoint written); run the "
                            "same command again to continue the curve")
        train_s = time.perf_counter() - t0
        _, env, agent, weights, ckpt = load_policy(out / "train", scenario)
        metrics = evaluate_policy(env, agent, weights, eval_episodes, bound=False)
        row = {"episodes": episodes, "env_steps": episodes * config.episode_steps, "checkpoint": ckpt.name,
               **{k: round(float(metrics[k]), 4) for k in KEYS if k in metrics},
               "train_s": round(train_s, 1),
               "eval_s": round(time.perf_counter() - t0 - train_s, 1)}
        curve["rows"].append(row)
        write_bytes(out / "curve.json", json.dumps(curve, indent=1).encode())
        say(f"{episodes * config.episode_steps:>9} steps: URLLC CR {row['urllc_cr']:.2f} % "
            f"(continuous {row['urllc_cr_continuous']:.2f} %), trained {train_s:.0f} s")
    return curve


def figure(path: str | Path, folders: list[str | Path], refs: dict[str, float] | None = None,
           labels: dict[str, str] | None = None) -> Path:
    """Held-out URLLC CR against env steps (log axis) for each curve folder, the paper's budget
    marked, and ``refs`` (name -> URLLC CR %, e.g. a rule's) as horizontal lines. A folder's line
    is named ``labels[folder]``, else by its algorithm, settings and seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for folder in folders:
        curve = read_curve(Path(folder))
        if curve is None:
            raise TwinError(f"{folder} holds no curve.json; run twin experiment curve --out {folder} first")
        rows = sorted(curve["rows"], key=lambda r: r["env_steps"])
        s = curve["spec"]
        label = (labels or {}).get(str(folder)) or \
            f"{s['algo']}{' ' + ','.join(f'{k}={v}' for k, v in s['planning'].items()) if s['planning'] else ''}" \
            f" s{s['seed']}"
        ax.plot([r["env_steps"] for r in rows], [r["urllc_cr"] for r in rows], marker="o", label=label[:60])
    for k, (name, value) in enumerate((refs or {}).items()):
        colour = f"C{(len(folders) + k) % 10}"  # past the curves' own colours
        ax.axhline(value, color=colour, ls="--", lw=1)
        ax.text(0.01, value, f"{name} {value:.1f} %", color=colour, fontsize=8, va="bottom",
                transform=ax.get_yaxis_transform())
    ax.axvline(50_000, color="grey", ls=":", lw=1)
    ax.text(50_000, 0.01, " paper's 2000 episodes", color="grey", fontsize=8, va="bottom",
            transform=ax.get_xaxis_transform())
    ax.set_xscale("log")
    ax.set_xlim(MILESTONES[0] / 1.5, MILESTONES[-1] * 1.5)  # the whole budget, however far the runs are
    ax.set_xlabel("env steps (episodes x 25)")
    ax.set_ylabel("held-out URLLC CR [%] (10 windows)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str]) -> int:
    """``FIG.png CURVE_DIR [--label NAME]... [--ref NAME=PERCENT]...`` (``--label``: the line's name
    for the folder before it)."""
    folders, refs, labels, rest = [], {}, {}, list(argv[1:])
    while rest:
        item = rest.pop(0)
        if item == "--label" and rest:
            if not folders:
                sys.exit("twin: error: --label names the curve folder before it; put it after CURVE_DIR")
            labels[folders[-1]] = rest.pop(0)
        elif item == "--ref" and rest:
            name, _, value = rest.pop(0).partition("=")
            try:
                refs[name] = float(value)
            except ValueError:
                sys.exit(f"twin: error: --ref {name}={value}: not NAME=PERCENT; write e.g. --ref 'probe rule=32.95'")
        else:
            folders.append(item)
    if not argv or not folders:
        sys.exit("usage: python -m twin.experiments.curve FIG.png CURVE_DIR [--label NAME]... [--ref NAME=PERCENT]...")
    try:
        print(figure(argv[0], folders, refs, labels))
    except TwinError as e:
        sys.exit(f"twin: error: {e}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
