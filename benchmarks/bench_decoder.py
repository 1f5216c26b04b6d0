"""Throughput of the cradle stream decoder against the 1 Mbaud line and a naive decoder.

The stream is what a two-cradle lab sees: status packets of 9 robots, now and then a few bytes
of line noise or a frame cut short. The naive baseline walks the bytes one at a time with a
state machine and builds each packet with its validating constructor, as a first attempt would.

    python3 benchmarks/bench_decoder.py [--mb 2] [--repeats 3]
"""

from __future__ import annotations

import argparse
import random
import time

from firmware_protocol import packets as p
from firmware_protocol.codec import encode
from firmware_protocol.packets import Direction
from firmware_protocol.registry import BY_INSTR
from firmware_protocol.stream import StreamDecoder

LINE_MB_S = 0.1  # 1,000,000 baud, 8N1: 10 bits per byte


def realistic_stream(megabytes: float, seed: int = 0) -> bytes:
    rng = random.Random(seed)
    pieces: list[bytes] = []
    size = 0
    pose = {robot_id: [rng.randint(-400, 360), rng.randint(-260, 260), rng.randint(-180, 180)] for robot_id in range(1, 10)}
    while size < megabytes * 1e6:
        for robot_id, (x, y, heading) in pose.items():
            frame = encode(p.Status(robot_id, x, y, heading, 3900 - robot_id, rng.randint(-500, 500), 3, -2))
            roll = rng.random()
            if roll < 0.002:
                frame = frame[: rng.randint(1, 20)]  # cut short
            elif roll < 0.012:
                frame += rng.randbytes(rng.randint(1, 20))  # line noise
            pieces.append(frame)
            size += len(frame)
            pose[robot_id] = [x + rng.randint(-2, 2), y + rng.randint(-2, 2), heading + rng.randint(-1, 1)]
    return b"".join(pieces)


class NaiveDecoder:
    """Byte-at-a-time state machine: the baseline the real decoder is measured against."""

    def __init__(self, direction: Direction) -> None:
        self.table = BY_INSTR[direction]
        self.state = 0
        self.frame = bytearray()
        self.need = 0

    def feed(self, data: bytes) -> list[p.Packet]:
        out: list[p.Packet] = []
        for byte in data:
            if self.state == 0:
                if byte == 0xFF:
                    self.frame = bytearray((byte,))
                    self.state = 1
            elif self.state == 1:
                if byte == 0xFD:
                    self.frame.append(byte)
                    self.state = 2
                else:
                    self.state = 1 if byte == 0xFF else 0
            elif self.state in (2, 3):
                self.frame.append(byte)
                self.state += 1
                if self.state == 4:
                    self.need = self.frame[2] | (self.frame[3] << 8)
                    if not 2 <= self.need <= 300:
                        self.state = 0
            else:
                self.frame.append(byte)
                self.need -= 1
                if self.need == 0:
                    self.state = 0
                    if sum(self.frame[:-1]) & 0xFF == self.frame[-1]:
                        cls = self.table.get(self.frame[4])
                        if cls is not None:
                            try:
                                out.append(cls.decode_params(bytes(self.frame[5:-1])))
                            except ValueError:
                                pass
        return out


def throughput(decoder_factory, data: bytes, chunk: int, repeats: int) -> tuple[float, float, int]:
    """Best-of-repeats MB/s by this process's CPU time (robust when the cores are shared)
    and by wall time, and the packet count."""
    best_cpu = best_wall = float("inf")
    count = 0
    for _ in range(repeats):
        decoder = decoder_factory()
        wall, cpu = time.perf_counter(), time.process_time()
        count = 0
        for pos in range(0, len(data), chunk):
            count += len(decoder.feed(data[pos : pos + chunk]))
        best_cpu = min(best_cpu, time.process_time() - cpu)
        best_wall = min(best_wall, time.perf_counter() - wall)
    return len(data) / best_cpu / 1e6, len(data) / best_wall / 1e6, count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mb", type=float, default=2.0, help="size of the test stream")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    args = parser.parse_args()

    data = realistic_stream(args.mb)
    naive_data = data[: len(data) // 10]
    print(f"stream: {len(data) / 1e6:.2f} MB, status packets of 9 robots, ~1% noise, 0.2% cut short")
    print(f"line rate (1 Mbaud 8N1): {LINE_MB_S:.2f} MB/s")
    print("MB/s per CPU-second of this process (wall-clock MB/s in brackets; lower when cores are shared)")
    naive, naive_wall, naive_count = throughput(
        lambda: NaiveDecoder(Direction.FROM_CRADLE), naive_data, 4096, args.repeats
    )
    _, _, fast_count = throughput(StreamDecoder, naive_data, 4096, 1)
    if naive_count > fast_count:
        raise SystemExit(f"naive decoder found {naive_count} packets, StreamDecoder {fast_count}: a bug")
    print(
        f"naive byte-at-a-time  4096 B chunks: {naive:6.2f} MB/s [{naive_wall:6.2f}]  "
        f"{naive / LINE_MB_S:6.1f}x line  ({naive_count} packets in a tenth of the stream; "
        f"StreamDecoder finds {fast_count})"
    )
    for chunk in (64, 4096, 65536):
        rate, wall, count = throughput(StreamDecoder, data, chunk, args.repeats)
        print(
            f"StreamDecoder {chunk:6d} B chunks: {rate:6.2f} MB/s [{wall:6.2f}]  "
            f"{rate / LINE_MB_S:6.1f}x line  {rate / naive:5.1f}x naive  {count} packets"
        )


if __name__ == "__main__":
    main()
