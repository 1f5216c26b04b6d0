"""The recorder process: every key under the fleet prefix into one MCAP file until stopped."""

from __future__ import annotations

import logging
import os
import signal
import threading
from pathlib import Path

import zenoh

from maru_fleet.bus.config import BusConfig
from maru_fleet.recording.writer import LiveSink, McapRecording

log = logging.getLogger(__name__)


def run_recorder(
    out: str | os.PathLike[str],
    bus: BusConfig,
    *,
    stop: threading.Event | None = None,
    live: LiveSink | None = None,
    ready: threading.Event | None = None,
    overwrite: bool = False,
    status_every_s: float = 10.0,
) -> dict[str, int]:
    """Record until ``stop`` is set (or SIGINT/SIGTERM, on the main thread); messages per topic.

    The subscription takes raw payloads, not validated models: a recording keeps what was on
    the bus, including what receivers would have dropped. ``ready`` is set once subscribed.
    """
    stop = stop or threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, lambda *_: stop.set())
    try:
        return _record(Path(out), bus, stop, live, ready, overwrite, status_every_s)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _record(
    path: Path,
    bus: BusConfig,
    stop: threading.Event,
    live: LiveSink | None,
    ready: threading.Event | None,
    overwrite: bool,
    status_every_s: float,
) -> dict[str, int]:
    keys = bus.keys
    with McapRecording(path, keys, live=live, overwrite=overwrite) as recording:
        session = zenoh.open(bus.to_zenoh())
        try:

            def on_sample(sample: zenoh.Sample) -> None:
                if sample.kind != zenoh.SampleKind.PUT:
                    return  # a deletion carries no message
                recording.record(str(sample.key_expr), sample.payload.to_bytes())

            def on_token(sample: zenoh.Sample) -> None:
                recording.record_liveliness(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

            subscriber = session.declare_subscriber(keys.everything, on_sample)
            tokens = session.liveliness().declare_subscriber(keys.alive("*", "*"), on_token, history=True)
            # Declared after the subscriber: a process that sees this token knows it is heard.
            token = session.liveliness().declare_token(keys.alive("recorder", os.getpid()))
            if ready is not None:
                ready.set()
            log.info("recording %s to %s", keys.everything, path)
            while not stop.wait(status_every_s):
                log.info("recorded %d messages on %d topics", sum(recording.counts.values()), len(recording.counts))
            token.undeclare()
            tokens.undeclare()
            subscriber.undeclare()
        finally:
            session.close()
        counts = dict(recording.counts)
    log.info("recording closed: %s, %d messages", path, sum(counts.values()))
    return counts


class Recorder:
    """The recorder on a background thread, for a session runner that records its own run.

    ``with Recorder(path, bus):`` returns once the subscription is up, so nothing published
    inside the block is missed; leaving the block finishes the file.
    """

    def __init__(
        self, out: str | os.PathLike[str], bus: BusConfig, live: LiveSink | None = None, overwrite: bool = False
    ) -> None:
        self.out = Path(out)
        self._overwrite = overwrite
        self.counts: dict[str, int] = {}
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(bus, live), name="recorder", daemon=True)

    def _run(self, bus: BusConfig, live: LiveSink | None) -> None:
        try:
            self.counts = run_recorder(
                self.out, bus, stop=self._stop, live=live, ready=self._ready, overwrite=self._overwrite
            )
        except Exception as error:  # handed to the caller's thread in start()/stop()
            self._error = error
            self._ready.set()

    def start(self, timeout_s: float = 10.0) -> None:
        self._thread.start()
        if not self._ready.wait(timeout_s):
            self.stop()
            raise RuntimeError(f"the recorder did not subscribe within {timeout_s} s")
        if self._error is not None:
            raise RuntimeError(f"the recorder could not start: {self._error}") from self._error

    def stop(self) -> dict[str, int]:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        if self._error is not None:
            raise RuntimeError(f"the recorder failed: {self._error}") from self._error
        return self.counts

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
