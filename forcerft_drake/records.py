"""Episode records in MCAP: the schemas the EpisodeRecorder writes and the reader that turns a
file back into the decision records the learner uses (R18, R20, R21).

Topics (JSON message encoding, so the files open in Foxglove and rerun):

- ``/decision`` (``forcerft.Decision``): one message per decision - selection and feedback
  times, segment id, mode, s, w, dw, b_n, base gripper, the proposed residual (R18), the
  proposed and the accepted command with the filter outcome and flags, the command accepted
  at the previous decision (the filter's continuity reference), chunk id and slot.
- ``/tcp_pose`` (``foxglove.PoseInFrame``): the measured TCP pose at each decision.
- ``/camera_ext``, ``/camera_wrist`` (``foxglove.CompressedImage``, JPEG): downsampled frames.
- ``/segment`` (``forcerft.Segment``): each segment boundary with its cause.
- ``/outcome`` (``forcerft.Outcome``): the reward detector's and the operator's outcomes.

An episode file is written as ``<name>.mcap.part`` and renamed to ``<name>.mcap`` only when it
was finished cleanly, so an interrupted episode never looks complete.
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path

DECISION_SCHEMA = {
    "type": "object", "title": "forcerft.Decision",
    "properties": {
        "index": {"type": "integer"}, "t_selection": {"type": "number"},
        "t_feedback": {"type": "number"}, "segment": {"type": "integer"},
        "mode": {"type": "string", "enum": ["autonomous", "human"]},
        "s": {"type": "array", "items": {"type": "number"}},
        "w": {"type": "array", "items": {"type": "number"}},
        "dw": {"type": "array", "items": {"type": "number"}},
        "b": {"type": "array", "items": {"type": "number"}},
        "b_g": {"type": "number"},
        "residual": {"type": "array", "items": {"type": "number"}},
        "proposed": {"type": "array", "items": {"type": "number"}},
        "accepted": {"type": "array", "items": {"type": "number"}},
        # The command accepted at n - 1: the continuity reference the filter checked this
        # decision against (R4), and R25's reference for re-checking proposals at n.
        "previous_accepted": {"type": "array", "items": {"type": "number"}},
        "filter_outcome": {"type": "integer"}, "filter_flags": {"type": "integer"},
        "chunk_id": {"type": "integer"}, "slot": {"type": "integer"},
    },
}
SEGMENT_SCHEMA = {
    "type": "object", "title": "forcerft.Segment",
    "properties": {"t": {"type": "number"}, "ended": {"type": "integer"},
                   "started": {"type": "integer"}, "cause": {"type": "string"},
                   "last_decision": {"type": "integer"}},
}
OUTCOME_SCHEMA = {
    "type": "object", "title": "forcerft.Outcome",
    # detector_success is null while no frozen reward detector is configured.
    "properties": {"t": {"type": "number"},
                   "detector_success": {"type": ["boolean", "null"]},
                   "operator_success": {"type": "boolean"}, "terminal": {"type": "string"},
                   "details": {"type": "object"},
                   # What the detector based its verdict on, where it reports it.
                   "detector": {"type": "object"}},
}
# The Foxglove schemas (foxglove/schemas, JSON flavour), reduced to the fields written here.
POSE_IN_FRAME_SCHEMA = {
    "type": "object", "title": "foxglove.PoseInFrame",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                       "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {
            "position": {"type": "object", "properties": {
                k: {"type": "number"} for k in "xyz"}},
            "orientation": {"type": "object", "properties": {
                k: {"type": "number"} for k in "xyzw"}}}},
    },
}
COMPRESSED_IMAGE_SCHEMA = {
    "type": "object", "title": "foxglove.CompressedImage",
    "properties": {
        "timestamp": POSE_IN_FRAME_SCHEMA["properties"]["timestamp"],
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}
TOPICS = {
    "/decision": ("forcerft.Decision", DECISION_SCHEMA),
    "/tcp_pose": ("foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA),
    "/camera_ext": ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA),
    "/camera_wrist": ("foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA),
    "/segment": ("forcerft.Segment", SEGMENT_SCHEMA),
    "/outcome": ("forcerft.Outcome", OUTCOME_SCHEMA),
}
PROFILE = "forcerft"
PART_SUFFIX = ".part"


@dataclass
class EpisodeRecord:
    path: Path
    decisions: list[dict] = field(default_factory=list)
    segments: list[dict] = field(default_factory=list)
    outcome: dict | None = None
    metadata: dict = field(default_factory=dict)
    images: dict[str, int] = field(default_factory=dict)  # topic -> frames


def recorded_limits(record: EpisodeRecord) -> dict | None:
    """The SafetyFilter limits an episode ran with (its metadata), or None if unrecorded."""
    text = record.metadata.get("episode", {}).get("limits")
    return None if text is None else json.loads(text)


class RecordError(Exception):
    """A file that is not a complete episode record: ``path`` and byte ``offset``."""

    def __init__(self, path: Path, offset: int, reason: str):
        super().__init__(f"{path}: offset {offset}: {reason}")
        self.path, self.offset, self.reason = path, offset, reason


def read_episode(path: str | Path) -> EpisodeRecord:
    """Every record of one finished episode file, CRCs checked; RecordError otherwise."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    record = EpisodeRecord(path)
    channels: dict[int, str] = {}
    footer = False
    with open(path, "rb") as stream:
        reader = StreamReader(stream, validate_crcs=True)
        try:
            for item in reader.records:
                if isinstance(item, Schema):
                    continue
                if isinstance(item, Channel):
                    channels[item.id] = item.topic
                elif isinstance(item, Metadata):
                    record.metadata[item.name] = dict(item.metadata)
                elif isinstance(item, Message):
                    topic = channels.get(item.channel_id)
                    if topic in ("/camera_ext", "/camera_wrist"):
                        record.images[topic] = record.images.get(topic, 0) + 1
                        continue
                    data = json.loads(item.data)
                    if topic == "/decision":
                        record.decisions.append(data)
                    elif topic == "/segment":
                        record.segments.append(data)
                    elif topic == "/outcome":
                        record.outcome = data
                elif isinstance(item, Footer):
                    footer = True
        except (McapError, ValueError, EOFError, OSError) as error:
            raise RecordError(path, stream.tell(), f"{type(error).__name__}: {error}") from None
        if not footer:
            raise RecordError(path, stream.tell(), "truncated (no footer)")
    if record.outcome is None:
        raise RecordError(path, path.stat().st_size, "no outcome (episode not finished)")
    return record


