"""The streaming decoder: fuzzed recovery, chunk-size independence, resynchronisation cases."""

from __future__ import annotations

import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol import packets as p
from firmware_protocol.codec import HEADER, checksum, decode_frame, encode, frame
from firmware_protocol.errors import ProtocolError
from firmware_protocol.packets import Direction
from firmware_protocol.registry import BY_INSTR, LEN_RANGE, MAX_LEN
from firmware_protocol.stream import DROP_REASONS, StreamDecoder


def random_packet(rng: random.Random, direction: Direction) -> p.Packet:
    """A valid packet of a random type with random legal fields (much faster than hypothesis)."""
    cls = rng.choice(list(BY_INSTR[direction].values()))
    limits = {"id": (1, 16), "u8": (0, 255), "i8": (-128, 127), "u16": (0, 65535), "i16": (-32768, 32767)}
    kwargs: dict[str, object] = {name: rng.randint(*limits[kind]) for name, kind in cls.LAYOUT}
    tail = cls.TAIL
    if isinstance(tail, p.OptionalByte):
        kwargs[tail.name] = rng.choice([None, rng.randint(tail.lo, tail.hi)])
    elif isinstance(tail, p.IdList):
        kwargs[tail.name] = tuple(rng.sample(range(1, 17), rng.randint(tail.min_bytes, tail.max_bytes)))
    elif isinstance(tail, p.U16List):
        kwargs[tail.name] = tuple(rng.randrange(65536) for _ in range(rng.randint(0, 12)))
    elif isinstance(tail, p.RawBytes):
        kwargs[tail.name] = rng.randbytes(rng.randint(0, 40))
    if cls is p.Status:
        kwargs["charging"] = rng.random() < 0.2
    return cls(**kwargs)


def mostly_status(rng: random.Random) -> p.Packet:
    if rng.random() < 0.8:
        return p.Status(
            rng.randint(1, 16), rng.randint(-32768, 32767), rng.randint(-32768, 32767),
            rng.randint(-32768, 32767), rng.randint(-32768, 32767), rng.randint(-32768, 32767),
            rng.randint(-32768, 32767), rng.randint(-32768, 32767), charging=rng.random() < 0.3,
        )
    return random_packet(rng, Direction.FROM_CRADLE)


def feed_in_chunks(decoder: StreamDecoder, data: bytes, sizes) -> list[p.Packet]:
    out: list[p.Packet] = []
    pos = 0
    for size in sizes:
        if pos >= len(data):
            break
        out.extend(decoder.feed(data[pos : pos + size]))
        pos += size
    out.extend(decoder.feed(data[pos:]))
    return out


def reference_scan(data: bytes, direction: Direction) -> tuple[list[tuple[int, p.Packet]], dict[str, int]]:
    """The resynchronisation rule stated plainly, decoding each frame with `decode_frame`."""
    dropped = dict.fromkeys(DROP_REASONS, 0)
    found: list[tuple[int, p.Packet]] = []
    pos = 0
    while True:
        i = data.find(HEADER, pos)
        if i < 0:
            dropped["garbage_bytes"] += len(data) - pos - (1 if data.endswith(b"\xff") and len(data) > pos else 0)
            break
        dropped["garbage_bytes"] += i - pos
        if i + 5 > len(data):
            break
        length = int.from_bytes(data[i + 2 : i + 4], "little")
        lo, hi = LEN_RANGE[direction].get(data[i + 4], (2, MAX_LEN[direction]))
        if not lo <= length <= hi:
            dropped["bad_length"] += 1
            pos = i + 1
            continue
        end = i + 4 + length
        if end > len(data):
            break
        if checksum(data[i : end - 1]) != data[end - 1]:
            dropped["bad_checksum"] += 1
            pos = i + 1
            continue
        pos = end
        if data[i + 4] not in BY_INSTR[direction]:
            dropped["unknown_instruction"] += 1
            continue
        try:
            found.append((i, decode_frame(data[i:end], direction)))
        except ProtocolError:
            dropped["invalid_fields"] += 1
    return found, dropped


