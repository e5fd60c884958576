"""How much of a Python command's wall time the cyclic garbage collector takes (issue 14).

    .venv/bin/python scripts/gc_time.py [--freeze] -m MODULE [ARGS ...]

runs ``python -m MODULE ARGS`` in this process with a timer on every collection
(``gc.callbacks``) and prints, when it exits, the collections and their seconds per
generation and their share of the wall time. For example the main scenario's episode,
``-m forcerft_drake.cli run diagrams/plug_insertion.yaml --no-replay --quiet``, or the test
suite in one process, ``-m pytest -q -m 'not slow and not paced'``.

``--freeze`` imports pydrake, torch, lerobot and the package first, collects once and
moves everything then alive to the permanent generation (``gc.freeze``), so later
collections no longer traverse the imported modules' objects: the lever this script
measures (run it with and without, interleaved).
"""

from __future__ import annotations

import argparse
import atexit
import gc
import runpy
import sys
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--freeze", action="store_true",
                        help="gc.freeze() after the heavy imports")
    parser.add_argument("-m", dest="module", required=True,
                        help="the module to run; what follows it is the module's")
    # As python's own -m: the rest of the line is the module's (pytest has its own -m).
    split = sys.argv.index("-m") + 2 if "-m" in sys.argv else len(sys.argv)
    args, rest = parser.parse_args(sys.argv[1:split]), sys.argv[split:]

    started = time.perf_counter()
    counts, seconds, begun = [0, 0, 0], [0.0, 0.0, 0.0], [0.0]

    def timer(phase, info):
        if phase == "start":
            begun[0] = time.perf_counter()
        else:
            counts[info["generation"]] += 1
            seconds[info["generation"]] += time.perf_counter() - begun[0]

    def report():
        wall = time.perf_counter() - started
        spent = sum(seconds)
        print(f"gc_time: {wall:.1f} s wall; collections per generation {counts}, "
              f"{', '.join(f'{s:.2f}' for s in seconds)} s; gc {spent:.2f} s = "
              f"{100 * spent / wall:.1f} % (freeze: {args.freeze})", file=sys.stderr)

    gc.callbacks.append(timer)
    atexit.register(report)
    if args.freeze:
        import lerobot  # noqa: F401
        import pydrake.all  # noqa: F401
        import torch  # noqa: F401

        import forcerft_drake.cli  # noqa: F401

        gc.collect()
        gc.freeze()
    sys.argv = [args.module, *rest]
    runpy.run_module(args.module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
