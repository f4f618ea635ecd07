"""planning.training.device: auto is the CPU where torch sees no GPU (the same numbers), cuda
without a GPU is one line; with a GPU, a run trains there and its checkpoint loads on the CPU."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.conftest import tiny_config
from tests.test_cli import twin
from twin.errors import TwinError
from twin.planning import planning_config
from twin.planning.device import resolve
from twin.planning.evaluate import load_policy
from twin.planning.train import train
from twin.scenario import Scenario

SMALL = dict(episode_steps=3, hidden=16, batch_size=4, warmup_steps=4, critic_warmup_updates=1, weights="fixed")
CUDA = torch.cuda.is_available()


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}), tiny_scenario.folder)


def _actors(run: Path) -> dict[str, torch.Tensor]:
    ckpt = sorted((run / "checkpoints").glob("ckpt-*.pt"))[-1]
    return torch.load(ckpt, map_location="cpu", weights_only=True)["agent"]["actors"]


@pytest.mark.skipif(CUDA, reason="auto means CUDA on this machine")
def test_auto_is_the_cpu_without_a_gpu(scn: Scenario, tmp_path: Path) -> None:
    assert resolve("auto").type == "cpu"
    for device in ("cpu", "auto"):
        train(scn, "maddpg", episodes=4, seed=2, out=tmp_path / device, config=planning_config(SMALL, device=device))
    a, b = _actors(tmp_path / "cpu"), _actors(tmp_path / "auto")
    assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.skipif(CUDA, reason="this machine has a GPU")
def test_cuda_without_a_gpu_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(TwinError, match="sees no CUDA GPU here; use --set device=auto"):
        resolve("cuda")
    r = twin("train", "tiny", "--algo", "sac", "--episodes", "2", "--out", str(tmp_path / "r"), "--set",
             "device=cuda", env={"TWIN_CACHE_DIR": str(tmp_path / "cache")})
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "no CUDA GPU" in r.stderr
    assert not (tmp_path / "r" / "run.json").exists()


@pytest.mark.skipif(not CUDA, reason="needs a CUDA GPU")
@pytest.mark.parametrize("algo", ["maddpg", "sac"])
def test_a_cuda_run_loads_on_the_cpu(scn: Scenario, tmp_path: Path, algo: str) -> None:
    train(scn, algo, episodes=4, seed=2, out=tmp_path / "gpu", config=planning_config(SMALL, device="cuda"))
    _, env, agent, _, _ = load_policy(tmp_path / "gpu", scn)
    obs, _ = env.reset(seed=0)
    import numpy as np

    a = agent.act(np.stack([obs[k] for k in env.possible_agents]), env.state())
    assert np.isfinite(a).all()