def test_fuzz_million_garbage_bytes_every_packet_recovered_in_order() -> None:
    rng = random.Random(1234)
    np_rng = np.random.default_rng(1234)
    garbage_pool = np_rng.integers(0, 0xFD, size=1_100_000, dtype=np.uint8)  # 0x00..0xFC: no header
    garbage_pool[np_rng.random(garbage_pool.size) < 0.05] = 0xFF  # plenty of lone 0xFF
    garbage_pool = garbage_pool.tobytes()
    pieces: list[bytes] = []
    expected: list[tuple[int, p.Packet]] = []
    offset = used = 0
    while used < 1_000_000:
        n_garbage = rng.choice([0, 0, 0, 1, 2, 5, 40, 300])
        chunk = garbage_pool[used : used + n_garbage]
        used += n_garbage
        pieces.append(chunk)
        offset += len(chunk)
        packet = mostly_status(rng)
        raw = encode(packet)
        pieces.append(raw)
        expected.append((offset, packet))
        offset += len(raw)
    data = b"".join(pieces)
    sizes = [rng.choice([1, 3, 21, 500, 4096, 65536, 70001]) for _ in range(600)]
    decoder = StreamDecoder()
    got = feed_in_chunks(decoder, data, sizes)
    assert [(q.offset, q) for q in got] == expected
    assert decoder.dropped == {**dict.fromkeys(DROP_REASONS, 0), "garbage_bytes": used}
    assert decoder.pending == 0


def corrupted_stream(rng: random.Random, direction: Direction, count: int) -> bytes:
    """Valid packets mixed with every kind of damage, random bytes (0xFD included) between."""
    pieces = []
    for _ in range(count):
        raw = encode(random_packet(rng, direction) if direction is Direction.TO_CRADLE else mostly_status(rng))
        damage = rng.random()
        if damage < 0.08:
            raw = raw[: rng.randint(1, len(raw) - 1)]  # truncated
        elif damage < 0.14:
            k = rng.randrange(2, len(raw))
            raw = raw[:k] + bytes(((raw[k] + rng.randint(1, 255)) & 0xFF,)) + raw[k + 1 :]
        elif damage < 0.18:
            raw = raw[:2] + rng.randbytes(2) + raw[4:]  # absurd length
        pieces.append(raw)
        if rng.random() < 0.2:
            pieces.append(rng.choice([rng.randbytes(rng.randint(1, 30)), b"\xff\xfd", b"\xff", HEADER + b"\x11"]))
    return b"".join(pieces)


@pytest.mark.parametrize("direction", list(Direction))
def test_matches_reference_scan_and_is_chunk_size_independent(direction: Direction) -> None:
    rng = random.Random(99 + len(direction.value))
    data = corrupted_stream(rng, direction, 3000)
    expected, expected_dropped = reference_scan(data, direction)
    assert sum(expected_dropped[r] for r in DROP_REASONS if r != "garbage_bytes") > 100
    results = []
    for sizes in ([1] * len(data), [7] * len(data), [len(data)], [rng.randint(1, 3000) for _ in range(len(data))]):
        decoder = StreamDecoder(direction)
        got = feed_in_chunks(decoder, data, sizes)
        results.append(([(q.offset, q) for q in got], decoder.dropped))
    for got, dropped in results:
        assert got == expected
        assert dropped == expected_dropped


def test_truncated_packet_does_not_swallow_the_packet_behind_it() -> None:
    first = encode(p.Status(1, 10, 20, 30, 3900))
    second = p.Status(2, -5, -6, -7, 3800, charging=True)
    data = first[:12] + encode(second)
    decoder = StreamDecoder()
    got = decoder.feed(data) + decoder.feed(bytes(30))
    assert got == [second] and got[0].offset == 12
    assert decoder.dropped["bad_checksum"] == 1


def test_truncated_long_packet_waits_then_recovers_everything_inside_it() -> None:
    # a register read cut short right after its header claims 4 + 258 bytes: ten statuses follow
    header = frame(0x3F, bytes((1, 48)) + bytes(254))[:7]
    statuses = [p.Status(i, i, -i, i, 3900) for i in range(1, 11)]
    data = header + b"".join(encode(s) for s in statuses) + bytes(300)
    for chunk in (1, len(data)):
        decoder = StreamDecoder()
        got = feed_in_chunks(decoder, data, [chunk] * len(data))
        assert got == statuses
        assert [s.offset for s in got] == [7 + 21 * k for k in range(10)]


