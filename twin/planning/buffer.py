"""Replay buffer of joint transitions (all agents' observations, the global state, the Phi vector),
and the replay a learner draws from: that ring and a teacher's demonstrations beside it.

Stores the (5,) Phi terms and the episode's weights omega rather than one scalar reward, so that
the vector critic of MADDPG learns each term's return and SAC can scalarise with the weights
the transition was collected under. On disk it is a journal (:mod:`twin.planning.journal`);
runs checkpointed before the journal hold it as a plain ``.npz`` (no pickle), which :meth:`load` reads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from twin.errors import TwinError

FIELDS = ("obs", "state", "action", "phi", "omega", "next_obs", "next_state", "done", "discount", "best_action",
          "has_best")
OPTIONAL = {"best_action", "has_best"}
"""Fields a transition may leave out (stored as zeros): a teacher's action and its flag."""


class ReplayBuffer:
    """A ring buffer of ``capacity`` transitions for ``n_agents`` agents.

    Shapes per transition: obs/next_obs (m, obs_dim), state/next_state (state_dim,), action
    (m, 3), phi (5,), omega (5,), done () (1.0 only at a true terminal state; time limits
    bootstrap), discount () (the factor of the bootstrapped value: gamma^k for a k-step
    transition, 0 after a terminal state; phi is then the k steps' discounted sum), best_action
    (m, 3) and has_best () (the teacher's action at this state, when ``planning.maddpg.teacher``
    labelled it; 0 otherwise).
    """

    def __init__(self, capacity: int, n_agents: int, obs_dim: int, state_dim: int, act_dim: int = 3) -> None:
        self.capacity = int(capacity)
        shapes = {"obs": (n_agents, obs_dim), "state": (state_dim,), "action": (n_agents, act_dim),
                  "phi": (5,), "omega": (5,), "next_obs": (n_agents, obs_dim), "next_state": (state_dim,),
                  "done": (), "discount": (), "best_action": (n_agents, act_dim), "has_best": ()}
        self.data = {k: np.zeros((self.capacity, *s), dtype=np.float32) for k, s in shapes.items()}
        self.pos = 0
        self.size = 0
        self.added = 0
        """Transitions taken so far; the one numbered ``g`` sits in slot ``g % capacity``."""

    def __len__(self) -> int:
        return self.size

    def add(self, **transition: np.ndarray) -> None:
        """Store one transition given as keyword arrays (every name of :data:`FIELDS`)."""
        for k in FIELDS:
            self.data[k][self.pos] = transition.get(k, 0.0) if k in OPTIONAL else transition[k]
        self.added += 1
        self.pos = self.added % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """A uniform minibatch (with replacement) as float32 tensors keyed by field name."""
        idx = rng.integers(0, self.size, size=batch_size)
        return {k: torch.from_numpy(v[idx]) for k, v in self.data.items()}

    # ------------------------------------------------------------------ disk
    def load(self, path: Path) -> None:
        """Refill from a ``.npz`` of the buffer (oldest first), as checkpoints written before the
        journal hold it; TwinError when the file is damaged or does not fit."""
        try:
            with np.load(Path(path), allow_pickle=False) as d:
                arrays = {k: d[k] for k in FIELDS if k in d.files or k not in OPTIONAL}
        except (OSError, KeyError, ValueError) as e:
            raise TwinError(f"{path}: damaged replay buffer ({e}); delete it to resume with an empty buffer") from None
        n = len(arrays["obs"])
        for k, v in arrays.items():
            if v.shape[1:] != self.data[k].shape[1:] or len(v) != n:
                raise TwinError(f"{path}: replay buffer field {k} has shape {v.shape}, expected "
                                f"(n, {', '.join(map(str, self.data[k].shape[1:]))}); it belongs to another run")
        keep = min(n, self.capacity)
        for k in FIELDS:
            if k in arrays:
                self.data[k][:keep] = arrays[k][n - keep:]
            else:  # a buffer saved before the field existed
                self.data[k][:keep] = 0.0
        self.size = self.added = keep
        self.pos = keep % self.capacity


class Replay:
    """What a learner draws its minibatches from: the ``online`` ring and, with a teacher, its
    ``demos``: the labelled transitions of the DAgger episodes, kept for good beside the ring
    (DDPGfD, Vecerik et al. 2017, keeps its demonstrations in the replay permanently). In the
    ring the labels would leave once it had taken ``capacity`` more, and the behaviour-cloning
    term of the actor loss with them (docs/PLANNING.md, MADDPG's "Teacher"). A labelled
    transition goes to ``demos`` while they have room, every other one to the ring; a minibatch
    is uniform over both, the demonstrations numbered first, so until the ring wraps it draws
    what one ring holding all of them in the order taken draws (tested)."""

    def __init__(self, online: ReplayBuffer, demos: ReplayBuffer | None = None) -> None:
        self.online, self.demos = online, demos

    def __len__(self) -> int:
        return len(self.online) + (len(self.demos) if self.demos is not None else 0)

    def add(self, **transition: np.ndarray) -> None:
        """Store one transition (:meth:`ReplayBuffer.add`) where the class doc says."""
        demos = self.demos
        if demos is not None and float(transition.get("has_best", 0.0)) > 0 and len(demos) < demos.capacity:
            demos.add(**transition)
        else:
            self.online.add(**transition)

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """A uniform minibatch (with replacement) over the demonstrations and the ring."""
        d = len(self.demos) if self.demos is not None else 0
        if d == 0:
            return self.online.sample(batch_size, rng)
        idx = rng.integers(0, d + len(self.online), size=batch_size)
        mine = idx < d
        out = {}
        for k, v in self.online.data.items():
            x = np.empty((batch_size, *v.shape[1:]), dtype=v.dtype)
            x[mine] = self.demos.data[k][idx[mine]]
            x[~mine] = v[idx[~mine] - d]
            out[k] = torch.from_numpy(x)
        return out

    def held(self, key: str) -> np.ndarray:
        """Field ``key`` of every transition held, the demonstrations first, each part in the
        order taken while the ring has not wrapped."""
        parts = [self.demos] if self.demos is not None else []
        return np.concatenate([b.data[key][:len(b)] for b in (*parts, self.online)])
