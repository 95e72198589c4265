"""Messages in: who may send what, and the dispatch to the protocol's parts.

With a known sender (the UAV id of the key a message came on, or
``"gcs/<name>"``), the coordinator's messages (round, root, decision, target
status) must come from the current coordinator, per-UAV messages must come
from the UAV they name, and commands and reconfigurations from a ground
station; anything else is refused with an event and dropped. Without a
sender (``None``) the content rules alone apply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.errors import RemoteProtocolError
from agent.messages import (
    Alarm,
    Command,
    Decision,
    HelpReply,
    HelpRequest,
    JoinRequest,
    Leaving,
    Message,
    Reconfigure,
    RoundStart,
    State,
    TargetStatus,
    Tp3Done,
    encode,
)
from agent.protocol.actions import Action, Depart, Fly, Hold, Land, Launch, Log, Publish, Send, Stop
from agent.protocol.backing import Backing
from agent.protocol.commands import Commands
from agent.protocol.coordinator import Coordinator
from agent.protocol.membership import OwnMembership
from agent.protocol.participant import Participant
from agent.protocol.rounds import Rounds
from agent.protocol.states import Input, Membership, Motion
from agent.protocol.targets import Targets
from agent.protocol.topology import TopologyChanges
from agent.protocol.view import SwarmView
from planner import Point

__all__ = ["Inbox", "Sender"]

Sender = int | str | None
"""Who put a message on the bus: a UAV id, ``"gcs/<name>"``, or None when unknown."""

_LOOPBACK = (RoundStart, Tp3Done, Decision)
"""Messages an agent publishes and must also act on itself."""

_FROM_COORDINATOR = (RoundStart, Decision, TargetStatus)
"""Messages only the current coordinator may send."""

_FAULT_ALARMS = ("edge", "link_lost", "neighbour_silent", "bad_plan", "taken_over")
"""Alarms from a member that make everyone hold."""


def author(msg: Message) -> int | None:
    """The UAV a per-UAV message claims to come from (None for other messages)."""
    if isinstance(msg, (State, Leaving, JoinRequest, Alarm)):
        return msg.uav
    if isinstance(msg, Tp3Done):
        return msg.root
    if isinstance(msg, (HelpRequest, HelpReply)):
        return msg.src
    return None


@dataclass(eq=False, repr=False)
class Inbox:
    """Every message's way in (commands go on to :mod:`.commands`)."""

    view: SwarmView
    backing: Backing
    queue: Targets
    changes: TopologyChanges
    own: OwnMembership
    commands: Commands
    rounds: Rounds
    coord: Coordinator
    participant: Participant

    def __post_init__(self) -> None:
        self.last_peer_heard = self.view.created
        self.departed: tuple[float, bool] | None = None  # since when, and whether flying home

    def receive(self, msg: Message, now: float, sender: Sender = None) -> list[Action]:
        """Handle one message from the bus.

        Raises
        ------
        RemoteProtocolError
            For a message that names an unknown UAV or breaks a protocol rule;
            the adapter logs it, publishes an event and carries on.
        """
        why = self._sender_problem(msg, sender, now)
        if why is not None:
            return self.loopback(self.view.event(now, "refused", why, "warning"), now)
        return self.loopback(self._dispatch(msg, now, sender), now)

    def _sender_problem(self, msg: Message, sender: Sender, now: float) -> str | None:
        if sender is None or sender == self.view.me:
            return None
        kind = type(msg).__name__
        if isinstance(msg, (Command, Reconfigure)):
            ok = isinstance(sender, str) and sender.startswith("gcs/")
            return None if ok else f"{kind} from {sender!r}, which is not a ground station"
        if (
            isinstance(msg, _FROM_COORDINATOR)
            and sender != self.view.coordinator
            and not (isinstance(msg, Decision) and self._change_of_another(msg, sender, now))
        ):
            return f"{kind} from {sender!r}, not the coordinator (UAV {self.view.coordinator})"
        claimed = author(msg)
        if claimed is not None and claimed != sender:
            return f"{kind} names UAV {claimed} but comes from {sender!r}"
        return None

    def _change_of_another(self, m: Decision, sender: Sender, now: float) -> bool:
        """A newer topology from a UAV that is not our coordinator, which we must take all the same.

        After a partition, the coordinator our view names may not be the one a
        majority backed: we take a later version from a coordinator we backed at
        ours (it decided on our backing), or from a member of it when a majority
        of Ẽ already reports that version (it took us out, say).
        """
        if not isinstance(sender, int) or m.version <= self.view.version or sender not in m.members:
            return False
        if self.backing.backs_version == self.view.version and sender in self.backing.backed_here:
            return True
        return self.backing.moved_on(m.version, now)

    def loopback(self, actions: list[Action], now: float) -> list[Action]:
        """Our own round messages concern us too; then only what may go out goes out."""
        out: list[Action] = []
        queue = list(actions)
        while queue:
            a = queue.pop(0)
            if isinstance(a, (Publish, Send)):
                try:
                    encode(a.msg)
                except (ValueError, TypeError, OverflowError) as e:
                    out.append(Log("error", f"not sent, cannot encode {type(a.msg).__name__}: {e}"))
                    continue
            released = self.view.st.motion is Motion.RELEASED
            if released and isinstance(a, (Fly, Hold, Land, Launch)):
                continue  # the operator has the vehicle: we command nothing
            if released and isinstance(a, Depart) and a.fly_home:
                a = Depart(a.reason, fly_home=False)
            if isinstance(a, (Hold, Land)):
                self.view.leg = self.view.leg.braked(now)  # where the airframe will stop
            if isinstance(a, Depart) and self.departed is None:
                self.departed = (now, a.fly_home)
                out += self._last_one_out(now)
            out.append(a)
            if isinstance(a, Publish) and isinstance(a.msg, _LOOPBACK):
                queue.extend(self._dispatch(a.msg, now, self.view.me))
        return out

    def _last_one_out(self, now: float) -> list[Action]:
        """Departing with no member left behind: every open target gets its final status."""
        others = [u for u in self.view.topo.ids if u != self.view.me and u in self.view.alive]
        if any(u not in self.view.gone for u in others):
            return []
        return self.queue.give_up_all(now, "the swarm has ended")

    def _dispatch(self, msg: Message, now: float, sender: Sender) -> list[Action]:
        uav = author(msg)
        if uav is not None:
            self.view.check_known(uav, type(msg).__name__)
        if isinstance(msg, State):
            return self._on_state(msg, now)
        if isinstance(msg, TargetStatus):
            return self.queue.on_target_status(msg, now)
        if isinstance(msg, RoundStart):
            return self.participant.on_round_start(msg, now)
        if isinstance(msg, HelpRequest):
            return self.participant.on_help(msg, now)
        if isinstance(msg, HelpReply):
            return self.participant.on_help_reply(msg, now)
        if isinstance(msg, Tp3Done):
            return self.participant.on_tp3_done(msg, now)
        if isinstance(msg, Decision):
            return self.participant.on_decision(msg, now)
        if isinstance(msg, Command):
            return self.commands.on_command(msg, now)
        if isinstance(msg, Alarm):
            return self._on_alarm(msg, now)
        if isinstance(msg, Leaving):
            return self.own.on_leaving(msg, now)
        if isinstance(msg, JoinRequest):
            if (
                self.view.is_coordinator
                and msg.uav in self.view.alive
                and self.view.plausible(msg.x, msg.y)
            ):
                self.view.join_requests[msg.uav] = (msg.x, msg.y)
            return []
        if isinstance(msg, Reconfigure):
            return self.changes.on_reconfigure(msg, now)
        return []  # Event, Routes, SubmitReply, TargetSubmit: nothing for us to do

    def _on_alarm(self, msg: Alarm, now: float) -> list[Action]:
        """A member's alarm holds us; moving, we pass it on, so nobody flies on alone."""
        if (
            msg.uav == self.view.me
            or msg.kind not in _FAULT_ALARMS
            or msg.uav not in self.view.topo
            or msg.uav in self.view.gone
        ):
            return []
        if msg.kind == "neighbour_silent" and msg.t < self.participant.applied_at:
            return []  # a silence from before the decision we fly: it repeats if it lasts
        moving = self.view.st.motion is Motion.MOVING or now < self.view.t_switch
        out = self.coord.hold(now, f"{msg.kind.replace('_', ' ')} alarm from UAV {msg.uav}")
        if out and moving:
            out.append(Publish(Alarm(t=now, uav=self.view.me, kind=msg.kind, peer=msg.uav)))
        return out

    def _on_state(self, msg: State, now: float) -> list[Action]:
        if msg.uav == self.view.me:
            if any(abs(msg.t - t) < 1e-9 for t in self.view.own_states):
                return []  # our own, echoed by the bus
            return self._duplicate(now, f"another agent publishes the state of UAV {self.view.me}")
        if not (self.view.plausible(msg.x, msg.y) and self.view.plausible(msg.dest_x, msg.dest_y)):
            raise RemoteProtocolError(f"state of UAV {msg.uav} at an implausible position")
        if math.hypot(msg.vx, msg.vy) > 10 * self.view.cfg.v_max:
            raise RemoteProtocolError(f"state of UAV {msg.uav} at an implausible speed")
        self.view.states[msg.uav] = msg
        self.view.heard[msg.uav] = now
        self.view.alive.add(msg.uav)
        self.last_peer_heard = now
        out: list[Action] = []
        if (msg.epoch > 0 or msg.version > 0) and msg.uav in self.view.configured:
            out += self._duplicate(now, "the swarm is already flying")
        for m in self.confirmed_leaves():
            out += self.member_gone(m.uav, (m.x, m.y), now, f"leaves ({m.reason})")
        if self.view.lost.get(msg.uav) and msg.uav in self.view.gone and msg.uav in self.view.topo:
            out += self._member_back(msg, now)
        return out

    def confirmed_leaves(self) -> list[Leaving]:
        """Leaves whose UAV's own latest state, stamped or heard after the claim, says ``leaving``.

        (Without its autopilot a UAV stamps its state with its last fix, older than its leave.)
        """
        out = []
        for u, (m, at) in list(self.view.leave_claims.items()):
            st = self.view.states.get(u)
            if st is None or st.phase not in ("leaving", "left"):
                continue
            if st.t >= m.t - 1.0 or self.view.heard.get(u, -math.inf) > at:
                del self.view.leave_claims[u]
                out.append(m)
        return out

    def _member_back(self, msg: State, now: float) -> list[Action]:
        """A member counted lost flies on, in our topology, its token back: a healed partition.

        Until a recovery decision has taken it out of Ẽ it is a member again,
        and it learns any later decision from the coordinator it hears again.
        Its token must be back first: a state delivered late, from before the
        loss, brings back nobody.
        """
        if msg.phase not in ("ready", "moving", "hold") or msg.version < self.view.version:
            return []  # a restarted agent (starting, joining) or one behind: still gone
        del self.view.gone[msg.uav]
        del self.view.lost[msg.uav]
        return self.view.event(now, "member_back", f"UAV {msg.uav} is heard again: a member still")

    def _duplicate(self, now: float, why: str) -> list[Action]:
        """A swarm that already holds our id: refuse to start (before launching only)."""
        if not self.view.st.before_launch or self.view.st.membership is not Membership.MEMBER:
            return []
        text = f"{why}: UAV {self.view.me} is already a member; use --join"
        self.view.st.apply(Input.LAND)
        return [*self.view.event(now, "duplicate_id", text, "error"), Stop(2, text)]

    def member_gone(self, uav: int, last: Point, now: float, how: str) -> list[Action]:
        """A member is out (failed or leaving): hold everyone, keep its targets, recover."""
        self.view.gone[uav] = last
        self.view.lost.pop(uav, None)  # peer_lost marks it again when only the token vanished
        if not self.view.member:
            return []
        return self.coord.hold(now, f"UAV {uav} {how}; recovering the topology")
