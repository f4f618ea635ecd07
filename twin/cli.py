"""One command line over all of twin: ``twin <command> ...``.

Each command group lives in its own module with a ``register(subparsers)`` function; this file
only wires them, sets up logging and turns every TwinError into one line and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import warnings

from twin import __version__
from twin.errors import TwinError

COMMAND_MODULES = (
    "twin.commands.core",
    "twin.commands.bench",
    "twin.coverage.commands",
    "twin.planning.commands",
    "twin.viz.commands",
    "twin.city.osm_commands",
    "twin.experiments.commands",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise TwinError(f"{message} (see '{self.prog} --help')")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="twin", description="Urban digital twin for multi-UAV mmWave networks.")
    parser.add_argument("--version", action="version", version=f"twin {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _setup_logging(verbose: bool) -> None:
    from rich.console import Console
    from rich.logging import RichHandler

    # logs go to stderr: stdout carries the results (--json output must stay parseable)
    handler = RichHandler(console=Console(stderr=True), show_time=False, show_path=False, markup=False)
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING, format="%(message)s",
                        handlers=[handler])
    logging.getLogger("twin").setLevel(logging.INFO if not verbose else logging.DEBUG)
    for noisy in ("trimesh", "websockets", "viser", "httpx", "asyncio"):
        logging.getLogger(noisy).setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", message=".*pyarrow.*")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        _setup_logging(args.verbose)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        rc = args.func(args)
        return int(rc or 0)
    except TwinError as e:
        print(f"twin: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("twin: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


def entry() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entry()
