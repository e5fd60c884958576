"""MotionPrior: answers chunk requests after an inference latency (R5, DESIGN.md).

In simulation the latency is simulated time, so runs are deterministic: the prior polls for
requests at the model rate, takes the observation when it first sees a request (that time is
the chunk's t_ref, R9) and publishes the chunk at its first poll at or after
t_ref + latency. The policy is any callable ``policy(observation) -> (H, 7)`` array of actions
normalized relative to the observation's ``tcp_state`` (R3, R5); the force-conditioned SmolVLA
plugs in here, either in this process (``prior.runtime.PriorPolicy``) or behind lerobot's async
policy server, whose client is the same kind of callable (``prior.remote.RemotePriorPolicy``,
scenario key ``prior.server``: HOST:PORT). This system imports neither: the episode hands it one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgb8U

from forcerft_drake.systems.chunk_schedule import F_MODEL, HORIZON, Chunk


@dataclass(frozen=True)
class Message:
    """What travels on the abstract request/chunk ports (pydrake values cannot be None)."""

    request: tuple[int, float] | None = None  # (request id, time issued)
    chunk: Chunk | None = None


class MotionPrior(LeafSystem):
    """Inputs ``request`` (Message), ``tcp_state`` (7), ``wrench`` (6, filtered, R1) and one
    ImageRgb8U input per name in ``cameras``; output ``chunk`` (Message with the newest
    published Chunk). The policy sees ``{"time", "tcp_state", "wrench", "images": {camera:
    (H, W, 3) uint8}, "instruction"}``."""

    def __init__(self, policy: Callable[[dict], np.ndarray], latency: float = 0.05,
                 poll_period: float = 1.0 / F_MODEL, cameras: tuple[str, ...] = (),
                 image_size: tuple[int, int] = (128, 128), instruction: str = ""):
        super().__init__()
        if latency < 0:
            raise ValueError("latency must be non-negative")
        self._policy = policy
        self._latency = latency
        self._instruction = instruction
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
        self.DeclarePeriodicUnrestrictedUpdateEvent(poll_period, 0.0, self._poll)

    def _calc_chunk(self, context, output):
        output.set_value(Message(chunk=context.get_abstract_state(self._state)
                                 .get_value()["result"]))

    def _poll(self, context, state):
        memory = dict(context.get_abstract_state(self._state).get_value())
        t = context.get_time()
        request = self._request.Eval(context).request
        if request is not None and request[0] != memory["handled"]:
            s = np.array(self._tcp_state.Eval(context))
            observation = {"time": t, "tcp_state": s,
                           "wrench": np.array(self._wrench.Eval(context)),
                           "images": {name: np.array(port.Eval(context).data)
                                      for name, port in self._cameras.items()},
                           "instruction": self._instruction}
            actions = np.asarray(self._policy(observation), dtype=float)
            if actions.shape != (HORIZON, 7):
                raise ValueError(f"policy returned actions of shape {actions.shape}, "
                                 f"expected ({HORIZON}, 7)")
            memory.update(handled=request[0], in_flight=Chunk(request[0], t, s, actions),
                          ready_at=t + self._latency)
        if memory["in_flight"] is not None and t >= memory["ready_at"] - 1e-9:
            memory.update(result=memory["in_flight"], in_flight=None, ready_at=np.inf)
        state.get_mutable_abstract_state(self._state).set_value(memory)
