"""Point-mass copter kinematics: the position/velocity controller and the integrator.

Pure functions over a mutable :class:`Body`, plus a seeded :class:`Wind`. The
controller has ArduCopter's shape:

1. position error -> speed with a square-root controller: ``kp·e`` near the
   target, ``sqrt(2·a·(e - a/2kp²))`` further out, planned with
   :data:`BRAKE_MARGIN` of the acceleration limit so the velocity loop's lag
   does not turn into overshoot (horizontal on the 2-D error, vertical apart);
2. plus the setpoint's velocity as feed-forward, limited to the horizontal,
   climb and descent speed limits;
3. velocity error -> acceleration with gain :data:`VEL_GAIN`, limited to the
   horizontal (2-D) and vertical acceleration limits.

Wind enters as a disturbance acceleration the position loop has to reject.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl_mock.values import Environment, Setpoint

__all__ = [
    "BRAKE_MARGIN",
    "GRAVITY_M_S2",
    "POS_GAIN",
    "VEL_GAIN",
    "Body",
    "Limits",
    "Wind",
    "fall",
    "sqrt_controller",
    "stopping_distance",
    "stopping_point",
    "tilt",
    "track",
]

GRAVITY_M_S2 = 9.80665
POS_GAIN = 1.0
"""Position loop gain, 1/s (ArduCopter PSC_POSXY_P)."""
VEL_GAIN = 4.0
"""Velocity loop gain, 1/s: how fast the velocity follows its demand."""
BRAKE_MARGIN = 0.9
"""Fraction of the acceleration limit the braking curve plans with."""
YAW_RATE_RAD_S = math.radians(90.0)
WIND_DRAG_1_S = 0.3
"""Linear drag coefficient coupling wind (and, when falling, airspeed) into the airframe."""
GUST_TAU_S = 2.0
"""Time constant of the gust process."""


@dataclass(frozen=True, slots=True)
class Limits:
    """Speed and acceleration limits in force for one step (SI units)."""

    speed_h_m_s: float
    speed_up_m_s: float
    speed_dn_m_s: float
    accel_h_m_s2: float
    accel_z_m_s2: float


@dataclass(slots=True)
class Body:
    """Kinematic state: NED position (m from home), velocity, commanded acceleration, yaw."""

    pos: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    acc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw: float = 0.0

    def rest_on_ground(self) -> None:
        """Put the body on the ground (down = 0), at rest."""
        self.pos[2] = 0.0
        self.vel = [0.0, 0.0, 0.0]
        self.acc = [0.0, 0.0, 0.0]


def sqrt_controller(error: float, gain: float, accel: float) -> float:
    """Speed towards a target ``error`` metres away that can still stop within ``accel``."""
    linear = accel / (gain * gain)
    if error <= linear:
        return gain * error
    return math.sqrt(2.0 * accel * (error - linear / 2.0))


def stopping_distance(speed: float, gain: float, accel: float) -> float:
    """Inverse of :func:`sqrt_controller`: where a vehicle at ``speed`` comes to rest."""
    linear = accel / (gain * gain)
    if speed <= gain * linear:
        return speed / gain
    return speed * speed / (2.0 * accel) + linear / 2.0


def stopping_point(body: Body, accel_h: float, accel_z: float) -> tuple[float, float, float]:
    """The point the controller brakes to from the current velocity (a hold target)."""
    p, v = body.pos, body.vel
    speed = math.hypot(v[0], v[1])
    n, e = p[0], p[1]
    if speed > 1e-6:
        d = stopping_distance(speed, POS_GAIN, accel_h * BRAKE_MARGIN)
        n, e = n + v[0] / speed * d, e + v[1] / speed * d
    dz = stopping_distance(abs(v[2]), POS_GAIN, accel_z * BRAKE_MARGIN)
    return n, e, p[2] + math.copysign(dz, v[2])


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def track(
    body: Body, sp: Setpoint, limits: Limits, wind: tuple[float, float, float], dt: float
) -> None:
    """One step of position control with feed-forward towards ``sp``."""
    p, v = body.pos, body.vel
    vn = sp.vn_m_s or 0.0
    ve = sp.ve_m_s or 0.0
    if sp.north_m is not None and sp.east_m is not None:
        en, ee = sp.north_m - p[0], sp.east_m - p[1]
        dist = math.hypot(en, ee)
        if dist > 1e-9:
            s = sqrt_controller(dist, POS_GAIN, limits.accel_h_m_s2 * BRAKE_MARGIN)
            vn += en / dist * s
            ve += ee / dist * s
    speed = math.hypot(vn, ve)
    if speed > limits.speed_h_m_s:
        vn, ve = vn * limits.speed_h_m_s / speed, ve * limits.speed_h_m_s / speed
    vd = sp.vd_m_s or 0.0
    if sp.down_m is not None:
        ed = sp.down_m - p[2]
        vd += math.copysign(
            sqrt_controller(abs(ed), POS_GAIN, limits.accel_z_m_s2 * BRAKE_MARGIN), ed
        )
    vd = min(max(vd, -limits.speed_up_m_s), limits.speed_dn_m_s)
    an, ae = VEL_GAIN * (vn - v[0]), VEL_GAIN * (ve - v[1])
    a = math.hypot(an, ae)
    if a > limits.accel_h_m_s2:
        an, ae = an * limits.accel_h_m_s2 / a, ae * limits.accel_h_m_s2 / a
    ad = min(max(VEL_GAIN * (vd - v[2]), -limits.accel_z_m_s2), limits.accel_z_m_s2)
    body.acc = [an, ae, ad]
    for i, (ai, wi) in enumerate(((an, wind[0]), (ae, wind[1]), (ad, 0.0))):
        v[i] += (ai + WIND_DRAG_1_S * wi) * dt
        p[i] += v[i] * dt
    if sp.yaw_rad is not None:
        err = _wrap_pi(sp.yaw_rad - body.yaw)
        step = YAW_RATE_RAD_S * dt
        body.yaw = _wrap_pi(body.yaw + min(max(err, -step), step))


def fall(body: Body, dt: float) -> None:
    """One step without thrust: gravity and air drag."""
    body.acc = [-WIND_DRAG_1_S * body.vel[0], -WIND_DRAG_1_S * body.vel[1], GRAVITY_M_S2]
    for i in range(3):
        body.vel[i] += body.acc[i] * dt
        body.pos[i] += body.vel[i] * dt


def tilt(body: Body) -> tuple[float, float]:
    """(roll, pitch) in radians that produce the commanded horizontal acceleration."""
    an, ae = body.acc[0], body.acc[1]
    c, s = math.cos(body.yaw), math.sin(body.yaw)
    forward, right = an * c + ae * s, -an * s + ae * c
    return math.atan2(right, GRAVITY_M_S2), -math.atan2(forward, GRAVITY_M_S2)


class Wind:
    """Steady wind plus first-order gusts drawn from a seeded generator."""

    def __init__(self, env: Environment, rng: np.random.Generator) -> None:
        self.env = env
        self.rng = rng
        self._gust = [0.0, 0.0]

    def sample(self, dt: float) -> tuple[float, float, float]:
        """Wind velocity (NED, m/s) for a step of ``dt`` seconds."""
        w = self.env.wind_ned_m_s
        if self.env.gust_m_s <= 0.0:
            return w
        alpha = dt / GUST_TAU_S
        noise = self.rng.normal(0.0, self.env.gust_m_s * math.sqrt(2.0 * alpha), 2)
        self._gust = [g * (1.0 - alpha) + float(x) for g, x in zip(self._gust, noise, strict=True)]
        return (w[0] + self._gust[0], w[1] + self._gust[1], w[2])
