"""One ns-3 run of §7.4: a swarm on 802.11b ad hoc, flying its waypoints, carrying CBR flows.

The channel is the paper's chain (§7.2): a three-log-distance loss followed by
Friis at 2.4 GHz, constant-speed (light) propagation delay, and the Yans error
model, which for 802.11b's DSSS rates evaluates the DSSS curves of
``ns3::DsssErrorRateModel`` (ns-3 has no error-rate model of that name to
select). Our parameters are in :class:`Channel` and ``docs/interpretations.md``.

Routing is one of ``static`` (host routes from the tables of
:meth:`planner.Topology.routing_tables`; when TPMP-recfg switches Ẽ, the
simulation pauses at the switch and the routes are replaced), ``olsr`` or
``aodv``. The run has a
warm-up of ``warmup_s`` at the initial positions with no traffic, so the
dynamic protocols start converged; then ``duration_s`` of motion and traffic;
then ``drain_s`` for packets in flight. FlowMonitor counts the application's
packets (port :data:`PORT`), and every node's routing table is printed every
``snapshot_s`` so that :mod:`experiments.network.analysis` can trace routes.

ns-3 is imported inside the functions: it takes seconds to a minute, and a
fatal ns-3 error aborts the process, so callers run this in worker processes.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from experiments.network.motion import Flow, Waypoint

__all__ = [
    "DROP_REASONS",
    "PORT",
    "PROTOCOLS",
    "Channel",
    "NetworkRun",
    "RunStats",
    "parse_tables",
    "run_calibration",
    "run_network",
]

PORT = 9
"""UDP port of the CBR traffic; FlowMonitor flows on other ports are routing traffic."""

PROTOCOLS = ("static", "olsr", "aodv")
"""Routing protocols compared in §7.4."""

PACKET_BYTES = 64
"""UDP payload of every packet (§7.4)."""

SUBNET = "10.1.0.0"
"""Node i (in id order) gets ``10.1.0.0 + i + 1``."""

CHANNEL_MODELS = ("log3-friis", "log-distance", "los", "two-ray", "nlos")
"""Loss models: the paper's chain (default) and the four of Figs. 16-17."""


@dataclass(frozen=True, slots=True)
class Channel:
    """Radio and channel parameters, chosen by the Fig. 10b calibration."""

    model: str = "log3-friis"
    """One of :data:`CHANNEL_MODELS`."""
    tx_power_dbm: float = -21.1
    """Transmit power; sets where loss rises (1 % at 80 m with the chain)."""
    data_mode: str = "DsssRate1Mbps"
    """802.11b rate of data and of broadcasts (HELLOs, route requests) alike.

    Were broadcasts slower than data, they would reach farther than data can,
    and OLSR and AODV would route over links that cannot carry it (a gray zone)."""
    frame_retry_limit: int = 7
    """MAC retransmissions per frame (ns-3's default)."""

    def __post_init__(self) -> None:
        if self.model not in CHANNEL_MODELS:
            raise ValueError(f"unknown channel model {self.model!r}; choose from {CHANNEL_MODELS}")

    def matched(self, model: str) -> Channel:
        """This radio on ``model``, at the power giving this channel's mean loss at 80 m.

        So every model of Figs. 16-17 keeps Fig. 10b's margin at r_c + 10 m and
        differs in how fast loss grows beyond it (and in fading, for NLOS).

        Examples
        --------
        >>> Channel().matched("los") == replace(Channel(), model="los")
        True
        >>> round(Channel().matched("log-distance").tx_power_dbm, 1)
        -5.0
        """
        extra = _mean_loss_db(model, MATCH_M) - _mean_loss_db(self.model, MATCH_M)
        return replace(self, model=model, tx_power_dbm=self.tx_power_dbm + extra)


MATCH_M = 80.0
"""Distance where :meth:`Channel.matched` equalizes the models' mean loss."""

_LAMBDA_M = 299792458.0 / 2.4e9
_LOG_REF_DB = 46.6777
"""ns-3's LogDistancePropagationLossModel reference loss at 1 m (its default)."""


