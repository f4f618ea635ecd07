"""Recordings: the episode behind them, the .rrd that `rerun rrd verify` accepts, and bad input."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import TINY
from twin.errors import TwinError
from twin.viz.episode import run_episode


def _has_rerun_cli() -> bool:
    from twin.errors import TwinError
    from twin.viz.demo import rerun_command

    try:
        return bool(rerun_command())
    except TwinError:
        return False


needs_rerun_cli = pytest.mark.skipif(not _has_rerun_cli(), reason="the rerun CLI (rerun-sdk) is missing")


def tiny_toml(folder: Path) -> Path:
    """The tests' tiny scenario as a .toml the CLI can read (same build hash as the fixture)."""
    lines = [f'name = "{TINY["name"]}"', f"seed = {TINY['seed']}"]
    for sec, vals in TINY.items():
        if isinstance(vals, dict):
            lines.append(f"[{sec}]")
            lines.extend(f"{k} = {json.dumps(v)}" for k, v in vals.items())
    p = folder / "tinytest.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def twin(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "twin.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300, env={**os.environ})


@pytest.fixture(scope="module")
def episode(tiny_scenario):  # noqa: ANN001, ANN201
    return run_episode(tiny_scenario, 3, seed=1)


def test_episode_is_deterministic_and_flies_within_limits(tiny_scenario, episode) -> None:  # noqa: ANN001
    u = tiny_scenario.config.uavs
    stride = round(u.decision_interval_s / tiny_scenario.traffic.dt)
    again = run_episode(tiny_scenario, 3, seed=1)
    assert len(episode.frames) == len(again.frames) == 3 * stride + 1  # three legs, then the last decision
    for a, b in zip(episode.frames, again.frames):
        assert np.array_equal(a.uavs, b.uavs) and np.array_equal(a.serving, b.serving)
    for a, b in zip(episode.checks, again.checks):
        assert np.array_equal(a.p_fail, b.p_fail) and np.array_equal(a.samples, b.samples)
    poses = np.stack([f.uavs for f in episode.frames])
    assert poses.shape[1] == u.count
    assert ((poses[..., 2] >= u.altitude_min_m) & (poses[..., 2] <= u.altitude_max_m)).all()
    per_frame = np.linalg.norm(np.diff(poses[..., :2], axis=0), axis=-1)
    assert per_frame.max() <= u.max_speed_mps * tiny_scenario.traffic.dt + 1e-6
    # radio and coverage layers are filled: served users have a UAV, URLLC users are checked
    assert any((f.serving >= 0).any() for f in episode.frames)
    assert len(episode.checks) == 4 and all(len(c.users) for c in episode.checks)
    c = episode.checks[0]
    assert c.samples.shape[:2] == c.samples_los.shape == c.inside.shape and c.samples.shape[1] > 0
    assert episode.method == "pis" and episode.pilot == "kmeans"
    ts, ps = episode.pf_history(int(c.users[0]))
    assert len(ts) >= 1 and 0.0 <= ps.min()
    assert set(episode.metrics) >= {"throughput_mbps", "served_urllc", "served_embb", "verified_urllc", "reward"}


def test_the_sinks_show_the_envs_p_f(tiny_scenario, episode) -> None:  # noqa: ANN001
    """What the recorder and the viewer draw for a user at a step is what the env computed for the
    same seed: its P_f, Q_u, radius, draws and their LoS, and the association."""
    from twin.planning.baselines import KMeansPlanner
    from twin.planning.playback import fitting_env

    env = fitting_env(tiny_scenario, tiny_scenario.config.planning, "pis", 3)
    planner = KMeansPlanner(env)
    rng = np.random.default_rng([1, 1])
    obs, _ = env.reset(seed=1, options={"start": int(env.world.eval_starts(1)[0])})
    seen = 0
    for k in range(4):
        svc = env.service
        chk = episode.checks[k]
        frame = next(f for f in episode.frames if f.decision == k)
        for j, row in enumerate(svc.checked):
            col = int(svc.users.index[row])
            i = int(np.flatnonzero(chk.users == col)[0])
            assert chk.p_fail[i] == svc.check.p_fail[j] and chk.q_u[i] == svc.check.q_u[j]
            assert chk.radius[i] == svc.check.radius[j] and chk.uav[i] == svc.uav[row]
            assert np.array_equal(chk.samples_los[i], ~svc.check.nlos[j])
            assert np.array_equal(chk.samples[i], svc.check.samples[j].astype(np.float32))
            f = int(np.flatnonzero(frame.users == col)[0])
            assert frame.serving[f] == svc.uav[row] and frame.los[f] == svc.los[row]
            seen += 1
        if k < 3:
            act = planner.act(np.stack([obs[a] for a in env.possible_agents]), env.state(), noise=0.0, rng=rng)
            obs, *_ = env.step({a: act[i].astype(np.float32) for i, a in enumerate(env.possible_agents)})
    assert seen > 0


