"""MotionPrior: answers chunk requests after an inference latency (R5, R9, DESIGN.md).

In simulation the latency is simulated time, so runs are deterministic: the prior polls for
requests at the model rate, takes the observation when it first sees a request (that time is
the chunk's t_ref, R9) and publishes the chunk at its first poll at or after
t_ref + latency. The policy is any callable ``policy(observation) -> (H, 7)`` array of actions
normalized relative to the observation's ``tcp_state`` (R3, R5); the force-conditioned SmolVLA
plugs in here, either in this process (``prior.runtime.PriorPolicy``) or behind lerobot's async
policy server, whose client is the same kind of callable (``prior.remote.RemotePriorPolicy``,
scenario key ``prior.server``: HOST:PORT). This system imports neither: the episode hands it one.

On a paced station (``latency=None``) the latency is the real one: a chunk (64-90 ms for the
force prior) computed inside a Drake event would stall the whole diagram, the station's 4 ms
watchdog ticks and the 10 Hz decisions included. So the policy runs in a worker thread
(torch releases the GIL in its kernels) and the poll, at ``worker_poll_period``, publishes
the chunk at the first poll after it is done. The chunk keeps its observation time as t_ref,
so the scheduler's slot selection skips what the inference took (R9), and a chunk that took
longer than the horizon has expired when it arrives and is replanned (R9, R10). One
inference runs at a time; a result for a request the scheduler has since replaced (R11) is
dropped. Worker mode holds its thread outside the context, so it serves one live context.

In simulation a policy with ``prepare(observation) -> run`` (``PriorPolicy``, and
``RemotePriorPolicy``, the policy server's client: each draws the chunk's noise in
``prepare``, its only use of the random stream) has ``run()`` computed in a thread from the
request until the publishing poll, while the simulator advances the plant over the
simulated latency (``overlap``, default on). The chunk, its t_ref and its publication time
are those of the sequential computation, bit for bit; only the wall time changes, and only
where a second core is free (README, "Simulation speed"). The threads live outside the
context, keyed by request id, so an overlapping prior also serves one live context; plain
callables are computed in the poll, as before.

``set_frame_check(fresh)`` gates every query on ``fresh()`` (the hardware station's camera
frames not older than its ``camera_max_age``): while it is false the request waits, no
observation is taken and the decision holds (R4, R20: no new decision), as the station holds
the targets for stale frames.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgb8U

from forcerft_drake.hardware.realtime import default_scheduling
from forcerft_drake.systems.chunk_schedule import F_MODEL, HORIZON, Chunk

# s between a paced prior's polls: a chunk done just before a decision tick is published at
# a poll before it (a poll at the tick itself is seen by the scheduler one decision later).
WORKER_POLL_PERIOD = 0.01


@dataclass(frozen=True)
class Message:
    """What travels on the abstract request/chunk ports (pydrake values cannot be None)."""

    request: tuple[int, float] | None = None  # (request id, time issued)
    chunk: Chunk | None = None


class _Inference:
    """One chunk's decoding, ``run()``, in a daemon thread (a hung policy must not keep the
    process), or in the caller's thread when not ``threaded``."""

    def __init__(self, run: Callable[[], np.ndarray], request_id: int, t_ref: float,
                 state: np.ndarray, threaded: bool = True):
        self.request_id, self.t_ref, self.state = request_id, t_ref, state
        self.started = time.perf_counter()
        self.seconds = None
        self._actions = None
        self._error = None
        self._done = threading.Event()
        if threaded:
            threading.Thread(target=self._in_thread, args=(run,), daemon=True,
                             name="forcerft-motion-prior").start()
        else:
            self._run(run)

    def _in_thread(self, run) -> None:
        # Started by a real-time paced loop (station.hardware.realtime_priority), this
        # thread inherited SCHED_FIFO: the loop's core must stay the loop's.
        default_scheduling()
        self._run(run)

    def _run(self, run) -> None:
        try:
            self._actions = np.asarray(run(), dtype=float)
        except BaseException as error:  # noqa: BLE001 - re-raised in the diagram's thread
            self._error = error
        finally:
            self.seconds = time.perf_counter() - self.started
            self._done.set()

    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    def actions(self) -> np.ndarray:
        self._done.wait()
        if self._error is not None:
            raise self._error
        return self._actions


def _checked(actions: np.ndarray) -> np.ndarray:
    if actions.shape != (HORIZON, 7):
        raise ValueError(f"policy returned actions of shape {actions.shape}, "
                         f"expected ({HORIZON}, 7)")
    return actions


