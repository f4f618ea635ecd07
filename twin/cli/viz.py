"""twin record | view: a .rrd replay (rerun) and a live web viewer (viser)."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from twin.cli.args import PORT, SEED, STEPS, check_out_file
from twin.cli.common import add_cache_arg, emit_table, open_scenario
from twin.errors import TwinError
from twin.scenario import Scenario

if TYPE_CHECKING:  # the viz stack loads only when a command runs, not for 'twin --help'
    from twin.viz.episode import Episode

log = logging.getLogger(__name__)


def _add_rollout_args(p: argparse.ArgumentParser) -> None:
    """What ``record`` and ``view`` both fly: the policy, the coverage check, the seed, the cache."""
    p.add_argument("--policy", default=None, metavar="RUN_DIR", help="fly a trained policy (default: k-means UAVs)")
    p.add_argument("--method", default=None, help="the env's coverage check: pis | fa | uniform | snapshot "
                   "(default: the run's own, else pis)")
    p.add_argument("--seed", type=SEED, default=0, help="the env's seed (poses, fading, coverage samples)")
    add_cache_arg(p)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record a run of a scenario into a Rerun .rrd file (headless)")
    p.add_argument("scenario", help="a scenario name (see 'twin scenarios') or a .toml path")
    p.add_argument("--steps", type=STEPS, default=100, help="decision steps to record (default 100)")
    p.add_argument("--out", default=None, help="the .rrd to write (default NAME.rrd)")
    _add_rollout_args(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("view", help="open a scenario or a run in a web viewer (viser)")
    p.add_argument("target", help="a scenario name or .toml, a run folder, or a .rrd (prints how to open it)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=PORT, default=8080, help="port to listen on (default 8080)")
    p.add_argument("--steps", type=STEPS, default=60, help="decision steps to show (default 60)")
    p.add_argument("--screenshot", default=None, metavar="FILE.png",
                   help="write the viewer's last frame as seen in headless Chromium to FILE.png, then stop")
    _add_rollout_args(p)
    p.set_defaults(func=cmd_view)


def _loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _episode(args: argparse.Namespace, target: str, policy: str | None) -> tuple[Scenario, Episode]:
    from twin.viz.episode import run_episode
    from twin.viz.runs import check_run_dir

    if policy:
        check_run_dir(policy)  # fail on a bad folder before building anything
    scn, _ = open_scenario(target, args.cache_dir)
    return scn, run_episode(scn, args.steps, policy=policy, method=args.method, seed=args.seed)


def cmd_record(args: argparse.Namespace) -> int:
    from twin.viz.recorder import record

    out = Path(args.out or f"{Path(args.scenario).stem}.rrd")
    if out.suffix != ".rrd":
        raise TwinError(f"--out {out}: a recording needs the .rrd suffix; e.g. --out {out.with_suffix('.rrd').name}")
    check_out_file(out)
    scn, ep = _episode(args, args.scenario, args.policy)
    facts = record(scn, ep, out)
    emit_table(facts)
    print(f"open it with: rerun {out}")
    return 0


def _check_screenshot(path: str) -> Path:
    from twin.viz.screenshot import find_chromium

    out = Path(path)
    if out.suffix.lower() != ".png":
        raise TwinError(f"--screenshot {out}: the picture is a PNG; e.g. --screenshot {out.with_suffix('.png').name}")
    check_out_file(out, "--screenshot")
    if find_chromium() is None:
        raise TwinError("--screenshot needs headless Chromium, which is not installed; "
                        "apt-get install -y chromium (or put chromium on PATH)")
    return out


def cmd_view(args: argparse.Namespace) -> int:
    from twin.viz.runs import check_rrd, check_run_dir, rrd_hint, run_scenario_name
    from twin.viz.viewer import Viewer, check_port

    target = args.target
    if target.endswith(".rrd"):
        print(rrd_hint(check_rrd(target)))
        return 0
    policy = args.policy
    p = Path(target)
    if p.is_dir():  # a run folder: its scenario, flown by its policy
        policy = target
        check_run_dir(p)
        name = run_scenario_name(p)
        if name is None:
            raise TwinError(f"{p}: the run folder does not name its scenario (run.json); retrain with 'twin train'")
        target = name
    elif policy:
        check_run_dir(policy)
    shot = _check_screenshot(args.screenshot) if args.screenshot else None
    check_port(args.host, args.port)  # before the (slow) scenario load
    if not _loopback(args.host):
        print(f"twin: warning: --host {args.host} makes the viewer reachable from other machines, without a "
              "password; use --host 127.0.0.1 to keep it local", file=sys.stderr, flush=True)
    scn, ep = _episode(args, target, policy)
    viewer = Viewer(scn, ep, host=args.host, port=args.port)
    if shot is not None:
        from twin.viz.screenshot import capture

        try:
            viewer.slider.value = len(ep.frames) - 1
            facts = capture(viewer.url, shot)
        finally:
            viewer.stop()
        emit_table(facts)
        return 0
    # SIGTERM (and SIGINT, also where a background shell ignores it) stops the server cleanly
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: viewer.request_stop())
    print(f"twin viewer on {viewer.url} ({len(ep.frames)} frames of {scn.config.name}); Ctrl-C to stop", flush=True)
    viewer.serve_forever()
    print("twin viewer stopped", flush=True)
    return 0
