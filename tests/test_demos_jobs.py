"""collect-demos --jobs: the scripted expert's episodes run in worker processes, and the
dataset, its progress and its resume are those of one process, seed by seed. The episodes
here are made up (a few frames each, seed 1 failing) and the workers are threads, so that
the fake reaches them; the slow test runs the real expert in spawned processes."""

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from forcerft_drake import demos
from forcerft_drake.demos import CAMERAS, IMITABLE, collect_demos
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.scenario import Scenario, default_scenario, load_scenario

FAILING = {1, 4}


def _fake_episode(scenario, seed, task=None, device=None):
    size = (scenario.station.camera_height, scenario.station.camera_width, 3)
    frames = [{**{key: np.full(size, 10 * seed + i, np.uint8) for key in CAMERAS.values()},
               "observation.state": np.full(7, seed + 0.1 * i, np.float32),
               "observation.wrench": np.zeros(6, np.float32),
               "action": np.full(7, seed + 0.1 * (i + 1), np.float32),
               IMITABLE: np.ones(1, np.float32)} for i in range(3)]
    return SimpleNamespace(success=seed not in FAILING, final_task_state={}), frames


@pytest.fixture
def fake(monkeypatch):
    monkeypatch.setattr(demos, "record_episode", _fake_episode)
    monkeypatch.setattr(demos, "worker_pool", lambda jobs: ThreadPoolExecutor(jobs))


def _frames(dataset: Path) -> pd.DataFrame:
    files = sorted((dataset / "data").rglob("*.parquet"))
    return pd.concat([pd.read_parquet(path) for path in files], ignore_index=True)


def _progress(out: Path) -> dict:
    saved = json.loads((out / demos.DEMO_SUMMARY).read_text())
    return {k: saved[k] for k in ("seeds_kept", "seeds_failed", "frames", "next_seed")}


def test_workers_keep_the_seeds_in_order_and_write_one_process_dataset(fake, tmp_path):
    one, three = tmp_path / "one", tmp_path / "three"
    scenario = Scenario(task="plug_insertion")
    assert collect_demos(scenario, 4, one).seeds_kept == [0, 2, 3, 5]
    assert collect_demos(scenario, 4, three, jobs=3).seeds_kept == [0, 2, 3, 5]
    assert _progress(three) == _progress(one)
    assert _progress(three)["seeds_failed"] == [1, 4]
    a, b = _frames(one), _frames(three)
    pd.testing.assert_frame_equal(a, b)
    # Episode k holds seed kept[k]'s frames: the order is the seeds', not the finishing.
    first_state = [a["observation.state"][a["episode_index"] == k].iloc[0][0]
                   for k in range(4)]
    assert np.allclose(first_state, [0, 2, 3, 5])


def test_an_interrupted_parallel_collection_resumes_as_one_process(fake, tmp_path):
    whole, stopped = tmp_path / "whole", tmp_path / "stopped"
    scenario = Scenario(task="plug_insertion")
    collect_demos(scenario, 4, whole)

    def stop_after_two(summary, result):
        if summary.attempts == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect_demos(scenario, 4, stopped, progress=stop_after_two, jobs=2)
    assert _progress(stopped)["seeds_kept"] == [0]
    collect_demos(scenario, 4, stopped, resume=True, jobs=2)
    assert _progress(stopped) == _progress(whole)
    pd.testing.assert_frame_equal(_frames(stopped), _frames(whole))


def test_the_attempts_bound_holds_with_workers(fake, tmp_path, monkeypatch):
    calls = []

    def counted(scenario, seed, task=None, device=None):
        calls.append(seed)
        return _fake_episode(scenario, seed)

    monkeypatch.setattr(demos, "record_episode", counted)
    with pytest.raises(ForceRFTError, match="only 1 of 4 demonstrations succeeded in 2"):
        collect_demos(Scenario(task="plug_insertion"), 4, tmp_path / "d", max_attempts=2,
                      jobs=3)
    assert sorted(calls) == [0, 1]


def test_jobs_need_the_scripted_expert(tmp_path):
    human = load_scenario(default_scenario("plug_insertion"),
                          {"operator.kind": "keyboard", "controller": "teleop"})
    with pytest.raises(ForceRFTError, match="one episode at a time"):
        collect_demos(human, 2, tmp_path / "d", jobs=2)
    with pytest.raises(ForceRFTError, match="--jobs must be at least 1"):
        collect_demos(Scenario(task="plug_insertion"), 2, tmp_path / "d", jobs=0)
    assert not (tmp_path / "d").exists()


def test_a_closed_process_pool_ends_its_running_workers():
    # The path of every parallel collection's end: the consumer closes the episodes'
    # generator at its yield, and the pool is shut down without waiting.
    import multiprocessing
    import multiprocessing.connection
    import time
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn"))
    assert pool.submit(abs, -1).result(timeout=60) == 1  # a worker has started
    futures = [pool.submit(time.sleep, 60) for _ in range(2)]
    deadline = time.monotonic() + 60
    while not all(future.running() for future in futures) and time.monotonic() < deadline:
        time.sleep(0.05)
    processes = list(pool._processes.values())
    assert len(processes) == 2
    started = time.monotonic()
    demos.end_pool(pool, wait=False)
    # A child's sentinel, not is_alive(): within the suite something else may reap the
    # child first, and is_alive() then reads a reaped child as running.
    sentinels = {process.sentinel for process in processes}
    while sentinels and time.monotonic() - started < 20:  # ended, not awaited
        sentinels -= set(multiprocessing.connection.wait(list(sentinels), timeout=1))
    assert not sentinels


@pytest.mark.slow
def test_spawned_workers_record_the_expert_as_one_process(plug_demos, tmp_path):
    out = tmp_path / "two"
    assert collect_demos(Scenario(task="plug_insertion"), 2, out, jobs=2).seeds_kept == [0, 1]
    mine, theirs = _frames(out), _frames(plug_demos)
    mine = mine[mine["episode_index"] == 0].reset_index(drop=True)
    pd.testing.assert_frame_equal(mine, theirs)
