"""Airframe controllers: how each airframe is started in the air and flown along a route.

* ``c172x``: JSBSim's bundled C172 with an autopilot (``ap/heading_setpoint`` deg true,
  ``ap/altitude_setpoint`` ft *AGL*). The bundled XML declares ``ap/airspeed_hold`` but
  implements no airspeed channel, so airspeed is held here by a PI loop on throttle.
* ``F450``: JSBSim's bundled 1.4 kg quadrotor, which ships only a body-rate PID loop
  (``fcs/{aileron,elevator,rudder}-cmd-norm`` → 0.75 rad/s per unit). The position,
  velocity and attitude loops are written here, cascaded as in PX4's multicopter
  controller: position P → velocity PID → acceleration → thrust vector and attitude
  → quaternion attitude P → body rates.

Controllers read position and velocity from the navigation source (truth or estimate);
attitude, body rates and airspeed come from the airframe's own autopilot sensors
(JSBSim's state), as on a real vehicle whose attitude loop never waits for the
navigation filter.
"""

from __future__ import annotations

import math

import numpy as np

from sim.flight.guidance import WaypointGuidance, wrap_angle
from sim.flight.jsbsim_fdm import FT_M

GRAVITY_MPS2 = 9.80665


class C172xController:
    """Lateral L1 course → ``ap/heading_setpoint``; altitude → ``ap/altitude_setpoint``; airspeed PI → throttle."""

    airframe = "c172x"
    default_lookahead_m = 250.0
    default_acceptance_radius_m = 150.0
    switch_on_pass = True
    control_period_s = 0.05
    navigation_period_s = 0.05

    def __init__(self, altitude_agl_m: float, speed_mps: float) -> None:
        self.altitude_agl_m = altitude_agl_m
        self.speed_mps = speed_mps
        self.throttle_trim = 0.6
        self._speed_integral = 0.0
        self.kp_throttle = 0.08  # per m/s
        self.ki_throttle = 0.02  # per m

    def start(self, fdm) -> None:
        """Engine running, trimmed at the initial conditions already set, autopilot on."""
        fdm.run_ic()
        fdm["propulsion/set-running"] = -1
        fdm["fcs/mixture-cmd-norm"] = 1.0
        fdm["fcs/throttle-cmd-norm"] = self.throttle_trim
        try:
            fdm.do_trim(1)
        except RuntimeError:
            fdm.run_ic()  # trim can fail in strong wind; the autopilot settles the aircraft instead
        self.throttle_trim = float(fdm["fcs/throttle-cmd-norm"])
        fdm["ap/altitude_setpoint"] = self.altitude_agl_m / FT_M
        fdm["ap/altitude_hold"] = 1
        fdm["ap/heading_setpoint"] = math.degrees(fdm["attitude/psi-rad"]) % 360.0
        fdm["ap/heading_hold"] = 1

    def control(self, fdm, p_ned: np.ndarray, v_ned: np.ndarray, guidance: WaypointGuidance, h_agl_m: float) -> None:
        course_cmd = guidance.course_command(p_ned[:2])
        speed_ground = math.hypot(v_ned[0], v_ned[1])
        psi = fdm["attitude/psi-rad"]
        # Heading setpoint = own heading + course error: flies the commanded course with the crab it needs.
        course_now = math.atan2(v_ned[1], v_ned[0]) if speed_ground > 1.0 else psi
        heading_cmd = psi + wrap_angle(course_cmd - course_now)
        fdm["ap/heading_setpoint"] = math.degrees(heading_cmd) % 360.0
        speed_error = self.speed_mps - fdm["velocities/vt-fps"] * FT_M
        self._speed_integral = float(np.clip(self._speed_integral + speed_error * self.control_period_s, -20.0, 20.0))
        throttle = self.throttle_trim + self.kp_throttle * speed_error + self.ki_throttle * self._speed_integral
        fdm["fcs/throttle-cmd-norm"] = float(np.clip(throttle, 0.0, 1.0))


