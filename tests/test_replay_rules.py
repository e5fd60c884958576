"""Replay and learner rules on hand-built record streams (R20-R27): beta, eligibility and
N_TD around takeovers and releases; boundaries without successors; per-batch filtering;
deferral on an empty B_TD; the allowance arithmetic; human transitions never reach a critic;
lambda_Q = 0 removes only the value term; zero residual-input weights at initialization; the
batched critic update and actor loss equal a row-by-row reference."""

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_residual_actor import STATE, STATS

from forcerft_drake.actions import compose_proposal
from forcerft_drake.records import EpisodeRecord
from forcerft_drake.rl.learner import (
    WARMUP_UPDATES,
    Batch,
    Learner,
    Schedule,
    target_actions,
    td_filter,
    td_target,
)
from forcerft_drake.rl.networks import Critic
from forcerft_drake.rl.replay import build_replay
from forcerft_drake.systems.safety_filter import REJECTED, SafetyLimits, filter_commands

C_RES = 0.05
LIMITS = dataclasses.asdict(SafetyLimits())  # what the recorder writes into the metadata


def decision(index, segment, mode="autonomous", outcome=0, t=None, dx=0.0):
    s = STATE + np.r_[dx, np.zeros(6)]
    return {"index": index, "t_selection": 0.1 * index if t is None else t,
            "t_feedback": 0.1 * index if t is None else t, "segment": segment, "mode": mode,
            "s": list(s), "w": [0.1 * index] * 6, "dw": [0.0] * 6, "b": [0.01] * 6,
            "b_g": 0.02, "residual": [0.001] * 6, "proposed": list(s),
            "accepted": list(s), "previous_accepted": list(s), "filter_outcome": outcome,
            "filter_flags": 0,
            "chunk_id": 0, "slot": index}


def episode(name, modes, causes, terminal="success", detector=True, rejected=()):
    """``modes``: the segment of each decision; ``causes``: how each segment ended."""
    decisions = [decision(i, seg, "human" if seg % 2 else "autonomous",
                          REJECTED if i in rejected else 0) for i, seg in enumerate(modes)]
    segments = [{"t": 0.0, "ended": k, "started": k + 1 if k + 1 < len(causes) else -1,
                 "cause": cause, "last_decision": -1} for k, cause in enumerate(causes)]
    outcome = {"detector_success": (terminal == "success") if detector else None,
               "operator_success": terminal == "success", "terminal": terminal}
    return EpisodeRecord(Path(name), decisions, segments, outcome,
                         {"episode": {"limits": json.dumps(LIMITS)}})


TAKEOVER_EPISODE = [0] * 5 + [1] * 3 + [2] * 3  # 5 autonomous, 3 human, 3 autonomous


def test_r21_takeover_and_release_give_the_expected_beta_and_n_td():
    record = episode("a", TAKEOVER_EPISODE, ["takeover", "release", "success"])
    replay = build_replay([record], STATS, C_RES)
    # Segment 0: 4 links + the takeover boundary; segment 2: 2 links + the success boundary.
    assert replay.n_td == 8
    assert list(replay.beta) == [1, 1, 1, 1, 0, 1, 1, 0]
    assert list(replay.reward) == [0, 0, 0, 0, 0, 0, 0, 1]  # no credit across a takeover
    assert len(replay.human_z) == 3  # human transitions are imitation data only


def test_r20_rejected_proposals_are_no_decisions():
    record = episode("b", [0] * 6, ["timeout"], terminal="timeout", rejected=(2,))
    replay = build_replay([record], STATS, C_RES)
    assert replay.n_td == 5  # 0->1, 1->3, 3->4, 4->5, 5 boundary
    assert list(replay.beta) == [1, 1, 1, 1, 0] and replay.reward.sum() == 0


def test_r21_non_boundary_without_verified_successor_is_excluded():
    record = episode("c", [0] * 4, ["aborted"], terminal="timeout")
    replay = build_replay([record], STATS, C_RES)
    assert replay.n_td == 3  # the last record: neither terminal nor linked
    gap = episode("d", [0] * 4, ["timeout"], terminal="timeout")
    gap.decisions[2]["index"] = 7
    replay = build_replay([gap], STATS, C_RES)
    assert replay.n_td == 0 and "gaps" in replay.rejected["d"]


def test_r20_detector_disagreement_keeps_human_data_out_of_r_pol():
    record = episode("e", TAKEOVER_EPISODE, ["takeover", "release", "success"],
                     detector=False)
    replay = build_replay([record], STATS, C_RES)
    assert replay.n_td == 0 and replay.episodes == [] and len(replay.human_z) == 3


