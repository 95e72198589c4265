"""The pure vehicle core, driven step by step with a fake time: no sockets, no sleeps."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from sitl_mock.autopilots import PX4, ArduCopter, Autopilot
from sitl_mock.geo import GeoPoint, geo_from_ned
from sitl_mock.params import ParamTable
from sitl_mock.states import Fault, LandedState, Mode, Result
from sitl_mock.values import Environment, ItemReached, MissionItem, Setpoint, StatusText
from sitl_mock.vehicle import Vehicle

HOME = GeoPoint(47.397742, 8.545594, 488.0)
DT = 0.02


class Sim:
    """A vehicle plus its sim clock."""

    def __init__(self, ap: Autopilot, ekf_delay_s: float = 0.0, **params: float) -> None:
        self.v = Vehicle(ap, HOME, ParamTable(ap.param_specs, params), ekf_delay_s=ekf_delay_s)
        self.t = 0.0

    def run(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t += DT
            self.v.step(DT, self.t)

    def run_until(self, pred: Callable[[], bool], limit_s: float) -> float:
        start = self.t
        while not pred():
            assert self.t - start < limit_s, "condition not reached in sim time"
            self.run(DT)
        return self.t - start

    def fly(self, alt: float = 10.0) -> None:
        """Arm, take off and climb to ``alt`` in the flavour's own way."""
        ap = self.v.ap
        if ap.takeoff_requires is not None:
            outcome = self.v.set_mode(ap.custom_mode_for(ap.takeoff_requires))
            assert outcome.result is Result.ACCEPTED
        assert self.v.arm().result is Result.ACCEPTED
        param7 = alt if isinstance(ap, ArduCopter) else HOME.alt_m + alt
        assert self.v.takeoff(param7).result is Result.ACCEPTED
        self.run_until(lambda: self.v.snapshot().landed_state is LandedState.IN_AIR, 30)
        self.run(1.0)

    def guided(self) -> None:
        ap = self.v.ap
        if ap.setpoint_mode is Mode.OFFBOARD:
            self.v.position_target(self.here())
        assert self.v.set_mode(ap.custom_mode_for(ap.setpoint_mode)).result is Result.ACCEPTED

    def here(self) -> Setpoint:
        p = self.v.k.pos
        return Setpoint(p[0], p[1], p[2])


FLAVOURS = [ArduCopter(), PX4()]


@pytest.mark.parametrize("ap", FLAVOURS, ids=lambda a: a.name)
def test_arming_refused_until_ekf_ready(ap: Autopilot) -> None:
    sim = Sim(ap, ekf_delay_s=5.0)
    sim.run(1.0)
    outcome = sim.v.arm()
    assert outcome.result is ap.prearm_result
    assert outcome.text == ap.prearm_text
    sim.run(4.5)
    assert sim.v.arm().result is Result.ACCEPTED


@pytest.mark.parametrize("ap", FLAVOURS, ids=lambda a: a.name)
def test_takeoff_denied_while_disarmed(ap: Autopilot) -> None:
    sim = Sim(ap)
    sim.run(0.1)
    if ap.takeoff_requires is not None:
        sim.v.set_mode(ap.custom_mode_for(ap.takeoff_requires))
    assert sim.v.takeoff(10.0 if isinstance(ap, ArduCopter) else math.nan).result is Result.DENIED


def test_arducopter_takeoff_needs_guided_and_relative_altitude() -> None:
    sim = Sim(ArduCopter())
    sim.run(0.1)
    assert sim.v.arm().result is Result.ACCEPTED
    assert sim.v.takeoff(10.0).result is Result.DENIED  # still in STABILIZE
    sim.v.set_mode(4)
    assert sim.v.takeoff(math.nan).result is Result.DENIED
    assert sim.v.takeoff(10.0).result is Result.ACCEPTED
    sim.run_until(lambda: sim.v.snapshot().landed_state is LandedState.IN_AIR, 30)
    assert sim.v.mode is Mode.GUIDED
    assert -sim.v.k.pos[2] == pytest.approx(10.0, abs=0.2)


