"""The onboard camera: pinhole model and gimbal mount, height-field renderer, exposure
effects, and the orthorectification warp.
"""

from sim.camera.model import CameraConfig, camera_pose, camera_pose_at, camera_pose_from_truth, intrinsics_from_fov, look_at_pose, project

__all__ = ["CameraConfig", "camera_pose", "camera_pose_at", "camera_pose_from_truth", "intrinsics_from_fov", "look_at_pose", "project"]
