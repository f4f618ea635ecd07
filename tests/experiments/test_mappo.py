"""twin experiment mappo: TorchRL's MAPPO and IPPO train and evaluate on the tiny scenario (the --quick path)."""

from __future__ import annotations

import math
import sys

import pytest

from tests.conftest import tiny_config
from twin.cli.main import main
from twin.scenario import Scenario


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    cfg = tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}, planning={"episode_steps": 3})
    return Scenario(cfg, tiny_scenario.folder)


@pytest.mark.parametrize("algo", ["mappo", "ippo"])
def test_quick_run_trains_and_evaluates(scn: Scenario, capsys: pytest.CaptureFixture, algo: str) -> None:
    pytest.importorskip("torchrl")
    from twin.experiments.mappo import METRICS, run

    r = run(scn, algo=algo, seed=1, quick=True)
    assert capsys.readouterr().out == ""  # stdout stays free for --json
    assert r["algo"] == f"torchrl-{algo}" and r["quick"] and r["seed"] == 1 and r["coverage"] == "snapshot"
    assert set(METRICS) <= set(r)
    tr = r["train"]
    assert tr["batches"] == 2 and tr["frames"] == 2 * 2 * 3 and tr["updates"] > 0
    assert all(math.isfinite(v) for v in tr["losses_last_batch"].values()) and len(tr["losses_last_batch"]) == 3
    assert tr["policy_moved"] > 0.0  # the optimiser moved the policy the evaluation plays
    assert -1.0 <= r["action_min"] <= r["action_max"] <= 1.0 and len(r["windows"]) == r["eval_episodes"]
    assert r["urllc_cr_continuous"] <= r["urllc_cr"] + 1e-9
    assert r["hyperparameters"]["critic"] == ("centralised" if algo == "mappo" else "decentralised")
    assert r["hyperparameters"]["gamma"] == scn.config.planning.training.gamma


def test_budget_is_whole_batches_of_whole_episodes() -> None:
    from twin.experiments.mappo import batches

    assert batches(50_000, 25, 200) == (5000, 10)
    assert batches(12_345, 25, 200) == (5000, 2)
    assert batches(1000, 25, 200) == (1000, 1)
    assert batches(1, 25, 200) == (25, 1)


def test_missing_torchrl_is_one_line_with_the_install(monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setitem(sys.modules, "torchrl", None)  # import torchrl raises ModuleNotFoundError
    assert main(["experiment", "mappo", "tiny", "--quick"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "twin: error: twin experiment mappo needs TorchRL; pip install 'twin[reference]'"


def test_unknown_algo_is_one_line(capsys: pytest.CaptureFixture) -> None:
    assert main(["experiment", "mappo", "tiny", "--algo", "qmix"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("twin: error: --algo 'qmix' is not a choice; use one of mappo, ippo")
