"""One command line over all of twin: ``twin <command> ...``.

Each command group lives in its own module of :mod:`twin.cli` (the planning group in
``twin.cli.planning``) with a ``register(subparsers)`` function; this file only wires them,
sets up logging and turns every TwinError into one line and exit code 2.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import re
import signal
import sys
import warnings

from twin.errors import QUOTE_CHARS, TwinError, shown
from twin.version import __version__

COMMAND_MODULES = (
    "twin.cli.core",
    "twin.cli.bench",
    "twin.cli.coverage",
    "twin.cli.planning",
    "twin.cli.viz",
    "twin.cli.osm",
    "twin.cli.experiment",
)


ELSEWHERE = {"twin bench learn": "twin experiment ladder", "twin bench reference": "twin experiment reference"}
"""Subcommand names a command does not have that another command runs: the unknown-name error names it."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, no usage dump
        raise TwinError(parser_message(message, self.prog))


def parser_message(message: str, prog: str) -> str:
    """argparse's complaint as one twin error line: the flag first, the user's input cut to a quote,
    and a fix."""
    see = f"see '{prog} --help'"
    m = re.match(r"argument (\S+?)(?:/-[^: ]+)?: invalid choice: (.*) \(choose from (.*)\)$", message, re.S)
    if m:
        value = m[2].strip("'\"")
        choices = ", ".join(c.strip("'\"") for c in m[3].split(", "))
        if not m[1].startswith("-"):  # a subcommand: twin COMMAND, twin bench NAME
            what = "command" if m[1] == "COMMAND" else "benchmark" if prog.endswith(" bench") else m[1].lower()
            there = ELSEWHERE.get(f"{prog} {value}")
            if there:
                return f"unknown {what} {shown(value)}; use {there} (see '{there} --help')"
            return f"unknown {what} {shown(value)}; use one of {choices} ({see})"
        return f"{m[1]} {shown(value)} is not a choice; use one of {choices}"
    m = re.match(r"argument (-[^:/ ]+)(?:/-[^: ]+)?: (.*)", message, re.S)
    if m:  # "argument --steps: 0 is out of range; ..." -> "--steps 0 is out of range; ..."
        message = f"{m[1]} {m[2]}"
    m = re.match(r"unrecognized arguments: (.*)", message, re.S)
    if m:
        return f"unrecognized arguments: {shown(m[1])}; remove them ({see})"
    if message.startswith("the following arguments are required"):
        return f"{message}; give them ({see})"
    if len(message) > 4 * QUOTE_CHARS:  # whatever else quotes the user at length
        message = message[: 2 * QUOTE_CHARS] + "..."
    return f"{message} ({see})" if "; " in message else f"{message}; {see}"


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


class Terminated(BaseException):
    """SIGTERM arrived: unwinds like KeyboardInterrupt, so that temporary folders are removed and
    child processes are stopped on the way out."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated


_WRITE_FIX = {errno.EACCES: "choose a writable place or fix its permissions",
              errno.EPERM: "choose a writable place (the file or folder may be immutable)",
              errno.EROFS: "the file system is read-only; choose a writable place",
              errno.ENOSPC: "the disk is full; free some space or choose another place",
              errno.EDQUOT: "the disk quota is used up; free some space or choose another place",
              errno.EISDIR: "it is a folder; give a file name",
              errno.ENOTDIR: "a part of the path is a file, not a folder; choose another path",
              errno.EEXIST: "it exists already; choose another path",
              errno.ENAMETOOLONG: "the name is too long; choose a shorter path",
              errno.ENOENT: "a folder on the way does not exist; create it or choose another path"}


def os_error_line(e: OSError) -> str:
    """One line for an OSError that escaped a command: the path, the reason and what to do."""
    where = " -> ".join(str(f) for f in (e.filename, e.filename2) if f is not None) or "a file"
    fix = _WRITE_FIX.get(e.errno, "check the path, its permissions and the free space")
    if e.errno in (errno.ENOSPC, errno.EDQUOT) and e.filename is not None:
        from twin.atomic import full_disk

        return str(full_disk(e.filename, 1, more=True))
    return f"{where}: {e.strerror or type(e).__name__}; {fix}"


TOKEN_CHARS = 240  # the longest word of an error line (a path); longer ones are cut in the middle
LINE_CHARS = 2000  # the longest error line; a longer one keeps its start and its end (the fix)


def _error(message: str) -> int:
    # a clean line of its own, the last one on stderr (a progress bar may have left the cursor mid-line);
    # no word of it longer than TOKEN_CHARS: whatever a message quotes, a line stays a line
    words = [w if len(w) <= TOKEN_CHARS else w[: TOKEN_CHARS // 2] + "..." + w[-TOKEN_CHARS // 3:]
             for w in str(message).split()]
    line = " ".join(words)
    if len(line) > LINE_CHARS:  # the problem's start and the fix at the end
        line = line[: LINE_CHARS // 2] + " ... " + line[-LINE_CHARS // 4:]
    sys.stderr.flush()
    print(f"twin: error: {line}", file=sys.stderr, flush=True)
    return 2


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    old_term = None
    try:
        if threading_main():
            old_term = signal.signal(signal.SIGTERM, _on_sigterm)
        parser = build_parser()
        args = parser.parse_args(argv)
        _setup_logging(args.verbose)
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        rc = args.func(args)
        return int(rc or 0)
    except TwinError as e:
        return _error(str(e))
    except MemoryError:
        return _error("not enough memory for this request; ask for less (fewer --samples, --users, --steps or a "
                      "smaller scenario)")
    except BrokenPipeError:
        return 0
    except OSError as e:
        return _error(os_error_line(e))
    except KeyboardInterrupt:
        print("twin: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT
    except Terminated:
        print("twin: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def entry() -> None:
    rc = main()
    if rc == 0:
        try:  # a closed stdout (| head) must not turn a finished command into a traceback
            sys.stdout.flush()
        except BrokenPipeError:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    sys.exit(rc)


if __name__ == "__main__":
    entry()
