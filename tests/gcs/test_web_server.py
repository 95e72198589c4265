"""The web map's server over real HTTP on loopback, its swarm a real Zenoh peer.

The "swarm" here is one Zenoh session that listens where the ground station
connects: it hears every command (a subscriber on ``**``) and answers every
submission (a queryable on ``**``), so the test needs no key names. Frames
are fed from messages the way the ground station hears them.
"""

from __future__ import annotations

import http.client
import json
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("aiohttp", reason="the web extra (aiohttp) is not installed")
import zenoh

from agent.errors import RemoteProtocolError
from agent.messages import (
    Alarm,
    Command,
    Decision,
    Event,
    State,
    SubmitReply,
    TargetStatus,
    TargetSubmit,
    decode,
    encode,
)
from gcs.local import free_port_base
from gcs.session import GcsError, Session, SwarmInfo
from gcs.web.live import LiveMap
from gcs.web.mapinfo import MapInfo, basemap_tiles
from gcs.web.server import MAX_BODY_BYTES, ServerThread, WebServer

pytestmark = pytest.mark.live

AREA = ((-200.0, -200.0), (200.0, -200.0), (200.0, 200.0), (-200.0, 200.0))


@dataclass
class FakeSwarm:
    """A Zenoh peer that records commands and accepts every target."""

    z: zenoh.Session
    commands: list[Command] = field(default_factory=list)
    submits: list[TargetSubmit] = field(default_factory=list)
    answer: bool = True


@dataclass
class Served:
    url: str
    host: str
    live: LiveMap
    swarm: FakeSwarm
    session: Session

    def request(
        self, method: str, path: str, body: bytes | None = None, **headers: str
    ) -> tuple[int, dict[str, str], bytes]:
        c = http.client.HTTPConnection(self.host, timeout=20)
        hdrs = {"Host": self.host}
        if method == "POST":
            hdrs |= {"Origin": f"http://{self.host}", "Content-Type": "application/json"}
        hdrs |= {k.replace("_", "-"): v for k, v in headers.items()}
        c.request(method, path, body=body, headers=hdrs)
        r = c.getresponse()
        out = r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
        c.close()
        return out

    def post(self, path: str, doc: Any, **headers: str) -> tuple[int, dict[str, Any]]:
        status, _, body = self.request("POST", path, json.dumps(doc).encode(), **headers)
        return status, json.loads(body)


def swarm_info(port: int) -> SwarmInfo:
    return SwarmInfo(
        name="webtest",
        origin=(47.397742, 8.545594, 488.0),
        r_c=70.0,
        r_s=50.0,
        area=AREA,
        edges=((0, 1), (1, 2)),
        uavs=(0, 1, 2),
        endpoints=(f"tcp/127.0.0.1:{port}",),
        addresses={0: "10.42.0.1", 1: "10.42.0.2", 2: "10.42.0.3"},
    )


@pytest.fixture
def served() -> Iterator[Served]:
    port = free_port_base(1, socket.SOCK_STREAM)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    fake = FakeSwarm(zenoh.open(conf))

    def on_sample(s: zenoh.Sample) -> None:
        try:
            m = decode(s.payload.to_bytes())
        except RemoteProtocolError:
            return
        if isinstance(m, Command):
            fake.commands.append(m)

    def on_query(q: zenoh.Query) -> None:
        m = decode(q.payload.to_bytes()) if q.payload is not None else None
        if isinstance(m, TargetSubmit) and fake.answer:
            fake.submits.append(m)
            q.reply(q.key_expr, encode(SubmitReply(accepted=True, target_id=42, seq=1)))

    sub = fake.z.declare_subscriber("**", on_sample)
    qa = fake.z.declare_queryable("**", on_query)
    info = swarm_info(port)
    session = Session(info)
    live = LiveMap(info, 5.0)
    mapinfo = MapInfo(area=AREA, obstacles=((50.0, 60.0, 12.5),), fence=AREA)
    th = ServerThread(live, mapinfo, session, port=0)
    url = th.start_and_wait()
    try:
        yield Served(url, url.split("/")[2], live, fake, session)
    finally:
        th.stop()
        session.close()
        sub.undeclare()
        qa.undeclare()
        fake.z.close()


