"""Work bounded by the input, refused before it starts: a scenario file's size, nesting, dotted keys
and key lengths, every count, period and duration of the config, a --set value; and what every
refusal looks like: one line, exit 2, a fix, at most a short quote of what the user gave."""

from __future__ import annotations

import ast
import dataclasses
import math
import time
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from tests.fuzz.helpers import SMALL, cli, refused, snapshot, write_toml
from twin.config import MAX_LOTS, MAX_SIM_STEPS, MAX_TRIPS, SECTIONS, ScenarioConfig
from twin.errors import QUOTE_CHARS
from twin.tomlfile import MAX_BYTES, MAX_DEPTH, MAX_DOTS_PER_LINE, MAX_KEY_CHARS

FUZZ = settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
LINE_BUDGET = 3 * QUOTE_CHARS  # what a refusal may add to the paths and the fix it names


def build_refused(capsys: pytest.CaptureFixture, tmp_path: Path, toml: Path, *fragments: str,
                  cache_made: bool = False) -> str:
    """Refused in one line within seconds; nothing written (but an empty cache folder, with ``cache_made``)."""
    before = snapshot(tmp_path)
    t0 = time.perf_counter()
    rc, _, err = cli(capsys, "build", toml, "--cache-dir", tmp_path / "cache")
    msg = refused(rc, err, *fragments)
    assert time.perf_counter() - t0 < 10, "refused, but only after real work"
    after = snapshot(tmp_path)
    if cache_made:
        assert after.pop(str(tmp_path / "cache"), "absent") is None
    assert after == before  # nothing built, nothing written
    return msg


# ---------------------------------------------------------------------- the TOML file
HOSTILE = {
    "a 100 000-part dotted key": ("a." * 100_000 + "a = 1\n", "dots"),
    "arrays nested 10 000 deep": ("x = " + "[" * 10_000 + "]" * 10_000 + "\n", "nested"),
    "inline tables nested 5 000 deep": ("x = " + "{a = " * 5000 + "1" + "}" * 5000 + "\n", "nested"),
    "a 200 000-character key": ("[network]\n" + "k" * 200_000 + " = 1\n", f"more than {MAX_KEY_CHARS}"),
    "a 200 000-character quoted key": ('[network]\n"' + "q" * 200_000 + '" = 1\n', f"more than {MAX_KEY_CHARS}"),
    "more than the size cap": ("# " + "x" * MAX_BYTES + "\n", "kB"),
    "a dotted table header": ("[" + "b." * 1000 + "b]\n", "dots"),
}


@pytest.mark.parametrize("case", list(HOSTILE))
def test_hostile_toml_is_refused_before_the_parser_grows(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                         case: str) -> None:
    text, fragment = HOSTILE[case]
    toml = tmp_path / "hostile.toml"
    toml.write_text('name = "hostile"\n' + text)
    msg = build_refused(capsys, tmp_path, toml, fragment)
    assert len(msg) < len(str(toml)) + LINE_BUDGET + 100, msg


