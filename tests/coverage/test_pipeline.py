"""The real pipeline on the tiny scenario: training, `twin verify`, the bench and the demo stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import TINY
from twin.cli import main
from twin.coverage.cases import place_uavs, step_cases
from twin.coverage.predictor import load_predictor
from twin.coverage.train import split_users, train_predictor

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def trained(tiny_scenario, tmp_path_factory: pytest.TempPathFactory) -> Path:  # noqa: ANN001
    pred, report = train_predictor(tiny_scenario, max_seconds=3.0, hidden=16)
    path = tmp_path_factory.mktemp("pred") / "pred.pt"
    pred.save(path)
    for key in ("mdn_nll", "cv_nll", "lstm_gauss_nll", "mdn_minfde_m", "cv_fde_m"):
        assert np.isfinite(report[key])
    assert set(report["by_group"]) >= {"pedestrian"}
    return path


def _toml(tmp_path: Path) -> Path:
    lines = [f'name = "{TINY["name"]}"', f"seed = {TINY['seed']}"]
    for sec, vals in TINY.items():
        if isinstance(vals, dict):
            lines += [f"[{sec}]"] + [f"{k} = {json.dumps(v)}" for k, v in vals.items()]
    p = tmp_path / "tinytest.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_split_is_by_user_and_stored(tiny_scenario, trained: Path) -> None:  # noqa: ANN001
    split = load_predictor(trained, scenario=tiny_scenario).meta["split"]
    sets = [set(split[k]) for k in ("train", "val", "test")]
    assert not (sets[0] & sets[1] or sets[0] & sets[2] or sets[1] & sets[2])
    assert sum(map(len, sets)) == tiny_scenario.traffic.n_users
    assert split == split_users(tiny_scenario.traffic.ids, 0)


def test_cases_do_not_depend_on_the_sampling_seed(tiny_scenario) -> None:  # noqa: ANN001
    a, b = place_uavs(tiny_scenario, 20), place_uavs(tiny_scenario, 20)
    assert np.array_equal(a, b) and a.shape == (tiny_scenario.config.uavs.count, 3)
    c = step_cases(tiny_scenario, 20, uavs="both")
    assert len(c) and (c.radii >= tiny_scenario.config.coverage.min_radius_m).all()


@pytest.mark.parametrize("method, region", [("uniform", None), ("pis", None), ("fa", None), ("ce", "disc"),
                                            ("exact", None), ("pis", "disc")])
def test_verify_json(tiny_scenario, trained: Path, cache_root: Path, tmp_path: Path, method: str,  # noqa: ANN001
                     region: str | None, capsys: pytest.CaptureFixture) -> None:
    toml = _toml(tmp_path)
    args = ["verify", str(toml), "--method", method, "--json", "--cache-dir", str(cache_root), "--step", "2",
            "--checkpoint", str(trained), "--compare", *(["--region", region] if region else [])]
    assert main(args + ["--seed", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert main(args + ["--seed", "2"]) == 0
    other = json.loads(capsys.readouterr().out)
    assert out["users"], "the tiny scenario has URLLC users at step 2"
    for row in out["users"]:
        for key in ("user", "center_m", "radius_m", "user_height_m", "uav_m", "p_fail", "std_err", "rays", "q_u"):
            assert key in row
        assert 0.0 <= row["p_fail"] and len(row["uav_m"]) == 3
    assert [r["uav_m"] for r in out["users"]] == [r["uav_m"] for r in other["users"]]  # same cases
    assert out["summary"]["method"] == method and out["summary"]["users"] == len(out["users"])
    assert out["summary"]["region"] == (region or "street")  # coverage.region, the env's region by default


def test_verify_ce_on_the_default_street_region_names_the_disc(cache_root: Path, tmp_path: Path,
                                                               capsys: pytest.CaptureFixture) -> None:
    args = ["verify", str(_toml(tmp_path)), "--method", "ce", "--cache-dir", str(cache_root), "--step", "2"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "needs disc regions; use --region disc" in err and err.count("\n") == 1


@pytest.mark.parametrize("method", ["pis", "is"])
def test_verify_without_a_checkpoint_uses_constant_velocity(cache_root: Path, tmp_path: Path, method: str,
                                                            capsys: pytest.CaptureFixture,
                                                            caplog: pytest.LogCaptureFixture) -> None:
    args = ["verify", str(_toml(tmp_path)), "--method", method, "--json", "--cache-dir", str(cache_root),
            "--step", "2", "--compare"]
    assert main(args) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert out["summary"]["q_pred"] == "constant-velocity" and out["summary"]["checkpoint"] is None
    assert out["users"] and all(np.isfinite(r["p_fail"]) for r in out["users"])
    notes = [r.getMessage() for r in caplog.records if r.name.startswith("twin")]
    assert len(notes) == 1 and "constant velocity" in notes[0] and "twin train-predictor" in notes[0]


@pytest.mark.parametrize("extra, fragment", [
    (["--alpha", "1.0"], "mixture weight"),
    (["--samples", "0"], "samples per user"),
    (["--method", "magic"], "use one of"),
    (["--checkpoint", "/nonexistent/p.pt"], "no predictor checkpoint"),
    (["--step", "100000"], "outside the traffic"),
    (["--method", "fa", "--truncation", "renormalise"], "not to fa; use --truncation zero"),
])
def test_verify_bad_input_one_line(cache_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
                                   extra: list, fragment: str) -> None:
    args = ["verify", str(_toml(tmp_path)), "--cache-dir", str(cache_root), "--json", *extra]
    assert main(args) == 2
    cap = capsys.readouterr()
    assert fragment in cap.err and cap.err.count("\n") == 1 and cap.out == ""


def test_mismatched_checkpoint_refused(tiny_scenario, trained: Path, cache_root: Path, tmp_path: Path,  # noqa: ANN001
                                       capsys: pytest.CaptureFixture) -> None:
    toml = _toml(tmp_path)
    toml.write_text(toml.read_text() + "[coverage]\ncomponents = 4\n")
    assert main(["verify", str(toml), "--cache-dir", str(cache_root), "--checkpoint", str(trained)]) == 2
    assert "K=" in capsys.readouterr().err


def test_bench_verify_quick(tiny_scenario, trained: Path) -> None:  # noqa: ANN001
    from twin.bench.verify import run

    res = run(tiny_scenario, quick=True, checkpoint=trained)
    methods = {(r["method"], r["n"], r["alpha"]) for r in res["rows"]}
    assert {("uniform", 100, None), ("uniform", 1000, None), ("pis", 100, 0.6), ("fa", 100, None)} <= methods
    for r in res["rows"]:
        for key in ("method", "n", "alpha", "latency_us_per_user", "rmse", "variance", "bias_z", "qu_agreement"):
            assert key in r
    assert res["theorem2"] and "continuous_time" in res and "predictive" in res


def test_demo_stage(tiny_scenario, trained: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:  # noqa: ANN001
    from twin.coverage import demo

    monkeypatch.setattr(demo, "checkpoint_path", lambda scn, explicit=None: trained)
    out = demo.demo_stage(tiny_scenario, tmp_path, quick=True)
    assert out["cases"] > 0 and (tmp_path / "coverage_pis_vs_exact.png").is_file()
