"""twin train-predictor NAME | twin verify NAME: the coverage-verification commands."""

from __future__ import annotations

import argparse
import logging

from twin.cli.args import SEED, check_out_file, field_range, float_range, int_range
from twin.cli.common import add_cache_arg, emit_json, emit_result, emit_table, open_scenario, scalars
from twin.config import CoverageConfig
from twin.errors import TwinError, shown

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-predictor", help="train the LSTM-MDN mobility predictor on a scenario's traffic")
    p.add_argument("scenario")
    p.add_argument("--json", action="store_true")
    p.add_argument("--epochs", type=int_range(1, 10000, "a number of epochs"), default=5, help="training epochs of each network")
    p.add_argument("--seconds", type=float_range(0.0, 1e6, lo_open=True, what="a time budget in seconds"),
                   default=None, help="wall-clock cap for both networks together [s] (default none: the epochs "
                                      "alone bound training, so the same seed gives the same predictor anywhere)")
    p.add_argument("--hidden", type=int_range(1, 4096, "a hidden size"), default=128, help="LSTM hidden size")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--checkpoint", default=None, help="where to save (default: <bundle>/predictor.pt)")
    p.add_argument("--force", action="store_true", help="replace an existing predictor checkpoint")
    add_cache_arg(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("verify", help="estimate the URLLC users' coverage failure probability at a decision step")
    p.add_argument("scenario")
    p.add_argument("--method", default="pis", help="uniform | is | pis | fa (failure-aware) | exact")
    p.add_argument("--samples", type=field_range(CoverageConfig, "samples", "a number of samples per user"),
                   default=None, help="N per user (default coverage.samples)")
    p.add_argument("--alpha", type=float_range(0.0, 0.999999, what="a mixture weight"), default=None, help="PIS mixture weight in [0, 1) (default coverage.alpha)")
    p.add_argument("--users", type=int_range(1, 100_000, "a number of users"), default=None, help="only the first K URLLC users")
    p.add_argument("--step", type=int_range(0, 1_000_000, "a decision step"), default=None,
                   help="decision step index, time = step * Delta t (default 10, or the last step)")
    p.add_argument("--seed", type=SEED, default=0, help="seeds the sampling only")
    p.add_argument("--region", default=None, help="disc | street (default coverage.region: street)")
    p.add_argument("--truncation", default="zero", help="zero | renormalise: draws outside C (renormalise: is, pis)")
    p.add_argument("--continuous", type=int_range(0, 10000, "a number of points"), default=0, metavar="L",
                   help="continuous-time variant: check L points along each path (0 = end positions only)")
    p.add_argument("--uavs", default="fleet",
                   help="fleet (k-means UAVs, the nearest one) | near (UAVs placed near each user)")
    p.add_argument("--compare", action="store_true", help="also give the exact P_f per user")
    p.add_argument("--checkpoint", default=None, help="predictor checkpoint (default: <bundle>/predictor.pt)")
    p.add_argument("--json", action="store_true")
    add_cache_arg(p)
    p.set_defaults(func=cmd_verify)


def cmd_train(args: argparse.Namespace) -> int:
    if args.seconds is not None and args.seconds <= 0:
        raise TwinError(f"--seconds {args.seconds} is not allowed; give a positive time budget")
    if args.epochs <= 0:
        raise TwinError(f"--epochs {args.epochs} is not allowed; give a positive number of epochs")
    if args.hidden <= 0:
        raise TwinError(f"--hidden {args.hidden} is not allowed; give a positive hidden size")
    if args.checkpoint is not None:
        check_out_file(args.checkpoint, "--checkpoint")
    scn, _ = open_scenario(args.scenario, args.cache_dir, quiet=args.json)
    from twin.coverage.train import train_predictor
    from twin.coverage.verify import checkpoint_path

    target = checkpoint_path(scn, args.checkpoint)
    if target.exists() and not args.force:
        raise TwinError(f"{target} exists; pass --force to replace it, or --checkpoint to write elsewhere")
    check_out_file(target, "--checkpoint")
    pred, report = train_predictor(scn, seed=args.seed, epochs=args.epochs, max_seconds=args.seconds,
                                   hidden=args.hidden)
    path = checkpoint_path(scn, args.checkpoint)
    pred.save(path)
    report["checkpoint"] = str(path)
    emit_result(report, args.json)
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from twin.coverage.estimators import check_samples
    from twin.coverage.proposals import check_alpha
    from twin.coverage.verify import METHODS, run_verify

    # bad input fails before anything is loaded or built
    if args.method not in METHODS:
        raise TwinError(f"--method {shown(args.method)} is not a method; use one of {', '.join(METHODS)}")
    if args.samples is not None:
        check_samples(args.samples)
    if args.alpha is not None:
        check_alpha(args.alpha, "--alpha")
    if args.truncation not in ("zero", "renormalise"):
        raise TwinError(f"--truncation {args.truncation!r} is not allowed; use zero or renormalise")
    if args.region not in (None, "disc", "street"):
        raise TwinError(f"--region {args.region!r} is not allowed; use disc or street")
    if args.users is not None and args.users <= 0:
        raise TwinError(f"--users {args.users} is not allowed; give a positive number of users")
    if args.step is not None and args.step < 0:
        raise TwinError(f"--step {args.step} is not allowed; give a decision step >= 0")
    scn, _ = open_scenario(args.scenario, args.cache_dir, quiet=args.json)
    out = run_verify(scn, method=args.method, samples=args.samples, alpha=args.alpha, users=args.users,
                     step=args.step, seed=args.seed, region=args.region, truncation=args.truncation,
                     checkpoint=args.checkpoint, compare=args.compare, path_points=args.continuous, uavs=args.uavs,
                     hint=args.scenario)
    if args.json:
        emit_json(out)
        return 0
    cols = ("user", "kind", "radius_m", "uav", "p_fail", "std_err", "rays", "q_u")
    extra = [c for c in ("p_fail_exact", "p_fail_predictive") if any(c in r for r in out["users"])]
    head = cols + tuple(extra)
    print("  ".join(f"{c:>12}" for c in head))
    for r in out["users"]:
        vals = [r.get(c, "") for c in head]
        print("  ".join(f"{v:>12.4g}" if isinstance(v, float) else f"{v!s:>12}" for v in vals))
    emit_table(scalars(out["summary"]))
    return 0
