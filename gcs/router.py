"""``tpmp router``: one Zenoh router that a simulated swarm's agents and ground stations dial.

A swarm in ``[zenoh] mode = "peer"`` (deployment) is a full mesh: every agent
holds a link to every other, K (K − 1) / 2 links. At K = 50 on one small
machine Zenoh 1.10.2's mesh loses most samples and delivers some under
another key (``docs/results.md``, "K = 50 bring-up"). With ``mode =
"client"`` and this router in ``connect``, every node holds one link, to the
router, which forwards each sample to the sessions that subscribed to its
key: K links instead of K².

The router is a single point of failure: when it dies, every agent loses
every neighbour's liveliness at once and the swarm holds (``docs/protocol.md``,
"Routers"). It is for simulation and ground-hosted set-ups on one machine;
a deployed swarm stays peer-to-peer. It serves plain TCP only: on a secured
swarm (mutual TLS and access control) the access rules name each link's
certificate, which behind a router would be the router's, so it refuses.

    tpmp router --swarm swarm.toml [--listen tcp/127.0.0.1:7447]

By default it listens on the swarm's ``[zenoh] connect`` endpoints, where
its clients will look for it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
from collections.abc import Sequence

import zenoh

from gcs.session import GcsError, SwarmInfo

__all__ = ["Router", "add_arguments", "router_config", "run"]

DEFAULT_SWARM = "config/demo.toml"


def router_config(info: SwarmInfo, listen: Sequence[str]) -> zenoh.Config:
    """The Zenoh configuration of a router for ``info``'s swarm, listening on ``listen``.

    :class:`GcsError` for a secured swarm or no endpoint. Its lease is the
    swarm's: a dead client is noticed as fast as a dead peer would be.
    """
    z = info.zenoh
    if not z.insecure:
        raise GcsError(
            f"swarm {info.name!r} is secured (mutual TLS and access control): its access rules "
            "name each link's certificate, which behind a router is the router's; "
            "a secured swarm runs peer-to-peer"
        )
    if not listen:
        raise GcsError(
            f"swarm {info.name!r} names no router ([zenoh] connect): give --listen ENDPOINT"
        )
    conf = zenoh.Config()
    for key, value in (
        ("mode", "router"),
        ("listen/endpoints", list(listen)),
        ("connect/endpoints", []),
        ("scouting/multicast/enabled", False),
        ("transport/link/tx/lease", z.lease_ms),
    ):
        conf.insert_json5(key, json.dumps(value))
    return conf


class Router:
    """A Zenoh router session for one swarm; open while in the ``with`` block."""

    def __init__(self, info: SwarmInfo, listen: Sequence[str] = ()) -> None:
        self.listen = tuple(listen) or info.zenoh.connect
        conf = router_config(info, self.listen)
        try:
            self.session = zenoh.open(conf)
        except zenoh.ZError as e:
            raise GcsError(f"cannot open a router on {', '.join(self.listen)}: {e}") from None

    def close(self) -> None:
        """Close the router: every client loses every other at once."""
        with contextlib.suppress(zenoh.ZError):  # closed already
            self.session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register the options of ``tpmp router``."""
    p.add_argument(
        "--swarm", default=DEFAULT_SWARM, help=f"swarm configuration (default {DEFAULT_SWARM})"
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (default: the swarm's "
        "[zenoh] connect); repeat for more",
    )


def run(args: argparse.Namespace) -> int:
    """Serve the swarm's clients until SIGTERM or Ctrl-C; 2 if it cannot start."""
    zenoh.init_log_from_env_or("error")
    try:
        info = SwarmInfo.load(args.swarm)
        router = Router(info, args.listen)
    except GcsError as e:
        print(f"tpmp router: error: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with router:
        print(
            f"router for swarm {info.name!r} on {', '.join(router.listen)} "
            "(simulation only: a deployed swarm runs peer-to-peer)",
            flush=True,
        )
        try:
            while not stop.wait(1.0):
                pass
        except KeyboardInterrupt:
            pass
    return 0