class F450Controller:
    """PX4-style cascade for the F450: position P → velocity PID → thrust vector → attitude P → rates."""

    airframe = "F450"
    default_lookahead_m = 20.0
    default_acceptance_radius_m = 2.0
    switch_on_pass = False
    control_period_s = 0.005  # attitude loop every JSBSim step at 200 Hz
    navigation_period_s = 0.02  # position/velocity from the navigation source at 50 Hz

    hover_throttle = 0.42
    rate_gain_rad_s_per_unit = 0.75  # fcs/refRoll_rps = 0.75 × fcs/aileron-cmd-norm (FlightControl.xml)
    max_tilt_rad = math.radians(35.0)
    max_rate_rad_s = 1.5

    def __init__(self, altitude_agl_m: float, speed_mps: float) -> None:
        self.altitude_agl_m = altitude_agl_m
        self.speed_mps = speed_mps
        self.kp_pos_z = 1.0  # 1/s
        self.kp_vel_xy, self.ki_vel_xy = 1.8, 0.4  # 1/s, 1/s²
        self.kp_vel_z, self.ki_vel_z = 4.0, 2.0
        self.kp_att = np.array([6.5, 6.5, 2.8])  # 1/s (PX4 MC_ROLL_P, MC_PITCH_P, MC_YAW_P)
        self.max_speed_z_mps = 3.0
        self.approach_decel_mps2 = 3.0
        self._vel_integral = np.zeros(3)
        self._yaw_cmd = 0.0

    def start(self, fdm) -> None:
        fdm.run_ic()
        fdm["propulsion/set-running"] = -1
        fdm["fcs/ScasEngage"] = 1
        fdm["fcs/throttle-cmd-norm"] = self.hover_throttle
        self._yaw_cmd = fdm["attitude/psi-rad"]

    def velocity_command(self, p_ned: np.ndarray, guidance: WaypointGuidance, h_agl_m: float) -> np.ndarray:
        """NED velocity setpoint (m/s): along the L1 direction, slowing to pass the waypoint accurately."""
        p_ne = p_ned[:2]
        to_l1 = guidance.l1_point(p_ne) - p_ne
        dist_l1 = float(np.hypot(*to_l1))
        dist_target = guidance.distance_to_target(p_ne)
        approach = math.sqrt(2.0 * self.approach_decel_mps2 * dist_target) + 0.5
        speed = min(self.speed_mps, approach) if not guidance.progress.finished else 0.0
        v_ne = to_l1 / dist_l1 * speed if dist_l1 > 1e-3 else np.zeros(2)
        vz = float(np.clip(self.kp_pos_z * (h_agl_m - self.altitude_agl_m), -self.max_speed_z_mps, self.max_speed_z_mps))
        return np.array([v_ne[0], v_ne[1], vz])

    def control(self, fdm, p_ned, v_ned, guidance: WaypointGuidance, h_agl_m: float) -> None:
        dt = self.control_period_s
        v_cmd = self.velocity_command(p_ned, guidance, h_agl_m)
        v_err = v_cmd - v_ned
        kp = np.array([self.kp_vel_xy, self.kp_vel_xy, self.kp_vel_z])
        ki = np.array([self.ki_vel_xy, self.ki_vel_xy, self.ki_vel_z])
        self._vel_integral = np.clip(self._vel_integral + v_err * dt, -5.0, 5.0)
        acc_cmd = kp * v_err + ki * self._vel_integral
        acc_h_max = GRAVITY_MPS2 * math.tan(self.max_tilt_rad)
        acc_h = float(np.hypot(acc_cmd[0], acc_cmd[1]))
        if acc_h > acc_h_max:
            acc_cmd[:2] *= acc_h_max / acc_h
        # Thrust vector: specific force needed = a − g; the body −z axis points along it.
        f_cmd = acc_cmd - np.array([0.0, 0.0, GRAVITY_MPS2])
        f_norm = float(np.linalg.norm(f_cmd))
        speed_h = math.hypot(v_cmd[0], v_cmd[1])
        if speed_h > 2.0:  # face the direction of travel, as a camera-carrying multirotor would
            self._yaw_cmd = math.atan2(v_cmd[1], v_cmd[0])
        r_nb_cmd = _attitude_from_thrust(-f_cmd / f_norm, self._yaw_cmd)
        r_nb = _r_nb_from_fdm(fdm)
        rates = self._attitude_rates(r_nb, r_nb_cmd)
        throttle = self.hover_throttle * math.sqrt(f_norm / GRAVITY_MPS2)  # thrust ∝ throttle² (propeller)
        self._apply(fdm, rates, throttle)

    def _attitude_rates(self, r_nb: np.ndarray, r_nb_cmd: np.ndarray) -> np.ndarray:
        """Body rate setpoint (rad/s) from the attitude error rotation (small-angle vector form)."""
        r_err = r_nb.T @ r_nb_cmd  # body → commanded body
        angle_axis = 0.5 * np.array([r_err[2, 1] - r_err[1, 2], r_err[0, 2] - r_err[2, 0], r_err[1, 0] - r_err[0, 1]])
        return np.clip(self.kp_att * angle_axis, -self.max_rate_rad_s, self.max_rate_rad_s)

    def _apply(self, fdm, rates: np.ndarray, throttle: float) -> None:
        g = self.rate_gain_rad_s_per_unit
        fdm["fcs/aileron-cmd-norm"] = float(np.clip(rates[0] / g, -1.0, 1.0))
        fdm["fcs/elevator-cmd-norm"] = float(np.clip(rates[1] / g, -1.0, 1.0))
        fdm["fcs/rudder-cmd-norm"] = float(np.clip(rates[2] / g, -1.0, 1.0))
        fdm["fcs/throttle-cmd-norm"] = float(np.clip(throttle, 0.0, 1.0))
        # The bundled yaw-rate loop reads a gyro property no file provides; feed it the body rate.
        fdm["sensor/imu/gyroZ_rps"] = fdm["velocities/ri-rad_sec"]


def _attitude_from_thrust(z_b_ned: np.ndarray, yaw_rad: float) -> np.ndarray:
    """``R_nb`` whose body z axis is ``z_b_ned`` (unit, NED) and whose heading is ``yaw_rad``."""
    x_c = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    y_b = np.cross(z_b_ned, x_c)
    y_b /= np.linalg.norm(y_b)
    x_b = np.cross(y_b, z_b_ned)
    return np.column_stack([x_b, y_b, z_b_ned])


def _r_nb_from_fdm(fdm) -> np.ndarray:
    phi, theta, psi = fdm["attitude/phi-rad"], fdm["attitude/theta-rad"], fdm["attitude/psi-rad"]
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array(
        [
            [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
            [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
            [-st, sf * ct, cf * ct],
        ]
    )


CONTROLLERS = {"c172x": C172xController, "F450": F450Controller}
