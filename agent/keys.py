"""Every Zenoh key expression of a swarm, in one place (``docs/protocol.md``).

All keys live under ``tpmp/<swarm>/``. Broadcast traffic is published on
per-kind keys; point-to-point protocol traffic goes to the receiver's inbox.
"""

from __future__ import annotations

__all__ = ["Keys"]


class Keys:
    """The key expressions of one swarm."""

    def __init__(self, swarm: str) -> None:
        if not swarm or any(c in swarm for c in "/*$#?"):
            raise ValueError(f"bad swarm name {swarm!r}")
        self.root = f"tpmp/{swarm}"

    def state(self, uav: int | str = "*") -> str:
        """Periodic state of one UAV (or all, with ``*``)."""
        return f"{self.root}/uav/{uav}/state"

    def inbox(self, uav: int | str = "*") -> str:
        """Point-to-point protocol messages addressed to ``uav``."""
        return f"{self.root}/uav/{uav}/inbox"

    def routes(self, uav: int | str = "*") -> str:
        """A UAV's static routing table."""
        return f"{self.root}/uav/{uav}/routes"

    def alive(self, uav: int | str = "*") -> str:
        """Liveliness token of a UAV's agent."""
        return f"{self.root}/alive/{uav}"

    @property
    def plan(self) -> str:
        """Round traffic: coordinator announcements and every UAV's bids."""
        return f"{self.root}/plan"

    @property
    def targets(self) -> str:
        """Target status for the ground station (accepted, covered, given up)."""
        return f"{self.root}/targets"

    @property
    def submit(self) -> str:
        """Queryable of the coordinator: submit a target, get accepted or refused."""
        return f"{self.root}/coordinator/submit"

    @property
    def command(self) -> str:
        """Swarm commands from the ground station (hold, resume, land, rtl)."""
        return f"{self.root}/command"

    @property
    def events(self) -> str:
        """Refusals, alarms and notable events, for the ground station."""
        return f"{self.root}/events"

    @property
    def everything(self) -> str:
        """Every key of the swarm (for recorders)."""
        return f"{self.root}/**"
