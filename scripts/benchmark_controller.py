"""Controller benchmarks (issue 4): the SafetyFilter on 10^6 adversarial proposals, and the
per-decision cost of the ResidualActor + SafetyFilter.

    .venv/bin/python scripts/benchmark_controller.py [--proposals 1000000] [--decisions 5000]

1. Proposals drawn near the last accepted command, far from it, and garbage (NaN, inf, 1e9,
   random angles), against random safe previous commands; prints how many accepted commands
   violate a limit (goal: 0) and the share of each outcome.
2. One decision as the systems compute it in the diagram (normalized z_n, the 2 x 256 actor
   with one torch thread, R17 composition, the filter on one command): median and p99 over
   ``--decisions`` decisions after a warm-up.
3. The same three LeafSystems as the diagram runs them: ResidualActor -> HumanArbiter ->
   SafetyFilter in a Diagram on fixed inputs, one Simulator advance per decision (Drake's
   event dispatch and port evaluation included), autonomous and during a takeover.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from forcerft_drake.actions import ActionNormalizer, compose_proposal, matrix_to_rpy, rpy_to_matrix
from forcerft_drake.prior.demo_data import PriorStats
from forcerft_drake.residual_features import actor_input, wrench_increment
from forcerft_drake.residual_policy import ResidualPolicyNet, infer_residual
from forcerft_drake.systems.safety_filter import (
    REJECTED,
    SafetyLimits,
    filter_commands,
    is_safe,
)


def safe_previous(rng, n, limits: SafetyLimits) -> np.ndarray:
    lower, upper = np.asarray(limits.workspace_lower), np.asarray(limits.workspace_upper)
    position = rng.uniform(lower, upper, (n, 3))
    tilt = rng.uniform(0, limits.cone_angle * 0.99, n)
    heading = rng.uniform(-np.pi, np.pi, n)
    tilt_R = rpy_to_matrix(np.stack([tilt * np.cos(heading), tilt * np.sin(heading),
                                     np.zeros(n)], -1))
    R = tilt_R @ rpy_to_matrix(np.array([np.pi, 0, 0])) @ rpy_to_matrix(
        np.stack([np.zeros(n), np.zeros(n), rng.uniform(-np.pi, np.pi, n)], -1))
    width = rng.uniform(limits.gripper_min, limits.gripper_max, n)
    return np.concatenate([position, matrix_to_rpy(R), width[:, None]], -1)


def adversarial(rng, previous) -> np.ndarray:
    n = len(previous)
    kind = rng.integers(0, 4, n)
    near = previous + rng.normal(0, [0.02] * 3 + [0.1] * 3 + [0.02], (n, 7))
    far = previous + rng.normal(0, [0.3] * 3 + [2.0] * 3 + [0.1], (n, 7))
    garbage = rng.choice([np.nan, np.inf, -np.inf, 1e9, -1e9, 0.0], (n, 7))
    garbage = np.where(rng.random((n, 7)) < 0.5, garbage, rng.uniform(-10, 10, (n, 7)))
    outside = previous + rng.uniform(-0.05, 0.05, (n, 7))
    outside[:, 2] = rng.uniform(-0.3, 0.0, n)  # under the table
    return np.select([kind[:, None] == k for k in range(4)], [near, far, garbage, outside])


def filter_benchmark(total: int, batch: int = 10_000) -> None:
    rng = np.random.default_rng(0)
    limits = SafetyLimits()
    unsafe = 0
    outcomes = np.zeros(3, dtype=np.int64)
    tick = time.perf_counter()
    for _ in range(total // batch):
        previous = safe_previous(rng, batch, limits)
        proposal = adversarial(rng, previous)
        accepted, outcome, _ = filter_commands(proposal[:, :6], proposal[:, 6], previous,
                                               limits)
        unsafe += int(np.sum(~is_safe(accepted, previous, limits)))
        outcomes += np.bincount(outcome, minlength=3)
    wall = time.perf_counter() - tick
    print(f"SafetyFilter: {total} adversarial proposals, {unsafe} unsafe commands accepted "
          f"(goal 0); accepted {outcomes[0]}, clamped {outcomes[1]}, rejected "
          f"{outcomes[REJECTED]}; {1e6 * wall / total:.2f} us per command batched")


def decision_benchmark(decisions: int) -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(1)
    normalizer = ActionNormalizer(np.r_[np.zeros(6), 0.03], np.r_[[0.005] * 3, [0.02] * 3,
                                                                 0.02])
    stats = PriorStats(np.zeros(7), np.ones(7), np.zeros(6), np.ones(6), normalizer, "", "")
    net = ResidualPolicyNet(0.05)
    previous = np.array([0.5, 0.0, 0.2, np.pi, 0.0, 0.0, 0.02])
    times = []
    for k in range(decisions + 200):
        s = previous + rng.normal(0, 0.001, 7)
        w, w_prev = rng.normal(0, 2, 6), rng.normal(0, 2, 6)
        b = rng.normal(0, 0.5, 6)
        tick = time.perf_counter()
        dw = wrench_increment(w, 0.1 * k + 0.1, w_prev, 0.1 * k, True)
        residual = infer_residual(net, actor_input(stats, s, w, dw, b, "full"))
        command = compose_proposal(b, residual, s, 0.02, normalizer)
        filter_commands(command[:6], command[6], previous)
        times.append(time.perf_counter() - tick)
    times = np.array(times[200:]) * 1000
    print(f"ResidualActor + SafetyFilter per decision: median {np.median(times):.3f} ms, "
          f"p99 {np.percentile(times, 99):.3f} ms over {decisions} decisions (the "
          "HumanArbiter's forwarding, a few array copies, is not included)")


def systems_benchmark(decisions: int, takeover: bool) -> None:
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, LeafSystem

    from forcerft_drake.systems.human_arbiter import HumanArbiter
    from forcerft_drake.systems.operator_base import OPERATOR_DECISION_SIZE
    from forcerft_drake.systems.residual_actor import ResidualActor
    from forcerft_drake.systems.safety_filter import SafetyFilter

    torch.set_num_threads(1)
    normalizer = ActionNormalizer(np.r_[np.zeros(6), 0.03], np.r_[[0.005] * 3, [0.02] * 3,
                                                                 0.02])
    stats = PriorStats(np.zeros(7), np.ones(7), np.zeros(6), np.ones(6), normalizer, "", "")
    command = np.array([0.5, 0.0, 0.2, np.pi, 0.0, 0.0, 0.02])
    builder = DiagramBuilder()
    actor = builder.AddSystem(ResidualActor(stats, command, ResidualPolicyNet(0.05)))
    arbiter = builder.AddSystem(HumanArbiter(normalizer, command))
    safety = builder.AddSystem(SafetyFilter(command))
    inputs = {(actor, "tcp_state"): command, (actor, "wrench"): np.full(6, 0.5),
              (actor, "base_command"): np.full(6, 0.1), (actor, "base_gripper"): [0.0],
              (actor, "selection"): [1.0, 3.0, 4.0],
              (arbiter, "operator_takeover"): [float(takeover)],
              (arbiter, "operator_target"): command + [0.002, 0, 0, 0, 0, 0, 0],
              (arbiter, "operator_decision"): np.r_[1.0, 0.0, command, np.zeros(6)]}
    assert len(inputs[(arbiter, "operator_decision")]) == OPERATOR_DECISION_SIZE
    class Held(LeafSystem):
        """A fixed input that is state, as the operator's and the actor's outputs are in
        the diagram. (A ConstantVectorSource's output depends on time, so everything
        downstream would be recomputed at every advance.)"""

        def __init__(self, value):
            super().__init__()
            self.DeclareStateOutputPort("y", self.DeclareDiscreteState(value))

    for (system, name), value in inputs.items():
        source = builder.AddSystem(Held(np.asarray(value, float)))
        builder.Connect(source.get_output_port(), system.GetInputPort(name))
    builder.Connect(arbiter.GetOutputPort("takeover"), actor.GetInputPort("takeover"))
    for name in ("tcp_target", "gripper_target", "decision"):
        builder.Connect(actor.GetOutputPort(name), arbiter.GetInputPort(f"actor_{name}"))
    for name in ("tcp_target", "gripper_target"):
        builder.Connect(arbiter.GetOutputPort(name), safety.GetInputPort(f"proposed_{name}"))
    simulator = Simulator(builder.Build())
    context = simulator.get_context()
    times = []
    for k in range(decisions + 200):
        tick = time.perf_counter()
        simulator.AdvanceTo(0.1 * k + 0.05)  # exactly one decision tick per advance
        safety.GetOutputPort("tcp_target").Eval(safety.GetMyContextFromRoot(context))
        times.append(time.perf_counter() - tick)
    times = np.array(times[200:]) * 1000
    mode = "during a takeover" if takeover else "autonomous"
    print(f"ResidualActor + HumanArbiter + SafetyFilter systems per decision ({mode}): "
          f"median {np.median(times):.3f} ms, p99 {np.percentile(times, 99):.3f} ms over "
          f"{decisions} decisions (goal p99 <= 1 ms)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--proposals", type=int, default=1_000_000)
    parser.add_argument("--decisions", type=int, default=5000)
    args = parser.parse_args()
    filter_benchmark(args.proposals)
    decision_benchmark(args.decisions)
    for takeover in (False, True):
        systems_benchmark(args.decisions, takeover)


if __name__ == "__main__":
    main()
