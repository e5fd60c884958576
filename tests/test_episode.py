"""Episode outcomes (R29): success, timeout, and a protective stop that fails the trial."""

import numpy as np

from forcerft_drake.episode import run_episode
from forcerft_drake.scenario import Scenario, StationSection
from forcerft_drake.tasks.base import ScriptedController
from forcerft_drake.tasks.ring_on_peg import RingOnPeg

NO_CAMERAS = StationSection(cameras=False)


def ring(controller):
    return Scenario(task="ring_on_peg", controller=controller, station=NO_CAMERAS)


class ShortRing(RingOnPeg):
    time_limit = 2.0


class RunAway(ScriptedController):
    """Drives the TCP out of the workspace box, 3 cm per decision: faster than the
    reference's speed limit, so the stop comes in the fewest steps (issue 14)."""

    def decide(self, t, s, w, memory, context):
        target = np.array(s[:6])
        target[1] += 0.03
        return target, self.init.gripper_command


class RunAwayRing(ShortRing):
    time_limit = 30.0

    def make_controller(self, kind, init):
        return RunAway(init)


def test_do_nothing_times_out_without_success():
    result, _ = run_episode(ring("idle"), 5, task=ShortRing())
    assert result.timed_out and not result.success and not result.protective_stop
    assert result.duration == 2.0


def test_protective_stop_ends_the_episode_as_a_failure():
    result, _ = run_episode(ring("idle"), 5, task=RunAwayRing())
    assert result.protective_stop and not result.success and not result.timed_out
    assert result.stop_cause == "workspace"
    assert result.duration < RunAwayRing.time_limit


def test_same_seed_same_episode():
    a, _ = run_episode(ring("expert"), 3, task=ShortRing())
    b, _ = run_episode(ring("expert"), 3, task=ShortRing())
    assert a.final_task_state == b.final_task_state
