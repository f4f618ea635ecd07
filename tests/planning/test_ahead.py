"""The look-ahead sensor (observe_ahead), the look-ahead rule and the scoring actor (actor = scores)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tests.conftest import tiny_config
from tests.planning.test_predictive import changed_after, with_store
from twin.errors import TwinError
from twin.planning import planning_config, replace_config
from twin.planning.observations import TIE_BREAK
from twin.planning.train import Trainer, make_agent, make_env
from twin.scenario import Scenario

torch.set_num_threads(1)
CFG = planning_config(episode_steps=4, weights="fixed", train_fraction=0.5, observe_ahead=True, actor="scores",
                      hidden=16, batch_size=8, warmup_steps=4, buffer_size=1000, checkpoint_every=2,
                      noise_decay_episodes=4, critic_warmup_updates=2)


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs={"count": 2, "decision_interval_s": 2.0}), tiny_scenario.folder)


def started(scn: Scenario, cfg=CFG, algo: str = "maddpg"):
    env = make_env(scn, algo, cfg, split="eval")
    obs, _ = env.reset(seed=5, options={"start": int(env.world.eval_starts(1)[0])})
    return env, np.stack([obs[a] for a in env.possible_agents])


def test_the_sensor_counts_what_rays_say(scn: Scenario) -> None:
    """Each reading, by brute force over the users: those the pose reaches (range, a ray) that no
    other UAV reaches from its place, plus the tie-break over every user the pose reaches; each UAV's
    place reads the most of its readings (no UAV gains by moving alone)."""
    env, obs = started(scn)
    w, svc, s = env.world, env._service, env._ahead
    reading = obs[:, env.ahead_layout.start:]
    sel = np.flatnonzero(svc.users.urllc)
    assert len(sel) > 0
    mix = s.q_pred.advance(w.sample, svc.users.index[sel]).mixture
    xy = (mix.weights[:, :, None] * mix.means).sum(1)
    pts = np.column_stack([xy, np.full(len(xy), w.user_height)])
    place = s.placement
    assert (place >= 0).all()
    poses = [s.grid.poses(w.pos[i]) for i in range(w.n_uavs)]

    def reaches(p: np.ndarray, q: np.ndarray) -> bool:
        return bool(np.linalg.norm(p - q) <= s.reach_m and w.los.visible(p[None, :], q)[0])

    for i in range(w.n_uavs):
        others = [poses[j][place[j]] for j in range(w.n_uavs) if j != i]
        for k in [*range(0, len(poses[i]), 7), int(place[i])]:
            n, sure = 0, 0.0
            for p in pts:
                if not reaches(p, poses[i][k]):
                    continue
                n += not any(reaches(p, q) for q in others)
                sure += float(env.channel.los_link_probability(np.linalg.norm(p - poses[i][k]), env.config.snr_min_db))
            assert reading[i, k] == pytest.approx((n + TIE_BREAK * sure) / len(sel), abs=1e-6)
            assert int(reading[i, k] * len(sel) + 1e-9) == n  # the tie-break never adds a user
        assert reading[i, place[i]] == pytest.approx(reading[i].max(), abs=1e-6)
    assert reading.max() > 0  # the check can fail


def test_a_candidate_action_flies_to_its_pose(scn: Scenario) -> None:
    env, obs = started(scn)
    acts = env.ahead_layout.actions(obs[:, 2])
    poses = [env._ahead.grid.poses(env.world.pos[i]) for i in range(env.world.n_uavs)]
    k = np.array([5, len(poses[0]) - 1])
    env.step({a: acts[i, k[i]].astype(np.float32) for i, a in enumerate(env.possible_agents)})
    np.testing.assert_allclose(env.world.pos, np.stack([poses[i][k[i]] for i in range(len(k))]), atol=1e-3)


def test_the_rule_reads_the_sensor_whether_observed_or_not(scn: Scenario) -> None:
    env, obs = started(scn)
    bare, _ = started(scn, replace_config(CFG, observe_ahead=False, actor="mlp"), "ahead")
    a = make_agent("ahead", env, CFG, 0).act(obs, None)
    b = make_agent("ahead", bare, CFG, 0).act(None, None)
    np.testing.assert_allclose(a, b, atol=1e-6)
    reading = obs[:, env.ahead_layout.start:]
    acts = env.ahead_layout.actions(obs[:, 2])
    for i in range(len(a)):  # the rule's candidate reads the most
        k = int(np.argmin(np.abs(acts[i] - a[i]).sum(-1)))
        assert reading[i, k] == reading[i].max()


def test_the_scoring_actor_takes_a_candidate_and_lists_the_rule_first(scn: Scenario) -> None:
    env, obs = started(scn)
    agent = make_agent("maddpg", env, CFG, 0)
    a = agent.act(obs, None)
    acts = env.ahead_layout.actions(obs[:, 2])
    assert np.abs(acts - a[:, None, :]).sum(-1).min(1).max() < 1e-5
    x = agent._actor_input(torch.as_tensor(obs))
    actor = agent.actors[0]
    first = actor.candidate_actions(x, actor.shortlist(x))[:, 0].numpy()
    np.testing.assert_allclose(first, make_agent("ahead", env, CFG, 0).act(obs, None), atol=1e-6)
    # the shortlist is the head of the rule's order, exactly, over the states of a few steps
    for _ in range(3):
        x = agent._actor_input(torch.as_tensor(obs))
        order = env.ahead_layout.order(obs[:, env.ahead_layout.start:], obs[:, 2])
        np.testing.assert_array_equal(actor.shortlist(x).numpy(), order[:, :actor.shortlist(x).shape[-1]])
        a = agent.act(obs, None)
        nxt, *_ = env.step({ag: a[i].astype(np.float32) for i, ag in enumerate(env.possible_agents)})
        obs = np.stack([nxt[ag] for ag in env.possible_agents])
    # the critic values each listed candidate with its reading, as its forward pass does at that
    # action, and the expected value of the choice reaches the scores
    critic = agent.critics[0][0]
    o = torch.as_tensor(obs)[None]
    act, sc = actor(agent._actor_input(o))
    vals = critic.candidate_values(o, actor.listed, actor.listed_reading)  # (1, m, k, 5)
    ids = critic.ids.expand(*o.shape[:-1], critic.n)
    for j in (0, 3, sc.shape[-1] - 1):
        a_j = actor.listed[:, :, j]
        want = critic.q(torch.cat([o, ids, a_j, critic.reading(o, a_j)], -1))
        torch.testing.assert_close(vals[:, :, j], want, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(critic.reading(o, act)[0, :, 0].detach().numpy(),
                               actor.listed_reading[0, :, 0].numpy(), atol=1e-6)  # the rule's candidate's
    (torch.softmax(sc, -1) * vals.sum(-1)).sum().backward()
    assert actor.gain.grad is not None and actor.gain.grad.abs() > 0  # (the network's weights follow the gain)
    assert actor.prior.grad is not None and actor.prior.grad.abs() > 0


def test_a_scoring_actors_counterfactual_is_one_of_its_listed_candidates(scn: Scenario) -> None:
    """``counterfactuals`` with a scoring actor: UAV i's other action is a candidate of its shortlist,
    drawn uniformly (several of them over a few draws); the mlp actor's stays uniform on [-1, 1]^3."""
    env, obs = started(scn)
    agent = make_agent("maddpg", env, CFG, 0)
    actor = agent.actors[0]
    x = agent._actor_input(torch.as_tensor(obs))
    listed = actor.candidate_actions(x, actor.shortlist(x)).numpy()  # (m, k, 3)
    rng = np.random.default_rng(0)
    for i in range(len(obs)):
        picks = np.stack([agent.counterfactual_action(obs, i, rng) for _ in range(20)])
        gap = np.abs(picks[:, None, :] - listed[i][None]).sum(-1).min(1)
        assert gap.max() < 1e-6
        assert len(np.unique(picks.round(6), axis=0)) > 3
    mlp = make_agent("maddpg", env, replace_config(CFG, actor="mlp"), 0)
    a = mlp.counterfactual_action(obs, 0, np.random.default_rng(1))
    np.testing.assert_array_equal(a, np.random.default_rng(1).uniform(-1.0, 1.0, 3))


