"""twin bench NAME [SCENARIO] [--json]: the benchmarks behind the figures in the docs.

Each benchmark is its own subcommand with its own flags, so ``twin bench NAME --help`` lists only
what that benchmark takes.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable

from twin.cli.args import POSITIVE, SEED
from twin.cli.common import add_cache_arg, emit_result, open_scenario, strict_parser

# name -> module with run(scenario, **options) -> dict
BENCHES = {
    "build": "twin.bench.build",
    "store": "twin.bench.store",
    "los": "twin.bench.los",
    "verify": "twin.bench.verify",
    "step": "twin.bench.step",
    "scale": "twin.bench.scale",
    "train": "twin.bench.train",
    "plan": "twin.bench.plan",
}

ABOUT = {
    "build": "build a scenario from nothing (SUMO included) into a fresh cache",
    "store": "trajectory store: load time, resident memory, one step's users",
    "los": "LoS throughput and Embree / exact agreement on the city's real segments",
    "verify": "coverage-verification estimators against the exact P_f: bias, RMSE, latency",
    "step": "planning env steps per second without learning, and with the scenario's own learner",
    "scale": "generated cities from 230 to 10 000 served users: build, store, env step",
    "train": "env steps per second alone and with learning, and where the time goes",
    "plan": "every planner on held-out traffic, beside the ceiling",
}


def _plan_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", nargs="+", default=[], metavar="DIR", help="trained runs to score beside the planners")
    p.add_argument("--planners", default=None, help="comma-separated planners (default: all but the runs)")
    p.add_argument("--interval", type=float, default=None, metavar="S",
                   help="the decision interval Delta t [s] (a whole number of the store's steps)")
    p.add_argument("--episodes", type=POSITIVE, default=None, help="held-out windows (default 10)")


# what a benchmark takes beyond --json, --quick and --cache-dir
SCENARIO_HELP = {"build": "the scenario to build (default manhattan)",
                 "scale": "sizes: small,medium,large or served-user counts, e.g. 230,1000 (default: all three)"}
NO_SEED = {"build"}
EXTRA: dict[str, Callable[[argparse.ArgumentParser], None]] = {"plan": _plan_args}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark: " + ", ".join(BENCHES),
                       description="The benchmarks behind the figures in the docs; 'twin bench NAME --help' "
                                   "lists one benchmark's flags.")
    names = p.add_subparsers(dest="bench", metavar="NAME", required=True, parser_class=strict_parser(type(p)))
    for name in BENCHES:
        b = names.add_parser(name, help=ABOUT[name], description=f"twin bench {name}: {ABOUT[name]}.")
        b.add_argument("scenario", nargs="?", default=None, metavar="SIZES" if name == "scale" else "SCENARIO",
                       help=SCENARIO_HELP.get(name, "the scenario (default manhattan)"))
        b.add_argument("--json", action="store_true", help="print the result as JSON")
        b.add_argument("--quick", action="store_true", help="fewer repeats (for smoke tests)")
        if name not in NO_SEED:
            b.add_argument("--seed", type=SEED, default=0, help="the benchmark's random draws (default 0)")
        EXTRA.get(name, lambda _p: None)(b)
        add_cache_arg(b)
        b.set_defaults(func=cmd_bench, name=name)


def cmd_bench(args: argparse.Namespace) -> int:
    mod = importlib.import_module(BENCHES[args.name])
    options = {k: v for k, v in vars(args).items() if k == "seed"}
    if args.name == "plan":
        options.update(runs=tuple(args.runs), interval_s=args.interval, episodes=args.episodes,
                       planners=tuple(x.strip() for x in args.planners.split(",")) if args.planners else None)
    name = args.scenario
    if name is None:
        name = getattr(mod, "DEFAULT_SCENARIO", "manhattan")
    if getattr(mod, "NEEDS_SCENARIO", True):
        scn, _ = open_scenario(name, args.cache_dir, quiet=args.json)
    else:
        scn = name
    result = mod.run(scn, quick=args.quick, cache=args.cache_dir, **options)
    emit_result(result, args.json)
    return 0
