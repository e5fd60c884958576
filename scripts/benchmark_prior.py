"""Prior benchmarks (issue 3): chunk latency of each shipped prior and the SFT update time.

    .venv/bin/python scripts/benchmark_prior.py [--chunks 30] [--updates 40] \
        [--dataset runs/demos/plug_insertion]

With one torch thread: the median wall time of one 50 x 7 chunk (10 Euler steps, R7) from a
real station observation, for every checkpoint under models/priors/; the median time of one
batch-4 SFT update (data assembly, forward, backward, AdamW) when a dataset is given; and the
full-training wall times the shipped checkpoints recorded. Prints the 1-minute load average
too: on two shared cores, other processes inflate every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from forcerft_drake.controller import PRIORS_DIR


def observation(task_name: str) -> dict:
    """The observation the MotionPrior would hand over at t = 0 of seed 2000."""
    from forcerft_drake.stations.sim_station import SimStation, StationConfig
    from forcerft_drake.tasks import make_task

    task = make_task(task_name)
    station = SimStation(task, task.sample_initial_state(2000), StationConfig())
    context = station.CreateDefaultContext()
    station.set_initial_state(context)
    return {"tcp_state": np.array(station.GetOutputPort("tcp_state").Eval(context)),
            "wrench": np.zeros(6), "instruction": task.instruction,
            "images": {name: np.array(station.GetOutputPort(name).Eval(context).data)
                       for name in ("camera_ext", "camera_wrist")}}


def chunk_latency(checkpoint: Path, chunks: int) -> float:
    from forcerft_drake.prior.runtime import PriorPolicy

    prior = PriorPolicy(checkpoint)
    obs = observation(prior.stats.task)
    prior(obs)  # warm-up
    times = []
    for _ in range(chunks):
        tick = time.perf_counter()
        prior(obs)
        times.append(time.perf_counter() - tick)
    return statistics.median(times)


def update_time(dataset: Path, use_force: bool, updates: int) -> float:
    from forcerft_drake.prior.demo_data import DemoChunks, open_demos
    from forcerft_drake.prior.factory import make_policy, make_prior_config
    from forcerft_drake.prior.processor_force_smolvla import prepare_batch

    demos = DemoChunks(open_demos(dataset))
    stats = demos.statistics("benchmark")
    policy = make_policy(make_prior_config(use_force=use_force))
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)
    rng = np.random.default_rng(0)
    times = []
    for _ in range(updates + 3):
        tick = time.perf_counter()
        batch = prepare_batch(policy, demos.batch(rng.integers(0, demos.size, 4), stats))
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - tick)
    return statistics.median(times[3:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chunks", type=int, default=30)
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--dataset", type=Path, help="demonstrations for the update timing")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"load average (1 min) at start: {os.getloadavg()[0]:.2f}")
    for checkpoint in sorted(PRIORS_DIR.glob("*/*/config.json")):
        path = checkpoint.parent
        latency = chunk_latency(path, args.chunks)
        info = json.loads((path / "forcerft_prior.json").read_text()).get("training", {})
        wall = info.get("wall_time_s", info.get("wall_time_this_run_s", float("nan")))
        size = (path / "model.safetensors").stat().st_size / 1e6
        print(f"{path.parent.name:15s} {path.name:12s} chunk {1000 * latency:6.1f} ms  "
              f"checkpoint {size:.1f} MB  training {wall:.0f}"
              f" s  median update {1000 * info.get('update_time_median_s', float('nan')):.0f}"
              " ms (as trained)")
    if args.dataset:
        for use_force in (True, False):
            name = "force_prior" if use_force else "smolvla_sft"
            print(f"SFT update {name}: "
                  f"{1000 * update_time(args.dataset, use_force, args.updates):.1f} ms median")
    print(f"load average (1 min) at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
