"""Crash-safe MCAP writing of bus payloads, plus the derived Foxglove scene.

Chunks are small and closed often (by size, and by a timer when traffic is quiet), each one
flushed and fsynced, so a recorder killed without warning leaves a file readable up to its last
closed chunk. A clean ``close`` writes the summary so viewers can seek. Closing chunks that
often makes many of them, so their index goes to a spool on disk until then, not to memory
(`mcap_writer`).
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Protocol, TypeVar

import pydantic_core
from pydantic import BaseModel, ValidationError

from maru_fleet.keys import Keys
from maru_fleet.messages import FleetSnapshot, Goal, Message
from maru_fleet.recording.mcap_writer import SpooledChunkWriter
from maru_fleet.recording.scene import SceneUpdate, scene_update
from maru_fleet.recording.schemas import SCENE_TOPIC, Liveliness, TopicTable, schema_bytes, schema_name

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)

DEFAULT_CHUNK_BYTES = 32 * 1024
DEFAULT_FLUSH_INTERVAL_S = 0.25
DEFAULT_SCENE_PERIOD_S = 0.1


class LiveSink(Protocol):
    """Somewhere else to show each recorded message as it arrives (the Foxglove live view)."""

    def log(self, topic: str, encoding: str, schema: str, schema_data: bytes, data: bytes, log_ns: int) -> None: ...


class McapRecording:
    """Thread-safe MCAP file: ``record(key, payload)`` from any thread, ``close()`` once."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        keys: Keys,
        *,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        scene: bool = True,
        scene_period_s: float = DEFAULT_SCENE_PERIOD_S,
        live: LiveSink | None = None,
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._topics = TopicTable(keys)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} already exists: choose another file, or overwrite it on purpose")
        self._file = open(self.path, "wb")
        self._writer = SpooledChunkWriter(self._file, chunk_bytes, self.path.parent, library="maru-fleet recorder")
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._channel_info: dict[str, tuple[str, str, bytes]] = {}
        self._live = live
        self._sequence: dict[str, int] = {}
        self._dirty = False
        self._closed = False
        self._scene = scene
        self._scene_period_ns = int(scene_period_s * 1e9)
        self._last_scene_ns: int | None = None
        self._scene_pending_ns: int | None = None
        self._goals: dict[int, Goal] = {}
        self._snapshot: FleetSnapshot | None = None
        self._snapshot_raw: bytes | None = None
        self.counts: dict[str, int] = {}
        self._stop = threading.Event()
        self._flusher = threading.Thread(
            target=self._flush_periodically, args=(flush_interval_s,), name="mcap-flush", daemon=True
        )
        self._flusher.start()

    def __enter__(self) -> McapRecording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _channel(self, topic: str, model: type[BaseModel] | None, encoding: str) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is not None:
            return channel_id
        schema_id, name, data = 0, "", b""
        if model is not None:
            name = schema_name(model)
            data = schema_bytes(model)
            schema_id = self._schemas.get(name, 0)
            if not schema_id:
                schema_id = self._writer.register_schema(name, "jsonschema", data)
                self._schemas[name] = schema_id
        channel_id = self._writer.register_channel(topic, encoding, schema_id)
        self._channels[topic] = channel_id
        self._channel_info[topic] = (encoding, name, data)
        return channel_id

    def _add(self, topic: str, channel_id: int, data: bytes, log_ns: int) -> None:
        seq = self._sequence.get(topic, 0)
        self._writer.add_message(channel_id, log_time=log_ns, data=data, publish_time=log_ns, sequence=seq)
        self._sequence[topic] = seq + 1
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self._dirty = True
        if self._live is not None:
            encoding, name, schema_data = self._channel_info[topic]
            try:
                self._live.log(topic, encoding, name, schema_data, data, log_ns)
            except Exception:
                log.exception("the live view failed on %s; the recording goes on without it", topic)
                self._live = None

    def record(self, key: str, payload: bytes, log_ns: int | None = None) -> None:
        """Store one payload under its key; known keys get their model's schema."""
        log_ns = time.time_ns() if log_ns is None else log_ns
        model = self._topics.model_for(key)
        # An unknown key takes its encoding from its first payload; its channel keeps it.
        encoding = "json" if model is not None or _is_json(payload) else "application/octet-stream"
        with self._lock:
            if self._closed:
                return
            self._add(key, self._channel(key, model, encoding), payload, log_ns)
            if self._scene and model is FleetSnapshot:
                self._snapshot_raw = payload
                if self._last_scene_ns is not None and log_ns - self._last_scene_ns < self._scene_period_ns:
                    self._scene_pending_ns = log_ns  # drawn by the next flush if nothing newer comes
                else:
                    self._write_scene(log_ns)
            elif self._scene and model is Goal:
                goal = _decode(Goal, key, payload)
                if goal is not None:
                    self._goals[goal.robot_id] = goal
                    self._write_scene(log_ns)

    def record_liveliness(self, key: str, alive: bool, log_ns: int | None = None) -> None:
        """A liveliness token of the fleet appeared or vanished: when a process started or died."""
        log_ns = time.time_ns() if log_ns is None else log_ns
        data = Liveliness(alive=alive).model_dump_json().encode("utf-8")
        with self._lock:
            if not self._closed:
                self._add(key, self._channel(key, Liveliness, "json"), data, log_ns)

    def _write_scene(self, log_ns: int) -> None:
        """Draw the newest snapshot and goals; a snapshot is decoded only when it is drawn."""
        self._scene_pending_ns = None
        if self._snapshot_raw is not None:
            snapshot = _decode(FleetSnapshot, self._topics.keys.fleet_states, self._snapshot_raw)
            self._snapshot = snapshot or self._snapshot
            self._snapshot_raw = None
        self._last_scene_ns = log_ns
        update = scene_update(self._snapshot, self._goals, log_ns)
        channel_id = self._channel(SCENE_TOPIC, SceneUpdate, "json")
        self._add(SCENE_TOPIC, channel_id, pydantic_core.to_json(update), log_ns)

    def flush(self) -> None:
        """Close the open chunk and make it durable."""
        with self._lock:
            if self._closed:
                return
            if self._scene_pending_ns is not None:
                self._write_scene(self._scene_pending_ns)
            if not self._dirty:
                return
            self._writer.flush()
            os.fsync(self._file.fileno())
            self._dirty = False

    def _flush_periodically(self, interval_s: float) -> None:
        while not self._stop.wait(interval_s):
            try:
                self.flush()
            except OSError:
                log.exception("could not flush the recording %s; recording goes on", self.path)

    def close(self) -> None:
        """Finish the file (summary and footer); safe to call twice."""
        self._stop.set()
        if self._flusher.is_alive() and threading.current_thread() is not self._flusher:
            self._flusher.join()
        with self._lock:
            if self._closed:
                return
            if self._scene_pending_ns is not None:
                self._write_scene(self._scene_pending_ns)
            self._closed = True
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


def _decode(model: type[M], key: str, payload: bytes) -> M | None:
    try:
        return model.model_validate_json(payload)
    except ValidationError:
        log.debug("payload on %s is not a valid %s; recorded, not drawn", key, model.__name__)
        return None


def _is_json(payload: bytes) -> bool:
    try:
        json.loads(payload)
    except ValueError:
        return False
    return True
