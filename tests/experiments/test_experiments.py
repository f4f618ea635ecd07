"""The experiment grid: parallel local runs, resume, a dying worker, a different grid, Ray."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from twin.errors import TwinError
from twin.experiments.grid import METHODS, PLANNERS, Job, paper_grid
from twin.experiments.runner import prepare_out, run_local, run_ray
from twin.experiments.writeup import comparison_table, load_results, mean_ci

SMOKE = {"episode_steps": 1, "train_fraction": 0.5, "warmup_steps": 1, "batch_size": 4, "checkpoint_every": 1}


def _jobs(scn_path: str) -> list[Job]:
    return [Job("comparison", scn_path, algo, 0, 2 if algo != "kmeans" else 1, 1, planning=dict(SMOKE))
            for algo in ("maddpg-pis", "kmeans")]


@pytest.fixture
def scn_path(tiny_scenario, cache_root, tmp_path) -> str:
    """The tiny test scenario as a TOML file (its bundle is already in cache_root)."""
    from tests.test_cli import tiny_toml

    return str(tiny_toml(tmp_path))


def test_grid_shape() -> None:
    jobs = paper_grid("manhattan", "braunschweig", "small", 3)
    comp = [j for j in jobs if j.group == "comparison"]
    # 5 learners x 3 seeds and 6 deterministic planners x 1 seed, in both cities; 3 ablation rows x 3 seeds
    assert len(comp) == 2 * (5 * 3 + 6) and len(jobs) == len(comp) + 3 * 3
    assert {j.algo for j in comp} == set(METHODS) and all(j.episodes == 1 for j in comp if j.algo in PLANNERS)
    assert len({j.id for j in jobs}) == len(jobs)
    # several comparison cities, each once, in order; the ablation on the first only
    three = paper_grid("manhattan", ["braunschweig", "manhattan-sparse", "manhattan"], "small", 3)
    assert [s for s in dict.fromkeys(j.scenario for j in three)] == ["manhattan", "braunschweig", "manhattan-sparse"]
    assert len(three) == 3 * (5 * 3 + 6) + 3 * 3 and {j.scenario for j in three if j.group == "ablation"} == {"manhattan"}
    with pytest.raises(TwinError, match="unknown budget 'huge'"):
        paper_grid("manhattan", None, "huge", 3)


def test_a_grid_at_another_interval_takes_as_many_env_steps() -> None:
    own, at60 = paper_grid("manhattan", None, "small", 2), paper_grid("manhattan", None, "small", 2, 60.0)
    learners = [j for j in at60 if j.algo not in PLANNERS]
    # 250 episodes of 25 steps of 10 s; at 60 s an episode is 4 steps, so 6250 / 4 = 1563 episodes
    assert {j.episodes for j in learners} == {1563} and all(j.interval_s == 60.0 for j in at60)
    assert all(j.episodes == 1 for j in at60 if j.algo in PLANNERS)
    assert not {j.id for j in own} & {j.id for j in at60}
    assert "interval_s" not in own[0].to_dict()  # the grids of the scenarios' own interval keep their ids
    with pytest.raises(TwinError, match="must be positive"):
        paper_grid("manhattan", None, "small", 2, 0.0)


def test_a_job_at_another_interval_trains_and_scores_there(scn_path, cache_root, tmp_path) -> None:
    from twin.experiments.job import run_job

    job = Job("comparison", scn_path, "kmeans", 0, 1, 1, planning=dict(SMOKE), interval_s=4.0)
    result = run_job(job, tmp_path / "r", str(cache_root))
    run = json.loads((tmp_path / "r" / "train" / "run.json").read_text())
    assert run["scenario_config"]["uavs"]["decision_interval_s"] == 4.0
    assert result["metrics"]["urllc_cr_continuous"] >= 0


def test_local_grid_runs_resumes_and_survives_a_dying_worker(scn_path, cache_root, tmp_path) -> None:
    out = tmp_path / "exp"
    jobs = _jobs(scn_path)
    prepare_out(out, jobs, resume=False)
    outcomes = run_local(jobs, out, workers=2, cache=str(cache_root))
    assert [o.status for o in outcomes] == ["done", "done"] or sorted(o.status for o in outcomes) == ["done", "done"]
    results = load_results(out)
    assert {r["job"]["algo"] for r in results} == {"maddpg-pis", "kmeans"}
    for r in results:
        for k in ("throughput_mbps", "urllc_cr", "embb_cr", "energy_kj", "jain", "coverage_gap"):
            assert k in r["metrics"]
    table, summary = comparison_table(results, scn_path)
    assert "maddpg-pis" in summary and "kmeans" in table
    # a restart redoes nothing
    before = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")}
    with pytest.raises(TwinError, match="add --resume"):
        prepare_out(out, jobs, resume=False)
    prepare_out(out, jobs, resume=True)
    again = run_local(jobs, out, workers=2, cache=str(cache_root))
    assert all(o.status == "skipped" for o in again)
    assert before == {p: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")}
    # another grid in the same folder is refused
    with pytest.raises(TwinError, match="different grid"):
        prepare_out(out, jobs[:1], resume=True)


def test_worker_that_dies_is_retried_once_then_reported(scn_path, cache_root, tmp_path) -> None:
    out = tmp_path / "exp"
    jobs = _jobs(scn_path)
    prepare_out(out, jobs, resume=False)
    # a job process that is killed on its first attempt for the first job, then runs normally
    flag = tmp_path / "died-once"
    killer = tmp_path / "flaky.py"
    killer.write_text(
        "import os, sys, json\n"
        f"flag = {str(flag)!r}\n"
        "spec = json.load(open(sys.argv[1]))\n"
        "if spec['algo'] == 'maddpg-pis' and not os.path.exists(flag):\n"
        "    open(flag, 'w').close(); os.kill(os.getpid(), 9)\n"
        "if spec['algo'] == 'kmeans':\n"
        "    os.kill(os.getpid(), 9)\n"
        "from twin.experiments.job import main\n"
        "sys.exit(main(sys.argv[1:]))\n")
    outcomes = {o.job.algo: o for o in run_local(jobs, out, workers=2, cache=str(cache_root),
                                                 job_cmd=[sys.executable, str(killer)])}
    assert outcomes["maddpg-pis"].status == "done" and outcomes["maddpg-pis"].attempts == 2
    assert outcomes["kmeans"].status == "failed" and outcomes["kmeans"].attempts == 2


def test_ray_local_runs_a_tiny_grid(scn_path, cache_root, tmp_path) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "exp"
    jobs = _jobs(scn_path)[1:]  # the kmeans run: the cheapest
    prepare_out(out, jobs, resume=False)
    outcomes = run_ray(jobs, out, "local", cache=str(cache_root))
    assert [o.status for o in outcomes] == ["done"]
    res = json.loads(next(out.glob("runs/*/result.json")).read_text())
    assert res["job"]["algo"] == "kmeans"
    assert all(o.status == "skipped" for o in run_ray(jobs, out, "local", cache=str(cache_root)))


def test_figure_runs_take_seed_0_of_the_learners_and_kmeans_of_one_city() -> None:
    from twin.experiments.writeup import figure_runs

    def res(scn: str, algo: str, seed: int, group: str = "comparison") -> dict:
        return {"job": {"group": group, "scenario": scn, "algo": algo, "seed": seed}, "id": f"{scn}-{algo}-{seed}"}

    results = [res(scn, a, s) for scn in ("manhattan", "manhattan-sparse") for a in ("maddpg", "maddpg-pis", "sac")
               for s in (0, 1)] + [res("manhattan", p, 0) for p in ("oracle", "kmeans", "hover")] \
        + [res("manhattan", "maddpg-pis", 0, "ablation") | {"id": "abl"}]
    runs, labels = figure_runs(results, Path("/o"), "manhattan")
    assert runs == [Path(f"/o/runs/manhattan-{a}-0/train") for a in ("maddpg-pis", "maddpg", "sac", "kmeans")]
    assert labels == ["MADDPG-PIS (proposed)", "MADDPG", "SAC", "k-means centroids"]
    assert figure_runs(results, Path("/o"), "manhattan-sparse")[0][0] == Path("/o/runs/manhattan-sparse-maddpg-pis-0/train")


def test_mean_ci() -> None:
    m, h = mean_ci([1.0, 2.0, 3.0])
    assert m == 2.0 and abs(h - 2.4841) < 1e-3
    assert mean_ci([5.0])[0] == 5.0


def test_cli_refuses_bad_input(tmp_path: Path) -> None:
    from tests.test_cli import twin

    r = twin("experiment", "paper", "--budget", "huge", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "unknown budget 'huge'" in r.stderr and "Traceback" not in r.stderr
    r = twin("experiment", "paper", "--scenario", "atlantis", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "unknown scenario 'atlantis'" in r.stderr
    r = twin("experiment", "paper", "--second", "braunschweig,atlantis", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "unknown scenario 'atlantis'" in r.stderr and not (tmp_path / "x").exists()
    r = twin("experiment", "table", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "unknown experiment 'table'" in r.stderr


def test_cli_refuses_a_bad_interval_before_writing(scn_path, cache_root, tmp_path: Path) -> None:
    from tests.test_cli import twin

    for bad, says in (("0", "must be positive"), ("2.5", "whole number of the store's")):
        r = twin("experiment", "paper", "--scenario", scn_path, "--second", "", "--interval", bad,
                 "--no-estimator-bench", "--out", str(tmp_path / "x"), "--cache-dir", str(cache_root))
        assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not (tmp_path / "x").exists()