def test_px4_takeoff_with_nan_uses_mis_takeoff_alt_then_holds() -> None:
    sim = Sim(PX4(), MIS_TAKEOFF_ALT=7.0)
    sim.run(0.1)
    sim.v.arm()
    assert sim.v.takeoff(math.nan).result is Result.ACCEPTED
    assert sim.v.mode is Mode.TAKEOFF
    assert sim.v.snapshot().landed_state is LandedState.TAKEOFF
    sim.run_until(lambda: sim.v.mode is Mode.HOLD, 30)
    sim.run(2.0)
    assert -sim.v.k.pos[2] == pytest.approx(7.0, abs=0.2)


def test_goto_accelerates_within_limit_then_cruises_and_stops_without_overshoot() -> None:
    sim = Sim(ArduCopter())
    sim.run(0.1)
    sim.fly(10.0)
    lat, lon, alt = geo_from_ned(HOME, 150.0, 0.0, -10.0)
    assert sim.v.reposition(lat, lon, alt, change_mode=False).result is Result.ACCEPTED
    speeds, positions = [], []
    for _ in range(int(40 / DT)):
        sim.run(DT)
        speeds.append(sim.v.k.vel[0])
        positions.append(sim.v.k.pos[0])
    accel = np.diff(speeds) / DT
    assert accel.max() <= 2.5 + 1e-6  # WPNAV_ACCEL 250 cm/s²
    assert speeds[int(1.0 / DT)] < 3.0  # no instant constant-speed start
    assert max(speeds) == pytest.approx(10.0, abs=0.05)  # WPNAV_SPEED
    assert max(positions) <= 150.3
    assert sim.v.k.pos[0] == pytest.approx(150.0, abs=0.3)


@pytest.mark.parametrize("ap", FLAVOURS, ids=lambda a: a.name)
def test_feed_forward_tracks_a_moving_setpoint_closely(ap: Autopilot) -> None:
    sim = Sim(ap)
    sim.run(0.1)
    sim.fly(10.0)
    sim.guided()
    errors = []
    for i in range(int(30 / DT)):
        t = i * DT
        # The agent's reference: 1 m/s² up to 6 m/s, then constant speed.
        north, speed = (0.5 * t * t, t) if t < 6.0 else (18.0 + 6.0 * (t - 6.0), 6.0)
        if i % 5 == 0:  # 10 Hz setpoints with velocity feed-forward
            sim.v.position_target(Setpoint(north, 0.0, -10.0, speed, 0.0, 0.0))
        sim.run(DT)
        if t > 1.0:
            errors.append(abs(sim.v.k.pos[0] - north))
    assert max(errors) < 0.7
    assert float(np.mean(errors)) < 0.4


def test_arducopter_first_position_target_resets_speed() -> None:
    sim = Sim(ArduCopter())
    sim.run(0.1)
    sim.fly(10.0)
    assert sim.v.change_speed(1, 5.0).result is Result.ACCEPTED  # accepted ...
    lat, lon, alt = geo_from_ned(HOME, 300.0, 0.0, -10.0)
    sim.v.reposition(lat, lon, alt, change_mode=False)
    assert sim.v.snapshot().speed_limit_m_s == pytest.approx(10.0)  # ... then ignored
    assert sim.v.change_speed(1, 5.0).result is Result.ACCEPTED
    sim.v.reposition(lat, lon, alt, change_mode=False)
    sim.run(30.0)
    assert max(abs(sim.v.k.vel[0]), 0) == pytest.approx(5.0, abs=0.05)


@pytest.mark.parametrize("speed", [0.0, -1.0, math.nan, math.inf, 500.0])
def test_change_speed_refuses_bad_values(speed: float) -> None:
    sim = Sim(ArduCopter())
    sim.run(0.1)
    sim.fly(5.0)
    assert sim.v.change_speed(1, speed).result is Result.DENIED


def test_reposition_outside_guided_needs_change_mode_flag() -> None:
    sim = Sim(ArduCopter())
    sim.run(0.1)
    sim.fly(5.0)
    sim.v.set_mode(5)  # LOITER
    lat, lon, alt = geo_from_ned(HOME, 20.0, 0.0, -5.0)
    assert sim.v.reposition(lat, lon, alt, change_mode=False).result is Result.DENIED
    assert sim.v.reposition(math.nan, lon, alt, change_mode=True).result is Result.DENIED
    assert sim.v.reposition(lat, lon, alt, change_mode=True).result is Result.ACCEPTED
    assert sim.v.mode is Mode.GUIDED


