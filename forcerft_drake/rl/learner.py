"""The learner (R19, R22-R27), written to be read top to bottom like CleanRL's TD3:
twin critics (defined in ``rl.networks``), target networks, the per-batch TD filter, the
critic and actor losses, and the update schedule. Only the residual actor and the critics
train (R26).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from forcerft_drake.actions import compose_proposal
from forcerft_drake.residual_policy import ResidualPolicyNet
from forcerft_drake.rl.networks import Critic
from forcerft_drake.systems.safety_filter import DEFAULT_LIMITS, SafetyLimits, passes

GAMMA = 0.99  # R23
RHO = 0.005  # target mixing (R26)
LAMBDA_Q, LAMBDA_H, LAMBDA_R = 0.1, 1.0, 0.1  # R25
ACTOR_LR, CRITIC_LR = 3e-5, 3e-4  # R26
BATCH_TD, BATCH_ACTOR_Q, BATCH_HUMAN = 128, 64, 32  # R26
MIN_TD, MIN_EPISODES, WARMUP_UPDATES, TD_PER_CYCLE = 1000, 3, 256, 8  # R27
CRITIC_UPDATES_PER_CYCLE = 2


def soft_update(target: nn.Module, source: nn.Module, rho: float = RHO) -> None:
    """theta_bar <- (1 - rho) theta_bar + rho theta (R26), as one fused lerp over all tensors
    (theta_bar + rho (theta - theta_bar) is the same mixture)."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), rho)


@dataclass
class Batch:
    """An autonomous minibatch as tensors (and the numpy fields the checks need)."""

    xi: torch.Tensor
    delta: torch.Tensor
    reward: torch.Tensor
    beta: torch.Tensor
    next_xi: torch.Tensor
    next_z: torch.Tensor
    next_s: np.ndarray
    next_b: np.ndarray
    next_gripper: np.ndarray
    accepted: np.ndarray


def target_actions(batch: Batch, target_actor: ResidualPolicyNet) -> torch.Tensor:
    """pi_bar(z') at the non-boundary rows (beta > 0), in batch order. Computed once per
    critic update: the R22 checks and the R23 target use the same successor actions."""
    with torch.no_grad():
        return target_actor(batch.next_z[batch.beta > 0])


def td_filter(batch: Batch, next_action: torch.Tensor, normalizer,
              limits: SafetyLimits) -> np.ndarray:
    """B_TD (R22): boundary records, plus non-boundary records whose target-policy command
    composed at the verified successor passes the recorded checks against the command
    accepted at n. ``next_action`` is :func:`target_actions`. Changes neither beta nor
    eligibility: it only selects rows."""
    live = batch.beta.numpy() > 0
    keep = ~live  # boundary records (beta = 0)
    rows = np.flatnonzero(live)
    if len(rows):
        command = compose_proposal(batch.next_b[rows], next_action.double().numpy(),
                                   batch.next_s[rows], batch.next_gripper[rows], normalizer)
        keep[rows] = passes(command[:, :6], command[:, 6], batch.accepted[rows], limits)
    return keep


def td_target(reward, beta, next_xi, next_action, target_critics, gamma: float = GAMMA):
    """y = r + gamma beta Qbar_min(xi', pi_bar(z')); y = r at a boundary, where no successor
    is evaluated (R23). ``next_action`` holds pi_bar(z') for the rows with beta > 0 only."""
    y = reward.clone()
    live = beta > 0
    if live.any():
        with torch.no_grad():
            q = torch.min(target_critics[0](next_xi[live], next_action),
                          target_critics[1](next_xi[live], next_action))
        y[live] = reward[live] + gamma * beta[live] * q
    return y


class Schedule:
    """R27: critics start at >= 1000 TD-eligible transitions from >= 3 admitted episodes with
    a one-off critic-only warm-up of 256 updates; then at most floor(N_TD / 8) completed
    joint cycles of 2 executed critic updates + 1 actor-update attempt. An empty B_TD
    defers (the cycle is not completed); training pauses when the allowance is spent."""

    def __init__(self):
        self.warmup_done = 0
        self.cycles_done = 0
        self.critic_updates_in_cycle = 0

    def critics_ready(self, n_td: int, episodes: int) -> bool:
        return n_td >= MIN_TD and episodes >= MIN_EPISODES

    def allowance(self, n_td: int) -> int:
        return n_td // TD_PER_CYCLE

    def next_step(self, n_td: int, episodes: int) -> str:
        """'wait' (critics not ready), 'warmup', 'critic', 'actor' or 'pause'."""
        if not self.critics_ready(n_td, episodes):
            return "wait"
        if self.warmup_done < WARMUP_UPDATES:
            return "warmup"
        if self.cycles_done >= self.allowance(n_td):
            return "pause"
        if self.critic_updates_in_cycle < CRITIC_UPDATES_PER_CYCLE:
            return "critic"
        return "actor"

    def record(self, step: str, executed: bool) -> None:
        """Count a step; a critic step with an empty B_TD is not executed (deferred)."""
        if step == "warmup" and executed:
            self.warmup_done += 1
        elif step == "critic" and executed:
            self.critic_updates_in_cycle += 1
        elif step == "actor":  # an attempt completes the cycle
            self.cycles_done += 1
            self.critic_updates_in_cycle = 0

    def state_dict(self) -> dict:
        return dict(self.__dict__)

    def load_state_dict(self, state: dict) -> None:
        self.__dict__.update(state)


