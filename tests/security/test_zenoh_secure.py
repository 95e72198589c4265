"""Live Zenoh sessions with mutual TLS and access control: real ZenohBus objects on loopback.

Every refusal is asserted on the receivers' side: the forged message never
reaches any agent's inbox. Where the attacker can connect (it holds a
certificate of the swarm), a legitimate message put after the forged ones on
the same session is the condition we wait for, so the check needs no sleep:
Zenoh delivers one session's puts in order.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from agent.config import SwarmConfig
from agent.errors import LinkError
from agent.messages import (
    Command,
    Decision,
    HelpRequest,
    Reconfigure,
    State,
    SubmitReply,
    TargetSubmit,
    encode,
)
from agent.replay import RateLimit
from agent.zenoh_bus import ZenohBus
from gcs.session import GcsError, Session, SwarmInfo

from .helpers import Inbox, make_keys, raw_session, secure_config

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]

SWARM = "sec"


class Live:
    """Three agents' buses and a ground station on one secured swarm."""

    def __init__(self, cfg: SwarmConfig, swarm_file: Path) -> None:
        self.cfg = cfg
        self.buses: dict[int, ZenohBus] = {}
        self.inboxes: dict[int, Inbox] = {}
        for u in (0, 1, 2):
            q: queue.Queue[tuple[Any, ...]] = queue.Queue()
            self.buses[u] = ZenohBus(cfg, u, q)
            self.inboxes[u] = Inbox(q, self.buses[u])
        self.info = SwarmInfo.load(swarm_file)
        self.gcs = Session(self.info, identity="ops")
        for u, box in self.inboxes.items():
            others = {0, 1, 2} - {u}
            box.wait(
                lambda items, o=others: o <= {i[1] for i in items if i[0] == "alive"},
                15,
                f"UAV {u} hears the others alive",
            )
        self.gcs.wait_for_swarm()

    def endpoints(self) -> list[str]:
        return [u.zenoh_listen for u in self.cfg.uavs]

    def close(self) -> None:
        self.gcs.close()
        for b in self.buses.values():
            b.close()


def _swarm_file(tmp: Path, cfg: SwarmConfig, keys: Path) -> Path:
    """The TOML of ``cfg`` as the ground station reads it."""
    lines = [
        "[swarm]",
        f'name = "{cfg.name}"',
        f"origin = {{ lat = {cfg.origin.lat}, lon = {cfg.origin.lon} }}",
        f"r_c = {cfg.r_c}",
        f"r_s = {cfg.r_s}",
        f"area = {[list(p) for p in cfg.area]}",
        f"edges = {[list(e) for e in cfg.edges]}",
        "[zenoh]",
        f'keys = "{keys}"',
    ]
    for u in cfg.uavs:
        lines += ["[[uav]]", f"id = {u.id}", f'zenoh_listen = "{u.zenoh_listen}"']
    path = tmp / "swarm.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def live(tmp_path: Path) -> Iterator[Live]:
    keys = make_keys(tmp_path / "keys", SWARM, [0, 1, 2])
    cfg = secure_config(keys, SWARM)
    sw = Live(cfg, _swarm_file(tmp_path, cfg, keys))
    try:
        yield sw
    finally:
        sw.close()


def _no_message_for(
    live: Live, seconds: float, *, but: list[Any] | None = None, only: tuple[int, ...] = (0, 1, 2)
) -> None:
    """Listen ``seconds`` more; no agent in ``only`` received anything but ``but``."""
    deadline = time.time() + seconds
    while time.time() < deadline:
        for box in live.inboxes.values():
            box.pump(0.02)
    for u in only:
        msgs = live.inboxes[u].msgs()
        assert msgs == (but or []), f"UAV {u} received {msgs}"


def test_a_ground_station_commands_every_agent(live: Live) -> None:
    sent = live.gcs.command(Command(cmd="hold"))
    assert sent.nonce and sent.t > 0
    # The caller's repeats (one put can be lost) go out with the first stamp: taken once.
    assert live.gcs.command(Command(cmd="hold")) == sent
    assert live.gcs.command(Command(cmd="hold")) == sent
    marker = live.gcs.command(Command(cmd="resume"))
    for u, box in live.inboxes.items():
        box.wait(lambda items: len([i for i in items if i[0] == "msg"]) >= 2, 10, f"UAV {u}")
        box.pump(0.2)
        assert box.msgs() == [(sent, "gcs/ops"), (marker, "gcs/ops")]


