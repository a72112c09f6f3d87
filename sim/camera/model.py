"""Pinhole camera, gimbal mount and projection.

Frames: the camera frame is OpenCV's (x right, y down, z along the optical axis); the
body frame is FRD; the navigation frame is local NED. ``R_nc`` takes camera vectors to
NED (as in :class:`navfuse.records.CameraPose`).

Mount: at gimbal pitch 0 the camera looks straight down (nadir) with the top of the
image towards the nose; a pitch θ (from nadir, towards the nose) tilts the optical axis
forward, so θ = 90° would look at the horizon. An optional gimbal yaw turns the camera
about the body's down axis (positive towards the right wing). A *stabilised* gimbal
keeps the camera level (it follows the airframe's heading only); an unstabilised one is
rigidly fixed to the airframe.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from navfuse.records import CameraIntrinsics, CameraPose


class CameraConfig(BaseModel):
    """Camera and gimbal parameters (degrees only here, at the boundary)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width: int = Field(256, ge=8)
    height: int = Field(256, ge=8)
    hfov_deg: float = Field(60.0, gt=1.0, lt=170.0)
    gimbal_pitch_deg: float = Field(0.0, ge=0.0, le=80.0)
    gimbal_yaw_deg: float = 0.0
    stabilized: bool = True
    lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def intrinsics(self) -> CameraIntrinsics:
        return intrinsics_from_fov(self.width, self.height, np.radians(self.hfov_deg))


def intrinsics_from_fov(width: int, height: int, hfov_rad: float) -> CameraIntrinsics:
    """Square-pixel intrinsics with the principal point at the image centre.

    Pixel centres are at integer coordinates (OpenCV), so the centre is ((w−1)/2, (h−1)/2).
    """
    fx = (width / 2.0) / np.tan(hfov_rad / 2.0)
    return CameraIntrinsics(width, height, float(fx), float(fx), (width - 1) / 2.0, (height - 1) / 2.0)


def quat_to_rot(q_wxyz) -> np.ndarray:
    """Unit quaternion (w, x, y, z) → 3×3 rotation matrix."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_rot(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Z-Y-X (yaw, pitch, roll) Euler angles in rad → R_nb."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    r_x = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    r_y = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return rot_z(yaw) @ r_y @ r_x


def yaw_of(R_nb: np.ndarray) -> float:
    """Heading (rad) of the body x axis in the NED frame."""
    return float(np.arctan2(R_nb[1, 0], R_nb[0, 0]))


def R_bc_mount(gimbal_pitch_rad: float, gimbal_yaw_rad: float = 0.0) -> np.ndarray:
    """Camera → body rotation of the gimbal (columns: camera x, y, z in body FRD)."""
    s, c = np.sin(gimbal_pitch_rad), np.cos(gimbal_pitch_rad)
    x_c = np.array([0.0, 1.0, 0.0])  # image right = right wing
    y_c = np.array([-c, 0.0, s])  # image down = aft at nadir, down at the horizon
    z_c = np.array([s, 0.0, c])  # optical axis: down at nadir, forward at the horizon
    return rot_z(gimbal_yaw_rad) @ np.stack([x_c, y_c, z_c], axis=1)


def camera_pose(p_ned, q_nb, config: CameraConfig, t: float = 0.0) -> CameraPose:
    """Camera pose from the airframe's position (m, NED) and attitude ``q_nb`` (w, x, y, z)."""
    R_nb = quat_to_rot(q_nb)
    R_mount_n = rot_z(yaw_of(R_nb)) if config.stabilized else R_nb
    R_nc = R_mount_n @ R_bc_mount(np.radians(config.gimbal_pitch_deg), np.radians(config.gimbal_yaw_deg))
    p_cam = np.asarray(p_ned, dtype=float) + R_nb @ np.asarray(config.lever_arm_b_m, dtype=float)
    return CameraPose(float(t), p_cam, R_nc, config.intrinsics())


