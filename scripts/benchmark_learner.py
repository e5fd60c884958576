"""Learner throughput (issue 5): joint cycles per second on the CPU with the paper's batch
sizes (R26: TD 128, actor-Q 64, human 32), one torch thread by default.

    .venv/bin/python scripts/benchmark_learner.py [--cycles 300] [--repeats 5] [--threads 1 2]
        [--legacy-data]

A cycle is 2 twin-critic updates on B_TD (with the R22 target-policy checks) and one actor
update (value term over contexts whose proposals pass the checks, imitation, regularization),
on a synthetic replay. Prints the median over repeats, and how many rows the checks kept:
the cost of a cycle grows with |B_TD| and with the passing value-term rows.

The default replay keeps its states inside the safety filter's workspace, so nearly every
successor command passes R22 (as in nominal autonomous execution). ``--legacy-data`` is the
replay of the first version of this script: its y in [0.4, 0.6] lies outside the workspace
(y <= 0.40), so only ~3% of each B_TD survives and the critics train on ~4 rows.

To time a previous revision with this script: ``git worktree add /tmp/old REV`` and run it
with ``PYTHONPATH=/tmp/old``, alternating with the current tree on a shared machine.
Goal: at least 500 cycles/s.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from forcerft_drake.actions import ActionNormalizer
from forcerft_drake.rl.learner import BATCH_ACTOR_Q, BATCH_HUMAN, BATCH_TD, Batch, Learner

N_REPLAY, N_HUMAN = 20_000, 2000
NORMALIZER = ActionNormalizer(np.r_[np.zeros(6), 0.03],
                              np.r_[[0.009] * 3, [0.003] * 2, 0.05, 0.01])


def synthetic(rng, n, legacy: bool = False):
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    if legacy:
        position = rng.uniform(0.4, 0.6, (n, 3))
    else:  # inside the workspace box [0.25, -0.40, 0] - [0.80, 0.40, 0.60]
        position = np.c_[rng.uniform(0.4, 0.6, n), rng.uniform(-0.3, 0.3, n),
                         rng.uniform(0.1, 0.5, n)]
    s = np.c_[position, np.full(n, np.pi), np.zeros(n), rng.uniform(-0.3, 0.3, n),
              np.full(n, 0.02)]
    beta = (rng.random(n) > 0.02).astype(float)
    return {"xi": t(rng.normal(0, 1, (n, 26))), "delta": t(rng.normal(0, 0.02, (n, 6))),
            "reward": t((beta == 0) * (rng.random(n) > 0.5)), "beta": t(beta),
            "next_xi": t(rng.normal(0, 1, (n, 26))), "next_z": t(rng.normal(0, 1, (n, 25))),
            "next_s": s, "next_b": rng.normal(0, 0.3, (n, 6)), "next_gripper": s[:, 6],
            "accepted": s}


class Bench:
    """One learner on its own copy of the synthetic replay and its own sampler."""

    def __init__(self, learner_class, legacy: bool):
        self.rng = np.random.default_rng(0)
        self.learner = learner_class(0.1, NORMALIZER)
        self.data = synthetic(self.rng, N_REPLAY, legacy)
        self.human = torch.as_tensor(self.rng.normal(0, 1, (N_HUMAN, 25)), dtype=torch.float32)
        self.human_target = torch.as_tensor(self.rng.uniform(-0.1, 0.1, (N_HUMAN, 6)),
                                            dtype=torch.float32)
        self.b_td, self.value_rows = [], []

    def sample(self, size):
        rows = self.rng.integers(0, N_REPLAY, size)
        return Batch(**{k: v[rows] for k, v in self.data.items()})

    def cycles_per_second(self, cycles: int) -> float:
        tick = time.perf_counter()
        for _ in range(cycles):
            for _ in range(2):
                result = self.learner.critic_update(self.sample(BATCH_TD))
                self.b_td.append(0 if result is None else result["b_td"])
            q = self.sample(BATCH_ACTOR_Q)
            h = self.rng.integers(0, N_HUMAN, BATCH_HUMAN)
            terms = self.learner.actor_update(q.xi, q.next_z, q.next_s, q.next_b,
                                              q.next_gripper, q.accepted, self.human[h],
                                              self.human_target[h], q.next_z)
            self.value_rows.append("L_V" in terms)
        return cycles / (time.perf_counter() - tick)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, nargs="+", default=[1])
    parser.add_argument("--legacy-data", action="store_true")
    args = parser.parse_args()
    benches = {threads: Bench(Learner, args.legacy_data) for threads in args.threads}
    rates = {threads: [] for threads in benches}
    for _ in range(args.repeats):  # thread counts interleaved: both see the same load
        for threads, bench in benches.items():
            torch.set_num_threads(threads)
            rates[threads].append(bench.cycles_per_second(args.cycles))
    torch.set_num_threads(1)
    data = "legacy" if args.legacy_data else "in-workspace"
    for threads, bench in benches.items():
        print(f"learner: {statistics.median(rates[threads]):.0f} joint cycles/s (median of "
              f"{args.repeats} x {args.cycles}, {threads} torch thread(s), {data} data: mean "
              f"|B_TD| {np.mean(bench.b_td):.1f} of {BATCH_TD}, value term in "
              f"{np.mean(bench.value_rows):.0%} of actor updates; all: "
              f"{' '.join(f'{r:.0f}' for r in rates[threads])}; goal >= 500)")


if __name__ == "__main__":
    main()
