"""`twin experiment NAME --help` lists that experiment's flags and no other experiment's."""

from __future__ import annotations

import pytest

from twin.cli.experiment import ABOUT
from twin.cli.main import main

OWN = {"paper": ("--budget", "--seeds", "--second", "--resume", "--workers", "--ray", "--no-estimator-bench"),
       "ladder": ("--rung", "--jobs", "--set"),
       "reference": ("[SCENARIO]", "--seed ")}


def _help(capsys: pytest.CaptureFixture, *argv: str) -> str:
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("name", sorted(ABOUT))
def test_each_experiment_lists_its_own_flags(capsys: pytest.CaptureFixture, name: str) -> None:
    text = _help(capsys, "experiment", name)
    assert f"twin experiment {name}" in text and "--cache-dir" in text
    assert ("--out" in text) == (name != "reference") and ("--json" in text) == (name != "paper")
    for owner, flags in OWN.items():
        for flag in flags:
            assert (flag in text) == (name == owner), f"{flag} in 'twin experiment {name} --help'"


def test_experiment_help_lists_the_experiments(capsys: pytest.CaptureFixture) -> None:
    text = _help(capsys, "experiment")
    assert all(name in text for name in ABOUT)
    assert "--rung" not in text and "--budget" not in text
