"""How much a decoding thread slows down beside a busy diagram thread (issue 14).

In simulation the MotionPrior decodes each chunk in a thread while the diagram's thread
advances the plant (systems/motion_prior.py). Both share one interpreter lock: the
decoding's Python (module calls between torch kernels) waits while the diagram's Python
systems run, and the other way round. This script decodes chunks of a shipped prior in a
thread while the main thread, for each mode given:

- ``sleep``: does nothing (the chunk alone);
- ``python``: runs Python without pause (holds the lock but for the interpreter's switches;
  three chunks only, as each takes seconds);
- ``mixed``: alternates 150 us of small numpy calls (as the station's Python systems do)
  with two 160 x 160 matrix products, which release the lock (as the plant's step does).

It prints the median wall and CPU time of a chunk in each mode.

Usage: OMP_NUM_THREADS=1 .venv/bin/python scripts/decoding_contention.py [--prior DIR]
           [--chunks 25] [MODE ...]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchmark_prior import observation  # noqa: E402

MODES = ("sleep", "python", "mixed")


def busy(mode: str, stop: threading.Event) -> None:
    x, a = np.zeros(7), np.random.default_rng(0).random((160, 160))
    while not stop.is_set():
        if mode == "sleep":
            stop.wait(0.01)
            continue
        start = time.perf_counter()
        while time.perf_counter() - start < 150e-6:
            x = np.clip(x + 1.0, 0.0, 5.0)
        if mode == "mixed":
            a @ a
            a @ a


def timed_beside(mode: str, decode, chunks: int) -> tuple[list[float], list[float]]:
    """Wall and CPU seconds of ``chunks`` decodings in a thread, the main thread ``busy``."""
    stop, walls, cpus = threading.Event(), [], []

    def run():
        for _ in range(chunks):
            tick, cpu_tick = time.perf_counter(), time.thread_time()
            decode()
            walls.append(time.perf_counter() - tick)
            cpus.append(time.thread_time() - cpu_tick)
        stop.set()

    thread = threading.Thread(target=run)
    thread.start()
    busy(mode, stop)
    thread.join()
    return walls, cpus


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modes", nargs="*", default=list(MODES), choices=MODES)
    parser.add_argument("--prior", default="models/priors/plug_insertion/force_prior")
    parser.add_argument("--chunks", type=int, default=25)
    args = parser.parse_args()
    torch.set_num_threads(1)
    from forcerft_drake.prior.runtime import PriorPolicy

    prior = PriorPolicy(args.prior)
    obs = observation(prior.stats.task)
    prior(obs)  # warm-up
    for mode in args.modes:
        chunks = min(3, args.chunks) if mode == "python" else args.chunks
        walls, cpus = timed_beside(mode, lambda: prior(obs), chunks)
        print(f"{mode:7s} chunk wall {statistics.median(walls) * 1e3:7.1f} ms, "
              f"CPU {statistics.median(cpus) * 1e3:6.1f} ms (medians of {chunks})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
