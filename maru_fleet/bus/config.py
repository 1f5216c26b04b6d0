"""How a process joins the fleet's Zenoh network, as one validated configuration.

Discovery on one machine without multicast: one process (the launcher, or `run_router()`) runs
a Zenoh *router* listening on tcp/127.0.0.1:7447; every component is a *peer* that connects to
it and listens on an ephemeral loopback port. The router tells each peer where the others
listen (gossip), so peers link to each other directly: data takes one hop, keeps flowing if the
router dies, and a peer whose router is down opens anyway and (re)connects when it comes back.
Peers do not forward for each other, so without a listen endpoint a peer would hear nobody.
Across machines, give the router `--listen tcp/0.0.0.0:7447` and each peer a listen endpoint
on an address the other machines can reach.
"""

from __future__ import annotations

import json
import re
from typing import Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

from maru_fleet.keys import DEFAULT_PREFIX, Keys

DEFAULT_ROUTER_PORT = 7447
DEFAULT_ROUTER_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_ROUTER_PORT}"
EPHEMERAL_LOOPBACK_ENDPOINT = "tcp/127.0.0.1:0"

Mode = Literal["peer", "client", "router"]

_ENDPOINT = re.compile(
    r"^(?P<proto>tcp|udp|tls|quic|ws|unixsock-stream)/(?P<address>[^#?]+)(?P<rest>[#?].*)?$"
)
_HOST_PORT = re.compile(r"^(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(?P<port>\d{1,5})$")


def check_endpoint(endpoint: str) -> str:
    """Return `endpoint` if it is a Zenoh locator, else raise a ValueError saying what is wanted."""
    match = _ENDPOINT.match(endpoint.strip())
    hint = "expected a Zenoh endpoint like tcp/127.0.0.1:7447 (or tcp/[::1]:7447, udp/..., tls/...)"
    if match is None:
        raise ValueError(f"endpoint {endpoint!r} is not valid: {hint}")
    if match["proto"] in {"tcp", "udp", "tls", "quic", "ws"}:
        host_port = _HOST_PORT.match(match["address"])
        if host_port is None or int(host_port["port"]) > 65535:
            raise ValueError(f"endpoint {endpoint!r} needs a host and a port 0-65535: {hint}")
    return endpoint.strip()


class BusConfig(BaseModel):
    """Everything a Bus needs to open a Zenoh session; defaults join the local router."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    prefix: str = DEFAULT_PREFIX
    mode: Mode = "peer"
    listen: tuple[str, ...] | None = Field(
        default=None,
        description="endpoints to listen on; None: the mode's default (router: "
        f"{DEFAULT_ROUTER_ENDPOINT}, peer: {EPHEMERAL_LOOPBACK_ENDPOINT}, client: none)",
    )
    connect: tuple[str, ...] | None = Field(
        default=None,
        description=f"endpoints to connect to; None: the mode's default (peer and client: "
        f"{DEFAULT_ROUTER_ENDPOINT}, router: none)",
    )
    multicast_scouting: bool = Field(
        default=False, description="off so that tests and labs never leak onto a network"
    )
    lease_ms: int = Field(
        default=1000,
        ge=100,
        description="a silent link is declared dead after this long (a hung process's liveliness "
        "token disappears); short because everything is on one machine or one LAN",
    )
    reconnect_max_ms: int = Field(
        default=1000,
        ge=50,
        description="longest wait between attempts to reach a connect endpoint that is down, so a "
        "restarted router is found again within about this long",
    )
    max_payload_bytes: int = Field(default=1 << 20, gt=0, description="larger payloads are dropped")
    queue_size: int = Field(
        default=256, gt=0, description="samples buffered per subscription before the oldest drop"
    )
    shared_memory: bool = Field(
        default=False,
        description="Zenoh's shared-memory transport; off: fleet messages stay under its 3 KB "
        "threshold, and a receiver keeps the 16 MiB pool of every sender that ever sent it a "
        "larger payload mapped (and counted in its RSS, about 17 MB) after that sender is gone, "
        "so each restarted or stranger sender of large payloads grew every long-lived process",
    )

    @field_validator("prefix")
    @classmethod
    def _check_prefix(cls, value: str) -> str:
        Keys(value)
        return value

    @field_validator("listen", "connect")
    @classmethod
    def _check_endpoints(cls, value: tuple[str, ...] | None) -> tuple[str, ...] | None:
        return None if value is None else tuple(check_endpoint(e) for e in value)

    def open_failure_hint(self) -> str:
        """What to check when a session with this configuration fails to open."""
        if self.mode == "client":
            return "check that the router is up at the connect endpoint, or run as a peer"
        return "check that no other process (a router already running?) holds the listen port"

    @classmethod
    def router(
        cls, listen: tuple[str, ...] | list[str] = (DEFAULT_ROUTER_ENDPOINT,), **kwargs: object
    ) -> BusConfig:
        """The configuration of the one router that the fleet's peers meet at."""
        return cls(mode="router", listen=tuple(listen), **kwargs)

    def with_endpoints(
        self,
        connect: list[str] | tuple[str, ...] | None = None,
        listen: list[str] | tuple[str, ...] | None = None,
    ) -> BusConfig:
        """A copy with the CLI's `--connect/--listen` values; empty or None keeps the current one.

        Raises a one-line ValueError naming the bad endpoint, fit for a CLI error.
        """
        update: dict[str, object] = {}
        if connect:
            update["connect"] = tuple(check_endpoint(e) for e in connect)
        if listen:
            update["listen"] = tuple(check_endpoint(e) for e in listen)
        return BusConfig.model_validate({**self.model_dump(), **update})

    @property
    def keys(self) -> Keys:
        return Keys(self.prefix)

    def effective_listen(self) -> tuple[str, ...]:
        if self.listen is not None:
            return self.listen
        defaults = {"router": (DEFAULT_ROUTER_ENDPOINT,), "peer": (EPHEMERAL_LOOPBACK_ENDPOINT,)}
        return defaults.get(self.mode, ())

    def effective_connect(self) -> tuple[str, ...]:
        if self.connect is not None:
            return self.connect
        return () if self.mode == "router" else (DEFAULT_ROUTER_ENDPOINT,)

    def to_zenoh(self) -> zenoh.Config:
        """The zenoh.Config this describes (scouting off unless asked, short lease, endpoints)."""
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        config.insert_json5("listen/endpoints", json.dumps(list(self.effective_listen())))
        config.insert_json5("connect/endpoints", json.dumps(list(self.effective_connect())))
        config.insert_json5("transport/link/tx/lease", json.dumps(self.lease_ms))
        config.insert_json5("transport/shared_memory/enabled", json.dumps(self.shared_memory))
        retry = {
            "period_init_ms": min(200, self.reconnect_max_ms),
            "period_max_ms": self.reconnect_max_ms,
            "period_increase_factor": 2,
        }
        config.insert_json5("connect/retry", json.dumps(retry))
        return config