@pytest.mark.parametrize("ap", FLAVOURS, ids=lambda a: a.name)
def test_position_targets_ignored_outside_setpoint_mode(ap: Autopilot) -> None:
    sim = Sim(ap)
    sim.run(0.1)
    sim.fly(5.0)
    sim.v.set_mode(ap.custom_mode_for(Mode.HOLD))
    assert sim.v.position_target(Setpoint(30.0, 0.0, -5.0)) is False
    sim.run(3.0)
    assert abs(sim.v.k.pos[0]) < 0.5


def test_px4_offboard_needs_a_stream_and_falls_back_to_hold() -> None:
    sim = Sim(PX4())
    sim.run(0.1)
    sim.fly(5.0)
    offboard = sim.v.ap.custom_mode_for(Mode.OFFBOARD)
    assert sim.v.set_mode(offboard).result is Result.DENIED
    sim.v.position_target(Setpoint(0.0, 0.0, -5.0))
    sim.run(1.0)
    assert sim.v.set_mode(offboard).result is Result.DENIED  # stale: no stream
    sp = Setpoint(20.0, 0.0, -5.0)
    sim.v.position_target(sp)
    assert sim.v.set_mode(offboard).result is Result.ACCEPTED
    for _ in range(50):
        sim.v.position_target(sp)
        sim.run(0.1)
    assert sim.v.mode is Mode.OFFBOARD
    assert sim.v.k.pos[0] > 5.0
    sim.run(1.2)  # COM_OF_LOSS_T = 1 s
    assert sim.v.snapshot().mode is Mode.HOLD
    texts = [e.text for e in sim.v.drain_events() if isinstance(e, StatusText)]
    assert any("offboard loss" in t for t in texts)


def test_low_battery_triggers_configured_failsafe_rtl_and_lands_home() -> None:
    sim = Sim(ArduCopter(), RTL_ALT=1500)
    sim.run(0.1)
    sim.fly(5.0)
    lat, lon, alt = geo_from_ned(HOME, 40.0, 30.0, -5.0)
    sim.v.reposition(lat, lon, alt, change_mode=False)
    sim.run(15.0)
    sim.v.inject(Fault.LOW_BATTERY)
    sim.run(0.1)
    assert sim.v.mode is Mode.RTL
    climb = sim.run_until(lambda: -sim.v.k.pos[2] > 14.0, 30)
    assert climb > 1.0
    sim.run_until(lambda: not sim.v.armed, 120)
    assert math.hypot(sim.v.k.pos[0], sim.v.k.pos[1]) < 1.0
    assert sim.v.landed


def test_low_battery_land_action() -> None:
    sim = Sim(PX4(), COM_LOW_BAT_ACT=2)
    sim.run(0.1)
    sim.fly(5.0)
    sim.v.inject(Fault.LOW_BATTERY)
    sim.run(0.1)
    assert sim.v.mode is Mode.LAND
    sim.run_until(lambda: not sim.v.armed, 60)


def test_battery_drains_with_flight_time() -> None:
    sim = Sim(PX4())
    sim.run(0.1)
    sim.fly(5.0)
    before = sim.v.soc
    sim.run(60.0)
    drained = before - sim.v.soc
    assert 18.0 / 3600 / 5.0 * 60 * 0.9 < drained < 0.01 + 18.0 / 3600 / 5.0 * 60 * 1.5


def test_motor_failure_falls_and_crashes() -> None:
    sim = Sim(PX4())
    sim.run(0.1)
    sim.fly(20.0)
    sim.v.inject(Fault.MOTOR_FAILURE)
    t = sim.run_until(lambda: sim.v.landed, 10)
    assert t == pytest.approx(math.sqrt(2 * 20 / 9.81), abs=0.2)
    assert not sim.v.armed
    assert sim.v.arm().result is Result.DENIED


