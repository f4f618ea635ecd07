"""twin experiment NAME: experiments that measure learning results, each its own subcommand.

- ``paper``: the paper's comparison and ablation as one parallel grid, written up;
- ``ladder``: the learnability ladder (:mod:`twin.experiments.ladder`);
- ``reference``: TorchRL's MADDPG beside the in-house learner (:mod:`twin.experiments.reference`);
- ``mappo``: TorchRL's MAPPO or IPPO beside the in-house learners (:mod:`twin.experiments.mappo`);
- ``curve``: one run's held-out URLLC CR against env steps (:mod:`twin.experiments.curve`).

``twin experiment NAME --help`` lists only what that experiment takes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

from twin.atomic import write_bytes
from twin.cli.args import POSITIVE, SEED, check_out_dir, int_range
from twin.cli.common import add_cache_arg, emit_result, open_scenario, strict_parser
from twin.errors import TwinError

ABOUT = {
    "paper": "the paper's comparison and ablation as one parallel grid, written up as EXPERIMENTS.md",
    "ladder": "the learnability ladder: reward sanity, then learners against climb-and-hover and k-means",
    "reference": "TorchRL's MADDPG on the coverage game, beside the in-house learner",
    "mappo": "TorchRL's MAPPO or IPPO on the coverage game, beside the in-house learners, at rung 4's env steps",
    "curve": "a learning curve: one run trained in legs to 1.5 M env steps, scored on held-out windows at each",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="run an experiment: " + ", ".join(ABOUT),
                       description="Experiments that measure learning results; 'twin experiment NAME --help' "
                                   "lists one experiment's flags.")
    names = p.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True,
                             parser_class=strict_parser(type(p)))
    for name, add in (("paper", _paper_args), ("ladder", _ladder_args), ("reference", _reference_args),
                      ("mappo", _mappo_args), ("curve", _curve_args)):
        e = names.add_parser(name, help=ABOUT[name], description=f"twin experiment {name}: {ABOUT[name]}.")
        func = add(e)
        add_cache_arg(e)
        e.set_defaults(func=func)


def _paper_args(p: argparse.ArgumentParser) -> Any:
    p.add_argument("--scenario", default="manhattan", help="main scenario (comparison + ablation)")
    p.add_argument("--second", default="braunschweig",
                   help="more scenarios for the comparison, comma-separated (default: braunschweig, real street "
                        "traffic; '' for none)")
    p.add_argument("--budget", default="small", help="small | full")
    p.add_argument("--seeds", type=int_range(1, 1000, "a number of seeds"), default=3)
    p.add_argument("--out", required=True)
    p.add_argument("--resume", action="store_true", help="continue a grid in --out (finished runs are kept)")
    p.add_argument("--workers", type=int_range(1, 1024, "a number of workers"), default=None, help="parallel runs (default: one per core)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="run as tasks on a Ray cluster ('local' starts one)")
    p.add_argument("--no-estimator-bench", action="store_true", help="skip the Var(P_f)/latency measurement")
    p.add_argument("--interval", type=float, default=None, metavar="S",
                   help="train and score every run at this decision interval [s] (a whole number of the store's "
                        "steps; the learners' episodes scaled to the same env steps)")
    return cmd_paper


def _ladder_args(p: argparse.ArgumentParser) -> Any:
    p.add_argument("--rung", type=int, default=None, help="run this rung of the ladder only (default: every rung)")
    p.add_argument("--out", default=None, help="folder of the ladder's runs (default runs/learn); a rung run "
                   "again reuses every finished run")
    p.add_argument("--jobs", type=POSITIVE, default=2, help="runs trained in parallel (default 2)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="planning config override for every rung, e.g. --set action=ball "
                        "(repeatable; give the ladder its own --out)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quick", action="store_true", help="rung 1 over 4 episodes instead of 12 (for smoke tests)")
    return cmd_ladder


def _scenario_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="manhattan", metavar="SCENARIO",
                   help="the scenario (default manhattan)")


def _reference_args(p: argparse.ArgumentParser) -> Any:
    _scenario_arg(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quick", action="store_true", help="2 training episodes per seed (for smoke tests)")
    p.add_argument("--seed", type=SEED, default=0, help="the first of the three seeds (default 0)")
    return cmd_reference


def _mappo_args(p: argparse.ArgumentParser) -> Any:
    from twin.experiments.mappo import ALGOS, STEPS

    _scenario_arg(p)
    p.add_argument("--algo", choices=ALGOS, default="mappo",
                   help="mappo (centralised critic) or ippo (decentralised critic); default mappo")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--steps", type=int_range(1, 100_000_000, "a number of env steps"), default=STEPS,
                   help=f"training env steps, in whole batches of 200 episodes (default {STEPS})")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quick", action="store_true", help="2 batches of 2 training episodes (for smoke tests)")
    return cmd_mappo


def _curve_args(p: argparse.ArgumentParser) -> Any:
    from twin.experiments.curve import MILESTONES
    from twin.planning.preset import names as preset_names

    _scenario_arg(p)
    p.add_argument("--algo", default="maddpg-pis", help="a learner (default maddpg-pis)")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--steps", type=int_range(1, 100_000_000, "a number of env steps"), default=MILESTONES[-1],
                   help=f"env steps of the last point (default {MILESTONES[-1]}); the points: "
                        + ", ".join(str(m) for m in MILESTONES) + " below it")
    p.add_argument("--out", required=True, help="the curve's folder (curve.json, train/); run again to continue")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                   help="planning config override (repeatable; part of the curve's identity)")
    p.add_argument("--preset", default=None, metavar="NAME",
                   help="a named set of planning keys under --set: " + ", ".join(preset_names()))
    p.add_argument("--json", action="store_true", help="print the curve as JSON")
    return cmd_curve


def cmd_curve(args: argparse.Namespace) -> int:
    import torch

    from twin.experiments.curve import run
    from twin.planning import parse_overrides
    from twin.planning.train import check_algo

    check_algo(args.algo)
    overrides = parse_overrides(args.sets)
    if args.preset is not None:
        from twin.planning import preset

        overrides = {**preset.load(args.preset), **overrides}
    out = check_out_dir(args.out)
    torch.set_num_threads(1)
    scn, _ = open_scenario(args.scenario, args.cache_dir, quiet=args.json)
    ref = str(Path(args.scenario).resolve()) if Path(args.scenario).is_file() else args.scenario
    curve = run(scn, args.algo, seed=args.seed, out=out, steps=args.steps, planning=overrides, cache_ref=ref,
                say=(lambda m: None) if args.json else (lambda m: print(m, flush=True)))
    if args.json:
        emit_result(curve, True)
    else:
        print(f"{len(curve['rows'])} points in {out / 'curve.json'}")
    return 0


def cmd_ladder(args: argparse.Namespace) -> int:
    from twin.experiments.ladder import run

    result = run(rung=args.rung, out=args.out, jobs=args.jobs, cache=args.cache_dir, quick=args.quick,
                 sets=tuple(args.sets))
    emit_result(result, args.json)
    return 0


def cmd_reference(args: argparse.Namespace) -> int:
    from twin.experiments.reference import run

    scn, _ = open_scenario(args.scenario, args.cache_dir, quiet=args.json)
    emit_result(run(scn, quick=args.quick, seed=args.seed), args.json)
    return 0


def cmd_mappo(args: argparse.Namespace) -> int:
    from twin.experiments.mappo import _require, run

    _require()  # before the scenario is opened (or built)
    scn, _ = open_scenario(args.scenario, args.cache_dir, quiet=args.json)
    emit_result(run(scn, algo=args.algo, seed=args.seed, steps=args.steps, quick=args.quick), args.json)
    return 0


def cmd_paper(args: argparse.Namespace) -> int:
    from twin.experiments.grid import paper_grid
    from twin.experiments.runner import prepare_out, run_local, run_ray
    from twin.scenario import resolve, with_interval

    if args.workers is not None and args.workers < 1:
        raise TwinError(f"--workers {args.workers} is not allowed; give at least 1")
    for name in _scenarios(args):
        resolve(name)  # an unknown scenario fails before anything is written
    jobs = paper_grid(args.scenario, _scenarios(args)[1:], args.budget, args.seeds, args.interval)
    out = check_out_dir(args.out)
    # build the bundles once, here, before the workers start
    from twin.coverage.predictor import train_if_missing

    for name in sorted({j.scenario for j in jobs}):
        with_interval(open_scenario(name, args.cache_dir)[0], args.interval)  # a bad interval fails here
        train_if_missing(name, args.cache_dir, announce=lambda m: print(m, flush=True))  # MADDPG-PIS's q_pred
    prepare_out(out, jobs, args.resume)
    done = [0]
    t0 = time.perf_counter()

    def say(o: Any) -> None:
        done[0] += 1
        extra = f" ({o.error})" if o.error else ""
        print(f"[{done[0]}/{len(jobs)}] {o.status:<7} {o.job.id} {o.seconds:.0f} s{extra}", flush=True)

    if args.ray:
        outcomes = run_ray(jobs, out, args.ray, cache=args.cache_dir, on_event=say)
    else:
        outcomes = run_local(jobs, out, workers=args.workers, cache=args.cache_dir, on_event=say)
    wall = time.perf_counter() - t0
    path = write_report(out, args, jobs, outcomes, wall)
    failed = [o for o in outcomes if o.status == "failed"]
    print(f"{len(outcomes) - len(failed)} of {len(jobs)} runs finished in {wall:.0f} s; report: {path}")
    return 1 if failed else 0


def _scenarios(args: argparse.Namespace) -> list[str]:
    """The main scenario, then each of ``--second``'s, in order and each once."""
    return list(dict.fromkeys([args.scenario] + [n.strip() for n in (args.second or "").split(",") if n.strip()]))


