"""Learner throughput (issue 5): joint cycles per second on the CPU with the paper's batch
sizes (R26: TD 128, actor-Q 64, human 32), one torch thread.

    .venv/bin/python scripts/benchmark_learner.py [--cycles 300] [--repeats 3]

A cycle is 2 twin-critic updates on B_TD (with the R22 target-policy checks) and one actor
update (value term over contexts whose proposals pass the checks, imitation, regularization),
on a synthetic replay. Prints the median over repeats. Goal: at least 500 cycles/s.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from forcerft_drake.actions import ActionNormalizer
from forcerft_drake.rl.learner import BATCH_ACTOR_Q, BATCH_HUMAN, BATCH_TD, Batch, Learner


def synthetic(rng, n):
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    s = np.c_[rng.uniform(0.4, 0.6, (n, 3)), np.full(n, np.pi), np.zeros(n),
              rng.uniform(-0.3, 0.3, n), np.full(n, 0.02)]
    beta = (rng.random(n) > 0.02).astype(float)
    return {"xi": t(rng.normal(0, 1, (n, 26))), "delta": t(rng.normal(0, 0.02, (n, 6))),
            "reward": t((beta == 0) * (rng.random(n) > 0.5)), "beta": t(beta),
            "next_xi": t(rng.normal(0, 1, (n, 26))), "next_z": t(rng.normal(0, 1, (n, 25))),
            "next_s": s, "next_b": rng.normal(0, 0.3, (n, 6)), "next_gripper": s[:, 6],
            "accepted": s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    normalizer = ActionNormalizer(np.r_[np.zeros(6), 0.03], np.r_[[0.009] * 3, [0.003] * 2,
                                                                 0.05, 0.01])
    learner = Learner(0.1, normalizer)
    data = synthetic(rng, 20_000)
    human = torch.as_tensor(rng.normal(0, 1, (2000, 25)), dtype=torch.float32)
    human_target = torch.as_tensor(rng.uniform(-0.1, 0.1, (2000, 6)), dtype=torch.float32)

    def sample(size):
        rows = rng.integers(0, 20_000, size)
        return Batch(**{k: v[rows] for k, v in data.items()})

    rates = []
    for _ in range(args.repeats):
        tick = time.perf_counter()
        for _ in range(args.cycles):
            for _ in range(2):
                learner.critic_update(sample(BATCH_TD))
            q = sample(BATCH_ACTOR_Q)
            h = rng.integers(0, 2000, BATCH_HUMAN)
            learner.actor_update(q.xi, q.next_z, q.next_s, q.next_b, q.next_gripper,
                                 q.accepted, human[h], human_target[h], q.next_z)
        rates.append(args.cycles / (time.perf_counter() - tick))
    print(f"learner: {statistics.median(rates):.0f} joint cycles/s (median of "
          f"{args.repeats} x {args.cycles}; goal >= 500)")


if __name__ == "__main__":
    main()
