"""Lanes (:mod:`sim.lanes`): a frame's large pieces on several threads give the serial result.

The fix worker cuts a frame's work into pieces run on ``lanes()`` threads: the ray cast's
interleaved blocks, the shading's ray ranges, the terrain's colour resampling and its normals
beside its clearance maps, the registration sweep's rotations, the early coarse sweeps beside the
descriptor, the frame's sensor noise. Each piece computes what the
serial code computes, so every output here is compared bit for bit with one lane.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import sim.lanes as lanes


@pytest.fixture
def two_lanes():
    lanes.set_lanes(2)
    try:
        yield
    finally:
        lanes.set_lanes(1)


def test_map_ordered_keeps_the_items_order_on_any_lane_count():
    items = list(range(11))
    for n in (1, 2, 3, 5):
        lanes.set_lanes(n)
        try:
            assert lanes.map_ordered(lambda x: x * x, items) == [x * x for x in items]
        finally:
            lanes.set_lanes(1)


def test_map_ordered_runs_the_items_on_two_threads_at_once(two_lanes):
    # two items that each wait for the other: finishes only if they run concurrently
    barrier = threading.Barrier(2, timeout=5.0)
    names = lanes.map_ordered(lambda _: (barrier.wait(), threading.current_thread().name)[1], [0, 1])
    assert names[0] == threading.current_thread().name and names[1].startswith("navfuse-lane")


def test_an_error_in_one_lane_is_raised_after_every_lane_finished(two_lanes):
    finished = []

    def piece(x):
        if x == 0:
            raise ValueError("piece 0 failed")
        time.sleep(0.05)
        finished.append(x)
        return x

    with pytest.raises(ValueError, match="piece 0 failed"):
        lanes.map_ordered(piece, [0, 1])
    assert finished == [1]


def test_work_asked_for_inside_a_lane_runs_on_that_lane_without_waiting_for_the_pool(two_lanes):
    # the pool has one thread: a lane that waited for the pool would wait for itself forever
    inner = lanes.submit(lambda: lanes.map_ordered(lambda x: (x, threading.current_thread().name), [1, 2, 3]))
    got = inner.result(timeout=5.0)
    assert [x for x, _ in got] == [1, 2, 3]
    assert len({name for _, name in got}) == 1 and got[0][1].startswith("navfuse-lane")


def test_one_lane_computes_a_submitted_piece_at_once_on_the_caller():
    where = []
    fut = lanes.submit(lambda: where.append(threading.current_thread().name) or 7)
    assert fut.done() and fut.result() == 7 and where == [threading.current_thread().name]
    with pytest.raises(ValueError, match="at least 1"):
        lanes.set_lanes(0)


@pytest.mark.parametrize("gsd_m", [0.5, 1.0])  # the tiles' own cells (a crop), and resampled (the colours on a lane)
def test_render_on_two_lanes_is_the_one_lane_render_bit_for_bit(gsd_m):
    import numba

    from sim.camera.model import CameraConfig, camera_pose
    from sim.camera.render import render_view
    from sim.world.procedural import ProceduralCity, ProceduralCityConfig

    numba.set_num_threads(1)  # the fix worker's setting: the serial kernels, dealt to the lanes
    world = ProceduralCity(ProceduralCityConfig(seed=3))
    cam = CameraConfig(width=96, height=80, gimbal_pitch_deg=35.0)  # oblique: far rays cost more, blocks interleave
    yaw = np.radians(30.0)
    pose = camera_pose(np.array([120.0, -60.0, -150.0]), np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]), cam)
    frames = {}
    for n in (1, 2, 3):
        lanes.set_lanes(n)
        try:
            frames[n] = render_view(world, pose, gsd_m=gsd_m, max_range_m=800.0)
        finally:
            lanes.set_lanes(1)
    one = frames[1]
    assert np.isfinite(one.depth_m).mean() > 0.5 and one.rgb.std() > 5  # a real scene, not an empty frame
    for n in (2, 3):
        assert np.array_equal(frames[n].rgb, one.rgb) and np.array_equal(frames[n].depth_m, one.depth_m)
        assert np.array_equal(frames[n].facade, one.facade) and np.array_equal(frames[n].normal_ned, one.normal_ned)


def test_noise_drawn_ahead_is_the_noise_drawn_in_place():
    from sim.camera.effects import ExposureConfig, add_noise, apply_exposure, noise_draw
    from sim.camera.model import CameraConfig

    img = (np.arange(40 * 30 * 3) % 251).astype(np.uint8).reshape(40, 30, 3)
    k = CameraConfig(width=30, height=40).intrinsics()
    cfg = ExposureConfig()
    a = apply_exposure(img, k, np.zeros(3), cfg, np.random.default_rng([4, 1000]))
    b = apply_exposure(img, k, np.zeros(3), cfg, np.random.default_rng([4, 1000]), noise_draw(np.random.default_rng([4, 1000]), img.shape))
    assert np.array_equal(a, b) and not np.array_equal(a, apply_exposure(img, k, np.zeros(3), cfg, np.random.default_rng([5, 1000])))
    with pytest.raises(ValueError, match="shape"):
        add_noise(img, np.random.default_rng(0), 2.0, 0.1, np.zeros((3, 3, 3), np.float32))


def test_the_exposures_due_are_those_the_loop_then_pops_in_the_same_order():
    from navfuse.closed_loop import _AskSchedule

    ask = _AskSchedule(np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.5, 2.0, 2.5]))
    assert ask.due(0.4) == []
    # up to 2.0 s: GNSS first at equal times, and asking does not move the schedule
    assert ask.due(2.0) == [(0.5, "gnss"), (1.0, "fix"), (2.0, "gnss"), (2.0, "fix")]
    assert ask.due(2.0) == [(0.5, "gnss"), (1.0, "fix"), (2.0, "gnss"), (2.0, "fix")]
    popped = [ask.pop() for _ in range(4)]
    assert popped == [(0.5, "gnss"), (1.0, "fix"), (2.0, "gnss"), (2.0, "fix")]
    assert ask.due(3.0) == [(2.5, "gnss"), (3.0, "fix")] and ask.peek() == (2.5, "gnss")
