"""Prior benchmarks (issue 3): chunk latency of each shipped prior and the SFT update time.

    .venv/bin/python scripts/benchmark_prior.py [--chunks 30] [--updates 40] \
        [--dataset runs/demos/plug_insertion] [--backbone DIR [--freeze-vision]] [--server]

With one torch thread: the median wall time of one 50 x 7 chunk (10 Euler steps, R7) from a
real station observation, for every checkpoint under models/priors/; the median time of one
batch-4 SFT update (data assembly, forward, backward, AdamW) when a dataset is given; and the
full-training wall times the shipped checkpoints recorded. With ``--backbone`` it times
untrained priors on that backbone instead (latency does not depend on the weights), decoded as
``PriorPolicy`` decodes, with the median CPU time of the chunk beside the wall time (where the
two differ, the process waited for a core), and the update with it (``--freeze-vision``:
lerobot's frozen vision encoder). With ``--server`` each shipped prior's chunk is also timed
through lerobot's async policy server on loopback (a subprocess: ``python -m
lerobot_policy_force_smolvla.policy_server``, one torch thread, no pacing), as the
MotionPrior's client (``prior.remote``) sees it: send, infer, receive. Prints
the 1-minute load average too: on two shared cores, other processes inflate every figure (and
the server shares them with the client here).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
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


def start_server() -> tuple[subprocess.Popen, str, Path]:
    """A policy server subprocess on a free loopback port; its log goes to a temporary file."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    workdir = Path(tempfile.mkdtemp(prefix="policy_server_"))  # lerobot writes logs/ there
    log = open(workdir / "server.log", "w")  # the server writes it as long as it runs
    server = subprocess.Popen(
        [sys.executable, "-m", "lerobot_policy_force_smolvla.policy_server",
         "--host=127.0.0.1", f"--port={port}", "--inference_latency=0"],
        cwd=workdir, env={**os.environ, "OMP_NUM_THREADS": "1"}, stdout=log,
        stderr=subprocess.STDOUT)
    return server, f"127.0.0.1:{port}", workdir


def server_chunk_latency(checkpoint: Path, chunks: int, address: str) -> tuple[float, ...]:
    """Chunks in process and through the server, alternated so that both see the same load
    of the shared cores: the medians of each and of the paired differences (s). The first
    connection waits up to a minute for the server to come up."""
    from forcerft_drake.errors import ForceRFTError
    from forcerft_drake.prior.remote import RemotePriorPolicy
    from forcerft_drake.prior.runtime import PriorPolicy

    deadline = time.monotonic() + 60
    while True:
        try:
            remote = RemotePriorPolicy(checkpoint, address)
            break
        except ForceRFTError as error:
            if "UNAVAILABLE" not in str(error) or time.monotonic() > deadline:
                raise
            time.sleep(1.0)
    local = PriorPolicy(checkpoint)
    obs = observation(remote.stats.task)
    remote(obs), local(obs)  # warm-up
    served, in_process = [], []
    for _ in range(chunks):
        remote(obs)
        served.append(remote.last_round_trip_s)
        tick = time.perf_counter()
        local(obs)
        in_process.append(time.perf_counter() - tick)
    remote.close()
    return (statistics.median(in_process), statistics.median(served),
            statistics.median(b - a for a, b in zip(in_process, served, strict=True)))


