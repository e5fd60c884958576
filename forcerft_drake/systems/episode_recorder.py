"""EpisodeRecorder: every decision of an episode into one MCAP file, written as the episode
runs (schemas and reader: forcerft_drake.records).

It publishes half a decision period after each decision: by then the ResidualActor's
``decision`` output holds decision n (R18: the residual proposed before controller
processing) and the SafetyFilter's outputs hold what it accepted of it (R4). A period
without a new decision (a held command) writes nothing: holding creates no decision (R20).

The open MCAP writer is the sink's I/O handle, not simulation state, so it lives on the
system; ``finish`` writes the outcome and moves ``<name>.mcap.part`` to ``<name>.mcap``.
"""

from __future__ import annotations

import base64
import io
import json
import os
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RollPitchYaw
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgb8U

from forcerft_drake.records import PART_SUFFIX, PROFILE, TOPICS
from forcerft_drake.systems.operator_base import OPERATOR_DECISION_SIZE
from forcerft_drake.systems.residual_actor import DECISION_SIZE, split_decision

MODES = ("autonomous", "human")


def _stamp(t: float) -> dict:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _floats(values) -> list[float]:
    return [float(v) for v in np.asarray(values).reshape(-1)]


class EpisodeRecorder(LeafSystem):
    """Inputs ``decision`` (ResidualActor), ``accepted_tcp_target`` (6),
    ``accepted_gripper_target`` (1), ``filter_status`` (2), ``previous_accepted`` (7: the
    SafetyFilter's reference, the command accepted at n - 1), ``arbiter`` (2: mode 0
    autonomous / 1 human, segment id) and the two cameras."""

    def __init__(self, path: str | Path, metadata: dict | None = None, period: float = 0.1,
                 image_every: int = 5, image_size: tuple[int, int] = (128, 128),
                 image_stride: int = 2):
        super().__init__()
        from mcap.writer import Writer

        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise ValueError("episode records end in .mcap")
        self._part = self.path.with_name(self.path.name + PART_SUFFIX)
        if self.path.exists() or self._part.exists():
            raise FileExistsError(f"episode record {self.path} already exists")
        self._stream = open(self._part, "xb")
        self._writer = Writer(self._stream)
        self._writer.start(profile=PROFILE, library="forcerft_drake")
        self._channels = {}
        for topic, (name, schema) in TOPICS.items():
            schema_id = self._writer.register_schema(name, "jsonschema",
                                                     json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
        self._writer.add_metadata("episode", {k: json.dumps(v)
                                              for k, v in (metadata or {}).items()})
        self._image_every, self._stride = image_every, image_stride
        self._written = 0
        self._last_count = 0
        self._last_mode = 0
        self._last_segment = 0
        self._finished = False

        self._decision = self.DeclareVectorInputPort("decision", DECISION_SIZE)
        self._accepted = self.DeclareVectorInputPort("accepted_tcp_target", 6)
        self._accepted_gripper = self.DeclareVectorInputPort("accepted_gripper_target", 1)
        self._status = self.DeclareVectorInputPort("filter_status", 2)
        self._previous = self.DeclareVectorInputPort("previous_accepted", 7)
        self._arbiter = self.DeclareVectorInputPort("arbiter", 2)
        self._op_target = self.DeclareVectorInputPort("operator_target", 7)
        self._op_decision = self.DeclareVectorInputPort("operator_decision",
                                                        OPERATOR_DECISION_SIZE)
        self._human_base = self.DeclareVectorInputPort("human_base", 6)
        self._last_human_count = 0
        width, height = image_size
        self._cameras = {name: self.DeclareAbstractInputPort(
            name, AbstractValue.Make(ImageRgb8U(width, height)))
            for name in ("camera_ext", "camera_wrist")}
        self.DeclarePeriodicPublishEvent(period, period / 2, self._publish)

    def _message(self, topic: str, t: float, payload: dict) -> None:
        ns = int(round(t * 1e9))
        self._writer.add_message(self._channels[topic], ns, json.dumps(payload).encode(), ns)

    def _publish(self, context):
        t = context.get_time()
        mode, segment = (int(v) for v in self._arbiter.Eval(context))
        if segment != self._last_segment:
            cause = "takeover" if mode == 1 else "release"
            self._message("/segment", t, {"t": t, "ended": self._last_segment,
                                          "started": segment, "cause": cause,
                                          "last_decision": self._written - 1})
            self._last_segment, self._last_mode = segment, mode
        d = split_decision(self._decision.Eval(context))
        count = int(d["count"][0])
        new_actor = count != self._last_count
        self._last_count = count
        human = np.asarray(self._op_decision.Eval(context))
        new_human = int(human[0]) != self._last_human_count
        self._last_human_count = int(human[0])
        status = self._status.Eval(context)
        accepted = np.r_[self._accepted.Eval(context), self._accepted_gripper.Eval(context)]
        common = {"index": self._written, "segment": segment, "mode": MODES[mode],
                  "accepted": _floats(accepted),
                  "previous_accepted": _floats(self._previous.Eval(context)),
                  "filter_outcome": int(status[0]),
                  "filter_flags": int(status[1])}
        if mode == 0 and new_actor:
            t_n = float(d["t"][0])
            record = {**common, "t_selection": t_n, "t_feedback": t_n, "s": _floats(d["s"]),
                      "w": _floats(d["w"]), "dw": _floats(d["dw"]), "b": _floats(d["b"]),
                      "b_g": float(d["b_g"][0]), "residual": _floats(d["residual"]),
                      "proposed": _floats(d["command"]),
                      "chunk_id": int(d["selection"][1]), "slot": int(d["selection"][2])}
        elif mode == 1 and new_human:
            # A human decision (R24): b is the frozen base target re-expressed at the
            # decision pose; dw is left to the learner (R14 within the human segment); the
            # gripper is the operator's own command.
            target = _floats(self._op_target.Eval(context))
            t_n = float(human[1])
            record = {**common, "t_selection": t_n, "t_feedback": t_n,
                      "s": _floats(human[2:9]), "w": _floats(human[9:15]), "dw": [0.0] * 6,
                      "b": _floats(self._human_base.Eval(context)), "b_g": target[6],
                      "residual": [0.0] * 6, "proposed": target, "chunk_id": -1, "slot": -1}
        else:
            # No decision, or the actor's decision at a takeover tick, which the arbiter
            # overrode at once: never executed, so no decision (R20).
            return
        self._message("/decision", t_n, record)
        s_n = np.asarray(record["s"])
        q = RollPitchYaw(s_n[3:6]).ToQuaternion()
        self._message("/tcp_pose", t_n, {
            "timestamp": _stamp(t_n), "frame_id": "base",
            "pose": {"position": dict(zip("xyz", _floats(s_n[:3]), strict=True)),
                     "orientation": {"x": q.x(), "y": q.y(), "z": q.z(), "w": q.w()}}})
        if self._written % self._image_every == 0:
            for name, port in self._cameras.items():
                self._message(f"/{name}", t, {
                    "timestamp": _stamp(t), "frame_id": name, "format": "jpeg",
                    "data": self._jpeg(np.asarray(port.Eval(context).data))})
        self._written += 1

    def _jpeg(self, image: np.ndarray) -> str:
        from PIL import Image

        buffer = io.BytesIO()
        Image.fromarray(image[::self._stride, ::self._stride]).save(buffer, "JPEG",
                                                                    quality=85)
        return base64.b64encode(buffer.getvalue()).decode()

    @property
    def decisions_written(self) -> int:
        return self._written

    def add_metadata(self, name: str, data: dict) -> None:
        """A metadata record written now, e.g. a paced run's decision-loop timing, known
        only at the end (issue 12)."""
        self._writer.add_metadata(name, {k: json.dumps(v) for k, v in data.items()})

    def finish(self, t: float, outcome: dict) -> Path:
        """Write the outcome (R20: detector and operator) and the end-of-episode segment
        boundary, close the file and move it into place."""
        if self._finished:
            raise RuntimeError("episode record already finished")
        self._message("/segment", t, {"t": t, "ended": self._last_segment, "started": -1,
                                      "cause": outcome.get("terminal", "termination"),
                                      "last_decision": self._written - 1})
        self._message("/outcome", t, {"t": t, **outcome})
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        os.replace(self._part, self.path)
        self._finished = True
        return self.path
