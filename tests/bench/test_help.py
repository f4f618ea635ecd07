"""`twin bench NAME --help` lists that benchmark's flags and no other benchmark's."""

from __future__ import annotations

import pytest

from twin.cli.bench import BENCHES
from twin.cli.main import main

OWN = {"plan": ("--runs", "--planners", "--interval", "--episodes")}


def help_text(capsys: pytest.CaptureFixture, *argv: str) -> str:
    """``twin ARGV --help``'s text (it exits 0)."""
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def owns_only_its_flags(text: str, own: dict[str, tuple[str, ...]], name: str, command: str) -> None:
    """Every flag of ``own[owner]`` is in ``text`` (``command``'s help) exactly when ``owner`` is ``name``."""
    for owner, flags in own.items():
        for flag in flags:
            assert (flag in text) == (name == owner), f"{flag} in '{command} --help'"


@pytest.mark.parametrize("name", sorted(BENCHES))
def test_each_benchmark_lists_its_own_flags(capsys: pytest.CaptureFixture, name: str) -> None:
    text = help_text(capsys, "bench", name)
    assert f"twin bench {name}" in text and "--json" in text and "--cache-dir" in text
    owns_only_its_flags(text, OWN, name, f"twin bench {name}")
    assert ("SCENARIO" in text) == (name != "scale")
    assert ("SIZES" in text) == (name == "scale")


def test_bench_help_lists_the_benchmarks(capsys: pytest.CaptureFixture) -> None:
    text = help_text(capsys, "bench")
    assert all(name in text for name in BENCHES)
    assert "--runs" not in text and "--set" not in text
