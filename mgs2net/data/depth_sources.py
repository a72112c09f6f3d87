"""Depth priors for the network.

The paper uses Depth Anything 3, whose weights cannot be fetched here. Depth comes from:

* :class:`StoredDepth` — ``X.depth.npy`` beside every image ``X.<ext>``: the simulator
  writes rendered metric depth there; for University-1652 / SUES-200 the user computes
  depth once with any monocular model and saves it there, e.g.::

      for img in Path(root).rglob("*.jp*g"):
          depth = my_depth_model(PIL.Image.open(img))        # H×W, positive, larger = farther
          np.save(img.with_name(img.stem + ".depth.npy"), depth.astype(np.float32))

  Any positive relative (affine-ambiguous) depth is accepted; store depth, not
  disparity (invert disparity first: ``depth = 1 / (disparity + eps)``).
* :class:`RelativeDepth` — wraps another source and degrades metric depth into what a
  monocular estimator gives: an unknown per-image scale and shift and multiplicative
  noise, drawn from a generator seeded by ``(seed, index)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from mgs2net.data.common import check_depth, depth_path_for


class DepthSource(Protocol):
    def __call__(self, image_path: Path, index: int) -> np.ndarray:
        """Positive depth map H×W (float32) for the image at ``image_path``."""


class StoredDepth:
    """Reads ``X.depth.npy`` beside the image."""

    def __call__(self, image_path: Path, index: int) -> np.ndarray:
        path = depth_path_for(Path(image_path))
        if not path.is_file():
            raise FileNotFoundError(
                f"missing depth map {path} for image {image_path} (expected X.depth.npy beside X.<ext>; "
                "see mgs2net.data.depth_sources for how to produce one)"
            )
        try:
            depth = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise ValueError(f"cannot read depth map {path}: {err}") from err
        return check_depth(np.asarray(depth), str(path))


class RelativeDepth:
    """Affine-ambiguous, noisy depth from a metric source, like a monocular estimator.

    ``d' = a·d + b·median(d)`` times ``(1 + σ·n)``, with a ~ U(scale_range),
    b ~ U(shift_range), n ~ N(0, 1) per pixel, clipped to stay positive.
    """

    def __init__(
        self,
        base: DepthSource | None = None,
        seed: int = 0,
        scale_range: tuple[float, float] = (0.2, 5.0),
        shift_range: tuple[float, float] = (0.0, 0.5),
        noise_std: float = 0.03,
    ) -> None:
        self.base = base or StoredDepth()
        self.seed = seed
        self.scale_range = scale_range
        self.shift_range = shift_range
        self.noise_std = noise_std

    def __call__(self, image_path: Path, index: int) -> np.ndarray:
        depth = self.base(image_path, index)
        rng = np.random.default_rng([self.seed, index])
        a = rng.uniform(*self.scale_range)
        b = rng.uniform(*self.shift_range)
        noise = 1.0 + self.noise_std * rng.standard_normal(depth.shape)
        out = (a * depth + b * np.median(depth)) * noise
        return np.maximum(out, 1e-3 * a * np.median(depth)).astype(np.float32)
