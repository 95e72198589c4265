"""Leave no trace: parameters the agent changes are read first and restored after.

PX4 takes its take-off altitude from MIS_TAKEOFF_ALT and caps OFFBOARD speed
with MPC_XY_VEL_MAX; the agent sets both, and :class:`ParamGuard` puts the
owner's values back when the agent lands, leaves or stops.
"""

from __future__ import annotations

import logging
import threading
from typing import Protocol

from agent.errors import LinkError

__all__ = ["ParamGuard", "ParamLink"]

log = logging.getLogger("tpmp.mavlink")


class ParamLink(Protocol):
    """The parameter half of the link."""

    def get_param(self, name: str, *, timeout_s: float = ...) -> float:
        """Read one parameter."""
        ...

    def set_param(self, name: str, value: float, *, timeout_s: float = ...) -> None:
        """Write one parameter (waiting for the echo)."""
        ...

    def alive(self) -> bool:
        """True while the autopilot's heartbeats keep coming."""
        ...


class ParamGuard:
    """Set parameters through this; :meth:`restore` writes the original values back."""

    def __init__(self, link: ParamLink) -> None:
        self.link = link
        self.saved: dict[str, float] = {}
        """Original values of the parameters changed so far."""
        self._lock = threading.Lock()

    def set(self, name: str, value: float, *, timeout_s: float = 3.0) -> None:
        """Remember the current value (the first time), then set ``value``."""
        with self._lock:
            if name not in self.saved:
                self.saved[name] = self.link.get_param(name, timeout_s=timeout_s)
        self.link.set_param(name, value, timeout_s=timeout_s)

    def restore(self) -> list[str]:
        """Write every saved value back; returns the names that could not be restored."""
        with self._lock:
            saved, self.saved = self.saved, {}
        failed: list[str] = []
        for name, value in saved.items():
            if failed and not self.link.alive():
                # no echo and no heartbeat: the autopilot is gone, and each try would wait
                # out its timeout (an agent's exit took 9 s on three parameters)
                failed.append(name)
                log.error("could not restore parameter %s to %g: autopilot silent", name, value)
                continue
            try:
                self.link.set_param(name, value)
                log.info("parameter %s restored to %g", name, value)
            except LinkError as e:
                failed.append(name)
                log.error("could not restore parameter %s to %g: %s", name, value, e)
        return failed
