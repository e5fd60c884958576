"""Real-time scheduling of the cell's paced loop (issue 12, station.hardware.
realtime_priority): the loop and the drivers' threads at SCHED_FIFO, the prior's worker at
the default scheduler, the loopback's devices one below and its simulated cell at the
default, everything restored at close, and a refusal by the kernel as one line."""

import os
import threading
from pathlib import Path

import pytest

from forcerft_drake.episode import run_paced
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.hardware import realtime
from forcerft_drake.scenario import load_scenario
from forcerft_drake.tasks import make_task

LOOPBACK = Path(__file__).resolve().parents[1] / "diagrams/hardware_loopback/plug_insertion.yaml"
pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux only")


def fifo_allowed() -> bool:
    try:
        previous = realtime.set_fifo(1)
    except ForceRFTError:
        return False
    realtime.restore(previous)
    return True


def in_thread(function):
    """``function()``'s result, run in a fresh thread (the policy is per thread: a test
    must not leave pytest's own thread real-time)."""
    out = {}
    thread = threading.Thread(target=lambda: out.update(value=function()))
    thread.start()
    thread.join()
    return out["value"]


def test_a_refusal_is_one_line_naming_the_key(monkeypatch):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(ForceRFTError) as error:
        realtime.set_fifo(10)
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith("station.hardware.realtime_priority:")
    assert "CAP_SYS_NICE" in message
    with pytest.raises(ValueError):
        realtime.set_fifo(0)


def test_the_scenario_checks_the_priority(tmp_path):
    for bad in (-1, 100):
        with pytest.raises(ForceRFTError, match="realtime_priority"):
            load_scenario(LOOPBACK, {"station.hardware.realtime_priority": bad})
    assert load_scenario(LOOPBACK, {}).station.hardware.realtime_priority == 0
    assert realtime.loopback_priority(1) == 1
    assert realtime.loopback_priority(20) == 19


@pytest.mark.skipif(not fifo_allowed(), reason="this process may not use SCHED_FIFO")
def test_threads_inherit_fifo_and_a_worker_returns_to_the_default():
    def body():
        before = realtime.current()
        previous = realtime.set_fifo(7)
        mine = realtime.current()
        child = in_thread(realtime.current)

        def worker():
            realtime.default_scheduling()
            return realtime.current()

        worker_after = in_thread(worker)
        realtime.restore(previous)
        return before, mine, child, worker_after, realtime.current()

    before, mine, child, worker, restored = in_thread(body)
    assert mine == (os.SCHED_FIFO, 7)
    assert child == (os.SCHED_FIFO, 7)  # the drivers' threads started after inherit it
    assert worker == (os.SCHED_OTHER, 0)  # the prior's worker gives the core back
    assert restored == before


@pytest.mark.skipif(not fifo_allowed(), reason="this process may not use SCHED_FIFO")
def test_a_loopback_episode_runs_its_loop_fifo_and_restores_it_at_close():
    seen = {}

    def look(station):
        seen["loop"] = realtime.current()
        seen["processes"] = {p.name: (os.sched_getscheduler(p.pid),
                                      os.sched_getparam(p.pid).sched_priority)
                             for p in station._processes}
        receiver = station.devices.ft._thread.native_id  # the HEX-E driver's thread
        seen["receiver"] = (os.sched_getscheduler(receiver),
                            os.sched_getparam(receiver).sched_priority)

    def body():
        # Whatever this thread inherited (a test before this one may have left pytest's
        # thread real-time), the cell must come up at the default scheduler.
        realtime.set_fifo(3)
        before = realtime.current()
        scenario = load_scenario(LOOPBACK, {"controller": "expert",
                                            "station.hardware.ft_timeout": 0.25,
                                            "station.hardware.realtime_priority": 20})
        task = make_task("plug_insertion")
        task.time_limit = 0.8
        station, status, t, injected = run_paced(scenario, task, look, at=0.3)
        return before, injected, realtime.current()

    before, injected, after = in_thread(body)
    assert injected, "the episode ended before the check"
    assert seen["loop"] == (os.SCHED_FIFO, 20)
    assert seen["processes"] == {"forcerft-loopback-cell": (os.SCHED_OTHER, 0),
                                 "forcerft-loopback-devices": (os.SCHED_FIFO, 19)}
    assert seen["receiver"] == (os.SCHED_FIFO, 20)
    assert after == before  # close() gave the default scheduler back


@pytest.mark.skipif(not fifo_allowed(), reason="this process may not use SCHED_FIFO")
def test_the_priors_worker_thread_runs_at_the_default_scheduler():
    import numpy as np

    from forcerft_drake.systems.motion_prior import _Inference

    def policy(observation):
        policy.seen = realtime.current()
        return np.zeros((50, 7))

    def body():
        previous = realtime.set_fifo(5)
        inference = _Inference(lambda: policy({}), 1, 0.0, np.zeros(7))
        inference.wait(10.0)
        realtime.restore(previous)
        return inference.actions().shape

    assert in_thread(body) == (50, 7)
    assert policy.seen == (os.SCHED_OTHER, 0)
