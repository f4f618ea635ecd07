"""UavCoverageEnv: one agent per UAV over a replayed traffic window (PettingZoo ParallelEnv).

Step semantics ("move, then serve"): the actions at decision step k fly every UAV its leg
p_k -> p_{k+1}; the clock advances one decision interval; users are associated at t_{k+1}
(best in-range SNR, bandwidth shared by load) and the URLLC users' coverage over the coming
interval is verified from the UAVs' new waypoints (Algorithm 1 in ``coverage="pis"`` mode, a LoS
check at the instant in ``"snapshot"`` mode). The reward R = omega . Phi of those terms is every
agent's reward (a cooperative game); ``infos[agent]["phi"]`` carries the (5,) Phi vector.

Observations and the global state: :mod:`twin.planning.observations`; actions:
:mod:`twin.planning.actions`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from twin.coverage.check import CoverageCheck
from twin.coverage.estimators import Estimate
from twin.coverage.qpred import q_pred_source
from twin.errors import TwinError
from twin.planning import TERMS, PlanningConfig
from twin.planning import observations as obs_blocks
from twin.planning import reward as rw
from twin.planning.actions import action_type, ball_to_cube, cube_to_ball  # noqa: F401 (re-exported)
from twin.planning.energy import step_energy_j
from twin.planning.observations import PROBE_BEARINGS, PROBE_SCALE, PROBES  # noqa: F401
from twin.planning.placement import segments_clear
from twin.planning.world import Move, UavWorld, Users
from twin.radio.channel import Channel

_NEW = object()
"""``_serve``'s default: advance the q_pred source to the current sample."""


@dataclass(frozen=True)
class Service:
    """The network at one decision instant (n served users, m UAVs)."""

    users: Users
    uav: np.ndarray  # (n,) int serving UAV, -1 = none
    rate_bps: np.ndarray  # (n,) load-shared rate [bit/s]
    snr_db: np.ndarray  # (n,) serving-link SNR [dB] (-inf unserved)
    los: np.ndarray  # (n,) bool: LoS to the serving UAV at the instant
    covered: np.ndarray  # (n,) bool: served, LoS and SNR >= snr_min_db
    q_u: np.ndarray  # (k,) bool for the k URLLC users: Algorithm 1's Q_u (or snapshot)
    load: np.ndarray  # (m,) int
    rays: int  # LoS rays spent on coverage verification
    checked: np.ndarray  # (c,) int: the served URLLC users (rows of ``users``) in the check's order
    check: Estimate  # their coverage check (c rows): P_f, std. error, Q_u, the draws and their LoS


