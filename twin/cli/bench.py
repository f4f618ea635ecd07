"""twin bench NAME [SCENARIO] [--json]: the benchmarks behind the figures in the docs."""

from __future__ import annotations

import argparse
import importlib

from twin.cli.args import SEED
from twin.cli.common import add_cache_arg, emit_result, open_scenario
from twin.errors import TwinError

# name -> module with run(scenario, **options) -> dict
BENCHES = {
    "build": "twin.bench.build",
    "store": "twin.bench.store",
    "los": "twin.bench.los",
    "verify": "twin.bench.verify",
    "step": "twin.bench.step",
    "reference": "twin.bench.reference",
    "learn": "twin.bench.learn",
    "scale": "twin.bench.scale",
    "train": "twin.bench.train",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark: " + ", ".join(BENCHES))
    p.add_argument("name", help="which benchmark: " + ", ".join(BENCHES))
    p.add_argument("scenario", nargs="?", default=None,
                   help="the scenario (default manhattan); scale: sizes, e.g. small,medium,large")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quick", action="store_true", help="fewer repeats (for smoke tests)")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--rung", type=int, default=None, help="learn: run this rung of the ladder only (1-5)")
    p.add_argument("--out", default=None, help="learn: folder of the ladder's runs (default runs/learn)")
    p.add_argument("--jobs", type=int, default=2, help="learn: runs trained in parallel")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="learn: planning config override for every rung, e.g. --set energy_term=propulsion "
                        "(repeatable; give the ladder its own --out)")
    add_cache_arg(p)
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    if args.name not in BENCHES:
        raise TwinError(f"unknown benchmark {args.name!r}; choose one of {', '.join(BENCHES)}")
    if args.set and args.name != "learn":
        raise TwinError(f"--set applies to 'twin bench learn' only, not to {args.name!r}; drop --set")
    mod = importlib.import_module(BENCHES[args.name])
    name = args.scenario if args.scenario is not None else getattr(mod, "DEFAULT_SCENARIO", "manhattan")
    if getattr(mod, "NEEDS_SCENARIO", True):
        scn, _ = open_scenario(name, args.cache_dir, quiet=args.json)
    else:
        scn = name
    extra = {"rung": args.rung, "out": args.out, "jobs": args.jobs, "sets": tuple(args.set)} \
        if args.name == "learn" else {}
    result = mod.run(scn, quick=args.quick, seed=args.seed, cache=args.cache_dir, **extra)
    emit_result(result, args.json)
    return 0