def _mean_loss_db(model: str, d: float) -> float:
    """Mean path loss of ``model`` at ``d`` metres, as :func:`_build_channel` configures it."""
    friis = 20.0 * math.log10(4.0 * math.pi * d / _LAMBDA_M)
    if model in ("log3-friis", "los"):
        return friis  # the three-log-distance excess is 0 below 200 m
    if model == "two-ray":
        crossover = 4.0 * math.pi * TWO_RAY_HEIGHT_M**2 / _LAMBDA_M
        if d > crossover:
            return 40.0 * math.log10(d / TWO_RAY_HEIGHT_M)
        return friis
    exponent = 2.5 if model == "log-distance" else 3.0
    return _LOG_REF_DB + 10.0 * exponent * math.log10(d)


TWO_RAY_HEIGHT_M = 1.5
"""Antenna height above each UAV's z (z = 0 for all) in the two-ray model."""


@dataclass(frozen=True, slots=True)
class NetworkRun:
    """Everything one simulation needs, as plain picklable values."""

    protocol: str
    waypoints: Mapping[int, Sequence[Waypoint]]
    flows: Sequence[Flow]
    tables: Sequence[tuple[float, Mapping[int, Mapping[int, int]]]] = ()
    """Static next hops by UAV and destination, each set in force from its motion time on;
    required for ``static``, the first at time 0."""
    duration_s: float = 100.0
    warmup_s: float = 10.0
    drain_s: float = 2.0
    snapshot_s: float = 2.0
    data_rate_kbps: float = 3.5
    channel: Channel = field(default_factory=Channel)
    run: int = 1
    """ns-3 RNG run number (the seed stays 1)."""

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {self.protocol!r}; choose from {PROTOCOLS}")
        if self.protocol == "static" and (not self.tables or self.tables[0][0] != 0.0):
            raise ValueError("static routing needs the tables, the first in force at time 0")


@dataclass(frozen=True, slots=True)
class RunStats:
    """Packet counts of one run and the routing tables seen at each snapshot."""

    tx_packets: int
    rx_packets: int
    delay_sum_s: float
    forwarded: int
    """Sum over received packets of their forwarding count (hops - 1)."""
    dropped: dict[str, int]
    """Packets dropped at the IP layer, by reason; the rest of the loss is on the air or the MAC."""
    snapshots: list[tuple[float, dict[int, dict[int, int]]]]
    """``(motion time, {uav: {destination: next hop}})`` every ``snapshot_s``."""
    wall_s: float


def _ns() -> Any:
    from ns import ns

    return ns


def _output_stream(path: str) -> Any:
    """An ``OutputStreamWrapper`` on ``path`` (the openmode enum does not cross into Python)."""
    import cppyy

    if not hasattr(cppyy.gbl, "tpmp_output_stream"):
        cppyy.cppdef(
            "ns3::Ptr<ns3::OutputStreamWrapper> tpmp_output_stream(const std::string& p)"
            " { return ns3::Create<ns3::OutputStreamWrapper>(p, std::ios::out); }"
        )
    return cppyy.gbl.tpmp_output_stream(path)


def _build_channel(ns: Any, ch: Channel) -> Any:
    chan = ns.YansWifiChannelHelper()
    chan.SetPropagationDelay("ns3::ConstantSpeedPropagationDelayModel")
    dbl = ns.DoubleValue
    if ch.model == "log3-friis":
        # Three-log-distance as the excess over free space: none up to 200 m,
        # then exponents 1 and 2 (total 3 and 4) beyond 200 m and 500 m.
        chan.AddPropagationLoss(
            "ns3::ThreeLogDistancePropagationLossModel",
            "ReferenceLoss", dbl(0.0),
            "Exponent0", dbl(0.0), "Exponent1", dbl(1.0), "Exponent2", dbl(2.0),
        )  # fmt: skip
        chan.AddPropagationLoss("ns3::FriisPropagationLossModel", "Frequency", dbl(2.4e9))
    elif ch.model == "log-distance":
        chan.AddPropagationLoss("ns3::LogDistancePropagationLossModel", "Exponent", dbl(2.5))
    elif ch.model == "los":
        chan.AddPropagationLoss("ns3::FriisPropagationLossModel", "Frequency", dbl(2.4e9))
    elif ch.model == "two-ray":
        chan.AddPropagationLoss(
            "ns3::TwoRayGroundPropagationLossModel",
            "Frequency", dbl(2.4e9), "HeightAboveZ", dbl(TWO_RAY_HEIGHT_M),
        )  # fmt: skip
    else:  # nlos: a cluttered-environment exponent and per-frame log-normal fading (σ = 4 dB)
        chan.AddPropagationLoss("ns3::LogDistancePropagationLossModel", "Exponent", dbl(3.0))
        chan.AddPropagationLoss(
            "ns3::RandomPropagationLossModel",
            "Variable", ns.StringValue("ns3::NormalRandomVariable[Mean=0|Variance=16|Bound=12]"),
        )  # fmt: skip
    return chan.Create()