def test_gps_loss_lands_and_blocks_arming() -> None:
    sim = Sim(ArduCopter())
    sim.run(0.1)
    sim.fly(5.0)
    sim.v.inject(Fault.GPS_LOSS)
    sim.run(0.1)
    assert sim.v.mode is Mode.LAND
    sim.run_until(lambda: not sim.v.armed, 60)
    assert sim.v.set_mode(4).result is Result.ACCEPTED  # ArduCopter: any mode while disarmed
    outcome = sim.v.arm()
    assert (outcome.result, outcome.text) == (Result.DENIED, "PreArm: GPS 1: Bad fix")
    sim.v.clear_faults()
    assert sim.v.arm().result is Result.ACCEPTED


def test_px4_refuses_position_modes_without_position_even_disarmed() -> None:
    sim = Sim(PX4(), ekf_delay_s=5.0)
    sim.run(1.0)
    assert sim.v.set_mode(sim.v.ap.custom_mode_for(Mode.HOLD)).result is Result.DENIED
    assert sim.v.set_mode(sim.v.ap.custom_mode_for(Mode.MANUAL)).result is Result.ACCEPTED


def test_link_loss_is_temporary_and_kill_is_not() -> None:
    sim = Sim(PX4())
    sim.run(1.0)
    sim.v.inject(Fault.LINK_LOSS, 2.0)
    assert not sim.v.link_up()
    sim.run(2.1)
    assert sim.v.link_up()
    sim.v.inject(Fault.KILL)
    sim.run(1.0)
    assert not sim.v.link_up()


def _item(
    seq: int, command: int, north: float = 0.0, east: float = 0.0, alt: float = 10.0, frame: int = 6
) -> MissionItem:
    lat, lon, _ = geo_from_ned(HOME, north, east, 0.0)
    x, y = (int(lat * 1e7), int(lon * 1e7)) if (north or east) else (0, 0)
    return MissionItem(seq, frame, command, x=x, y=y, z=alt)


@pytest.mark.parametrize("ap", FLAVOURS, ids=lambda a: a.name)
def test_auto_flies_waypoints_and_reports_them(ap: Autopilot) -> None:
    first = ap.mission_first_seq
    items = [_item(0, 16)] if first == 1 else []
    items += [
        _item(len(items), 22, alt=8.0),
        _item(len(items) + 1, 16, 30.0, 0.0, 8.0),
        _item(len(items) + 2, 16, 30.0, 20.0, 12.0),
        _item(len(items) + 3, 21, 30.0, 20.0, 0.0),
    ]
    sim = Sim(ap)
    sim.run(0.1)
    sim.v.set_mission(tuple(items))
    assert sim.v.arm().result is Result.ACCEPTED
    assert sim.v.start_mission().result is Result.ACCEPTED
    reached: list[int] = []

    def landed() -> bool:
        reached.extend(e.seq for e in sim.v.drain_events() if isinstance(e, ItemReached))
        return not sim.v.armed

    sim.run_until(landed, 120)
    assert reached == list(range(first, len(items)))
    s = sim.v.snapshot()
    assert s.north_m == pytest.approx(30.0, abs=1.0)
    assert s.east_m == pytest.approx(20.0, abs=1.0)


def test_auto_refused_without_mission() -> None:
    sim = Sim(ArduCopter())
    sim.run(0.1)
    assert sim.v.set_mode(3).result is Result.DENIED


def test_wind_and_gps_noise_are_reproducible_from_a_seed() -> None:
    def flight(seed: int, sample_every: int = 5) -> tuple[float, float]:
        env = Environment(wind_ned_m_s=(2.0, -1.0, 0.0), gust_m_s=1.0, gps_noise_m=0.5, seed=seed)
        ap = PX4()
        v = Vehicle(ap, HOME, ParamTable(ap.param_specs), ekf_delay_s=0.0, environment=env)
        t = DT
        v.step(DT, t)
        v.arm()
        v.takeoff(math.nan)
        for i in range(500):
            t += DT
            v.step(DT, t)
            if i % sample_every == 0:
                v.snapshot()  # telemetry
        s = v.snapshot()
        return s.north_m, s.est_north_m

    assert flight(1) == flight(1)
    assert flight(1)[0] != flight(2)[0]
    assert flight(1, sample_every=3)[0] == flight(1, sample_every=7)[0]  # sampling-independent
    true_n, est_n = flight(3)
    assert abs(true_n) < 1.0  # the position loop holds against the wind
    assert est_n != true_n