class Learner:
    def __init__(self, c_res: float, normalizer, lambda_q: float = LAMBDA_Q,
                 limits: SafetyLimits = DEFAULT_LIMITS, seed: int = 0):
        torch.manual_seed(seed)
        self.actor = ResidualPolicyNet(c_res)
        self.critics = nn.ModuleList([Critic(), Critic()])
        self.target_actor = copy.deepcopy(self.actor)
        self.target_critics = copy.deepcopy(self.critics)
        # fused=True: the same Adam update, one kernel per tensor instead of a dozen ops.
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=ACTOR_LR,
                                                fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=CRITIC_LR,
                                                 fused=True)
        self.normalizer, self.limits, self.lambda_q = normalizer, limits, lambda_q
        self.schedule = Schedule()

    # -- critic ---------------------------------------------------------------------------
    def td_batch(self, batch: Batch) -> tuple[np.ndarray, torch.Tensor]:
        """B_TD (R22) as a row mask of ``batch`` and its targets y (R23), from a single
        evaluation of the target actor at the successors."""
        next_action = target_actions(batch, self.target_actor)
        keep = td_filter(batch, next_action, self.normalizer, self.limits)
        # Only the fields the target reads are indexed; the successor actions of the kept
        # non-boundary rows are the kept entries among the beta > 0 rows.
        kept = torch.from_numpy(keep)
        y = td_target(batch.reward[kept], batch.beta[kept], batch.next_xi[kept],
                      next_action[kept[batch.beta > 0]], self.target_critics)
        return keep, y

    def critic_update(self, batch: Batch) -> dict | None:
        """One twin-critic update on B_TD; None when B_TD is empty (deferred, R27)."""
        keep, y = self.td_batch(batch)
        if not keep.any():
            return None
        kept = torch.from_numpy(keep)
        xi, delta = batch.xi[kept], batch.delta[kept]
        q = [critic(xi, delta) for critic in self.critics]
        loss = 0.5 * sum(((qk - y) ** 2).mean() for qk in q)
        self.critic_optimizer.zero_grad()
        loss.backward()
        self.critic_optimizer.step()
        soft_update(self.target_critics, self.critics)
        return {"critic_loss": float(loss.detach()), "q": float(q[0].detach().mean()),
                "b_td": int(keep.sum())}

    # -- actor ----------------------------------------------------------------------------
    def actor_loss(self, q_xi, q_z, q_s, q_b, q_gripper, q_accepted, human_z, human_target,
                   reg_z) -> tuple[torch.Tensor, dict]:
        """L_pi = lambda_Q L_V + lambda_H L_H + lambda_R L_R (R25)."""
        terms = {}
        loss = torch.zeros(())
        # One actor forward over the value, human and regularization contexts (the rows are
        # independent, so this equals three separate forwards), split back afterwards.
        use_value = self.lambda_q > 0 and len(q_z) > 0
        parts = [q_z if use_value else q_z[:0], human_z, reg_z]
        sizes = [len(z) for z in parts]
        if sum(sizes) == 0:
            return loss, terms
        proposal, human_out, reg_out = self.actor(torch.cat(parts)).split(sizes)
        if use_value:
            command = compose_proposal(q_b, proposal.detach().double().numpy(), q_s,
                                       q_gripper, self.normalizer)
            ok = torch.as_tensor(passes(command[:, :6], command[:, 6], q_accepted,
                                        self.limits))
            if ok.any():
                xi, action = q_xi[ok], proposal[ok]
                q = torch.min(self.critics[0](xi, action), self.critics[1](xi, action))
                terms["L_V"] = -q.mean()
                loss = loss + self.lambda_q * terms["L_V"]
        if len(human_z):
            terms["L_H"] = ((human_out - human_target) ** 2).sum(-1).mean() / 6
            loss = loss + LAMBDA_H * terms["L_H"]
        if len(reg_z):
            terms["L_R"] = (reg_out ** 2).sum(-1).mean() / 6
            loss = loss + LAMBDA_R * terms["L_R"]
        return loss, {k: float(v.detach()) for k, v in terms.items()}

    def actor_update(self, *args) -> dict:
        loss, terms = self.actor_loss(*args)
        if loss.requires_grad:
            self.actor_optimizer.zero_grad()
            # Only the actor trains here (R26): backpropagate into its parameters alone, so
            # no critic weight gradients are computed (they would be discarded anyway).
            loss.backward(inputs=list(self.actor.parameters()))
            self.actor_optimizer.step()
            soft_update(self.target_actor, self.actor)
        return terms
