"""A recovery needs a majority's explicit backing: no split-brain after a heal (session 10).

A router restarted under a live 3-agent swarm split it in 2 of 14 trials:
every agent lost every token at once, the tokens came back one agent at a
time, and UAV 0 (hearing {0, 2}) decided topology version 1 = {0, 2} while
UAV 1 (hearing {1, 2}) decided version 1 = {1, 2}: each counted a quorum
from the tokens it heard so far, and both "majorities" shared UAV 2. Here
the same heal is replayed link by link on the sans-IO harness, in the order
that split it; UAV 2 now backs one coordinator only, so only one recovery is
decided and the UAV it removes leaves.
"""

from __future__ import annotations

from typing import Any

import msgspec
import pytest

from agent.messages import Decision, State
from agent.protocol import Publish
from planner import Topology
from tests.agent.harness import Harness, swarm_config

AREA = [[-500, -500], [500, -500], [500, 500], [-500, 500]]


class Links(Harness):
    """The harness over explicit links: a message crosses only a pair that is up.

    The router's part is played as Zenoh plays it: when a pair's link goes
    down each side loses the other's liveliness token, and when it comes
    back each side hears the token again, and then the other's messages.
    """

    def __init__(self, cfg: Any, seed: int, **kw: Any) -> None:
        self.deaf: set[tuple[int, int]] = set()
        """(dst, src): ``dst`` hears neither ``src``'s token nor its messages."""
        self.decided: list[tuple[int, Decision]] = []
        super().__init__(cfg, seed, **kw)

    def handle(self, src: int, actions: list[Any]) -> None:
        for a in actions:
            new = isinstance(a, Publish) and isinstance(a.msg, Decision)
            if new and all(d.r != a.msg.r or s != src for s, d in self.decided):
                self.decided.append((src, a.msg))
        super().handle(src, actions)

    def _enqueue(
        self, dst: int, msg: Any, sender: int | str | None, payload: bytes | None = None
    ) -> None:
        if isinstance(sender, int) and (dst, sender) in self.deaf:
            return
        super()._enqueue(dst, msg, sender, payload)

    def hear(self, dst: int, src: int, up: bool = True) -> None:
        """``dst`` hears ``src`` again (its token, then its messages), or loses it."""
        if up:
            self.deaf.discard((dst, src))
        else:
            self.deaf.add((dst, src))
        p = self.protos[dst]
        self.handle(dst, (p.peer_alive if up else p.peer_lost)(src, self.now))

    def link(self, a: int, b: int, up: bool) -> None:
        """The link between ``a`` and ``b`` goes down, or comes back, both ways at once."""
        self.hear(a, b, up)
        self.hear(b, a, up)

    def wait(self, seconds: float) -> None:
        end = self.now + seconds
        self.run_until(lambda: self.now >= end, seconds + 1)

    def recoveries(self, version: int) -> list[tuple[int, tuple[int, ...]]]:
        """Who decided a change to ``version``, and its members (each decider once)."""
        out: list[tuple[int, tuple[int, ...]]] = []
        for src, d in self.decided:
            if d.outcome == "topology" and d.version == version:
                row = (src, tuple(sorted(d.members)))
                if row not in out:
                    out.append(row)
        return out


def three() -> Links:
    """Three UAVs standing in formation, UAV 2 the hub both others hang on."""
    topo = Topology([0, 1, 2], [(0, 2), (1, 2)])
    pos = {0: (0.0, 0.0), 1: (100.0, 0.0), 2: (50.0, 0.0)}
    cfg = swarm_config(topo, pos, margin=2.0, area=AREA)
    h = Links(cfg, seed=3, fly=True)
    h.wait(1.0)
    return h


@pytest.mark.parametrize("first", [0, 1])
def test_a_swarm_healed_link_by_link_decides_one_recovery(first: int) -> None:
    """All tokens lost, then back one agent at a time in the order that split the swarm.

    0 hears 2 and 1 hears 2 (each has "a majority sharing UAV 2"); 2 hears
    ``first`` a moment before the other; 0 and 1 hear each other last. Only
    the coordinator UAV 2 backs decides version 1; the other hears it, is out
    of Ẽ and leaves; the two that remain agree.
    """
    h = three()
    for a, b in ((0, 1), (0, 2), (1, 2)):
        h.link(a, b, up=False)  # the router dies: every client loses every token at once
    h.wait(2.0)
    assert all(p.gone for p in h.snaps().values())
    assert not h.recoveries(1), "alone, nobody decides anything"
    other = 1 - first
    # Back at the restarted router: 0 and 1 hear UAV 2 at once, UAV 2 hears `first` a
    # moment (one state period and a half) before `other`; 0 and 1 do not hear each other.
    h.link(first, 2, up=True)
    h.hear(other, 2)
    h.wait(0.15)
    h.hear(2, other)
    h.wait(8.0)  # time enough for both to decide, were a majority of tokens enough
    deciders = h.recoveries(1)
    assert len(deciders) == 1, f"two swarms under topology version 1: {deciders}"
    (who, members), removed = deciders[0], other
    assert who == first and members == tuple(sorted({first, 2})), deciders
    h.link(0, 1, up=True)  # the last link back
    h.run_until(lambda: removed in h.departed, 15)
    h.wait(2.0)
    assert h.recoveries(1) == deciders, "the heal added no other decision for version 1"
    stay = [first, 2]
    snaps = {u: h.protos[u].snapshot() for u in h.protos}
    assert snaps[removed].membership.value == "left", snaps[removed]
    assert h.departed[removed].fly_home
    assert {snaps[u].version for u in stay} == {1}
    assert {snaps[u].members for u in stay} == {members}
    assert all(snaps[u].membership.value == "member" for u in stay)
    assert all(removed not in snaps[u].members for u in stay)


