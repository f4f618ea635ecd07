"""MADDPG-PIS with the LSTM-MDN q_pred: planning.pis_estimator = mdn | auto (twin.coverage.qpred)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import tiny_config
from twin.errors import TwinError
from twin.planning import planning_config
from twin.planning.env import UavCoverageEnv
from twin.scenario import Scenario

torch = pytest.importorskip("torch")
pytest.importorskip("twin.coverage.train")

CFG = planning_config(episode_steps=5)
UAVS = {"count": 3, "decision_interval_s": 2.0}


@pytest.fixture(scope="module")
def bare(tiny_scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    """A private copy of the tiny bundle without a predictor (2 s decisions)."""
    folder = tmp_path_factory.mktemp("bare") / Path(tiny_scenario.folder).name
    shutil.copytree(tiny_scenario.folder, folder)
    (folder / "predictor.pt").unlink(missing_ok=True)
    return Scenario(tiny_config(uavs=UAVS), folder)


@pytest.fixture(scope="module")
def trained(tiny_scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    """A private copy of the tiny bundle with a tiny predictor (1 epoch, hidden 8) at predictor.pt."""
    from twin.coverage.train import train_predictor

    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("trained") / Path(tiny_scenario.folder).name
    shutil.copytree(tiny_scenario.folder, folder)
    scn = Scenario(tiny_config(uavs=UAVS), folder)
    pred, _ = train_predictor(scn, epochs=1, hidden=8, max_seconds=20.0)
    pred.save(folder / "predictor.pt")
    return scn


def rollout(env: UavCoverageEnv, seed: int, episodes: int = 2) -> list:
    rng = np.random.default_rng(seed)
    out = []
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e)
        out.append(np.stack(list(obs.values())))
        while env.agents:
            acts = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
            obs, rew, _, _, infos = env.step(acts)
            out += [np.stack(list(obs.values())), env.state(), rew["uav_0"], infos["uav_0"]["phi"],
                    env.service.q_u.copy(), infos["uav_0"]["rays"]]
    return out


def test_mdn_env_runs_and_q_u_is_binary(trained: Scenario) -> None:
    env = UavCoverageEnv(trained, planning_config(episode_steps=5, pis_estimator="mdn"), coverage="pis")
    assert env.pis_estimator == "mdn"
    _, info = env.reset(seed=0)
    assert info["uav_0"]["pis_mdn"] == 1.0
    seen = rays = 0
    while env.agents:
        _, _, _, _, infos = env.step({a: np.zeros(3, np.float32) for a in env.agents})
        q = env.service.q_u
        assert q.dtype == bool and set(np.unique(q.astype(int))) <= {0, 1}
        assert infos["uav_0"]["pis_mdn"] == 1.0
        assert 0.0 <= infos["uav_0"]["phi"][1] <= 1.0
        seen += len(q)
        rays += infos["uav_0"]["rays"]
    assert seen > 0 and rays > 0  # Algorithm 1 ran on served URLLC users
    # the predictions come from the table: the phase of the window's decision steps was computed once
    mdn = env.coverage.q_pred
    users = env.world.users()
    assert env.world.sample % env.world.stride in mdn._phases
    np.testing.assert_array_equal(mdn.urllc_at(env.world.sample), users.index[users.urllc])


def test_mdn_rollouts_are_deterministic_for_a_seed(trained: Scenario) -> None:
    cfg = planning_config(episode_steps=5, pis_estimator="mdn")
    a = rollout(UavCoverageEnv(trained, cfg, coverage="pis"), 7)
    b = rollout(UavCoverageEnv(trained, cfg, coverage="pis"), 7)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_auto_uses_the_checkpoint_when_there_is_one(trained: Scenario) -> None:
    assert planning_config().pis_estimator == "auto"
    env = UavCoverageEnv(trained, CFG, coverage="pis")
    assert env.pis_estimator == "mdn"
    assert UavCoverageEnv(trained, CFG, coverage="snapshot").pis_estimator == "none"


def test_auto_falls_back_to_builtin_without_a_checkpoint(bare: Scenario) -> None:
    env = UavCoverageEnv(bare, CFG, coverage="pis")
    assert env.pis_estimator == "builtin" and env.coverage.q_pred.name == "constant-velocity"
    _, info = env.reset(seed=0)
    assert info["uav_0"]["pis_mdn"] == 0.0
    _, _, _, _, infos = env.step({a: np.zeros(3, np.float32) for a in env.agents})
    assert infos["uav_0"]["pis_mdn"] == 0.0


def test_mdn_without_a_checkpoint_says_how_to_train_one(bare: Scenario) -> None:
    with pytest.raises(TwinError, match=r"no trained predictor for scenario tinytest; run 'twin train-predictor "
                                         r"tinytest' first"):
        UavCoverageEnv(bare, planning_config(episode_steps=5, pis_estimator="mdn"), coverage="pis")


def test_auto_refuses_a_mismatched_checkpoint_quietly_but_mdn_loudly(trained: Scenario) -> None:
    other = Scenario(tiny_config(uavs={"count": 3, "decision_interval_s": 4.0}), trained.folder)
    assert UavCoverageEnv(other, CFG, coverage="pis").pis_estimator == "builtin"
    with pytest.raises(TwinError, match="decision_interval_s"):
        UavCoverageEnv(other, planning_config(episode_steps=5, pis_estimator="mdn"), coverage="pis")


def test_streaming_tracker_equals_a_full_replay(trained: Scenario) -> None:
    """Advancing once per decision step (users entering and leaving) gives the mixtures a fresh
    StreamingPredictor.warm replay gives at every step."""
    from twin.coverage import qpred
    from twin.coverage.predictor import StreamingPredictor, checkpoint_file, load_predictor

    pred = load_predictor(checkpoint_file(trained), scenario=trained)
    env = UavCoverageEnv(trained, CFG, coverage="pis")
    tr, s = trained.traffic, env.world.stride
    dt, r_min = trained.config.uavs.decision_interval_s, trained.config.coverage.min_radius_m
    tracker = qpred.MdnTracker(pred, tr, s, dt, r_min)
    start = env.world.window_lo + 3 * s
    changed = 0
    prev: set = set()
    for k in range(6):
        step = start + k * s
        users = env.world.users(step)
        cols = users.index[users.urllc]
        changed += len(prev ^ set(cols.tolist()))
        prev = set(cols.tolist())
        got = tracker.advance(step, cols)
        want, _ = StreamingPredictor(pred, tr.n_users, s).warm(tr, step, cols)
        want = want.proposal(tr.xy[step, cols].astype(np.float64))
        np.testing.assert_allclose(got.mixture.means, want.means, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(got.mixture.sigmas, want.sigmas, rtol=1e-5, atol=1e-5)
        hist, _ = tr.velocity_history(cols, step, pred.history)
        radius = np.maximum(np.linalg.norm(hist, axis=-1).max(1) * dt, r_min)
        np.testing.assert_allclose(got.radius, radius, rtol=1e-5, atol=1e-6)
    assert changed > 0  # users entered or left along the way


def test_the_table_is_the_uncapped_live_tracker_from_any_window_start(trained: Scenario) -> None:
    """MdnTable's lookups equal what a live MdnTracker computes from a
    reset at any window start (users entering, leaving and coming back along the way), for all
    users or a subset; a user absent at a step is refused with one line."""
    from twin.coverage.predictor import checkpoint_file, load_predictor
    from twin.coverage.qpred import MdnTable, MdnTracker

    pred = load_predictor(checkpoint_file(trained), scenario=trained)
    env = UavCoverageEnv(trained, CFG, coverage="pis")
    tr, s = trained.traffic, env.world.stride
    dt, r_min = trained.config.uavs.decision_interval_s, trained.config.coverage.min_radius_m
    table = MdnTable(pred, tr, s, dt, r_min)
    assert isinstance(env.coverage.q_pred, MdnTable)
    checked = 0
    starts = (env.world.window_lo + 1, env.world.window_lo + 3 * s, (env.world.window_lo + env.world.window_hi) // 2)
    for start in starts:
        live = MdnTracker(pred, tr, s, dt, r_min)
        for k in range(6):
            step = start + k * s
            users = env.world.users(step)
            cols = users.index[users.urllc]
            got, want = table.advance(step, cols), live.advance(step, cols)
            np.testing.assert_allclose(got.mixture.means, want.mixture.means, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(got.mixture.sigmas, want.mixture.sigmas, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(got.mixture.weights, want.mixture.weights, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(got.radius, want.radius, rtol=1e-6)
            if len(cols) > 1:
                part = table.advance(step, cols[1::2])
                np.testing.assert_array_equal(part.mixture.means, got.mixture.means[1::2])
            checked += len(cols)
    assert checked > 0 and table.built == len({x % s for x in starts})  # each phase computed once
    step = env.world.window_lo + 3 * s
    absent = np.setdiff1d(np.arange(tr.n_users), table.urllc_at(step))[:1]
    with pytest.raises(TwinError, match=f"q_pred at step {step}: users .* are not URLLC users present there"):
        table.advance(step, absent)


def test_a_table_past_its_memory_bound_drops_and_recomputes_phases(trained: Scenario) -> None:
    from twin.coverage.predictor import checkpoint_file, load_predictor
    from twin.coverage.qpred import MdnTable

    pred = load_predictor(checkpoint_file(trained), scenario=trained)
    tr, s = trained.traffic, 2
    table = MdnTable(pred, tr, s, 2.0, 0.5, max_bytes=1)  # room for one phase at a time
    a = table.advance(10, table.urllc_at(10))
    table.advance(11, table.urllc_at(11))
    b = table.advance(10, table.urllc_at(10))
    assert table.built == 3 and len(table._phases) == 1
    np.testing.assert_array_equal(a.mixture.means, b.mixture.means)


def test_the_table_is_cached_beside_the_predictor_and_recomputed_when_damaged(
        trained: Scenario, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from twin.coverage.predictor import checkpoint_file, load_predictor
    from twin.coverage.qpred import MdnTable, table_file

    ckpt = checkpoint_file(trained)
    pred = load_predictor(ckpt, scenario=trained)
    tr = trained.traffic
    cache = tmp_path / table_file(ckpt, 2, 2.0, 0.5).name
    assert table_file(ckpt, 2, 2.0, 0.5) != table_file(ckpt, 3, 2.0, 0.5)  # the stride is in the key
    first = MdnTable(pred, tr, 2, 2.0, 0.5, cache=cache)
    first.advance(10, first.urllc_at(10))
    assert not cache.exists()  # written once every phase is in memory
    first.build()
    assert cache.is_file() and first.built == 2
    second = MdnTable(pred, tr, 2, 2.0, 0.5, cache=cache)
    second.build()
    assert second.built == 0  # read, not computed
    for step in (9, 10, 33):
        a, b = first.advance(step, first.urllc_at(step)), second.advance(step, second.urllc_at(step))
        np.testing.assert_array_equal(a.mixture.means, b.mixture.means)
        np.testing.assert_array_equal(a.radius, b.radius)
    with pytest.raises(ValueError, match="read-only"):
        a.mixture.means[...] = 0.0  # the table cannot be written through a lookup
    cache.write_bytes(cache.read_bytes()[:200])
    third = MdnTable(pred, tr, 2, 2.0, 0.5, cache=cache)
    with caplog.at_level("WARNING", logger="twin.coverage.qpred"):
        third.build()
    assert "damaged q_pred table" in caplog.text and third.built == 2 and cache.is_file()
    np.testing.assert_array_equal(third.advance(10, third.urllc_at(10)).mixture.means,
                                  first.advance(10, first.urllc_at(10)).mixture.means)


def test_tracker_with_no_urllc_user_present(trained: Scenario) -> None:
    from twin.coverage.predictor import checkpoint_file, load_predictor
    from twin.coverage.qpred import MdnTracker

    pred = load_predictor(checkpoint_file(trained), scenario=trained)
    tracker = MdnTracker(pred, trained.traffic, 2, 10.0, 0.5)
    got = tracker.advance(10, np.zeros(0, np.int64))
    assert got.mixture.means.shape == (0, pred.components, 2) and got.radius.shape == (0,)