class MotionPrior(LeafSystem):
    """Inputs ``request`` (Message), ``tcp_state`` (7), ``wrench`` (6, filtered, R1) and one
    ImageRgb8U input per name in ``cameras``; output ``chunk`` (Message with the newest
    published Chunk). The policy sees ``{"time", "tcp_state", "wrench", "images": {camera:
    (H, W, 3) uint8}, "instruction"}``. ``latency``: simulated seconds per chunk, or None for
    the real inference time in a worker thread (paced stations, module doc). ``overlap``:
    decode over the simulated latency in a thread, where the policy can (module doc)."""

    def __init__(self, policy: Callable[[dict], np.ndarray], latency: float | None = 0.05,
                 poll_period: float = 1.0 / F_MODEL, cameras: tuple[str, ...] = (),
                 image_size: tuple[int, int] = (128, 128), instruction: str = "",
                 worker_poll_period: float = WORKER_POLL_PERIOD, overlap: bool = True):
        super().__init__()
        if latency is not None and latency < 0:
            raise ValueError("latency must be non-negative")
        self._policy = policy
        self._latency = latency
        self._instruction = instruction
        self._fresh: Callable[[], bool] | None = None
        self._job: _Inference | None = None
        # Simulation: the decodings still to be published or dropped, by request id.
        self._decodings: dict[int, _Inference] = {}
        self._overlap = overlap and hasattr(policy, "prepare")
        # Wall-clock record: seconds per chunk, polls held on stale frames (worker mode), and
        # the seconds the diagram's thread waited for overlapped decodings (profiling).
        self.chunk_seconds: list[float] = []
        self.stale_holds = 0
        self.waited_seconds = 0.0
        self._request = self.DeclareAbstractInputPort("request", AbstractValue.Make(Message()))
        self._tcp_state = self.DeclareVectorInputPort("tcp_state", 7)
        self._wrench = self.DeclareVectorInputPort("wrench", 6)
        width, height = image_size
        self._cameras = {name: self.DeclareAbstractInputPort(
            name, AbstractValue.Make(ImageRgb8U(width, height))) for name in cameras}
        self._state = self.DeclareAbstractState(AbstractValue.Make(
            {"handled": -1, "in_flight": None, "ready_at": np.inf, "result": None}))
        self.DeclareAbstractOutputPort("chunk", lambda: AbstractValue.Make(Message()),
                                       self._calc_chunk,
                                       {self.abstract_state_ticket(self._state)})
        if latency is None:
            self.DeclarePeriodicUnrestrictedUpdateEvent(worker_poll_period, 0.0,
                                                        self._poll_worker)
        else:
            self.DeclarePeriodicUnrestrictedUpdateEvent(poll_period, 0.0, self._poll)

    @property
    def in_worker(self) -> bool:
        return self._latency is None

    def set_frame_check(self, fresh: Callable[[], bool] | None) -> None:
        """Query the policy only while ``fresh()`` is true (module doc)."""
        self._fresh = fresh

    def _calc_chunk(self, context, output):
        output.set_value(Message(chunk=context.get_abstract_state(self._state)
                                 .get_value()["result"]))

    def _new_request(self, context, memory: dict):
        """The request not yet handled, unless the frames are stale (then it waits)."""
        request = self._request.Eval(context).request
        if request is None or request[0] == memory["handled"]:
            return None
        if self._fresh is not None and not self._fresh():
            self.stale_holds += 1
            return None
        return request

    def _observe(self, context) -> tuple[np.ndarray, dict]:
        s = np.array(self._tcp_state.Eval(context))
        return s, {"time": context.get_time(), "tcp_state": s,
                   "wrench": np.array(self._wrench.Eval(context)),
                   "images": {name: np.array(port.Eval(context).data)
                              for name, port in self._cameras.items()},
                   "instruction": self._instruction}

    def _run_of(self, observation: dict) -> Callable[[], np.ndarray]:
        prepare = getattr(self._policy, "prepare", None)
        if prepare is not None:
            return prepare(observation)
        return lambda: self._policy(observation)

    def _poll(self, context, state):
        memory = dict(context.get_abstract_state(self._state).get_value())
        t = context.get_time()
        request = self._new_request(context, memory)
        if request is not None:
            s, observation = self._observe(context)
            self._decodings[request[0]] = _Inference(
                self._run_of(observation), request[0], t, s, threaded=self._overlap)
            memory.update(handled=request[0], in_flight=request[0],
                          ready_at=t + self._latency)
        if memory["in_flight"] is not None and t >= memory["ready_at"] - 1e-9:
            memory.update(result=self._publish(memory["in_flight"]), in_flight=None,
                          ready_at=np.inf)
        state.get_mutable_abstract_state(self._state).set_value(memory)

    def _publish(self, request_id: int) -> Chunk:
        """The decoded chunk of ``request_id``, waited for; decodings of the requests it
        replaced (R11) are forgotten, their results unread."""
        job = self._decodings.pop(request_id, None)
        if job is None:
            raise RuntimeError("MotionPrior: no decoding for the request in this context; "
                               "one prior serves one live context")
        for older in [k for k in self._decodings if k < request_id]:
            del self._decodings[older]
        started = time.perf_counter()
        actions = _checked(job.actions())
        self.waited_seconds += time.perf_counter() - started
        self.chunk_seconds.append(job.seconds)
        return Chunk(job.request_id, job.t_ref, job.state, actions)

    def _poll_worker(self, context, state):
        memory = dict(context.get_abstract_state(self._state).get_value())
        job = self._job
        if job is not None and job.done():
            # Published even if the scheduler has replaced its request meanwhile: it drops
            # results of invalidated requests itself (R11).
            self._job = None
            actions = _checked(job.actions())
            self.chunk_seconds.append(job.seconds)
            memory.update(result=Chunk(job.request_id, job.t_ref, job.state, actions),
                          in_flight=None)
        if self._job is None:
            request = self._new_request(context, memory)
            if request is not None:
                s, observation = self._observe(context)
                self._job = _Inference(self._run_of(observation), request[0],
                                       context.get_time(), s)
                memory.update(handled=request[0], in_flight=request[0])
        state.get_mutable_abstract_state(self._state).set_value(memory)

    def finish(self, timeout: float | None = 5.0) -> None:
        """Wait for chunks still being computed (the episode's end): their threads must not
        use the policy while the next episode resets it. Worker mode waits up to
        ``timeout``; a simulated decoding is always waited for."""
        if self._job is not None:
            self._job.wait(timeout)
            self._job = None
        for job in self._decodings.values():
            job.wait()
        self._decodings.clear()

    def timing(self) -> dict:
        """Worker mode's chunk latencies (wall ms) and the polls held on stale frames."""
        if not self.chunk_seconds:
            return {"chunks": 0, "stale_frame_holds": self.stale_holds}
        ms = 1000 * np.array(self.chunk_seconds)
        return {"chunks": len(ms), "chunk_ms": {
            "p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max())}, "stale_frame_holds": self.stale_holds}