def test_r24_human_targets_are_projected_onto_the_residual_range():
    record = episode("f", TAKEOVER_EPISODE, ["takeover", "release", "success"])
    record.decisions[6]["accepted"][0] += 0.05  # a big human correction in x
    replay = build_replay([record], STATS, C_RES)
    assert np.all(np.abs(replay.human_target) <= C_RES + 1e-12)
    assert replay.human_target[1, 0] == pytest.approx(C_RES)


def _batch(replay):
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return Batch(t(np.c_[replay.z, replay.bg]), t(replay.delta), t(replay.reward),
                 t(replay.beta), t(np.c_[replay.next_z, replay.next_bg]), t(replay.next_z),
                 replay.next_s, replay.next_b, replay.next_gripper, replay.accepted)


def test_r23_boundary_target_is_the_reward_and_successors_are_discounted():
    replay = build_replay([episode("g", TAKEOVER_EPISODE, ["takeover", "release",
                                                           "success"])], STATS, C_RES)
    learner = Learner(C_RES, STATS.action)
    batch = _batch(replay)
    calls = []

    class Spy(Critic):
        def forward(self, xi, delta):
            calls.append(len(xi))
            return torch.full((len(xi),), 2.0)

    y = td_target(batch.reward, batch.beta, batch.next_xi,
                  target_actions(batch, learner.target_actor), [Spy(), Spy()])
    boundary = batch.beta == 0
    assert torch.equal(y[boundary], batch.reward[boundary])  # y = r, nothing evaluated
    assert calls == [int((~boundary).sum())] * 2
    assert torch.allclose(y[~boundary], torch.full_like(y[~boundary], 0.99 * 2.0))


def test_r22_filtering_selects_rows_without_touching_beta_or_n_td():
    replay = build_replay([episode("h", TAKEOVER_EPISODE, ["takeover", "release",
                                                           "success"])], STATS, C_RES)
    batch = _batch(replay)
    beta_before = batch.beta.clone()
    far = batch.next_s.copy()
    far[:, 0] += 1.0  # every successor command jumps: fails continuity
    batch.next_s[:] = far
    learner = Learner(C_RES, STATS.action)
    keep = td_filter(batch, target_actions(batch, learner.target_actor), STATS.action,
                     learner.limits)
    assert list(keep) == list((beta_before == 0).numpy())  # only boundaries remain
    assert torch.equal(batch.beta, beta_before) and replay.n_td == 8


def test_r27_empty_b_td_defers_and_the_allowance_pauses():
    schedule = Schedule()
    assert schedule.next_step(999, 5) == "wait" and schedule.next_step(1000, 2) == "wait"
    for _ in range(WARMUP_UPDATES):
        assert schedule.next_step(1000, 3) == "warmup"
        schedule.record("warmup", True)
    assert schedule.allowance(1007) == 125
    assert schedule.next_step(1000, 3) == "critic"
    schedule.record("critic", False)  # empty B_TD: deferred, not counted
    assert schedule.next_step(1000, 3) == "critic" and schedule.critic_updates_in_cycle == 0
    schedule.record("critic", True)
    schedule.record("critic", True)
    assert schedule.next_step(1000, 3) == "actor"
    schedule.record("actor", True)
    assert schedule.cycles_done == 1
    schedule.cycles_done = 125
    assert schedule.next_step(1000, 3) == "pause"
    assert schedule.next_step(1008, 3) == "critic"  # more data, more allowance


def test_r19_critics_start_blind_to_the_residual():
    critic = Critic()
    xi = torch.randn(4, critic.context_dim)
    a, b = critic(xi, torch.zeros(4, 6)), critic(xi, torch.randn(4, 6))
    assert torch.equal(a, b)


def test_r25_lambda_q_zero_removes_only_the_value_term():
    replay = build_replay([episode("i", TAKEOVER_EPISODE, ["takeover", "release",
                                                           "success"])], STATS, C_RES)
    batch = _batch(replay)
    args = (batch.xi, torch.as_tensor(replay.z, dtype=torch.float32),
            replay.next_s * 0 + np.asarray(STATE), replay.next_b * 0 + 0.01,
            replay.next_gripper * 0 + 0.02, replay.accepted,
            torch.as_tensor(replay.human_z, dtype=torch.float32),
            torch.as_tensor(replay.human_target, dtype=torch.float32),
            torch.as_tensor(replay.z, dtype=torch.float32))
    with_q = Learner(C_RES, STATS.action, seed=1)
    without_q = Learner(C_RES, STATS.action, lambda_q=0.0, seed=1)
    torch.nn.init.constant_(with_q.critics[0].body[-1].bias, 3.0)
    _, terms_q = with_q.actor_loss(*args)
    _, terms_0 = without_q.actor_loss(*args)
    assert "L_V" in terms_q and "L_V" not in terms_0
    assert terms_q["L_H"] == pytest.approx(terms_0["L_H"])
    assert terms_q["L_R"] == pytest.approx(terms_0["L_R"])