def _estimator_rows(scenario: str, cache: str | None, seed: int = 0) -> dict[str, dict]:
    """Var(P_f) and latency per user for each ablation configuration, from `twin bench verify`."""
    from twin.bench.verify import run
    from twin.scenario import load_scenario

    res = run(load_scenario(scenario, cache=cache), quick=True, seed=seed)
    out: dict[str, dict] = {}
    for row in res.get("rows", []):
        if row.get("stratum", "all") != "all":
            continue
        if row["method"] == "uniform" and row["n"] == 1000:
            out["Uniform N=1000"] = row
        elif row["method"] == "pis" and row["n"] == 100:
            out[f"PIS alpha={row['alpha']:.1f}, N=100"] = row
    return out


def write_report(out: Path, args: argparse.Namespace, jobs: list, outcomes: list, wall_s: float) -> Path:
    from twin.experiments.grid import BUDGETS
    from twin.experiments.writeup import ablation_table, comparison_table, load_results, paper_rows

    results = load_results(out)
    scenarios = _scenarios(args)
    b = BUDGETS[args.budget]
    at = "" if args.interval is None else f", decision interval {args.interval:g} s"
    episodes = max((j.episodes for j in jobs), default=b.episodes)
    lines = [f"# Experiments: the paper's comparison and ablation on twin ({args.budget} budget{at})", "",
             f"- grid: {len(jobs)} runs, {args.seeds} seeds (0..{args.seeds - 1}), {episodes} training episodes "
             f"per learning run, {b.eval_episodes} held-out evaluation windows per run",
             f"- budget overrides of [planning]: `{json.dumps(b.planning)}`",
             f"- machine: {platform.machine()}, {os.cpu_count()} cores; wall time {wall_s / 60:.1f} min "
             f"(runs skipped as already done count 0)",
             f"- command: `twin experiment paper --scenario {args.scenario} --second '{args.second}' "
             f"--budget {args.budget} --seeds {args.seeds}"
             + ("" if args.interval is None else f" --interval {args.interval:g}") + f" --out {args.out}`", "",
             "Metrics are means over seeds with 95% Student-t confidence intervals, each seed's value being the "
             "mean over its held-out evaluation windows (`twin evaluate`). Coverage gap: the share of URLLC "
             "user-steps with a real NLoS moment inside the decision interval, checked densely along the true "
             "SUMO path.", ""]
    for scn in scenarios:
        table, _ = comparison_table(results, scn)
        lines += [f"## Performance comparison on `{scn}`", "", table, ""]
    lines += ["The paper's Table II, for reference:", "", paper_rows(), ""]
    est = {} if args.no_estimator_bench else _estimator_rows(args.scenario, args.cache_dir)
    lines += [f"## Effect of PIS parameters on `{args.scenario}`", "",
              "Throughput and URLLC CR: MADDPG-PIS trained with each configuration. Var(P_f) and latency: the "
              "estimator alone on real (user, UAV) cases from `twin bench verify --quick` (all cases).", "",
              ablation_table(results, args.scenario, est), ""]
    failed = [o for o in outcomes if o.status == "failed"]
    if failed:
        lines += ["## Failed runs", ""] + [f"- {o.job.id}: {o.error}" for o in failed] + [""]
    from twin.experiments.writeup import figure_runs
    from twin.planning.report import report

    runs, labels = figure_runs(results, out, args.scenario)
    figs = report(runs, out / "figures", labels) if runs else []
    if figs:
        lines += [f"## Fig. 3 on `{args.scenario}` (seed 0)", ""] + [f"![{f.stem}](figures/{f.name})" for f in figs if f.suffix == ".png"]
    path = out / "EXPERIMENTS.md"
    write_bytes(path, ("\n".join(lines) + "\n").encode())
    return path
