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
"""

from __future__ import annotations

import logging
import selectors
import threading
import time
from collections.abc import Callable
from types import TracebackType

import numpy as np

from sitl_mock.autopilots import AUTOPILOTS
from sitl_mock.config import FleetConfig
from sitl_mock.control import ControlServer
from sitl_mock.endpoint import Endpoint
from sitl_mock.geo import GeoPoint, geo_from_ned
from sitl_mock.params import ParamTable
from sitl_mock.protocol import VehicleProtocol
from sitl_mock.states import Fault
from sitl_mock.telemetry import default_rates_hz
from sitl_mock.values import Snapshot
from sitl_mock.vehicle import Vehicle

__all__ = ["Fleet"]

log = logging.getLogger("sitl_mock")


class _Slot:
    """One vehicle with its protocol and endpoint."""

    __slots__ = ("endpoint", "protocol", "vehicle")

    def __init__(self, vehicle: Vehicle, protocol: VehicleProtocol, endpoint: Endpoint) -> None:
        self.vehicle = vehicle
        self.protocol = protocol
        self.endpoint = endpoint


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
        self._thread: threading.Thread | None = None
        self._selector = selectors.DefaultSelector()
        self._t0 = 0.0
        self._slots: list[_Slot] = []
        ap = AUTOPILOTS[config.flavour]()
        overrides = dict(config.params)
        rates = default_rates_hz(config.telemetry_hz)
        env = config.environment
        for i, (north, east) in enumerate(config.start_positions()):
            lat, lon, alt = geo_from_ned(config.home, north, east, 0.0)
            vehicle = Vehicle(
                ap,
                GeoPoint(lat, lon, alt),
                ParamTable(ap.param_specs, overrides),
                ekf_delay_s=config.ekf_delay_s,
                environment=env,
                rng=np.random.default_rng(env.seed + i),
            )
            observer = None
            if config.observer_base_port is not None:
                observer = (config.host, config.observer_base_port + i)
            endpoint = Endpoint(
                i + 1, (config.host, config.base_port + i), observer, config.signing
            )
            self._slots.append(_Slot(vehicle, VehicleProtocol(vehicle, i + 1, rates), endpoint))
        self.control: ControlServer | None = None
        if config.control_port is not None:
            try:
                self.control = ControlServer(self, config.host, config.control_port)
            except OSError:
                for slot in self._slots:
                    slot.endpoint.close()
                raise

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
            self._selector.register(slot.endpoint.sock, selectors.EVENT_READ, slot)
        if self.control is not None:
            self._selector.register(self.control.sock, selectors.EVENT_READ, self.control)
        self._t0 = self._clock()
        self._thread = threading.Thread(target=self._run, name="sitl_mock-fleet", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the runner and close every socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for slot in self._slots:
            slot.endpoint.close()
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
            return self._slots[i].vehicle.params.set(name, value)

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
                    if isinstance(key.data, _Slot):
                        self._guarded(key.data, self._receive, key.data, wall)
                    else:
                        key.data.handle()
                if wall >= next_tick:
                    for slot in self._slots:
                        self._guarded(slot, self._tick, slot, now, max_dt, wall)
                    next_tick += period
                    if next_tick < wall:
                        next_tick = wall + period

    def _guarded(self, slot: _Slot, fn: Callable[..., None], *args: object) -> None:
        """Run one vehicle's work; a bug in one vehicle must not stop the fleet."""
        try:
            fn(*args)
        except Exception:
            slot.protocol.stats["internal_error"] += 1
            log.exception("vehicle %d: internal error (vehicle keeps running)", slot.protocol.sysid)

    def _receive(self, slot: _Slot, wall: float) -> None:
        for msg, addr in slot.endpoint.read(wall):
            if not slot.vehicle.link_up():
                slot.endpoint.stats["link_down_drop"] += 1
                continue
            replies = slot.protocol.receive(msg)
            if replies:
                slot.endpoint.send(replies, [addr])

    def _tick(self, slot: _Slot, now: float, max_dt: float, wall: float) -> None:
        vehicle = slot.vehicle
        if vehicle.killed:
            return
        vehicle.advance(now, max_dt)
        out = slot.protocol.tick()
        if out and vehicle.link_up():
            slot.endpoint.send(out, slot.endpoint.destinations(wall))
