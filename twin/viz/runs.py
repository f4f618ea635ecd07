"""What the viz commands accept besides a scenario name: run folders (with a policy) and .rrd files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinError

RRD_MAGIC = b"RRF2"


def check_rrd(path: str | Path) -> Path:
    """``path`` as an existing, readable .rrd file; TwinError naming the problem otherwise."""
    p = Path(path)
    if not p.is_file():
        raise TwinError(f"{p}: no such recording; check the path or make one with 'twin record NAME --out {p.name}'")
    with p.open("rb") as fh:
        head = fh.read(4)
    if head != RRD_MAGIC:
        raise TwinError(f"{p}: not a rerun recording (corrupt or another format); record it again with 'twin record'")
    return p


def rrd_hint(path: Path) -> str:
    """How to open a recording in Rerun."""
    return (f"{path} is a Rerun recording: open it with 'rerun {path}' (the rerun-sdk's viewer, 0.41), "
            f"or in a browser with 'rerun {path} --web-viewer'; check it with 'rerun rrd verify {path}'")


def check_run_dir(path: str | Path) -> Path:
    """``path`` as a run folder of ``twin train`` holding a policy; TwinError naming the problem otherwise."""
    p = Path(path)
    if not p.exists():
        raise TwinError(f"{p}: no such run folder; give a folder written by 'twin train' or a scenario name")
    if not p.is_dir():
        raise TwinError(f"{p}: not a run folder; give a folder written by 'twin train' or a scenario name")
    if not (p / "run.json").is_file():
        raise TwinError(f"{p}: not a run folder (no run.json); give a folder written by 'twin train'")
    if not any((p / "checkpoints").glob("ckpt-*.pt")):
        raise TwinError(f"{p}: this run folder holds no policy (no checkpoints/ckpt-*.pt); train it with "
                        "'twin train ... --resume' or drop --policy to use the heuristic UAVs")
    from twin.planning.rundir import RunDir

    RunDir(p).read_run()  # another tool's run.json is refused here, before anything is built
    return p


class PolicyPilot:
    """UAVs flown by the deterministic policy of a ``twin train`` run (its latest checkpoint).

    The whole flight is played once on the planning env (:mod:`twin.planning`) when the pilot is
    made: one window of ``steps`` decision steps of the held-out traffic (or of the training
    traffic when the held-out part is too short); the sinks then replay its poses and rewards.
    """

    def __init__(self, run_dir: str | Path, scenario: Any, steps: int) -> None:
        self.run_dir = check_run_dir(run_dir)
        try:
            from twin.planning import replace_config
            from twin.planning.evaluate import load_policy
            from twin.planning.train import make_env
        except ImportError:
            raise TwinError("this install has no twin.planning, so it cannot fly a trained policy; "
                            "drop --policy to use the heuristic UAVs") from None
        run, env, agent, weights, ckpt = load_policy(self.run_dir, scenario, split="train")
        for split in ("eval", "train"):  # a window as long as asked, when the traffic has one
            try:
                env = make_env(scenario, run["algo"], replace_config(env.config, episode_steps=int(steps)), split=split)
                break
            except TwinError:
                continue
        self.name = f"{run['algo']} policy ({self.run_dir.name}/{ckpt.name})"
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=0, options={"start": int(env.world.eval_starts(1)[0])})
        state = env.state()
        env.set_weights(weights.choose(state, None))
        agents = env.possible_agents
        poses, rewards = [env.world.pos.copy()], []
        self.start_step = int(env.world.sample)
        while env.agents:
            action = agent.act(np.stack([obs[a] for a in agents]), state, noise=0.0, rng=rng)
            obs, rew, _, _, _ = env.step({a: np.asarray(action[i], dtype=np.float32) for i, a in enumerate(agents)})
            state = env.state()
            poses.append(env.world.pos.copy())
            rewards.append(float(rew[agents[0]]))
        self.poses = np.asarray(poses, dtype=np.float64)  # (K + 1, m, 3)
        self.rewards = rewards  # (K,) reward of each decision step
        self._k = 0

    @property
    def steps(self) -> int:
        return len(self.rewards)

    def reset(self, scenario: Any) -> np.ndarray:
        self._k = 0
        return self.poses[0]

    def act(self, t_s: float, uavs: np.ndarray, users_xy: np.ndarray, user_class: np.ndarray) -> np.ndarray:
        self._k = min(self._k + 1, len(self.poses) - 1)
        return self.poses[self._k]


def run_scenario_name(run_dir: Path) -> str | None:
    """The scenario a run folder was trained on, as its run.json says."""
    import json

    for name in ("run.json",):
        f = run_dir / name
        if f.is_file():
            try:
                d = json.loads(f.read_text())
            except ValueError:
                raise TwinError(f"{f}: damaged run file; retrain with 'twin train'") from None
            s = d.get("scenario") if isinstance(d, dict) else None
            if isinstance(s, dict):
                s = s.get("name")
            if isinstance(s, str):
                return s
    return None
