"""The learnability ladder's own plumbing (the rungs themselves are a benchmark, not a test)."""

from __future__ import annotations

from pathlib import Path

from tests.conftest import TINY
from twin.config import from_dict, to_dict
from twin.coverage.predictor import auto_predictor
from twin.experiments.ladder import Ladder, _toml
from twin.scenario import load_scenario


def test_ladder_trains_the_lstm_mdn_once_and_by_epochs(tmp_path: Path) -> None:
    # a cache of its own: a predictor in the shared tiny bundle would change every PIS test after it
    cache = tmp_path / "cache"
    d = to_dict(from_dict(TINY, origin="tiny"))
    d.pop("source_dir", None)
    scn_file = tmp_path / "tinytest.toml"
    scn_file.write_text(_toml(d))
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