def test_a_submission_reaches_the_coordinator_with_its_ground_station(live: Live) -> None:
    live.buses[0].serve_submissions(True)
    answers: list[SubmitReply] = []

    def answer() -> None:  # the agent's loop, in short
        box = live.inboxes[0]
        box.wait(lambda items: any(i[0] == "submit" for i in items), 10, "the submission")
        item = next(i for i in box.items if i[0] == "submit")
        assert item[3] == "gcs/ops"
        item[2](SubmitReply(accepted=True, target_id=7, seq=1))

    t = threading.Thread(target=answer)
    t.start()
    answers.append(live.gcs.submit(TargetSubmit(x=1.0, y=2.0), timeout_s=10))
    t.join()
    assert answers[0].accepted and answers[0].target_id == 7
    # A flood: past the limit, the bus answers by itself and reports the flood once.
    live.buses[0]._submits = limit = RateLimit(1, 60.0)
    assert limit.allow("gcs/ops")  # the one the window allows, spent
    refused = [live.gcs.submit(TargetSubmit(x=1.0, y=2.0), timeout_s=10) for _ in range(3)]
    assert all(not r.accepted and "over 1 submissions in 60 s" in r.reason for r in refused)
    live.inboxes[0].pump(0.2)
    assert len([b for b in live.inboxes[0].bad() if "submission refused" in b]) == 1


def test_a_replayed_or_stale_command_is_refused(live: Live) -> None:
    sent = live.gcs.command(Command(cmd="hold"))
    for box in live.inboxes.values():
        box.wait(lambda items: len([i for i in items if i[0] == "msg"]) == 1, 10, "the hold")
    # The same bytes again (a recording replayed), then an old command with a new nonce.
    live.gcs.z.put(live.gcs.keys.command("ops"), encode(sent))
    old = Command(cmd="resume", t=time.time() - 120, nonce="feedbeef")
    live.gcs.z.put(live.gcs.keys.command("ops"), encode(old))
    unstamped = Reconfigure(edges=[(0, 1), (0, 2)])
    live.gcs.z.put(live.gcs.keys.reconfigure("ops"), encode(unstamped))
    fresh = live.gcs.command(Command(cmd="resume"))
    for u, box in live.inboxes.items():
        box.wait(lambda items: len([i for i in items if i[0] == "msg"]) == 2, 10, "the resume")
        box.wait(lambda items: len([i for i in items if i[0] == "bad"]) >= 2, 10, "refusals")
        assert [m for m, _ in box.msgs()] == [sent, fresh], f"UAV {u}"
        bad = box.bad()
        assert any("stamped too long ago" in b for b in bad), bad
        assert any("no timestamp" in b for b in bad), bad


