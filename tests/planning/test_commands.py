"""twin train | evaluate | report as a user runs them (in process), plus MADDPG-BO and the demo stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import TINY, tiny_config
from twin.cli import main
from twin.geometry import kmeans
from twin.planning import planning_config
from twin.planning.evaluate import KEYS, evaluate
from twin.planning.report import report
from twin.planning.train import train
from twin.scenario import Scenario

torch.set_num_threads(1)
SMALL = ["--set", "episode_steps=3", "--set", "hidden=16", "--set", "batch_size=8", "--set", "warmup_steps=4"]


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}), tiny_scenario.folder)


KMEANS_CONFIG = {"episode_steps": 3, "weights": "fixed"}


@pytest.fixture()
def kmeans_run(scn: Scenario, tmp_path: Path) -> Path:
    """A trained k-means run folder (one episode, fixed weights) for the evaluation tests."""
    train(scn, "kmeans", episodes=1, seed=0, out=tmp_path / "run", config=planning_config(**KMEANS_CONFIG))
    return tmp_path / "run"


@pytest.fixture()
def toml(tmp_path: Path) -> Path:
    """The tiny scenario as a file (2 s decisions; same bundle as the session fixture)."""
    lines = [f'name = "{TINY["name"]}"', f"seed = {TINY['seed']}"]
    for sec, vals in {**TINY, "uavs": {"count": 2, "decision_interval_s": 2.0}}.items():
        if isinstance(vals, dict):
            lines.append(f"[{sec}]")
            lines += [f"{k} = {json.dumps(v)}" for k, v in vals.items()]
    p = tmp_path / "tinytest.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_train_evaluate_report_cli(toml: Path, cache_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    args = ["train", str(toml), "--algo", "maddpg-pis", "--episodes", "2", "--seed", "3", "--out", str(run),
            "--cache-dir", str(cache_root), *SMALL]
    assert main(args) == 0
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in rows] == [1, 2]
    assert {"episode", "reward", "throughput_mbps", "urllc_cr", "embb_cr", "energy_kj", "jain"} <= set(rows[0])
    assert main(args) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["train", str(toml), "--algo", "maddpg-pis", "--episodes", "3", "--seed", "3", "--out", str(run),
                 "--resume", "--cache-dir", str(cache_root)]) == 0
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 3
    capsys.readouterr()
    assert main(["evaluate", str(run), "--episodes", "2", "--json", "--cache-dir", str(cache_root)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(KEYS) <= set(out) and 0 <= out["coverage_gap"] <= 100
    assert main(["report", str(run), "--out", str(tmp_path / "rep")]) == 0
    for name in ("performance.md", "performance.csv", "fig3a_throughput.png", "fig3b_boxplot.png", "fig3c_radar.png"):
        assert (tmp_path / "rep" / name).stat().st_size > 0


@pytest.mark.parametrize("bad, message", [
    (["--algo", "dqn", "--episodes", "2"], "unknown algorithm 'dqn'"),
    (["--algo", "maddpg", "--episodes", "0"], "--episodes 0 is out of range"),
    (["--algo", "maddpg", "--episodes", "two"], "--episodes 'two' is not a whole number"),
    (["--algo", "maddpg", "--episodes", "1"], "warm-up, so maddpg would learn nothing"),
    (["--algo", "maddpg", "--episodes", "1", "--set", "gamma=7"], "gamma = 7.0 is out of range"),
    (["--algo", "maddpg", "--episodes", "1", "--set", "nonsense"], "expected KEY=VALUE"),
])
def test_bad_train_input_is_one_line(toml: Path, cache_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                     bad: list[str], message: str) -> None:
    assert main(["train", str(toml), "--out", str(tmp_path / "r"), "--cache-dir", str(cache_root), *bad]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_evaluate_is_deterministic_and_needs_a_run(scn: Scenario, tmp_path: Path) -> None:
    from twin.errors import TwinError

    cfg = planning_config(episode_steps=3, hidden=16, batch_size=8, warmup_steps=4)
    train(scn, "sac", episodes=2, seed=0, out=tmp_path / "run", config=cfg)
    a, b = evaluate(tmp_path / "run", scn, episodes=2), evaluate(tmp_path / "run", scn, episodes=2)
    assert a == b
    with pytest.raises(TwinError, match="no run here"):
        evaluate(tmp_path / "nothing", scn)
    with pytest.raises(TwinError, match="episodes"):
        evaluate(tmp_path / "run", scn, episodes=0)


def test_evaluate_scores_a_planner_under_another_coverage_check(tiny_scenario: Scenario, tmp_path: Path) -> None:
    from twin.errors import TwinError

    # 5 s decisions: over 2 s the users' discs are so small that Algorithm 1 agrees with the LoS at
    # the instant on every user-step of these windows, and the two checks could not be told apart
    scn = Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 5.0}), tiny_scenario.folder)
    kmeans_run = tmp_path / "run"
    train(scn, "kmeans", episodes=1, seed=0, out=kmeans_run,
          config=planning_config(**KMEANS_CONFIG, train_fraction=0.5))
    own = evaluate(kmeans_run, scn, episodes=2)
    pis = evaluate(kmeans_run, scn, episodes=2, coverage="pis")
    assert own["coverage"] == "snapshot" and pis["coverage"] == "pis"
    assert json.loads((kmeans_run / "evaluation.json").read_text())["coverage"] == "snapshot"
    assert json.loads((kmeans_run / "evaluation-pis.json").read_text())["coverage"] == "pis"
    # the same flights (k-means reads the same traffic), another Phi_cov (Q_u from Algorithm 1
    # over the interval instead of LoS at the instant)
    assert pis["urllc_cr"] == own["urllc_cr"] and pis["utility"] != own["utility"]
    # per term: only Phi_cov tells the two checks apart
    assert set(own["phi"]) == {"thr", "cov", "bal", "energy", "coll"}
    assert all(0.0 <= v <= 1.0 for v in (*own["phi"].values(), *pis["phi"].values()))
    assert {k: v for k, v in pis["phi"].items() if k != "cov"} == {k: v for k, v in own["phi"].items() if k != "cov"}
    assert pis["phi"]["cov"] != own["phi"]["cov"]
    with pytest.raises(TwinError, match="coverage"):
        evaluate(kmeans_run, scn, episodes=1, coverage="dense")


def test_evaluate_on_training_windows_goes_to_its_own_file(scn: Scenario, kmeans_run: Path) -> None:
    from twin.errors import TwinError
    from twin.planning.world import UavWorld

    held = evaluate(kmeans_run, scn, episodes=3)
    seen = evaluate(kmeans_run, scn, episodes=3, split="train")
    assert held["split"] == "eval" and seen["split"] == "train"
    cfg = planning_config(**KMEANS_CONFIG)
    train_world, eval_world = UavWorld(scn, cfg, split="train"), UavWorld(scn, cfg, split="eval")
    assert seen["windows"] == [int(s) for s in train_world.eval_starts(3)]
    assert all(train_world.window_lo <= s <= train_world.window_hi for s in seen["windows"])
    assert all(s > train_world.window_hi for s in held["windows"]) and held["windows"][0] >= eval_world.window_lo
    # the held-out result (the ladder's "done" marker) is left as it was
    assert json.loads((kmeans_run / "evaluation.json").read_text())["windows"] == held["windows"]
    assert json.loads((kmeans_run / "evaluation-train.json").read_text()) == seen
    assert evaluate(kmeans_run, scn, episodes=3, split="train") == seen
    with pytest.raises(TwinError, match="--split 'val' is not an evaluation split"):
        evaluate(kmeans_run, scn, episodes=1, split="val")


def test_report_compares_runs(scn: Scenario, tmp_path: Path) -> None:
    cfg = planning_config(episode_steps=3, hidden=16, batch_size=8, warmup_steps=4)
    runs = []
    for algo in ("maddpg", "kmeans"):
        train(scn, algo, episodes=3, seed=0, out=tmp_path / algo, config=cfg)
        runs.append(tmp_path / algo)
    files = report(runs, tmp_path / "rep")
    table = (tmp_path / "rep" / "performance.md").read_text()
    assert "MADDPG" in table and "k-means" in table and "training, last" in table
    assert len(files) == 5


def test_maddpg_bo_search(scn: Scenario, tmp_path: Path) -> None:
    pytest.importorskip("optuna")
    cfg = planning_config(episode_steps=3, hidden=16, batch_size=8, warmup_steps=4, trials=2, episodes=2,
                          eval_episodes=1)
    r = train(scn, "maddpg-bo", episodes=2, seed=0, out=tmp_path / "bo", config=cfg)
    assert r.episodes_done == 2
    best = json.loads((tmp_path / "bo" / "bo.json").read_text())["best"]
    assert 1e-4 <= best["actor_lr"] <= 3e-3 and best["batch_size"] in (64, 128, 256)
    assert len((tmp_path / "bo" / "bo_trials.jsonl").read_text().splitlines()) == 2


def test_kmeans_centroids() -> None:
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [100.0, 100.0], [102.0, 100.0]])
    c = kmeans(pts, np.ones(4), np.array([[10.0, 0.0], [90.0, 90.0]]))
    np.testing.assert_allclose(c, [[1.0, 0.0], [101.0, 100.0]])


def test_demo_stage(scn: Scenario, tmp_path: Path) -> None:
    from twin.planning.demo import demo_stage

    out = demo_stage(scn, tmp_path, quick=True)
    assert out["episodes"] == 3 and Path(out["report"]).is_file()


@pytest.mark.parametrize("quick", [True, False])
def test_demo_training_leaves_its_critic_only_warm_up(quick: bool, caplog: pytest.LogCaptureFixture) -> None:
    from twin.planning.demo import demo_config
    from twin.planning.train import check_budget

    episodes, config = demo_config(quick)
    with caplog.at_level("WARNING"):
        check_budget("maddpg-pis", episodes, config)
    assert "will not train" not in caplog.text  # the demo's actor takes steps (it did not with the defaults)
    assert config.maddpg.critic_warmup_updates < episodes * config.episode_steps // config.training.update_every


def _kmeans_numpy(points, w, c, iters=10):
    c = c.copy()
    for _ in range(iters):
        label = ((points[:, None, :] - c[None, :, :]) ** 2).sum(-1).argmin(1)
        wsum = np.bincount(label, weights=w, minlength=len(c))
        sx = np.bincount(label, weights=w * points[:, 0], minlength=len(c))
        sy = np.bincount(label, weights=w * points[:, 1], minlength=len(c))
        ok = wsum > 0
        new = c.copy()
        new[ok] = np.column_stack([sx[ok], sy[ok]]) / wsum[ok, None]
        if np.allclose(new, c):
            break
        c = new
    return c


def test_compiled_kmeans_is_the_numpy_lloyd() -> None:
    rng = np.random.default_rng(0)
    for n, k in ((1, 1), (7, 3), (230, 5), (500, 20)):
        pts = rng.uniform(0, 1500, (n, 2))
        w = np.where(rng.random(n) < 0.15, 2.0, 1.0)
        init = rng.uniform(0, 1500, (k, 2))
        assert np.array_equal(kmeans(pts, w, init), _kmeans_numpy(pts, w, init))


def test_nearest_k_is_the_stable_sorts_head() -> None:
    from twin.geometry import nearest_k

    rng = np.random.default_rng(0)
    for _ in range(300):
        m, n, k = int(rng.integers(1, 6)), int(rng.integers(1, 40)), int(rng.integers(1, 8))
        d2 = rng.integers(0, 6, (m, n)).astype(float)  # many ties
        want = np.argsort(d2, axis=1, kind="stable")[:, :min(k, n)]
        assert np.array_equal(nearest_k(d2, min(k, n)), want)