def read_episodes(paths) -> tuple[list[EpisodeRecord], list[str]]:
    """Read many files; a damaged one is reported (file and offset) and skipped."""
    records, problems = [], []
    for path in sorted(Path(p) for p in paths):
        try:
            records.append(read_episode(path))
        except RecordError as error:
            problems.append(str(error))
    return records, problems


def write_record(path: str | Path, decisions: list[dict], segments: list[dict],
                 outcome: dict, metadata: dict | None = None,
                 encoded_metadata: dict[str, dict[str, str]] | None = None) -> Path:
    """Write a finished episode record from plain messages (replays, tests, conversions).
    The EpisodeRecorder writes the same topics while an episode runs. ``metadata`` becomes
    the "episode" group; ``encoded_metadata`` is groups as ``read_episode`` returns them
    (values already JSON text), written unchanged, so a record copied without its images
    keeps its metadata byte for byte."""
    import os

    from mcap.writer import Writer

    path = Path(path)
    if path.exists():
        raise FileExistsError(f"episode record {path} already exists")
    part = path.with_name(path.name + PART_SUFFIX)
    with open(part, "xb") as stream:
        writer = Writer(stream)
        writer.start(profile=PROFILE, library="forcerft_drake")
        channels = {}
        for topic, (name, schema) in TOPICS.items():
            schema_id = writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            channels[topic] = writer.register_channel(topic, "json", schema_id)
        groups = encoded_metadata if encoded_metadata is not None else {
            "episode": {k: json.dumps(v) for k, v in (metadata or {}).items()}}
        for name, group in groups.items():
            writer.add_metadata(name, group)
        for topic, messages in (("/decision", decisions), ("/segment", segments),
                                ("/outcome", [outcome])):
            for message in messages:
                ns = int(round(message.get("t_selection", message.get("t", 0.0)) * 1e9))
                writer.add_message(channels[topic], ns, json.dumps(message).encode(), ns)
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(part, path)
    return path


LAST_SECOND = 1.0  # s: a failure's contact force is read over its last second


def record_digest(record: EpisodeRecord, bound: dict | None) -> dict:
    """What the reproduction's report reads off one trial's record, small enough to keep in
    the trial's result file (``record_digest``), so that a reproduction committed without
    its MCAP files still says why (R20): per autonomous decision, how much of R16's bound
    the residual used (its largest axis over c_res; ``bound`` as
    ``reproduce.residual_bound_summary`` gives it) and the lateral shift that gave the
    command in mm; and the median contact force over the episode's last second. Rounded to
    4 decimals, far below what the report prints, so a digest and its record give the same
    report."""
    autonomous = [d for d in record.decisions if d.get("mode") == "autonomous"]
    digest: dict = {"decisions": len(autonomous), "last_second_force": None}
    if bound is not None:
        c_res, mm = bound["c_res"], bound["translation_mm"]
        uses = [[abs(v) / c_res for v in d["residual"][:6]] for d in autonomous]
        digest["use"] = [round(max(u), 4) for u in uses]
        digest["lateral_mm"] = [round(math.hypot(u[0] * mm[0], u[1] * mm[1]), 4)
                                for u in uses]
    if record.decisions:
        end = record.decisions[-1]["t_feedback"]
        digest["last_second_force"] = round(statistics.median(
            math.hypot(*d["w"][:3]) for d in record.decisions
            if d["t_feedback"] >= end - LAST_SECOND), 4)
    return digest