# -- the batched learner against a row-by-row reference (R22, R23, R25, R26) -----------------
def _mixed_batch(n=24, seed=3):
    """Boundaries (beta = 0), successors that pass R22 and successors outside the workspace
    (y = 0.45 > 0.40), which fail it."""
    rng = np.random.default_rng(seed)
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    s = np.c_[rng.uniform(0.4, 0.6, n), rng.uniform(-0.3, 0.3, n), rng.uniform(0.1, 0.5, n),
              np.full(n, np.pi), np.zeros(n), rng.uniform(-0.3, 0.3, n), np.full(n, 0.02)]
    s[::3, 1] = 0.45
    beta = np.ones(n)
    beta[::5] = 0.0
    return Batch(t(rng.normal(0, 1, (n, 26))), t(rng.normal(0, 0.02, (n, 6))),
                 t(rng.random(n)), t(beta), t(rng.normal(0, 1, (n, 26))),
                 t(rng.normal(0, 1, (n, 25))), s, rng.normal(0, 0.3, (n, 6)), s[:, 6], s)


def _trained_looking_learner():
    """A learner whose networks all differ (online vs target, critic 0 vs 1) and whose critics
    depend on the residual, so that any mixed-up row, network or critic shows."""
    learner = Learner(C_RES, STATS.action, seed=2)
    generator = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for net in (learner.actor, learner.target_actor, *learner.critics,
                    *learner.target_critics):
            for p in net.parameters():
                p.copy_(0.2 * torch.randn(p.shape, generator=generator))
    return learner


def _reference_passes(command, previous):
    return filter_commands(command[:6], command[6], previous)[2] == 0


def test_batched_critic_update_matches_a_row_by_row_reference():
    learner, batch = _trained_looking_learner(), _mixed_batch()
    critics = copy.deepcopy(learner.critics)
    targets = copy.deepcopy(learner.target_critics)
    # Reference, one row at a time: R22 keeps boundaries and passing successors, R23 target.
    rows, y = [], []
    with torch.no_grad():
        for i in range(len(batch.reward)):
            r, beta = batch.reward[i], batch.beta[i]
            if beta == 0:
                rows.append(i)
                y.append(r)
                continue
            action = learner.target_actor(batch.next_z[i:i + 1])
            command = compose_proposal(batch.next_b[i], action[0].double().numpy(),
                                       batch.next_s[i], batch.next_gripper[i], STATS.action)
            if _reference_passes(command, batch.accepted[i]):
                q = [critic(batch.next_xi[i:i + 1], action)[0] for critic in targets]
                rows.append(i)
                y.append(r + 0.99 * beta * min(q))
    y = torch.stack(y)
    assert 0 < len(rows) < len(batch.reward) - int((batch.beta == 0).sum())  # some fail R22
    keep, y_batched = learner.td_batch(batch)
    assert list(np.flatnonzero(keep)) == rows
    assert torch.allclose(y_batched, y, rtol=1e-5, atol=1e-6)
    # Reference loss, plain (unfused) Adam step and (1 - rho) theta_bar + rho theta.
    xi, delta = batch.xi[rows], batch.delta[rows]
    loss = 0.5 * (((critics[0](xi, delta) - y) ** 2).mean()
                  + ((critics[1](xi, delta) - y) ** 2).mean())
    optimizer = torch.optim.Adam(critics.parameters(), lr=3e-4, foreach=False)
    loss.backward()
    optimizer.step()
    result = learner.critic_update(batch)
    assert result["b_td"] == len(rows)
    assert result["critic_loss"] == pytest.approx(float(loss.detach()), rel=1e-5)
    for p, ref in zip(learner.critics.parameters(), critics.parameters(), strict=True):
        assert torch.allclose(p, ref, rtol=1e-5, atol=1e-7)
    for p, old, new in zip(learner.target_critics.parameters(), targets.parameters(),
                           critics.parameters(), strict=True):
        assert torch.allclose(p, 0.995 * old + 0.005 * new, rtol=1e-5, atol=1e-7)


