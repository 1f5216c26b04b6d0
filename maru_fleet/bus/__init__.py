"""The fleet's message bus over Zenoh: configuration, typed publish/subscribe, liveliness."""

from maru_fleet.bus.codec import INVALID, MALFORMED, OVERSIZED, VERSION
from maru_fleet.bus.config import DEFAULT_ROUTER_ENDPOINT, BusConfig, check_endpoint
from maru_fleet.bus.session import (
    CALLBACK_ERROR,
    OVERFLOW,
    Bus,
    BusError,
    Latest,
    Publisher,
    Subscription,
    run_router,
)

__all__ = [
    "CALLBACK_ERROR",
    "DEFAULT_ROUTER_ENDPOINT",
    "INVALID",
    "MALFORMED",
    "OVERFLOW",
    "OVERSIZED",
    "VERSION",
    "Bus",
    "BusConfig",
    "BusError",
    "Latest",
    "Publisher",
    "Subscription",
    "check_endpoint",
    "run_router",
]
