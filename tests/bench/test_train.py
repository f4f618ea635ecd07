"""`twin bench train`: the env alone and the training loop at the reference update ratio (the
updates in a second process, and in this one), timed in one run."""

from __future__ import annotations

from tests.conftest import tiny_config
from twin.scenario import Scenario


def test_bench_train_times_the_env_and_the_learning_loop(tiny_scenario: Scenario) -> None:
    from twin.bench.train import REFERENCE_RATIO, run

    scn = Scenario(tiny_config(planning={"episode_steps": 3, "training": {"batch_size": 16}}), tiny_scenario.folder)
    r = run(scn, quick=True)
    assert r["q_pred"] in ("builtin", "mdn") and r["copies"] == 1
    assert r["update_ratio"] == REFERENCE_RATIO and r["update_ratio_config"] == 0.5
    # each loop ran the learner at its ratio
    n = r["timed_steps"]
    assert abs(r["updates"] - n * REFERENCE_RATIO) <= 2 and abs(r["updates_config"] - n * 0.5) <= 2
    assert min(r["env_steps_s"], r["train_steps_s"], r["train_steps_s_inline"], r["train_steps_s_config"],
               r["train_steps_s_benchmarl"]) > 0 and r["update_ratio_benchmarl"] == 1 / 6
    assert r["learner"] == "process" and r["learner_config"] == "inline"  # the updates in the other process
    assert r["update_ms"] > 0 and r["env_step_ms"] > 0 and r["act_ms"] > 0 and r["wait_ms"] >= 0
    assert r["floor_met"] == (r["train_steps_s"] >= r["train_floor_steps_s"])
