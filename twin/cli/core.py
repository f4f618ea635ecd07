"""twin scenarios | build | info | simulate | demo."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from twin.cli.args import STEPS, float_range
from twin.cli.common import add_cache_arg, emit_json, emit_table, open_scenario
from twin.config import load_config
from twin.errors import TwinError
from twin.scenario import bundle_path, list_scenarios, summary


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="list the bundled and user scenarios")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("build", help="build a scenario's bundle (network, buildings, traffic)")
    p.add_argument("scenario", help="a scenario name (see 'twin scenarios') or a .toml path")
    p.add_argument("--force", action="store_true", help="rebuild even when an identical bundle exists")
    add_cache_arg(p)
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("info", help="facts about a scenario (builds it when missing)")
    p.add_argument("scenario")
    p.add_argument("--json", action="store_true")
    add_cache_arg(p)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("simulate", help="step through a scenario's traffic and print a per-step summary")
    p.add_argument("scenario")
    p.add_argument("--steps", type=STEPS, default=20, help="decision steps to show")
    p.add_argument("--every", type=float_range(0.0, 86400.0, lo_open=True, what="an interval in seconds"), default=None,
                   help="seconds between rows (default: decision interval)")
    p.add_argument("--json", action="store_true", help="one JSON object per row")
    add_cache_arg(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("demo", help="the main job on a scenario: build, traffic, and every stage installed")
    p.add_argument("scenario", nargs="?", default="manhattan")
    p.add_argument("--out", default="twin-demo", help="folder for the demo's outputs")
    p.add_argument("--quick", action="store_true", help="the smallest run of each stage")
    add_cache_arg(p)
    p.set_defaults(func=cmd_demo)


def cmd_scenarios(args: argparse.Namespace) -> int:
    rows = []
    for name, path in list_scenarios().items():
        try:
            cfg = load_config(path)
            built = (bundle_path(cfg) / "manifest.json").is_file()
            rows.append({"name": name, "path": str(path), "built": built, "ok": True})
        except TwinError as e:
            rows.append({"name": name, "path": str(path), "built": False, "ok": False, "error": str(e)})
    if args.json:
        emit_json(rows)
        return 0
    for r in rows:
        state = "built" if r["built"] else ("not built" if r["ok"] else "INVALID: " + r["error"])
        print(f"{r['name']:<16} {state:<10} {r['path']}")
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    scn, built = open_scenario(args.scenario, args.cache_dir, force=args.force)
    dt = time.perf_counter() - t0
    state = f"built in {dt:.1f} s" if built else "up to date"
    print(f"{scn.config.name}: {state} -> {scn.folder}")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    scn, _ = open_scenario(args.scenario, args.cache_dir, quiet=args.json)
    info = summary(scn)
    if args.json:
        emit_json(info)
    else:
        emit_table(info)
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from twin.coverage.cases import decision_stride

    if args.steps <= 0:
        raise TwinError(f"--steps {args.steps} is not allowed; give a positive number of steps")
    scn, _ = open_scenario(args.scenario, args.cache_dir, quiet=args.json)
    tr = scn.traffic
    every = args.every if args.every is not None else scn.config.uavs.decision_interval_s
    stride = decision_stride(every, tr.dt)
    steps = list(range(0, tr.n_steps, stride))[: args.steps]
    if not args.json:
        print(f"{'t [s]':>7} {'persons':>8} {'vehicles':>8} {'urllc':>6} {'embb':>6} {'ped m/s':>8} {'veh m/s':>8}")
    for k in steps:
        s = tr.snapshot(k)
        speed = np.linalg.norm(s.velocity, axis=1)
        ped, veh = s.kind == 0, s.kind == 1
        row = {"t_s": s.time_s, "persons": int(ped.sum()), "vehicles": int(veh.sum()),
               "urllc": int((s.user_class == 0).sum()), "embb": int((s.user_class == 1).sum()),
               "ped_speed_mps": float(speed[ped].mean()) if ped.any() else 0.0,
               "veh_speed_mps": float(speed[veh].mean()) if veh.any() else 0.0}
        if args.json:
            emit_json(row)
        else:
            print(f"{row['t_s']:7.0f} {row['persons']:8d} {row['vehicles']:8d} {row['urllc']:6d} {row['embb']:6d} "
                  f"{row['ped_speed_mps']:8.2f} {row['veh_speed_mps']:8.2f}")
        sys.stdout.flush()
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from twin.cli.demo import run_demo

    return run_demo(args)