def test_the_numpy_decision_is_the_torch_forward_pass(scn: Scenario) -> None:
    """agent.act (ScoringActor.act, numpy) takes the candidate the torch forward pass takes, also
    once the learned term outweighs the rule's order, and reads the parameters as they are now."""
    env, obs = started(scn)
    agent = make_agent("maddpg", env, CFG, 0)
    actor = agent.actors[0]
    rng = np.random.default_rng(3)
    differs = 0
    for trial in range(40):
        with torch.no_grad():
            actor.gain.fill_(0.0 if trial == 0 else float(rng.uniform(0.5, 30.0)))
            for prm in (actor.out.weight, actor.reading.weight, actor.candidate.weight):
                prm.add_(torch.as_tensor(rng.normal(0, 0.3, prm.shape), dtype=torch.float32))
        o = obs.copy()
        o[:, env.ahead_layout.start:] *= rng.uniform(0.0, 2.0, o[:, env.ahead_layout.start:].shape)
        with torch.no_grad():
            want = actor(agent._actor_input(torch.as_tensor(o)))[0].numpy()
        got = agent.act(o, None)
        np.testing.assert_allclose(got, want, atol=1e-6)
        rule = make_agent("ahead", env, CFG, 0).act(o, None)
        differs += int(np.abs(got - rule).max() > 1e-5)
    assert differs > 10  # the learned term chose other candidates than the rule: the check can fail


