"""Fleet configuration: one frozen dataclass, defaults in one place, TOML at the edge.

:func:`load_toml` is the only function that reads a file; it turns a
``config/sitl_*.toml`` document into keyword arguments for :class:`FleetConfig`
and names the offending key when one is unknown or malformed.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl_mock.autopilots import AUTOPILOTS
from sitl_mock.endpoint import SigningConfig
from sitl_mock.geo import GeoPoint, ned_from_geo
from sitl_mock.values import Environment

__all__ = ["DEFAULT_HOME", "FleetConfig", "grid_positions", "load_toml"]

DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)
"""PX4 SITL's default home (Zurich)."""


@dataclass(frozen=True, slots=True)
class FleetConfig:
    """Everything needed to serve a fleet of mock vehicles."""

    count: int = 1
    """Number of vehicles; vehicle i has system id i + 1."""
    flavour: str = "px4"
    """``"ardupilot"`` or ``"px4"``."""
    home: GeoPoint = DEFAULT_HOME
    """Fleet home; vehicles are placed around it."""
    base_port: int = 14540
    """Vehicle i streams to udp 127.0.0.1:(base_port + i)."""
    observer_base_port: int | None = None
    """If set, vehicle i also streams telemetry to 127.0.0.1:(observer_base_port + i)."""
    control_port: int | None = None
    """If set, the fault-injection control endpoint listens on 127.0.0.1:control_port."""
    host: str = "127.0.0.1"
    signing: SigningConfig | None = None
    """MAVLink 2 signing for every vehicle (None: unsigned), unless a vehicle has its own."""
    vehicle_signing: tuple[SigningConfig | None, ...] = ()
    """Per-vehicle signing, overriding ``signing`` where not None (one entry per vehicle, or
    empty): each airframe's own key, as a swarm provisions them."""
    speedup: float = 1.0
    """Simulated seconds per wall-clock second."""
    ekf_delay_s: float = 40.0
    """Simulated seconds after boot before the GPS fix and EKF position: lat = lon = 0 and
    fix type 0 until then, and arming is refused (real firmware: 35–45 s at real time)."""
    lenient: bool = False
    """The pre-issue-13 mock, for the transition only: every link streams the full
    telemetry unasked (ArduPilot too), positions are reported before the fix, and
    ArduPilot does not revert to its start-up mode. False is the firmware's behaviour."""
    mode_revert_s: float = 2.0
    """ArduPilot: sim seconds after boot when the firmware, done initialising, switches to
    its start-up mode (STABILIZE) once, undoing an earlier GUIDED."""
    tcp_base_port: int | None = None
    """If set, vehicle i also serves MAVLink on TCP port tcp_base_port + 10·i (like SITL)."""
    tcp_wait: bool = True
    """With ``tcp_base_port``: a vehicle boots (its clock, fix delay and telemetry start) only
    when its first TCP client connects, as SITL waits on its first serial port."""
    pty: bool = False
    """Also serve each vehicle on a pseudo-terminal (the serial path without hardware)."""
    pty_dir: str | None = None
    """If set (implies ``pty``), symlink ``<pty_dir>/vehicle<i>`` to vehicle i's pty."""
    clock_offset_s: float = 0.0
    """Added to the wall clock in SYSTEM_TIME (GPS time), to test clock checks."""
    reboot_s: float = 3.0
    """Sim seconds a rebooting vehicle is silent before it boots again."""
    stream_param_names: str = "MAV"
    """ArduPilot's stream-rate parameters: ``"MAV"`` (4.7 on: ``MAVn_*`` for SERIAL(n−1)) or
    ``"SR"`` (earlier releases: ``SRn_*`` for SERIALn). Only one set exists, as in the firmware."""
    mav_type: int = 2
    """HEARTBEAT.type: 2 quadrotor (the mock flies as one whatever this says); e.g. 1
    (fixed wing) or 10 (ground rover) to test that a client refuses what is not a copter."""
    telemetry_hz: float = 10.0
    """Default rate of GLOBAL_POSITION_INT, LOCAL_POSITION_NED and ATTITUDE."""
    physics_hz: float = 50.0
    """Physics steps per simulated second (and runner ticks per wall second)."""
    spacing_m: float = 5.0
    """Grid spacing of the default start positions."""
    positions: tuple[tuple[float, float], ...] = ()
    """Start positions as (north, east) metres from home; default a grid."""
    environment: Environment = field(default_factory=Environment)
    params: tuple[tuple[str, float], ...] = ()
    """Parameter overrides (native units) applied to every vehicle."""

    def __post_init__(self) -> None:
        if not 1 <= self.count <= 250:
            raise ValueError("count must be between 1 and 250 (system ids are 8 bits)")
        if self.flavour not in AUTOPILOTS:
            raise ValueError(f"flavour must be one of {sorted(AUTOPILOTS)}")
        if not (math.isfinite(self.speedup) and 0.01 <= self.speedup <= 100):
            raise ValueError("speedup must be within 0.01..100")
        if not (math.isfinite(self.ekf_delay_s) and self.ekf_delay_s >= 0):
            raise ValueError("ekf_delay_s must be >= 0")
        for name in ("mode_revert_s", "reboot_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 3600):
                raise ValueError(f"{name} must be within 0..3600")
        if self.stream_param_names not in ("MAV", "SR"):
            raise ValueError("stream_param_names must be 'MAV' (ArduPilot 4.7+) or 'SR'")
        if not 0 <= self.mav_type <= 255:
            raise ValueError("mav_type must be a MAV_TYPE (0..255)")
        if not (math.isfinite(self.clock_offset_s) and abs(self.clock_offset_s) < 1e9):
            raise ValueError("clock_offset_s must be finite")
        if self.tcp_base_port is not None and not (
            self.tcp_base_port >= 1 and self.tcp_base_port + 10 * (self.count - 1) <= 65535
        ):
            raise ValueError("tcp_base_port + 10·(count − 1) must be a valid port")
        if not 0 < self.telemetry_hz <= 50 or not 10 <= self.physics_hz <= 400:
            raise ValueError("telemetry_hz must be in (0, 50] and physics_hz in [10, 400]")
        if self.positions and len(self.positions) != self.count:
            raise ValueError(f"{len(self.positions)} positions given for {self.count} vehicles")
        if self.vehicle_signing and len(self.vehicle_signing) != self.count:
            raise ValueError(
                f"{len(self.vehicle_signing)} signing entries given for {self.count} vehicles"
            )
        top = max(self.base_port, self.observer_base_port or 0) + self.count
        if self.base_port < 1 or top > 65536:
            raise ValueError("port range out of bounds")

    @property
    def serves_pty(self) -> bool:
        """Whether vehicles are also served on pseudo-terminals."""
        return self.pty or self.pty_dir is not None

    def signing_of(self, i: int) -> SigningConfig | None:
        """Vehicle ``i``'s signing: its own key if it has one, else the fleet's."""
        own = self.vehicle_signing[i] if i < len(self.vehicle_signing) else None
        return own if own is not None else self.signing

    def start_positions(self) -> tuple[tuple[float, float], ...]:
        """(north, east) offsets from home of every vehicle."""
        return self.positions or grid_positions(self.count, self.spacing_m)


def grid_positions(count: int, spacing_m: float) -> tuple[tuple[float, float], ...]:
    """A square-ish grid north-east of home; vehicle 0 sits at home."""
    cols = max(1, math.ceil(math.sqrt(count)))
    return tuple(((i // cols) * spacing_m, (i % cols) * spacing_m) for i in range(count))


def _bool(value: Any) -> bool:
    if not isinstance(value, bool):
        raise TypeError(f"true or false wanted, got {value!r}")
    return value


_SCALARS: dict[str, Any] = {
    "count": int,
    "lenient": _bool,
    "pty": _bool,
    "pty_dir": str,
    "tcp_base_port": int,
    "tcp_wait": _bool,
    "mode_revert_s": float,
    "clock_offset_s": float,
    "reboot_s": float,
    "mav_type": int,
    "stream_param_names": str,
    "flavour": str,
    "base_port": int,
    "observer_base_port": int,
    "control_port": int,
    "speedup": float,
    "ekf_delay_s": float,
    "telemetry_hz": float,
    "physics_hz": float,
    "spacing_m": float,
}


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a fleet TOML file into :class:`FleetConfig` keyword arguments.

    Keys: the scalar fields above (``lenient = true`` selects the pre-issue-13 mock),
    ``home = [lat, lon, alt]``, ``signing_key``
    (hex), ``[environment]`` (``wind_ned_m_s``, ``gust_m_s``, ``gps_noise_m``,
    ``seed``), ``[params]`` (name = value) and ``[[vehicle]]`` tables with
    either ``north_m``/``east_m`` or ``lat``/``lon``, and optionally that vehicle's
    own ``signing_key`` (hex), which overrides the fleet-wide one.
    """
    doc = tomllib.loads(Path(path).read_text())
    out: dict[str, Any] = {}
    for key, value in doc.items():
        try:
            if key in _SCALARS:
                out[key] = _SCALARS[key](value)
            elif key == "home":
                out["home"] = GeoPoint(*(float(v) for v in value))
            elif key == "signing_key":
                out["signing"] = SigningConfig.from_hex(str(value))
            elif key == "environment":
                env = dict(value)
                if "wind_ned_m_s" in env:
                    env["wind_ned_m_s"] = tuple(float(v) for v in env["wind_ned_m_s"])
                out["environment"] = Environment(**env)
            elif key == "params":
                out["params"] = tuple((str(k), float(v)) for k, v in value.items())
            elif key != "vehicle":
                raise KeyError(key)
        except (TypeError, ValueError, KeyError) as exc:
            raise ValueError(f"{path}: bad key {key!r}: {exc}") from exc
    if "vehicle" in doc:
        home = out.get("home", DEFAULT_HOME)
        vehicles = doc["vehicle"]
        out["positions"] = tuple(_position(home, v, path) for v in vehicles)
        out.setdefault("count", len(out["positions"]))
        keys = tuple(_vehicle_signing(v, i, path) for i, v in enumerate(vehicles))
        if any(k is not None for k in keys):
            out["vehicle_signing"] = keys
    return out


def _vehicle_signing(entry: dict[str, Any], i: int, path: str | Path) -> SigningConfig | None:
    if "signing_key" not in entry:
        return None
    try:
        return SigningConfig.from_hex(str(entry["signing_key"]))
    except ValueError as exc:  # the key itself is never echoed
        raise ValueError(f"{path}: [[vehicle]] {i}: bad signing_key: {exc}") from None


def _position(home: GeoPoint, entry: dict[str, Any], path: str | Path) -> tuple[float, float]:
    keys = set(entry) - {"signing_key"}
    if keys == {"north_m", "east_m"}:
        return float(entry["north_m"]), float(entry["east_m"])
    if keys == {"lat", "lon"}:
        n, e, _ = ned_from_geo(home, float(entry["lat"]), float(entry["lon"]), home.alt_m)
        return n, e
    raise ValueError(f"{path}: [[vehicle]] needs north_m/east_m or lat/lon, got {sorted(keys)}")
