"""Bad files written earlier: damaged bundle files, garbage checkpoints, another tool's run.json, a
resume in a changed world, a failed start, torn metrics lines. Each bad one ends in one line and
exit 2 and leaves every file as it was; the recoverable ones recover and lose at most one record."""

from __future__ import annotations

import json
import shutil
import struct
import zipfile
from pathlib import Path

import pytest
import torch

from tests.fuzz.helpers import SMALL, cli, copy_bundle, refused, snapshot, tiny_world, write_toml
from twin.cli import main
from twin.planning.rundir import RunDir
from twin.scenario import Scenario

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def world(tiny_scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A scenario file, a cache holding its bundle, and a finished 4-episode maddpg run."""
    return tiny_world(tiny_scenario, tmp_path_factory, "fuzz-world", episodes=4)


def _private_run(world: dict[str, Path], tmp_path: Path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(world["run"], run)
    return run


# ---------------------------------------------------------------------- bundles
def _flip_data(path: Path) -> None:
    """Flip one byte inside the first compressed member of an .npz (its data, not its header)."""
    raw = bytearray(path.read_bytes())
    n, e = struct.unpack("<HH", raw[26:30])
    at = 30 + n + e + 5
    raw[at] ^= 0xFF
    path.write_bytes(bytes(raw))


CORRUPT = {
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]),
    "bit-flipped": _flip_data,
    "empty": lambda p: p.write_bytes(b""),
    "garbage": lambda p: p.write_bytes(b"\x00garbage" * 50),
}
CASES = [(f, c) for f in ("traffic.npz", "buildings.npz", "streets.npz") for c in CORRUPT] + \
        [("manifest.json", "truncated"), ("manifest.json", "garbage"), ("manifest.json", "empty")]


@pytest.mark.parametrize(("name", "how"), CASES, ids=[f"{f}-{c}" for f, c in CASES])
def test_damaged_bundle_file(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture, name: str,
                             how: str) -> None:
    cache = tmp_path / "cache"
    bundle = copy_bundle(world["bundle"], cache)
    CORRUPT[how](bundle / name)
    before = snapshot(cache)
    commands = [["info", world["toml"]]]
    if name == "traffic.npz" and how == "bit-flipped":  # every reader of the bundle, once
        commands += [["simulate", world["toml"], "--steps", "2"], ["verify", world["toml"], "--users", "1",
                                                                   "--samples", "10"],
                     ["train", world["toml"], "--algo", "kmeans", "--episodes", "1", "--out", tmp_path / "r", *SMALL]]
    for argv in commands:
        rc, _, err = cli(capsys, *argv, "--cache-dir", cache)
        refused(rc, err, "damaged" if name != "manifest.json" or how != "x" else "", "twin build tinytest --force")
        assert snapshot(cache) == before
    assert not (tmp_path / "r").exists()


def test_force_rebuild_over_a_linked_bundle(world: dict[str, Path], tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    elsewhere = copy_bundle(world["bundle"], tmp_path / "elsewhere")
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / elsewhere.name).symlink_to(elsewhere, target_is_directory=True)
    kept = snapshot(elsewhere)
    rc, _, err = cli(capsys, "build", world["toml"], "--force", "--cache-dir", cache)
    assert rc == 0, err
    assert sorted(p.name for p in cache.iterdir()) == [elsewhere.name]  # no .old-*, no .tmp-*
    assert (cache / elsewhere.name).is_dir() and not (cache / elsewhere.name).is_symlink()
    assert snapshot(elsewhere) == kept  # what the link pointed at is left alone


# ---------------------------------------------------------------------- checkpoints
def _torch_list(p: Path) -> None:
    torch.save([1, 2, 3], p)


def _torch_foreign(p: Path) -> None:
    torch.save({"format": 99, "agent": {}}, p)


def _zip_garbage(p: Path) -> None:
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("archive/data.pkl", b"\x80\x02garbage")


BAD_CKPT = {"garbage": lambda p: p.write_bytes(bytes(range(256)) * 4), "truncated":
            lambda p: p.write_bytes(p.read_bytes()[:200]), "empty": lambda p: p.write_bytes(b""),
            "a list": _torch_list, "foreign format": _torch_foreign, "zip of garbage": _zip_garbage}


@pytest.mark.parametrize("how", list(BAD_CKPT))
def test_garbage_checkpoint(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture, how: str) -> None:
    run = _private_run(world, tmp_path)
    BAD_CKPT[how](run / "checkpoints" / "ckpt-000004.pt")
    before = snapshot(run)
    for argv in (["train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run, "--resume"],
                 ["evaluate", run, "--episodes", "1"]):
        rc, _, err = cli(capsys, *argv, "--cache-dir", world["cache"])
        refused(rc, err, "ckpt-000004.pt", "delete it")
        assert snapshot(run) == before


# ---------------------------------------------------------------------- run folders
FOREIGN = {
    "empty object": "{}", "a list": "[1, 2]", "not JSON": "this is not json", "another tool's": json.dumps(
        {"name": "wandb-run", "version": 3, "config": {"lr": 0.1}}),
    "wrong types": json.dumps({"format": 1, "algo": 3, "seed": "zero", "scenario": "tinytest", "config": {}}),
    "newer format": None, "no scenario": None, "torn": None,
}


def _foreign_text(how: str, original: str) -> str:
    run = json.loads(original)
    if how == "newer format":
        return json.dumps({**run, "format": run["format"] + 1})
    if how == "no scenario":
        return json.dumps({k: v for k, v in run.items() if k != "scenario"})
    if how == "torn":
        return original[: len(original) // 2]
    return FOREIGN[how]


@pytest.mark.parametrize("how", list(FOREIGN))
def test_foreign_run_json(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture, how: str) -> None:
    run = _private_run(world, tmp_path)
    (run / "run.json").write_text(_foreign_text(how, (run / "run.json").read_text()))
    before = snapshot(run)
    for argv in (["evaluate", run], ["train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run,
                                     "--resume", "--cache-dir", world["cache"]],
                 ["report", run, "--out", tmp_path / "report"], ["record", world["toml"], "--policy", run,
                                                                 "--out", tmp_path / "x.rrd"]):
        rc, _, err = cli(capsys, *argv)
        refused(rc, err, "run.json")
        assert snapshot(run) == before
    assert not (tmp_path / "x.rrd").exists()


def test_a_run_folder_of_an_older_format_is_refused_with_the_retraining_command(
        world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A run folder written before the run format changed (its planning config has keys this twin
    does not know) is refused by every command that reads it, naming the command that retrains it."""
    run = _private_run(world, tmp_path)
    old = json.loads((run / "run.json").read_text())
    old["format"] = 1
    old["config"]["observe_density"] = False  # a key of the older planning config
    (run / "run.json").write_text(json.dumps(old))
    before = snapshot(run)
    for argv in (["evaluate", run], ["train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run,
                                     "--resume", "--cache-dir", world["cache"]],
                 ["report", run, "--out", tmp_path / "report"]):
        rc, _, err = cli(capsys, *argv)
        msg = refused(rc, err, f"run folder {run} was written by an older twin", "retrain it with 'twin train ")
        assert f"--algo {old['algo']} --seed {old['seed']}" in msg
        assert snapshot(run) == before


def test_a_run_folder_of_format_2_is_read(world: dict[str, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture) -> None:
    """Format 2 kept the learners' keys flat in [planning] (sac_* and bo_* named so): such a folder
    evaluates and resumes as the nested run it is."""
    from twin.planning.rundir import RENAMED

    run = _private_run(world, tmp_path)
    new = json.loads((run / "run.json").read_text())
    back = {v: k for k, v in RENAMED.items()}

    def flat(d: dict) -> dict:
        out = {k: v for k, v in d.items() if not isinstance(v, dict)}
        for sec, vals in d.items():
            if isinstance(vals, dict):
                out.update({back.get(f"{sec}.{k}", k): v for k, v in vals.items()})
        return out

    old = {**new, "format": 2, "config": flat(new["config"]),
           "scenario_config": {**new["scenario_config"], "planning": flat(new["scenario_config"]["planning"])},
           "scenario_defaults": {**new["scenario_defaults"], "planning": flat(new["scenario_defaults"]["planning"])}}
    assert "gamma" in old["config"] and "training" not in old["config"]
    (run / "run.json").write_text(json.dumps(old))
    rc, out, err = cli(capsys, "evaluate", run, "--episodes", "1", "--json")
    assert rc == 0, err
    rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "5", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    assert rc == 0, err
    again = json.loads((run / "run.json").read_text())
    assert again["format"] == 3 and again["config"]["training"] == new["config"]["training"]


def test_run_json_is_a_folder_and_out_is_a_file(world: dict[str, Path], tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    (run / "run.json").mkdir(parents=True)
    refused(*cli(capsys, "evaluate", run)[::2], "run.json")
    a_file = tmp_path / "file"
    a_file.write_text("keep\n")
    refused(*cli(capsys, "train", world["toml"], "--algo", "kmeans", "--episodes", "1", "--out", a_file,
                 "--resume")[::2], "--out")
    assert a_file.read_text() == "keep\n"


# ---------------------------------------------------------------------- resume in another world
CHANGES = [("radio", "tx_power_dbm", -50.0), ("coverage", "epsilon", 0.5), ("uavs", "max_speed_mps", 5.0),
           ("planning.training", "gamma", 0.5), ("planning.maddpg", "policy_delay", 3),
           ("users", "min_presence_s", 21.0)]


@pytest.mark.parametrize(("sec", "key", "value"), CHANGES, ids=[f"{s}.{k}" for s, k, _ in CHANGES])
def test_resume_refuses_a_changed_world(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture,
                                        sec: str, key: str, value: float) -> None:
    run = _private_run(world, tmp_path)
    changed = write_toml(tmp_path / "tinytest.toml", extra={sec: {key: value}})
    before = snapshot(run)
    rc, _, err = cli(capsys, "train", changed, "--algo", "maddpg", "--episodes", "6", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    refused(rc, err, f"{sec}.{key}", repr(value))
    assert snapshot(run) == before


# ---------------------------------------------------------------------- a failed start
def test_failed_start_leaves_nothing(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    base = ["train", world["toml"], "--algo", "maddpg", "--episodes", "2", "--out", out, "--cache-dir", world["cache"]]
    rc, _, err = cli(capsys, *base, "--set", "episode_steps=100000")  # longer than the traffic
    refused(rc, err, "episode_steps")
    assert not out.exists()
    refused(*cli(capsys, *base, "--seed", str(2**70))[::2], "--seed")
    assert not out.exists()
    out.mkdir()
    refused(*cli(capsys, *base, "--set", "episode_steps=100000")[::2], "episode_steps")
    assert list(out.iterdir()) == []  # the folder it was given stays, empty
    rc, _, err = cli(capsys, *base, *SMALL)  # and the retry just works
    assert rc == 0, err
    assert [r["episode"] for r in RunDir(out).read_metrics()] == [1, 2]


# ---------------------------------------------------------------------- torn metrics lines
def _episodes(run: Path) -> list[int]:
    return [json.loads(line)["episode"] for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("line", [1, 3, 4])
def test_torn_line_costs_that_line(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture,
                                   line: int) -> None:
    run = _private_run(world, tmp_path)
    lines = (run / "metrics.jsonl").read_text().splitlines(keepends=True)
    lines[line - 1] = lines[line - 1][: len(lines[line - 1]) // 2] + "\n"  # torn in the middle of the file
    (run / "metrics.jsonl").write_text("".join(lines))
    rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    assert rc == 0, err
    assert _episodes(run) == [e for e in range(1, 7) if e != line]  # every intact record kept, none twice
    kept = [ln for i, ln in enumerate(lines, 1) if i != line]
    assert (run / "metrics.jsonl").read_text().splitlines(keepends=True)[: len(kept)] == kept


def test_torn_last_line_and_lines_after_the_checkpoint(world: dict[str, Path], tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    run = _private_run(world, tmp_path)
    m = run / "metrics.jsonl"
    rows = m.read_text().splitlines(keepends=True)
    full = [json.loads(r) for r in rows]
    # a kill mid-append of episode 5 (after the checkpoint of episode 4): a half line at the end
    m.write_text("".join(rows) + json.dumps({**full[-1], "episode": 5})[:30])
    rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "5", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    assert rc == 0, err
    assert _episodes(run) == [1, 2, 3, 4, 5]
    assert m.read_text().splitlines()[:4] == [r.rstrip("\n") for r in rows]  # earlier lines byte-identical


# ---------------------------------------------------------------------- the predictor checkpoint
def test_predictor_is_replaced_only_with_force(world: dict[str, Path], tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    cache = tmp_path / "cache"
    bundle = copy_bundle(world["bundle"], cache)
    (bundle / "predictor.pt").write_bytes(b"an older predictor")
    before = snapshot(cache)
    quick = ["--epochs", "1", "--seconds", "2", "--hidden", "8", "--cache-dir", cache]
    refused(*cli(capsys, "train-predictor", world["toml"], *quick)[::2], "predictor.pt exists", "--force")
    assert snapshot(cache) == before
    rc, _, err = cli(capsys, "train-predictor", world["toml"], *quick, "--force", "--json")  # what the errors advise
    assert rc == 0, err
    assert (bundle / "predictor.pt").read_bytes() != b"an older predictor"


@pytest.mark.parametrize(("key", "refuse"), [("planning.training.batch_size", False), ("radio.tx_power_dbm", True)])
def test_a_moved_default(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture, key: str,
                         refuse: bool) -> None:
    """A run made when twin's default was another: the world changed for radio (refused, saying why);
    not for planning, whose config the run keeps in run.json."""
    run = _private_run(world, tmp_path)
    info = json.loads((run / "run.json").read_text())
    *path, name = key.split(".")
    for part in ("scenario_config", "scenario_defaults"):
        table = info[part]
        for sec in path:
            table = table[sec]
        table[name] = 7  # what the file left at the default, and the default then
    (run / "run.json").write_text(json.dumps(info))
    argv = ["train", world["toml"], "--algo", "maddpg", "--episodes", "5", "--out", run, "--resume",
            "--cache-dir", world["cache"]]
    if refuse:
        before = snapshot(run)
        refused(*cli(capsys, *argv)[::2], key, "twin's default changed")
        assert snapshot(run) == before
    else:
        rc, _, err = cli(capsys, *argv)
        assert rc == 0, err


# ---------------------------------------------------------------------- forged files: types and ranges
MANIFESTS = {"[]": "[]", "null": "null", "a string": '"x"', "name a number": None, "another bundle's": None}


@pytest.mark.parametrize("how", list(MANIFESTS))
def test_forged_manifest(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture, how: str) -> None:
    cache = tmp_path / "cache"
    bundle = copy_bundle(world["bundle"], cache)
    m = json.loads((bundle / "manifest.json").read_text())
    text = MANIFESTS[how] or json.dumps({**m, "name": 3} if how == "name a number" else {**m, "config_hash": "f" * 16})
    (bundle / "manifest.json").write_text(text)
    before = snapshot(cache)
    for argv in (["info", world["toml"]], ["train", world["toml"], "--algo", "kmeans", "--episodes", "1", "--out",
                                           tmp_path / "r", *SMALL]):
        refused(*cli(capsys, *argv, "--cache-dir", cache)[::2], "damaged bundle", "twin build tinytest --force")
        assert snapshot(cache) == before


@pytest.mark.parametrize("how", ["truncated", "bit-flipped", "garbage", "another city's"])
def test_a_damaged_street_raster_is_rebuilt(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture,
                                            how: str) -> None:
    """street-mask.npz is a cache: damaged, it is made again (and training goes on)."""
    import numpy as np

    cache = tmp_path / "cache"
    bundle = copy_bundle(world["bundle"], cache)
    mask = bundle / "street-mask.npz"
    train = ["train", world["toml"], "--algo", "maddpg-pis", "--episodes", "2", "--cache-dir", cache, *SMALL]
    assert main([*map(str, train), "--out", str(tmp_path / "r0")]) == 0 and mask.is_file()  # made by the env
    good = mask.read_bytes()
    if how == "another city's":
        with np.load(mask) as d:
            np.savez(mask, mask=d["mask"][:-3], origin=d["origin"], cell=d["cell"])
    else:
        CORRUPT[how](mask)
    rc, _, err = cli(capsys, *train, "--out", tmp_path / "r")
    assert rc == 0 and "Traceback" not in err, err
    assert mask.read_bytes() == good  # rasterised again, the same


CKPT_FORGED = {"no total_steps": lambda p: {k: v for k, v in p.items() if k != "total_steps"},
               "episode 'abc'": lambda p: {**p, "episode": "abc"}, "due [1]": lambda p: {**p, "due": [1]},
               "episode of another file": lambda p: {**p, "episode": 3}, "negative steps": lambda p: {**p, "total_steps": -5},
               "a buffer elsewhere": lambda p: {**p, "buffer": "../../run.json"}, "agent a list": lambda p: {**p, "agent": []},
               "a journal count of -1": lambda p: {**p, "journal": -1},
               "a journal count '7'": lambda p: {**p, "journal": "7"}}


@pytest.mark.parametrize("how", list(CKPT_FORGED))
def test_forged_checkpoint_fields(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture,
                                  how: str) -> None:
    run = _private_run(world, tmp_path)
    path = run / "checkpoints" / "ckpt-000004.pt"
    torch.save(CKPT_FORGED[how](torch.load(path, weights_only=True)), path)
    before = snapshot(run)
    for argv in (["train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run, "--resume"],
                 ["evaluate", run, "--episodes", "1"]):
        refused(*cli(capsys, *argv, "--cache-dir", world["cache"])[::2], "ckpt-000004.pt", "delete it")
        assert snapshot(run) == before


RUN_FORGED = {"scenario_config a list": lambda r: {**r, "scenario_config": [1, 2]},
              "no scenario_config": lambda r: {k: v for k, v in r.items() if k != "scenario_config"},
              "scenario_hash a number": lambda r: {**r, "scenario_hash": 7},
              "seed -1": lambda r: {**r, "seed": -1}, "episodes 'x'": lambda r: {**r, "episodes": "x"}}


@pytest.mark.parametrize("how", list(RUN_FORGED))
def test_forged_run_json_fields(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture,
                                how: str) -> None:
    run = _private_run(world, tmp_path)
    (run / "run.json").write_text(json.dumps(RUN_FORGED[how](json.loads((run / "run.json").read_text()))))
    before = snapshot(run)
    rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    refused(rc, err, "run.json")
    assert snapshot(run) == before


def test_an_episode_count_the_metrics_do_not_hold(world: dict[str, Path], tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    run = _private_run(world, tmp_path)
    m = run / "metrics.jsonl"
    m.write_text("".join(m.read_text().splitlines(keepends=True)[:2]))  # the checkpoint says 4 episodes
    before = snapshot(run)
    rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    refused(rc, err, "metrics.jsonl", "holds 2 of the 4")
    assert snapshot(run) == before


@pytest.mark.parametrize("line", [1, 2, 3])
def test_a_record_after_a_torn_prefix_is_recovered(world: dict[str, Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture, line: int) -> None:
    """A line torn without its newline: the next record sits on the same line, and is kept."""
    run = _private_run(world, tmp_path)
    m = run / "metrics.jsonl"
    rows = m.read_text().splitlines(keepends=True)
    rows[line - 1] = rows[line - 1][: len(rows[line - 1]) // 2]  # cut mid-way, its newline with it
    m.write_text("".join(rows))
    assert [r["episode"] for r in RunDir(run).read_metrics()] == [e for e in (1, 2, 3, 4) if e != line]
    rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    assert rc == 0, err
    assert _episodes(run) == [e for e in range(1, 7) if e != line]


def test_temporaries_of_a_killed_writer_are_removed(world: dict[str, Path], tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    """What a writer killed mid-write leaves goes with the next resume; a file of the user's stays."""
    run = _private_run(world, tmp_path)
    stale = [run / "checkpoints" / ".ckpt-000006.pt.999999.tmp", run / "checkpoints" / "buffer-000004.npz.tmp.npz",
             run / ".metrics.jsonl.999999.tmp", run / "run.json.tmp"]
    for p in stale:
        p.write_bytes(b"half")
    (run / "notes.tmp").write_text("mine\n")
    rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "5", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    assert rc == 0, err
    assert [p for p in stale if p.exists()] == [] and (run / "notes.tmp").read_text() == "mine\n"


def test_a_forged_long_value_in_run_json_is_quoted_short(world: dict[str, Path], tmp_path: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    run = _private_run(world, tmp_path)
    info = json.loads((run / "run.json").read_text())
    info["scenario_config"]["radio"]["tx_power_dbm"] = "watt " * 20_000
    (run / "run.json").write_text(json.dumps(info))
    rc, _, err = cli(capsys, "train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run, "--resume",
                     "--cache-dir", world["cache"])
    msg = refused(rc, err, "radio.tx_power_dbm = 'watt watt")
    assert len(msg) < len(str(run)) + 400, msg


JOURNAL_DAMAGE = {"cut short": lambda p: p.write_bytes(p.read_bytes()[:4096 + 10]),
                  "its header overwritten": lambda p: p.write_bytes(b"\0" * 64 + p.read_bytes()[64:])}


@pytest.mark.parametrize("how", list(JOURNAL_DAMAGE))
def test_a_damaged_buffer_journal_is_one_line(world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture,
                                              how: str) -> None:
    run = _private_run(world, tmp_path)
    JOURNAL_DAMAGE[how](run / "checkpoints" / "buffer.journal")
    before = snapshot(run)
    argv = ["train", world["toml"], "--algo", "maddpg", "--episodes", "6", "--out", run, "--resume"]
    refused(*cli(capsys, *argv, "--cache-dir", world["cache"])[::2], "buffer.journal", "empty buffer")
    assert snapshot(run) == before
