"""Exposure effects a real camera adds (and CVGL must survive), each optional.

* Motion blur from the body rates: during the exposure ``T`` the image near the centre
  moves by ``f·T·(ω_y, −ω_x)`` px for camera-frame rates ω (rad/s); the frame is
  convolved with a line of that length and direction (roll about the optical axis blurs
  the edges only and is ignored).
* Noise: Gaussian read noise plus shot noise whose variance grows with the signal.
* Vignetting: the cos⁴ fall-off of a thin lens, blended by a strength.
* JPEG compression at a quality.

All random draws come from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from navfuse.records import CameraIntrinsics


class ExposureConfig(BaseModel):
    """Which effects to apply and how strong (SI; digital numbers DN for 8-bit noise)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    exposure_s: float = Field(0.004, ge=0.0)
    motion_blur: bool = True
    read_noise_dn: float = Field(1.5, ge=0.0)
    shot_noise_gain: float = Field(0.08, ge=0.0)  # variance per DN of signal
    vignetting: float = Field(0.6, ge=0.0, le=1.0)
    jpeg_quality: int | None = Field(85, ge=5, le=100)


def motion_blur_vector_px(omega_c: np.ndarray, exposure_s: float, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Image motion (du, dv) in px at the centre during the exposure, camera-frame rates (rad/s)."""
    wx, wy, _ = np.asarray(omega_c, dtype=float)
    return np.array([intrinsics.fx * exposure_s * wy, -intrinsics.fy * exposure_s * wx])


def motion_blur(image: np.ndarray, blur_px: np.ndarray) -> np.ndarray:
    """Convolve with a normalised line kernel along ``blur_px`` (du, dv)."""
    import cv2

    length = float(np.hypot(*blur_px))
    if length < 0.5:
        return image.copy()
    size = int(np.ceil(length)) | 1
    kernel = np.zeros((size, size), np.float32)
    c = (size - 1) / 2.0
    direction = np.asarray(blur_px, dtype=float) / length
    for s in np.linspace(-length / 2, length / 2, max(2, int(np.ceil(length * 4)))):
        x, y = c + s * direction[0], c + s * direction[1]
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            if 0 <= x0 + dx < size and 0 <= y0 + dy < size:
                kernel[y0 + dy, x0 + dx] += w
    kernel /= kernel.sum()
    return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT)


def vignette(image: np.ndarray, intrinsics: CameraIntrinsics, strength: float) -> np.ndarray:
    """Multiply by ``1 − strength·(1 − cos⁴θ)``, θ the angle from the optical axis."""
    gain = _vignette_gain(image.shape[0], image.shape[1], float(intrinsics.fx), float(intrinsics.fy),
                          float(intrinsics.cx), float(intrinsics.cy), float(strength))
    return np.clip(image.astype(np.float32) * gain[..., None], 0, 255).astype(np.uint8)


@lru_cache(maxsize=8)
def _vignette_gain(h: int, w: int, fx: float, fy: float, cx: float, cy: float, strength: float) -> np.ndarray:
    """The gain map of :func:`vignette` (the same for every frame of a camera: computed once)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    tan2 = ((u - cx) / fx) ** 2 + ((v - cy) / fy) ** 2
    cos4 = 1.0 / (1.0 + tan2) ** 2
    gain = 1.0 - strength * (1.0 - cos4)
    gain.flags.writeable = False
    return gain


def noise_draw(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """The standard-normal draw :func:`add_noise` makes for an image of ``shape`` (float32)."""
    return rng.standard_normal(shape).astype(np.float32)


def add_noise(image: np.ndarray, rng: np.random.Generator, read_noise_dn: float, shot_noise_gain: float,
              normal: np.ndarray | None = None) -> np.ndarray:
    """Add read + shot noise (σ² = read² + gain·signal, DN). ``normal``: :func:`noise_draw` of
    ``rng`` made beforehand (e.g. while the frame rendered), or None to draw it now."""
    signal = image.astype(np.float32)
    sigma = np.sqrt(read_noise_dn**2 + shot_noise_gain * signal)
    if normal is None:
        normal = noise_draw(rng, image.shape)
    elif normal.shape != image.shape:
        raise ValueError(f"noise draw of shape {normal.shape} for an image of shape {image.shape}")
    noisy = signal + sigma * normal
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """Encode and decode as JPEG at ``quality`` (RGB in, RGB out)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()


def apply_exposure(image: np.ndarray, intrinsics: CameraIntrinsics, omega_c: np.ndarray, config: ExposureConfig,
                   rng: np.random.Generator, normal: np.ndarray | None = None) -> np.ndarray:
    """Blur → vignetting → noise → JPEG, as configured; returns a new uint8 RGB image.
    ``normal``: the noise's draw from ``rng`` made beforehand (:func:`noise_draw`), or None."""
    out = image
    if config.motion_blur and config.exposure_s > 0:
        out = motion_blur(out, motion_blur_vector_px(omega_c, config.exposure_s, intrinsics))
    if config.vignetting > 0:
        out = vignette(out, intrinsics, config.vignetting)
    if config.read_noise_dn > 0 or config.shot_noise_gain > 0:
        out = add_noise(out, rng, config.read_noise_dn, config.shot_noise_gain, normal)
    if config.jpeg_quality is not None:
        out = jpeg(out, config.jpeg_quality)
    return out


def omega_camera(omega_b: np.ndarray, R_nb: np.ndarray, R_nc: np.ndarray) -> np.ndarray:
    """Body rates (rad/s, FRD) expressed in the camera frame (a rigid mount)."""
    return R_nc.T @ R_nb @ np.asarray(omega_b, dtype=float)
