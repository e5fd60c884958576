"""Seeded success counts over many episodes (R29 protocol, scripted controllers)."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

from tqdm import tqdm


def _episode(args):
    scenario, controller, seed, actor = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from forcerft_drake.episode import run_episode
    from forcerft_drake.tasks import make_task

    weights, mask = actor if actor is not None else (None, "full")
    result, _ = run_episode(make_task(scenario.task), seed, controller, scenario.station,
                            prior_path=scenario.prior, prior_latency=scenario.prior_latency,
                            operator=scenario.operator, actor_weights=weights,
                            input_mask=mask)
    return result.to_dict()


def evaluate(scenario, controller: str, seeds, jobs: int = 1, quiet: bool = False) -> dict:
    actor = None  # (weights, input mask), loaded once for all episodes
    if scenario.actor is not None:
        from forcerft_drake.rl.checkpoints import load_actor

        actor = load_actor(scenario.actor)
    work = [(scenario, controller, int(s), actor) for s in seeds]
    results = []
    with tqdm(total=len(work), unit="episode", disable=quiet) as bar:
        if jobs <= 1:
            for item in work:
                results.append(_episode(item))
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                for result in pool.map(_episode, work):
                    results.append(result)
                    bar.update(1)
    results.sort(key=lambda r: r["seed"])
    return {
        "scenario": scenario.name, "task": scenario.task,
        "controller": "forcerft" if scenario.actor else controller, "actor": scenario.actor,
        "episodes": len(results), "successes": sum(r["success"] for r in results),
        "protective_stops": sum(r["protective_stop"] for r in results),
        "timeouts": sum(r["timed_out"] for r in results),
        "resets_needed": sum(r.get("reset_needed", False) for r in results),
        "takeovers": sum(r.get("takeovers", 0) for r in results),
        "seeds": [r["seed"] for r in results],
        "results": [{k: v for k, v in r.items() if k != "initial_state"} for r in results],
    }
