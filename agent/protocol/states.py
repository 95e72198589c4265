"""The states of one agent and the single table of their legal transitions.

Rules
-----
* An agent's state is two enums and nothing else: its **membership** of Ẽ
  (member, joining, leaving, left) and its **motion** (starting, standby,
  launching, ready, moving, hold, landing, link lost, released). No loose
  flag may say otherwise:
  "held" *is* ``motion in HELD``, "member" *is* ``membership in IN_SWARM``.
* Every change of either enum goes through :meth:`AgentState.apply` with one
  :class:`Input`; the pair ``(state, input)`` must be a key of
  :data:`MOTION` or :data:`MEMBERSHIP`, or :class:`~agent.errors.LocalProtocolError`
  is raised and nothing changes (the node logs it and keeps flying).
* A hold remembers its cause. ``operator`` holds (a ``hold`` command) end only
  with a ``resume`` command; ``fault`` holds (alarm, silence, link, refused
  plan, lost member) also end by themselves once the fault has cleared.
* ``starting`` is connecting; ``connected`` leads to ``standby`` (waiting for
  the ground station's ``takeoff``, or, with ``autostart`` and for a joiner,
  for the start-up listening to end) and ``launch`` to ``launching`` (arming,
  take-off, the flight to the formation), which ``formed`` ends. Only
  ``starting`` and ``standby`` are "before the launch": on no edge in flight.
* ``released``: the operator or a failsafe took the vehicle; the agent
  commands nothing more, and nothing leads out of it.
* Once a UAV is ``left`` nothing brings it back: a new agent with ``--join``.
* :data:`ROUND` lists the phases an open round waits in at the coordinator:
  TP3 alone, since the coordinator computes the KMA and ULMC bids itself.

``scripts/protocol_diagram.py`` draws these tables into ``docs/protocol.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from agent.errors import LocalProtocolError

__all__ = [
    "HELD",
    "IN_SWARM",
    "MEMBERSHIP",
    "MOTION",
    "ROUND",
    "AgentState",
    "HoldCause",
    "Input",
    "Membership",
    "Motion",
    "Phase",
    "RoundPhase",
]


class Membership(Enum):
    """Where the UAV stands towards Ẽ."""

    MEMBER = "member"
    JOINING = "joining"  # outside Ẽ, flying to a member and asking to join
    LEAVING = "leaving"  # announced its departure, waiting for the swarm to recover
    LEFT = "left"  # out of Ẽ for good


class Motion(Enum):
    """What the UAV's airframe is doing, as far as the protocol is concerned."""

    STARTING = "starting"  # connecting to the autopilot
    STANDBY = "standby"  # connected, waiting for the launch (takeoff, or the start-up listening)
    LAUNCHING = "launching"  # arming, taking off and flying to the formation
    READY = "ready"  # in formation, standing still, taking part in rounds
    MOVING = "moving"  # flying a committed leg
    HOLD = "hold"  # braked; no new rounds
    LANDING = "landing"  # landing or returning home on the operator's command
    LINK_LOST = "link_lost"  # the autopilot does not answer
    RELEASED = "released"  # the operator or a failsafe has the vehicle; we command nothing


class RoundPhase(Enum):
    """The phases an open round waits in at the coordinator (paper §4).

    KMA is computed when the round opens and ULMC when TP3's result comes
    in (``docs/interpretations.md``, "Bids without a round trip"): TP3, run
    by the UAVs themselves, is the one phase to wait for.
    """

    TP3 = "tp3"


class HoldCause(Enum):
    """Why a hold began: it decides who may end it."""

    NONE = "none"
    OPERATOR = "operator"  # only a resume command ends it
    FAULT = "fault"  # ends by itself once the fault has cleared


class Input(Enum):
    """What moves the state machine."""

    CONNECTED = "connected"
    LAUNCH = "launch"
    FORMED = "formed"
    PLAN_STARTED = "plan_started"
    PLAN_ENDED = "plan_ended"
    HOLD = "hold"
    RESUME = "resume"
    LINK_LOST = "link_lost"
    LINK_RESTORED = "link_restored"
    LAND = "land"
    LEAVE = "leave"
    LEAVE_DONE = "leave_done"
    ADMITTED = "admitted"
    REMOVED = "removed"
    RELEASE = "release"


class Phase(Enum):
    """The phase an agent reports in its :class:`~agent.messages.State` (both enums in one)."""

    STARTING = "starting"
    STANDBY = "standby"
    READY = "ready"
    MOVING = "moving"
    HOLD = "hold"
    LANDING = "landing"
    LINK_LOST = "link_lost"
    JOINING = "joining"
    LEAVING = "leaving"
    LEFT = "left"


_FLYING = (Motion.READY, Motion.MOVING, Motion.HOLD)

