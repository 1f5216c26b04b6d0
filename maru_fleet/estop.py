"""What an e-stop message asks of its receiver.

Anyone may stop the fleet, so stops count on any e-stop key; a release counts only on
`Keys.estop_release`, which the router lets only fleet identities publish on (docs/security.md).
Drivers and agents subscribe `Keys.estop_any` and act only on what `estop_request` returns.
"""

from __future__ import annotations

import logging

from maru_fleet.keys import Keys
from maru_fleet.messages import EStop

log = logging.getLogger(__name__)


def estop_request(estop: EStop, key: str, keys: Keys) -> bool | None:
    """True: stop; False: release; None: ignore it (a release on the open key, or a stray key)."""
    if key == keys.estop:
        if estop.active:
            return True
        log.warning(
            "ignored an e-stop release from %r on %s: releases count only on %s",
            estop.source, key, keys.estop_release,
        )
        return None
    if key == keys.estop_release:
        return estop.active
    log.warning("ignored an e-stop message on unexpected key %s", key)
    return None


def estop_key_for(active: bool, keys: Keys) -> str:
    """Where a sender publishes: stops on the open key, releases on the release key."""
    return keys.estop if active else keys.estop_release
