"""twin experiment reference: TorchRL's MADDPG trains and evaluates on the tiny scenario (the --quick path)."""

from __future__ import annotations

import pytest

from tests.conftest import tiny_config
from twin.scenario import Scenario

pytest.importorskip("torchrl")


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    cfg = tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}, planning={"episode_steps": 3})
    return Scenario(cfg, tiny_scenario.folder)


def test_quick_reference_trains_and_evaluates(scn: Scenario, capsys: pytest.CaptureFixture) -> None:
    from twin.experiments.reference import METRICS, run

    r = run(scn, quick=True)
    assert capsys.readouterr().out == ""  # stdout stays free for --json
    assert r["quick"] and r["seeds"] == [0, 1, 2] and r["algo"] == "torchrl-maddpg"
    assert set(METRICS) <= set(r["summary"])
    for row in r["per_seed"]:
        assert set(METRICS) <= set(row)
        assert -1.0 <= row["action_min"] <= row["action_max"] <= 1.0
        assert row["train"]["episodes"] == 2 and row["train"]["updates"] > 0
        assert 0.0 <= row["saturated"] <= 1.0 and 0.0 < row["distinct_actions"] <= 1.0
        assert len(row["windows"]) == r["eval_episodes"]
    for s in r["summary"].values():
        assert s["ci95"][0] <= s["mean"] <= s["ci95"][1]
    assert r["hyperparameters"]["gamma"] == scn.config.planning.training.gamma
    assert len(r["loadavg_start"]) == 3 and r["wall_s"] > 0