def _build_nodes(ns: Any, n: int, ch: Channel) -> tuple[Any, Any]:
    """Nodes with 802.11b ad hoc devices on one channel."""
    ns.Config.SetDefault("ns3::WifiMac::FrameRetryLimit", ns.UintegerValue(ch.frame_retry_limit))
    nodes = ns.NodeContainer()
    nodes.Create(n)
    wifi = ns.WifiHelper()
    wifi.SetStandard(ns.WIFI_STANDARD_80211b)
    wifi.SetRemoteStationManager(
        "ns3::ConstantRateWifiManager",
        "DataMode", ns.StringValue(ch.data_mode),
        "NonUnicastMode", ns.StringValue(ch.data_mode),
        "ControlMode", ns.StringValue("DsssRate1Mbps"),
    )  # fmt: skip
    phy = ns.YansWifiPhyHelper()
    phy.SetChannel(_build_channel(ns, ch))
    phy.SetErrorRateModel("ns3::YansErrorRateModel")
    phy.Set("TxPowerStart", ns.DoubleValue(ch.tx_power_dbm))
    phy.Set("TxPowerEnd", ns.DoubleValue(ch.tx_power_dbm))
    # The threshold preamble detector drops every frame below -82 dBm, which
    # turns loss against distance into a step; Fig. 10b is gradual.
    phy.DisablePreambleDetectionModel()
    mac = ns.WifiMacHelper()
    mac.SetType("ns3::AdhocWifiMac")
    devices = wifi.Install(phy, mac, nodes)
    wifi.AssignStreams(devices, 0)
    return nodes, devices


def _place(ns: Any, nodes: Any, tracks: Sequence[Sequence[Waypoint]], offset_s: float) -> None:
    """Waypoint mobility: hold the first point until ``offset_s``, then fly the track."""
    mob = ns.MobilityHelper()
    mob.SetMobilityModel("ns3::WaypointMobilityModel")
    mob.Install(nodes)
    for i, track in enumerate(tracks):
        m = nodes.Get(i).GetObject[ns.WaypointMobilityModel]()
        m.AddWaypoint(ns.Waypoint(ns.Seconds(0.0), ns.Vector(track[0][1], track[0][2], 0.0)))
        for t, x, y in track:
            if t + offset_s > 0.0:
                m.AddWaypoint(ns.Waypoint(ns.Seconds(t + offset_s), ns.Vector(x, y, 0.0)))


def _address(i: int) -> str:
    return f"10.1.{(i + 1) // 256}.{(i + 1) % 256}"


def _index_of(addr: str) -> int | None:
    parts = addr.split(".")
    if len(parts) != 4 or parts[:2] != ["10", "1"]:
        return None
    i = int(parts[2]) * 256 + int(parts[3]) - 1
    return i if 0 <= i < 65534 else None


def _install_internet(ns: Any, nodes: Any, devices: Any, protocol: str) -> Any:
    inet = ns.InternetStackHelper()
    helper: Any
    if protocol == "olsr":
        helper = ns.OlsrHelper()
    elif protocol == "aodv":
        helper = ns.AodvHelper()
    else:
        helper = ns.Ipv4StaticRoutingHelper()
    inet.SetRoutingHelper(helper)
    inet.Install(nodes)
    inet.AssignStreams(nodes, 100)
    if protocol in ("olsr", "aodv"):
        helper.AssignStreams(nodes, 200)
    addr = ns.Ipv4AddressHelper()
    addr.SetBase(ns.Ipv4Address(SUBNET), ns.Ipv4Mask("255.255.0.0"))
    addr.Assign(devices)
    # Pre-filled ARP caches for every protocol alike: a failed ARP exchange
    # would otherwise block a neighbour for seconds and read as routing loss.
    ns.NeighborCacheHelper().PopulateNeighborCache()
    return helper


