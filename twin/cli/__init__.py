"""The command line: ``twin <command> ...`` (:mod:`twin.cli.main`), one module per command group,
and the helpers they share (:mod:`twin.cli.args`, :mod:`twin.cli.common`)."""

from twin.cli.main import entry, main

__all__ = ["entry", "main"]
