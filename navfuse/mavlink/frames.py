"""Camera frames from a folder or a video, with their times on the scenario clock.

Frames are listed and paired with the stream: each with the navigation state at its own
time (``Estimator.estimate_at``; the first estimate after it when the estimator's buffer
no longer reaches back that far) — position, attitude and horizontal σ, what
orthorectifying the frame needs; turning a frame into a fix is the CVGL pipeline's job
(:mod:`mgs2net`), not done here.

A folder's frame times come from ``timestamps.csv`` in it (``filename,t_s`` per line,
header optional) or, without that file, from file names that are the time in
seconds (``12.345.png``). A video's frame k is at ``t0 + k / fps`` (its metadata fps
unless given).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mkv", ".mov", ".webm"}


@dataclass(frozen=True)
class FrameRef:
    """One camera frame: exposure time ``t`` (s, scenario clock) and where to read it."""

    t: float
    source: str
    index: int


def _folder_frames(folder: Path, t0: float) -> list[FrameRef]:
    stamps = folder / "timestamps.csv"
    frames: list[tuple[float, str]] = []
    if stamps.is_file():
        with stamps.open(newline="") as handle:
            for line_no, row in enumerate(csv.reader(handle), start=1):
                if not row or row[0].strip().lower() in ("filename", "file", "name"):
                    continue
                if len(row) < 2:
                    raise ValueError(f"{stamps}:{line_no}: expected 'filename,t_s', got {row!r}")
                try:
                    t = float(row[1])
                except ValueError:
                    raise ValueError(f"{stamps}:{line_no}: time {row[1]!r} is not a number of seconds") from None
                path = folder / row[0].strip()
                if not path.is_file():
                    raise FileNotFoundError(f"{stamps}:{line_no}: frame {path} does not exist")
                frames.append((t, str(path)))
    else:
        for path in sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
            try:
                frames.append((float(path.stem), str(path)))
            except ValueError:
                raise ValueError(
                    f"frame {path}: name is not a time in seconds and {stamps} is missing; "
                    "name frames like 12.345.png or add timestamps.csv (filename,t_s)"
                ) from None
    frames.sort()
    return [FrameRef(t0 + t, src, k) for k, (t, src) in enumerate(frames)]


def _video_frames(video: Path, t0: float, fps: float | None) -> list[FrameRef]:
    import cv2

    capture = cv2.VideoCapture(str(video))
    try:
        if not capture.isOpened():
            raise ValueError(f"video {video} cannot be opened")
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        rate = fps or capture.get(cv2.CAP_PROP_FPS)
    finally:
        capture.release()
    if not rate or rate <= 0:
        raise ValueError(f"video {video} has no frame rate in its metadata; give the fps")
    return [FrameRef(t0 + k / rate, f"{video}#{k}", k) for k in range(count)]


def list_frames(path: str | Path, t0: float = 0.0, fps: float | None = None) -> list[FrameRef]:
    """Frames of a folder or a video, in time order; ``t0`` shifts them onto the scenario clock."""
    path = Path(path)
    if path.is_dir():
        return _folder_frames(path, t0)
    if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
        return _video_frames(path, t0, fps)
    raise FileNotFoundError(f"frames {path}: expected a folder of images or a video ({', '.join(sorted(VIDEO_SUFFIXES))})")


@dataclass(frozen=True)
class PairedFrame:
    """A frame and the navigation state at its exposure: ``t_estimate`` is the frame's own
    time when the estimator could answer for it (:meth:`Estimator.estimate_at`), else the
    first estimate after the frame; ``q_nb`` (w, x, y, z) and ``sigma_h_m`` (horizontal 1σ,
    m) are what orthorectifying the frame needs."""

    frame: FrameRef
    t_estimate: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    q_nb: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    sigma_h_m: float = float("nan")


class FramePairer:
    """Pairs frames with the estimate stream as it goes by."""

    def __init__(self, frames: list[FrameRef]) -> None:
        self.frames = sorted(frames, key=lambda f: f.t)
        self.paired: list[PairedFrame] = []
        self._next = 0

    def due(self, t: float) -> bool:
        return self._next < len(self.frames) and self.frames[self._next].t <= t

    def pair(self, est, estimator=None) -> None:
        """Pair every frame up to ``est.t``: with ``estimator.estimate_at(frame.t)`` when an
        estimator is given and its buffer still holds that time, else with ``est``."""
        while self.due(est.t):
            frame = self.frames[self._next]
            at = est
            if estimator is not None:
                try:
                    at = estimator.estimate_at(frame.t)
                except ValueError:  # older than the estimator's buffer (or a frame ahead of the IMU)
                    at = est
            lat, lon, h = at.geodetic()
            sigma_h = float(np.sqrt(at.cov[0, 0] + at.cov[1, 1]))
            self.paired.append(PairedFrame(frame, at.t, lat, lon, h, tuple(float(c) for c in at.q_nb), sigma_h))
            self._next += 1

    @property
    def unpaired(self) -> int:
        return len(self.frames) - self._next