def camera_pose_from_truth(truth_sample, config: CameraConfig) -> CameraPose:
    """Camera pose at the exposure of one ``TRUTH_DTYPE`` sample (flight truth)."""
    return camera_pose(truth_sample["p_ned"], truth_sample["q_nb"], config, float(truth_sample["t"]))


def camera_pose_at(truth: np.ndarray, t_exposure: float, config: CameraConfig) -> CameraPose:
    """Camera pose at ``t_exposure`` from a truth stream: position interpolated linearly,
    attitude from the nearest sample (truth runs at the IMU rate)."""
    t = truth["t"]
    if not t[0] <= t_exposure <= t[-1]:
        raise ValueError(f"exposure time {t_exposure} s is outside the truth stream [{t[0]}, {t[-1]}] s")
    p = np.stack([np.interp(t_exposure, t, truth["p_ned"][:, k]) for k in range(3)])
    k = int(np.argmin(np.abs(t - t_exposure)))
    return camera_pose(p, truth["q_nb"][k], config, t_exposure)


def look_at_pose(target_ne, altitude_m: float, pitch_rad: float, heading_rad: float, intrinsics: CameraIntrinsics,
                 ground_d_m: float = 0.0, t: float = 0.0) -> CameraPose:
    """A level-gimbal camera at ``altitude_m`` above the plane ``d = ground_d_m`` whose optical
    axis hits the ground at ``target_ne`` (m), tilted ``pitch_rad`` from nadir, facing ``heading_rad``."""
    R_nc = rot_z(heading_rad) @ R_bc_mount(pitch_rad)
    back = altitude_m * np.tan(pitch_rad)
    p = np.array([target_ne[0] - back * np.cos(heading_rad), target_ne[1] - back * np.sin(heading_rad), ground_d_m - altitude_m])
    return CameraPose(float(t), p, R_nc, intrinsics)


def project(pose: CameraPose, p_ned) -> tuple[np.ndarray, np.ndarray]:
    """Project NED points ``[..., 3]`` → pixel (u, v) ``[..., 2]`` and depth along the optical axis (m)."""
    p_c = (np.asarray(p_ned, dtype=float) - pose.p_ned) @ pose.R_nc  # R_cn @ (p - c), row-wise
    z = p_c[..., 2]
    k = pose.intrinsics
    u = k.fx * p_c[..., 0] / z + k.cx
    v = k.fy * p_c[..., 1] / z + k.cy
    return np.stack([u, v], axis=-1), z


def pixel_rays_ned(pose: CameraPose, u=None, v=None) -> np.ndarray:
    """Ray directions in NED with unit *optical-axis* component (p = c + depth·ray), ``[H, W, 3]``
    for every pixel centre, or for the given pixel coordinates."""
    k = pose.intrinsics
    if u is None:
        v, u = np.mgrid[0 : k.height, 0 : k.width].astype(float)
    rays_c = np.stack([(np.asarray(u) - k.cx) / k.fx, (np.asarray(v) - k.cy) / k.fy, np.ones_like(np.asarray(u, dtype=float))], axis=-1)
    return rays_c @ pose.R_nc.T


def pose_to_json(pose: CameraPose, h_agl_m: float | None = None) -> dict:
    """Camera pose as plain JSON (m, deg): p_ned, R_nc, intrinsics, AGL, pitch from nadir, heading."""
    axis = pose.R_nc[:, 2]
    pitch_from_nadir = float(np.degrees(np.arccos(np.clip(axis[2], -1, 1))))
    up_in_image = -pose.R_nc[:, 1]  # image-up direction in NED
    heading = float(np.degrees(np.arctan2(up_in_image[1], up_in_image[0]))) % 360.0
    k = pose.intrinsics
    return {
        "time_s": pose.t,
        "p_ned_m": [float(x) for x in pose.p_ned],
        "R_nc": pose.R_nc.tolist(),
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height},
        "altitude_agl_m": h_agl_m,
        "pitch_from_nadir_deg": pitch_from_nadir,
        "heading_deg": heading,
    }
