"""Framing of single packets: header, little-endian length, instruction, PARAM, checksum."""

from __future__ import annotations

from firmware_protocol.errors import FrameError
from firmware_protocol.packets import Direction, Packet
from firmware_protocol.registry import LEN_RANGE, packet_class

HEADER = b"\xff\xfd"
HEADER_LEN = 4  # 0xFF 0xFD LEN_L LEN_H; LEN counts everything after these
MIN_LEN = 2  # INSTR and CHECKSUM


def checksum(data: bytes) -> int:
    """Sum of every byte before the checksum, header included, modulo 256."""
    return sum(data) & 0xFF


def frame(instr: int, params: bytes = b"") -> bytes:
    """Wrap PARAM bytes in a complete frame."""
    length = len(params) + MIN_LEN
    if not 0 <= instr <= 0xFF or length > 0xFFFF:
        raise FrameError(f"cannot frame instr {instr!r} with {len(params)} PARAM bytes")
    body = HEADER + length.to_bytes(2, "little") + bytes((instr,)) + params
    return body + bytes((checksum(body),))


def encode(packet: Packet) -> bytes:
    """The complete frame of a packet, ready to write to the serial port."""
    return frame(packet.INSTR, packet.encode_params())


def decode_frame(data: bytes, direction: Direction) -> Packet:
    """Decode exactly one complete frame; raises a ProtocolError saying what is wrong with it."""
    direction = Direction(direction)
    if len(data) < HEADER_LEN + MIN_LEN or data[:2] != HEADER:
        raise FrameError(f"not a frame: {data[:8].hex()}... ({len(data)} bytes)")
    length = int.from_bytes(data[2:4], "little")
    if length + HEADER_LEN != len(data):
        raise FrameError(f"LEN {length} does not match a frame of {len(data)} bytes")
    if checksum(data[:-1]) != data[-1]:
        raise FrameError(f"checksum {data[-1]:#04x}, expected {checksum(data[:-1]):#04x}")
    instr = data[4]
    cls = packet_class(direction, instr)
    if cls is None:
        raise FrameError(f"unknown {direction.value} instruction {instr:#04x}")
    lo, hi = LEN_RANGE[direction][instr]
    if not lo <= length <= hi:
        raise FrameError(f"{cls.NAME}: LEN {length}, expected {lo}..{hi}")
    return cls.decode_params(data[5:-1])
