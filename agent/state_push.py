"""Fresh states for the neighbours: one per autopilot position report while the UAV flies.

The node loop publishes its state every ``timing.state_period_s``, from the
loop; a loop that blocks (the coordinator computing a round's plans: 0.57 s
measured on 2 loaded cores, ``docs/results.md``) publishes nothing
meanwhile. A neighbour's safety monitor bounds an edge by how far the other
end may have gone since its report (:meth:`agent.safety.SafetyMonitor.deviation`:
it may accelerate for the report's whole age), so on a blend the ages it
judges decide whether a sound edge alarms. :class:`StatePush` makes, on the
MAVLink pump's thread, one state per new position report (put by the agent's
outbox thread: a put that waits must not hold up the pump) while the loop
says the UAV flies (a committed leg, the swarm's running plan, a hold's
halt: :meth:`agent.node.Node._fresh_states`): the loop's latest state with that
report's position, velocity, altitude and time. It goes on the full-rate key
only (the Ẽ-neighbours and the coordinator subscribe it,
:meth:`agent.zenoh_bus.ZenohBus.follow`); the summary to everyone stays the
loop's, at its rate.

Everything but the report's own fields is the loop's latest: nothing the
protocol decides is published from this thread, and while the loop blocks,
the protocol it would describe has not changed.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable

import msgspec

from agent.messages import State

__all__ = ["StatePush"]

log = logging.getLogger("tpmp.agent")


class StatePush:
    """Publish ``template`` with each new position report, while armed.

    ``publish`` puts a state on the full-rate key (it must be safe to call
    from another thread; :meth:`agent.zenoh_bus.ZenohBus.publish` is).
    """

    def __init__(self, publish: Callable[[State], None]) -> None:
        self._publish = publish
        self._lock = threading.Lock()
        self._template: State | None = None
        self._last_t = -math.inf
        self.pushed_at = -math.inf
        """When (the report's time) the last pushed state was stamped; -inf before any."""
        self.pushed = 0
        """States pushed so far."""

    def arm(self, template: State | None) -> None:
        """From the loop: the state to carry on the reports from now on (None: push nothing)."""
        with self._lock:
            self._template = template

    @property
    def armed(self) -> State | None:
        """The template in force (None: disarmed)."""
        with self._lock:
            return self._template

    def on_fix(self, x: float, y: float, vx: float, vy: float, alt: float, t: float) -> None:
        """A new position report (local metres, ENU m/s, metres above home, at ``t``).

        Publishes the armed template stamped with it; a report no newer than
        the last pushed one, a non-finite one, or no template, publishes nothing.
        """
        with self._lock:
            tpl = self._template
            if tpl is None or not t > self._last_t or not t >= tpl.t:
                return
            if not all(math.isfinite(c) for c in (x, y, vx, vy, t)):
                return
            self._last_t = t
        state = msgspec.structs.replace(
            tpl, t=t, x=x, y=y, vx=vx, vy=vy, alt=alt if math.isfinite(alt) else tpl.alt
        )
        try:
            self._publish(state)
        except Exception:  # a failed put must not stop the pump; the loop's states go on
            log.exception("pushing a fresh state failed")
            return
        with self._lock:
            self.pushed_at = t
            self.pushed += 1