def test_params_refuse_nan_and_out_of_range() -> None:
    table = ParamTable(ArduCopter.param_specs)
    assert not table.set("WPNAV_SPEED", math.nan)
    assert not table.set("WPNAV_SPEED", 50000)
    assert not table.set("NO_SUCH", 1.0)
    assert table.set("WPNAV_SPEED", 500)
    assert table.si("speed_h") == pytest.approx(5.0)


def test_disarm_in_air_refused_unless_forced_then_falls() -> None:
    sim = Sim(PX4())
    sim.run(0.1)
    sim.fly(5.0)
    assert sim.v.disarm().result is Result.DENIED
    assert sim.v.disarm(force=True).result is Result.ACCEPTED
    sim.run_until(lambda: sim.v.landed, 5)


def test_idle_armed_vehicle_disarms_after_delay() -> None:
    sim = Sim(ArduCopter())
    sim.run(0.1)
    sim.v.arm()
    sim.run(9.0)
    assert sim.v.armed
    sim.run(2.0)
    assert not sim.v.armed


def test_px4_auto_takeoff_mode_via_set_mode() -> None:
    sim = Sim(PX4(), MIS_TAKEOFF_ALT=4.0)
    sim.run(0.1)
    takeoff = sim.v.ap.custom_mode_for(Mode.TAKEOFF)
    assert sim.v.set_mode(takeoff).result is Result.DENIED  # disarmed
    sim.v.arm()
    assert sim.v.set_mode(takeoff).result is Result.ACCEPTED
    sim.run_until(lambda: sim.v.snapshot().mode is Mode.HOLD, 20)
    assert -sim.v.k.pos[2] == pytest.approx(4.0, abs=0.2)


def test_arducopter_advances_streamed_targets_and_times_out() -> None:
    sim = Sim(ArduCopter())
    sim.run(0.1)
    sim.fly(10.0)
    start = sim.v.k.pos[0]
    assert sim.v.position_target(Setpoint(start, sim.v.k.pos[1], -10.0, 3.0, 0.0, 0.0))
    sim.run(2.9)
    assert sim.v.k.pos[0] - start > 6.5  # the target moved on at 3 m/s
    sim.run(0.6)  # GUID_TIMEOUT = 3 s: velocity dropped, holds
    north = sim.v.k.pos[0]
    sim.run(8.0)
    assert abs(sim.v.k.vel[0]) < 0.05
    assert sim.v.k.pos[0] == pytest.approx(north, abs=2.5)
    assert sim.v.position_target(Setpoint(vn_m_s=2.0))  # velocity only: same timeout
    sim.run(2.0)
    assert sim.v.k.vel[0] == pytest.approx(2.0, abs=0.05)
    speeds = []
    for _ in range(int(8.0 / DT)):
        sim.run(DT)
        speeds.append(sim.v.k.vel[0])
    assert abs(speeds[-1]) < 0.02
    assert min(speeds) > -0.05  # brakes to a stop, no overshoot back


def test_px4_takes_each_setpoint_as_it_is() -> None:
    sim = Sim(PX4())
    sim.run(0.1)
    sim.fly(10.0)
    sim.guided()
    p = sim.v.k.pos
    north = p[0]
    for _ in range(40):  # keep the offboard stream alive with the same setpoint
        sim.v.position_target(Setpoint(north, p[1], -10.0, 3.0, 0.0, 0.0))
        sim.run(0.25)
    # position error + feed-forward balance out a little ahead of the fixed target
    assert sim.v.k.pos[0] - north == pytest.approx(3.0, abs=0.3)


def test_natural_drain_reaches_the_low_threshold_and_returns() -> None:
    sim = Sim(ArduCopter(), BATT_CAPACITY=100, RTL_ALT=1000)  # ~20 s of hover
    sim.run(0.1)
    sim.fly(5.0)
    t = sim.run_until(lambda: sim.v.mode is Mode.RTL, 30)
    soc = sim.v.soc
    assert 5.0 < t < 25.0
    assert 13.2 + 3.6 * soc - 0.01 * sim.v.current_a < 14.0  # BATT_LOW_VOLT crossed
    texts = [e.text for e in sim.v.drain_events() if isinstance(e, StatusText)]
    assert "Battery 1 is low" in texts
