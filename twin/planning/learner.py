"""The learner side of a training run: transitions into the replay buffer, the update cadence,
and where the updates run (``planning.training.learner``).

- ``inline`` (the default): an update round runs the moment the cadence calls for it (every
  ``update_every`` stored transitions), inside the episode, on a minibatch drawn then; the next
  action already comes from the updated actor.
- ``lagged``: the rounds an episode calls for run during the *next* episode, on minibatches drawn
  when it starts (from the buffer as it is then), and the actor they produce acts from the
  episode after. The policy is one episode behind the data (the lag of an asynchronous actor and
  learner, as in Ape-X or IMPALA, fixed at one episode so that the run stays deterministic).
- ``process``: ``lagged`` with the updates in a second process, on the other core, while this
  one steps the env: the same numbers as ``lagged`` (tested), in the time of the slower of the two.

The updates due in a run's last episode are not run (they would belong to the next one); a
checkpoint stores them (``due``), so a resumed run takes them up.
"""

from __future__ import annotations

import contextlib
import math
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import torch

from twin.errors import TwinError
from twin.planning import PlanningConfig, config_dict, planning_config
from twin.planning.buffer import Replay


class NanLoss(Exception):
    """A loss became NaN or infinite."""


def run_updates(agent: Any, batches: Any) -> dict[str, float]:
    """``agent.update`` on each minibatch in turn; the last value of every loss. NanLoss naming
    the first loss that is not finite (the updates after it are not run)."""
    losses: dict[str, float] = {}
    for b in batches:
        out = agent.update(b)
        bad = [k for k, v in out.items() if not math.isfinite(v)]
        if bad:
            raise NanLoss(bad[0])
        losses = {**losses, **out}
    return losses


def check_mode(agent: Any, config: PlanningConfig) -> None:
    """``learner = lagged | process`` needs an agent whose acting part can be copied on its own
    (MADDPG's actors)."""
    mode = config.training.learner
    if mode == "inline" or not getattr(agent, "learns", True):
        return
    if not hasattr(agent, "policy_state"):
        raise TwinError(f"planning.training.learner = {mode} runs the updates apart from the acting policy, which "
                        f"{agent.name} cannot (its actions and its updates draw from one generator); set "
                        "learner = inline")