def _install_static_routes(
    ns: Any, nodes: Any, ids: Sequence[int], tables: Mapping[int, Mapping[int, int]]
) -> None:
    """Host routes per destination, next hop from Ẽ's tables (interface 1 is the WiFi device).

    Host routes already there (an earlier Ẽ's) are removed first.
    """
    index = {u: i for i, u in enumerate(ids)}
    helper = ns.Ipv4StaticRoutingHelper()
    for u in ids:
        ipv4 = nodes.Get(index[u]).GetObject[ns.Ipv4]()
        rt = helper.GetStaticRouting(ipv4)
        for i in reversed(range(rt.GetNRoutes())):
            if rt.GetRoute(i).IsHost():
                rt.RemoveRoute(i)
        for dst, hop in tables[u].items():
            rt.AddHostRouteTo(
                ns.Ipv4Address(_address(index[dst])), ns.Ipv4Address(_address(index[hop])), 1
            )


def _install_traffic(
    ns: Any, nodes: Any, ids: Sequence[int], flows: Sequence[Flow], rate_kbps: float, t0: float
) -> None:
    index = {u: i for i, u in enumerate(ids)}
    any_addr = ns.InetSocketAddress(ns.Ipv4Address.GetAny(), PORT).ConvertTo()
    ns.PacketSinkHelper("ns3::UdpSocketFactory", any_addr).Install(nodes)
    for k, f in enumerate(flows):
        dst = ns.InetSocketAddress(ns.Ipv4Address(_address(index[f.dst])), PORT).ConvertTo()
        onoff = ns.OnOffHelper("ns3::UdpSocketFactory", dst)
        onoff.SetConstantRate(ns.DataRate(f"{rate_kbps}kbps"), PACKET_BYTES)
        apps = onoff.Install(nodes.Get(index[f.src]))
        onoff.AssignStreams(nodes.Get(index[f.src]), 1000 + 4 * k)
        apps.Start(ns.Seconds(t0 + f.start_s))
        apps.Stop(ns.Seconds(t0 + f.stop_s))


_DROP_NAMES = ("no_route", "ttl", "other", "queue", "queue", "other", "route_error")
"""Our names for ``Ipv4FlowProbe::DropReason`` 0-6: queue and queue-disc are both queue."""

DROP_REASONS = ("no_route", "ttl", "queue", "route_error", "other")
"""Reasons an IP-layer drop is counted under in :attr:`RunStats.dropped`."""


def _collect(ns: Any, fm_helper: Any, monitor: Any) -> tuple[int, int, float, int, dict[str, int]]:
    """Sent, received, delay sum, forwardings and IP-layer drops of the application's packets."""
    monitor.CheckForLostPackets()
    classifier = ns.DynamicCast[ns.Ipv4FlowClassifier](fm_helper.GetClassifier())
    tx = rx = fwd = 0
    delay = 0.0
    drops = dict.fromkeys(DROP_REASONS, 0)
    for fid, st in monitor.GetFlowStats():
        if classifier.FindFlow(fid).destinationPort != PORT:
            continue
        tx += int(st.txPackets)
        rx += int(st.rxPackets)
        fwd += int(st.timesForwarded)
        delay += st.delaySum.GetSeconds()
        for reason, n in enumerate(st.packetsDropped):
            name = _DROP_NAMES[reason] if reason < len(_DROP_NAMES) else "other"
            drops[name] += int(n)
    return tx, rx, delay, fwd, drops


_HEADER = re.compile(r"^Node:\s*(\d+).*?Time:\s*\+?([0-9.eE+-]+)s")
_ADDR = re.compile(r"^\d+\.\d+\.\d+\.\d+$")


