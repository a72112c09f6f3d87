"""Airframe controllers: how each airframe is started in the air and flown along a route.

* ``c172x``: JSBSim's bundled C172 with an autopilot (``ap/heading_setpoint`` deg true,
  ``ap/altitude_setpoint`` ft *AGL*). The bundled XML declares ``ap/airspeed_hold`` but
  implements no airspeed channel, so airspeed is held here by a PI loop on throttle.
* ``F450``: JSBSim's bundled 1.4 kg quadrotor, which ships only a body-rate PID loop
  (``fcs/{aileron,elevator,rudder}-cmd-norm`` → 0.75 rad/s per unit). The position,
  velocity and attitude loops are written here, cascaded as in PX4's multicopter
  controller: position P (vertical; horizontal via L1 + approach speed) → velocity PI
  → acceleration → thrust vector and attitude → attitude P (per Euler angle) → body
  rates, all at 50 Hz; the bundled rate loop runs in JSBSim every step. The bundled
  yaw-rate loop reads ``sensor/imu/gyroZ_rps``, which no file provides: it is fed here.
  Thrust is taken ∝ throttle² around the measured hover throttle 0.42.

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
K_TURN_THROTTLE = 1.0  # measured on the default loop: AGL 179–217 m → 185–215 m, rms 7.7 → 6.6 m
MAX_HEADING_ERROR_DEG = 30.0  # the bundled heading hold clips its error at ±30° too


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
        self.max_heading_error_rad = math.radians(MAX_HEADING_ERROR_DEG)
        self._speed_integral = 0.0
        self.kp_throttle = 0.03  # per m/s
        self.ki_throttle = 0.005  # per m
        self.k_turn_throttle = K_TURN_THROTTLE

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
        limit = self.max_heading_error_rad
        heading_cmd = psi + max(min(wrap_angle(course_cmd - course_now), limit), -limit)
        fdm["ap/heading_setpoint"] = math.degrees(heading_cmd) % 360.0
        speed_error = self.speed_mps - fdm["velocities/vt-fps"] * FT_M
        self._speed_integral = float(np.clip(self._speed_integral + speed_error * self.control_period_s, -20.0, 20.0))
        throttle = self.throttle_trim + self.kp_throttle * speed_error + self.ki_throttle * self._speed_integral
        # Banked, the wing needs 1/cos φ more lift: add the power for it before the altitude sags.
        throttle += self.k_turn_throttle * (1.0 / max(math.cos(fdm["attitude/phi-rad"]), 0.5) - 1.0)
        fdm["fcs/throttle-cmd-norm"] = float(np.clip(throttle, 0.0, 1.0))


class F450Controller:
    """PX4-style cascade for the F450: position P → velocity PI → thrust vector → attitude P → rates."""

    airframe = "F450"
    default_lookahead_m = 20.0
    default_acceptance_radius_m = 2.0
    switch_on_pass = False
    # Whole cascade at 50 Hz (PX4 runs position/velocity at ~50 Hz); the rate loop is JSBSim's, every step.
    # Measured: at 100 Hz the attitude loop gave the same altitude (±0.34 m) and waypoint (1.96 m) errors.
    control_period_s = 0.02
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
        self.kp_att = (6.5, 6.5, 2.8)  # 1/s (PX4 MC_ROLL_P, MC_PITCH_P, MC_YAW_P)
        self.max_speed_z_mps = 3.0
        self.approach_decel_mps2 = 3.0
        self._vel_integral = [0.0, 0.0, 0.0]
        self._yaw_cmd = 0.0
        self._v_cmd: tuple[float, float, float] | None = None
        self._acc_cmd: list[float] | None = None
        self._cycles = 0
        self._acc_h_max = GRAVITY_MPS2 * math.tan(self.max_tilt_rad)
        self.guidance_every = 1  # guidance + velocity loop every control cycle (50 Hz, the navigation rate)

    def start(self, fdm) -> None:
        fdm.run_ic()
        fdm["propulsion/set-running"] = -1
        fdm["fcs/ScasEngage"] = 1
        fdm["fcs/throttle-cmd-norm"] = self.hover_throttle
        self._yaw_cmd = fdm["attitude/psi-rad"]
        node = fdm.get_property_manager().get_node
        self._get_attitude = [node(f"attitude/{a}-rad").get_double_value for a in ("phi", "theta", "psi")]
        self._get_r = node("velocities/ri-rad_sec").get_double_value
        self._set_commands = [
            node(name).set_double_value
            for name in (
                "fcs/aileron-cmd-norm",
                "fcs/elevator-cmd-norm",
                "fcs/rudder-cmd-norm",
                "fcs/throttle-cmd-norm",
                "sensor/imu/gyroZ_rps",
            )
        ]

    def velocity_command(self, p_ned, guidance: WaypointGuidance, h_agl_m: float) -> tuple[float, float, float]:
        """NED velocity setpoint (m/s): along the L1 direction, slowing to pass the waypoint accurately."""
        p_ne = (float(p_ned[0]), float(p_ned[1]))
        l1 = guidance.l1_point(p_ne)
        dn, de = l1[0] - p_ne[0], l1[1] - p_ne[1]
        dist_l1 = math.hypot(dn, de)
        dist_target = guidance.distance_to_target(p_ne)
        approach = math.sqrt(2.0 * self.approach_decel_mps2 * dist_target) + 0.5
        speed = min(self.speed_mps, approach) if not guidance.progress.finished else 0.0
        vn, ve = (dn / dist_l1 * speed, de / dist_l1 * speed) if dist_l1 > 1e-3 else (0.0, 0.0)
        vz = _clip(self.kp_pos_z * (h_agl_m - self.altitude_agl_m), self.max_speed_z_mps)
        return vn, ve, vz

    def control(self, fdm, p_ned, v_ned, guidance: WaypointGuidance, h_agl_m: float) -> None:
        """One 100 Hz cycle: attitude loop every cycle; guidance and velocity loop every ``guidance_every``.

        Scalar Python on purpose: it runs inside the stepping loop.
        """
        self._cycles += 1
        if self._acc_cmd is None or self._cycles % self.guidance_every == 0:
            self._v_cmd = self.velocity_command(p_ned, guidance, h_agl_m)
            self._acc_cmd = self._velocity_loop(self._v_cmd, v_ned, self.control_period_s * self.guidance_every)
        rates, lift_mps2 = self._attitude_loop(fdm, self._acc_cmd)
        throttle = self.hover_throttle * math.sqrt(lift_mps2 / GRAVITY_MPS2)  # thrust ∝ throttle² (propeller)
        self._apply(fdm, rates, throttle)

    def _velocity_loop(self, v_cmd, v_ned, dt: float) -> list[float]:
        """Velocity PI → NED acceleration setpoint (m/s²), horizontal part limited by the tilt limit."""
        vi = self._vel_integral
        err_n, err_e, err_d = v_cmd[0] - float(v_ned[0]), v_cmd[1] - float(v_ned[1]), v_cmd[2] - float(v_ned[2])
        vi[0] = min(max(vi[0] + err_n * dt, -5.0), 5.0)
        vi[1] = min(max(vi[1] + err_e * dt, -5.0), 5.0)
        vi[2] = min(max(vi[2] + err_d * dt, -5.0), 5.0)
        kp, ki = self.kp_vel_xy, self.ki_vel_xy
        acc = [kp * err_n + ki * vi[0], kp * err_e + ki * vi[1], self.kp_vel_z * err_d + self.ki_vel_z * vi[2]]
        acc_h = math.hypot(acc[0], acc[1])
        if acc_h > self._acc_h_max:
            acc[0] *= self._acc_h_max / acc_h
            acc[1] *= self._acc_h_max / acc_h
        if math.hypot(v_cmd[0], v_cmd[1]) > 2.0:  # face the direction of travel, as a camera-carrying multirotor would
            self._yaw_cmd = math.atan2(v_cmd[1], v_cmd[0])
        return acc

    def _attitude_loop(self, fdm, acc) -> tuple[tuple[float, float, float], float]:
        """Thrust vector for the NED acceleration ``acc`` → attitude setpoint → body-rate setpoint (rad/s).

        The specific force needed is ``a − g``; the body −z axis is pointed along it with
        the commanded yaw. Attitude errors are taken per Euler angle (tilt ≤ 35° here) and
        turned into body rates through the Euler kinematics.
        """
        phi, theta, psi = (get() for get in self._get_attitude)
        cy, sy = math.cos(self._yaw_cmd), math.sin(self._yaw_cmd)
        a_fwd = cy * acc[0] + sy * acc[1]
        a_right = -sy * acc[0] + cy * acc[1]
        up = GRAVITY_MPS2 - acc[2]  # −f_z in the heading frame
        theta_cmd = math.atan2(-a_fwd, up)
        phi_cmd = math.atan2(a_right, math.hypot(a_fwd, up))
        kr, kq, ky = self.kp_att
        phi_dot = kr * (phi_cmd - phi)
        theta_dot = kq * (theta_cmd - theta)
        psi_dot = ky * wrap_angle(self._yaw_cmd - psi)
        sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        lim = self.max_rate_rad_s
        p = min(max(phi_dot - st * psi_dot, -lim), lim)
        q = min(max(cf * theta_dot + sf * ct * psi_dot, -lim), lim)
        r = min(max(-sf * theta_dot + cf * ct * psi_dot, -lim), lim)
        lift = math.sqrt(a_fwd * a_fwd + a_right * a_right + up * up)
        return (p, q, r), lift

    def _apply(self, fdm, rates, throttle: float) -> None:
        g = self.rate_gain_rad_s_per_unit
        set_aileron, set_elevator, set_rudder, set_throttle, set_gyro_z = self._set_commands
        set_aileron(min(max(rates[0] / g, -1.0), 1.0))
        set_elevator(min(max(rates[1] / g, -1.0), 1.0))
        set_rudder(min(max(rates[2] / g, -1.0), 1.0))
        set_throttle(min(max(throttle, 0.0), 1.0))
        # The bundled yaw-rate loop reads a gyro property no file provides; feed it the body rate.
        set_gyro_z(self._get_r())


def _clip(x: float, limit: float) -> float:
    return min(max(x, -limit), limit)


CONTROLLERS = {"c172x": C172xController, "F450": F450Controller}