def feed_flight(live: LiveMap, t: float, dx: float = 0.0) -> None:
    """Three UAVs in a line, the 1–2 edge in the amber band, and some traffic."""
    for u, x in ((0, 0.0), (1, 60.0), (2, 127.0)):
        live.feed(t, State(uav=u, t=t, phase="ready", mode="OFFBOARD", armed=True,
                           battery=0.9, x=x + dx, y=10.0, vx=2.0, vy=2.0))  # fmt: skip


def test_the_page_and_its_assets_are_served_with_a_strict_policy(served: Served) -> None:
    status, hdrs, body = served.request("GET", "/")
    assert status == 200 and b"/static/app.js" in body
    csp = hdrs["content-security-policy"]
    assert "default-src 'self'" in csp and "frame-ancestors 'none'" in csp
    assert "access-control-allow-origin" not in hdrs
    for name, kind in (("app.js", "javascript"), ("app.css", "css")):
        status, hdrs, body = served.request("GET", f"/static/{name}")
        assert status == 200 and kind in hdrs["content-type"] and len(body) > 1000
    assert served.request("GET", "/static/../server.py")[0] == 404
    assert served.request("GET", "/static/index.html.bak")[0] == 404
    status, _, body = served.request("GET", "/api/config")
    cfg = json.loads(body)
    assert cfg["swarm"] == "webtest" and cfg["uavs"] == [0, 1, 2]
    assert cfg["obstacles"] == [{"x": 50.0, "y": 60.0, "r": 12.5}] and len(cfg["fence"]) == 4
    assert cfg["tiles"] == [] and cfg["commands"] == ["hold", "resume", "land", "rtl"]


def test_the_snapshot_shows_uavs_edges_targets_and_the_log(served: Served) -> None:
    t = time.time()
    feed_flight(served.live, t)
    live = served.live
    live.feed(t, TargetStatus(target_id=5, status="accepted", t=t, x=30, y=40))
    live.feed(t, TargetStatus(target_id=5, status="covered", t=t, x=30, y=40, by=1,
                              reason="in range"))  # fmt: skip
    live.feed(t, TargetStatus(target_id=None, status="refused", t=t, x=900, y=0,
                              reason="outside the operating area"))  # fmt: skip
    live.feed(t, Alarm(t=t, uav=2, kind="edge", peer=1, length=69.5))
    live.feed(t, Event(t=t, code="hold", text="the swarm holds", uav=2, level="warning"))
    status, hdrs, body = served.request("GET", "/api/snapshot")
    assert status == 200 and hdrs["cache-control"] == "no-store"
    f = json.loads(body)
    assert [(u["id"], u["x"], u["heading_deg"]) for u in f["uavs"]] == [
        (0, 0.0, 45.0), (1, 60.0, 45.0), (2, 127.0, 45.0),
    ]  # fmt: skip
    assert [(e["a"], e["b"], e["band"]) for e in f["edges"]] == [(0, 1, "ok"), (1, 2, "amber")]
    assert f["targets"][0]["status"] == "covered" and f["targets"][0]["by"] == 1
    assert f["refused"][0]["reason"] == "outside the operating area"
    texts = [e["text"] for e in f["log"]]
    assert "target 5 covered by UAV 1: in range" in texts
    assert "a submission refused: outside the operating area" in texts
    assert "alarm edge from UAV 2 (peer 1, 69.5 m)" in texts
    assert "UAV 2: hold: the swarm holds" in texts
    # after a topology change the edges in force are the new ones
    change = Decision(r=3, outcome="topology", target_id=-1, version=1, members=[0, 1, 2],
                      edges=[(0, 1), (0, 2)], t_switch=t - 1, change="reconfiguration")  # fmt: skip
    live.feed(t, change)
    feed_flight(live, t + 0.1)
    f = json.loads(served.request("GET", "/api/snapshot")[2])
    assert [(e["a"], e["b"], e["band"]) for e in f["edges"]] == [(0, 1, "ok"), (0, 2, "red")]
    assert any(e["text"].startswith("topology v1: reconfiguration") for e in f["log"])


