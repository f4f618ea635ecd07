"""twin experiment curve: a run trained in legs is the run trained at once; a curve resumes and
refuses another run's folder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from tests.conftest import tiny_config
from twin.errors import TwinError
from twin.experiments.curve import milestones, read_curve, run
from twin.planning.evaluate import evaluate_policy, load_policy
from twin.planning.train import train

SMALL = {"episode_steps": 3, "warmup_steps": 6, "batch_size": 4, "hidden": 16, "critic_warmup_updates": 2,
         "weights": "fixed", "checkpoint_every": 100}


def test_the_milestones_double_to_the_budget() -> None:
    assert milestones(1_500_000, 25) == [500, 1000, 2000, 4000, 8000, 16000, 32000, 60000]
    assert milestones(60_000, 25) == [500, 1000, 2000, 2400]
    with pytest.raises(TwinError, match="less than one episode"):
        milestones(10, 25)


@pytest.fixture(scope="module")
def scn(tiny_scenario):
    from twin.scenario import Scenario

    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}), tiny_scenario.folder)


def test_a_curve_in_legs_is_one_run(scn, tmp_path: Path) -> None:
    from twin.planning import planning_config

    said: list[str] = []
    curve = run(scn, "maddpg", seed=1, out=tmp_path / "c", steps=0, planning=SMALL, cache_ref="tiny",
                eval_episodes=1, points=[3, 6], say=said.append)
    assert [r["episodes"] for r in curve["rows"]] == [3, 6] and len(said) == 2
    assert read_curve(tmp_path / "c") == curve
    # the same run trained in one go ends at the same weights and the same held-out score
    cfg = planning_config({**SMALL})
    train(scn, "maddpg", episodes=6, seed=1, out=tmp_path / "once", config=cfg)
    a = torch.load(sorted((tmp_path / "c" / "train" / "checkpoints").glob("ckpt-*.pt"))[-1], weights_only=True)
    b = torch.load(sorted((tmp_path / "once" / "checkpoints").glob("ckpt-*.pt"))[-1], weights_only=True)
    assert a["agent"]["actors"].keys() == b["agent"]["actors"].keys()
    for k, v in a["agent"]["actors"].items():
        assert torch.equal(v, b["agent"]["actors"][k]), k
    _, env, agent, weights, _ = load_policy(tmp_path / "once", scn)
    assert evaluate_policy(env, agent, weights, 1, bound=False)["urllc_cr"] == pytest.approx(
        curve["rows"][-1]["urllc_cr"], abs=1e-4)
    # run again: nothing to do; another run's folder is refused
    again = run(scn, "maddpg", seed=1, out=tmp_path / "c", steps=0, planning=SMALL, cache_ref="tiny",
                eval_episodes=1, points=[3, 6], say=said.append)
    assert again == curve and len(said) == 2
    from twin.experiments.curve import main

    assert main([str(tmp_path / "fig.png"), str(tmp_path / "c"), "--label", "MADDPG", "--ref", "rule=33"]) == 0
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    with pytest.raises(SystemExit, match="not NAME=PERCENT"):
        main([str(tmp_path / "fig.png"), str(tmp_path / "c"), "--ref", "rule=high"])
    with pytest.raises(SystemExit, match="put it after CURVE_DIR"):
        main([str(tmp_path / "fig.png"), "--label", "MADDPG", str(tmp_path / "c")])
    with pytest.raises(TwinError, match="holds the curve of"):
        run(scn, "maddpg", seed=2, out=tmp_path / "c", steps=0, planning=SMALL, cache_ref="tiny",
            eval_episodes=1, points=[3, 6])
    (tmp_path / "c" / "curve.json").write_text("{torn")
    with pytest.raises(TwinError, match="damaged; remove it"):
        read_curve(tmp_path / "c")
    assert json.loads((tmp_path / "c" / "train" / "run.json").read_text())["episodes"] == 6
