"""sitl_mock: a multi-vehicle MAVLink 2 mock autopilot (ArduCopter or PX4 flavour).

Layers, bottom up: :mod:`~sitl_mock.vehicle` is the pure kinematics and mode
core (no sockets, no clocks); :mod:`~sitl_mock.autopilots` holds the
per-firmware conventions; :mod:`~sitl_mock.protocol`, :mod:`~sitl_mock.mission`
and :mod:`~sitl_mock.telemetry` are the sans-IO MAVLink layer;
:mod:`~sitl_mock.endpoint` is the thin UDP adapter and :mod:`~sitl_mock.fleet`
runs every vehicle from one thread. This package imports nothing else of tpmp.
"""

from sitl_mock.autopilots import AUTOPILOTS, PX4, ArduCopter, Autopilot
from sitl_mock.config import DEFAULT_HOME, FleetConfig, load_toml
from sitl_mock.control import request as control_request
from sitl_mock.endpoint import SigningConfig
from sitl_mock.fleet import Fleet
from sitl_mock.geo import GeoPoint
from sitl_mock.states import Fault, LandedState, Mode, Result
from sitl_mock.values import Environment, MissionItem, Outcome, Setpoint, Snapshot
from sitl_mock.vehicle import Vehicle

__all__ = [
    "AUTOPILOTS",
    "DEFAULT_HOME",
    "PX4",
    "ArduCopter",
    "Autopilot",
    "Environment",
    "Fault",
    "Fleet",
    "FleetConfig",
    "GeoPoint",
    "LandedState",
    "MissionItem",
    "Mode",
    "Outcome",
    "Result",
    "Setpoint",
    "SigningConfig",
    "Snapshot",
    "Vehicle",
    "control_request",
    "load_toml",
]