@needs_rerun_cli
def test_record_verifies_and_holds_the_layers(tiny_scenario, episode, tmp_path: Path) -> None:  # noqa: ANN001
    from twin.viz.demo import verify_rrd
    from twin.viz.recorder import ENTITY_PATHS, record

    out = tmp_path / "tiny.rrd"
    facts = record(tiny_scenario, episode, out)
    assert out.is_file() and facts["frames"] == len(episode.frames) and facts["size_mb"] > 0
    assert [p.name for p in tmp_path.iterdir()] == ["tiny.rrd"]  # no temporary file left behind
    assert "verified" in verify_rrd(out)
    from twin.viz.demo import rerun_command

    printed = subprocess.run([*rerun_command(), "rrd", "print", str(out)], capture_output=True, text=True,
                             timeout=120)
    assert printed.returncode == 0, printed.stderr
    paths = set(re.findall(r" - /(\S+) - data columns", printed.stdout))
    missing = set(ENTITY_PATHS) - paths
    assert not missing, f"missing entities {sorted(missing)}; present {sorted(paths)}"
    assert "metrics/coverage/served_embb" in paths and any("ViewBlueprint" in ln for ln in printed.stdout.splitlines())


def test_record_rejects_bad_output(tiny_scenario, episode, tmp_path: Path) -> None:  # noqa: ANN001
    from twin.viz.recorder import record

    with pytest.raises(TwinError, match="rrd suffix"):
        record(tiny_scenario, episode, tmp_path / "x.txt")
    with pytest.raises(TwinError, match="no such folder"):
        record(tiny_scenario, episode, tmp_path / "nope" / "x.rrd")


def cli(capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    """Run the command line in this process: (exit code, stdout, stderr)."""
    from twin.cli import main

    capsys.readouterr()
    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


@needs_rerun_cli
def test_cli_record_and_view_an_rrd(tiny_scenario, cache_root: Path, tmp_path: Path) -> None:  # noqa: ANN001
    scn = tiny_toml(tmp_path)
    out = tmp_path / "cli.rrd"
    r = twin("record", str(scn), "--steps", "2", "--out", str(out), "--cache-dir", str(cache_root))
    assert r.returncode == 0, r.stderr
    assert out.is_file() and f"rerun {out}" in r.stdout


def test_cli_bad_input_is_one_line_and_exit_2(tiny_scenario, cache_root: Path, tmp_path: Path,  # noqa: ANN001
                                              capsys: pytest.CaptureFixture) -> None:
    scn = tiny_toml(tmp_path)
    good = tmp_path / "good.rrd"
    good.write_bytes(b"RRF2" + bytes(64))
    rc, out, _ = cli(capsys, "view", str(good))
    assert rc == 0 and f"rerun {good}" in out  # a .rrd given to view: how to open it in Rerun
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording")
    empty_run = tmp_path / "run"
    empty_run.mkdir()
    no_policy = tmp_path / "run-no-policy"
    no_policy.mkdir()
    (no_policy / "run.json").write_text(json.dumps({"scenario": "tinytest", "algo": "maddpg"}))
    cache = ("--cache-dir", str(cache_root))
    cases = [
        (("view", str(tmp_path / "missing.rrd")), "no such recording"),
        (("view", str(junk)), "not a rerun recording"),
        (("record", str(scn), "--policy", str(tmp_path / "norun"), *cache), "no such run folder"),
        (("record", str(scn), "--policy", str(empty_run), *cache), "no run.json"),
        (("record", str(scn), "--policy", str(no_policy), *cache), "holds no policy"),
        (("view", str(no_policy)), "holds no policy"),
        (("view", str(scn), "--policy", str(good)), "not a run folder"),
        (("view", str(scn), "--port", "0"), "out of range"),
        (("record", str(scn), "--out", str(tmp_path / "x.txt")), ".rrd suffix"),
        (("record", str(scn), "--out", str(tmp_path / "no" / "x.rrd")), "does not exist"),
        (("record", str(scn), "--steps", "0", *cache), "positive number"),
        (("record", str(scn), "--method", "exact", "--out", str(tmp_path / "m.rrd"), *cache), "--method 'exact'"),
    ]
    for args, msg in cases:
        rc, _, err = cli(capsys, *args)
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and lines[0].startswith("twin: error:") and msg in lines[0], (args, err)


def test_record_flies_a_trained_policy(tiny_scenario, tmp_path: Path) -> None:  # noqa: ANN001
    planning = pytest.importorskip("twin.planning.train", reason="twin.planning is not part of this build")
    from twin.planning import planning_config, replace_config
    from twin.viz.recorder import record

    run = tmp_path / "run"
    cfg = replace_config(planning_config(), episode_steps=2)
    planning.Trainer(tiny_scenario, "kmeans", episodes=1, seed=0, out=run, config=cfg).run()
    ep = run_episode(tiny_scenario, 2, policy=run)
    assert ep.pilot.startswith("kmeans policy") and len(ep.metrics["reward"]) == len(ep.metric_times) == 3
    assert ep.method == "snapshot"  # the run's own check (k-means is rewarded by LoS at the instant)
    facts = record(tiny_scenario, ep, tmp_path / "policy.rrd")
    assert facts["decision_steps"] == 3
