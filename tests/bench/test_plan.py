"""`twin bench plan`: planners and trained runs on held-out windows beside the ceiling, at any Delta t."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tests.conftest import tiny_config
from twin.scenario import Scenario


def test_bench_plan_rows_the_planners_and_a_run_beside_the_ceiling(tiny_scenario: Scenario, tmp_path: Path) -> None:
    from twin.bench.plan import interval_figure, run
    from twin.planning.train import train

    scn = Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 2.0},
                               planning={"episode_steps": 4, "train_fraction": 0.5, "weights": "fixed",
                                         "training": {"hidden": 16, "batch_size": 8, "warmup_steps": 4}}),
                   tiny_scenario.folder)
    train(scn, "maddpg", episodes=2, seed=0, out=tmp_path / "run")
    r = run(scn, planners=("hover", "probe", "predictive"), runs=(str(tmp_path / "run"),), episodes=2)
    names = [row["planner"] for row in r["rows"]]
    assert names == ["hover", "probe", "predictive", "maddpg (run)"]
    for row in r["rows"]:
        assert row["bound_violations"] == 0
        assert 0 <= row["urllc_cr_continuous"] <= 100 and 0 <= row["bound"] <= 100
        assert row["latency_ms_per_decision"] >= 0 and row["latency_per_ray_call"] >= 0
        assert len(row["per_episode_urllc_cr"]) == 2
    assert "vs_probe" in r["rows"][0] and "vs_probe" not in r["rows"][1]
    assert r["ray_call_us"] > 0 and r["interval_s"] == 2.0
    longer = run(scn, planners=("hover",), interval_s=4.0, episodes=1, bound=False)
    assert longer["interval_s"] == 4.0 and "bound" not in longer["rows"][0]
    (tmp_path / "a.json").write_text(json.dumps(r))
    png = interval_figure([r, longer], tmp_path / "fig.png")
    assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"
    assert np.isfinite(r["rows"][2]["share_of_bound"])
