"""Orthorectification: warp a frame to a north-up ground view through the ground plane.

A navigation system knows (roughly) its altitude and attitude. Through the plane
``d = ground_d_m`` (NED), a ground-window pixel (col, row) maps to the image pixel
``x ~ K·R_cn·(P(col, row) − c)`` — a homography. The pose used can carry an error (the
estimator's, not the truth), given as :class:`PoseError`; at 200 m a 1° attitude error
moves the ground view by about 3.5 m. Buildings and trees are not on the plane: their
roofs come out displaced (that is the parallax CVGL must live with).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navfuse.records import CameraPose
from sim.world.georef import GroundWindow


@dataclass(frozen=True)
class PoseError:
    """Error of the pose used for the warp: position ``dp_ned_m`` (m) and a small
    rotation vector ``dtheta_ned_rad`` (rad, NED): R_used = Exp(δθ)·R_true."""

    dp_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dtheta_ned_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def apply(self, pose: CameraPose) -> CameraPose:
        from scipy.spatial.transform import Rotation

        R_err = Rotation.from_rotvec(np.asarray(self.dtheta_ned_rad, dtype=float)).as_matrix()
        return CameraPose(pose.t, pose.p_ned + np.asarray(self.dp_ned_m, dtype=float), R_err @ pose.R_nc, pose.intrinsics)


def ground_homography(pose: CameraPose, window: GroundWindow, ground_d_m: float = 0.0) -> np.ndarray:
    """3×3 homography from ``window`` pixels (col, row, 1) to image pixels (u, v, 1)."""
    g = window.gsd_m
    c = pose.p_ned
    ground_from_pixel = np.array(
        [
            [0.0, -g, window.north_max_m - 0.5 * g - c[0]],
            [g, 0.0, window.east_min_m + 0.5 * g - c[1]],
            [0.0, 0.0, ground_d_m - c[2]],
        ]
    )
    return pose.intrinsics.K @ pose.R_nc.T @ ground_from_pixel


def orthorectify(image: np.ndarray, pose: CameraPose, window: GroundWindow, ground_d_m: float = 0.0,
                 pose_error: PoseError | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Warp ``image`` taken from ``pose`` onto ``window``; returns (ortho, valid mask).

    ``pose_error`` perturbs the pose the warp uses (the image stays what the true pose
    saw). Pixels whose ground point lies outside the frame or behind the camera are
    invalid (0).
    """
    import cv2

    used = pose_error.apply(pose) if pose_error is not None else pose
    H = ground_homography(used, window, ground_d_m)
    k = pose.intrinsics
    ortho = cv2.warpPerspective(image, H, (window.width, window.height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    cols, rows = np.meshgrid(np.arange(window.width), np.arange(window.height))
    x = np.stack([cols, rows, np.ones_like(cols)], axis=-1).reshape(-1, 3) @ H.T
    w = x[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = x[:, 0] / w
        v = x[:, 1] / w
    valid = (w > 0) & (u >= -0.5) & (u <= k.width - 0.5) & (v >= -0.5) & (v <= k.height - 0.5)
    valid = valid.reshape(window.height, window.width)
    ortho[~valid] = 0
    return ortho, valid
