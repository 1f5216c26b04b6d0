"""Errors of the cradle protocol; all derive from ValueError so callers can catch one type."""

from __future__ import annotations


class ProtocolError(ValueError):
    """Bytes or values that do not form a legal cradle packet."""


class FieldRangeError(ProtocolError):
    """A packet field outside what the wire format or the firmware allows."""

    def __init__(self, packet: str, field: str, value: object, allowed: str) -> None:
        super().__init__(f"{packet}.{field} = {value!r} is out of range: allowed {allowed}")
        self.packet = packet
        self.field = field
        self.value = value
        self.allowed = allowed


class FrameError(ProtocolError):
    """A frame whose header, length or checksum is wrong."""
