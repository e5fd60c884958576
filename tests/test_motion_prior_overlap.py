"""The MotionPrior decodes a chunk in a thread over its simulated latency (issue 14): the
chunks, their t_ref and the decisions are those of the sequential computation, bit for bit,
because only ``prepare`` (in the diagram's thread) touches the random stream (R5, R9-R11)."""

import threading
import time

import numpy as np
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from test_scheduler_systems import wire

from forcerft_drake.systems.chunk_schedule import HORIZON


class NoisyPolicy:
    """Draws its chunk's noise in ``prepare`` and decodes it slowly in ``run``, as
    PriorPolicy does; records which thread did what."""

    def __init__(self, seconds=0.02):
        self.seconds = seconds
        self.rng = np.random.default_rng(7)
        self.prepared, self.decoded = [], []

    def prepare(self, observation):
        self.prepared.append(threading.current_thread().name)
        noise = self.rng.normal(size=(HORIZON, 7))

        def run():
            self.decoded.append(threading.current_thread().name)
            time.sleep(self.seconds)  # releases the GIL, as torch's kernels do
            actions = 0.001 * noise
            actions[:, 0] += 0.001 * np.arange(HORIZON) + observation["time"]
            return actions
        return run

    def __call__(self, observation):
        return self.prepare(observation)()


def decisions(overlap, takeover_times=None, until=2.0):
    builder = DiagramBuilder()
    policy = NoisyPolicy()
    prior, scheduler = wire(builder, policy, 0.05, np.zeros(6), 1.0, takeover_times,
                            overlap=overlap)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    seen = []
    for t in np.arange(0.1, until, 0.1):
        simulator.AdvanceTo(t - 1e-6)
        context = scheduler.GetMyContextFromRoot(simulator.get_context())
        seen.append((np.array(scheduler.GetOutputPort("base_command").Eval(context)),
                     np.array(scheduler.GetOutputPort("selection").Eval(context))))
    prior.finish()
    return seen, policy


def test_overlapped_decoding_gives_the_sequential_decisions():
    for takeover in (None, (0.45, 0.95)):  # with requests invalidated by a takeover (R11)
        overlapped, policy = decisions(True, takeover)
        sequential, plain = decisions(False, takeover)
        assert len(policy.prepared) > 5
        for (base_a, sel_a), (base_b, sel_b) in zip(overlapped, sequential, strict=True):
            np.testing.assert_array_equal(base_a, base_b)
            np.testing.assert_array_equal(sel_a, sel_b)
        main = threading.main_thread().name
        assert set(policy.prepared) == {main} and set(policy.decoded) == {
            "forcerft-motion-prior"}
        assert set(plain.decoded) == {main}


def test_finish_waits_for_the_decoding_in_flight():
    builder = DiagramBuilder()
    policy = NoisyPolicy(seconds=0.3)
    prior, _ = wire(builder, policy, 0.05, np.zeros(6), 1.0)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    simulator.AdvanceTo(0.05)  # requested and observed, not yet published
    assert len(policy.prepared) == 1 and not policy.decoded[1:]
    start = time.perf_counter()
    prior.finish()
    assert time.perf_counter() - start > 0.1  # it waited for the 0.3 s decoding
    assert len(policy.decoded) == 1


def test_prior_policy_draws_its_noise_in_prepare(tmp_path):
    """Decodings run in any order give the chunks of sequential calls from the same seed."""
    from test_prior_controller import _save_untrained

    from forcerft_drake.prior.runtime import PriorPolicy

    policy = PriorPolicy(_save_untrained(tmp_path / "prior", use_force=True))
    rng = np.random.default_rng(0)
    observation = {"images": {c: rng.integers(0, 255, (*policy.image_size, 3), np.uint8)
                              for c in ("camera_ext", "camera_wrist")},
                   "tcp_state": np.array([0.5, 0.0, 0.2, np.pi, 0.0, 0.3, 0.04]),
                   "wrench": np.zeros(6), "instruction": ""}
    policy.reset(3)
    first, second = policy(observation), policy(observation)
    assert not np.allclose(first, second)  # the noise differs from chunk to chunk
    policy.reset(3)
    run_first, run_second = policy.prepare(observation), policy.prepare(observation)
    torch.manual_seed(99)  # the stream after prepare is not the decodings' business
    np.testing.assert_array_equal(run_second(), second)
    np.testing.assert_array_equal(run_first(), first)