def fresh_chunk_latency(backbone: str, use_force: bool, chunks: int) -> tuple[float, float]:
    """The chunk latency of an untrained prior on ``backbone``, decoded as ``PriorPolicy``
    decodes (cached denoising): timing does not depend on the weights, so a backbone can be
    judged before any SFT. The medians of wall and of CPU time (s): on shared cores the wall
    time includes waiting for one."""
    from forcerft_drake.prior.factory import make_policy, make_prior_config
    from forcerft_drake.prior.modeling_force_smolvla import enable_cached_denoising
    from forcerft_drake.prior.processor_force_smolvla import prepare_batch

    policy = make_policy(make_prior_config(use_force=use_force, backbone=backbone)).eval()
    enable_cached_denoising(policy.model)
    obs = observation("plug_insertion")
    raw = {"observation.state": torch.zeros(1, 7), "observation.wrench": torch.zeros(1, 6),
           "task": [obs["instruction"]]}
    for camera, key in zip(("camera_ext", "camera_wrist"), policy.config.image_features,
                           strict=True):
        raw[key] = torch.from_numpy(obs["images"][camera].transpose(2, 0, 1).copy())[None] / 255
    times, cpu_times = [], []
    for _ in range(chunks + 1):
        tick, cpu_tick = time.perf_counter(), time.thread_time()
        with torch.inference_mode():
            policy.predict_action_chunk(prepare_batch(policy, raw))
        times.append(time.perf_counter() - tick)
        cpu_times.append(time.thread_time() - cpu_tick)
    return statistics.median(times[1:]), statistics.median(cpu_times[1:])


def update_time(dataset: Path, use_force: bool, updates: int, backbone: str | None = None,
                freeze_vision: bool = False) -> float:
    from forcerft_drake.prior.demo_data import DemoChunks, open_demos
    from forcerft_drake.prior.factory import make_policy, make_prior_config
    from forcerft_drake.prior.processor_force_smolvla import prepare_batch

    demos = DemoChunks(open_demos(dataset))
    stats = demos.statistics("benchmark")
    extra = {"backbone": backbone} if backbone else {}
    policy = make_policy(make_prior_config(use_force=use_force,
                                           freeze_vision_encoder=freeze_vision, **extra))
    optimizer = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad],
                                  lr=1e-4)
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
    parser.add_argument("--backbone", help="time fresh priors on this backbone instead of "
                        "the shipped checkpoints (e.g. models/smolvlm2_station)")
    parser.add_argument("--freeze-vision", action="store_true",
                        help="update timing with the vision encoder frozen")
    parser.add_argument("--server", action="store_true",
                        help="also time the chunks through a loopback policy server")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"load average (1 min) at start: {os.getloadavg()[0]:.2f}")
    if args.backbone:
        for use_force in (True, False):
            name = "force_prior" if use_force else "smolvla_sft"
            latency, cpu = fresh_chunk_latency(args.backbone, use_force, args.chunks)
            print(f"{args.backbone} {name}: chunk {1000 * latency:.1f} ms "
                  f"(CPU {1000 * cpu:.1f} ms)")
    server, address, workdir = start_server() if args.server else (None, None, None)
    for checkpoint in ([] if args.backbone else sorted(PRIORS_DIR.glob("*/*/config.json"))):
        path = checkpoint.parent
        latency = chunk_latency(path, args.chunks)
        if server is not None:
            local, remote, added = server_chunk_latency(path, args.chunks, address)
            print(f"{path.parent.name:15s} {path.name:12s} chunk in process {1000 * local:6.1f}"
                  f" ms, through the policy server {1000 * remote:6.1f} ms, added (paired) "
                  f"{1000 * added:+.1f} ms")
        info = json.loads((path / "forcerft_prior.json").read_text()).get("training", {})
        wall = info.get("wall_time_s", info.get("wall_time_this_run_s", float("nan")))
        size = (path / "model.safetensors").stat().st_size / 1e6
        print(f"{path.parent.name:15s} {path.name:12s} chunk {1000 * latency:6.1f} ms  "
              f"checkpoint {size:.1f} MB  training {wall:.0f}"
              f" s  median update {1000 * info.get('update_time_median_s', float('nan')):.0f}"
              " ms (as trained)")
    if server is not None:
        server.terminate()
        server.wait(10)
        print(f"policy server log: {workdir / 'server.log'}")
    if args.dataset:
        for use_force in (True, False):
            name = "force_prior" if use_force else "smolvla_sft"
            median = update_time(args.dataset, use_force, args.updates, args.backbone,
                                 args.freeze_vision)
            print(f"SFT update {name}{' (vision frozen)' if args.freeze_vision else ''}: "
                  f"{1000 * median:.1f} ms median")
    print(f"load average (1 min) at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
