"""twin train | evaluate | report: the planning command line."""

from __future__ import annotations

import argparse
import signal
from pathlib import Path
from typing import Any

from twin.cli.args import SEED, THREADS, check_out_dir, int_range
from twin.cli.common import add_cache_arg, emit_result, open_scenario
from twin.errors import TwinError
from twin.planning import parse_overrides
from twin.planning.algos import NAMES as ALGOS
from twin.planning.preset import names as preset_names


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a multi-UAV planner on a scenario (maddpg-pis, maddpg, sac, maddpg-bo)")
    p.add_argument("scenario", help="a scenario name (see 'twin scenarios') or a .toml path")
    p.add_argument("--algo", required=True, help="one of " + ", ".join(ALGOS))
    p.add_argument("--episodes", type=int_range(1, 10_000_000, "a number of episodes"), required=True, help="episodes in total (a resumed run counts its own)")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--out", required=True, help="run folder (metrics.jsonl, checkpoints/)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="planning config override, e.g. --set episode_steps=20 (repeatable; new runs only)")
    p.add_argument("--preset", default=None, metavar="NAME",
                   help="a named set of planning keys, applied under --set (new runs only): "
                        + ", ".join(preset_names()) + " (twin/planning/presets/NAME.toml)")
    p.add_argument("--threads", type=THREADS, default=1, help="torch threads (default 1)")
    add_cache_arg(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="evaluate a trained run on held-out traffic windows")
    p.add_argument("run", help="a run folder written by 'twin train'")
    p.add_argument("--episodes", type=int_range(1, 100_000, "a number of episodes"), default=10,
                   help="evaluation episodes (windows)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--scenario", default=None, help="the scenario (default: the one recorded in run.json)")
    p.add_argument("--coverage", choices=("pis", "fa", "snapshot"), default=None,
                   help="score the policy under this coverage check instead of its own (written to "
                        "evaluation-<coverage>.json)")
    p.add_argument("--split", choices=("eval", "train"), default="eval",
                   help="eval: windows over the held-out traffic (default); train: over the run's own training "
                        "traffic, to see how far the held-out figures fall from it (written to evaluation-train.json)")
    add_cache_arg(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("report", help="Performance Comparison table and Fig. 3 from run folders")
    p.add_argument("runs", nargs="+", help="run folders")
    p.add_argument("--out", required=True, help="folder for the table (md, csv) and the PNGs")
    p.set_defaults(func=cmd_report)


def cmd_train(args: argparse.Namespace) -> int:
    import torch

    from twin.planning import config_dict, planning_config
    from twin.planning.train import Trainer, check_algo, check_budget

    check_algo(args.algo)
    if args.episodes <= 0:
        raise TwinError(f"--episodes {args.episodes} must be a positive integer; ask for at least 1 episode")
    if args.threads <= 0:
        raise TwinError(f"--threads {args.threads} must be at least 1; give a positive number of threads")
    if (args.set or args.preset) and args.resume:
        raise TwinError("--set and --preset apply to new runs only; a resumed run keeps its run.json config")
    overrides = parse_overrides(args.set)
    if args.preset is not None:
        from twin.planning import preset

        overrides = {**preset.load(args.preset), **overrides}
    check_out_dir(args.out)
    from twin.config import load_config
    from twin.scenario import resolve

    # everything that can be checked on the scenario file is, before its bundle is built: the
    # scenario's [planning] section with the --set overrides, the episode against the traffic, and
    # (a resume) the run folder against the world
    cfg = load_config(resolve(args.scenario))
    config = planning_config({**config_dict(cfg.planning), **overrides}, origin="--set")
    if args.resume:
        from twin.planning.train import RunDir

        rd = RunDir(args.out)
        run = rd.read_run()
        if run["scenario"] == cfg.name:  # (another name is refused by the trainer, naming both)
            rd.check_world(run, cfg)
    else:
        check_budget(args.algo, args.episodes, config)
        check_episode_fits(cfg, config)
    torch.set_num_threads(args.threads)
    scn, _ = open_scenario(args.scenario, args.cache_dir)
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    # a live bar on a terminal only: elsewhere its last frame would stand beside an error line
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TimeRemainingColumn(), TextColumn("{task.fields[live]}"), console=console,
                  disable=not console.is_terminal) as bar:
        task = bar.add_task(f"{args.algo}", total=args.episodes, live="")

        def on_episode(rec: dict[str, Any], total: int) -> None:
            live = (f"R {rec['reward']:.2f}  thr {rec['throughput_mbps']:.0f} Mbps  URLLC {rec['urllc_cr']:.1f}%  "
                    f"eMBB {rec['embb_cr']:.1f}%  E {rec['energy_kj']:.0f} kJ  J {rec['jain']:.2f}")
            bar.update(task, completed=rec["episode"], live=live)

        ref = str(Path(args.scenario).resolve()) if Path(args.scenario).is_file() else args.scenario
        trainer = Trainer(scn, args.algo, episodes=args.episodes, seed=args.seed, out=args.out, resume=args.resume,
                          config=config, on_episode=on_episode, on_status=lambda m: console.log(m),
                          scenario_ref=ref)
        bar.update(task, completed=trainer.done)
        result = trainer.run()
    if result.interrupted:
        print(f"interrupted: checkpoint written at episode {result.episodes_done} ({result.checkpoint}); "
              f"continue with --resume", flush=True)
        return 128 + (trainer.stop_signal or signal.SIGINT)
    print(f"trained {args.algo}: {result.episodes_done} episodes in {result.wall_s:.1f} s; "
          f"last checkpoint {result.checkpoint}; metrics in {Path(args.out) / 'metrics.jsonl'}")
    return 0


def check_episode_fits(cfg: Any, config: Any) -> None:
    """An episode of ``config.episode_steps`` decisions within the training part of the traffic that
    ``cfg`` records (what twin.planning.world checks on the built traffic, here from the file)."""
    need_s = (config.episode_steps + 1) * cfg.uavs.decision_interval_s
    span_s = config.train_fraction * cfg.demand.duration_s
    if need_s > span_s + cfg.uavs.decision_interval_s:
        raise TwinError(f"an episode of {config.episode_steps} decision steps needs {need_s:.0f} s of traffic but "
                        f"the train part has about {span_s:.0f} s; lower planning.episode_steps (--set "
                        "episode_steps=...) or record longer traffic (demand.duration_s)")


def cmd_evaluate(args: argparse.Namespace) -> int:
    from twin.planning.evaluate import evaluate
    from twin.planning.train import RunDir

    run = RunDir(args.run).read_run()
    ref = args.scenario or run.get("scenario_ref") or run["scenario"]
    if not isinstance(ref, str) or not ref:
        raise TwinError(f"{args.run}: run.json names no scenario; pass --scenario NAME")
    scn, _ = open_scenario(ref, args.cache_dir, quiet=args.json)
    result = evaluate(args.run, scn, episodes=args.episodes, coverage=args.coverage, split=args.split)
    emit_result(result, args.json)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from twin.planning.report import report

    check_out_dir(args.out)
    files = report(args.runs, args.out)
    for f in files:
        print(f)
    return 0