def test_corrupt_length_loses_nothing_behind_it() -> None:
    statuses = [p.Status(1 + k % 16, k, k, k, 3900) for k in range(100)]
    good = b"".join(encode(s) for s in statuses)
    for bad_len in (b"\xff\xff", b"\x00\x00", b"\x10\x00", b"\x12\x00"):
        corrupt = encode(p.Status(3, 1, 2, 3, 4))
        corrupt = corrupt[:2] + bad_len + corrupt[4:]
        decoder = StreamDecoder()
        assert decoder.feed(corrupt + good) == statuses
        assert decoder.dropped["bad_length"] == 1
    # an unknown instruction's length is only capped: the largest legal frame, then a rescan
    unknown = HEADER + MAX_LEN[Direction.FROM_CRADLE].to_bytes(2, "little") + b"\x55"
    decoder = StreamDecoder()
    assert decoder.feed(unknown + good) == statuses
    assert decoder.dropped["bad_checksum"] == 1 and decoder.dropped["bad_length"] == 0
    too_long = HEADER + (MAX_LEN[Direction.FROM_CRADLE] + 1).to_bytes(2, "little") + b"\x55"
    decoder = StreamDecoder()
    assert decoder.feed(too_long) == [] and decoder.dropped["bad_length"] == 1


def test_unknown_and_invalid_frames_are_counted_and_skipped() -> None:
    unknown = frame(0x55, b"abc")
    bad_id = frame(0x21, bytes((0,)) + bytes(14))  # robot id 0, checksum right
    wheel_in_wrong_direction = encode(p.WheelSpeeds(1, 2, 3))
    after = p.ServedIds((4, 5))
    decoder = StreamDecoder(Direction.FROM_CRADLE)
    got = decoder.feed(unknown + bad_id + wheel_in_wrong_direction + encode(after))
    assert got == [after]
    assert got[0].offset == len(unknown) + len(bad_id) + len(wheel_in_wrong_direction)
    assert decoder.dropped["unknown_instruction"] == 2
    assert decoder.dropped["invalid_fields"] == 1
    assert "robot_id = 0" in decoder.last_invalid


def test_flush_at_the_end_recovers_packets_behind_a_cut_off_frame() -> None:
    last = p.ServedIds((1, 2))
    cut_off = frame(0x3F, bytes((1, 48)) + bytes(40))[:15]  # claims 48 bytes, 24 follow
    data = b"\x01" + cut_off + encode(last) + b"\xff"
    decoder = StreamDecoder()
    assert decoder.feed(data) == []
    got = decoder.flush()
    assert got == [last] and got[0].offset == 16
    assert decoder.pending == 0
    assert decoder.dropped["truncated"] == 1 and decoder.dropped["garbage_bytes"] == 1 + 14 + 1
    assert decoder.flush() == []


def test_buffer_stays_bounded_and_reset_forgets_a_partial_frame() -> None:
    decoder = StreamDecoder()
    decoder.feed(b"\xff" * 100_000)
    assert decoder.pending == 1 and decoder.dropped["garbage_bytes"] == 99_999
    partial = HEADER + (258).to_bytes(2, "little") + b"\x3f" + bytes(200)
    decoder.feed(partial)
    assert 0 < decoder.pending < decoder.max_frame
    decoder.reset()
    assert decoder.pending == 0
    status = p.Status(9, 1, 1, 1, 1)
    got = decoder.feed(encode(status))
    assert got == [status] and got[0].offset == decoder.position - 21


@settings(max_examples=150, deadline=None)
@given(data=st.binary(max_size=3000), cuts=st.lists(st.integers(1, 700), max_size=20))
def test_never_raises_and_splitting_changes_nothing(data: bytes, cuts: list[int]) -> None:
    seed = encode(p.Status(1, 2, 3, 4, 5))
    data = data[: len(data) // 2] + seed + data[len(data) // 2 :]  # at least one real frame
    whole = StreamDecoder()
    expected = whole.feed(data)
    split = StreamDecoder()
    got = feed_in_chunks(split, data, cuts)
    assert [(q.offset, q) for q in got] == [(q.offset, q) for q in expected]
    assert split.dropped == whole.dropped
    assert split.pending <= split.max_frame
