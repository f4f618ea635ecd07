"""Helpers shared by the command modules: scenario loading with a progress bar, output."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable, Iterator
from typing import Any

from twin.config import load_config
from twin.scenario import Scenario, build_bundle, resolve


def strict_parser(parser_class: type[argparse.ArgumentParser]) -> type[argparse.ArgumentParser]:
    """A parser class for a command's subcommands (``twin bench NAME``, ``twin experiment NAME``)
    that refuses flags it does not know itself, naming its own --help (argparse otherwise passes
    them up to 'twin', whose error points at 'twin --help')."""

    class Strict(parser_class):  # type: ignore[misc, valid-type]
        def parse_known_args(self, args=None, namespace=None):  # noqa: ANN001, ANN202
            ns, extra = super().parse_known_args(args, namespace)
            if extra:
                self.error(f"unrecognized arguments: {' '.join(extra)}")
            return ns, extra

    return Strict


def add_cache_arg(p: Any) -> None:
    p.add_argument("--cache-dir", default=None, help="bundle cache (default $TWIN_CACHE_DIR or ~/.cache/twin)")


@contextlib.contextmanager
def stage_progress(title: str, *, quiet: bool = False) -> Iterator[Callable[[str, float], None] | None]:
    """A transient progress bar on stderr for work reporting (stage, fraction done); yields the
    callback, or None when quiet or stderr is not a terminal."""
    if quiet or not sys.stderr.isatty():
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TimeElapsedColumn(),
                  transient=True, console=Console(stderr=True)) as bar:
        task = bar.add_task(title, total=1.0)

        def say(stage: str, frac: float) -> None:
            bar.update(task, completed=frac, description=f"{title}: {stage}")

        yield say


def open_scenario(name: str, cache: str | None, *, force: bool = False, quiet: bool = False) -> tuple[Scenario, bool]:
    """Load (building when needed, with a progress bar on a terminal) a scenario."""
    cfg = load_config(resolve(name))
    with stage_progress(f"building {cfg.name}", quiet=quiet) as say:
        folder, built = build_bundle(cfg, cache=cache, force=force, progress=say)
    return Scenario(cfg, folder), built


def emit_json(obj: Any) -> None:
    print(json.dumps(obj, indent=None, default=_default))


def _default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def emit_result(result: dict[str, Any], as_json: bool) -> None:
    """A command's result: the whole dict as one JSON line, or its scalar fields as a table."""
    if as_json:
        emit_json(result)
    else:
        emit_table(scalars(result))


def scalars(rows: dict[str, Any]) -> dict[str, Any]:
    """The entries of rows that are not lists or dicts (what a terminal table can show)."""
    return {k: v for k, v in rows.items() if not isinstance(v, (list, dict))}


def emit_table(rows: dict[str, Any]) -> None:
    width = max((len(k) for k in rows), default=0)
    for k, v in rows.items():
        if isinstance(v, float):
            v = f"{v:.4g}"
        print(f"{k:<{width}}  {v}")
