"""Zenoh sessions: the configuration every bus session starts from (explicit endpoints,
scouting off) and :class:`Router`, a session in router mode (the hub of a distributed run)."""

from __future__ import annotations

import json
import os
from typing import Any, Sequence

from relnav.bus.common import BusError

#: Reconnection schedule of sessions made without a config file (ms; doubling).
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
#: Zenoh's receive limit for one fragmented message (``transport/link/rx/max_message_size``,
#: bytes; Zenoh's default is 1 GiB): a larger payload is dropped while it is reassembled,
#: before it is buffered whole. The longest relnav message is 1 592 bytes; anything up to
#: one batch (64 KiB) is not fragmented at all.
MAX_MESSAGE_SIZE = 65536


def zenoh_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    scouting: bool = False,
    config_file: str | os.PathLike[str] | None = None,
) -> Any:
    """A Zenoh configuration with explicit endpoints; multicast and gossip scouting off
    unless ``scouting``; fragmented messages above :data:`MAX_MESSAGE_SIZE` dropped.
    ``listen`` empty means listen on nothing (not every interface)."""
    import zenoh

    if mode not in ("peer", "client", "router"):
        raise ValueError(f"mode must be 'peer', 'client' or 'router', got {mode!r}")
    c = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    if listen or not config_file:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("transport/link/rx/max_message_size", json.dumps(MAX_MESSAGE_SIZE))
    c.insert_json5("scouting/multicast/enabled", json.dumps(scouting))
    c.insert_json5("scouting/gossip/enabled", json.dumps(scouting))
    if not config_file:
        # Reconnect soon after a router restart or a link drop (Zenoh's default waits up to
        # 4 s between attempts); a config file decides for itself.
        c.insert_json5("connect/retry", json.dumps(RECONNECT))
    return c


class Router:
    """A Zenoh session in router mode: the hub that simulator and estimator hosts connect to
    in a distributed run (``zenohd`` does the same job; see ``docs/distributed.md``)."""

    def __init__(self, listen: Sequence[str], *, scouting: bool = False, config_file: str | None = None) -> None:
        if not listen:
            raise ValueError("a router needs at least one listen endpoint, e.g. tcp/0.0.0.0:7447")
        self.listen = list(listen)
        self.scouting = scouting
        self.config_file = config_file
        self._config()  # a bad config fails here, not at open
        self.session: Any = None

    def _config(self) -> Any:
        return zenoh_config("router", self.listen, scouting=self.scouting, config_file=self.config_file)

    def open(self) -> "Router":
        """Open (or, after :meth:`close`, open again: a router restart)."""
        import zenoh

        if self.session is not None:
            raise BusError("the router is already open")
        self.session = zenoh.open(self._config())
        return self

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> "Router":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()
