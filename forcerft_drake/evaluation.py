"""Seeded success counts over many episodes of a scenario (R29 protocol).

An evaluation of 30 trials takes 20-60 min here, so each finished episode is appended to a
progress file (JSON lines: a header with the scenario and the seeds, then one result per
line, flushed and synced), and an interrupted evaluation resumes from it with the episodes
it has (``forcerft evaluate --resume``). A line cut off by a kill is dropped on reading:
that episode runs again.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tqdm import tqdm

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.outputs import write_atomic


def progress_path(out: Path) -> Path:
    """Where the evaluation written to ``out`` keeps its progress."""
    out = Path(out)
    return out.with_name(out.name + ".part")


def _header(scenario, seeds) -> dict:
    """What a resumed evaluation must share with the interrupted one: every scenario key but
    the worker count, and the seeds. JSON-shaped, so that it compares equal when read back."""
    settings = json.loads(json.dumps(scenario.to_dict()))
    settings.get("evaluation", {}).pop("jobs", None)
    return {"scenario_settings": settings, "seeds": [int(s) for s in seeds]}


def _read_progress(path: Path, header: dict) -> list[dict]:
    """The results recorded in ``path`` by an evaluation of the same scenario and seeds."""
    lines = path.read_text().splitlines()
    try:
        saved = json.loads(lines[0]) if lines else None
    except ValueError:
        saved = None
    if saved != header:
        raise ForceRFTError(f"--resume: {path} records another scenario or other seeds; "
                            "nothing changed")
    results = []
    for line in lines[1:]:
        try:
            results.append(json.loads(line))
        except ValueError:  # the line a kill cut off
            break
    return results


def _append(handle, item: dict) -> None:
    handle.write(json.dumps(item) + "\n")
    handle.flush()
    os.fsync(handle.fileno())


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
             records: Path | None = None, progress: Path | None = None,
             resume: bool = False) -> dict:
    """Episodes of ``scenario`` on ``seeds`` (default: its ``evaluation`` section's) with
    ``jobs`` worker processes (default: the section's). With ``records`` (a directory), each
    episode of a prior controller writes its MCAP record there (``episode_<seed>.mcap``), so
    detector agreement and takeovers can be measured on evaluations too (R20). With
    ``progress`` (a file) each result is appended there as it comes; ``resume`` takes the
    results already there and runs the other seeds (module doc)."""
    from forcerft_drake.episode import load_scenario_actor

    section = scenario.evaluation
    if seeds is None:
        seeds = range(section.first_seed, section.first_seed + section.episodes)
    jobs = section.jobs if jobs is None else jobs
    actor = load_scenario_actor(scenario)  # loaded once for all episodes
    seeds = [int(s) for s in seeds]
    results, handle = [], None
    if progress is not None:
        header = _header(scenario, seeds)
        if resume:
            results = _read_progress(Path(progress), header)
            # Rewritten without a cut-off line, atomically: a kill now loses nothing.
            write_atomic(progress, "".join(json.dumps(item) + "\n"
                                           for item in (header, *results)))
            handle = open(progress, "a")
        else:
            handle = open(progress, "x")
            _append(handle, header)
    done = {r["seed"] for r in results}
    work = [(scenario, s, actor, None if records is None else str(records))
            for s in seeds if s not in done]
    try:
        with tqdm(total=len(seeds), initial=len(done), unit="episode",
                  disable=quiet) as bar:
            if jobs <= 1:
                outcomes = map(_episode, work)
                pool = None
            else:
                pool = ProcessPoolExecutor(max_workers=jobs)
                outcomes = pool.map(_episode, work)
            try:
                for result in outcomes:
                    results.append(result)
                    if handle is not None:
                        _append(handle, result)
                    bar.update(1)
            finally:
                if pool is not None:
                    pool.shutdown(cancel_futures=True)
    finally:
        if handle is not None:
            handle.close()
    return {
        "scenario": scenario.name, "task": scenario.task,
        "controller": "forcerft" if scenario.actor.checkpoint else scenario.controller,
        "actor": scenario.actor.checkpoint, "scenario_settings": scenario.to_dict(),
        **_totals(results, records=None if records is None else str(records))}


def _totals(results: list[dict], records: str | None) -> dict:
    results = sorted(results, key=lambda r: r["seed"])
    return {
        "episodes": len(results), "successes": sum(r["success"] for r in results),
        "protective_stops": sum(r["protective_stop"] for r in results),
        "timeouts": sum(r["timed_out"] for r in results),
        "resets_needed": sum(r.get("reset_needed", False) for r in results),
        "takeovers": sum(r.get("takeovers", 0) for r in results),
        "seeds": [r["seed"] for r in results], "records": records,
        "results": [{k: v for k, v in r.items() if k != "initial_state"} for r in results]}


def merge(evaluations: list[dict]) -> dict:
    """One evaluation from several of the same scenario on disjoint seeds (an evaluation
    split across processes or sessions): the totals recounted, the ``evaluation`` section
    naming the union's episodes and first seed."""
    def settings(evaluation):
        out = json.loads(json.dumps(evaluation["scenario_settings"]))
        out.pop("evaluation", None)
        return out

    first = evaluations[0]
    for other in evaluations[1:]:
        if settings(other) != settings(first) or other.get("actor") != first.get("actor"):
            raise ForceRFTError("merge: the evaluations are of different scenarios")
    results = [r for evaluation in evaluations for r in evaluation["results"]]
    seeds = [r["seed"] for r in results]
    if len(set(seeds)) != len(seeds):
        raise ForceRFTError("merge: the evaluations share seeds")
    records = {evaluation.get("records") for evaluation in evaluations}
    merged = {**first, **_totals(results, records.pop() if len(records) == 1 else None)}
    section = dict(first["scenario_settings"].get("evaluation", {}))
    section.update(episodes=len(seeds), first_seed=min(seeds))
    merged["scenario_settings"] = {**first["scenario_settings"], "evaluation": section}
    return merged
