"""Training runs: the episode loop, metrics.jsonl, atomic checkpoints, resume, signals, NaN guard.

A run directory holds::

    run.json                    what was asked: scenario (name, how to open it, build hash, its whole
                                config), algo, seed, planning config; written once the start succeeded
    run.lock                    while a trainer writes the folder: its pid (one writer per folder)
    metrics.jsonl               one JSON object per finished episode, in order, each exactly once
    checkpoints/ckpt-NNNNNN.pt  networks, optimisers, WeightNet, counters (torch, weights only)
    checkpoints/buffer.journal  the replay ring's transitions, appended at each checkpoint
                                (:mod:`twin.planning.journal`)
    checkpoints/demos.journal   with a teacher, its demonstrations (:class:`twin.planning.buffer.Replay`)
    bo.json, bo_trials.jsonl    MADDPG-BO's search result and trials

Determinism: every random draw of episode e comes from ``SeedSequence(seed, spawn_key=(e,))``
(the env's seed, the exploration noise, the minibatch indices), so a resumed run replays exactly
what the uninterrupted one would have done. A resume is refused when any key of the scenario's
config differs from the one in run.json (the message names the key).

Checkpoints are written every ``checkpoint_every`` episodes (by default every one, so a run
killed however it is killed loses at most the episode in progress), at the end, and on
SIGINT/SIGTERM (the episode in progress is finished first; a second signal stops at once). Each
file is written to a temporary name and renamed into place; the last ``KEEP_CHECKPOINTS`` are
kept. The replay buffer is not written whole: each checkpoint appends the transitions since the
previous one to its journal.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import signal
import threading
import time
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from twin.config import SEED_MAX
from twin.errors import TwinError
from twin.planning import PlanningConfig, config_dict, planning_config, replace_config
from twin.planning.algos import TABLE, check_algo, make_agent, make_env  # noqa: F401 (the run's makers)
from twin.planning.bo import VAL_SEED_OFFSET, trial_config
from twin.planning.buffer import Replay, ReplayBuffer
from twin.planning.env import UavCoverageEnv
from twin.planning.learner import Learner, NanLoss
from twin.planning.maddpg import noise_std
from twin.planning.reward import AdaptiveWeights
from twin.planning.rollout import episode as play_episode
from twin.planning.rundir import FORMAT, KEEP_CHECKPOINTS, LOCK_NAME, RunDir, plain_config  # noqa: F401

log = logging.getLogger(__name__)

FIT_SEED_OFFSET = 7_000_003
"""Seeds of a planner's own search (``fit``) lie apart from the training episodes' seeds."""
METRIC_KEYS = ("reward", "throughput_mbps", "urllc_cr", "embb_cr", "energy_kj", "jain")


# ---------------------------------------------------------------------- pieces
def episode_rngs(seed: int, episode: int) -> tuple[int, np.random.Generator, np.random.Generator]:
    """(env seed, action-noise rng, minibatch rng) of ``episode`` in a run seeded ``seed``."""
    ss = np.random.SeedSequence(seed, spawn_key=(episode,))
    a, b = ss.spawn(2)
    return int(ss.generate_state(1)[0]), np.random.default_rng(a), np.random.default_rng(b)


def fit_planner(agent: Any, env: UavCoverageEnv, weights: AdaptiveWeights, seed: int) -> Any:
    """``agent.fit`` (k-means: the altitude sweep) on ``env``'s training windows, each fitting episode
    seeded apart from the run's own (``FIT_SEED_OFFSET``); returns what ``fit`` returns."""
    def play(a: Any, k: int) -> dict[str, Any]:
        env_seed, rng, _ = episode_rngs(seed + FIT_SEED_OFFSET, k)
        return play_episode(env, a, weights, env_seed=env_seed, explore=True, noise=0.0, rng=rng)[0]

    return agent.fit(play, seed)


def make_teacher(env: UavCoverageEnv, config: PlanningConfig, seed: int) -> Any:
    """The planner that ``planning.maddpg.teacher`` names, on the learner's own env (None without one). The
    predictive teachers plan with the scenario's LSTM-MDN or not at all (``pis_estimator = "mdn"``:
    one line naming ``twin train-predictor`` where it does not load); a teacher is worth
    distilling only at its best."""
    if config.maddpg.teacher == "none":
        return None
    return make_agent(config.maddpg.teacher, env, replace_config(config, teacher="none", pis_estimator="mdn"), seed)


