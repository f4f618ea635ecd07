"""Typed, validated scenario configuration read from TOML.

Every field carries its unit in its name or metadata and a valid range. A bad value fails when
the file is read, naming the key, the value and the allowed range. Unknown keys are errors:
a config never silently drops what the user wrote.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twin.errors import TwinError, shown
from twin.sumo_tools import sumo_home
from twin.tomlfile import read_toml

SEED_MAX = 2**31 - 1  # the largest seed anywhere in twin (scenario seed, --seed flags)

# Work a scenario may ask of a build (docs/TRAFFIC.md, "Limits"): with SUMO's ~0.1 MB per person or
# vehicle alive, ~80 B per recorded sample and ~20 kB per building lot, each bound at its maximum
# stays within a 24 GB machine; the largest shipped scenario (metropolis) asks for under 10 % of each.
MAX_TRIPS = 100_000  # trips generated over warm-up + duration, pedestrians and vehicles together
MAX_SIM_STEPS = 200_000  # simulated SUMO steps, (warmup_s + duration_s) / step_s
MAX_SAMPLES = 100_000_000  # recorded (user, step) samples; checked while SUMO runs
MAX_LOTS = 250_000  # generated building lots, blocks_x * blocks_y * lots_x * lots_y


def _f(default: Any, doc: str, *, lo: float | None = None, hi: float | None = None,
       lo_open: bool = False, choices: tuple | None = None) -> Any:
    """A config field with its documentation and validity range."""
    meta = {"doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class NetworkConfig:
    """How the road network is made (netgenerate) or read (an existing .net.xml)."""

    source: str = _f("grid", "grid | spider | random | file (a .net.xml) | osm (an .osm / .osm.pbf extract)",
                     choices=("grid", "spider", "random", "file", "osm"))
    file: str = _f("", "the .net.xml (source = 'file') or OSM extract (source = 'osm'); relative to the scenario "
                       "file, or 'sumo:<path>' inside SUMO_HOME, or 'assets:<path>' inside twin's assets")
    bbox: list = _f([], "osm: crop to [west, south, east, north] in degrees (empty = whole file)", choices=None)
    width_m: float = _f(1500.0, "grid extent in x [m]", lo=0.0, lo_open=True, hi=25_000.0)
    height_m: float = _f(1500.0, "grid extent in y [m]", lo=0.0, lo_open=True, hi=25_000.0)
    blocks_x: int = _f(8, "number of blocks along x (grid: junctions = blocks + 1)", lo=1, hi=200)
    blocks_y: int = _f(8, "number of blocks along y", lo=1, hi=200)
    lanes: int = _f(2, "car lanes per direction", lo=1, hi=6)
    speed_mps: float = _f(13.89, "road speed limit [m/s]", lo=0.0, lo_open=True, hi=70.0)
    spider_arms: int = _f(8, "spider: number of arms", lo=3, hi=64)
    spider_circles: int = _f(6, "spider: number of circles", lo=1, hi=64)
    random_iterations: int = _f(60, "random: netgenerate --rand.iterations", lo=1, hi=10000)


@dataclass(frozen=True)
class BuildingsConfig:
    """City blocks between the roads, shrunk by a setback, split into lots and extruded."""

    source: str = _f("blocks", "blocks (lots in the faces between roads) | osm (the extract's building "
                               "footprints; needs network.source = 'osm')", choices=("blocks", "osm"))
    storey_m: float = _f(3.0, "osm: height per building:levels when no height tag [m]", lo=0.0, lo_open=True, hi=20.0)
    setback_m: float = _f(6.0, "distance from the block edge (road + sidewalk) to the facade [m]", lo=0.0, hi=100.0)
    lots_x: int = _f(2, "lots per block along x", lo=1, hi=20)
    lots_y: int = _f(2, "lots per block along y", lo=1, hi=20)
    lot_gap_m: float = _f(8.0, "gap between neighbouring lots of one block [m]", lo=0.0, hi=100.0)
    min_area_m2: float = _f(50.0, "footprints smaller than this are dropped [m^2]", lo=0.0, hi=1e6)
    height_min_m: float = _f(20.0, "lowest building [m]", lo=0.0, lo_open=True, hi=1000.0)
    height_max_m: float = _f(80.0, "tallest building [m]", lo=0.0, lo_open=True, hi=1000.0)
    height_distribution: str = _f("uniform", "uniform | lognormal (clipped to [min, max])",
                                  choices=("uniform", "lognormal"))
    keep_fraction: float = _f(1.0, "share of lots that get a building (the rest stay open) [0-1]", lo=0.0, hi=1.0)


@dataclass(frozen=True)
class DemandConfig:
    """SUMO demand: pedestrian and vehicle trips, generated from the seed or read from files."""

    source: str = _f("random", "random (randomTrips.py from the seed) | files (the route/trip files below)",
                     choices=("random", "files"))
    files: list = _f([], "files: SUMO route/trip files (same path rules as network.file)")
    additional: list = _f([], "files: SUMO additional files, e.g. vType definitions")
    begin_s: float = _f(0.0, "simulation clock at the start (files: e.g. 54000 for 15:00) [s]", lo=0.0, hi=1e7)
    duration_s: float = _f(1800.0, "recorded traffic duration [s]", lo=0.0, lo_open=True, hi=86400.0)
    warmup_s: float = _f(300.0, "simulated before recording so that the streets are full [s]", lo=0.0, hi=86400.0)
    step_s: float = _f(1.0, "SUMO step length = trajectory sample period [s]", lo=0.01, hi=10.0)
    pedestrian_period_s: float = _f(0.6, "one new pedestrian trip every this many seconds [s]", lo=0.01,
                                   hi=86400.0)
    vehicle_period_s: float = _f(1.5, "one new vehicle trip every this many seconds [s]", lo=0.01, hi=86400.0)
    min_trip_m: float = _f(300.0, "shortest straight-line trip [m]", lo=0.0, hi=100_000.0)
    pedestrians: bool = _f(True, "generate pedestrian trips")
    vehicles: bool = _f(True, "generate vehicle trips")
    pedestrian_model: str = _f("striping", "SUMO's --pedestrian.model: striping (pedestrians keep stripes on "
                                           "sidewalks and queue at crossings; jams in crowds) | nonInteracting "
                                           "(each walks at its own speed, passing through others; ~10x faster "
                                           "for crowds); see docs/TRAFFIC.md", choices=("striping", "nonInteracting"))
    pedestrian_router: str = _f("duarouter", "how random pedestrian trips are routed: duarouter (randomTrips.py "
                                             "and SUMO's intermodal router, ~10 ms per person on a 25 x 25-block "
                                             "grid) | twin (drawn by randomTrips.py's rules and routed on the "
                                             "sidewalk graph in-process, ~1 ms per person; for crowds and large "
                                             "cities); see docs/TRAFFIC.md", choices=("duarouter", "twin"))


@dataclass(frozen=True)
class UsersConfig:
    """Which SUMO users are served, and in which class (they keep it for life)."""

    urllc: int = _f(30, "URLLC users kept present at every decision step", lo=0, hi=100000)
    embb: int = _f(200, "eMBB users kept present at every decision step", lo=0, hi=100000)
    urllc_kinds: list = _f(["pedestrian", "vehicle"], "kinds eligible for URLLC")
    embb_kinds: list = _f(["pedestrian", "vehicle"], "kinds eligible for eMBB")
    min_presence_s: float = _f(20.0, "a user must stay at least this long to be picked [s]", lo=0.0, hi=86400.0)


@dataclass(frozen=True)
class UavsConfig:
    """The UAV fleet."""

    count: int = _f(5, "number of UAVs", lo=1, hi=1000)
    altitude_min_m: float = _f(22.0, "lowest flight altitude h_min [m]", lo=0.0, lo_open=True, hi=5000.0)
    altitude_max_m: float = _f(150.0, "highest flight altitude h_max [m]", lo=0.0, lo_open=True, hi=5000.0)
    max_speed_mps: float = _f(30.0, "maximum UAV speed v_max [m/s]", lo=0.0, lo_open=True, hi=200.0)
    decision_interval_s: float = _f(10.0, "decision interval Delta t [s]", lo=0.0, lo_open=True, hi=3600.0)


@dataclass(frozen=True)
class RadioConfig:
    """Channel constants (the paper's Simulation Parameters table where it gives them)."""

    carrier_ghz: float = _f(73.0, "carrier frequency [GHz]", lo=0.0, lo_open=True, hi=1000.0)
    tx_power_dbm: float = _f(30.0, "UAV transmit power P_i [dBm]", lo=-50.0, hi=60.0)
    tx_gain_dbi: float = _f(10.0, "UAV antenna gain G_i [dBi]", lo=-20.0, hi=60.0)
    rx_gain_dbi: float = _f(0.0, "user antenna gain G_j [dBi]", lo=-20.0, hi=60.0)
    bandwidth_mhz: float = _f(100.0, "bandwidth per UAV, shared equally among its users [MHz]", lo=0.0, lo_open=True,
                                hi=100_000.0)
    noise_figure_db: float = _f(7.0, "receiver noise figure [dB]", lo=0.0, hi=30.0)
    noise_psd_dbm_hz: float = _f(-174.0, "thermal noise density [dBm/Hz]", lo=-200.0, hi=-100.0)
    los_alpha_db: float = _f(69.8, "LoS path-loss intercept alpha [dB]", lo=0.0, hi=500.0)
    los_beta: float = _f(2.0, "LoS path-loss exponent beta", lo=0.0, lo_open=True, hi=10.0)
    los_sigma_db: float = _f(3.1, "LoS shadowing std [dB]", lo=0.0, hi=100.0)
    nlos_alpha_db: float = _f(86.6, "NLoS path-loss intercept [dB]", lo=0.0, hi=500.0)
    nlos_beta: float = _f(2.45, "NLoS path-loss exponent", lo=0.0, lo_open=True, hi=10.0)
    nlos_sigma_db: float = _f(8.0, "NLoS shadowing std [dB]", lo=0.0, hi=100.0)
    rician_k: float = _f(2.0, "Rician K factor under LoS (linear)", lo=0.0, hi=10_000.0)
    range_m: float = _f(300.0, "UAV communication range [m]", lo=0.0, lo_open=True, hi=100_000.0)
    user_height_m: float = _f(1.5, "antenna height of ground users [m]", lo=0.0, hi=10.0)
    shadowing: bool = _f(True, "draw log-normal shadowing")
    fading: bool = _f(True, "draw small-scale fading")


@dataclass(frozen=True)
class CoverageConfig:
    """Coverage verification (Algorithm 1)."""

    epsilon: float = _f(0.01, "Q_u = 1 when the estimated P_f < epsilon", lo=0.0, lo_open=True, hi=1.0)
    alpha: float = _f(0.6, "defensive-mixture weight of the prediction, in [0, 1)", lo=0.0, hi=0.999999)
    samples: int = _f(100, "LoS samples per user and decision step N", lo=1, hi=10_000_000)
    history: int = _f(8, "velocity samples fed to the LSTM-MDN H", lo=1, hi=1000)
    components: int = _f(5, "MDN mixture components K (with K >= 4 the last two are anchored at a left and a "
                         "right turn)", lo=1, hi=64)
    region: str = _f("street", "the mobility region C of every coverage check (the planning env's, the predictive "
                     "planner's and twin verify's): street (the disc of reach cut to the union of the walkable and "
                     "drivable areas, for every user: nobody stands inside a building) | disc (the paper's worst "
                     "case, building interiors included)",
                     choices=("street", "disc"))
    min_radius_m: float = _f(0.5, "mobility radius floor for users standing still [m]", lo=0.0, lo_open=True,
                          hi=1000.0)


@dataclass(frozen=True)
class TrainingConfig:
    """``[planning.training]``: what every learner (MADDPG, MADDPG-PIS/FA, SAC, MADDPG-BO) shares."""

    gamma: float = _f(0.95, "discount factor", lo=0.0, hi=1.0)
    tau: float = _f(0.01, "target network soft-update rate", lo=0.0, lo_open=True, hi=1.0)
    actor_lr: float = _f(1e-4, "actor learning rate", lo=0.0, lo_open=True, hi=1.0)
    critic_lr: float = _f(1e-3, "critic learning rate", lo=0.0, lo_open=True, hi=1.0)
    hidden: int = _f(128, "hidden units per layer (two layers) of actors and critics", lo=4, hi=4096)
    batch_size: int = _f(128, "minibatch size", lo=1, hi=65536)
    buffer_size: int = _f(100000, "replay ring capacity [transitions] (a teacher's DAgger "
                                      "transitions are kept beside it, for good)", lo=1, hi=10_000_000)
    warmup_steps: int = _f(1000, "uniform-random actions and no updates for this many first transitions", lo=0,
                            hi=100_000_000)
    update_every: int = _f(2, "one gradient update of every network per this many env steps (2: 0.5 updates "
                           "per step)", lo=1, hi=1000)
    updates_per_round: int = _f(1, "gradient updates of every network in each update round (one round per update_every "
                                "env steps; updates per env step = updates_per_round / update_every)", lo=1, hi=1000)
    learner: str = _f("inline", "where the update rounds run: inline (when the cadence calls for them, inside the "
                      "episode) | lagged (those an episode calls for run during the next one, on minibatches drawn "
                      "when it starts: the policy one episode behind) | process (lagged, in a second process on the "
                      "other core: the same numbers as lagged, in about half the time)",
                      choices=("inline", "lagged", "process"))
    counterfactuals: int = _f(0, "after each exploring env step, this many counterfactual steps replayed by "
                              "the twin from the same poses over the same traffic (UavCoverageEnv.what_if): in the "
                              "j-th, UAV j mod m flies a uniform action of [-1, 1]^3 (a scoring actor: a uniform pick "
                              "of its shortlisted candidates) and the others the actions they "
                              "flew; stored as one-step transitions beside the real one", lo=0, hi=64)
    grad_clip: float = _f(0.5, "max gradient norm of every actor and critic step (openai/maddpg's 0.5; 0 = off)",
                          lo=0.0, hi=1e6)
    device: str = _f("cpu", "where the networks train: cpu | cuda | auto (CUDA when torch sees a GPU); cpu by "
                     "default because CUDA does not give CPU's numbers bit for bit (twin.planning.device)",
                     choices=("cpu", "cuda", "auto"))


@dataclass(frozen=True)
class MaddpgConfig:
    """``[planning.maddpg]``: MADDPG's own keys (MADDPG-PIS, MADDPG-FA and MADDPG-BO's trials too)."""

    actor: str = _f("mlp", "the actor: mlp (two ReLU layers, tanh) | scores (one score per candidate pose, the "
                    "best candidate's action taken, twin.planning.scoring: the look-ahead sensor's candidates "
                    "with observe_ahead, else the LoS probes' (here and 8 bearings, at h_max); untrained, it "
                    "plays the look-ahead rule or the probe rule)", choices=("mlp", "scores"))
    policy_delay: int = _f(2, "actor and target updates every this many critic updates (TD3)", lo=1, hi=100)
    critic_init: str = _f("default", "where the critics' values start: default (PyTorch's initialisation, "
                          "near 0) | return (at the first update each critic's output is shifted so that its mean "
                          "over the minibatch is the minibatch's stationary per-term return, Phi_n / (1 - gamma^n))",
                          choices=("default", "return"))
    teacher: str = _f("none", "distil a planner into the shared actor: none | predictive | "
                      "predictive-snapshot | oracle | probe (DAgger for teacher_episodes episodes: every transition "
                      "labelled with the teacher's action at its state, the behaviour the teacher's action with a "
                      "probability falling from 1 to 0 over the phase, else the student's; then RL fine-tuning with "
                      "the labelled transitions kept for good beside the replay ring and the TD3+BC actor loss)",
                      choices=("none", "predictive", "predictive-snapshot", "oracle", "probe", "ahead"))
    teacher_episodes: int = _f(200, "DAgger episodes with a teacher (labels and mixed behaviour)", lo=1,
                                hi=10_000_000)
    teacher_bc: float = _f(1.0, "with a teacher: weight of the behaviour-cloning term mean |mu(o_i) - "
                           "a_teacher|^2 (over the labelled transitions of a minibatch)", lo=0.0, hi=1e6)
    teacher_alpha: float = _f(2.5, "with a teacher: TD3+BC's alpha: the Q term of the actor loss is scaled "
                              "by alpha / mean |omega . Q| of the minibatch (0 = behaviour cloning only)", lo=0.0,
                              hi=1e6)
    critic_warmup_updates: int = _f(500, "critic-only updates before the actor's first step (an untrained "
                                    "critic's slope would steer the actor, at Adam's full step size)", lo=0,
                                    hi=100_000_000)
    target_noise: float = _f(0.2, "std of the target-policy smoothing noise (TD3; 0 = off)", lo=0.0, hi=2.0)
    target_noise_clip: float = _f(0.5, "the smoothing noise is clipped to +-this", lo=0.0, hi=2.0)
    preact_penalty: float = _f(1e-3, "actor loss + this * mean(pre-tanh action^2): keeps the tanh out of "
                               "saturation (openai/maddpg's 1e-3)", lo=0.0, hi=10.0)
    noise_start: float = _f(0.15, "Gaussian exploration std at episode 1 (fraction of the action bound)", lo=0.0,
                         hi=10.0)
    noise_end: float = _f(0.02, "exploration std after the decay", lo=0.0, hi=10.0)
    noise_decay_episodes: int = _f(1000, "episodes of linear noise decay", lo=1, hi=10_000_000)


@dataclass(frozen=True)
class SacConfig:
    """``[planning.sac]``: SAC's own keys."""

    alpha_lr: float = _f(1e-3, "entropy-temperature learning rate", lo=0.0, lo_open=True, hi=1.0)
    alpha_init: float = _f(0.05, "initial entropy temperature (rewards are ~0.3 per step: 1 would drown "
                               "them)", lo=0.0, lo_open=True, hi=10.0)
    target_entropy: float = _f(-1.0, "target entropy per action dimension (x the joint action size)",
                                   lo=-10.0, hi=10.0)


@dataclass(frozen=True)
class BoConfig:
    """``[planning.bo]``: MADDPG-BO's search."""

    trials: int = _f(6, "Bayesian-optimisation trials", lo=1, hi=1000)
    episodes: int = _f(40, "training episodes per trial (more than the warm-up)", lo=1, hi=100000)
    eval_episodes: int = _f(3, "held-out validation windows scoring each trial (deterministic "
                               "policy)", lo=1, hi=1000)


@dataclass(frozen=True)
class PlanningConfig:
    """``[planning]``: episodes, observation, action and reward, and one sub-table per owner of the
    learners' keys (:data:`PLANNING_SECTIONS`)."""

    episode_steps: int = _f(25, "decision steps per episode (25 x 10 s = 250 s of traffic)", lo=1, hi=100000)
    train_fraction: float = _f(0.75, "first share of the recorded traffic used for training windows; "
                               "evaluation windows lie in the rest [0-1]", lo=0.0, lo_open=True, hi=0.95)
    pis_estimator: str = _f("auto", "PIS q_pred: auto (mdn when <bundle>/predictor.pt loads for the scenario, "
                            "else builtin) | mdn (the trained LSTM-MDN) | builtin (a constant-velocity Gaussian, the draws "
                            "allocated to the mixture's parts in fixed shares) | coverage (the same Gaussian, each "
                            "draw's part picked at random); all three through twin.coverage.estimators.pis",
                            choices=("auto", "mdn", "builtin", "coverage"))
    action: str = _f("delta", "what an action in [-1, 1]^3 means: delta (the paper's displacement dp = a v_max "
                     "Delta t, its norm clipped to v_max Delta t) | ball (a displacement too, the cube [-1, 1]^3 "
                     "mapped radially onto the ball: dp = a max_i |a_i| / |a| v_max Delta t, so the speed is "
                     "max_i |a_i| and no action flies as far as a smaller one)", choices=("delta", "ball"))
    observe_probes: bool = _f(True, "observation: LoS probes, the twin's ray casting as a sensor: at the UAV, at "
                              "probe_m along 8 bearings and above it at h_max, the URLLC users in range with LoS "
                              "there that no other UAV covers")
    observe_walls: bool = _f(False, "observation: the distance from the UAV to each of the flight box's four side "
                             "walls over one step's reach (v_max dt), clipped to 1: egocentric, so a policy can "
                             "tell a wall it would push into from open air without seeing its absolute x, y")
    observe_ahead: bool = _f(False, "observation: the look-ahead sensor: on each of the UAV's candidate poses (the "
                             "oracle's grid of targets one step reaches), the share of the URLLC users whose predicted position at the "
                             "next decision (q_pred's mean) it reaches with LoS and no other UAV reaches from its place in "
                             "the twin's placement (greedy, then best responses)")
    probe_m: float = _f(150.0, "LoS probe distance from the UAV [m]", lo=0.0, hi=100_000.0)
    near_users: int = _f(4, "observation: the K nearest URLLC users of each UAV (offset, whether it or another "
                         "UAV covers them)", lo=0, hi=64)
    state_cells: int = _f(6, "global-state density grid: cells per side (over the whole area)", lo=1, hi=64)
    building_clearance_m: float = _f(5.0, "a UAV keeps at least this far above any roof below it [m]", lo=0.0,
                                   hi=1000.0)
    snr_min_db: float = _f(0.0, "a served user counts as covered when its LoS link has at least this SNR [dB]",
                           lo=-50.0, hi=60.0)
    dense_substeps: int = _f(4, "coverage_gap: points per trajectory sample along the true path", lo=1, hi=100)
    # reward
    weights: str = _f("adaptive", "reward weights: adaptive (WeightNet) | fixed", choices=("adaptive", "fixed"))
    w_thr: float = _f(0.3, "fixed weight (and reference utility weight) of Phi_thr", lo=0.0, hi=1e6)
    w_cov: float = _f(0.4, "fixed weight of Phi_cov", lo=0.0, hi=1e6)
    w_bal: float = _f(0.1, "fixed weight of Phi_bal", lo=0.0, hi=1e6)
    w_energy: float = _f(0.1, "fixed weight of Phi_energy", lo=0.0, hi=1e6)
    w_coll: float = _f(0.1, "fixed weight of Phi_coll", lo=0.0, hi=1e6)
    d_shift_m: float = _f(20.0, "Phi_coll: a UAV pair closer than d_shift costs the full penalty [m]", lo=0.0, hi=100_000.0)
    k_scale_m: float = _f(30.0, "Phi_coll: decay length k_scale of the penalty beyond d_shift [m]", lo=0.0,
                          lo_open=True, hi=100_000.0)
    weight_lr: float = _f(3e-3, "WeightNet learning rate", lo=0.0, lo_open=True, hi=1.0)
    weight_sigma: float = _f(0.5, "WeightNet exploration: std of the Gaussian on its logits", lo=0.0, lo_open=True,
                           hi=100.0)
    weight_prior: float = _f(0.1, "WeightNet: strength of an L2 pull of its (centred) mean logits towards the fixed "
                             "weights' (a Gaussian prior; 0 = none, the paper's WeightNet: the REINFORCE noise then "
                             "walks omega to a face of the simplex on long runs)", lo=0.0, hi=1e6)
    checkpoint_every: int = _f(1, "write a checkpoint every this many episodes", lo=1, hi=10_000_000)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    maddpg: MaddpgConfig = field(default_factory=MaddpgConfig)
    sac: SacConfig = field(default_factory=SacConfig)
    bo: BoConfig = field(default_factory=BoConfig)

    @property
    def fixed_weights(self) -> tuple[float, float, float, float, float]:
        """(5,) fixed weights normalised to sum to 1 (order of :data:`TERMS`)."""
        w = (self.w_thr, self.w_cov, self.w_bal, self.w_energy, self.w_coll)
        s = sum(w)
        return tuple(x / s for x in w)  # type: ignore[return-value]


@dataclass(frozen=True)
class ScenarioConfig:
    """A whole scenario: one TOML file."""

    name: str = _f("scenario", "scenario name")
    seed: int = _f(0, "master seed: SUMO, demand, buildings and users all derive from it", lo=0, hi=SEED_MAX)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    buildings: BuildingsConfig = field(default_factory=BuildingsConfig)
    demand: DemandConfig = field(default_factory=DemandConfig)
    users: UsersConfig = field(default_factory=UsersConfig)
    uavs: UavsConfig = field(default_factory=UavsConfig)
    radio: RadioConfig = field(default_factory=RadioConfig)
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    source_dir: str = field(default="", metadata={"internal": True})

    # ------------------------------------------------------------------ derived
    def build_hash(self) -> str:
        """Hash of what the bundle depends on (not the radio/coverage sections)."""
        d = to_dict(self)
        for k in ("radio", "coverage", "uavs", "planning", "name", "source_dir"):
            d.pop(k, None)
        if d["demand"]["pedestrian_model"] == "striping":  # SUMO's default: the hash of every earlier config
            del d["demand"]["pedestrian_model"]
        if d["demand"]["pedestrian_router"] == "duarouter":  # likewise
            del d["demand"]["pedestrian_router"]
        refs = ([self.network.file] if self.network.source in ("file", "osm") else [])
        if self.demand.source == "files":
            refs += list(self.demand.files) + list(self.demand.additional)
        d["file_sha"] = {}
        for ref in refs:
            p = resolve_path(ref, self.source_dir)
            d["file_sha"][ref] = _sha256_file(p) if p.is_file() else ""
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
NAME_RULE = "use letters, digits, '_', '-' or '.' (at most 64, starting with a letter or digit)"


def check_name(name: Any, where: str) -> str:
    """A scenario name as a safe slug: it becomes a folder name in the bundle cache."""
    if not isinstance(name, str):
        raise TwinError(f"{where}: expected a string, got {shown(name)}; write it in quotes")
    if not NAME_RE.match(name):
        raise TwinError(f"{where} = {shown(name, 40)} is not a valid scenario name; {NAME_RULE}")
    return name


def _sha256_file(p: Path) -> str:
    """SHA-256 of a file read in 1 MiB chunks (OSM extracts can be hundreds of MB)."""
    h = hashlib.sha256()
    with open(p, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def resolve_path(ref: str, source_dir: str) -> Path:
    """A file named in a scenario: 'sumo:<p>' inside SUMO_HOME, 'assets:<p>' in twin's assets,
    else relative to the scenario file's folder (or absolute)."""
    if ref.startswith("sumo:"):
        return sumo_home() / ref[5:]
    if ref.startswith("assets:"):
        here = Path(__file__).resolve().parent
        for base in (here / "_bundled" / "assets", here.parent / "assets"):
            if (base / ref[7:]).exists():
                return base / ref[7:]
        return here.parent / "assets" / ref[7:]
    return Path(source_dir) / ref


PLANNING_SECTIONS = ("training", "maddpg", "sac", "bo")
"""The sub-tables of ``[planning]``: the learners' keys, by owner (twin.planning.algos says which
algorithm reads which)."""
SECTIONS = ("network", "buildings", "demand", "users", "uavs", "radio", "coverage", "planning")
_KINDS = ("pedestrian", "vehicle")


def to_dict(cfg: Any) -> dict:
    """The config as plain TOML-able data (internal fields dropped)."""
    out = {}
    for f in dataclasses.fields(cfg):
        if f.metadata.get("internal"):
            continue
        v = getattr(cfg, f.name)
        out[f.name] = to_dict(v) if dataclasses.is_dataclass(v) else v
    return out


def _check_value(where: str, f: dataclasses.Field, value: Any, hint: type) -> Any:
    origin = typing.get_origin(hint) or hint
    if hint is bool or origin is bool:
        if not isinstance(value, bool):
            raise TwinError(f"{where}: expected true or false, got {shown(value)}; write true or false")
        return value
    if hint is int or origin is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TwinError(f"{where}: expected an integer, got {shown(value)}; write a whole number")
    elif hint is float or origin is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TwinError(f"{where}: expected a number, got {shown(value)}; write a number")
        value = float(value)
        if not math.isfinite(value):
            raise TwinError(f"{where}: expected a finite number, got {shown(value)}; write a finite number")
    elif hint is str or origin is str:
        if not isinstance(value, str):
            raise TwinError(f"{where}: expected a string, got {shown(value)}; write it in quotes")
    elif origin is list:
        if not isinstance(value, list):
            raise TwinError(f"{where}: expected a list, got {shown(value)}; write it as [..., ...]")
        if f.name.endswith("_kinds"):
            bad = [v for v in value if v not in _KINDS]
            if bad:
                raise TwinError(f"{where}: unknown kind {shown(bad[0])}; use any of {list(_KINDS)}")
        elif f.name == "bbox":
            ok = len(value) in (0, 4) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            if not ok:
                raise TwinError(f"{where}: expected [west, south, east, north] in degrees, got {shown(value)}; give four numbers")
            if value and not (-180 <= value[0] < value[2] <= 180 and -90 <= value[1] < value[3] <= 90):
                raise TwinError(f"{where} = {shown(value)} is an empty or invalid box; give west < east and south < north")
            return [float(v) for v in value]
        elif not all(isinstance(v, str) for v in value):
            raise TwinError(f"{where}: expected a list of strings, got {shown(value)}; quote each entry")
        return list(value)
    m = f.metadata
    if m.get("choices") and value not in m["choices"]:
        raise TwinError(f"{where}: {shown(value)} is not one of {list(m['choices'])}; use one of those")
    lo, hi = m.get("lo"), m.get("hi")
    if lo is not None and (value < lo or (m.get("lo_open") and value == lo)):
        rel = ">" if m.get("lo_open") else ">="
        rng = f"{rel} {lo}" + (f" and <= {hi}" if hi is not None else "")
        raise TwinError(f"{where} = {shown(value)} is out of range; use a value {rng}")
    if hi is not None and value > hi:
        raise TwinError(f"{where} = {shown(value)} is out of range; use a value <= {hi}")
    return value


def _build(cls: type, data: dict, where: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            home = [n for n, h in hints.items() if n in fields and dataclasses.is_dataclass(h)
                    and key in {f.name for f in dataclasses.fields(h)}]
            if home:  # a learner's key written flat in [planning]
                raise TwinError(f"{where}: unknown key {shown(key)}; it belongs in the sub-table "
                                f"[{where.split(': ')[-1]}.{home[0]}]")
            known = ", ".join(sorted(fields))
            raise TwinError(f"{where}: unknown key {shown(key)}; known keys here: {known}")
        at = f"{where}.{key}" if where else key
        if dataclasses.is_dataclass(hints[key]):  # a sub-table ([planning.maddpg])
            if not isinstance(value, dict):
                raise TwinError(f"{at} must be a table, got {shown(value)}; write it as a [{at.split(': ')[-1]}] "
                                "section")
            kwargs[key] = _build(hints[key], value, at)
        else:
            kwargs[key] = _check_value(at, fields[key], value, hints[key])
    return cls(**kwargs)


def from_dict(data: dict, *, origin: str = "<dict>", source_dir: str = "") -> ScenarioConfig:
    """Validate plain data (as read from TOML) into a ScenarioConfig."""
    top: dict[str, Any] = {}
    sub: dict[str, Any] = {}
    hints = typing.get_type_hints(ScenarioConfig)
    for key, value in data.items():
        if key in SECTIONS:
            if not isinstance(value, dict):
                raise TwinError(f"{origin}: [{key}] must be a table, got {shown(value)}; write it as a [{key}] section")
            sub[key] = _build(hints[key], value, f"{origin}: {key}")
        elif key in ("name", "seed"):
            top[key] = value
        else:
            raise TwinError(f"{origin}: unknown key {shown(key)}; known top-level keys: name, seed, "
                            + ", ".join(f"[{s}]" for s in SECTIONS))
    top_fields = {f.name: f for f in dataclasses.fields(ScenarioConfig)}
    for key, value in list(top.items()):
        top[key] = _check_value(f"{origin}: {key}", top_fields[key], value, hints[key])
    if "name" in top:
        check_name(top["name"], f"{origin}: name")
    cfg = ScenarioConfig(**top, **sub, source_dir=source_dir)
    _cross_check(cfg, origin)
    return cfg


def _cross_check(cfg: ScenarioConfig, origin: str) -> None:
    b, u, n = cfg.buildings, cfg.uavs, cfg.network
    if b.height_min_m > b.height_max_m:
        raise TwinError(f"{origin}: buildings.height_min_m ({b.height_min_m}) > buildings.height_max_m "
                        f"({b.height_max_m}); make the minimum <= the maximum")
    if u.altitude_min_m > u.altitude_max_m:
        raise TwinError(f"{origin}: uavs.altitude_min_m ({u.altitude_min_m}) > uavs.altitude_max_m "
                        f"({u.altitude_max_m}); make the minimum <= the maximum")
    if n.source in ("file", "osm") and not n.file:
        raise TwinError(f"{origin}: network.source = '{n.source}' needs network.file; set network.file = 'path/to/the/file'")
    if b.source == "osm" and n.source != "osm":
        raise TwinError(f"{origin}: buildings.source = 'osm' needs network.source = 'osm' (footprints come from the "
                        "extract); set both or use buildings.source = 'blocks'")
    if cfg.demand.source == "files" and not cfg.demand.files:
        raise TwinError(f"{origin}: demand.source = 'files' needs demand.files; set demand.files = ['routes.rou.xml', ...]")
    if not (cfg.demand.pedestrians or cfg.demand.vehicles):
        raise TwinError(f"{origin}: demand.pedestrians and demand.vehicles are both false; enable at least one")
    check_planning(cfg.planning, origin, "planning.")
    if cfg.demand.duration_s < cfg.demand.step_s:
        raise TwinError(f"{origin}: demand.duration_s is shorter than one demand.step_s; record at least one step")
    _check_work(cfg, origin)


def check_planning(pl: PlanningConfig, origin: str, prefix: str = "") -> None:
    """What no single key of ``[planning]`` says: some fixed weight positive, the exploration noise
    decaying. ``prefix``: how the message names the table's keys (``"planning."`` in a scenario file)."""
    if pl.w_thr + pl.w_cov + pl.w_bal + pl.w_energy + pl.w_coll <= 0:
        raise TwinError(f"{origin}: {prefix}w_thr..w_coll are all 0; give at least one a positive value")
    m = pl.maddpg
    if m.noise_end > m.noise_start:
        raise TwinError(f"{origin}: {prefix}maddpg.noise_end ({m.noise_end}) > {prefix}maddpg.noise_start "
                        f"({m.noise_start}); make the exploration noise decay")


def _check_work(cfg: ScenarioConfig, origin: str) -> None:
    """The build's size within MAX_TRIPS, MAX_SIM_STEPS and MAX_LOTS, before anything runs."""
    d, n, b = cfg.demand, cfg.network, cfg.buildings
    window = d.warmup_s + d.duration_s
    steps = window / d.step_s
    if steps > MAX_SIM_STEPS:
        raise TwinError(f"{origin}: (demand.warmup_s + demand.duration_s) / demand.step_s = {steps:.0f} SUMO steps, "
                        f"more than {MAX_SIM_STEPS}; raise demand.step_s to at least {window / MAX_SIM_STEPS:.3g} "
                        "or shorten the window")
    if d.source == "random":
        rate = d.pedestrians / d.pedestrian_period_s + d.vehicles / d.vehicle_period_s  # trips per second
        if window * rate > MAX_TRIPS:
            raise TwinError(f"{origin}: the demand asks for {window * rate:.0f} trips over warm-up and duration, more "
                            f"than {MAX_TRIPS}; raise demand.pedestrian_period_s / demand.vehicle_period_s (at least "
                            f"{window * (d.pedestrians + d.vehicles) / MAX_TRIPS:.3g} s each) or shorten the window")
    if n.source == "grid" and b.source == "blocks":
        lots = n.blocks_x * n.blocks_y * b.lots_x * b.lots_y
        if lots > MAX_LOTS:
            raise TwinError(f"{origin}: network.blocks_x * blocks_y * buildings.lots_x * lots_y = {lots} building "
                            f"lots, more than {MAX_LOTS}; use fewer blocks or lots")


def load_config(path: str | Path) -> ScenarioConfig:
    """Read and validate a scenario TOML file."""
    p = Path(path)
    if not p.is_file():
        raise TwinError(f"{p}: no such scenario file; check the path or run 'twin scenarios'")
    data = read_toml(p)
    if not data:
        raise TwinError(f"{p}: the scenario file is empty; give at least a name and a [network] section "
                        "(see scenarios/tiny.toml)")
    cfg = from_dict(data, origin=str(p), source_dir=str(p.parent.resolve()))
    if "name" not in data:
        stem = p.stem
        if not NAME_RE.match(stem):
            raise TwinError(f"{p}: the file name {stem[:40]!r} is not a valid scenario name and the file sets "
                            f"none; add name = \"...\" ({NAME_RULE})")
        cfg = dataclasses.replace(cfg, name=stem)
    return cfg


def replace(cfg: ScenarioConfig, **sections: dict) -> ScenarioConfig:
    """A copy of cfg with some section fields overridden, re-validated: replace(cfg, demand={...})."""
    d = to_dict(cfg)
    for sec, vals in sections.items():
        if sec in SECTIONS:
            d[sec].update(vals)
        else:
            d[sec] = vals
    return from_dict(d, origin=cfg.name, source_dir=cfg.source_dir)
