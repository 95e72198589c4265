"""Leave no trace: parameters the agent changes are read first and restored after.

PX4 takes its take-off altitude from MIS_TAKEOFF_ALT and caps OFFBOARD speed
with MPC_XY_VEL_MAX; the agent sets both, and :class:`ParamGuard` puts the
owner's values back when the agent lands, leaves or stops.

The fence's own parameters (ArduPilot's FENCE_TYPE and FENCE_ENABLE, PX4's
GF_ACTION) are held apart: :meth:`ParamGuard.restore` leaves them as they are,
and :meth:`ParamGuard.restore_fence` puts them back only once the fence is
disabled and cleared, so the autopilot never enforces our polygon with the
owner's type or action, or the owner's circle and ceiling over a vehicle still
out in the area.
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
        self.fence_names: set[str] = set()
        """Which of them belong to the fence (restored by :meth:`restore_fence` only)."""
        self._lock = threading.Lock()

    def remember(self, name: str, *, fence: bool = False, timeout_s: float = 3.0) -> None:
        """Read and keep the owner's value (the first time) of a parameter about to change.

        For one a command changes (DO_FENCE_ENABLE sets FENCE_ENABLE). ``fence``:
        it is the fence's, held back until :meth:`restore_fence`.
        """
        with self._lock:
            if name not in self.saved:
                self.saved[name] = self.link.get_param(name, timeout_s=timeout_s)
            if fence:
                self.fence_names.add(name)

    def set(self, name: str, value: float, *, fence: bool = False, timeout_s: float = 3.0) -> None:
        """Remember the current value (the first time), then set ``value``."""
        self.remember(name, fence=fence, timeout_s=timeout_s)
        self.link.set_param(name, value, timeout_s=timeout_s)

    def held(self) -> list[str]:
        """The fence's parameters still changed (waiting for :meth:`restore_fence`)."""
        with self._lock:
            return [n for n in self.saved if n in self.fence_names]

    def restore(self) -> list[str]:
        """Write back every saved value but the fence's; returns the names not restored.

        Safe at any time, in flight too: the fence stays as it was enabled.
        """
        return self._restore(fence=False)

    def restore_fence(self) -> list[str]:
        """Write back the fence's parameters, in the order they were first changed.

        Call only with the agent's fence disabled and cleared: FENCE_TYPE comes
        back before FENCE_ENABLE does, so an owner's fence is re-enabled (if it
        was on) with its own type; after a failure the rest stay as they are.
        Returns the names not restored.
        """
        return self._restore(fence=True)

    def _restore(self, *, fence: bool) -> list[str]:
        with self._lock:
            saved = {n: v for n, v in self.saved.items() if (n in self.fence_names) == fence}
            for name in saved:
                del self.saved[name]
        failed: list[str] = []
        for name, value in saved.items():
            if failed and fence:
                # FENCE_ENABLE back on over a FENCE_TYPE still ours would be half restored
                failed.append(name)
                log.error("not restoring parameter %s to %g: an earlier fence parameter "
                          "was not restored", name, value)  # fmt: skip
                continue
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
