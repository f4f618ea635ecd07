"""Bad inputs that fail before anything is built: scenario names and values, flags, OSM coordinates,
output paths. Each ends in one line and exit 2, and nothing outside the cache is written."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import subprocess
import typing
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from tests.fuzz.helpers import cli, refused, snapshot, write_toml
from twin.config import NAME_RE, SECTIONS, ScenarioConfig
from twin.scenario import list_scenarios

FUZZ = settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])


# ---------------------------------------------------------------------- scenario names
BAD_NAMES = ["../../escape/x", "/tmp/abs", "a/b", "..", ".", "", "x" * 300, "x" * 65, "--help", "-x", "a b",
             "naïve", "tab\tname", ".hidden", "_under", "new\nline"]


@FUZZ
@given(name=st.one_of(st.sampled_from(BAD_NAMES), st.text(min_size=0, max_size=80)))
@example(name="../../escape/x")
def test_scenario_name_is_a_safe_slug(tmp_path: Path, capsys: pytest.CaptureFixture, name: str) -> None:
    if NAME_RE.match(name):
        return  # a valid name would build; the property is about the others
    work = tmp_path / "w" / "a" / "b"
    work.mkdir(parents=True, exist_ok=True)
    toml = work / "trav.toml"
    try:
        write_toml(toml, top={"name": name})
    except UnicodeEncodeError:
        return  # lone surrogates cannot be written to a file at all
    cache = work / "cache"
    before = snapshot(tmp_path)
    rc, _, err = cli(capsys, "build", toml, "--cache-dir", cache)
    msg = refused(rc, err)
    assert "name" in msg or "TOML" in msg
    assert snapshot(tmp_path) == before  # no bundle, no folder, anywhere


def test_bad_name_in_the_scenario_folder_is_listed_invalid(capsys: pytest.CaptureFixture) -> None:
    folder = Path(os.environ["TWIN_SCENARIO_DIR"])
    folder.mkdir(parents=True, exist_ok=True)
    write_toml(folder / "long.toml", top={"name": "y" * 300})
    rc, out, err = cli(capsys, "scenarios", "--json")
    assert rc == 0 and "Traceback" not in err
    row = {r["name"]: r for r in json.loads(out)}["long"]
    assert row["ok"] is False and "not a valid scenario name" in row["error"]


def test_file_name_without_a_name_key_must_be_a_slug(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    p = tmp_path / "my city.toml"
    p.write_text('[network]\nsource = "grid"\n')
    refused(*cli(capsys, "build", p, "--cache-dir", tmp_path / "c")[::2], "add name =")
    assert not (tmp_path / "c").exists()


def test_empty_scenario_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    for text in ("", "# only a comment\n"):
        p = tmp_path / "empty.toml"
        p.write_text(text)
        refused(*cli(capsys, "info", p, "--cache-dir", tmp_path / "c")[::2], "empty")
    assert not (tmp_path / "c").exists()


# ---------------------------------------------------------------------- TOML values
def _fields() -> list[tuple[str, dataclasses.Field, type]]:
    out = []
    for sec in SECTIONS:
        cls = typing.get_type_hints(ScenarioConfig)[sec]
        hints = typing.get_type_hints(cls)
        out += [(sec, f, hints[f.name]) for f in dataclasses.fields(cls)]
    return out


FIELDS = _fields()
NUMERIC = [(s, f, h) for s, f, h in FIELDS if h in (int, float) and (f.metadata.get("lo") is not None
                                                                      or f.metadata.get("hi") is not None)]


@st.composite
def bad_value(draw: st.DrawFn) -> tuple[str, str, object]:
    """(section, key, value) with a value the field must refuse: out of range, or of a wrong type."""
    kind = draw(st.sampled_from(["range", "type"]))
    if kind == "range":
        sec, f, hint = draw(st.sampled_from(NUMERIC))
        lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
        sides = [s for s, b in (("lo", lo), ("hi", hi)) if b is not None]
        side = draw(st.sampled_from(sides))
        step = draw(st.integers(1, 10**6)) if hint is int else draw(st.floats(1e-6, 1e9))
        value = (lo - step if side == "lo" else hi + step)
        if f.metadata.get("lo_open") and side == "lo" and draw(st.booleans()):
            value = lo
        return sec, f.name, int(value) if hint is int else float(value)
    sec, f, hint = draw(st.sampled_from(FIELDS))
    if hint in (int, float):
        value = draw(st.sampled_from(["ten", True, [1], {"x": 1}] + ([1.5] if hint is int else [])))
    elif hint is bool:
        value = draw(st.sampled_from([1, "yes", 0.0]))
    elif hint is str:
        value = draw(st.sampled_from([3, 1.5, False, [], "no-such-choice"] if f.metadata.get("choices")
                                     else [3, 1.5, False, []]))
    else:
        value = draw(st.sampled_from(["a string", 3, [1, 2, 3], [{"x": 1}]]))
    return sec, f.name, value


def _toml_value(v: object) -> str:
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return json.dumps(v)


@FUZZ
@given(case=bad_value())
@example(case=("radio", "tx_power_dbm", -51.0))
@example(case=("uavs", "count", 0))
@example(case=("demand", "duration_s", math.inf))
@example(case=("coverage", "epsilon", math.nan))
def test_bad_toml_value_names_its_key(tmp_path: Path, capsys: pytest.CaptureFixture, case: tuple) -> None:
    sec, key, value = case
    toml = write_toml(tmp_path / "bad.toml")
    text = toml.read_text().replace(f"[{sec}]\n", f"[{sec}]\n{key} = {_toml_value(value)}\n", 1)
    if f"[{sec}]" not in text:
        text += f"[{sec}]\n{key} = {_toml_value(value)}\n"
    lines, seen = [], set()
    for ln in text.splitlines():  # the new key replaces one the file already sets
        k = (ln.split("=")[0].strip(), len([x for x in lines if x.startswith("[")]))
        if "=" in ln and k in seen:
            continue
        seen.add(k)
        lines.append(ln)
    toml.write_text("\n".join(lines) + "\n")
    before = snapshot(tmp_path)
    rc, _, err = cli(capsys, "build", toml, "--cache-dir", tmp_path / "cache")
    msg = refused(rc, err)
    assert key in msg or "TOML" in msg, msg
    assert snapshot(tmp_path) == before


# ---------------------------------------------------------------------- flags
# (command line before the flag, flag) for every numeric flag; each must refuse what it cannot use
FLAGS = [
    (["simulate", "tiny"], "--steps"), (["simulate", "tiny"], "--every"),
    (["verify", "tiny"], "--samples"), (["verify", "tiny"], "--alpha"), (["verify", "tiny"], "--users"),
    (["verify", "tiny"], "--step"), (["verify", "tiny"], "--seed"), (["verify", "tiny"], "--continuous"),
    (["train-predictor", "tiny"], "--epochs"), (["train-predictor", "tiny"], "--seconds"),
    (["train-predictor", "tiny"], "--hidden"), (["train-predictor", "tiny"], "--seed"),
    (["train", "tiny", "--algo", "maddpg", "--out", "R", "--episodes", "2"], "--seed"),
    (["train", "tiny", "--algo", "maddpg", "--out", "R", "--seed", "0"], "--episodes"),
    (["train", "tiny", "--algo", "maddpg", "--out", "R", "--episodes", "2"], "--threads"),
    (["evaluate", "R"], "--episodes"),
    (["record", "tiny"], "--steps"), (["record", "tiny"], "--seed"),
    (["view", "tiny"], "--port"), (["view", "tiny"], "--steps"), (["view", "tiny"], "--seed"),
    (["experiment", "paper", "--out", "E"], "--seeds"), (["experiment", "paper", "--out", "E"], "--workers"),
    (["import-osm", "x.osm", "--name", "x"], "--duration-s"),
    (["bench", "los"], "--seed"),
]
BAD_NUMBERS = ["-1", "nan", "inf", "-inf", "1e12", "1000000000000", str(2**64), "abc", "", "0x10", "1.5e400"]
ALWAYS_BAD = {"--seed": ["-1", str(2**64)], "--samples": ["1e12", "1000000000000", "0"], "--every": ["nan", "inf", "0"],
              "--port": ["0", "70000"], "--episodes": ["0"], "--threads": ["0"], "--steps": ["0"]}


def _allowed(flag: str, text: str) -> bool:
    """Whether ``text`` is a value the flag accepts (then the case says nothing about refusals)."""
    try:
        x = float(text)
    except ValueError:
        return False
    if not math.isfinite(x):
        return False
    if flag in ("--every", "--seconds", "--alpha", "--duration-s"):
        return {"--every": 0 < x <= 86400, "--seconds": 0 < x <= 1e6, "--alpha": 0 <= x < 1,
                "--duration-s": 0 < x <= 86400}[flag]
    return False  # whole-number flags: every BAD_NUMBERS entry is negative, huge, fractional or not a number


@pytest.mark.parametrize(("head", "flag"), FLAGS, ids=[f"{h[0]} {f}" for h, f in FLAGS])
@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=st.one_of(st.sampled_from(BAD_NUMBERS), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                       st.integers(min_value=-(2**70), max_value=-1).map(str)))
def test_numeric_flag_ranges(tmp_path: Path, capsys: pytest.CaptureFixture, head: list[str], flag: str,
                             value: str) -> None:
    if _allowed(flag, value) and value not in ALWAYS_BAD.get(flag, []):
        return
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        before = snapshot(tmp_path)
        rc, _, err = cli(capsys, *head, f"{flag}={value}")
        refused(rc, err, flag)
        assert snapshot(tmp_path) == before  # no run folder, no recording, no cache
    finally:
        os.chdir(cwd)


def test_verify_seed_minus_one_and_simulate_every_nan(capsys: pytest.CaptureFixture) -> None:
    refused(*cli(capsys, "verify", "tiny", "--seed", "-1")[::2], "--seed -1")
    refused(*cli(capsys, "simulate", "tiny", "--every", "nan")[::2], "--every")
    refused(*cli(capsys, "verify", "tiny", "--samples", "1e12")[::2], "--samples")


# ---------------------------------------------------------------------- OSM coordinates
def _osm(lat: str, lon: str) -> str:
    nodes = [(52.5200, 13.4000), (52.5200, 13.4020), (52.5211, 13.4020), (52.5211, 13.4000)]
    xml = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test">']
    for i, (la, lo) in enumerate(nodes, 1):
        la_s, lo_s = (lat, lon) if i == 2 else (f"{la:.7f}", f"{lo:.7f}")
        xml.append(f'<node id="{i}" version="1" lat="{la_s}" lon="{lo_s}"/>')
    xml.append('<way id="1" version="1"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/>'
               '<tag k="highway" v="residential"/></way>')
    xml.append('<way id="2" version="1"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/><nd ref="1"/>'
               '<tag k="building" v="yes"/></way>')
    return "\n".join(xml + ["</osm>"]) + "\n"


OUT_OF_RANGE = st.one_of(st.floats(min_value=180.0001, max_value=1e9), st.floats(min_value=-1e9, max_value=-180.0001))
NOT_A_NUMBER = st.sampled_from(["nan", "inf", "-inf", "1e400", "abc", "", "52.5.1", "0x10", "--1"])


@FUZZ
@given(which=st.sampled_from(["lat", "lon"]), value=st.one_of(OUT_OF_RANGE.map(lambda v: f"{v:.6f}"), NOT_A_NUMBER),
       lat_only=st.floats(min_value=90.0001, max_value=180.0).map(lambda v: f"{v:.6f}"))
@example(which="lat", value="1000", lat_only="95")
def test_osm_invalid_coordinates(tmp_path: Path, capsys: pytest.CaptureFixture, which: str, value: str,
                                 lat_only: str) -> None:
    """A node outside the globe (or not a number) in an extract: refused, nothing imported."""
    lat, lon = (value, "13.4020000") if which == "lat" else ("52.5200000", value)
    for la, lo in ((lat, lon), (lat_only, "13.4020000")):
        src = tmp_path / "bad.osm"
        src.write_text(_osm(la, lo))
        scen_dir = Path(os.environ["TWIN_SCENARIO_DIR"])
        before = snapshot(scen_dir)
        rc, _, err = cli(capsys, "import-osm", src, "--name", "bad", "--cache-dir", tmp_path / "cache")
        refused(rc, err)
        assert snapshot(scen_dir) == before  # no scenario file, no copy of the extract


# ---------------------------------------------------------------------- output paths
@pytest.fixture()
def locked_dirs(tmp_path: Path):  # noqa: ANN201 - a generator fixture
    """Folders nobody may write in: read-only (binds all but root) and immutable (binds root too,
    where chattr is allowed); empty list entries where the machine cannot make one."""
    made: list[Path] = []
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        made.append(ro)
    imm = tmp_path / "immutable"
    imm.mkdir()
    r = subprocess.run(["chattr", "+i", str(imm)], capture_output=True, check=False) if shutil.which("chattr") else None
    if r is not None and r.returncode == 0:
        made.append(imm)
    try:
        yield made
    finally:
        if r is not None and r.returncode == 0:
            subprocess.run(["chattr", "-i", str(imm)], check=False)
        for d in made:
            d.chmod(0o755)


def _unwritable(tmp_path: Path, locked: list[Path]) -> list[tuple[str, Path]]:
    a_file = tmp_path / "a-file"
    a_file.write_text("keep me\n")
    cases = [("a file as folder", a_file), ("below a file", a_file / "sub"), ("kernel pseudo-fs", Path("/proc/twin-x")),
             ("sysfs", Path("/sys/twin-x"))]
    return cases + [(f"locked folder {d.name}", d / "out") for d in locked]


def _commands(out: Path, toml: Path, run: Path) -> dict[str, list]:
    return {
        "train": ["train", toml, "--algo", "maddpg", "--episodes", "1", "--out", out],
        "report": ["report", run, "--out", out],
        "experiment": ["experiment", "paper", "--scenario", toml, "--second", "", "--out", out],
        "demo": ["demo", toml, "--out", out],
    }


@pytest.mark.parametrize("command", ["train", "report", "experiment", "demo"])
def test_unwritable_out_folder(tmp_path: Path, capsys: pytest.CaptureFixture, command: str,
                               locked_dirs: list[Path]) -> None:
    toml = write_toml(tmp_path / "tinytest.toml")
    run = tmp_path / "run"
    run.mkdir()
    for what, out in _unwritable(tmp_path, locked_dirs):
        before = snapshot(tmp_path)
        rc, _, err = cli(capsys, *_commands(out, toml, run)[command])
        refused(rc, err, "--out")
        assert snapshot(tmp_path) == before, what


def test_unwritable_record_file(tmp_path: Path, capsys: pytest.CaptureFixture, locked_dirs: list[Path]) -> None:
    toml = write_toml(tmp_path / "tinytest.toml")
    folder = tmp_path / "x.rrd"
    folder.mkdir()
    cases = [folder, Path("/proc/twin.rrd"), Path("/sys/twin.rrd"), tmp_path / "a-file" / "x.rrd",
             tmp_path / "missing" / "x.rrd", *(d / "x.rrd" for d in locked_dirs)]
    (tmp_path / "a-file").write_text("keep me\n")
    for out in cases:
        before = snapshot(tmp_path)
        rc, _, err = cli(capsys, "record", toml, "--steps", "2", "--out", out)
        refused(rc, err, "--out")
        assert snapshot(tmp_path) == before, out


def test_unwritable_cache_and_checkpoint(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    toml = write_toml(tmp_path / "tinytest.toml")
    a_file = tmp_path / "a-file"
    a_file.write_text("keep me\n")
    for cache in (a_file, a_file / "sub", Path("/proc/twin-cache")):
        before = snapshot(tmp_path)
        refused(*cli(capsys, "build", toml, "--cache-dir", cache)[::2], "cache")
        assert snapshot(tmp_path) == before
    for ckpt in (tmp_path, Path("/proc/p.pt"), a_file / "p.pt"):
        refused(*cli(capsys, "train-predictor", toml, "--checkpoint", ckpt)[::2], "--checkpoint")


# ---------------------------------------------------------------------- the viewer's address
def _free_port() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("0.0.0.0", 0))
        return str(s.getsockname()[1])


def test_view_off_loopback_warns(capsys: pytest.CaptureFixture) -> None:
    rc, _, err = cli(capsys, "view", "atlantis", "--host", "0.0.0.0", "--port", _free_port())
    refused(rc, err, "unknown scenario", alone=False)
    lines = err.strip().splitlines()
    assert len(lines) == 2 and lines[0].startswith("twin: warning: --host 0.0.0.0") and "127.0.0.1" in lines[0]
    rc, _, err = cli(capsys, "view", "atlantis", "--host", "127.0.0.1", "--port", _free_port())
    refused(rc, err, "unknown scenario")  # alone: no warning on loopback


def test_bundled_scenarios_still_valid() -> None:
    from twin.config import load_config

    for name, path in list_scenarios().items():
        assert NAME_RE.match(load_config(path).name), name