def test_a_uav_certificate_cannot_speak_for_another_uav_or_command(
    live: Live, tmp_path: Path
) -> None:
    keys = Path(live.cfg.zenoh.keys or "")
    # UAV 1's certificate, in a session without our access rules (a compromised airframe).
    evil = raw_session(
        live.endpoints(), ca=keys / "ca.pem", cert=keys / "uav-1.pem", key=keys / "uav-1.key"
    )
    live.buses[0].serve_submissions(True)
    try:
        now = time.time()
        forged = [
            (live.gcs.keys.state(0), State(uav=0, t=now, phase="hold", x=2000.0)),
            (live.gcs.keys.plan(0), Decision(r=99, outcome="committed", target_id=1)),
            (live.gcs.keys.command("ops"), Command(cmd="land", t=now, nonce="n1")),
            (
                live.gcs.keys.inbox(2, 0),
                HelpRequest(r=1, req=1, src=0, dst=2, aim_x=0, aim_y=0, src_x=0, src_y=0),
            ),
        ]
        for key, msg in forged:
            evil.put(key, encode(msg))
        # Under its own key but naming UAV 0: Zenoh lets it through, the bus refuses it.
        evil.put(live.gcs.keys.state(1), encode(State(uav=0, t=now, phase="ready")))
        evil.put(live.gcs.keys.plan(1), encode(Command(cmd="hold", t=now, nonce="n2")))
        replies = list(evil.get(live.gcs.keys.submit("ops"), payload=b"{}", timeout=1.0))
        assert all(r.ok is None for r in replies)
        marker = Decision(r=5, outcome="aborted", target_id=1, reason="marker")
        evil.put(live.gcs.keys.plan(1), encode(marker))
        for u in (0, 2):
            box = live.inboxes[u]
            box.wait(lambda items: any(i[0] == "msg" for i in items), 10, f"the marker at {u}")
            box.wait(lambda items: len([i for i in items if i[0] == "bad"]) >= 2, 10, "refusals")
        _no_message_for(live, 0.5, but=[(marker, 1)], only=(0, 2))
        for u in (0, 2):
            bad = live.inboxes[u].bad()
            assert any("names UAV 0 but came from UAV 1" in b for b in bad), bad
            assert any("does not belong on .../plan" in b for b in bad), bad
        # UAV 1's own agent hears its key used by another session: the thief is found out.
        live.inboxes[1].wait(
            lambda items: any("UAV 1's own key" in i[1] for i in items if i[0] == "bad"),
            10,
            "UAV 1 refusing its own key from another session",
        )
        assert not live.inboxes[1].msgs(), live.inboxes[1].msgs()
        assert live.buses[2].take_states() == [], "a forged state was taken"
        assert not [i for i in live.inboxes[0].items if i[0] == "submit"], "a UAV submitted"
    finally:
        evil.close()


def test_a_stranger_without_a_certificate_cannot_connect(live: Live) -> None:
    keys = Path(live.cfg.zenoh.keys or "")
    tcp = [e.replace("tls/", "tcp/") for e in live.endpoints()]
    strangers = [
        raw_session(tcp),  # plain TCP to TLS ports
        raw_session(live.endpoints(), ca=keys / "ca.pem"),  # TLS, trusts the CA, no certificate
    ]
    try:
        for s in strangers:
            for key in (live.gcs.keys.command("ops"), live.gcs.keys.plan(0)):
                s.put(key, encode(Command(cmd="land", t=time.time(), nonce=key[-6:])))
        _no_message_for(live, 2.0)
        assert all(not list(s.info.peers_zid()) for s in strangers)
    finally:
        for s in strangers:
            s.close()


def test_a_certificate_of_another_swarm_ca_is_refused(live: Live, tmp_path: Path) -> None:
    # Same swarm name, same common names, another CA: the name is not the identity.
    other = make_keys(tmp_path / "other", SWARM, [0, 1, 2])
    keys = Path(live.cfg.zenoh.keys or "")
    impostors = [
        raw_session(
            live.endpoints(),
            ca=other / "ca.pem",
            cert=other / "gcs-ops.pem",
            key=other / "gcs-ops.key",
        ),
        raw_session(
            live.endpoints(),
            ca=keys / "ca.pem",
            cert=other / "gcs-ops.pem",
            key=other / "gcs-ops.key",
        ),
    ]
    try:
        for s in impostors:
            s.put(
                live.gcs.keys.command("ops"),
                encode(Command(cmd="land", t=time.time(), nonce="x" + str(id(s)))),
            )
        _no_message_for(live, 2.0)
        assert all(not list(s.info.peers_zid()) for s in impostors)
        # And our ground station's session, pointed at the other CA's keys, cannot start talking.
        text = (tmp_path / "swarm.toml").read_text().replace(str(keys), str(other))
        (tmp_path / "other.toml").write_text(text)
        with (
            Session(
                SwarmInfo.load(tmp_path / "other.toml"), identity="ops", connect_timeout_s=2.0
            ) as s,
            pytest.raises(GcsError, match="no agent"),
        ):
            s.wait_for_swarm()
    finally:
        for s in impostors:
            s.close()


def test_missing_keys_are_a_clear_error(tmp_path: Path) -> None:
    keys = make_keys(tmp_path / "keys", SWARM, [0, 1])  # no keys for UAV 2
    cfg = secure_config(keys, SWARM)
    with pytest.raises(LinkError, match=r"uav-2\.pem: no cert for uav-2"):
        ZenohBus(cfg, 2, queue.Queue())
