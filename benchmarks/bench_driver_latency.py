"""Status packet in -> wheel command out, through the serial driver and a Zenoh echo process.

A FakeCradle injects a status packet on its pty; the serial driver publishes it as RobotStatus;
an echo process (a stand-in agent with no thinking) publishes a WheelCommand on receipt; the
driver gates it and writes the wheel packet, which the fake cradle receives. The figure is the
time from inject to that receipt: median and p99 (target p99 < 10 ms). The baseline, measured in
the same run, is the pty alone: a reader that answers each status with a wheel packet directly.

    python3 benchmarks/bench_driver_latency.py [--samples 300] [--hz 50]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import socket
import threading
import time

import numpy as np


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def echo(endpoint: str, prefix: str, ready: mp.Event, stop: mp.Event) -> None:
    """The stand-in agent: one WheelCommand per RobotStatus, bytes derived from x_px."""
    from maru_fleet.bus import Bus, BusConfig
    from maru_fleet.clock import FleetClock
    from maru_fleet.messages import RobotStatus, WheelCommand

    with Bus(BusConfig(prefix=prefix, connect=(endpoint,))) as bus:
        clock = FleetClock()
        pub = bus.publisher(bus.keys.wheels(1), WheelCommand, express=True)

        def on_status(status: RobotStatus, _key: str) -> None:
            k = status.x_px
            pub.put(WheelCommand(robot_id=1, right=1 + k % 90, left=-(1 + k % 90), seq=k, t=clock.now()))

        bus.subscribe(bus.keys.status(1), RobotStatus, on_status)
        ready.set()
        stop.wait()


class Timer:
    """Matches each wheel packet to its inject by the right-wheel byte (one in flight at a time)."""

    def __init__(self) -> None:
        self.sent: dict[int, float] = {}
        self.latencies: list[float] = []
        self.got = threading.Event()

    def inject(self, cradle, k: int) -> None:
        from firmware_protocol.packets import Status

        self.got.clear()
        self.sent[1 + k % 90] = time.perf_counter()
        cradle.set_status(Status(1, k, 0, 0, 3900))

    def on_wheels(self, robot_id: int, right: int, left: int, flag: int | None) -> None:
        start = self.sent.pop(right, None)
        if start is not None:
            self.latencies.append(time.perf_counter() - start)
            self.got.set()


def measure(cradle, timer: Timer, samples: int, hz: float) -> np.ndarray:
    for k in range(samples):
        timer.inject(cradle, k)
        timer.got.wait(0.5)
        time.sleep(1.0 / hz)
    return np.array(timer.latencies) * 1000.0


def baseline(samples: int, hz: float) -> np.ndarray:
    """The pty path alone: read the status with pyserial, write a wheel packet straight back."""
    import serial

    from firmware_protocol.codec import encode
    from firmware_protocol.fake_cradle import FakeCradle
    from firmware_protocol.packets import Status, WheelSpeeds
    from firmware_protocol.stream import StreamDecoder

    with FakeCradle((1,), status_hz=None) as cradle:
        timer = Timer()
        cradle.on_wheels(timer.on_wheels)
        port = serial.Serial(cradle.port, baudrate=1_000_000, timeout=0.05)
        stop = threading.Event()

        def loop() -> None:
            decoder = StreamDecoder()
            while not stop.is_set():
                for packet in decoder.feed(port.read(max(1, port.in_waiting))):
                    if isinstance(packet, Status):
                        v = 1 + packet.x_px % 90
                        port.write(encode(WheelSpeeds(1, v, -v, 0)))

        thread = threading.Thread(target=loop, daemon=True)
        thread.start()
        result = measure(cradle, timer, samples, hz)
        stop.set()
        thread.join(1.0)
        port.close()
    return result


def through_driver(samples: int, hz: float) -> np.ndarray:
    from firmware_protocol.fake_cradle import FakeCradle
    from maru_fleet.bus import Bus, BusConfig
    from maru_fleet.drivers.serial_driver import SerialDriver, SerialDriverConfig

    endpoint, prefix = f"tcp/127.0.0.1:{_free_port()}", "bench"
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    with Bus(BusConfig.router(listen=(endpoint,), prefix=prefix)), FakeCradle((1,), status_hz=None) as cradle:
        process = ctx.Process(target=echo, args=(endpoint, prefix, ready, stop), daemon=True)
        process.start()
        try:
            if not ready.wait(30):
                raise SystemExit("the echo process did not start")
            timer = Timer()
            cradle.on_wheels(timer.on_wheels)
            with Bus(BusConfig(prefix=prefix, connect=(endpoint,))) as bus:
                with SerialDriver(SerialDriverConfig(ports=(cradle.port,), robots=(1,)), bus) as driver:
                    deadline = time.monotonic() + 10
                    while driver.ports[0].served is None and time.monotonic() < deadline:
                        time.sleep(0.01)
                    measure(cradle, Timer(), 20, hz)  # warm-up: links, publishers, JIT-free but cold caches
                    timer.latencies.clear()
                    return measure(cradle, timer, samples, hz)
        finally:
            stop.set()
            process.join(5)


def describe(name: str, ms: np.ndarray, wanted: int) -> str:
    if ms.size == 0:
        return f"{name}: no samples"
    return (f"{name}: median {np.median(ms):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms, "
            f"max {ms.max():.3f} ms ({ms.size}/{wanted} round trips)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=300)
    parser.add_argument("--hz", type=float, default=50.0)
    args = parser.parse_args()
    base = baseline(args.samples, args.hz)
    full = through_driver(args.samples, args.hz)
    print(describe("baseline (pty + decoder only)", base, args.samples))
    print(describe("serial driver + Zenoh echo process", full, args.samples))
    if base.size and full.size:
        p99 = np.percentile(full, 99)
        print(f"ratio to baseline: median x{np.median(full) / np.median(base):.1f}; "
              f"p99 {p99:.2f} ms against the 10 ms target: {'met' if p99 < 10 else 'MISSED'}")


if __name__ == "__main__":
    main()