def test_the_untrained_actor_plays_the_rule_and_distilling_the_oracle_moves_it_there(scn: Scenario,
                                                                                     tmp_path: Path) -> None:
    cfg = replace_config(CFG, teacher="oracle", teacher_episodes=6, teacher_alpha=0.0, actor_lr=1e-2,
                         updates_per_round=96, episode_steps=4, policy_delay=1)
    tr = Trainer(scn, "maddpg", episodes=6, seed=3, out=tmp_path / "run", config=cfg)
    buf = tr.learner.buffer
    tr.run()
    obs, label = buf.held("obs"), buf.held("best_action")
    fresh = make_agent("maddpg", tr.env, cfg, 3)
    rule = make_agent("ahead", tr.env, replace_config(cfg, teacher="none"), 0)
    layout = tr.env.ahead_layout

    def pick(o: np.ndarray, a: np.ndarray) -> np.ndarray:  # the candidate nearest each UAV's action
        return np.abs(layout.actions(o[:, 2]) - a[:, None, :]).sum(-1).argmin(1)

    def agree(act, target) -> float:
        return float(np.mean([pick(o, act(o, None)) == pick(o, target(o, a)) for o, a in zip(obs, label)]))

    assert agree(fresh.act, lambda o, a: rule.act(o, None)) > 0.9  # the rule prior
    before = agree(fresh.act, lambda o, a: a)
    assert before < 0.9  # the oracle often picks otherwise (the check can fail)
    assert agree(tr.agent.act, lambda o, a: a) > before + 0.1


def test_the_evaluation_counts_the_decisions_on_the_rules_candidate(scn: Scenario) -> None:
    from twin.planning.evaluate import evaluate_policy
    from twin.planning.reward import AdaptiveWeights

    env = make_env(scn, "maddpg", CFG, split="eval")
    agent = make_agent("maddpg", env, CFG, 0)
    weights = AdaptiveWeights(env.state_dim, CFG, torch.Generator().manual_seed(1))
    assert evaluate_policy(env, agent, weights, 1, bound=False)["rule_share"] == 100.0  # the untrained actor: the rule
    with torch.no_grad():
        agent.actors[0].prior.fill_(-1.0)  # the scores reversed: the last listed candidate wins
    assert evaluate_policy(env, agent, weights, 1, bound=False)["rule_share"] == 0.0
    assert "rule_share" not in evaluate_policy(env, make_agent("kmeans", env, CFG, 0), weights, 1, bound=False)


