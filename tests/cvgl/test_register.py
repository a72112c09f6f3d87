"""Registration alone: a frame rendered at a known pose, rectified with a known pose
error, registered against the satellite map around the estimate's prediction.

Expected values come from the geometry of the render, written down here: the camera is
placed by ``look_at_pose`` so that its optical axis meets the ground (d = 0, the
procedural city's ground) at ``TARGET``; the estimate's yaw is off by ``YAW_ERR``, so
the registration's rotation must be −YAW_ERR (true yaw = estimated yaw + rotation).
"""

from __future__ import annotations

import numpy as np
import pytest

TARGET = (-640.0, -760.0)  # m, NE: the true ground point on the optical axis
YAW_ERR = np.radians(2.5)


@pytest.fixture(scope="module")
def frame(city):
    from sim.camera.effects import ExposureConfig, apply_exposure
    from sim.camera.model import intrinsics_from_fov, look_at_pose
    from sim.camera.render import render_view

    k = intrinsics_from_fov(256, 256, np.radians(60.0))
    pose = look_at_pose(TARGET, 200.0, np.radians(12.0), np.radians(35.0), k)
    rendered = render_view(city, pose, "drone", gsd_m=1.0, max_range_m=700.0)
    rng = np.random.default_rng(3)
    rgb = apply_exposure(rendered.rgb, k, np.array([0.05, -0.05, 0.02]), ExposureConfig(), rng)
    return rgb, rendered.depth_m, pose


def _rectified(city, frame, pose_error, gsd=0.78125, size_m=128.0):
    from mgs2net.localize import centre_ground_point
    from sim.camera.ortho import orthorectify
    from sim.world.georef import GroundWindow

    rgb, _, pose = frame
    used = pose_error.apply(pose)
    predicted = centre_ground_point(used, 0.0)
    q_win = GroundWindow.centred(city.origin, predicted[0], predicted[1], size_m, gsd)
    ortho, valid = orthorectify(rgb, pose, q_win, 0.0, pose_error)
    m_win = GroundWindow.centred(city.origin, predicted[0], predicted[1], size_m + 2 * 64.0, gsd)
    sat = city.read(m_win, "satellite")
    return ortho, valid, q_win, predicted, sat.rgb, m_win


def test_known_pose_error_gives_ground_point_within_1m_and_heading_within_half_degree(city, frame):
    from mgs2net.register import register, to_grey
    from sim.camera.ortho import PoseError

    # yaw 2.5°, roll/pitch 0.3°/−0.2°, position (14, −9) m, height +3 m (1.5 %)
    error = PoseError((14.0, -9.0, -3.0), (np.radians(0.3), np.radians(-0.2), YAW_ERR))
    ortho, valid, q_win, predicted, sat, m_win = _rectified(city, frame, error)
    # the prediction is off by metres to tens of metres: the test is not trivial
    assert np.hypot(predicted[0] - TARGET[0], predicted[1] - TARGET[1]) > 10.0
    reg = register(to_grey(ortho), valid, to_grey(sat), q_win.gsd_m)
    qc, qr = q_win.ne_to_pixel(*predicted)
    mc, mr = reg.map_pixel(qc, qr)
    n, e = m_win.pixel_to_ne(mc, mr)
    assert np.hypot(n - TARGET[0], e - TARGET[1]) < 1.0
    assert abs(np.degrees(reg.rotation_rad + YAW_ERR)) < 0.5
    assert reg.ecc_converged
    assert reg.sharpness > 0.0


def test_rotation_sign_follows_the_yaw_error(city, frame):
    """The opposite yaw error gives the opposite rotation (a sign error would fail here)."""
    from mgs2net.register import register, to_grey
    from sim.camera.ortho import PoseError

    error = PoseError((0.0, 0.0, 0.0), (0.0, 0.0, -YAW_ERR))
    ortho, valid, q_win, _, sat, m_win = _rectified(city, frame, error)
    reg = register(to_grey(ortho), valid, to_grey(sat), q_win.gsd_m)
    assert abs(np.degrees(reg.rotation_rad - YAW_ERR)) < 0.5


def test_unusable_inputs_raise_a_clear_error():
    from mgs2net.register import RegistrationError, register

    rng = np.random.default_rng(0)
    query = rng.uniform(0, 1, (64, 64)).astype(np.float32)
    with pytest.raises(RegistrationError, match="valid"):
        register(query, np.zeros((64, 64), bool), rng.uniform(0, 1, (128, 128)).astype(np.float32), 1.0)
    with pytest.raises(RegistrationError, match="larger than the map"):
        register(query, np.ones((64, 64), bool), rng.uniform(0, 1, (32, 32)).astype(np.float32), 1.0)
    bad = query.copy()
    bad[3, 3] = np.nan
    with pytest.raises(RegistrationError, match="non-finite"):
        register(bad, np.ones((64, 64), bool), rng.uniform(0, 1, (128, 128)).astype(np.float32), 1.0)


def test_refining_from_a_coarse_registration_gives_the_full_registration(city, frame, monkeypatch):
    """The localiser sweeps every candidate coarsely, then refines the best from that sweep
    (``register(..., coarse=...)``): the same result as one full registration."""
    import mgs2net.register as R
    from mgs2net.register import register, to_grey
    from sim.camera.ortho import PoseError

    error = PoseError((6.0, 4.0, 0.0), (0.0, 0.0, YAW_ERR))
    ortho, valid, q_win, _, sat, _ = _rectified(city, frame, error)
    q, m = to_grey(ortho), to_grey(sat)
    full = register(q, valid, m, q_win.gsd_m)
    coarse = register(q, valid, m, q_win.gsd_m, coarse_only=True)
    assert coarse.coarse is not None and not coarse.ecc_converged
    sweeps = []
    real_sweep = R._sweep
    monkeypatch.setattr(R, "_sweep", lambda *a, **k: sweeps.append(len(a[2])) or real_sweep(*a, **k))
    refined = register(q, valid, m, q_win.gsd_m, coarse=coarse)
    assert len(sweeps) == 1  # the fine sweep only: the coarse one was not repeated
    assert refined.ecc_converged and np.array_equal(refined.A, full.A)
    assert (refined.score, refined.sweep_peak, refined.second_peak) == (full.score, full.sweep_peak, full.second_peak)
    np.testing.assert_array_equal(refined.cov_px, full.cov_px)
