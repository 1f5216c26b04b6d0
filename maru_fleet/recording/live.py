"""Optional live Foxglove view of what the recorder records, served on loopback only."""

from __future__ import annotations

import logging

import foxglove

log = logging.getLogger(__name__)


class FoxgloveLiveView:
    """A Foxglove websocket server mirroring every recorded channel, with the same schemas."""

    def __init__(self, port: int = 8765, host: str = "127.0.0.1") -> None:
        self._server = foxglove.start_server(name="maru-fleet recorder", host=host, port=port)
        self._channels: dict[str, foxglove.Channel] = {}
        log.info("live Foxglove view on ws://%s:%d (open it in Foxglove: Open connection)", host, self.port)

    @property
    def port(self) -> int:
        return self._server.port

    def log(self, topic: str, encoding: str, schema: str, schema_data: bytes, data: bytes, log_ns: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            fox_schema = foxglove.Schema(name=schema, encoding="jsonschema", data=schema_data) if schema else None
            channel = foxglove.Channel(topic, schema=fox_schema, message_encoding=encoding)
            self._channels[topic] = channel
        channel.log(data, log_time=log_ns)

    def close(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self._server.stop()
