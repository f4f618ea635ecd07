"""`twin demo`: the whole product on one scenario, one stage after another."""

from __future__ import annotations

import argparse
import importlib
import time

from twin.cli.args import check_out_dir
from twin.cli.common import emit_table, open_scenario
from twin.scenario import summary

# Each later stage is a module with ``demo_stage(scenario, out_dir, quick) -> dict``, run in order
# after the core stage (build + traffic summary).
STAGES = (
    ("coverage verification", "twin.coverage.demo"),
    ("training", "twin.planning.demo"),
    ("recording", "twin.viz.demo"),
)


def run_demo(args: argparse.Namespace) -> int:
    out = check_out_dir(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    scn, built = open_scenario(args.scenario, args.cache_dir)
    print(f"== scenario {scn.config.name}: {'built' if built else 'cached'} in {time.perf_counter() - t0:.1f} s")
    info = summary(scn)
    emit_table({k: info[k] for k in ("area_m", "buildings", "triangles", "height_range_m", "persons",
                                     "vehicles", "urllc", "embb", "duration_s", "dt_s")})
    for title, modname in STAGES:
        mod = importlib.import_module(modname)
        t1 = time.perf_counter()
        print(f"== {title}")
        result = mod.demo_stage(scn, out, args.quick)
        emit_table(result)
        print(f"   ({time.perf_counter() - t1:.1f} s)")
    print(f"== done in {time.perf_counter() - t0:.1f} s; outputs in {out}/")
    return 0
