"""Publish->receive latency of a 16-robot FleetSnapshot between two processes over the Bus.

Baseline in the same run: raw Zenoh bytes of the same size, no pydantic, no dispatch thread,
so the difference is what validation and the Bus cost. Variants: default publisher (drops at
the sender when congested), express (no batching), block (waits instead of dropping). Both processes meet at a router in
this process and then talk peer to peer, as the fleet does. Times use CLOCK_MONOTONIC, which
all processes on one machine share.

    python3 benchmarks/bench_bus_latency.py [--slow-count 30] [--fast-count 2000]
"""

from __future__ import annotations

import argparse
import multiprocessing
import socket
import struct
import threading
import time
from typing import Any

import numpy as np
import zenoh
from zenoh.handlers import Callback

from maru_fleet.bus import Bus, BusConfig, run_router
from maru_fleet.bus.codec import decode, encode
from maru_fleet.messages import FleetSnapshot, RobotState

VARIANTS = ("raw", "bus", "bus-express", "bus-block")


def snapshot(t: float) -> FleetSnapshot:
    robots = [
        RobotState(robot_id=i, x=0.1 * i - 0.8, y=0.05 * i, vx=0.01 * i, vy=-0.02 * i,
                   heading=0.3 * i, radius=0.15, source="pattern", age=0.033)
        for i in range(1, 17)
    ]
    return FleetSnapshot(t=t, seq=12345, robots=robots)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def publisher_process(port: int, plan: list[tuple[str, float, int]], out: Any) -> None:
    """Publish each (variant, rate, count) in turn, stamping the monotonic send time."""
    config = BusConfig(connect=[f"tcp/127.0.0.1:{port}"])
    template = snapshot(0.0)
    size = len(template.model_dump_json())
    with Bus(config) as bus, zenoh.open(config.to_zenoh()) as raw_session:
        for variant, rate, count in plan:
            key = f"bench/{variant}/{rate:g}"
            if variant == "raw":
                raw = raw_session.declare_publisher(key)
                ready = lambda: raw.matching_status.matching  # noqa: E731
                def send() -> None:
                    raw.put(struct.pack("<d", time.monotonic()) + b"x" * (size - 8))
            else:
                publisher = bus.publisher(
                    key, FleetSnapshot, express=variant == "bus-express", block=variant == "bus-block"
                )
                ready = lambda: publisher.has_subscribers  # noqa: E731
                def send() -> None:
                    publisher.put(template.model_copy(update={"t": time.monotonic()}))
            while not ready():
                time.sleep(0.01)
            period = 1.0 / rate
            next_send = time.monotonic()
            for _ in range(count):
                send()
                next_send += period
                delay = next_send - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            time.sleep(0.2)
    out.put(size)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slow-count", type=int, default=30, help="messages at 10 Hz per variant")
    parser.add_argument("--fast-count", type=int, default=2000, help="messages at 1 kHz per variant")
    args = parser.parse_args()
    rates = ((10.0, args.slow_count), (1000.0, args.fast_count))
    plan = [(variant, rate, count) for rate, count in rates for variant in VARIANTS]
    latencies: dict[str, list[float]] = {f"bench/{v}/{r:g}": [] for v, r, _ in plan}

    port = free_port()
    with run_router(BusConfig.router(listen=[f"tcp/127.0.0.1:{port}"])), \
            Bus(BusConfig(connect=[f"tcp/127.0.0.1:{port}"])) as bus, \
            zenoh.open(BusConfig(connect=[f"tcp/127.0.0.1:{port}"]).to_zenoh()) as raw_session:
        lock = threading.Lock()

        def on_raw(sample: zenoh.Sample) -> None:
            now = time.monotonic()
            (sent,) = struct.unpack_from("<d", sample.payload.to_bytes())
            with lock:
                latencies[str(sample.key_expr)].append(now - sent)

        def on_model(model: FleetSnapshot, key: str) -> None:
            now = time.monotonic()
            with lock:
                latencies[key].append(now - model.t)

        raw_sub = raw_session.declare_subscriber("bench/raw/*", Callback(on_raw, indirect=False))
        for variant in VARIANTS[1:]:
            bus.subscribe(f"bench/{variant}/*", FleetSnapshot, on_model)
        context = multiprocessing.get_context("spawn")
        out = context.Queue()
        child = context.Process(target=publisher_process, args=(port, plan, out), daemon=True)
        child.start()
        size = out.get(timeout=300)
        child.join(10)
        expected = {f"bench/{v}/{r:g}": n for v, r, n in plan}
        deadline = time.monotonic() + 5.0  # let a backlog drain before closing
        while time.monotonic() < deadline and any(len(latencies[k]) < n for k, n in expected.items()):
            time.sleep(0.05)
        raw_sub.undeclare()
        dropped = bus.dropped

    model = snapshot(time.monotonic())
    data = encode(model, 1 << 20)
    reps = 2000
    start = time.perf_counter()
    for _ in range(reps):
        encode(model, 1 << 20)
    encode_us = (time.perf_counter() - start) / reps * 1e6
    start = time.perf_counter()
    for _ in range(reps):
        decode(data, FleetSnapshot, 1 << 20)
    decode_us = (time.perf_counter() - start) / reps * 1e6

    print(f"FleetSnapshot of 16 robots: {size} bytes of JSON; raw baseline sends {size} bytes")
    print(f"{'variant':<12} {'rate':>7} {'received':>11} {'median ms':>10} {'p99 ms':>8} {'median/raw':>10}")
    for rate in (10.0, 1000.0):
        raw_median = float(np.median(latencies[f"bench/raw/{rate:g}"]))
        for variant in VARIANTS:
            values = np.asarray(latencies[f"bench/{variant}/{rate:g}"]) * 1e3
            received = f"{len(values)}/{expected[f'bench/{variant}/{rate:g}']}"
            median, p99 = np.median(values), np.percentile(values, 99)
            print(f"{variant:<12} {rate:>5g}Hz {received:>11} {median:>10.3f} {p99:>8.3f}"
                  f" {median / (raw_median * 1e3):>9.2f}x")
    print(f"in-process, one message: encode {encode_us:.1f} us, strict decode {decode_us:.1f} us")
    print(f"dropped by the bus: {dropped or 'none'}")


if __name__ == "__main__":
    main()
