"""The fleet runner: N vehicles, one thread, one selector.

One thread waits on every vehicle socket (and the control socket) with a
selector. A datagram is decoded and answered as soon as it arrives, so
COMMAND_ACKs leave within a millisecond or so; every ``1/physics_hz`` wall
seconds the thread advances all vehicles to the current simulated time
``(clock() - t0) · speedup`` in physics steps of ``1/physics_hz`` simulated
seconds and sends whatever telemetry is due. Idle vehicles cost one cheap
step per tick, which is what lets 100 vehicles share a core.

API calls from other threads (tests, the control endpoint) take the same
lock as the runner, so they see and change a consistent state.

Each vehicle keeps its own boot time: a reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
or :meth:`Fleet.reboot`) silences it for ``reboot_s``, then boots a fresh core
and protocol where it stands, so boot time restarts and stream requests are
forgotten; parameters, mission, fence and signing key survive (they are in the
firmware's storage). Every message a vehicle receives is logged in its
:class:`~sitl_mock.record.ReceivedRecord`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import selectors
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

import numpy as np

from sitl_mock.autopilots import AUTOPILOTS, with_stream_param_names
from sitl_mock.config import FleetConfig
from sitl_mock.control import ControlServer
from sitl_mock.endpoint import Endpoint
from sitl_mock.geo import GeoPoint, geo_from_ned
from sitl_mock.params import ParamTable
from sitl_mock.protocol import OBSERVER, VehicleProtocol
from sitl_mock.record import Received, ReceivedRecord, describe
from sitl_mock.states import Fault
from sitl_mock.telemetry import default_rates_hz
from sitl_mock.values import RebootRequest, SigningKeyRequest, Snapshot
from sitl_mock.vehicle import Vehicle

__all__ = ["Fleet"]

log = logging.getLogger("sitl_mock")

LATE_TICK_S = 0.1
"""A runner tick this far past due is late (logged, :attr:`Fleet.late_ticks`)."""


class _Slot:
    """One vehicle with its protocol, endpoint, record and boot time."""

    __slots__ = (
        "boot_s", "endpoint", "index", "protocol", "record", "rng", "silent_until", "vehicle"
    )

    def __init__(
        self,
        index: int,
        vehicle: Vehicle,
        protocol: VehicleProtocol,
        endpoint: Endpoint,
        rng: np.random.Generator,
    ) -> None:
        self.index = index
        self.vehicle = vehicle
        self.protocol = protocol
        self.endpoint = endpoint
        self.record = ReceivedRecord()
        self.rng = rng
        self.boot_s = 0.0
        """Fleet sim time at which this vehicle (last) booted; later while rebooting."""
        self.silent_until = 0.0
        """No MAVLink in or out before this fleet sim time (an in-flight reboot)."""


class Fleet:
    """Serve ``config.count`` mock vehicles from a background thread.

    Use as a context manager::

        with Fleet(FleetConfig(count=3, ekf_delay_s=0)) as fleet:
            fleet.state(0).armed
    """

    def __init__(self, config: FleetConfig, *, clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._clock = clock
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self.late_ticks = 0
        """Runner ticks more than :data:`LATE_TICK_S` past due (the process was starved)."""
        self.worst_late_s = 0.0
        """The worst lateness of a runner tick so far, s."""
        self._thread: threading.Thread | None = None
        self._selector = selectors.DefaultSelector()
        self._t0 = 0.0
        self._slots: list[_Slot] = []
        self._ap = AUTOPILOTS[config.flavour]()
        self._clock_offsets = [config.clock_offset_s] * config.count
        overrides = dict(config.params)
        self._rates = default_rates_hz(config.telemetry_hz)
        env = config.environment
        try:
            for i, (north, east) in enumerate(config.start_positions()):
                lat, lon, alt = geo_from_ned(config.home, north, east, 0.0)
                rng = np.random.default_rng(env.seed + i)
                specs = with_stream_param_names(self._ap.param_specs, config.stream_param_names)
                table = ParamTable(specs, overrides)
                sysid_name = table.name_of("sysid")
                if sysid_name is not None:
                    table.set(sysid_name, i + 1)  # as if configured: vehicle i is system i + 1
                vehicle = self._vehicle(GeoPoint(lat, lon, alt), table, rng)
                observer = None
                if config.observer_base_port is not None:
                    observer = (config.host, config.observer_base_port + i)
                tcp = None if config.tcp_base_port is None else config.tcp_base_port + 10 * i
                endpoint = Endpoint(
                    i + 1,
                    (config.host, config.base_port + i),
                    observer,
                    config.signing_of(i),
                    tcp_port=tcp,
                    pty=config.serves_pty,
                )
                slot = _Slot(i, vehicle, self._protocol(vehicle, i, i + 1, endpoint), endpoint, rng)
                if config.tcp_base_port is not None and config.tcp_wait:
                    slot.boot_s = math.inf  # SITL: boots when its first TCP client connects
                self._slots.append(slot)
            self._link_ptys()
        except BaseException:
            for slot in self._slots:
                slot.endpoint.close()
            raise
        self.control: ControlServer | None = None
        if config.control_port is not None:
            try:
                self.control = ControlServer(self, config.host, config.control_port)
            except OSError:
                for slot in self._slots:
                    slot.endpoint.close()
                raise

    def _vehicle(self, home: GeoPoint, params: ParamTable, rng: np.random.Generator) -> Vehicle:
        cfg = self.config
        revert = self._ap.startup_mode_revert and not cfg.lenient
        return Vehicle(
            self._ap,
            home,
            params,
            ekf_delay_s=cfg.ekf_delay_s,
            environment=cfg.environment,
            rng=rng,
            mode_revert_s=cfg.mode_revert_s if revert else None,
        )

    def _protocol(
        self,
        vehicle: Vehicle,
        index: int,
        sysid: int,
        endpoint: Endpoint,
        boot_offset_s: float = 0.0,
    ) -> VehicleProtocol:
        offsets = self._clock_offsets
        return VehicleProtocol(
            vehicle,
            sysid,
            self._rates,
            strict=not self.config.lenient,
            links=endpoint.links,
            observer=endpoint.observer is not None,
            unix_time=lambda: time.time() + offsets[index],
            mav_type=self.config.mav_type,
            boot_offset_s=boot_offset_s,
        )

    def _link_ptys(self) -> None:
        """Symlink ``<pty_dir>/vehicle<i>`` to each pty, so clients can be configured ahead."""
        if self.config.pty_dir is None:
            return
        folder = Path(self.config.pty_dir)
        folder.mkdir(parents=True, exist_ok=True)
        for slot in self._slots:
            link = folder / f"vehicle{slot.index}"
            with contextlib.suppress(FileNotFoundError):
                link.unlink()
            assert slot.endpoint.pty_path is not None
            os.symlink(slot.endpoint.pty_path, link)

    # ------------------------------------------------------------- lifecycle

    def __enter__(self) -> Fleet:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def start(self) -> None:
        """Boot the vehicles (sim time 0 is now) and start the runner thread."""
        for slot in self._slots:
            slot.endpoint.attach(self._selector, slot)
        if self.control is not None:
            self._selector.register(self.control.sock, selectors.EVENT_READ, self.control)
        self._t0 = self._clock()
        self._thread = threading.Thread(target=self._run, name="sitl_mock-fleet", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the runner and close every socket (and remove the pty symlinks)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for slot in self._slots:
            slot.endpoint.close()
            if self.config.pty_dir is not None:
                with contextlib.suppress(OSError):
                    (Path(self.config.pty_dir) / f"vehicle{slot.index}").unlink()
        if self.control is not None:
            self.control.close()
        self._selector.close()

    def wait(self) -> None:
        """Block until :meth:`stop` is called from elsewhere (or the thread dies)."""
        while self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout=0.5)

    # ------------------------------------------------------------------ API

    @property
    def count(self) -> int:
        """Number of vehicles."""
        return len(self._slots)

    def sim_time(self) -> float:
        """Simulated seconds since boot."""
        return (self._clock() - self._t0) * self.config.speedup

    def port(self, i: int) -> int:
        """UDP port vehicle ``i`` streams to (where a client listens: ``udpin``)."""
        return self.config.base_port + i

    def vehicle_port(self, i: int) -> int:
        """Local UDP port vehicle ``i`` sends from."""
        return self._slots[i].endpoint.port

    def sysid(self, i: int) -> int:
        """Vehicle ``i``'s MAVLink system id (i + 1 unless MAV_SYSID was changed and rebooted)."""
        with self._lock:
            return self._slots[i].protocol.sysid

    def tcp_port(self, i: int) -> int | None:
        """TCP port vehicle ``i`` serves MAVLink on (None unless ``tcp_base_port``)."""
        base = self.config.tcp_base_port
        return None if base is None else base + 10 * i

    def pty_path(self, i: int) -> str | None:
        """The pseudo-terminal (slave) path of vehicle ``i``, None unless ``pty``."""
        return self._slots[i].endpoint.pty_path

    def received(self, i: int, since_wall_s: float = float("-inf")) -> list[Received]:
        """Every message vehicle ``i`` received at or after ``since_wall_s`` (Unix time)."""
        with self._lock:
            return self._slots[i].record.entries(since_wall_s)

    def received_summary(
        self, i: int, since_wall_s: float = float("-inf"), limit: int = 200
    ) -> dict[str, object]:
        """Counts per sender and type, and the newest commands/mode changes (JSON-able)."""
        with self._lock:
            return self._slots[i].record.summary(since_wall_s, limit)

    def reboot(self, i: int) -> None:
        """Reboot vehicle ``i``'s autopilot now (a test hook; works in flight too).

        On the ground this is what MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN does. In flight
        (which the command refuses) it is a watchdog reset: silent for ``reboot_s``,
        then back armed in its boot mode, holding, with its streams forgotten.
        """
        with self._lock:
            self._reboot(self._slots[i], self.sim_time())

    def set_clock_offset(self, i: int, offset_s: float) -> None:
        """Make vehicle ``i``'s GPS time (SYSTEM_TIME) run ``offset_s`` off the wall clock."""
        if not math.isfinite(offset_s) or abs(offset_s) > 1e9:
            raise ValueError(f"clock offset {offset_s!r} is not a finite number of seconds")
        with self._lock:
            self._clock_offsets[i] = float(offset_s)

    def booted(self, i: int) -> bool:
        """Whether vehicle ``i`` is up (False while it reboots)."""
        with self._lock:
            slot = self._slots[i]
            return self.sim_time() >= max(slot.boot_s, slot.silent_until)

    def state(self, i: int) -> Snapshot:
        """Ground-truth state of vehicle ``i`` (``north_m`` etc. are noise-free)."""
        with self._lock:
            return self._slots[i].vehicle.snapshot()

    def inject(self, i: int, fault: Fault | str, duration_s: float = 0.0) -> None:
        """Inject a fault into vehicle ``i`` (duration for LINK_LOSS, sim seconds)."""
        fault = Fault(fault)
        with self._lock:
            log.warning("vehicle %d: fault %s injected (%.1f s)", i + 1, fault.value, duration_s)
            self._slots[i].vehicle.inject(fault, duration_s)

    def clear_faults(self, i: int) -> None:
        """Undo GPS and link loss on vehicle ``i``."""
        with self._lock:
            self._slots[i].vehicle.clear_faults()

    def set_param(self, i: int, name: str, value: float) -> bool:
        """Set a parameter of vehicle ``i`` directly (native units); False if refused."""
        with self._lock:
            slot = self._slots[i]
            if not slot.vehicle.params.set(name, value):
                return False
            slot.protocol.apply_stream_param(name)
            return True

    def signed(self, i: int) -> bool:
        """Whether vehicle ``i`` enforces MAVLink 2 signing (has a key) now."""
        with self._lock:
            return self._slots[i].endpoint.signed

    def stats(self, i: int) -> dict[str, int]:
        """Drop and refusal counters of vehicle ``i`` (endpoint and protocol)."""
        with self._lock:
            slot = self._slots[i]
            return dict(slot.endpoint.stats + slot.protocol.stats)

    # --------------------------------------------------------------- runner

    def _run(self) -> None:
        period = 1.0 / self.config.physics_hz
        max_dt = 1.0 / self.config.physics_hz
        next_tick = self._clock()
        while not self._stop.is_set():
            timeout = max(0.0, next_tick - self._clock())
            try:
                ready = self._selector.select(timeout)
            except (OSError, ValueError):
                return
            wall = self._clock()
            with self._lock:
                now = (wall - self._t0) * self.config.speedup
                for key, _ in ready:
                    if isinstance(key.data, tuple):
                        slot, kind = key.data
                        self._guarded(slot, self._receive, slot, kind, wall, now)
                    else:
                        key.data.handle()
                if wall >= next_tick:
                    self._late(wall - next_tick)
                    for slot in self._slots:
                        self._guarded(slot, self._tick, slot, now, max_dt, wall)
                    next_tick += period
                    if next_tick < wall:
                        next_tick = wall + period

    def _late(self, late_s: float) -> None:
        """A tick ``late_s`` past due: every vehicle's telemetry waits with it. Firmware on
        its own board is never late for the fleet's reasons, so a late runner (its process
        starved of CPU) is logged and counted: a simulation that cannot keep time tells."""
        if late_s <= LATE_TICK_S:
            return
        self.late_ticks += 1
        self.worst_late_s = max(self.worst_late_s, late_s)
        n = self.late_ticks
        if n & (n - 1) == 0:  # the 1st, 2nd, 4th, 8th ...
            log.warning(
                "fleet runner %.2f s late (%d late ticks so far, worst %.2f s): %d vehicles' "
                "telemetry waited with it; the machine is overloaded",
                late_s,
                n,
                self.worst_late_s,
                len(self._slots),
            )

    def _guarded(self, slot: _Slot, fn: Callable[..., None], *args: object) -> None:
        """Run one vehicle's work; a bug in one vehicle must not stop the fleet."""
        try:
            fn(*args)
        except Exception:
            slot.protocol.stats["internal_error"] += 1
            log.exception("vehicle %d: internal error (vehicle keeps running)", slot.protocol.sysid)

    def _receive(self, slot: _Slot, kind: str, wall: float, now: float) -> None:
        messages = slot.endpoint.read(wall, kind)
        if kind == "accept" and slot.boot_s == math.inf:
            log.info("vehicle %d: TCP client connected, booting", slot.index + 1)
            slot.boot_s = now
        up = now >= max(slot.boot_s, slot.silent_until) and slot.vehicle.link_up()
        for msg, source in messages:
            if not up:
                slot.endpoint.stats["link_down_drop"] += 1
                continue
            slot.record.add(describe(msg, now, time.time(), *source))
            replies = slot.protocol.receive(msg, source[0])
            if replies:
                slot.endpoint.reply(replies, source)
            self._serve_requests(slot, now)
            if now < max(slot.boot_s, slot.silent_until):  # rebooting: the rest is lost
                up = False

    def _serve_requests(self, slot: _Slot, now: float) -> None:
        """Do what the protocol asked of the adapter (reboot, signing key)."""
        requests, slot.protocol.requests = slot.protocol.requests, []
        for req in requests:
            if isinstance(req, SigningKeyRequest):
                log.warning("vehicle %d: new signing key by SETUP_SIGNING", slot.index + 1)
                slot.endpoint.set_key(req.key, req.initial_timestamp)
            elif isinstance(req, RebootRequest):
                self._reboot(slot, now)

    def _reboot(self, slot: _Slot, now: float) -> None:
        """Silence the vehicle for ``reboot_s``; it then boots a new core where it stands."""
        old = slot.vehicle
        if old.killed:
            return
        old.advance(now - slot.boot_s, 1.0 / self.config.physics_hz)
        if old.armed and not old.landed:
            log.warning("vehicle %d: autopilot reboot in flight (watchdog reset)", slot.index + 1)
            old.watchdog_reset()
            sysid = self._boot_sysid(slot, old)
            protocol = self._protocol(old, slot.index, sysid, slot.endpoint, old.now)
            protocol.stats = slot.protocol.stats
            protocol.fence_items = slot.protocol.fence_items
            slot.protocol = protocol
            slot.silent_until = now + self.config.reboot_s
            return
        log.warning("vehicle %d: rebooting", slot.index + 1)
        snap = old.snapshot()
        lat, lon, alt = geo_from_ned(old.home, snap.north_m, snap.east_m, 0.0)
        fence = slot.protocol.fence_items
        vehicle = self._vehicle(GeoPoint(lat, lon, alt), old.params, slot.rng)
        vehicle.soc = old.soc
        vehicle.mission = old.mission
        sysid = self._boot_sysid(slot, vehicle)
        protocol = self._protocol(vehicle, slot.index, sysid, slot.endpoint)
        protocol.stats = slot.protocol.stats
        protocol.load_fence(fence)
        slot.vehicle, slot.protocol = vehicle, protocol
        slot.boot_s = now + self.config.reboot_s

    def _boot_sysid(self, slot: _Slot, vehicle: Vehicle) -> int:
        """The system id a booting vehicle takes: MAV_SYSID (MAV_SYS_ID), set or not."""
        if vehicle.params.name_of("sysid") is None:
            return slot.protocol.sysid
        sysid = int(vehicle.params.si("sysid"))
        if sysid != slot.endpoint.sysid:
            log.warning("vehicle %d: now system id %d", slot.index + 1, sysid)
            slot.endpoint.set_sysid(sysid)
        return sysid

    def _tick(self, slot: _Slot, now: float, max_dt: float, wall: float) -> None:
        vehicle = slot.vehicle
        if vehicle.killed or now < slot.boot_s:
            return
        vehicle.advance(now - slot.boot_s, max_dt)
        out = slot.protocol.tick()
        if out and vehicle.link_up() and now >= slot.silent_until:
            slot.endpoint.broadcast(out, wall)
        elif OBSERVER in out:  # the ground-truth tap is no link: a link fault hides no truth
            slot.endpoint.broadcast({OBSERVER: out[OBSERVER]}, wall)
