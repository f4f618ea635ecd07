"""The learnability ladder's own plumbing (the rungs themselves are a benchmark, not a test)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import TINY
from twin.config import from_dict, to_dict
from twin.coverage.predictor import auto_predictor
from twin.errors import TwinError
from twin.experiments.grid import Job
from twin.experiments.ladder import EVAL_EPISODES, RUNGS, Ladder, Run
from twin.experiments.runner import run_dir
from twin.scenario import load_scenario
from twin.tomlfile import dumps


def test_ladder_trains_the_lstm_mdn_once_and_by_epochs(tmp_path: Path) -> None:
    # a cache of its own: a predictor in the shared tiny bundle would change every PIS test after it
    cache = tmp_path / "cache"
    d = to_dict(from_dict(TINY, origin="tiny"))
    d.pop("source_dir", None)
    scn_file = tmp_path / "tinytest.toml"
    scn_file.write_text(dumps(d))
    ladder = Ladder(tmp_path / "ladder", cache=str(cache))

    path = Path(ladder.predictor(str(scn_file)))
    scn = load_scenario(scn_file, cache=cache)
    pred, notice = auto_predictor(path, scn)
    assert notice is None and pred is not None, notice  # the PIS runs now get the LSTM-MDN, not the fallback
    # stopped by its 5 epochs, not by a wall-clock cap, so the predictor does not depend on the machine
    assert pred.meta["train"]["mdn"]["epochs"] == 5
    assert ladder.log and "LSTM-MDN" in ladder.log[0]

    stamp = path.stat().st_mtime_ns
    assert ladder.predictor(str(scn_file)) == str(path)
    assert path.stat().st_mtime_ns == stamp  # an existing predictor is kept
    assert len(ladder.log) == 1


def test_rung_table() -> None:
    assert sorted(RUNGS) == list(range(1, len(RUNGS) + 1))
    assert all(r.name and callable(r.check) for r in RUNGS.values())


def test_ladder_runs_are_runner_jobs_read_back_when_done(tmp_path: Path) -> None:
    ladder = Ladder(tmp_path / "ladder", sets=("gamma=0.9",))
    runs = [Run("tiny", "maddpg", s, 150, ("weights=fixed", "gamma=0.5", "action=ball")) for s in (0, 1)] \
        + [Run("tiny", "kmeans", 0, 1, ("weights=fixed",), label="kmeans-pis", coverage="pis")]
    jobs = [ladder.job(4, r) for r in runs]
    assert jobs[0].planning == {"weights": "fixed", "gamma": 0.9, "action": "ball"}  # the ladder's --set last
    assert jobs[0].group == "rung4" and jobs[0].eval_episodes == EVAL_EPISODES and jobs[0].eval_coverage is None
    assert jobs[2].eval_coverage == "pis" and Job.from_dict(jobs[2].to_dict()) == jobs[2]
    assert "eval_coverage" not in jobs[0].to_dict() and len({j.id for j in jobs}) == 3
    # a finished job (its result.json) is read back, not run again; evaluations grouped by label, in order
    for k, j in enumerate(jobs):
        d = run_dir(tmp_path / "ladder" / "rung4", j)
        d.mkdir(parents=True)
        (d / "result.json").write_text(json.dumps({"metrics": {"k": k}}))
    assert ladder.runs(4, runs) == {"maddpg": [{"k": 0}, {"k": 1}], "kmeans-pis": [{"k": 2}]}


def test_a_failed_ladder_run_is_one_error_naming_its_folder(tmp_path: Path) -> None:
    with pytest.raises(TwinError, match=r"ladder run \S*rung3\S* failed \(twin: error: unknown scenario "
                                        r"'atlantis'.*log-1\.txt there, then run the rung again"):
        Ladder(tmp_path / "ladder", jobs=1).runs(3, [Run("atlantis", "climb", 0, 1)])