class UavCoverageEnv(ParallelEnv):
    """The multi-UAV coverage game on a scenario (module doc for spaces and semantics).

    Args:
        scenario: a loaded :class:`twin.scenario.Scenario`.
        config: planning config (default: the defaults).
        split: "train" or "eval" traffic windows.
        coverage: the Phi_cov check: "pis" (Algorithm 1 over the decision interval) | "fa"
            (failure-aware IS over the interval's disc, guided by the coarse shadows) | "snapshot"
            (LoS at the decision instant only); a run's algorithm picks it
            (:func:`twin.planning.algos.make_env`).
    """

    metadata = {"name": "uav_coverage_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, scenario: Any, config: PlanningConfig | None = None, split: str = "train",
                 coverage: str = "pis", render_mode: str | None = None) -> None:
        self.config = config or scenario.config.planning
        self.scenario = scenario
        self.render_mode = render_mode
        self.world = UavWorld(scenario, self.config, split)
        self.channel = Channel(scenario.config.radio)
        self.snr_max_db = self.channel.snr_max_db(self.world.h_min)
        mode = coverage
        if mode == "snapshot":
            self.pis_estimator, q_pred = "none", None
        else:  # fa needs the users' mobility discs only: constant velocity gives them
            self.pis_estimator, q_pred = q_pred_source(scenario, self.config.pis_estimator if mode == "pis"
                                                       else "builtin", self.world.stride)
            if mode != "pis":
                self.pis_estimator = "none"
        """The q_pred engine that runs: mdn | builtin | coverage (none outside pis mode)."""
        self._pis_mdn = 1.0 if self.pis_estimator == "mdn" else 0.0
        """``info["pis_mdn"]``: 1.0 when q_pred is the LSTM-MDN (infos hold numbers only, so that RL
        libraries' PettingZoo wrappers can stack them; the engine's name is ``pis_estimator``)."""
        coarse = None
        if mode == "fa":
            from twin.coverage.guide import CoarseCity

            coarse = CoarseCity.of(scenario)
        street = None
        if mode in ("pis", "fa") and scenario.config.coverage.region == "street":
            from twin.coverage.street import StreetMask

            street = StreetMask.of(scenario)
        self.coverage = CoverageCheck(self.world.los, scenario.config.coverage, self.world.user_height,
                                      mode, q_pred=q_pred, coarse=coarse, street=street,
                                      allocation="fixed" if self.pis_estimator == "builtin" else "random")
        """The coverage check of every step (:class:`twin.coverage.check.CoverageCheck`)."""
        m = self.world.n_uavs
        self.possible_agents = [f"uav_{i}" for i in range(m)]
        self.agents: list[str] = []
        S = self.config.state_cells
        self.obs_dim = obs_blocks.obs_dim(self.config, m)
        self._ahead = obs_blocks.AheadSensor(self) if self.config.observe_ahead else None
        self.ahead_layout = obs_blocks.ahead_layout(self)
        self.scoring_layout = obs_blocks.scoring_layout(self)
        """The candidates a scoring actor picks from (:func:`twin.planning.observations.scoring_layout`)."""
        self.actions = action_type(self)
        """What an action means (:func:`twin.planning.actions.action_type` of ``config.action``)."""
        self.state_dim = 3 * m + 3 * S * S + m + 1 + 5
        self.state_space = gymnasium.spaces.Box(-1.0, 1.0, (self.state_dim,), np.float32)
        self.observation_spaces = {a: gymnasium.spaces.Box(-1.0, 1.0, (self.obs_dim,), np.float32)
                                   for a in self.possible_agents}
        self.action_spaces = {a: gymnasium.spaces.Box(-1.0, 1.0, (3,), np.float32) for a in self.possible_agents}
        self.omega = np.asarray(self.config.fixed_weights, dtype=np.float64)
        self._seed_streams(0)  # reset(seed=...) reseeds them
        self._service: Service | None = None
        self._uncovered = np.zeros(0, dtype=bool)
        self._before: tuple | None = None  # poses and draw streams before the last step (what_if)
        self._prediction: Any = None  # the q_pred of the current sample (what_if)

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """Box(-1, 1, (obs_dim,)) float32; the same object on every call."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """Box(-1, 1, (3,)) float32: (dx, dy, dz) as a fraction of v_max * Delta t, through
        ``planning.action``'s map; see :meth:`displacement`."""
        return self.action_spaces[agent]

    # ------------------------------------------------------------------ API
    def set_weights(self, omega: np.ndarray) -> None:
        """Reward weights (5,) on the simplex for the following steps (the WeightNet's output);
        ``reset`` restores the reference weights. Observations built after the call carry them."""
        w = np.asarray(omega, dtype=np.float64).reshape(5)
        self.omega = w / w.sum()

    def displacement(self, actions: np.ndarray) -> np.ndarray:
        """(m, 3) displacement actions (the world's dp / (v_max Delta t)) for env ``actions`` (m, 3):
        ``planning.action``'s map (:mod:`twin.planning.actions`)."""
        return self.actions.displacement(actions)

    def action_toward(self, target: np.ndarray) -> np.ndarray:
        """(m, 3) env actions flying every UAV straight towards ``target`` (m, 3) [m] (at most v_max)."""
        return self.actions.toward(target)

    def _hold(self) -> np.ndarray:
        """The action of an agent missing from ``step``'s dict: stay."""
        return self.actions.hold()

    def observations(self) -> dict[str, np.ndarray]:
        """The agents' observations at the current decision instant (as ``reset``/``step`` return)."""
        return obs_blocks.observations(self)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """New window and poses. ``options={"start": sample}`` picks the window (evaluation)."""
        if seed is not None:
            self._seed_streams(seed)
        self.world.reset(self._rng_window, start=(options or {}).get("start"))
        self.omega = np.asarray(self.config.fixed_weights, dtype=np.float64)
        self.coverage.reset()
        self._before = None
        self.agents = list(self.possible_agents)
        self._service = self._serve()
        m = self.world.n_uavs
        still = Move(dp=np.zeros((m, 3)), blocked=np.zeros(m, dtype=bool), detoured=np.zeros(m, dtype=bool),
                     flown_m=np.zeros(m), commanded_m=np.zeros(m))
        phi, metrics = self._terms(self._service, still)  # the same keys as step's infos (RL wrappers
        info = {"phi": phi, **metrics}                    # build their specs from reset's)
        return obs_blocks.observations(self), {a: dict(info) for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        a = np.stack([np.asarray(actions.get(ag, self._hold()), dtype=np.float64).reshape(3)
                      for ag in self.possible_agents])
        self._before = (self.world.pos, self._rng_channel.bit_generator.state, self._rng_cover.bit_generator.state)
        move = self.world.move(self.displacement(a))
        svc = self._serve()
        self._service = svc
        phi, metrics = self._terms(svc, move)
        r = float(self.omega @ phi)
        done = self.world.k >= self.config.episode_steps
        obs = obs_blocks.observations(self)
        info = {"phi": phi, **metrics}
        agents = self.agents
        rewards = {ag: r for ag in agents}
        terms = {ag: False for ag in agents}
        truncs = {ag: done for ag in agents}
        infos = {ag: dict(info) for ag in agents}
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def what_if(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The last step taken again with the joint ``actions`` (m, 3) instead, from the same poses:
        (observations (m, obs_dim), state (state_dim,), Phi (5,)) after it. The users move as they
        did (the traffic is replayed; it does not depend on the UAVs), their q_pred is the real
        step's, the channel and coverage draws are the real step's (the same action gives the same
        transition; other actions are compared under common random numbers), and the env is left
        exactly as the real step left it: a counterfactual transition for the learners
        (``planning.training.counterfactuals``) that does not change the episode."""
        if self._before is None:
            raise TwinError("what_if replays the last step; call step first")
        w = self.world
        a = np.asarray(actions, dtype=np.float64).reshape(w.n_uavs, 3)
        after = (w.pos, w.k, self._service, self._rng_channel.bit_generator.state, self._rng_cover.bit_generator.state)
        try:
            w.pos, w.k = self._before[0], w.k - 1
            self._rng_channel.bit_generator.state, self._rng_cover.bit_generator.state = self._before[1:]
            move = w.move(self.displacement(a))
            self._service = self._serve(prediction=self._prediction)
            phi, _ = self._terms(self._service, move)
            obs = np.stack(list(obs_blocks.observations(self).values()))
            state = self.state()
        finally:
            w.pos, w.k, self._service = after[:3]
            self._rng_channel.bit_generator.state, self._rng_cover.bit_generator.state = after[3:]
        return obs, state, phi

    def state(self) -> np.ndarray:
        """(state_dim,) float32 global state for the centralised critics (:func:`twin.planning.observations.global_state`)."""
        return obs_blocks.global_state(self)

    @property
    def service(self) -> Service:
        """The network at the current decision instant (after the last reset or step)."""
        return self._service

    def render(self) -> None:
        return None

    def close(self) -> None:
        return None

    # ------------------------------------------------------------------ internals
    def _seed_streams(self, seed: int) -> None:
        """Three independent generators from ``seed``: the traffic window and poses, the channel's
        fading, the coverage check's draws."""
        streams = np.random.SeedSequence(seed).spawn(3)
        self._rng_window, self._rng_channel, self._rng_cover = (np.random.default_rng(s) for s in streams)

    def _serve(self, prediction: Any = _NEW) -> Service:
        """Associate and check the users at the current sample; ``prediction`` is their q_pred
        when it is already known (:meth:`what_if`), else the q_pred source advances to it."""
        w = self.world
        users = w.users()
        n = len(users.index)
        # q_pred: every URLLC user present moves on one decision step (served or not)
        pred = self.coverage.predict(w.sample, users.index[users.urllc]) if prediction is _NEW else prediction
        self._prediction = pred
        if n == 0:
            e = np.zeros(0)
            none = np.zeros(0, dtype=np.int64)
            return Service(users, e.astype(int), e, e, e.astype(bool), e.astype(bool), e.astype(bool),
                           np.zeros(w.n_uavs, dtype=int), 0, none,
                           self.coverage(np.zeros((0, 2)), np.zeros((0, 3)), self._rng_cover))
        # LoS only where it matters: links within range (the others cannot be associated)
        dist = np.sqrt(((users.xyz[:, None, :] - w.pos[None, :, :]) ** 2).sum(-1))
        in_range = dist <= self.channel.radio.range_m
        ui, uj = np.nonzero(in_range)
        los = np.zeros_like(in_range)
        los[ui, uj] = segments_clear(w.los, users.xyz[ui], w.pos[uj])
        snr = self.channel.snr_db(users.xyz, w.pos, los, rng=self._rng_channel)
        assoc = self.channel.associate(snr, in_range)
        served = assoc.uav >= 0
        serving = np.maximum(assoc.uav, 0)
        los_now = served & los[np.arange(n), serving]
        covered = los_now & (assoc.snr_db >= self.config.snr_min_db)
        ur = np.flatnonzero(users.urllc & served)
        order = ur[np.argsort(serving[ur], kind="stable")]  # group rays by UAV
        rows = (np.cumsum(users.urllc) - 1)[order]  # user -> row of the URLLC predictions
        check = self.coverage(users.xyz[order, :2], w.pos[serving[order]], self._rng_cover,
                              prediction=pred.take(rows) if pred is not None else None, los_now=los_now[order])
        q_all = np.zeros(n, dtype=bool)
        q_all[order] = check.q_u
        q_u = q_all[users.urllc]
        return Service(users, assoc.uav, assoc.rate_bps, assoc.snr_db, los_now, covered, q_u, assoc.load,
                       check.total_rays, order, check)

    def _terms(self, svc: Service, move: Move) -> tuple[np.ndarray, dict[str, Any]]:
        w, c = self.world, self.config
        served = svc.uav >= 0
        phi = np.array([
            rw.phi_thr(svc.snr_db[served], len(svc.users.index), self.snr_max_db),
            rw.phi_cov(svc.q_u),
            rw.phi_bal(self._covered_load(svc)),
            rw.phi_energy(np.maximum(move.flown_m, move.commanded_m), w.v_max, w.dt_s),  # the longer of leg and path
            rw.phi_coll(w.pos, c.d_shift_m, c.k_scale_m),
        ])
        u = svc.users.urllc
        metrics = {
            "throughput_mbps": float(svc.rate_bps.sum() / 1e6),
            "urllc_cr": float(svc.covered[u].mean() * 100.0) if u.any() else 100.0,
            "embb_cr": float(svc.covered[~u].mean() * 100.0) if (~u).any() else 100.0,
            "q_u_rate": float(svc.q_u.mean() * 100.0) if len(svc.q_u) else 100.0,
            "energy_j": float(step_energy_j(move.dp, w.dt_s).sum()),
            "jain": rw.jain(svc.rate_bps),
            "blocked": int(move.blocked.sum()),
            "detoured": int(move.detoured.sum()),
            "rays": svc.rays,
            "pis_mdn": self._pis_mdn,
        }
        return phi, metrics

    def _probes(self) -> np.ndarray:
        """The LoS probes of every UAV (:func:`twin.planning.observations.probes`)."""
        return obs_blocks.probes(self)

    def _walls(self) -> np.ndarray:
        """Every UAV's distance to the flight box's walls (:func:`twin.planning.observations.walls`)."""
        return obs_blocks.walls(self)

    def _covered_load(self, svc: Service) -> np.ndarray:
        """(m,) users each UAV covers (served with LoS and SNR >= snr_min_db): Phi_bal's loads."""
        return np.bincount(svc.uav[svc.covered], minlength=self.world.n_uavs)



__all__ = ["TERMS", "UavCoverageEnv", "Service", "segments_clear"]
