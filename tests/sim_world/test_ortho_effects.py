"""Orthorectification warp and exposure effects."""

import numpy as np
import pytest

from navfuse.records import CameraIntrinsics
from sim.camera.effects import ExposureConfig, add_noise, apply_exposure, jpeg, motion_blur, motion_blur_vector_px, vignette
from sim.camera.model import intrinsics_from_fov, look_at_pose
from sim.camera.ortho import PoseError, orthorectify
from sim.camera.render import Terrain, render, view_window
from sim.world.array_source import ArraySource
from sim.world.georef import GroundWindow


def _textured_ground(origin):
    win = GroundWindow.centred(origin, 0.0, 0.0, 800.0, 0.5)
    rng = np.random.default_rng(0)
    import cv2

    noise = rng.uniform(0, 255, (win.height // 16, win.width // 16, 3)).astype(np.uint8)
    rgb = cv2.resize(noise, (win.width, win.height), interpolation=cv2.INTER_CUBIC)
    return ArraySource(win, rgb)


def _nadir_frame(source, origin):
    k = intrinsics_from_fov(256, 256, np.radians(60))
    pose = look_at_pose((0.0, 0.0), 200.0, 0.0, np.radians(35), k)
    frame = render(Terrain(source.read(view_window(pose, origin, 0.5, max_range_m=400))), pose)
    return frame, pose


def test_ortho_warp_with_true_pose_reproduces_the_ground(origin):
    source = _textured_ground(origin)
    frame, pose = _nadir_frame(source, origin)
    win = GroundWindow.centred(origin, 0.0, 0.0, 160.0, 1.0)
    ortho, valid = orthorectify(frame.rgb, pose, win)
    truth = source.read(win).rgb
    assert valid.mean() > 0.95
    assert np.mean(np.abs(ortho[valid].astype(float) - truth[valid].astype(float))) < 6.0


def test_one_degree_attitude_error_shifts_ground_view_by_3_5_m_at_200_m(origin):
    import cv2

    source = _textured_ground(origin)
    frame, pose = _nadir_frame(source, origin)
    win = GroundWindow.centred(origin, 0.0, 0.0, 128.0, 0.5)
    exact, _ = orthorectify(frame.rgb, pose, win)
    tilted, _ = orthorectify(frame.rgb, pose, win, pose_error=PoseError(dtheta_ned_rad=(np.radians(1.0), 0.0, 0.0)))
    a = exact[..., 1].astype(np.float64)
    b = tilted[..., 1].astype(np.float64)
    hann = cv2.createHanningWindow(a.shape[::-1], cv2.CV_64F)
    (dx, dy), _ = cv2.phaseCorrelate(a - a.mean(), b - b.mean(), hann)
    shift_m = np.hypot(dx, dy) * win.gsd_m
    assert shift_m == pytest.approx(200.0 * np.tan(np.radians(1.0)), abs=0.3)


K = CameraIntrinsics(128, 128, 110.0, 110.0, 63.5, 63.5)


def test_motion_blur_length_follows_body_rate_and_exposure():
    blur = motion_blur_vector_px(np.array([0.0, 2.0, 0.0]), 0.01, K)
    assert blur == pytest.approx([2.2, 0.0])
    img = np.zeros((31, 31, 3), np.uint8)
    img[15, 15] = 255
    out = motion_blur(img, np.array([8.0, 0.0]))
    lit_cols = np.nonzero(out[15, :, 0] > 0)[0]
    assert 8 <= lit_cols.max() - lit_cols.min() + 1 <= 10  # a line ~8 px long
    assert np.all(out[:14, :, 0] == 0)  # horizontal only


def test_vignetting_follows_cos4_at_the_corner():
    img = np.full((128, 128, 3), 200, np.uint8)
    out = vignette(img, K, 1.0)
    tan2 = 2 * (63.5 / 110.0) ** 2
    assert out[0, 0, 0] == pytest.approx(200.0 / (1 + tan2) ** 2, abs=1.0)
    assert out[64, 64, 0] >= 199


def test_noise_has_the_configured_spread_and_is_seeded():
    img = np.full((200, 200, 3), 100, np.uint8)
    a = add_noise(img, np.random.default_rng(9), 2.0, 0.1)
    b = add_noise(img, np.random.default_rng(9), 2.0, 0.1)
    assert np.array_equal(a, b)
    assert np.std(a.astype(float)) == pytest.approx(np.sqrt(4.0 + 10.0), rel=0.05)


def test_jpeg_changes_pixels_but_keeps_the_picture():
    rng = np.random.default_rng(3)
    import cv2

    img = cv2.resize(rng.uniform(0, 255, (16, 16, 3)).astype(np.uint8), (128, 128), interpolation=cv2.INTER_CUBIC)
    out = jpeg(img, 60)
    diff = out.astype(float) - img.astype(float)
    psnr = 10 * np.log10(255.0**2 / np.mean(diff**2))
    assert np.any(diff != 0)
    assert psnr > 30.0


def test_apply_exposure_runs_all_effects_in_order():
    img = np.full((128, 128, 3), 150, np.uint8)
    out = apply_exposure(img, K, np.array([0.5, 0.5, 0.0]), ExposureConfig(), np.random.default_rng(1))
    assert out.shape == img.shape and out.dtype == np.uint8
    assert out[0, 0].mean() < out[64, 64].mean()  # vignetting survived
