"""Teleoperation logs in MCAP: the format any lab's rig can write (see docs/data-formats.md).

One topic per stream. Cameras use Foxglove's `foxglove.CompressedImage` (protobuf), joint state
Foxglove's `foxglove.JointStates`; actions, sub-task events and the simulator state use small
JSON schemas of ours (`xskill.JointCommand`, `xskill.TaskEvent`, `xskill.SimState`). Episode facts
(id, fps, tasks, split, ...) are MCAP metadata named `episode`.

Alignment rule (the control clock): the action stream defines the steps, one message per control
step. Every other per-step stream contributes, for each action, its message nearest in time; a
step whose nearest message is more than half a control period away rejects the log, naming the
stream and the step. So streams of different rates align, and a stream that stops early is caught.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.schema import build_file_descriptor_set

from xskill.config import TopicMap

JOINT_COMMAND_SCHEMA = {
    "title": "xskill.JointCommand",
    "type": "object",
    "properties": {
        "timestamp_ns": {"type": "integer"},
        "position": {"type": "array", "items": {"type": "number"}},
    },
    "required": ["timestamp_ns", "position"],
}
TASK_EVENT_SCHEMA = {
    "title": "xskill.TaskEvent",
    "type": "object",
    "properties": {
        "timestamp_ns": {"type": "integer"},
        "task": {"type": "string"},
        "kind": {"enum": ["start", "done"]},
    },
    "required": ["timestamp_ns", "task", "kind"],
}
SIM_STATE_SCHEMA = {
    "title": "xskill.SimState",
    "type": "object",
    "properties": {
        "timestamp_ns": {"type": "integer"},
        "state": {"type": "array", "items": {"type": "number"}, "description": "MuJoCo qpos ++ qvel"},
    },
    "required": ["timestamp_ns", "state"],
}


class TeleopLogError(ValueError):
    """A log that cannot be ingested; the message names the file and the problem."""


@dataclass
class TeleopEpisode:
    path: Path
    metadata: dict[str, Any]
    timestamps_ns: np.ndarray  # (T,) control clock
    images: list[bytes]  # (T,) compressed frames aligned to the control clock
    image_format: str
    qpos: np.ndarray  # (T, J)
    qvel: np.ndarray  # (T, J)
    joint_names: list[str]
    action: np.ndarray  # (T, A)
    sim_state: np.ndarray | None  # (T, S), simulation only
    events: list[tuple[int, str, str]] = field(default_factory=list)  # (step, task, start|done)

    @property
    def fps(self) -> float:
        return float(self.metadata["fps"])

    def completed_tasks(self) -> tuple[list[str], list[int]]:
        done = [(step, task) for step, task, kind in self.events if kind == "done"]
        return [t for _, t in done], [s for s, _ in done]


class TeleopLogWriter:
    """Writes one episode. Call `add_step` once per control step, `add_event` when a sub-task
    starts or is done, then `close()`; the file is complete only after close."""

    def __init__(self, path: Path, metadata: dict[str, Any], joint_names: list[str], topics: TopicMap = TopicMap()):
        self._file = open(path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="xskill", library="xskill")
        self.joint_names = joint_names
        self._channels = {
            "image": self._protobuf_channel(topics.image, CompressedImage),
            "joint_state": self._protobuf_channel(topics.joint_state, JointStates),
            "action": self._json_channel(topics.action, JOINT_COMMAND_SCHEMA),
            "events": self._json_channel(topics.events, TASK_EVENT_SCHEMA),
            "sim_state": self._json_channel(topics.sim_state, SIM_STATE_SCHEMA),
        }
        self._writer.add_metadata("episode", {k: _meta_str(v) for k, v in metadata.items()})
        self._seq = 0

    def _protobuf_channel(self, topic: str, message_class) -> int:
        schema_id = self._writer.register_schema(
            name=message_class.DESCRIPTOR.full_name,
            encoding="protobuf",
            data=build_file_descriptor_set(message_class).SerializeToString(),
        )
        return self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema_id)

    def _json_channel(self, topic: str, schema: dict) -> int:
        schema_id = self._writer.register_schema(
            name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
        )
        return self._writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_id)

    def _add(self, stream: str, t_ns: int, data: bytes) -> None:
        self._writer.add_message(self._channels[stream], log_time=t_ns, data=data, publish_time=t_ns, sequence=self._seq)
        self._seq += 1

    def add_step(
        self,
        t_ns: int,
        image: bytes | None,
        qpos: np.ndarray,
        qvel: np.ndarray,
        action: np.ndarray,
        sim_state: np.ndarray | None = None,
        image_format: str = "jpeg",
    ) -> None:
        if image is not None:  # a camera may drop a frame; the reader aligns by time
            img = CompressedImage(data=image, format=image_format, frame_id="front")
            img.timestamp.FromNanoseconds(t_ns)
            self._add("image", t_ns, img.SerializeToString())
        joints = JointStates()
        joints.timestamp.FromNanoseconds(t_ns)
        for name, p, v in zip(self.joint_names, qpos, qvel, strict=True):
            joints.joints.add(name=name, position=float(p), velocity=float(v))
        self._add("joint_state", t_ns, joints.SerializeToString())
        self._add("action", t_ns, json.dumps({"timestamp_ns": t_ns, "position": np.asarray(action).tolist()}).encode())
        if sim_state is not None:
            self._add("sim_state", t_ns, json.dumps({"timestamp_ns": t_ns, "state": np.asarray(sim_state).tolist()}).encode())

    def add_event(self, t_ns: int, task: str, kind: str) -> None:
        self._add("events", t_ns, json.dumps({"timestamp_ns": t_ns, "task": task, "kind": kind}).encode())

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


def _meta_str(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def _meta_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def read_teleop_log(path: Path, topics: TopicMap = TopicMap()) -> TeleopEpisode:
    """Reads and aligns one log; raises TeleopLogError naming the file and what is wrong."""
    path = Path(path)
    streams: dict[str, list[tuple[int, Any]]] = {k: [] for k in ("image", "joint_state", "action", "events", "sim_state")}
    by_topic = {getattr(topics, k): k for k in streams}
    metadata: dict[str, Any] = {}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for record in reader.iter_metadata():
                if record.name == "episode":
                    metadata = {k: _meta_value(v) for k, v in record.metadata.items()}
            f.seek(0)
            # File order, not a merged time order: each stream is sorted by time below, which is cheaper.
            for schema, channel, message in make_reader(f).iter_messages(topics=list(by_topic), log_time_order=False):
                stream = by_topic[channel.topic]
                streams[stream].append((message.log_time, _decode(path, stream, channel.topic, schema, message.data)))
        for messages in streams.values():
            messages.sort(key=lambda m: m[0])
    except TeleopLogError:
        raise
    except (McapError, EOFError, OSError) as exc:
        raise TeleopLogError(f"{path}: not a readable MCAP file ({type(exc).__name__}: {exc})") from exc
    except Exception as exc:  # the mcap/protobuf/json stack raises many types on corrupt input
        raise TeleopLogError(f"{path}: corrupt MCAP data ({type(exc).__name__}: {exc})") from exc

    for required in ("action", "image", "joint_state"):
        if not streams[required]:
            topic = getattr(topics, required)
            raise TeleopLogError(f"{path}: no messages on topic '{topic}' ({required}); set ingest.topics.{required} if your rig names it differently")
    if "fps" not in metadata:
        raise TeleopLogError(f"{path}: metadata 'episode' lacks 'fps'")

    clock = np.array([t for t, _ in streams["action"]], dtype=np.int64)
    tolerance = 0.5e9 / float(metadata["fps"])

    def aligned(stream: str) -> list[Any]:
        times = np.array([t for t, _ in streams[stream]], dtype=np.int64)
        nearest = _nearest(times, clock)
        gap = np.abs(times[nearest] - clock)
        bad = np.flatnonzero(gap > tolerance)
        if len(bad):
            raise TeleopLogError(
                f"{path}: stream '{getattr(topics, stream)}' has no message within half a control period of "
                f"step {bad[0]} of {len(clock)} ({len(times)} messages for {len(clock)} actions)"
            )
        return [streams[stream][i][1] for i in nearest]

    images = aligned("image")
    joints = aligned("joint_state")
    formats = {img.format for img in images}
    names = [j.name for j in joints[0].joints]
    qpos = np.array([[j.position for j in js.joints] for js in joints], dtype=np.float64)
    qvel = np.array([[j.velocity for j in js.joints] for js in joints], dtype=np.float64)
    action = np.array([m["position"] for _, m in streams["action"]], dtype=np.float64)
    sim_state = None
    if streams["sim_state"]:
        sim_state = np.array([m["state"] for m in aligned("sim_state")], dtype=np.float64)
    events = []
    for t, e in streams["events"]:
        events.append((int(np.searchsorted(clock, t - tolerance)), e["task"], e["kind"]))
    return TeleopEpisode(
        path=path,
        metadata=metadata,
        timestamps_ns=clock,
        images=[img.data for img in images],
        image_format=formats.pop() if len(formats) == 1 else "mixed",
        qpos=qpos,
        qvel=qvel,
        joint_names=names,
        action=action,
        sim_state=sim_state,
        events=events,
    )


PROTOBUF_STREAMS = {"image": CompressedImage, "joint_state": JointStates}


def _decode(path: Path, stream: str, topic: str, schema, data: bytes) -> Any:
    """Protobuf streams must use the Foxglove schema; the others are JSON objects."""
    message_class = PROTOBUF_STREAMS.get(stream)
    if message_class is None:
        return json.loads(data)
    expected = message_class.DESCRIPTOR.full_name
    if schema is None or schema.name != expected:
        got = schema.name if schema else "no schema"
        raise TeleopLogError(f"{path}: topic '{topic}' has schema '{got}', expected '{expected}'")
    return message_class.FromString(data)


def _nearest(times: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index of the element of sorted `times` nearest to each query time."""
    order = np.argsort(times, kind="stable")
    sorted_times = times[order]
    right = np.clip(np.searchsorted(sorted_times, query), 1, len(times) - 1) if len(times) > 1 else np.zeros(len(query), int)
    if len(times) == 1:
        return order[right]
    left = right - 1
    pick = np.where(np.abs(sorted_times[left] - query) <= np.abs(sorted_times[right] - query), left, right)
    return order[pick]
