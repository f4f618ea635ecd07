"""`twin experiment NAME --help` lists that experiment's flags and no other experiment's."""

from __future__ import annotations

import pytest

from tests.bench.test_help import help_text, owns_only_its_flags
from twin.cli.experiment import ABOUT

OWN = {"paper": ("--budget", "--seeds", "--second", "--resume", "--workers", "--ray", "--no-estimator-bench"),
       "ladder": ("--rung", "--jobs"),
       "curve": ("--preset",)}
SHARED = {"--set": ("ladder", "curve"), "[SCENARIO]": ("reference", "mappo", "curve"),
          "--seed ": ("reference", "mappo", "curve"), "--steps": ("mappo", "curve"), "--algo": ("mappo", "curve")}


@pytest.mark.parametrize("name", sorted(ABOUT))
def test_each_experiment_lists_its_own_flags(capsys: pytest.CaptureFixture, name: str) -> None:
    text = help_text(capsys, "experiment", name)
    assert f"twin experiment {name}" in text and "--cache-dir" in text
    assert ("--out" in text) == (name not in ("reference", "mappo")) and ("--json" in text) == (name != "paper")
    owns_only_its_flags(text, OWN, name, f"twin experiment {name}")
    for flag, owners in SHARED.items():
        assert (flag in text) == (name in owners), f"{flag} in 'twin experiment {name} --help'"


def test_experiment_help_lists_the_experiments(capsys: pytest.CaptureFixture) -> None:
    text = help_text(capsys, "experiment")
    assert all(name in text for name in ABOUT)
    assert "--rung" not in text and "--budget" not in text