def read_events(served: Served, seconds: float, during: Any = None) -> list[dict[str, Any]]:
    """The frames of one event stream over ``seconds`` (``during`` runs meanwhile)."""
    c = socket.create_connection(served.host.split(":"), timeout=10)
    c.sendall(f"GET /api/stream HTTP/1.1\r\nHost: {served.host}\r\n\r\n".encode())
    frames: list[dict[str, Any]] = []
    buf = b""
    end = time.time() + seconds
    worker = threading.Thread(target=during) if during is not None else None
    if worker is not None:
        worker.start()
    while time.time() < end:
        buf += c.recv(65536)
        while b"\n\n" in buf:
            chunk, buf = buf.split(b"\n\n", 1)
            for line in chunk.split(b"\n"):
                if line.startswith(b"data: "):
                    frames.append(json.loads(line[6:]))
    c.close()
    if worker is not None:
        worker.join()
    assert frames, "no frame arrived"
    return frames


def test_the_stream_sends_frames_at_ten_a_second_that_follow_the_swarm(served: Served) -> None:
    t0 = time.time()

    def fly() -> None:
        for i in range(20):
            feed_flight(served.live, t0 + i * 0.1, dx=float(i))
            time.sleep(0.1)

    frames = read_events(served, 2.5, during=fly)
    rate = len(frames) / 2.5
    print(f"stream: {len(frames)} frames in 2.5 s ({rate:.1f}/s)")
    assert rate >= 5.0, f"{rate:.1f} frames/s"
    xs = [f["uavs"][0].get("x") for f in frames if f["uavs"][0]["heard_s_ago"] is not None]
    assert len(set(xs)) >= 5 and xs == sorted(xs), "UAV 0 moves east in the frames"
    # a new stream gets the log from the start; later frames only what is new
    served.live.note("info", "first")
    frames = read_events(served, 0.5)
    logs = [e["text"] for f in frames for e in f["log"]]
    assert logs.count("first") == 1


def test_commands_and_targets_reach_the_swarm(served: Served) -> None:
    status, answer = served.post("/api/command", {"cmd": "hold", "uav": None})
    assert status == 200 and answer == {"sent": "hold", "uav": None}
    status, _ = served.post("/api/command", {"cmd": "rtl", "uav": 2})
    assert status == 200
    deadline = time.time() + 10
    while time.time() < deadline and len(served.swarm.commands) < 6:
        time.sleep(0.05)
    sent = [(c.cmd, c.uav) for c in served.swarm.commands]  # stamped: t and nonce differ
    assert ("hold", None) in sent
    assert ("rtl", 2) in sent
    status, answer = served.post("/api/target", {"x": 12.5, "y": -40})
    assert status == 200 and answer == {"accepted": True, "target_id": 42, "reason": ""}
    assert served.swarm.submits[-1] == TargetSubmit(x=12.5, y=-40.0, source="web")
    texts = [e["text"] for e in served.live.frame()["log"]]
    assert "operator: hold sent to the swarm" in texts
    assert "operator: rtl sent to UAV 2" in texts
    assert "operator: target 42 at (12.5, -40.0) accepted" in texts


BAD_BODIES = [
    ("/api/command", {"cmd": "leave", "uav": 1}, "cmd: expected one of"),
    ("/api/command", {"cmd": "arm"}, "cmd: expected one of"),
    ("/api/command", {"cmd": "hold", "uav": 9}, "uav: expected null"),
    ("/api/command", {"cmd": "hold", "uav": True}, "uav: expected null"),
    ("/api/command", {"cmd": "hold", "uav": "1"}, "uav: expected null"),
    ("/api/command", ["hold"], "expected a JSON object"),
    ("/api/target", {"x": "1", "y": 2}, "x: expected a number"),
    ("/api/target", {"x": 1}, "y: expected a number"),
    ("/api/target", {"x": True, "y": 2}, "x: expected a number"),
    ("/api/target", {"x": 1e308 * 10, "y": 2}, "x: expected a finite number"),
    ("/api/target", {"x": 5000, "y": 0}, "outside the operating area"),
]