def test_a_uav_that_backs_a_coordinator_says_so_in_its_state() -> None:
    """``State.backs`` names the coordinator backed for the recovery from this version."""
    h = three()
    assert all(p.backs == -1 for p in h.snaps().values()), "nothing gone: nobody backed"
    h.link(1, 2, up=False)
    h.link(0, 1, up=False)
    h.run_until(lambda: h.snap(2).backs == 0 and h.snap(0).backs == 0, 1.0)
    assert h.snap(0).version == 0, "backed before the decision"
    assert h.snap(1).backs == -1, "alone, UAV 1 has no majority to back anyone in"
    st = h.protos[2].state(h.now)
    assert isinstance(st, State) and st.backs == 0
    h.run_until(lambda: h.snap(2).version == 1, 10)
    h.wait(0.5)
    assert h.snap(0).backs == -1 and h.snap(2).backs == -1, "a decision applied ends it"
    assert h.protos[2].state(h.now).backs == -1


def test_a_coordinator_without_a_backing_majority_decides_nothing() -> None:
    """Hearing a majority is not enough: the majority must back this coordinator."""
    h = three()
    h.link(0, 1, up=False)
    h.link(1, 2, up=False)
    p0 = h.protos[0]
    hidden = [True]

    def unbacked(dst: int, msg: object) -> bool:
        """UAV 2's states reach UAV 0 saying it backs nobody (as if it backed another)."""
        if hidden[0] and dst == 0 and isinstance(msg, State) and msg.uav == 2 and msg.backs == 0:
            h.inject(msgspec.structs.replace(msg, backs=-1), sender=2, to=[0])
            return True
        return False

    h.drop_if = unbacked
    h.wait(4.0)
    s0 = p0.snapshot()
    st = next(s for s in s0.states if s.uav == 2)
    assert st.backs == -1 and h.now - dict(s0.heard)[2] < 0.5, "UAV 0 hears UAV 2, unbacked"
    assert s0.quorum and p0.changes.at_rest(h.now) is not None, "all else would let it decide"
    assert not h.recoveries(1), h.recoveries(1)
    hidden[0] = False
    h.run_until(lambda: bool(h.recoveries(1)), 10)
    assert h.recoveries(1) == [(0, (0, 2))]


def test_a_backing_is_kept_while_its_coordinator_may_have_used_it_then_released() -> None:
    """UAV 2 backed UAV 0, then lost it: UAV 1 recovers only once 2 has let its backing go.

    UAV 0 might have decided on 2's backing just before the link died (here
    it could not: it never heard 2), so 2 keeps it for ``leave_timeout_s``,
    then backs nobody for twice ``neighbor_timeout_s``, then backs UAV 1.
    """
    h = three()
    for a, b in ((0, 1), (0, 2), (1, 2)):
        h.link(a, b, up=False)
    h.wait(2.0)
    h.hear(2, 0)  # one way only: 2 hears 0, 0 does not hear 2 and has no majority
    h.run_until(lambda: h.snap(2).backs == 0, 1.0)
    h.wait(0.5)
    assert not h.recoveries(1)
    h.hear(2, 0, up=False)
    t_lost = h.now
    h.link(1, 2, up=True)
    tm = h.cfg.timing
    h.wait(tm.leave_timeout_s - 0.5)
    p1, p2 = h.snap(1), h.snap(2)
    assert p2.backs == 0 and p2.coordinator == 1 and p1.backs == 1 and p1.quorum
    assert not h.recoveries(1), "UAV 1 heard a majority, but 2 still backed 0"
    h.run_until(lambda: bool(h.recoveries(1)), 5.0)
    assert h.recoveries(1) == [(1, (1, 2))]
    waited = h.now - t_lost
    assert waited >= tm.leave_timeout_s + 2 * tm.neighbor_timeout_s, waited


def test_a_uav_that_resumed_under_the_old_version_still_takes_the_majoritys_removal() -> None:
    """UAV 0 hears everyone again and resumes at version 0 while 1, backed by 2, removes it.

    Both decisions may carry the same round number; the later topology version
    wins all the same (measured live: a router heal left UAV 0 at version 0 for
    good, its own resume's round number above the removal's).
    """
    h = three()
    for a, b in ((0, 1), (0, 2), (1, 2)):
        h.link(a, b, up=False)
    h.wait(2.5)  # past fault_clear_s: a UAV that hears everyone again resumes at once
    h.link(1, 2, up=True)
    h.hear(0, 1)  # one way: 0 hears 1, 1 does not hear 0
    h.hear(0, 2)
    h.run_until(lambda: bool(h.recoveries(1)), 3.0)
    assert h.recoveries(1) == [(1, (1, 2))]
    mine = [d for src, d in h.decided if src == 0 and d.version == 0 and d.r > 0]
    assert mine, "UAV 0 resumed (its own decision at version 0) before it heard the removal"
    h.hear(2, 0)
    h.hear(1, 0)
    h.run_until(lambda: 0 in h.departed, 10)
    assert h.protos[0].snapshot().membership.value == "left"
    assert {h.snap(u).version for u in (1, 2)} == {1}