def parse_tables(
    text: str, ids: Sequence[int], *, offset_s: float = 0.0
) -> list[tuple[float, dict[int, dict[int, int]]]]:
    """Read ns-3's routing-table printout into ``(t - offset_s, {uav: {dst: next hop}})``.

    Every printed row whose first two fields are node addresses is an entry
    (static, OLSR and AODV all print destination then gateway/next hop);
    AODV rows not flagged ``UP`` (invalid or in search) are not routes.
    """
    snaps: dict[float, dict[int, dict[int, int]]] = {}
    table: dict[int, int] | None = None
    for line in text.splitlines():
        m = _HEADER.match(line)
        if m:
            t = round(float(m.group(2)) - offset_s, 6)
            node = int(m.group(1))
            table = snaps.setdefault(t, {}).setdefault(ids[node], {}) if node < len(ids) else None
            continue
        f = line.split()
        if table is None or len(f) < 2 or not (_ADDR.match(f[0]) and _ADDR.match(f[1])):
            continue
        d, h = _index_of(f[0]), _index_of(f[1])
        if d is None or h is None or d >= len(ids) or h >= len(ids):
            continue
        if len(f) >= 4 and f[3] in ("DOWN", "IN_SEARCH", "INVALID"):
            continue
        table[ids[d]] = ids[h]
    return sorted(snaps.items())


def run_network(spec: NetworkRun) -> RunStats:
    """Simulate ``spec`` and return its packet counts and table snapshots."""
    import time

    t_wall = time.perf_counter()
    ns = _ns()
    ns.RngSeedManager.SetSeed(1)
    ns.RngSeedManager.SetRun(spec.run)
    ids = sorted(spec.waypoints)
    nodes, devices = _build_nodes(ns, len(ids), spec.channel)
    _place(ns, nodes, [spec.waypoints[u] for u in ids], spec.warmup_s)
    _install_internet(ns, nodes, devices, spec.protocol)
    if spec.protocol == "static":
        _install_static_routes(ns, nodes, ids, spec.tables[0][1])
    _install_traffic(ns, nodes, ids, spec.flows, spec.data_rate_kbps, spec.warmup_s)
    fm_helper = ns.FlowMonitorHelper()
    monitor = fm_helper.InstallAll()
    fd, dump = tempfile.mkstemp(prefix="tpmp-ns3-", suffix=".txt")
    os.close(fd)
    try:
        stream = _output_stream(dump)
        n_snap = int(spec.duration_s // spec.snapshot_s)
        for k in range(n_snap + 1):
            at = ns.Seconds(spec.warmup_s + k * spec.snapshot_s)
            ns.Ipv4RoutingHelper.PrintRoutingTableAllAt(at, stream, ns.Time.S)
        switches = spec.tables[1:] if spec.protocol == "static" else ()
        for t, tables in switches:
            if t < spec.duration_s:  # run up to the switch, replace the routes, go on
                ns.Simulator.Stop(ns.Seconds(spec.warmup_s + t) - ns.Simulator.Now())
                ns.Simulator.Run()
                _install_static_routes(ns, nodes, ids, tables)
        end = ns.Seconds(spec.warmup_s + spec.duration_s + spec.drain_s)
        ns.Simulator.Stop(end - ns.Simulator.Now())
        ns.Simulator.Run()
        tx, rx, delay, fwd, drops = _collect(ns, fm_helper, monitor)
        ns.Simulator.Destroy()
        del stream
        with open(dump) as fh:
            snaps = parse_tables(fh.read(), ids, offset_s=spec.warmup_s)
    finally:
        os.unlink(dump)
    return RunStats(tx, rx, delay, fwd, drops, snaps, time.perf_counter() - t_wall)


def run_calibration(
    distance_m: float, duration_s: float, channel: Channel, *, run: int = 1
) -> tuple[int, int]:
    """Two fixed nodes ``distance_m`` apart, one CBR flow for ``duration_s``: (sent, received)."""
    ns = _ns()
    ns.RngSeedManager.SetSeed(1)
    ns.RngSeedManager.SetRun(run)
    nodes, devices = _build_nodes(ns, 2, channel)
    tracks = [[(0.0, 0.0, 0.0)], [(0.0, distance_m, 0.0)]]
    _place(ns, nodes, tracks, 0.0)
    _install_internet(ns, nodes, devices, "static")
    _install_traffic(ns, nodes, [0, 1], [Flow(0, 1, 0.0, duration_s)], 3.5, 1.0)
    fm_helper = ns.FlowMonitorHelper()
    monitor = fm_helper.InstallAll()
    ns.Simulator.Stop(ns.Seconds(duration_s + 2.0))
    ns.Simulator.Run()
    tx, rx, *_ = _collect(ns, fm_helper, monitor)
    ns.Simulator.Destroy()
    return tx, rx
