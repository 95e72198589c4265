"""The agent's errors, rooted at :class:`TpmpError`.

``Local…`` errors mean we misused our own API (a bug); ``Remote…`` errors mean
a peer sent something we refuse. Adapters catch :class:`RemoteProtocolError`,
log it, publish an event and keep running.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "LinkError",
    "LocalProtocolError",
    "ProtocolError",
    "RemoteProtocolError",
    "TpmpError",
]


class TpmpError(Exception):
    """Root of every error the agent raises."""


class ConfigError(TpmpError, ValueError):
    """The swarm configuration is unusable; the message names the key."""


class LinkError(TpmpError):
    """The autopilot or the Zenoh session failed."""


class ProtocolError(TpmpError):
    """A protocol rule was broken."""


class LocalProtocolError(ProtocolError):
    """We tried something the protocol does not allow in our state (our bug)."""


class RemoteProtocolError(ProtocolError):
    """A peer's message is malformed, stale or not allowed; it is refused."""
