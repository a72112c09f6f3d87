"""Directions and aggregation through the newer code, each against geometry written down here.

- Rectification with an estimated pose (``sim.camera.ortho``): a yaw error turns the ground
  view about the camera's nadir, a height error stretches it away from nadir, an oblique
  camera looking east puts the image centre 200·tan 30° east and the image right south.
- Registration (``mgs2net.register``): a query cut out of a map at a known offset and a known
  rotation gives that offset on the ground and the rotation's sign (true yaw = estimated yaw
  + rotation, north → east positive).
- The camera-model ground-point aid (``navfuse.aiding.ground_point`` in the ESKF): a map point
  seen north / east / to the right of where the level estimate predicts corrects pitch up /
  roll left / yaw right, by the amounts of a Kalman update worked out by hand.
- Campaign aggregation (``navfuse.campaign.summarize``): mean, worst and failure rate per
  parameter point of a table computed by hand.

Each test names the plausible bug it was checked against: the bug was injected into the
product code, the test seen failing, and the code restored.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.records import CameraIntrinsics, CameraPose, GeoOrigin

from .geodesy import meridian_radius, prime_vertical_radius

ORIGIN = GeoOrigin(60.17, 24.94, 20.0)
LAT0 = math.radians(ORIGIN.lat_deg)

# Nadir camera heading north, by hand: camera x (image right) = east, camera y (image down) =
# south, optical axis = down — the columns of R_nc.
R_NADIR_NORTH = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
K129 = CameraIntrinsics(129, 129, 100.0, 100.0, 64.0, 64.0)


def _spots(pixels, size=129):
    """A dark frame with 3×3 bright spots centred on the given (u, v) pixels."""
    image = np.zeros((size, size, 3), np.uint8)
    for u, v in pixels:
        image[v - 1:v + 2, u - 1:u + 2] = 255
    return image


def _spot_centroids_ne(ortho, window, n_spots):
    """North/east (m) of each bright blob of the rectified view, from the GroundWindow
    definition (top-left corner at north_max, east_min; pixel centres at +0.5), sorted by north."""
    import cv2

    mask = (ortho[..., 0] > 100).astype(np.uint8)
    count, labels = cv2.connectedComponents(mask)
    assert count - 1 == n_spots, f"expected {n_spots} spots, found {count - 1}"
    out = []
    for k in range(1, count):
        rows, cols = np.nonzero(labels == k)
        w = ortho[rows, cols, 0].astype(float)
        col, row = np.average(cols, weights=w), np.average(rows, weights=w)
        out.append((window.north_max_m - (row + 0.5) * window.gsd_m, window.east_min_m + (col + 0.5) * window.gsd_m))
    return sorted(out)


# ----------------------------------------------------------------------------- rectification with the estimated pose

def test_yaw_error_of_the_estimated_pose_turns_the_rectified_ground_about_nadir():
    """Nadir camera 200 m up, heading north (f = 100 px): a ground point 30 m north is seen at
    pixel (64, 64 − 100·30/200) = (64, 49). Rectified with an estimate yawed +10° (R_used =
    Rz(10°)·R_true), the warp sends that pixel's ray to bearing 10°: the spot lands at
    (30 cos 10°, 30 sin 10°) = (29.54, 5.21) m; the nadir spot stays at (0, 0).
    Verified failing with ``PoseError.apply`` using R_errᵀ (the spot then lands at −5.21 m east)."""
    from sim.camera.ortho import PoseError, orthorectify
    from sim.world.georef import GroundWindow

    pose = CameraPose(0.0, np.array([0.0, 0.0, -200.0]), R_NADIR_NORTH, K129)
    image = _spots([(64, 64), (64, 49)])
    window = GroundWindow.centred(ORIGIN, 15.0, 0.0, 60.0, 0.25)
    ortho, valid = orthorectify(image, pose, window, pose_error=PoseError(dtheta_ned_rad=(0.0, 0.0, math.radians(10.0))))
    assert valid.all()
    centre, ahead = _spot_centroids_ne(ortho, window, 2)
    assert centre == pytest.approx((0.0, 0.0), abs=0.15)
    assert ahead == pytest.approx((29.544, 5.209), abs=0.15)


def test_height_error_of_the_estimated_pose_stretches_the_ground_away_from_nadir():
    """The same frame rectified believing the camera 20 m higher (d = −220 m): the 30 m-north
    spot's ray meets the ground at 30·220/200 = 33 m north; nadir stays at 0.
    Verified failing with the position error subtracted in ``PoseError.apply`` (27 m)."""
    from sim.camera.ortho import PoseError, orthorectify
    from sim.world.georef import GroundWindow

    pose = CameraPose(0.0, np.array([0.0, 0.0, -200.0]), R_NADIR_NORTH, K129)
    image = _spots([(64, 64), (64, 49)])
    window = GroundWindow.centred(ORIGIN, 15.0, 0.0, 60.0, 0.25)
    ortho, _ = orthorectify(image, pose, window, pose_error=PoseError(dp_ned_m=(0.0, 0.0, -20.0)))
    centre, ahead = _spot_centroids_ne(ortho, window, 2)
    assert centre == pytest.approx((0.0, 0.0), abs=0.15)
    assert ahead == pytest.approx((33.0, 0.0), abs=0.15)


@pytest.mark.parametrize("heading", ["north", "east"])
def test_oblique_camera_rectifies_the_centre_ahead_and_image_right_to_the_right_wing(heading):
    """Camera 200 m up, tilted 30° from nadir towards the nose. By hand, heading north: optical
    axis (sin 30°, 0, cos 30°), image right = right wing = east (0, 1, 0), image down = axis × right
    = (−cos 30°, 0, sin 30°); heading east: axis (0, sin 30°, cos 30°), right = south (−1, 0, 0),
    down = (0, −cos 30°, sin 30°). The centre pixel meets the ground 200·tan 30° = 115.47 m ahead;
    the pixel 20 px right of it (ray (0.2, 0, 1) in the camera) at 200/cos 30° = 230.94 m along the
    axis, 0.2·230.94 = 46.19 m towards the right wing. Verified failing (heading north; R_nc
    heading east is symmetric) with ``ground_homography`` using R_nc instead of R_ncᵀ."""
    from sim.camera.ortho import orthorectify
    from sim.world.georef import GroundWindow

    s, c = math.sin(math.radians(30.0)), math.cos(math.radians(30.0))
    ahead, side = 200.0 * math.tan(math.radians(30.0)), 0.2 * 200.0 / c
    if heading == "north":
        R_nc = np.array([[0.0, -c, s], [1.0, 0.0, 0.0], [0.0, s, c]])  # columns: right, down, axis
        centre_ne, right_ne = (ahead, 0.0), (ahead, side)
    else:
        R_nc = np.array([[-1.0, 0.0, 0.0], [0.0, -c, s], [0.0, s, c]])
        centre_ne, right_ne = (0.0, ahead), (-side, ahead)
    pose = CameraPose(0.0, np.array([0.0, 0.0, -200.0]), R_nc, K129)
    image = _spots([(64, 64), (84, 64)])
    mid = ((centre_ne[0] + right_ne[0]) / 2, (centre_ne[1] + right_ne[1]) / 2)
    window = GroundWindow.centred(ORIGIN, mid[0], mid[1], 100.0, 0.5)
    ortho, _ = orthorectify(image, pose, window)
    spots = _spot_centroids_ne(ortho, window, 2)
    np.testing.assert_allclose(spots, sorted([centre_ne, right_ne]), atol=0.6)


# ----------------------------------------------------------------------------- registration

def _texture(shape, seed):
    """Smooth random texture in [0, 1] (Gaussian-blurred noise, σ 2 px)."""
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0.0, 1.0, shape).astype(np.float32), (0, 0), 2.0)
    return (img - img.min()) / (img.max() - img.min())


def _query_from_map(map_grey, centre_colrow, angle_deg, size=128):
    """The query a rectified frame would be: ``size``² pixels whose centre is the map pixel
    ``centre_colrow`` and whose "up" axis points at map bearing ``angle_deg`` (north → east).
    By hand: query pixel (c, r) → map pixel centre + R·(c − 63.5, r − 63.5), R = [[cos, −sin],
    [sin, cos]] in (col = east, row = south): R sends the query's up (0, −1) to (sin, −cos)."""
    import cv2

    a = math.radians(angle_deg)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    half = (size - 1) / 2.0
    A = np.hstack([R, (np.asarray(centre_colrow, float) - R @ [half, half])[:, None]])
    return cv2.warpAffine(map_grey, A.astype(np.float32), (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)


@pytest.mark.parametrize("angle_deg", [3.3, -3.3])
def test_registration_of_a_shifted_rotated_query_gives_the_ground_offset_and_heading_sign(angle_deg):
    """Map: 160 m at 0.5 m/px centred on the estimate's prediction (north_max 80 m, east_min
    −80 m). The query is the ground around map pixel (col 170, row 140): by the window
    definition north = 80 − 140.5·0.5 = 9.75 m, east = −80 + 170.5·0.5 = 5.25 m from the
    prediction. Its up axis points at bearing ``angle_deg``: the estimate's heading is that much
    short, so the rotation (true − estimated yaw) is +``angle_deg``. Verified failing with
    ``_rotation_about`` building Rᵀ (rotation −4° for +4°, centre off by metres)."""
    from mgs2net.register import register
    from sim.world.georef import GroundWindow

    gsd = 0.5
    map_grey = _texture((320, 320), seed=5)
    query = _query_from_map(map_grey, (170.6, 139.3), angle_deg)
    reg = register(query, np.ones(query.shape, bool), map_grey, gsd)
    mc, mr = reg.map_pixel(63.5, 63.5)
    assert (mc, mr) == pytest.approx((170.6, 139.3), abs=0.2)
    window = GroundWindow.centred(ORIGIN, 0.0, 0.0, 160.0, gsd)
    assert (window.north_max_m, window.east_min_m) == pytest.approx((80.0, -80.0))
    n, e = window.pixel_to_ne(mc, mr)
    assert (n, e) == pytest.approx((10.1, 5.55), abs=0.1)
    assert math.degrees(reg.rotation_rad) == pytest.approx(angle_deg, abs=0.1)
    # the query's top-left corner (−63.5, −63.5) from its centre, turned by R, by hand
    a = math.radians(angle_deg)
    corner = (170.6 - 63.5 * math.cos(a) + 63.5 * math.sin(a), 139.3 - 63.5 * math.sin(a) - 63.5 * math.cos(a))
    assert tuple(reg.map_pixel(0.0, 0.0)) == pytest.approx(corner, abs=0.3)


# ----------------------------------------------------------------------------- the camera-model ground-point aid

SIGMA_P_M, SIGMA_TILT, SIGMA_YAW = 1.0, math.radians(3.0), math.radians(5.0)


def _ground_point_update(point_ne, ray_c, sigma_tilt=SIGMA_TILT):
    """A level ESKF at (0, 0, −200) m heading north (P: position σ 1 m, velocity 0.3 m/s, tilt
    ``sigma_tilt``, yaw 5°) given one ground point at ``point_ne`` (m, on d = 0) seen along
    ``ray_c`` by a body-fixed nadir camera (mount R_bc by hand: image right = right wing, image
    down = aft, axis = down), σ 1 m, confidence 1. Returns (status, roll, pitch, yaw in rad, p_ned)."""
    from scipy.spatial.transform import Rotation

    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.records import Fix, FixProvenance, GroundPointObservation

    est = create(ORIGIN, EstimatorConfig(backend="eskf", earth_rotation=False))
    P0 = np.diag([SIGMA_P_M**2] * 3 + [0.09] * 3 + [sigma_tilt**2] * 2 + [SIGMA_YAW**2] + [1e-2] * 3 + [1e-6] * 3)
    est.initialize(0.0, [0.0, 0.0, -200.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], P0)
    # local north/east → latitude/longitude with the WGS-84 radii of curvature (mm-exact at 40 m)
    lat = ORIGIN.lat_deg + math.degrees(point_ne[0] / meridian_radius(LAT0))
    lon = ORIGIN.lon_deg + math.degrees(point_ne[1] / (prime_vertical_radius(LAT0) * math.cos(LAT0)))
    R_bc = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    obs = GroundPointObservation(lat, lon, ORIGIN.h_m, np.eye(2), np.asarray(ray_c, float), R_bc, np.zeros(3), False)
    status = est.feed_fix(Fix(0.0, 0.0, ORIGIN.lat_deg, ORIGIN.lon_deg, np.eye(2), 1.0, FixProvenance("test"),
                              ground_point=obs))
    e = est.estimate()
    w, x, y, z = e.q_nb
    yaw, pitch, roll = Rotation.from_quat([x, y, z, w]).as_euler("ZYX")
    return status, roll, pitch, yaw, np.asarray(e.p_ned)


def test_ground_point_seen_north_of_the_prediction_pitches_the_estimate_up():
    """The truth is pitched +1° (nose up): its nadir camera's centre ray leans north and meets the
    ground 200·tan 1° = 3.491 m north. The level estimate predicts (0, 0): innovation +3.491 m
    north. By hand, a tilt δθ_e about east moves the centre ray's ground point by +200·δθ_e north,
    so S = 200²σθ² + σp² + R = 109.662 + 2 = 111.662 m², the pitch correction σθ²·200·y/S =
    0.017142 rad = 0.982° (up), the north position correction σp²·y/S = 0.0313 m.
    Verified failing with the attitude columns of ``ground_point_jacobian`` negated (pitch −0.98°)."""
    y = 200.0 * math.tan(math.radians(1.0))
    status, roll, pitch, yaw, p = _ground_point_update((y, 0.0), (0.0, 0.0, 1.0))
    assert status.fused
    S = 200.0**2 * SIGMA_TILT**2 + SIGMA_P_M**2 + 1.0
    assert status.innovation == pytest.approx([y, 0.0], abs=2e-3)
    assert math.degrees(pitch) == pytest.approx(math.degrees(SIGMA_TILT**2 * 200.0 * y / S), abs=2e-3)
    assert math.degrees(pitch) == pytest.approx(0.982, abs=2e-3)
    assert abs(roll) < 1e-6 and abs(yaw) < 1e-6
    assert p[:2] == pytest.approx([SIGMA_P_M**2 * y / S, 0.0], abs=1e-4)


def test_ground_point_seen_east_of_the_prediction_rolls_the_estimate_left():
    """The truth is rolled −1° (left wing down): its nadir camera's down axis leans east, the
    centre ray meets the ground 3.491 m east. A roll δθ_n about north moves that ground point by
    −200·δθ_n east, so the roll correction is −0.982° (left wing down) and the east position
    moves +0.0313 m. Verified failing with the attitude columns of the Jacobian negated."""
    y = 200.0 * math.tan(math.radians(1.0))
    status, roll, pitch, yaw, p = _ground_point_update((0.0, y), (0.0, 0.0, 1.0))
    assert status.fused
    S = 200.0**2 * SIGMA_TILT**2 + SIGMA_P_M**2 + 1.0
    assert math.degrees(roll) == pytest.approx(-math.degrees(SIGMA_TILT**2 * 200.0 * y / S), abs=2e-3)
    assert abs(pitch) < 1e-6 and abs(yaw) < 1e-6
    assert p[:2] == pytest.approx([0.0, SIGMA_P_M**2 * y / S], abs=1e-4)


def test_ground_point_to_the_right_of_a_heading_error_turns_the_estimate_right():
    """The pixel ray (0.2, 0, 1) — image right = right wing — of a level camera 200 m up meets the
    ground 40 m to the right. The truth heads 5° east of north: the point is at 40·(cos 95°,
    sin 95°) = (−3.486, 39.848) m; the estimate (heading north) predicts (0, 40). By hand, a yaw
    δψ moves the predicted point by −40·δψ north (and by nothing east to first order); with the
    tilt held (σ 1e-4°), S_nn = 40²σψ² + σp² + R = 14.185 m², the yaw correction σψ²·(−40)·y_n/S_nn
    = +0.07487 rad = 4.29° (right, towards the truth). Verified failing with the attitude columns
    of ``ground_point_jacobian`` negated (the yaw turns left)."""
    point = (40.0 * math.cos(math.radians(95.0)), 40.0 * math.sin(math.radians(95.0)))
    status, roll, pitch, yaw, _ = _ground_point_update(point, (0.2, 0.0, 1.0), sigma_tilt=math.radians(1e-4))
    assert status.fused
    assert status.innovation == pytest.approx([point[0], point[1] - 40.0], abs=2e-3)
    S_nn = 40.0**2 * SIGMA_YAW**2 + SIGMA_P_M**2 + 1.0
    expected = SIGMA_YAW**2 * (-40.0) * point[0] / S_nn
    assert math.degrees(yaw) == pytest.approx(math.degrees(expected), abs=0.01)
    assert math.degrees(yaw) == pytest.approx(4.29, abs=0.01)


# ----------------------------------------------------------------------------- campaign aggregation

def _run_row(seed, wind, status, rmse, worst, imu_only):
    return {"id": f"r{seed}-{wind}", "seed": seed, "scenario.wind.speed_mps": wind, "status": status,
            "fused_horizontal_rmse_m": rmse, "fused_horizontal_max_m": worst, "imu_only_horizontal_rmse_m": imu_only}


def test_campaign_summary_is_the_mean_and_worst_over_the_runs_of_each_point():
    """Two points. Wind 0: three runs, RMSE 2, 4, 9 m (mean 5, worst 9), max 5, 7, 30 m (worst 30;
    the 30 m run failed on the 20 m threshold but keeps its numbers), IMU-only RMSE 100, 200, 300
    (mean 200), failure rate 1/3. Wind 5: a run that left the envelope (no numbers, failed) and
    one of RMSE 3, max 6, IMU-only 50: mean = worst = 3, failure rate 1/2. Verified failing with
    ``np.nanmax`` replaced by ``np.nanmean`` for the worst and with the failure rate over finished runs."""
    from navfuse.campaign import summarize

    nan = float("nan")
    rows = [_run_row(1, 0, "complete", 2.0, 5.0, 100.0), _run_row(2, 0, "complete", 4.0, 7.0, 200.0),
            _run_row(3, 0, "failed", 9.0, 30.0, 300.0), _run_row(1, 5, "failed", nan, nan, nan),
            _run_row(2, 5, "complete", 3.0, 6.0, 50.0)]
    summary = summarize(rows, ["scenario.wind.speed_mps"], planned=6)
    assert summary["planned_runs"] == 6 and summary["finished_runs"] == 5
    calm, windy = summary["points"]["speed_mps=0"], summary["points"]["speed_mps=5"]
    assert calm["runs"] == 3 and calm["seeds"] == [1, 2, 3]
    assert calm["fused_horizontal_rmse_m_mean"] == pytest.approx(5.0)
    assert calm["fused_horizontal_rmse_m_worst"] == pytest.approx(9.0)
    assert calm["fused_horizontal_max_m_worst"] == pytest.approx(30.0)
    assert calm["imu_only_horizontal_rmse_m_mean"] == pytest.approx(200.0)
    assert calm["failure_rate"] == pytest.approx(1.0 / 3.0)
    assert windy["runs"] == 2 and windy["seeds"] == [1, 2]
    assert windy["fused_horizontal_rmse_m_mean"] == pytest.approx(3.0)
    assert windy["fused_horizontal_rmse_m_worst"] == pytest.approx(3.0)
    assert windy["fused_horizontal_max_m_worst"] == pytest.approx(6.0)
    assert windy["failure_rate"] == pytest.approx(0.5)


def test_campaign_run_fails_above_the_threshold_or_without_a_finite_worst_error():
    """Threshold 20 m: a complete run with worst 19.9 m passes, 20.1 m fails, a NaN worst or a
    flight that left the envelope fails. Verified failing with `<` for `<=` in ``_status``."""
    from navfuse.campaign import CampaignSpec, _status

    spec = CampaignSpec(failure_threshold_m=20.0)

    def metrics(status, worst):
        return {"status": status, "fused": {"horizontal_max_m": worst}}

    assert _status(metrics("complete", 19.9), spec) == "complete"
    assert _status(metrics("complete", 20.0), spec) == "complete"
    assert _status(metrics("complete", 20.1), spec) == "failed"
    assert _status(metrics("complete", float("nan")), spec) == "failed"
    assert _status(metrics("flight_error", 5.0), spec) == "failed"
