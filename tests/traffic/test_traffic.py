from __future__ import annotations

import numpy as np
import pytest
import shapely

from tests.conftest import tiny_config
from twin.scenario import Scenario, build_bundle
from twin.traffic.store import EMBB, URLLC, TrajectoryStore


def test_both_kinds_move_and_stay_out_of_buildings(tiny_scenario) -> None:
    tr, city = tiny_scenario.traffic, tiny_scenario.city
    by_kind = tr.count_by_kind()
    assert by_kind["pedestrian"] > 10 and by_kind["vehicle"] > 3
    pts = tr.xy[tr.present]
    assert np.isfinite(pts).all()
    inside = shapely.contains_xy(shapely.union_all(city.footprints), pts[:, 0], pts[:, 1])
    assert not inside.any(), f"{inside.sum()} user positions inside buildings"


def test_velocities_agree_with_position_differences(tiny_scenario) -> None:
    tr = tiny_scenario.traffic
    both = tr.present[1:] & tr.present[:-1]
    diff = (tr.xy[1:] - tr.xy[:-1])[both] / tr.dt
    vel = tr.velocity[1:][both]
    err = np.linalg.norm(diff - vel, axis=1)
    speed = np.linalg.norm(vel, axis=1)
    assert np.median(err) < 0.05
    # turns and walking-area corners bend the path inside a step; most samples agree closely
    assert np.mean(err < 0.1 + 0.2 * speed) > 0.95


def test_snapshot_and_history(tiny_scenario) -> None:
    tr = tiny_scenario.traffic
    k = tr.n_steps // 2
    s = tr.at(tr.times[k])
    assert s.step == k and len(s) == tr.present[k].sum()
    assert np.array_equal(s.xy, tr.xy[k, s.index]) and np.isfinite(s.velocity).all()
    hist, counts = tr.velocity_history(s.index, k, 8)
    assert hist.shape == (len(s), 8, 2) and hist.dtype == np.float32
    assert np.allclose(hist[:, -1], s.velocity)
    assert (counts <= 8).all() and (counts >= 1).all()
    fresh = int(np.argmin(counts))
    assert np.all(hist[fresh, : 8 - counts[fresh]] == 0)


def test_classes_fill_slots_and_last_for_life(tiny_scenario) -> None:
    tr, cfg = tiny_scenario.traffic, tiny_scenario.config.users
    pc = tr.present_by_class()
    assert pc[:, 0].max() <= cfg.urllc and pc[:, 1].max() <= cfg.embb
    # momentary vacancies (a user left, the next arrives a step later) are short
    dec = np.arange(0, tr.n_steps, 10)
    assert (pc[dec, 0] >= cfg.urllc - 1).mean() > 0.9 and (pc[dec, 1] >= cfg.embb - 2).mean() > 0.9
    assert set(np.unique(tr.user_class)) <= {-1, URLLC, EMBB}


def test_same_seed_same_store_other_seed_differs(tiny_scenario, tmp_path) -> None:
    same, _ = build_bundle(tiny_config(), cache=tmp_path / "a")
    other, _ = build_bundle(tiny_config(seed=4), cache=tmp_path / "b")
    again = TrajectoryStore.load(same / "traffic.npz")
    assert again == tiny_scenario.traffic
    assert TrajectoryStore.load(other / "traffic.npz") != tiny_scenario.traffic


def test_store_save_load_roundtrip(tiny_scenario, tmp_path) -> None:
    p = tmp_path / "t.npz"
    tiny_scenario.traffic.save(p)
    assert TrajectoryStore.load(p) == tiny_scenario.traffic
    assert not list(tmp_path.glob("*.tmp*"))


def test_step_index_outside_span_is_an_error(tiny_scenario) -> None:
    from twin.errors import TwinError

    with pytest.raises(TwinError, match="outside the recorded traffic"):
        tiny_scenario.traffic.at(1e9)


def test_cache_hit_and_miss(tiny_scenario, cache_root) -> None:
    folder, built = build_bundle(tiny_scenario.config, cache=cache_root)
    assert folder == tiny_scenario.folder and not built
    changed = tiny_config(buildings={"height_max_m": 40.0})
    folder2, built2 = build_bundle(changed, cache=cache_root)
    assert built2 and folder2 != folder and (folder / "manifest.json").is_file()
    assert Scenario(changed, folder2).city.heights.max() <= 40.0


def test_pedestrian_model_is_validated_and_keeps_the_default_hash() -> None:
    from twin.errors import TwinError

    base = tiny_config()
    assert base.demand.pedestrian_model == "striping"
    from twin.config import load_config
    from twin.scenario import resolve

    # as before the keys existed
    assert load_config(resolve("manhattan-sparse")).build_hash() == "97d1e708c4f3c791"
    other = tiny_config(demand={"pedestrian_model": "nonInteracting"})
    assert other.build_hash() != base.build_hash()
    with pytest.raises(TwinError, match=r"pedestrian_model.*not one of \['striping', 'nonInteracting'\]"):
        tiny_config(demand={"pedestrian_model": "social-force"})


def test_nonInteracting_pedestrians_walk_through_each_other(tiny_scenario, tmp_path) -> None:
    folder, built = build_bundle(tiny_config(demand={"pedestrian_model": "nonInteracting"}), cache=tmp_path)
    assert built
    tr = Scenario(tiny_config(demand={"pedestrian_model": "nonInteracting"}), folder).traffic
    assert tr != tiny_scenario.traffic  # SUMO ran another model on the same demand
    import json

    warnings = json.loads((folder / "manifest.json").read_text())["sumo_warnings"]
    assert warnings["persons_jammed"] == 0


def test_one_simulation_at_a_time_asked_of_libsumo(tiny_scenario) -> None:
    """libsumo holds one simulation per process: a second run while one is loaded is a one-line
    error, the first still steps, and after close() (safe twice) the next run starts."""
    from twin.errors import TwinError
    from twin.traffic.sumo import SumoRun

    net = tiny_scenario.folder / "net.net.xml"
    first = SumoRun(net, [], step_s=1.0, seed=0, end_s=5.0)
    with first:
        with pytest.raises(TwinError, match="already running"):
            SumoRun(net, [], step_s=1.0, seed=0, end_s=5.0).start()
        assert first.step()[0] == 1.0
    first.close()
    with SumoRun(net, [], step_s=1.0, seed=0, end_s=5.0) as again:
        assert again.step()[0] == 1.0