@dataclass
class Learner:
    """The agent with its replay buffer; counts transitions for warm-up and update cadence, and
    runs the update rounds where ``config.training.learner`` says (module doc)."""

    agent: Any
    buffer: Replay | None
    config: PlanningConfig
    total_steps: int = 0
    due: int = 0
    """Updates called for and not yet run (``lagged`` and ``process``: those of the last episode)."""
    last_losses: dict[str, float] = field(default_factory=dict)
    _rng: Any = None
    _batches: list[dict[str, torch.Tensor]] = field(default_factory=list)
    _worker: UpdateProcess | None = None

    def __post_init__(self) -> None:
        if self.buffer is not None:
            check_mode(self.agent, self.config)

    @property
    def lagged(self) -> bool:
        return self.buffer is not None and self.config.training.learner != "inline"

    @property
    def warming_up(self) -> bool:
        """Whether the transitions seen so far are still in the warm-up."""
        return self.buffer is not None and self.total_steps < self.config.training.warmup_steps

    def episode(self, rng: np.random.Generator | None) -> None:
        """Start an episode whose minibatches are drawn from ``rng``; with a lagged learner, draw
        the minibatches of the rounds still due now and start them (``process``: in the other
        process, while this episode plays)."""
        self._rng = rng
        if not self.lagged or rng is None:
            return
        c = self.config
        batches = [self.buffer.sample(c.training.batch_size, rng) for _ in range(self.due)]
        self.due = 0
        if c.training.learner == "process":
            if self._worker is None:
                self._worker = UpdateProcess(self.agent, c)
            self._worker.submit(batches)
        else:
            self._batches = batches

    def finish(self) -> None:
        """End the episode: a lagged learner runs (``lagged``) or collects (``process``) the update
        rounds started with it; the acting policy is then the updated one."""
        if not self.lagged:
            return
        if self._worker is not None and self._worker.busy:
            losses = self._worker.result(self.agent)
        else:
            batches, self._batches = self._batches, []
            losses = run_updates(self.agent, batches)
        self.last_losses = {**self.last_losses, **losses}

    def sync(self) -> None:
        """Bring the whole agent (critics, targets, optimisers) back from the update process, for
        a checkpoint; a no-op otherwise."""
        if self._worker is not None:
            self.agent.load_state_dict(self._worker.state())

    def close(self) -> None:
        """Stop the update process, if one runs."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None

    def observe(self, rng: np.random.Generator, *, last: bool = False, **transition: np.ndarray) -> None:
        """One env transition, stored as a one-step transition (discount gamma, 0 after a terminal
        state; a time limit, ``last``, bootstraps); runs the update rounds the cadence calls for."""
        if self.buffer is None:
            return
        c = self.config
        done = float(transition["done"])
        self.buffer.add(**{**transition, "done": done, "discount": 0.0 if done else c.training.gamma})
        self.total_steps += 1
        if self.total_steps > c.training.warmup_steps and len(self.buffer) >= c.training.batch_size \
                and self.total_steps % c.training.update_every == 0:
            if self.lagged:
                self.due += c.training.updates_per_round
                return
            batches = (self.buffer.sample(c.training.batch_size, self._rng) for _ in range(c.training.updates_per_round))
            self.last_losses = {**self.last_losses, **run_updates(self.agent, batches)}

    def store(self, **transition: np.ndarray) -> None:
        """One counterfactual one-step transition (:meth:`UavCoverageEnv.what_if`): into the buffer
        as it is, not counted as an env step (warm-up and the update cadence count real steps)."""
        if self.buffer is None:
            return
        done = float(transition["done"])
        self.buffer.add(**transition, discount=0.0 if done else self.config.training.gamma)

    def what_ifs(self, env: Any, real: dict[str, Any], rng: np.random.Generator) -> dict[str, Any]:
        """``counterfactuals`` replays of the step just taken (:meth:`UavCoverageEnv.what_if`): in
        the j-th, UAV j mod m flies another action and the others fly theirs (COMA's per-agent
        counterfactual: each UAV's own move against the rest held fixed). The other action is a
        uniform one of [-1, 1]^3, or for an agent that picks among candidates (a scoring actor,
        ``counterfactual_action``) one of the candidates it chooses among, uniformly. Stores them
        (:meth:`store`) (a teacher's label, when the real one carries it, with them) and returns the
        real transition."""
        c, action = self.config, real["action"]
        m = len(action)
        pick = getattr(self.agent, "counterfactual_action", None)
        others = []
        for j in range(c.training.counterfactuals):
            other = action.copy()
            other[j % m] = pick(real["obs"], j % m, rng) if pick is not None else rng.uniform(-1.0, 1.0, 3)
            o2, s2, phi2 = env.what_if(other)
            others.append({**real, "action": other, "phi": phi2, "next_obs": o2, "next_state": s2})
        for t in others:
            self.store(**t)
        return real


# ---------------------------------------------------------------------- the update process
def to_arrays(tree: Any) -> Any:
    """Every tensor in a nest of dicts, lists and tuples as a numpy array (plain pickles between
    the processes: torch's own pickling of tensors goes through shared-memory files)."""
    if isinstance(tree, torch.Tensor):
        return tree.detach().numpy().copy()
    if isinstance(tree, dict):
        return {k: to_arrays(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return type(tree)(to_arrays(v) for v in tree)
    return tree


def to_tensors(tree: Any) -> Any:
    """The inverse of :func:`to_arrays`."""
    if isinstance(tree, np.ndarray):
        return torch.from_numpy(tree)
    if isinstance(tree, dict):
        return {k: to_tensors(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return type(tree)(to_tensors(v) for v in tree)
    return tree


class UpdateProcess:
    """A copy of ``agent`` in a second Python process (``python -P -m twin.planning.learner``, on
    a socket pair) that runs update rounds on minibatches sent to it and sends back the actors, so
    that the updates and the env share the two cores.

    One round is in flight at a time: :meth:`submit` sends it, :meth:`result` waits for it. The
    child runs on one torch thread, as the trainer does, so its updates are the values the
    ``lagged`` learner computes in this process. A child that dies raises TwinError naming the
    exit code; the run resumes from its last checkpoint. The child ends when this process closes
    its end of the socket (or dies)."""

    def __init__(self, agent: Any, config: PlanningConfig) -> None:
        from twin import child

        ours, theirs = socket.socketpair()
        fd = theirs.fileno()
        self._proc = subprocess.Popen(child.python("-m", "twin.planning.learner", str(fd)), pass_fds=[fd],
                                      env=child.env(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1"),
                                      preexec_fn=child.die_with_parent())
        theirs.close()
        self._conn = Connection(ours.detach())
        self.busy = False
        self._send(("start", type(agent), agent.spec(), config_dict(config), to_arrays(agent.state_dict())))

    def _died(self) -> TwinError:
        try:
            code = self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            code = None
        return TwinError(f"the update process died (exit code {code}); resume the run with --resume (it continues "
                         "from its last checkpoint)")

    def _send(self, msg: tuple) -> None:
        try:
            self._conn.send(msg)
        except OSError:
            raise self._died() from None

    def _call(self, msg: tuple) -> Any:
        self._send(msg)
        try:
            kind, value = self._conn.recv()
        except (EOFError, OSError):
            raise self._died() from None
        if kind == "nan":
            raise NanLoss(value)
        if kind == "error":
            raise TwinError(f"the update process failed: {value}; run again with --set learner=inline to see it in place")
        return value

    def submit(self, batches: list[dict[str, torch.Tensor]]) -> None:
        self._send(("update", [{k: v.numpy() for k, v in b.items()} for b in batches]))
        self.busy = True

    def result(self, agent: Any) -> dict[str, float]:
        """Wait for the round in flight; load its actors into ``agent``; its last losses."""
        self.busy = False
        policy, updates, losses = self._call(("wait",))
        agent.load_policy_state(policy)
        agent.updates = updates
        return losses

    def state(self) -> dict[str, Any]:
        return to_tensors(self._call(("state",)))

    def close(self) -> None:
        from twin import child

        with contextlib.suppress(OSError):
            self._conn.close()
        child.reap(self._proc)


def _serve(conn: Connection) -> None:
    """The update process: build the agent, then answer update / wait / state until the parent
    closes the socket. A failure is kept as the answer to the next wait or state."""
    torch.set_num_threads(1)
    agent, result = None, ("error", "no agent")
    while True:
        try:
            kind, *rest = conn.recv()
        except (EOFError, OSError):
            return
        try:
            if kind == "start":
                cls, (args, kwargs), config, state = rest
                agent = cls(*args, config=planning_config(config), generator=torch.Generator(), **kwargs)
                agent.load_state_dict(to_tensors(state))
                result = ("ok", (agent.policy_state(), agent.updates, {}))
            elif kind == "update" and result[0] == "ok":
                try:
                    losses = run_updates(agent, (to_tensors(b) for b in rest[0]))
                    result = ("ok", (agent.policy_state(), agent.updates, losses))
                except NanLoss as e:
                    result = ("nan", e.args[0])
            elif kind == "wait":
                conn.send(result)
            elif kind == "state":
                conn.send(("ok", to_arrays(agent.state_dict())) if result[0] == "ok" else result)
        except Exception as e:  # noqa: BLE001 - the parent raises it as a TwinError
            result = ("error", f"{type(e).__name__}: {str(e)[:200]}")
            if kind in ("wait", "state"):
                with contextlib.suppress(OSError):
                    conn.send(result)


if __name__ == "__main__":
    _serve(Connection(int(sys.argv[1])))
