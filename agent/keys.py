"""Every Zenoh key expression of a swarm, in one place (``docs/protocol.md``).

All keys live under ``tpmp/<swarm>/``, and every key a node puts on names the
node: UAV ``i`` speaks under ``uav/i/...`` (and into others' inboxes as
``uav/<dst>/inbox/i``), ground station ``n`` under ``gcs/n/...``. With access
control on (:mod:`agent.acl`), Zenoh lets a node put only under its own name,
so the key of a message is its authenticated sender: :meth:`Keys.sender`.
"""

from __future__ import annotations

__all__ = ["Keys", "Sender"]

Sender = int | str | None
"""Who put a message: a UAV id, ``"gcs/<name>"``, or None (a key of no one)."""


def _segment(v: int | str, what: str) -> str:
    s = str(v)
    if not s or "/" in s or (s != "*" and any(c in s for c in "*$#?")):
        raise ValueError(f"bad {what} {v!r} in a key")
    return s


class Keys:
    """The key expressions of one swarm."""

    def __init__(self, swarm: str) -> None:
        if not swarm or any(c in swarm for c in "/*$#?"):
            raise ValueError(f"bad swarm name {swarm!r}")
        self.root = f"tpmp/{swarm}"

    def _uav(self, uav: int | str, leaf: str) -> str:
        return f"{self.root}/uav/{_segment(uav, 'UAV id')}/{leaf}"

    def _gcs(self, name: str, leaf: str) -> str:
        return f"{self.root}/gcs/{_segment(name, 'ground station')}/{leaf}"

    def state(self, uav: int | str = "*") -> str:
        """Periodic state of one UAV (or all, with ``*``)."""
        return self._uav(uav, "state")

    def summary(self, uav: int | str = "*") -> str:
        """The same state, put here instead every ``summary_period_s``: what every agent hears.

        The full-rate ``state`` key is subscribed only by the UAV's Ẽ-neighbours
        and the coordinator (``docs/protocol.md``, "State traffic").
        """
        return self._uav(uav, "summary")

    def routes(self, uav: int | str = "*") -> str:
        """A UAV's static routing table."""
        return self._uav(uav, "routes")

    def plan(self, uav: int | str = "*") -> str:
        """Round traffic put by ``uav``: its bids, and as coordinator its rounds and decisions."""
        return self._uav(uav, "plan")

    def targets(self, uav: int | str = "*") -> str:
        """Target status put by ``uav`` as coordinator (accepted, covered, given up)."""
        return self._uav(uav, "targets")

    def events(self, uav: int | str = "*") -> str:
        """Refusals, alarms and notable events of ``uav``, for the ground station."""
        return self._uav(uav, "events")

    def in_view(self, uav: int | str = "*") -> str:
        """Targets ``uav`` first had within sensing range (``in_view``), for the ground station."""
        return self._uav(uav, "in_view")

    def inbox(self, dst: int | str = "*", src: int | str = "*") -> str:
        """Point-to-point protocol messages from ``src`` to ``dst``."""
        return f"{self._uav(dst, 'inbox')}/{_segment(src, 'UAV id')}"

    def alive(self, uav: int | str = "*") -> str:
        """Liveliness token of a UAV's agent."""
        return f"{self.root}/alive/{_segment(uav, 'UAV id')}"

    def command(self, gcs: str = "*") -> str:
        """Swarm commands from ground station ``gcs`` (hold, resume, land, rtl, leave)."""
        return self._gcs(gcs, "command")

    def reconfigure(self, gcs: str = "*") -> str:
        """Topology reconfiguration requests from ground station ``gcs``."""
        return self._gcs(gcs, "reconfigure")

    def submit(self, gcs: str = "*") -> str:
        """Target submissions of ground station ``gcs``: a query to the coordinator's queryable."""
        return self._gcs(gcs, "submit")

    @property
    def everything(self) -> str:
        """Every key of the swarm (for recorders)."""
        return f"{self.root}/**"

    def sender(self, key: str) -> Sender:
        """Who a key belongs to: the UAV id, ``"gcs/<name>"``, or None.

        An inbox key belongs to its source, ``uav/<dst>/inbox/<src>`` → ``src``.

        Examples
        --------
        >>> k = Keys("demo")
        >>> k.sender("tpmp/demo/uav/3/plan"), k.sender("tpmp/demo/uav/3/inbox/5")
        (3, 5)
        >>> k.sender("tpmp/demo/gcs/ops/command"), k.sender("tpmp/other/uav/3/plan")
        ('gcs/ops', None)
        """
        prefix = self.root + "/"
        if not key.startswith(prefix):
            return None
        parts = key[len(prefix) :].split("/")
        if len(parts) >= 3 and parts[0] == "gcs" and parts[1] and parts[1] != "*":
            return f"gcs/{parts[1]}"
        if len(parts) >= 3 and parts[0] == "uav":
            owner = parts[3] if len(parts) == 4 and parts[2] == "inbox" else parts[1]
            if owner.isdigit():
                return int(owner)
        return None
