"""Seeded success counts over many episodes of a scenario (R29 protocol)."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tqdm import tqdm


def _episode(args):
    scenario, seed, actor, records = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from forcerft_drake import episode

    record = None if records is None else Path(records) / f"episode_{seed:05d}.mcap"
    result, _ = episode.run_episode(scenario, seed, actor=actor, record_path=record)
    return result.to_dict()


def evaluate(scenario, seeds=None, jobs: int | None = None, quiet: bool = False,
             records: Path | None = None) -> dict:
    """Episodes of ``scenario`` on ``seeds`` (default: its ``evaluation`` section's) with
    ``jobs`` worker processes (default: the section's). With ``records`` (a directory), each
    episode of a prior controller writes its MCAP record there (``episode_<seed>.mcap``), so
    detector agreement and takeovers can be measured on evaluations too (R20)."""
    from forcerft_drake.episode import load_scenario_actor

    section = scenario.evaluation
    if seeds is None:
        seeds = range(section.first_seed, section.first_seed + section.episodes)
    jobs = section.jobs if jobs is None else jobs
    actor = load_scenario_actor(scenario)  # loaded once for all episodes
    work = [(scenario, int(s), actor, None if records is None else str(records))
            for s in seeds]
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
        "controller": "forcerft" if scenario.actor.checkpoint else scenario.controller,
        "actor": scenario.actor.checkpoint, "scenario_settings": scenario.to_dict(),
        "episodes": len(results), "successes": sum(r["success"] for r in results),
        "protective_stops": sum(r["protective_stop"] for r in results),
        "timeouts": sum(r["timed_out"] for r in results),
        "resets_needed": sum(r.get("reset_needed", False) for r in results),
        "takeovers": sum(r.get("takeovers", 0) for r in results),
        "seeds": [r["seed"] for r in results],
        "records": None if records is None else str(records),
        "results": [{k: v for k, v in r.items() if k != "initial_state"} for r in results],
    }