@pytest.mark.parametrize(("path", "doc", "why"), BAD_BODIES)
def test_bad_bodies_are_refused_with_the_reason(
    served: Served, path: str, doc: Any, why: str
) -> None:
    status, answer = served.post(path, doc)
    assert status == 400 and why in answer["error"]
    assert any(why in e["text"] for e in served.live.frame()["log"])
    assert not served.swarm.commands and not served.swarm.submits


def test_requests_from_elsewhere_are_refused(served: Served) -> None:
    cmd = json.dumps({"cmd": "land"}).encode()
    # DNS rebinding: a name that resolves here but is not ours
    assert served.request("GET", "/api/snapshot", Host="evil.example:" + served.host[10:])[0] == 421
    assert served.request("GET", "/", Host="127.0.0.1:1")[0] == 421
    # another site's page posting to us
    assert served.request("POST", "/api/command", cmd, Origin="http://evil.example")[0] == 403
    assert served.request("POST", "/api/command", cmd, Origin="null")[0] == 403
    # a plain form post (no preflight) is not JSON
    form = served.request("POST", "/api/command", b"cmd=land", Content_Type="text/plain")
    assert form[0] == 415
    assert served.request("PUT", "/api/command", cmd)[0] == 405
    assert served.request("GET", "/api/command")[0] == 405
    big = json.dumps({"cmd": "hold", "pad": "x" * MAX_BODY_BYTES}).encode()
    assert served.request("POST", "/api/command", big)[0] == 413
    assert served.request("POST", "/api/target", b"{not json")[0] == 400
    time.sleep(0.8)
    assert not served.swarm.commands and not served.swarm.submits
    assert sum("refused" in e["text"] for e in served.live.frame()["log"]) >= 7


def test_map_layers_from_the_config(tmp_path: Path) -> None:
    base = Path("config/demo.toml").read_text()
    swarm = base.replace(
        "edges = [",
        "obstacles = [{ x = 10.0, y = 20.0, r = 5.0 }, [30, 40, 2]]\n"
        "fence = [[-400, -400], [400, -400], [400, 400], [-400, 400]]\nedges = [",
    )
    (tmp_path / "swarm.toml").write_text(swarm)
    m = MapInfo.load(tmp_path / "swarm.toml")
    assert m.obstacles == ((10.0, 20.0, 5.0), (30.0, 40.0, 2.0)) and len(m.fence) == 4
    assert m.margin_m == 5.0 and m.tile_url == ""
    (tmp_path / "map.toml").write_text(
        '[map]\ntile_url = "https://tiles.example/{z}/{x}/{y}.png"\n'
        "fence = [[-450, -450], [450, -450], [450, 450]]\n"
    )
    m = MapInfo.load("config/demo.toml", tmp_path / "map.toml")
    assert m.tile_url.startswith("https://tiles.example/") and len(m.fence) == 3
    assert m.obstacles == ()
    tiles = basemap_tiles(m.tile_url, (47.397742, 8.545594, 488.0), m.area)
    assert 4 <= len(tiles) <= 64
    xs = [t["x0"] for t in tiles] + [t["x1"] for t in tiles]
    assert min(xs) <= -500 and max(xs) >= 500  # the tiles cover the area
    for bad, why in (
        ("obstacles = [[1, 2]]", "swarm.obstacles"),
        ("obstacles = [[1, 2, -3]]", "radii positive"),
        ("fence = [[0, 0]]", "swarm.fence"),
        ("margin_m = -1.0", "swarm.margin_m"),
    ):
        text = base.replace("margin_m = 5.0", "") if "margin_m" in bad else base
        (tmp_path / "bad.toml").write_text(text.replace("edges = [", f"{bad}\nedges = [", 1))
        with pytest.raises(GcsError, match=why):
            MapInfo.load(tmp_path / "bad.toml")
    for bad, why in (
        ('[map]\ntile_url = "javascript:alert(1)"\n', r"map\.tile_url"),
        ("[map]\nobstacles = [[1, 2, 3]]\n", r"unknown key\(s\) map\.obstacles"),
        ("tile_url = 'https://t/{z}/{x}/{y}'\n", r"expected a \[map\] table"),
        ("[map]\nfence = 3\n", r"map\.fence"),
    ):
        (tmp_path / "bad.toml").write_text(bad)
        with pytest.raises(GcsError, match=why):
            MapInfo.load("config/demo.toml", tmp_path / "bad.toml")