def replay(config: PlanningConfig, n_agents: int, obs_dim: int, state_dim: int) -> Replay:
    """A learner's replay: the ``buffer_size`` ring and, with a teacher, room beside it for the
    labelled transitions of its ``teacher_episodes`` DAgger episodes, kept for good
    (:class:`twin.planning.buffer.Replay`)."""
    online = ReplayBuffer(config.training.buffer_size, n_agents, obs_dim, state_dim)
    if config.maddpg.teacher == "none":
        return Replay(online)
    return Replay(online, ReplayBuffer(config.maddpg.teacher_episodes * config.episode_steps, n_agents, obs_dim,
                                       state_dim))


def planned_updates(episodes: int, config: PlanningConfig) -> int:
    """The learner updates a run of ``episodes`` episodes takes after its warm-up."""
    steps = episodes * config.episode_steps
    return max(0, steps - config.training.warmup_steps) // config.training.update_every * config.training.updates_per_round


def check_budget(algo: str, episodes: int, config: PlanningConfig) -> None:
    """A learner on a device this machine lacks (``planning.training.device``), or whose run would
    end inside its warm-up (random actions, no update) or its teacher's DAgger phase, is refused."""
    if TABLE[algo].learns:  # a device this machine lacks: before anything is built
        from twin.planning.device import resolve

        resolve(config.training.device)
    if config.maddpg.teacher != "none" and episodes < config.maddpg.teacher_episodes:
        raise TwinError(f"{episodes} episodes end inside the {config.maddpg.teacher_episodes} DAgger episodes of teacher = "
                        f"{config.maddpg.teacher}; ask for at least {config.maddpg.teacher_episodes} episodes or lower "
                        "planning.maddpg.teacher_episodes (--set teacher_episodes=N)")
    steps = episodes * config.episode_steps
    entry = TABLE[check_algo(algo)]
    if entry.learns and steps <= config.training.warmup_steps:
        need = config.training.warmup_steps // config.episode_steps + 1
        raise TwinError(f"{episodes} episodes x {config.episode_steps} steps = {steps} transitions do not pass the "
                        f"{config.training.warmup_steps}-step warm-up, so {algo} would learn nothing; ask for at least {need} "
                        "episodes or lower planning.training.warmup_steps (--set warmup_steps=N)")
    rounds = config.training.updates_per_round
    updates = planned_updates(episodes, config)
    if entry.family == "maddpg" and updates <= config.maddpg.critic_warmup_updates:
        need = (config.training.warmup_steps + (config.maddpg.critic_warmup_updates // rounds + 1) * config.training.update_every) \
            // config.episode_steps + 1
        log.warning("%d episodes give %d updates, within the %d critic-only updates, so %s's actor will not train; "
                    "ask for at least %d episodes or lower planning.maddpg.critic_warmup_updates (--set "
                    "critic_warmup_updates=N)", episodes, updates, config.maddpg.critic_warmup_updates, algo, need)


def learns(agent: Any) -> bool:
    """Whether ``agent`` trains networks (a learner) or is a fixed planner."""
    return bool(getattr(agent, "learns", True))


# ---------------------------------------------------------------------- trainer
@dataclass
class TrainResult:
    episodes_done: int
    interrupted: bool
    checkpoint: str | None
    wall_s: float


class Trainer:
    """Train ``algo`` on ``scenario`` into ``out`` (see :func:`train`)."""

    def __init__(self, scenario: Any, algo: str, *, episodes: int, seed: int, out: str | Path,
                 resume: bool = False, config: PlanningConfig | None = None,
                 on_episode: Callable[[dict[str, Any], int], None] | None = None,
                 on_status: Callable[[str], None] | None = None, scenario_ref: str | None = None) -> None:
        self.algo = check_algo(algo)
        self.scenario_ref = scenario_ref or scenario.config.name
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes <= 0:
            raise TwinError(f"--episodes {episodes!r} must be a positive integer; ask for at least 1 episode")
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
            raise TwinError(f"--seed {seed!r} is out of range; give a whole number from 0 to {SEED_MAX}")
        self.scenario, self.episodes, self.seed = scenario, episodes, seed
        self.dir = RunDir(out)
        self.on_episode = on_episode or (lambda rec, total: None)
        self.on_status = on_status or (lambda msg: None)
        self.config = config or scenario.config.planning
        if not resume:
            check_budget(self.algo, episodes, self.config)
        self._stop: int | None = None
        self._prepare(resume)

    # ------------------------------------------------------------------ setup
    @property
    def stop_signal(self) -> int | None:
        """The signal that stopped :meth:`run` early (SIGINT or SIGTERM), or None."""
        return self._stop

    def _prepare(self, resume: bool) -> None:
        """Take the folder's lock, check it (a new run: empty; a resume: the same world), set up the
        learner, and only then write run.json. A start that fails leaves the folder as it was."""
        root = self.dir.root
        existed = root.exists()
        self.dir.lock()
        fresh = False  # True once the folder is known to hold nothing of anyone else
        try:
            if resume:
                run = self.dir.read_run()
                self._check_resume(run)
                self.config = planning_config(run["config"], origin=f"{self.dir.run_json}: config")
            else:
                others = sorted(p.name for p in root.iterdir() if p.name != LOCK_NAME)
                if others:
                    what = "a run" if "run.json" in others else f"other files ({', '.join(others[:3])})"
                    raise TwinError(f"{root} already holds {what}; pass --resume to continue it or choose another "
                                    "--out")
                fresh = True
            self._setup()
            if resume:
                self._restore()
                run["episodes"] = self.episodes
                self.dir.write_json(self.dir.run_json, run)
            else:
                scfg = self.scenario.config
                self.dir.write_json(self.dir.run_json, {
                    "format": FORMAT, "scenario": scfg.name, "scenario_ref": self.scenario_ref,
                    "scenario_hash": scfg.build_hash(), "algo": self.algo,
                    "seed": self.seed, "episodes": self.episodes, "config": config_dict(self.planning_base, TABLE[self.algo].sections),
                    "scenario_config": plain_config(scfg), "scenario_defaults": plain_config(type(scfg)()),
                    "created_unix": time.time()})
        except BaseException:
            if fresh:  # the folder was empty (or absent): leave nothing of this start behind
                for p in root.iterdir():
                    if p.name == LOCK_NAME:
                        continue
                    if p.is_dir() and not p.is_symlink():
                        shutil.rmtree(p, ignore_errors=True)
                    else:
                        p.unlink(missing_ok=True)
            self.dir.unlock()
            if not existed:
                with contextlib.suppress(OSError):
                    root.rmdir()
            raise

    def _check_resume(self, run: dict[str, Any]) -> None:
        """Refuse to resume ``run`` in another world: algorithm, seed, and every key of the scenario's
        effective config (network ... planning, whatever fields the config classes have)."""
        root = self.dir.root
        scfg = self.scenario.config
        if run["algo"] != self.algo or run["seed"] != self.seed:
            raise TwinError(f"{root} holds a {run['algo']} run with seed {run['seed']}; resume it with "
                            f"--algo {run['algo']} --seed {run['seed']}")
        if run["scenario"] != scfg.name:
            raise TwinError(f"{root} was trained on scenario {run['scenario']!r}, not {scfg.name!r}; resume it on "
                            "that scenario")
        self.dir.check_world(run, scfg)

    def _setup(self) -> None:
        self.planning_base = self.config
        if self.algo == "maddpg-bo":
            self.config = self._bo_config()
        self.env = make_env(self.scenario, self.algo, self.config)
        self.agent = make_agent(self.algo, self.env, self.config, self.seed)
        g = torch.Generator().manual_seed(self.seed + 1)
        learner = learns(self.agent)
        self.weights = AdaptiveWeights(self.env.state_dim, self.config if learner
                                       else replace_config(self.config, weights="fixed"), g)
        m = len(self.env.possible_agents)
        buffer = replay(self.config, m, self.env.obs_dim, self.env.state_dim) if learner else None
        self.learner = Learner(self.agent, buffer, self.config)
        self.teacher = make_teacher(self.env, self.config, self.seed) if learner else None
        self.done = 0
        self._fitted = False
        self.last_ckpt: Path | None = None

    def _bo_config(self) -> PlanningConfig:
        from twin.planning.bo import BO_KEYS, search

        path = self.dir.root / "bo.json"
        if path.is_file():
            try:
                best = json.loads(path.read_text())["best"]
                if not isinstance(best, dict):
                    raise TypeError("best is not a table")
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise TwinError(f"{path}: damaged ({str(e)[:80]}); delete it to run the search again") from None
        else:
            self.on_status(f"MADDPG-BO: {self.config.bo.trials} trials x {self.config.bo.episodes} episodes")
            best = search(self.scenario, self.config, self.seed, objective=trial_utility, failures=(NanLoss,),
                          trials_log=self.dir.root / "bo_trials.jsonl",
                          on_trial=lambda t: self.on_status(f"BO trial {t['trial']}: utility {t['value']:.3f}"))
            self.dir.write_json(path, {"best": best, "keys": list(BO_KEYS)})
        return replace_config(self.config, **best)

    def _payload(self) -> dict[str, Any]:
        return {"format": FORMAT, "algo": self.algo, "seed": self.seed, "episode": self.done,
                "total_steps": self.learner.total_steps, "due": self.learner.due, "n_agents": len(self.env.possible_agents),
                "obs_dim": self.env.obs_dim, "state_dim": self.env.state_dim, "config": config_dict(self.config),
                "agent": self.agent.state_dict(), "weights": self.weights.state_dict()}

    def _restore(self) -> None:
        latest = self.dir.latest()
        if latest is None:
            self.dir.truncate_metrics(0)
            return
        episode, path = latest
        p = self.dir.load_checkpoint(path)
        want = (self.algo, len(self.env.possible_agents), self.env.obs_dim, self.env.state_dim)
        got = (p.get("algo"), p.get("n_agents"), p.get("obs_dim"), p.get("state_dim"))
        if got != want:
            raise TwinError(f"{path}: checkpoint of {got[0]} with {got[1]} UAVs, obs {got[2]}, state {got[3]} does "
                            f"not fit this run ({want[0]}, {want[1]} UAVs, obs {want[2]}, state {want[3]}); "
                            "resume on the scenario and algorithm it was trained with")
        try:
            self.agent.load_state_dict(p["agent"])
            self.weights.load_state_dict(p["weights"])
        except (KeyError, RuntimeError, ValueError, TypeError) as e:
            raise TwinError(f"{path}: checkpoint does not fit this run ({str(e).splitlines()[0][:120]}); "
                            "delete it to resume from the previous one") from None
        if self.learner.buffer is not None and "journal" in p:
            self.dir.journal.restore(self.learner.buffer.online, p["journal"], path)
            if self.learner.buffer.demos is not None and "demos" in p:
                self.dir.demo_journal.restore(self.learner.buffer.demos, p["demos"], path)
        elif self.learner.buffer is not None:
            bname = p.get("buffer")
            bpath = self.dir.ckpts / bname if bname else None
            if bpath is not None and bpath.is_file():
                try:
                    self.learner.buffer.online.load(bpath)
                except (zipfile.BadZipFile, zlib.error, EOFError, IndexError, TypeError) as e:
                    raise TwinError(f"{bpath}: damaged replay buffer ({str(e)[:80]}); delete it to resume with an "
                                    "empty buffer") from None
            else:
                log.warning("%s: its replay buffer is missing; resuming with an empty buffer", path)
        self.learner.total_steps = int(p["total_steps"])
        self.learner.due = int(p.get("due", 0))
        self.done = int(p["episode"])
        self.last_ckpt = path
        self.dir.truncate_metrics(self.done)

    # ------------------------------------------------------------------ loop
    def _on_signal(self, signum: int, frame: Any) -> None:
        if self._stop is not None:
            raise KeyboardInterrupt
        self._stop = signum

    def checkpoint(self) -> Path:
        self.learner.sync()
        self.last_ckpt = self.dir.save_checkpoint(self.done, self._payload(), self.learner.buffer)
        return self.last_ckpt

    def run(self) -> TrainResult:
        t0 = time.perf_counter()
        main = threading.current_thread() is threading.main_thread()
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
        try:
            if self.done == 0 and hasattr(self.agent, "fit") and not self._fitted:
                self._fit()
            while self.done < self.episodes:
                self._episode(self.done + 1)
                if self._stop is not None:
                    self.checkpoint()
                    return TrainResult(self.done, True, str(self.last_ckpt), time.perf_counter() - t0)
                if self.done % self.config.checkpoint_every == 0:
                    self.checkpoint()
            if self.last_ckpt is None or self.dir.latest() is None or self.dir.latest()[0] != self.done:
                self.checkpoint()
            return TrainResult(self.done, False, str(self.last_ckpt), time.perf_counter() - t0)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self.learner.close()
            self.dir.unlock()

    def _fit(self) -> None:
        """A planner's own search before its first episode (k-means: the altitude sweep), on training
        windows with seeds of their own; written to ``fit.json``."""
        result = fit_planner(self.agent, self.env, self.weights, self.seed)
        self._fitted = True
        self.dir.write_json(self.dir.root / "fit.json", {"algo": self.algo, "result": result,
                                                         "state": self.agent.state_dict()})
        self.on_status(f"{self.algo}: fitted {self.agent.state_dict()}")

    def _episode(self, episode: int) -> None:
        t = time.perf_counter()
        env_seed, rng, sample_rng = episode_rngs(self.seed, episode)
        noise = noise_std(self.config, episode) if learns(self.agent) else 0.0
        try:
            dagger = self.teacher is not None and episode <= self.config.maddpg.teacher_episodes
            record, _ = play_episode(self.env, self.agent, self.weights, env_seed=env_seed, explore=True, noise=noise,
                                     rng=rng, learner=self.learner, sample_rng=sample_rng,
                                     teacher=self.teacher if dagger else None,
                                     beta=1.0 - (episode - 1) / self.config.maddpg.teacher_episodes if dagger else 0.0)
        except NanLoss as e:
            where = f"{self.last_ckpt.name} (episode {self.done})" if self.last_ckpt else "none yet"
            raise TwinError(f"{e} became NaN in episode {episode}; training stopped, the last good checkpoint is "
                            f"{where}; lower actor_lr/critic_lr and start again") from None
        wloss = self.weights.update(record["utility"])
        record = {"episode": episode, **record, "noise": round(noise, 6),
                  **{k: round(v, 6) for k, v in self.learner.last_losses.items()},
                  **({"weight_loss": round(wloss, 6)} if wloss is not None else {}),
                  "wall_s": round(time.perf_counter() - t, 4)}
        self.dir.append_metrics(record)
        self.done = episode
        self.on_episode(record, self.episodes)


def train(scenario: Any, algo: str, *, episodes: int, seed: int, out: str | Path, resume: bool = False,
          config: PlanningConfig | None = None, **callbacks: Any) -> TrainResult:
    """Train ``algo`` for ``episodes`` episodes (in total, counting resumed ones) into ``out``."""
    return Trainer(scenario, algo, episodes=episodes, seed=seed, out=out, resume=resume, config=config,
                   **callbacks).run()


def trial_utility(scenario: Any, config: PlanningConfig, seed: int) -> float:
    """Train a fresh MADDPG for ``config.bo.episodes`` episodes on the *fit* windows, then score its
    deterministic policy (no noise, the WeightNet's mean) by the mean reference utility over
    ``bo.eval_episodes`` *val* windows: traffic the trial never trained on (``world.SPLITS``).
    MADDPG-BO's objective (:func:`twin.planning.bo.search`)."""
    config = trial_config(config)
    env = make_env(scenario, "maddpg", config, split="fit")
    agent = make_agent("maddpg", env, config, seed)
    weights = AdaptiveWeights(env.state_dim, config, torch.Generator().manual_seed(seed + 1))
    buffer = replay(config, len(env.possible_agents), env.obs_dim, env.state_dim)
    learner = Learner(agent, buffer, config)
    try:
        for episode in range(1, config.bo.episodes + 1):
            env_seed, rng, sample_rng = episode_rngs(seed, episode)
            record, _ = play_episode(env, agent, weights, env_seed=env_seed, explore=True,
                                     noise=noise_std(config, episode), rng=rng, learner=learner, sample_rng=sample_rng)
            weights.update(record["utility"])
    finally:
        learner.close()
    val = make_env(scenario, "maddpg", config, split="val")
    scores = []
    for k, start in enumerate(val.world.eval_starts(config.bo.eval_episodes)):
        env_seed, rng, _ = episode_rngs(seed + VAL_SEED_OFFSET, k + 1)
        record, _ = play_episode(val, agent, weights, env_seed=env_seed, explore=False, noise=0.0, rng=rng,
                                 start=int(start))
        scores.append(record["utility"])
    return float(np.mean(scores))