def test_batched_actor_loss_matches_a_row_by_row_reference():
    learner, batch = _trained_looking_learner(), _mixed_batch(seed=4)
    generator = torch.Generator().manual_seed(6)
    human_z = torch.randn(5, 25, generator=generator)
    human_target = 0.05 * torch.randn(5, 6, generator=generator)
    reg_z = torch.randn(7, 25, generator=generator)
    q_z = batch.next_z
    args = (batch.xi, q_z, batch.next_s, batch.next_b, batch.next_gripper, batch.accepted,
            human_z, human_target, reg_z)
    # Reference (R25): separate forwards, the value term over the passing rows only.
    actor, critics = learner.actor, learner.critics
    values = []
    for i in range(len(q_z)):
        proposal = actor(q_z[i:i + 1])
        command = compose_proposal(batch.next_b[i], proposal[0].detach().double().numpy(),
                                   batch.next_s[i], batch.next_gripper[i], STATS.action)
        if _reference_passes(command, batch.accepted[i]):
            values.append(torch.min(critics[0](batch.xi[i:i + 1], proposal),
                                    critics[1](batch.xi[i:i + 1], proposal))[0])
    assert 0 < len(values) < len(q_z)
    terms = {"L_V": -torch.stack(values).mean(),
             "L_H": ((actor(human_z) - human_target) ** 2).sum(-1).mean() / 6,
             "L_R": (actor(reg_z) ** 2).sum(-1).mean() / 6}
    loss = 0.1 * terms["L_V"] + 1.0 * terms["L_H"] + 0.1 * terms["L_R"]
    reference = torch.autograd.grad(loss, list(actor.parameters()))
    loss_batched, terms_batched = learner.actor_loss(*args)
    assert float(loss_batched.detach()) == pytest.approx(float(loss.detach()), rel=1e-5)
    assert terms_batched == pytest.approx({k: float(v.detach()) for k, v in terms.items()},
                                          rel=1e-5)
    gradient = torch.autograd.grad(loss_batched, list(actor.parameters()))
    for g, ref in zip(gradient, reference, strict=True):
        assert torch.allclose(g, ref, rtol=1e-4, atol=1e-7)
    # The update itself moves the actor (and its target) only, never the critics (R26).
    before = [p.clone() for p in critics.parameters()]
    learner.actor_update(*args)
    assert all(torch.equal(p, b) for p, b in zip(critics.parameters(), before, strict=True))
    assert all(p.grad is None for p in critics.parameters())


def test_r25_value_term_checks_against_the_command_accepted_before_the_decision():
    """Issue 11's fix: the value term re-checks the actor's proposal at n against the
    filter's reference at n, the command accepted at n - 1 (recorded per decision), not
    against the command accepted at n. A hand-built record where only the continuity check
    fails: the proposal is inside the box and the cone and equals what was accepted at n,
    but it is 5 cm (> max_translation_step) from what was accepted before it."""
    learner = Learner(C_RES, STATS.action, seed=1)
    torch.nn.init.constant_(learner.critics[0].body[-1].bias, 3.0)
    record = episode("r25", [0] * 3, ["success"])
    replay = build_replay([record], STATS, C_RES)
    z = torch.as_tensor(replay.z[1:2], dtype=torch.float32)
    with torch.no_grad():
        proposal = learner.actor(z).double().numpy()
    command = compose_proposal(replay.b[1:2], proposal, replay.s[1:2], replay.gripper[1:2],
                               STATS.action)[0]
    far = command.copy()
    far[0] -= 0.05
    record.decisions[1]["accepted"] = list(command)
    record.decisions[1]["previous_accepted"] = list(far)
    replay = build_replay([record], STATS, C_RES)
    assert np.allclose(replay.accepted[1], command)
    assert np.allclose(replay.previous_accepted[1], far)

    def value_terms(reference):
        xi = torch.as_tensor(np.c_[replay.z[1:2], replay.bg[1:2]], dtype=torch.float32)
        empty = torch.zeros(0, z.shape[1])
        _, terms = learner.actor_loss(xi, z, replay.s[1:2], replay.b[1:2],
                                      replay.gripper[1:2], reference, empty,
                                      torch.zeros(0, 6), empty)
        return terms

    assert "L_V" in value_terms(replay.accepted[1:2])  # the old, nearly vacuous reference
    assert "L_V" not in value_terms(replay.previous_accepted[1:2])  # continuity fails


def test_records_are_checked_with_the_limits_they_ran_with():
    """R22/R25 re-apply the run's limits, so a record made with other limits, or without
    any recorded, is not admitted."""
    other = dict(LIMITS, max_translation_step=0.01)
    changed = episode("other", [0] * 3, ["success"])
    changed.metadata["episode"]["limits"] = json.dumps(other)
    unrecorded = episode("none", [0] * 3, ["success"])
    unrecorded.metadata = {}
    replay = build_replay([changed, unrecorded, episode("ok", [0] * 3, ["success"])],
                          STATS, C_RES)
    assert replay.episodes == ["ok"]
    assert replay.rejected == {"other": "recorded with other SafetyFilter limits than this "
                                        "run's", "none": "no recorded SafetyFilter limits"}
    assert build_replay([changed], STATS, C_RES,
                        limits=SafetyLimits(**other)).episodes == ["other"]