def test_the_sensor_reads_nothing_after_the_decision_instant(scn: Scenario) -> None:
    env, _ = started(scn)
    cut = int(env.world.eval_starts(1)[0]) + 2 * env.world.stride
    agent = make_agent("maddpg", env, CFG, 0)
    runs = []
    for s in (scn, with_store(scn, changed_after(scn.traffic, cut))):
        env, obs = started(s)
        acts = []
        for _ in range(3):  # decisions at start, start + stride, start + 2 stride = cut
            a = agent.act(obs, None)
            acts.append((a, obs))
            nxt, *_ = env.step({ag: a[i].astype(np.float32) for i, ag in enumerate(env.possible_agents)})
            obs = np.stack([nxt[ag] for ag in env.possible_agents])
        runs.append(acts)
    for (a, o), (b, p) in zip(*runs):
        np.testing.assert_array_equal(o, p)
        np.testing.assert_array_equal(a, b)


def test_a_scoring_actor_needs_a_sensor_of_candidates(scn: Scenario) -> None:
    cfg = replace_config(CFG, observe_ahead=False, observe_probes=False)
    env = make_env(scn, "maddpg", cfg, split="eval")
    with pytest.raises(TwinError, match="observe_ahead = true or observe_probes = true"):
        make_agent("maddpg", env, cfg, 0)


def test_without_the_look_ahead_sensor_the_scoring_actor_picks_a_probe_and_starts_at_the_probe_rule(
        scn: Scenario) -> None:
    """On the paper's observation the candidates are the LoS probes (here and 8 bearings, flown to
    at h_max): their readings are the observed probes, and the untrained actor plays the probe rule
    at UAV poses drawn over the flight box (the same action wherever the rule's target is inside it)."""
    from twin.planning.observations import PROBES, observations, probes

    cfg = replace_config(CFG, observe_ahead=False, probe_m=40.0)
    env, _ = started(scn, cfg)
    layout, w = env.scoring_layout, env.world
    assert env.ahead_layout is None and len(layout) == PROBES + 1
    agent, rule = make_agent("maddpg", env, cfg, 0), make_agent("probe", env, cfg, 0)
    rng = np.random.default_rng(0)
    same = moved = 0
    for _ in range(30):
        w.pos[:] = rng.uniform(w._lo, w._hi, w.pos.shape)
        o = observations(env)
        obs = np.stack([o[ag] for ag in env.possible_agents])
        np.testing.assert_array_equal(obs[:, layout.start:layout.start + len(layout)],
                                      probes(env)[:, :PROBES + 1].astype(np.float32))
        a, b = agent.act(obs, None), rule.act(obs, None)
        listed = np.abs(layout.actions(obs[:, 2]) - b[:, None, :]).max(-1).min(-1) < 1e-6  # target not clipped
        np.testing.assert_allclose(a[listed], b[listed], atol=1e-6)
        same += int(listed.sum())
        moved += int((np.abs(b[listed, :2]).max(-1) > 0).sum())
    assert same >= 40 and moved >= 5  # the rule flew to a bearing: the check can fail


def test_the_sensor_reads_the_same_whatever_the_reward_verifies(scn: Scenario) -> None:
    """The sensor reads positions, predictions and rays, not the service of the moment: not the
    mode's Q_u, nor the SNR verdicts, nor who serves whom."""
    import dataclasses

    from twin.planning.observations import ahead

    env, _ = started(scn, CFG, "maddpg-pis")
    svc = env._service
    base = ahead(env)
    assert base.max() > 0
    sel = np.flatnonzero(svc.users.urllc)
    los, uav = svc.los.copy(), svc.uav.copy()
    los[sel], uav[sel] = True, 0  # every URLLC user served in LoS now by UAV 0
    for other in (dict(q_u=~svc.q_u), dict(covered=~svc.covered), dict(los=los, uav=uav)):
        env._service = dataclasses.replace(svc, **other)
        np.testing.assert_array_equal(ahead(env), base)
    env._service = svc
