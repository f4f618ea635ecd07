"""`twin bench scale`: the table's shape on the smallest size, and the sizes it refuses."""

from __future__ import annotations

import json

import pytest

from tests.test_cli import twin
from twin.bench.scale import estimate_peak_mb, size_config

ROW_KEYS = {"users", "buildings", "present_mean", "build_s", "bundle_mb", "store_mb", "store_rss_mb", "uavs",
            "users_per_step", "env_step_ms", "pis_rays_per_step", "los_ms_per_step", "cost_per_pair_us"}


def test_quick_json_has_one_row_of_every_figure(tmp_path, capsys) -> None:
    from twin.cli import main

    assert main(["bench", "scale", "--quick", "--json", "--cache-dir", str(tmp_path / "cache")]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out) == {"rows", "per_pair_cost_ratio"} and len(out["rows"]) == 1
    row = out["rows"][0]
    assert set(row) == ROW_KEYS
    assert row["users"] == 230 and row["uavs"] == 5 and 200 <= row["buildings"] <= 256
    assert row["users_per_step"] > 0 and row["env_step_ms"] > 0 and row["pis_rays_per_step"] > 0
    assert out["per_pair_cost_ratio"] == 1.0


@pytest.mark.parametrize("spec, fragment", [("100000000", "GB available; pick a smaller size"),
                                            ("huge", "size 'huge' is neither")])
def test_sizes_it_cannot_hold_or_read_are_one_line_exit_2(spec: str, fragment: str) -> None:
    r = twin("bench", "scale", spec, "--json")
    assert r.returncode == 2 and fragment in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_sizes_grow_as_the_table_says() -> None:
    medium, large = size_config(2300), size_config(10000)
    assert medium.uavs.count == 20 and large.uavs.count == 50
    assert medium.network.blocks_x ** 2 * 4 == 2500 and large.users.urllc + large.users.embb == 10000
    assert estimate_peak_mb(10000) < 4096  # what a 10 000-user city needs here, with room to spare
