"""Camera frames listed from a folder or a video and paired with the estimate stream.

Expected values are written down here: file names and times chosen by hand, line numbers
counted in the CSV text, the state of a hand-made :class:`NavEstimate` (its σ from a
covariance with distinct entries), and the frame times of a video written at a known rate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.mavlink.frames import FramePairer, FrameRef, list_frames
from navfuse.records import GeoOrigin, ImuSample, NavEstimate

ORIGIN = GeoOrigin(60.17, 24.94, 20.0)


def _folder(tmp_path, names, csv_text=None):
    folder = tmp_path / "frames"
    folder.mkdir()
    for name in names:
        (folder / name).write_bytes(b"")
    if csv_text is not None:
        (folder / "timestamps.csv").write_text(csv_text)
    return folder


@pytest.mark.parametrize("header", ["filename,t_s", "File,t_s", "NAME,time"])
def test_a_header_line_of_any_of_the_three_names_is_skipped(tmp_path, header):
    folder = _folder(tmp_path, ["a.png", "b.png"], f"{header}\nb.png,2.0\n\na.png,0.5\n")
    frames = list_frames(folder, t0=100.0)
    assert [(f.t, f.source, f.index) for f in frames] == [
        (100.5, str(folder / "a.png"), 0), (102.0, str(folder / "b.png"), 1)]


def test_timestamps_csv_errors_name_the_file_the_line_and_the_value(tmp_path):
    # line 1 is the header, line 2 a good row, line 3 the bad one
    folder = _folder(tmp_path, ["a.png", "b.png"], "filename,t_s\na.png,0.5\nb.png,abc\n")
    stamps = folder / "timestamps.csv"
    with pytest.raises(ValueError, match=rf"^{stamps}:3: time 'abc' is not a number of seconds$"):
        list_frames(folder)
    stamps.write_text("filename,t_s\na.png,0.5\nb.png\n")
    with pytest.raises(ValueError, match=rf"^{stamps}:3: expected 'filename,t_s', got \['b.png'\]$"):
        list_frames(folder)
    stamps.write_text("a.png,0.5\nmissing.png,1.0\n")  # no header: the missing frame is on line 2
    with pytest.raises(FileNotFoundError, match=rf"^{stamps}:2: frame {folder / 'missing.png'} does not exist$"):
        list_frames(folder)


def test_frames_named_by_time_are_listed_in_time_order_with_their_paths(tmp_path):
    folder = _folder(tmp_path, ["10.0.png", "2.5.jpg", "notes.txt"])
    frames = list_frames(folder)
    assert frames == [FrameRef(2.5, str(folder / "2.5.jpg"), 0), FrameRef(10.0, str(folder / "10.0.png"), 1)]


def test_a_frame_name_that_is_not_a_time_says_how_to_name_frames(tmp_path):
    folder = _folder(tmp_path, ["cam_0001.png"])
    with pytest.raises(ValueError, match=r"name frames like 12\.345\.png or add timestamps\.csv \(filename,t_s\)$"):
        list_frames(folder)


def _video(tmp_path, fps=20.0, count=4):
    import cv2

    video = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), fps, (32, 24))
    for k in range(count):
        writer.write(np.full((24, 32, 3), k * 40, np.uint8))
    writer.release()
    return video


def test_video_frames_use_the_given_fps_over_the_metadata_and_name_each_frame(tmp_path):
    video = _video(tmp_path, fps=20.0)
    frames = list_frames(video, t0=1.0)
    assert [f.t for f in frames] == pytest.approx([1.0, 1.05, 1.1, 1.15])
    assert [(f.source, f.index) for f in frames] == [(f"{video}#{k}", k) for k in range(4)]
    # a given fps wins over the file's 20 fps: frame k at k / 0.5 s (a rate below 1 Hz is valid)
    assert [f.t for f in list_frames(video, fps=0.5)] == pytest.approx([0.0, 2.0, 4.0, 6.0])


def test_a_negative_fps_is_refused(tmp_path):
    video = _video(tmp_path)
    with pytest.raises(ValueError, match=rf"^video {video} has no frame rate in its metadata; give the fps$"):
        list_frames(video, fps=-5.0)


def test_a_missing_video_or_an_unreadable_one_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"expected a folder of images or a video \(\.avi, \.mkv, \.mov, \.mp4, \.webm\)"):
        list_frames(tmp_path / "missing.mp4")
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"not a video")
    with pytest.raises(ValueError, match=rf"^video {broken} cannot be opened$"):
        list_frames(broken)


def _estimate(t, p_ned=(0.0, 0.0, -100.0)):
    """A hand-made state: north variance 4, east 9 m² (σ_h = √13 m), every other entry distinct."""
    cov = np.arange(225, dtype=float).reshape(15, 15) * 1e-3
    cov[0, 0], cov[1, 1], cov[0, 1], cov[1, 0] = 4.0, 9.0, 1.5, 1.5
    return NavEstimate(t, ORIGIN, np.asarray(p_ned, float), np.zeros(3), np.array([0.5, 0.5, 0.5, 0.5]), np.zeros(3),
                       np.zeros(3), cov)


def test_pairing_without_an_estimator_uses_the_stream_state_at_or_after_each_frame():
    """Frames at 1.0, 2.0 (both due at t = 2.0: a frame exactly at the estimate's time is
    paired) and 5.0. The state 100 m above the origin is (lat0, lon0, h0 + 100 m); σ_h = √(4 + 9)."""
    frames = [FrameRef(2.0, "b", 1), FrameRef(1.0, "a", 0), FrameRef(5.0, "c", 2)]
    pairer = FramePairer(frames)
    pairer.pair(_estimate(2.0))
    assert [p.frame.source for p in pairer.paired] == ["a", "b"] and pairer.unpaired == 1
    first = pairer.paired[0]
    assert first.t_estimate == 2.0
    assert (first.lat_deg, first.lon_deg, first.alt_m) == pytest.approx((60.17, 24.94, 120.0), abs=1e-9)
    assert first.q_nb == (0.5, 0.5, 0.5, 0.5)
    assert first.sigma_h_m == pytest.approx(math.sqrt(13.0), abs=1e-12)
    pairer.pair(_estimate(9.0))
    pairer.pair(_estimate(10.0))  # every frame paired: nothing more is due
    assert [p.frame.source for p in pairer.paired] == ["a", "b", "c"] and pairer.unpaired == 0
    assert not pairer.due(1e9)


def test_pairing_with_an_estimator_takes_the_state_at_the_frames_own_time_when_buffered():
    """A stationary ESKF fed 3 s of IMU at 50 Hz (replay buffer 1.5 s): the frame at 2.5 s is
    paired with the state at 2.5 s; the one at 0.5 s is older than the buffer and gets the
    stream's state (3.0 s)."""
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig

    est = create(ORIGIN, EstimatorConfig(backend="eskf", earth_rotation=False))
    est.initialize(0.0, [0.0, 0.0, -100.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], np.eye(15) * 1e-2)
    for k in range(1, 151):
        est.feed_imu(ImuSample(k / 50.0, np.array([0.0, 0.0, -9.81]), np.zeros(3)))
    pairer = FramePairer([FrameRef(0.5, "old", 0), FrameRef(2.5, "buffered", 1)])
    pairer.pair(est.estimate(), est)
    old, buffered = pairer.paired
    assert old.t_estimate == pytest.approx(3.0) and buffered.t_estimate == pytest.approx(2.5)