def test_a_basemap_is_placed_and_only_its_host_may_serve_images() -> None:
    info = swarm_info(1)
    mapinfo = MapInfo(area=AREA, tile_url="https://tiles.example.org/{z}/{x}/{y}.png")
    server = WebServer(LiveMap(info, 5.0), mapinfo, backend=None)  # type: ignore[arg-type]
    tiles = server.config["tiles"]
    assert tiles and all(t["url"].startswith("https://tiles.example.org/") for t in tiles)
    assert "{z}" not in tiles[0]["url"]
    csp = server._csp()
    assert "img-src 'self' data: https://tiles.example.org;" in csp
    assert "connect-src 'self'" in csp and "script-src 'self'" in csp


def test_a_message_that_cannot_be_shown_is_logged_not_raised(
    caplog: pytest.LogCaptureFixture,
) -> None:
    live = LiveMap(swarm_info(1), 5.0)

    class Broken:
        def add(self, t: float, msg: object) -> None:
            raise KeyError("a combination the view did not expect")

    good = live.view
    live.view = Broken()  # type: ignore[assignment]
    live.feed(time.time(), State(uav=0, t=time.time(), phase="ready"))
    live.view = good
    assert "a State message could not be shown" in [e["text"] for e in live.frame()["log"]]
    assert "web: cannot show State" in caplog.text


def test_a_port_in_use_is_a_clear_error(served: Served) -> None:
    port = int(served.host.split(":")[1])
    live = LiveMap(swarm_info(1), 5.0)
    th = ServerThread(live, MapInfo(area=AREA), backend=None, port=port)  # type: ignore[arg-type]
    with pytest.raises(GcsError, match=f"cannot serve on 127.0.0.1:{port}"):
        th.start_and_wait()


def test_a_silent_coordinator_or_a_closed_session_is_reported_not_fatal(served: Served) -> None:
    served.swarm.answer = False
    status, answer = served.post("/api/target", {"x": 1.0, "y": 2.0})
    assert status == 504 and "no coordinator answered" in answer["error"]
    served.session.close()
    status, answer = served.post("/api/command", {"cmd": "hold"})
    assert status == 502 and "could not send" in answer["error"]
    texts = [e["text"] for e in served.live.frame()["log"]]
    assert any("no coordinator answered" in t for t in texts)
    assert any(t.startswith("operator: hold could not be sent") for t in texts)
    assert served.request("GET", "/api/snapshot")[0] == 200  # still serving


@pytest.mark.parametrize(
    ("bind", "host", "ok"),
    [
        ("127.0.0.1", "127.0.0.1:8080", True),
        ("127.0.0.1", "localhost:8080", True),
        ("127.0.0.1", "[::1]:8080", True),
        ("127.0.0.1", "127.0.0.1:8081", False),
        ("127.0.0.1", "127.0.0.1", False),
        ("127.0.0.1", "attacker.example:8080", False),
        ("127.0.0.1", "", False),
        ("0.0.0.0", "192.168.1.20:8080", True),
        ("0.0.0.0", "gcs.local:8080", False),
        ("gcs.local", "gcs.local:8080", True),
        ("gcs.local", "GCS.LOCAL:8080", True),
    ],
)
def test_the_host_header_must_name_this_server(bind: str, host: str, ok: bool) -> None:
    server = WebServer(LiveMap(swarm_info(1), 5.0), MapInfo(area=AREA), None, host=bind)  # type: ignore[arg-type]
    assert server._host_ok(host) is ok