MOTION: dict[tuple[Motion, Input], Motion] = {
    (Motion.STARTING, Input.CONNECTED): Motion.STANDBY,
    (Motion.STANDBY, Input.LAUNCH): Motion.LAUNCHING,
    (Motion.LAUNCHING, Input.FORMED): Motion.READY,
    (Motion.READY, Input.PLAN_STARTED): Motion.MOVING,
    (Motion.MOVING, Input.PLAN_ENDED): Motion.READY,
    (Motion.READY, Input.HOLD): Motion.HOLD,
    (Motion.MOVING, Input.HOLD): Motion.HOLD,
    (Motion.HOLD, Input.HOLD): Motion.HOLD,
    (Motion.HOLD, Input.RESUME): Motion.READY,
    (Motion.LINK_LOST, Input.LINK_RESTORED): Motion.HOLD,
    (Motion.STARTING, Input.LAND): Motion.LANDING,
    (Motion.STANDBY, Input.LAND): Motion.LANDING,
    (Motion.LAUNCHING, Input.LAND): Motion.LANDING,
    (Motion.LINK_LOST, Input.LAND): Motion.LANDING,
    **{(m, Input.LINK_LOST): Motion.LINK_LOST for m in _FLYING},
    **{(m, Input.LAND): Motion.LANDING for m in _FLYING},
    **{(m, Input.RELEASE): Motion.RELEASED for m in Motion if m is not Motion.RELEASED},
}
"""Every legal ``(motion, input) -> motion``."""

MEMBERSHIP: dict[tuple[Membership, Input], Membership] = {
    (Membership.MEMBER, Input.LEAVE): Membership.LEAVING,
    (Membership.LEAVING, Input.LEAVE_DONE): Membership.LEFT,
    (Membership.MEMBER, Input.REMOVED): Membership.LEFT,
    (Membership.LEAVING, Input.REMOVED): Membership.LEFT,
    (Membership.JOINING, Input.ADMITTED): Membership.MEMBER,
    (Membership.JOINING, Input.LEAVE_DONE): Membership.LEFT,
}
"""Every legal ``(membership, input) -> membership``."""

ROUND: tuple[RoundPhase, ...] = (RoundPhase.TP3,)
"""The round phases in their only order."""

HELD = frozenset({Motion.HOLD, Motion.LINK_LOST, Motion.LANDING, Motion.RELEASED})
"""Motions in which the UAV flies no committed leg."""

IN_SWARM = frozenset({Membership.MEMBER, Membership.LEAVING})
"""Memberships that count as being in Ẽ (a leaving UAV is until the recovery)."""


@dataclass(slots=True)
class AgentState:
    """The two enums of one agent, changed only through the tables."""

    membership: Membership
    motion: Motion = Motion.STARTING
    cause: HoldCause = HoldCause.NONE

    def can(self, event: Input) -> bool:
        """True if ``event`` is legal now (for either enum)."""
        return (self.motion, event) in MOTION or (self.membership, event) in MEMBERSHIP

    def apply(self, event: Input, cause: HoldCause = HoldCause.NONE) -> None:
        """Take one transition; :class:`LocalProtocolError` if the tables have none."""
        motion = MOTION.get((self.motion, event))
        member = MEMBERSHIP.get((self.membership, event))
        if motion is None and member is None:
            raise LocalProtocolError(
                f"{event.value} is not allowed in {self.membership.value}/{self.motion.value}"
            )
        if motion is not None:
            self.motion = motion
            if event is Input.HOLD:
                # an operator's hold outranks a fault's: only resume ends it
                if self.cause is not HoldCause.OPERATOR:
                    self.cause = cause
            elif motion is not Motion.HOLD:
                self.cause = HoldCause.NONE
            elif event is Input.LINK_RESTORED:
                self.cause = HoldCause.FAULT
        if member is not None:
            self.membership = member

    @property
    def held(self) -> bool:
        """True while no committed leg is flown."""
        return self.motion in HELD

    @property
    def in_swarm(self) -> bool:
        """True while the UAV is part of Ẽ."""
        return self.membership in IN_SWARM

    @property
    def phase(self) -> Phase:
        """The phase to report: membership first when it says more than the motion."""
        if self.membership is Membership.LEFT:
            return Phase.LEFT
        if self.membership is Membership.LEAVING:
            return Phase.LEAVING
        if self.membership is Membership.JOINING and self.motion in (Motion.READY, Motion.MOVING):
            return Phase.JOINING
        if self.motion is Motion.LAUNCHING:
            return Phase.STARTING  # the wire's "starting" covers the launch
        if self.motion is Motion.RELEASED:
            # out of our hands: a take-over is a leave, announced at the next tick
            return Phase.LEAVING if self.membership is Membership.MEMBER else Phase.LEFT
        return Phase(self.motion.value)

    @property
    def before_launch(self) -> bool:
        """On the ground, not launched yet (starting or standby): on no edge in flight."""
        return self.motion in (Motion.STARTING, Motion.STANDBY)