def test_the_scan_ignores_strings_and_comments(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Dots and brackets inside strings and comments are not structure: a valid file stays valid."""
    toml = write_toml(tmp_path / "ok.toml", extra={"network": {"bbox": []}})
    text = toml.read_text().replace('name = "tinytest"', 'name = "tinytest"  # ' + "[{." * 500)
    text += '\n[demand]\n' if "[demand]" not in text else ""
    toml.write_text(text)
    from twin.config import load_config

    assert load_config(toml).name == "tinytest"
    deep_ok = "x = " + "[" * MAX_DEPTH + "]" * MAX_DEPTH
    from twin.tomlfile import scan

    scan(deep_ok, "t")
    scan("a = '" + "." * (10 * MAX_DOTS_PER_LINE) + "'", "t")
    scan('a = """\n' + "[[[[[[[[[[[." * 10 + '\n"""', "t")


@FUZZ
@given(section=st.sampled_from(["", *SECTIONS]), key_len=st.integers(1, 20_000), value_len=st.integers(0, 20_000))
@example(section="network", key_len=60, value_len=20_000)
def test_unknown_keys_and_values_are_quoted_short(tmp_path: Path, capsys: pytest.CaptureFixture, section: str,
                                                  key_len: int, value_len: int) -> None:
    key = ("z" * key_len)
    toml = write_toml(tmp_path / "long.toml")
    head = f"[{section}]\n" if section else ""
    body = f'{key} = "{"v" * value_len}"\n'
    text = toml.read_text()
    toml.write_text(head + body + text if section == "" else text + head + body)
    msg = build_refused(capsys, tmp_path, toml)
    assert len(msg) < len(str(toml)) + LINE_BUDGET + 700, msg  # (the known keys of the section may be listed)
    assert "z" * (QUOTE_CHARS + 1) not in msg and "v" * (QUOTE_CHARS + 1) not in msg


# ---------------------------------------------------------------------- config ranges
def _numeric_fields() -> list[tuple[str, dataclasses.Field]]:
    out = []
    for sec in SECTIONS:
        cls = typing.get_type_hints(ScenarioConfig)[sec]
        hints = typing.get_type_hints(cls)
        out += [(sec, f) for f in dataclasses.fields(cls) if hints[f.name] in (int, float)]
    return out


def test_every_count_period_and_duration_has_both_bounds() -> None:
    open_ended = [f"{s}.{f.name}" for s, f in _numeric_fields() if f.metadata.get("lo") is None
                  or f.metadata.get("hi") is None]
    assert open_ended == []


WORK = {
    "a pedestrian every microsecond": ({"demand": {"pedestrian_period_s": 0.000001}}, "demand.pedestrian_period_s"),
    "too many trips": ({"demand": {"pedestrian_period_s": 0.01, "duration_s": 3600.0}}, f"more than {MAX_TRIPS}"),
    "too many SUMO steps": ({"demand": {"step_s": 0.01, "duration_s": 86400.0, "pedestrian_period_s": 60.0,
                                        "vehicle_period_s": 60.0}}, f"more than {MAX_SIM_STEPS}"),
    "a step of a nanosecond": ({"demand": {"step_s": 1e-9}}, "demand.step_s"),
    "too many building lots": ({"network": {"blocks_x": 200, "blocks_y": 200}, "buildings": {"lots_x": 20,
                                                                                             "lots_y": 20}},
                               f"more than {MAX_LOTS}"),
    "a city wider than a district": ({"network": {"width_m": 1e7}}, "network.width_m"),
    "a day of trips shorter than min": ({"demand": {"min_trip_m": 1e9}}, "demand.min_trip_m"),
}


@pytest.mark.parametrize("case", list(WORK))
def test_work_beyond_the_machine_is_refused_at_once(tmp_path: Path, capsys: pytest.CaptureFixture, case: str) -> None:
    extra, fragment = WORK[case]
    toml = write_toml(tmp_path / "big.toml", extra=extra)
    build_refused(capsys, tmp_path, toml, fragment)


@FUZZ
@given(ped=st.floats(0.01, 10.0), veh=st.floats(0.01, 10.0), duration=st.floats(1.0, 86400.0),
       warmup=st.floats(0.0, 86400.0))
def test_demand_within_bounds_or_refused_naming_them(tmp_path: Path, capsys: pytest.CaptureFixture, ped: float,
                                                     veh: float, duration: float, warmup: float) -> None:
    """Any demand either fits the bounds or is refused in one line before anything runs."""
    from twin.config import load_config
    from twin.errors import TwinError

    toml = write_toml(tmp_path / "d.toml", extra={"demand": {"pedestrian_period_s": ped, "vehicle_period_s": veh,
                                                             "duration_s": duration, "warmup_s": warmup}})
    trips = (duration + warmup) * (1 / ped + 1 / veh)
    try:
        load_config(toml)
    except TwinError as e:
        assert trips > MAX_TRIPS and "trips" in str(e) and "; " in str(e)
    else:
        assert trips <= MAX_TRIPS


# ---------------------------------------------------------------------- --set
def test_a_bad_set_value_is_refused_before_the_build(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    toml = write_toml(tmp_path / "tinytest.toml")
    fresh = tmp_path / "fresh-cache"  # no bundle: a build would take seconds and write here
    base = ["train", toml, "--algo", "maddpg", "--episodes", "2", "--out", tmp_path / "r", "--cache-dir", fresh]
    for bad, fragment in ((["--set", "gamma=7"], "gamma"), (["--set", "nokey=1"], "unknown key 'nokey'"),
                          (["--set", "episode_steps=100000"], "episode_steps"),
                          (["--set", "hidden=" + "[" * 5000], "nested"),
                          (["--set", "k" * 100_000 + "=1"], "unknown key")):
        msg = refused(*cli(capsys, *base, *SMALL[:2], *bad)[::2], fragment)
        assert len(msg) < 2000, msg
        assert not fresh.exists() and not (tmp_path / "r").exists()  # refused before any build


# ---------------------------------------------------------------------- every refusal has a fix
ARGPARSE = [
    (["frobnicate"], "unknown command 'frobnicate'"),
    (["evaluate", "R", "--coverage", "bogus"], "--coverage 'bogus' is not a choice; use one of pis, fa, snapshot"),
    (["evaluate", "R", "--split", "x" * 5000], "--split 'xxx"),
    (["train", "tiny"], "the following arguments are required"),
    (["info", "tiny", "--nope", "y" * 5000], "unrecognized arguments"),
    (["simulate", "tiny", "--steps"], "--steps expected one argument"),
    (["verify", "tiny", "--method", "zz"], "--method 'zz' is not a method; use one of"),
    (["verify", "tiny", "--samples", "9" * 5000], "--samples"),
    (["info", "a" * 100_000], "unknown scenario 'aaa"),
    (["info", "/b" * 2000 + ".toml"], "no such scenario file"),
]


@pytest.mark.parametrize(("argv", "fragment"), ARGPARSE, ids=[a[0] + " " + f[:20] for a, f in ARGPARSE])
def test_argparse_refusals_have_a_fix(capsys: pytest.CaptureFixture, argv: list[str], fragment: str) -> None:
    msg = refused(*cli(capsys, *argv)[::2], fragment)
    assert len(msg) < LINE_BUDGET + 400, msg


def _message(node: ast.expr) -> str | None:
    """The literal text of a message expression (an f-string's fields as {}), None when not literal."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        return "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in node.values)
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        a, b = _message(node.left), _message(node.right)
        return None if a is None or b is None else a + b
    return None


def test_every_error_message_names_a_fix() -> None:
    """Every ``TwinError("...")`` in twin/ reads "<problem>; <fix>"."""
    import twin

    root = Path(twin.__file__).parent
    seen, missing = 0, []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "TwinError" and node.args:
                text = _message(node.args[0])
                if text is not None:
                    seen += 1
                    if "; " not in text:
                        missing.append(f"{path.relative_to(root)}:{node.lineno}: {text[:80]}")
    assert seen > 300 and missing == [], missing


def test_an_out_of_range_message_names_key_bound_and_fix(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    toml = write_toml(tmp_path / "r.toml", extra={"demand": {"step_s": 0.001}})
    msg = build_refused(capsys, tmp_path, toml, "demand.step_s = 0.001 is out of range", "use a value >= 0.01")
    assert math.isclose(float(msg.split(">= ")[1].split()[0]), 0.01)


# ---------------------------------------------------------------------- files a scenario names
@pytest.mark.parametrize("compressed", [False, True])
def test_a_network_file_over_the_cap(tmp_path: Path, capsys: pytest.CaptureFixture, tiny_scenario, compressed: bool,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """A .net.xml over the cap, counted decompressed for .gz (a compression bomb stops there); the
    cap lowered to a few kB so that a real network is over it."""
    import gzip

    from twin.city import netgen

    net = (tiny_scenario.folder / "net.net.xml").read_bytes()
    src = tmp_path / ("city.net.xml.gz" if compressed else "city.net.xml")
    src.write_bytes(gzip.compress(net) if compressed else net)
    monkeypatch.setattr(netgen, "MAX_NET_BYTES", len(net) // 2 if compressed else len(src.read_bytes()) - 1)
    toml = write_toml(tmp_path / "net.toml", extra={"network": {"source": "file", "file": src.name}})
    build_refused(capsys, tmp_path, toml, "network.file", "MiB", cache_made=True)


def test_demand_files_over_the_cap(tmp_path: Path, capsys: pytest.CaptureFixture,
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from twin.traffic import demand

    routes = tmp_path / "r.rou.xml"
    routes.write_text("<routes>" + " " * 5000 + "</routes>\n")
    monkeypatch.setattr(demand, "MAX_DEMAND_BYTES", 4096)
    toml = write_toml(tmp_path / "dem.toml", extra={"demand": {"source": "files", "files": [routes.name]}})
    build_refused(capsys, tmp_path, toml, "demand.files", "MiB", cache_made=True)


def test_an_error_line_stays_a_line(capsys: pytest.CaptureFixture) -> None:
    """Whatever a message quotes: words cut to 240 characters, the line to 2000, its fix kept."""
    from twin.cli.main import LINE_CHARS, TOKEN_CHARS, _error

    for message in ("word " * 5000 + "; do this", "x" * 100_000 + "; do this", "a\nb\r\nc; do this"):
        capsys.readouterr()
        assert _error(message) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.rstrip().endswith("; do this"), err[-100:]
        assert len(err) < LINE_CHARS + 40 and max(len(w) for w in err.split()) <= TOKEN_CHARS + 3
