"""Shared by the driver tests: a private Zenoh router on a free loopback port, waiting."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from maru_fleet.bus import Bus, BusConfig


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def fleet_network(prefix: str = "drvtest") -> Iterator[Callable[[], Bus]]:
    """A router on its own port; yields a factory of peer Buses connected to it (all closed after)."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    buses: list[Bus] = []
    router = Bus(BusConfig.router(listen=(endpoint,), prefix=prefix))

    def peer() -> Bus:
        bus = Bus(BusConfig(prefix=prefix, connect=(endpoint,)))
        buses.append(bus)
        return bus

    try:
        yield peer
    finally:
        for bus in reversed(buses):
            bus.close()
        router.close()


def wait_for(condition: Callable[[], bool], timeout: float = 5.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.005)

