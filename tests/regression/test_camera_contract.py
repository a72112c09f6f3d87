"""Camera effects, pose export and sun direction against values written down by hand.

Found by mutation testing (``benchmarks/mutation.py --modules sim/camera --sample 120``): the
motion-blur kernel's extent and symmetry, the noise's clip at 255, the JPEG quality, the pose
JSON's heading and the sun vector were pinned by no selected test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest


def test_motion_blur_spreads_a_point_over_its_length_symmetrically_and_keeps_its_energy():
    """A 4 px horizontal blur of one bright pixel: a 5-px kernel centred on it — the row of the
    pixel holds everything, symmetric about the pixel, and nothing beyond ±2 px."""
    from sim.camera.effects import motion_blur

    image = np.zeros((21, 21, 3), np.float32)
    image[10, 10] = 1000.0
    out = motion_blur(image, np.array([4.0, 0.0]))[..., 0]
    assert out.sum() == pytest.approx(1000.0, rel=1e-5)
    assert out[10].sum() == pytest.approx(1000.0, rel=1e-5)  # all in the pixel's row
    row = out[10]
    assert row[:8].sum() == 0.0 and row[13:].sum() == 0.0  # nothing beyond ±2 px
    assert row[8:13] == pytest.approx(row[8:13][::-1], abs=1e-3)  # symmetric about column 10
    assert min(row[8:13]) > 0.0  # every pixel of the 5-px line is reached, the ends included


def test_noise_is_clipped_at_255_and_never_wraps():
    """Mean 254, read noise σ 50 DN: half the draws exceed 255 and must clip to 255, not wrap to
    small values; values below 150 need a −2.08σ draw (1.9 %)."""
    from sim.camera.effects import add_noise

    out = add_noise(np.full((100, 100, 3), 254, np.uint8), np.random.default_rng(0), 50.0, 0.0)
    assert (out == 255).mean() > 0.4
    assert (out < 150).mean() < 0.05


def test_jpeg_quality_is_the_one_given():
    """Quality 5 loses far more of a smooth image than quality 95."""
    import cv2

    from sim.camera.effects import jpeg

    noise = np.random.default_rng(1).uniform(0, 255, (64, 64, 3)).astype(np.float32)
    image = np.clip(cv2.GaussianBlur(noise, (0, 0), 2.0) * 3.0 - 255.0, 0, 255).astype(np.uint8)
    err = {q: float(np.abs(jpeg(image, q).astype(float) - image).mean()) for q in (5, 95)}
    assert err[5] > 3.0 * err[95]


def test_pose_json_gives_the_heading_and_pitch_of_the_camera():
    """Heading east, gimbal 30° from nadir: the optical axis is 30° from nadir and the image top
    (the nose) points east (90°); heading south-west: 225°."""
    from sim.camera.model import CameraConfig, camera_pose, pose_to_json

    def q_yaw(deg):
        return [math.cos(math.radians(deg) / 2), 0.0, 0.0, math.sin(math.radians(deg) / 2)]

    east = pose_to_json(camera_pose([1.0, 2.0, -100.0], q_yaw(90.0), CameraConfig(gimbal_pitch_deg=30.0)), 100.0)
    assert east["heading_deg"] == pytest.approx(90.0, abs=1e-9)
    assert east["pitch_from_nadir_deg"] == pytest.approx(30.0, abs=1e-9)
    assert east["p_ned_m"] == [1.0, 2.0, -100.0] and east["altitude_agl_m"] == 100.0
    assert np.asarray(east["R_nc"]).shape == (3, 3)
    sw = pose_to_json(camera_pose([0.0, 0.0, -100.0], q_yaw(-135.0), CameraConfig()))
    assert sw["heading_deg"] == pytest.approx(225.0, abs=1e-9) and sw["pitch_from_nadir_deg"] == pytest.approx(0.0, abs=1e-6)


def test_camera_pose_from_a_truth_sample_uses_its_position_attitude_and_time():
    """Truth heading east at (5, 6, −80) m, t 12.5 s, nadir camera: the optical axis is down and
    the image right (right wing) points south."""
    from navfuse.records import TRUTH_DTYPE
    from sim.camera.model import CameraConfig, camera_pose_from_truth

    row = np.zeros((), TRUTH_DTYPE)
    row["t"], row["p_ned"] = 12.5, (5.0, 6.0, -80.0)
    row["q_nb"] = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
    pose = camera_pose_from_truth(row, CameraConfig())
    assert pose.t == 12.5 and pose.p_ned.tolist() == [5.0, 6.0, -80.0]
    assert pose.R_nc[:, 0] == pytest.approx([-1.0, 0.0, 0.0], abs=1e-12)
    assert pose.R_nc[:, 2] == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)


def test_sun_vector_points_from_the_sun_to_the_ground():
    """Sun in the east (azimuth 90°, clockwise from north) 30° up: towards the sun is
    (0, cos 30°, −sin 30°) NED, so the light travels (0, −cos 30°, +sin 30°)."""
    from types import SimpleNamespace

    from sim.camera.render import sun_vector_ned

    v = sun_vector_ned(SimpleNamespace(sun_azimuth_deg=90.0, sun_elevation_deg=30.0))
    assert v == pytest.approx([0.0, -math.cos(math.radians(30.0)), math.sin(math.radians(30.0))], abs=1e-12)
    v = sun_vector_ned(SimpleNamespace(sun_azimuth_deg=180.0, sun_elevation_deg=60.0))
    assert v == pytest.approx([math.cos(math.radians(60.0)), 0.0, math.sin(math.radians(60.0))], abs=1e-12)
