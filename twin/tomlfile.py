"""Reading a scenario's TOML with every size bounded before the parser runs.

Python's ``tomllib`` trusts its input: a dotted key of n parts costs it n^2 / 2 key tuples (a
100 000-part key in a 200 kB file asks for tens of GB), and arrays or inline tables nested a
thousand deep end in a ``RecursionError``. So the text is scanned first (strings and comments
skipped, one regular expression) for the file's size, its bracket nesting and the dots on any one
line; the parsed data is then walked for the number of keys and their length. A scenario file
needs little of each: the shipped ones are 1-2 kB, two levels deep, with keys of at most 30
characters.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path
from typing import Any

from twin.errors import TwinError, shown

MAX_BYTES = 1024 * 1024  # a scenario file [bytes]; the shipped ones are under 2 kB
MAX_DEPTH = 8  # nested [ and { (a list of numbers is 1 deep)
MAX_DOTS_PER_LINE = 32  # dots outside strings on one line: a dotted key of at most 33 parts
MAX_KEYS = 2000  # keys in the whole file; every config section together has under 200
MAX_KEY_CHARS = 64  # the longest field name has under 30
MAX_LIST_ITEMS = 1000  # entries of one list (demand files, bbox)
MAX_STRING_CHARS = 4096  # one string value (a path)

# what the scan sees: strings (each kind, escapes honoured), comments, and the structure characters
_TOKENS = re.compile(r'"""(?:\\.|[^\\])*?"""|\'\'\'.*?\'\'\'|"(?:\\.|[^"\\\n])*"?|\'[^\'\n]*\'?|#[^\n]*|[\[\]{}.\n]',
                     re.S)


def read_toml(path: Path) -> dict[str, Any]:
    """Parse the TOML file ``path`` within the bounds above; TwinError naming the bound otherwise."""
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise TwinError(f"{path}: the scenario file is {size / 1024:.0f} kB, more than the {MAX_BYTES // 1024} kB "
                            "a scenario may have; give a scenario .toml (the shipped ones are under 2 kB)")
        with open(path, "rb") as f:
            raw = f.read(MAX_BYTES + 1)
    except OSError as e:
        raise TwinError(f"{path}: cannot read the scenario file ({e.strerror}); check its permissions") from None
    if len(raw) > MAX_BYTES:  # it grew, or it is a device
        raise TwinError(f"{path}: the scenario file is more than {MAX_BYTES // 1024} kB; give a scenario .toml")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise TwinError(f"{path}: not a UTF-8 text file; give a scenario .toml") from None
    scan(text, str(path))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise TwinError(f"{path}: malformed TOML ({str(e)[:160]}); fix the syntax at that line") from None
    check_tree(data, str(path))
    return data


def scan(text: str, origin: str) -> None:
    """Refuse nesting deeper than MAX_DEPTH and lines of more than MAX_DOTS_PER_LINE dots, outside
    strings and comments."""
    depth = dots = 0
    line = 1
    for m in _TOKENS.finditer(text):
        tok = m.group()
        if tok == "\n":
            line, dots = line + 1, 0
        elif tok in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                raise TwinError(f"{origin}: line {line}: arrays or tables nested more than {MAX_DEPTH} deep; a "
                                "scenario needs two levels ([section] key = [values])")
        elif tok in "]}":
            depth = max(0, depth - 1)
        elif tok == ".":
            dots += 1
            if dots > MAX_DOTS_PER_LINE:
                raise TwinError(f"{origin}: line {line}: more than {MAX_DOTS_PER_LINE} dots outside strings (a "
                                "dotted key of that many parts?); write keys as [section] key = value")
        else:
            line += tok.count("\n")  # a multi-line string


def check_tree(data: Any, origin: str) -> None:
    """Refuse more than MAX_KEYS keys, keys longer than MAX_KEY_CHARS, lists of more than
    MAX_LIST_ITEMS entries and strings of more than MAX_STRING_CHARS characters."""
    keys = 0
    stack: list[tuple[str, Any]] = [("", data)]
    while stack:
        where, node = stack.pop()
        if isinstance(node, dict):
            keys += len(node)
            if keys > MAX_KEYS:
                raise TwinError(f"{origin}: more than {MAX_KEYS} keys; a scenario has under 200 (see "
                                "scenarios/tiny.toml)")
            for k, v in node.items():
                if len(k) > MAX_KEY_CHARS:
                    raise TwinError(f"{origin}: the key {shown(k)} has {len(k)} characters, more than "
                                    f"{MAX_KEY_CHARS}; use the config's key names (see twin/config.py)")
                stack.append((f"{where}.{k}" if where else k, v))
        elif isinstance(node, list):
            if len(node) > MAX_LIST_ITEMS:
                raise TwinError(f"{origin}: {where} has {len(node)} entries, more than {MAX_LIST_ITEMS}; "
                                "give fewer")
            stack += [(where, v) for v in node]
        elif isinstance(node, str) and len(node) > MAX_STRING_CHARS:
            raise TwinError(f"{origin}: {where} is a string of {len(node)} characters, more than "
                            f"{MAX_STRING_CHARS}; give a shorter value")


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def dumps(data: dict[str, Any], header: str = "") -> str:
    """A config dict as TOML text: its scalars, then each table (``[planning]``, its sub-tables as
    ``[planning.maddpg]``), ``header`` as comment lines on top."""
    lines = [f"# {ln}" for ln in header.splitlines()]

    def table(d: dict[str, Any], name: str) -> None:
        if name:
            lines.extend(["", f"[{name}]"])
        lines.extend(f"{k} = {_value(v)}" for k, v in d.items() if not isinstance(v, dict))
        for k, v in d.items():
            if isinstance(v, dict):
                table(v, f"{name}.{k}" if name else k)

    table(data, "")
    return "\n".join(lines) + "\n"
