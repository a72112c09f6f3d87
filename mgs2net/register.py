"""Registration of a rectified query frame against a georeferenced map window.

Both images are north-up ground views at the same ground sampling distance (GSD):
the query is the camera frame rectified with the *estimated* pose
(:func:`sim.camera.ortho.orthorectify`), the map a neighbourhood of a gallery tile. What
separates them is what the estimate got wrong — a translation of metres to tens of
metres, a rotation of a few degrees (yaw error), a scale of a few percent (height
error) and a keystone (tilt error) — plus the appearance difference of the captures.

Method (what measured best on the project's renderer, see ``docs/cvgl_fixes.md``):

1. **Orientation images.** Per pixel the doubled-angle gradient ``z = (g_x + i·g_y)² / |g|``
   smoothed and divided by the smoothed magnitude: a contrast-invariant field of edge
   orientation (two channels, ``Re z``, ``Im z``). An edge keeps its orientation between a
   drone and a satellite capture when its colours and contrast sign do not.
2. **Rotation sweep** at ¼ resolution over ±``sweep_deg``: the query's channels rotated
   about its centre, correlated over the map window by masked normalised correlation
   (``cv2.matchTemplate``, ``TM_CCORR_NORMED``, the query's valid mask); then again at ½
   resolution with a finer step in a small window around the coarse peak.
3. **ECC affine** (``cv2.findTransformECCWithMask``, Evangelidis & Psarakis 2008) on the
   smoothed gradient-magnitude images, from the sweep's similarity: six parameters absorb the keystone
   of tilt error and the scale of height error.

Outputs (:class:`Registration`): the affine ``A`` mapping query pixels to map pixels,
the correlation peak, the second peak (best correlation farther than
``exclusion_m`` from the peak — high means ambiguous), peak sharpness and a 2×2
translation covariance from the ECC Gauss–Newton normal matrix.

Pixel convention (OpenCV and :class:`sim.world.georef.GroundWindow`): column = east,
row = south, so a rotation angle ``atan2(A[1,0], A[0,0])`` of the query→map map is a
rotation from north towards east (the sense of yaw).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class RegistrationConfig(BaseModel):
    """Parameters of :func:`register` (angles in degrees at this boundary, lengths in m)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sweep_deg: float = Field(6.0, ge=0.0, le=45.0)
    coarse_step_deg: float = Field(1.5, gt=0.0)
    fine_step_deg: float = Field(0.5, gt=0.0)
    coarse_factor: int = Field(4, ge=1)
    fine_factor: int = Field(2, ge=1)
    orientation_sigma_px: float = Field(1.0, ge=0.0, description="smoothing of the orientation field, px of its level")
    fine_search_px: int = Field(3, ge=1, description="half-window of the fine sweep around the coarse peak, px of the fine level")
    exclusion_m: float = Field(10.0, gt=0.0, description="radius around the peak excluded from the second peak")
    ecc: bool = True
    ecc_iterations: int = Field(25, ge=1)
    ecc_epsilon: float = Field(1e-4, gt=0.0)
    ecc_blur_px: float = Field(1.0, ge=0.0, description="Gaussian σ of the images ECC aligns")
    ecc_image: Literal["grey", "gradient"] = "gradient"
    ecc_max_scale_change: float = Field(0.05, gt=0.0, lt=0.5, description="ECC's scale must stay within 1 ± this, else the sweep stands")
    ecc_max_shift_m: float = Field(4.0, gt=0.0, description="ECC moves the sweep's centre at most this far, else the sweep stands")
    min_valid_fraction: float = Field(0.25, gt=0.0, le=1.0)
    covariance_floor_m: float = Field(
        0.55, ge=0.0, description="1σ added in quadrature to the registration covariance: what the ECC fit does not see "
                                  "(facades, relief, the captures' differences). 0.55 m gives the right fixes of 80 "
                                  "validation-area frames normalised errors of robust SD 0.98 (1 m: 0.56)")
    correlation_area_px: float = Field(
        50.0, gt=0.0, description="pixels per independent residual (smoothing + JPEG + resampling), scales the ECC covariance")


class RegistrationError(ValueError):
    """Inputs that cannot be registered (empty mask, query larger than the map, bad values)."""


@dataclass(frozen=True)
class Registration:
    """What one registration found.

    ``A`` (2×3): map pixel = ``A @ (query col, query row, 1)``. ``score``: correlation at
    the solution (the ECC coefficient when ECC ran, else the fine sweep's peak), in
    [−1, 1]. ``sweep_peak`` / ``second_peak``: the coarse sweep's best correlation and its
    best beyond ``exclusion_m`` (ambiguity evidence). ``sharpness``: ``sweep_peak −
    second_peak``. ``rotation_rad``: rotation of the query onto the map (north → east
    positive). ``scale``: √|det A|. ``cov_px``: 2×2 covariance of the mapped query centre
    in map pixels² (col, row). ``ecc_converged``: ECC ran and was kept.
    """

    A: np.ndarray
    score: float
    sweep_peak: float
    second_peak: float
    sharpness: float
    rotation_rad: float
    scale: float
    cov_px: np.ndarray
    ecc_converged: bool
    #: the coarse sweep's raw result (peak, angle, loc, template transform, correlation map) of a
    #: ``coarse_only`` registration, from which :func:`register`'s ``coarse`` continues
    coarse: tuple | None = field(default=None, repr=False, compare=False)

    def map_pixel(self, col, row) -> np.ndarray:
        """Map pixel (col, row) of query pixel(s) (col, row)."""
        q = np.stack(np.broadcast_arrays(np.asarray(col, float), np.asarray(row, float), np.ones_like(np.asarray(col, float))), -1)
        return q @ self.A.T


def to_grey(rgb: np.ndarray) -> np.ndarray:
    """uint8/float RGB ``[H, W, 3]`` (or grey ``[H, W]``) → float32 grey in [0, 1]."""
    img = np.asarray(rgb)
    if img.ndim == 3:
        img = img.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    img = img.astype(np.float32)
    return img / 255.0 if img.max(initial=0.0) > 1.5 else img


def orientation_field(grey: np.ndarray, sigma_px: float) -> np.ndarray:
    """Doubled-angle orientation image ``[H, W, 2]`` (float32, magnitude ≤ 1), see module doc."""
    import cv2

    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.sqrt(gx * gx + gy * gy)
    inv = 1.0 / np.maximum(mag, 1e-6)
    re = (gx * gx - gy * gy) * inv
    im = 2.0 * gx * gy * inv
    if sigma_px > 0:
        re = cv2.GaussianBlur(re, (0, 0), sigma_px)
        im = cv2.GaussianBlur(im, (0, 0), sigma_px)
        mag = cv2.GaussianBlur(mag, (0, 0), sigma_px)
    # the floor keeps flat, noisy areas from getting unit-length random orientations
    norm = 1.0 / (mag + 0.1 * float(np.mean(mag)) + 1e-6)
    return np.ascontiguousarray(np.stack([re * norm, im * norm], axis=-1), dtype=np.float32)


def _shrink(img: np.ndarray, factor: int) -> np.ndarray:
    import cv2

    if factor == 1:
        return img
    h, w = img.shape[:2]
    return cv2.resize(img, (max(1, w // factor), max(1, h // factor)), interpolation=cv2.INTER_AREA)


def _rotation_about(angle_rad: float, centre: tuple[float, float]) -> np.ndarray:
    """2×3 affine rotating pixel coordinates by ``angle_rad`` (north → east, i.e. clockwise
    on screen with rows down) about ``centre`` (col, row)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    cx, cy = centre
    R = np.array([[c, -s], [s, c]])
    return np.hstack([R, (np.array([cx, cy]) - R @ np.array([cx, cy]))[:, None]])


def _rotated_template(feat: np.ndarray, mask: np.ndarray, angle_rad: float):
    """Rotate the query's features and mask about its centre; crop to the mask's box.

    Returns ``(template, template_mask, T)`` with ``T`` (2×3) mapping query pixels to
    template pixels, or ``None`` when nothing valid is left."""
    import cv2

    h, w = mask.shape
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    M = _rotation_about(angle_rad, centre)
    # the doubled-angle field turns by twice the angle when the picture turns
    c2, s2 = np.cos(2 * angle_rad), np.sin(2 * angle_rad)
    ch = feat.reshape(-1, 2) @ np.array([[c2, s2], [-s2, c2]], np.float32)
    rot = cv2.warpAffine(ch.reshape(h, w, 2), M, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
    rmask = cv2.warpAffine(mask.astype(np.float32), M, (w, h), flags=cv2.INTER_NEAREST, borderValue=0) > 0.5
    rows, cols = np.nonzero(rmask)
    if rows.size < 16:
        return None
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    T = M.copy()
    T[:, 2] -= (c0, r0)
    return (np.ascontiguousarray(rot[r0:r1, c0:c1]), np.ascontiguousarray(rmask[r0:r1, c0:c1].astype(np.float32)), T)


def _sweep(map_feat, templates, angles, map_valid=None):
    """Best (score, angle, loc (col, row) of the template's top-left, T, corr map) over angles;
    ``templates(angle)`` gives :func:`_rotated_template`'s result for the query at that angle.

    The angles are dealt to :mod:`sim.lanes` (OpenCV's template matching releases the GIL) and
    judged in their order afterwards: the same result for any lane count."""
    import cv2

    from sim.lanes import map_ordered

    def one(a):
        got = templates(a)
        if got is None:
            return None
        tpl, tmask2, T = got
        if tpl.shape[0] > map_feat.shape[0] or tpl.shape[1] > map_feat.shape[1]:
            return None
        corr = cv2.matchTemplate(map_feat, tpl, cv2.TM_CCORR_NORMED, mask=tmask2)
        corr[~np.isfinite(corr)] = -1.0
        if map_valid is not None:
            corr = np.where(map_valid[: corr.shape[0], : corr.shape[1]], corr, -1.0)
        _, peak, _, loc = cv2.minMaxLoc(corr)
        return (float(peak), float(a), loc, T, corr)

    best = None
    for got in map_ordered(one, angles):
        if got is not None and (best is None or got[0] > best[0]):
            best = got
    return best


class QueryFeatures:
    """The query's eroded mask, its orientation fields per pyramid factor and its rotated
    templates per (factor, angle), computed once and shared by every candidate a frame
    is registered against (:func:`register`'s ``query_features``)."""

    def __init__(self, query_grey: np.ndarray, query_mask: np.ndarray, config: "RegistrationConfig") -> None:
        import cv2

        q = np.asarray(query_grey, dtype=np.float32)
        qm = np.asarray(query_mask, dtype=bool)
        if q.ndim != 2 or qm.shape != q.shape:
            raise RegistrationError(f"query {q.shape} / mask {qm.shape}: expected a 2-D grey image and a mask of its shape")
        if not np.all(np.isfinite(q)):
            raise RegistrationError("query image holds non-finite values")
        if qm.mean() < config.min_valid_fraction:
            raise RegistrationError(f"only {100 * qm.mean():.0f} % of the query is valid (< {100 * config.min_valid_fraction:.0f} %)")
        self.grey = q
        self.config = config
        # erode the mask: the rectification border and JPEG block edges make false gradients
        self.mask = cv2.erode(qm.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        self._levels: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._templates: dict[tuple[int, float], object] = {}
        self._ecc_template: np.ndarray | None = None

    def level(self, factor: int) -> tuple[np.ndarray, np.ndarray]:
        """(orientation field, mask) at 1/``factor`` resolution."""
        if factor not in self._levels:
            self._levels[factor] = (orientation_field(_shrink(self.grey, factor), self.config.orientation_sigma_px),
                                    _shrink(self.mask.astype(np.float32), factor) > 0.99)
        return self._levels[factor]

    def template(self, factor: int, angle_rad: float):
        key = (int(factor), round(float(angle_rad), 12))
        if key not in self._templates:
            feat, mask = self.level(factor)
            got = _rotated_template(feat, mask, angle_rad)
            if got is not None:
                tpl, tmask, T = got
                got = (tpl, np.ascontiguousarray(np.repeat(tmask[..., None], 2, axis=2)), T)
            self._templates[key] = got
        return self._templates[key]

    def ecc_template(self) -> np.ndarray:
        if self._ecc_template is None:
            self._ecc_template = _ecc_image(self.grey, self.config)
        return self._ecc_template


def _second_peak(corr: np.ndarray, loc, radius_px: float) -> float:
    rows, cols = np.ogrid[: corr.shape[0], : corr.shape[1]]
    outside = (cols - loc[0]) ** 2 + (rows - loc[1]) ** 2 > radius_px**2
    return float(corr[outside].max()) if outside.any() else -1.0


def _scaled_affine(A_level: np.ndarray, factor: int) -> np.ndarray:
    """Affine between level-``factor`` pixel grids → between full-resolution grids.

    A level pixel (cl, rl) covers full pixels with centre c = factor·cl + (factor − 1)/2."""
    f = float(factor)
    o = (f - 1.0) / 2.0
    S = np.array([[f, 0, o], [0, f, o], [0, 0, 1.0]])
    S_inv = np.linalg.inv(S)
    A3 = np.vstack([A_level, [0, 0, 1.0]])
    return (S @ A3 @ S_inv)[:2]


def _sweep_affine(T: np.ndarray, loc) -> np.ndarray:
    """Query pixel → map pixel of a sweep result: the template transform ``T`` followed by
    the template's placement at ``loc`` (col, row)."""
    A = T.copy()
    A[:, 2] += loc
    return A


def register(query_grey: np.ndarray, query_mask: np.ndarray, map_grey: np.ndarray, gsd_m: float,
             config: RegistrationConfig = RegistrationConfig(), map_mask: np.ndarray | None = None,
             map_features: dict | None = None, coarse_only: bool = False,
             query_features: QueryFeatures | None = None, coarse: Registration | None = None) -> Registration:
    """Register the query (grey [h, w], valid mask) inside the map window (grey [H, W]).

    Both north-up at ``gsd_m``; the query may lie anywhere in the map (the sweep searches
    the whole window). ``map_features``: the map window's orientation fields at the coarse
    and fine factors (``{factor: [H // factor, W // factor, 2]}``), when precomputed for a
    whole map (:meth:`mgs2net.localize.GeoMap.orientation`); ``coarse_only``: stop after the
    coarse sweep (to rank candidates); ``query_features``: the query's :class:`QueryFeatures`
    when one frame is registered against several windows (the same results, computed
    once); ``coarse``: this query's ``coarse_only`` registration on this map window and
    configuration, whose sweep is then not repeated (the same result). Raises
    :class:`RegistrationError` for unusable inputs.
    """
    import cv2

    if query_features is None or query_features.config != config:
        query_features = QueryFeatures(query_grey, query_mask, config)
    qf_ = query_features
    q, qm = qf_.grey, qf_.mask
    m = np.asarray(map_grey, dtype=np.float32)
    if m.ndim != 2:
        raise RegistrationError(f"map {m.shape}: expected a 2-D grey image")
    if not np.all(np.isfinite(m)):
        raise RegistrationError("query or map image holds non-finite values")
    if q.shape[0] > m.shape[0] or q.shape[1] > m.shape[1]:
        raise RegistrationError(f"query {q.shape} is larger than the map window {m.shape}")

    fc, ff = config.coarse_factor, config.fine_factor
    sweep = np.radians(config.sweep_deg)
    n_coarse = int(np.floor(sweep / np.radians(config.coarse_step_deg) + 1e-9))
    coarse_angles = np.radians(config.coarse_step_deg) * np.arange(-n_coarse, n_coarse + 1)

    # --- coarse sweep ------------------------------------------------------------------
    if coarse is not None and coarse.coarse is not None:
        c_peak, c_angle, c_loc, c_T, c_corr = coarse.coarse
        second, A = coarse.second_peak, coarse.A
    else:
        mc = map_features[fc] if map_features and fc in map_features else orientation_field(_shrink(m, fc), config.orientation_sigma_px)
        swept = _sweep(mc, lambda a: qf_.template(fc, a), coarse_angles)
        if swept is None:
            raise RegistrationError("no rotation of the query fits inside the map window")
        c_peak, c_angle, c_loc, c_T, c_corr = swept
        second = _second_peak(c_corr, c_loc, config.exclusion_m / (gsd_m * fc))
        A = _scaled_affine(_sweep_affine(c_T, c_loc), fc)
    if coarse_only:
        return Registration(A=A, score=c_peak, sweep_peak=c_peak, second_peak=second, sharpness=c_peak - second,
                            rotation_rad=float(np.arctan2(A[1, 0], A[0, 0])), scale=1.0,
                            cov_px=np.eye(2) * (fc**2 / 12.0 + (config.covariance_floor_m / gsd_m) ** 2), ecc_converged=False,
                            coarse=(c_peak, c_angle, c_loc, c_T, c_corr))

    mm = None if map_mask is None else cv2.erode(np.asarray(map_mask, np.uint8), np.ones((5, 5), np.uint8)) > 0
    # --- fine sweep around the coarse peak ---------------------------------------------
    qf, _ = qf_.level(ff)
    mf_full = map_features[ff] if map_features and ff in map_features else orientation_field(_shrink(m, ff), config.orientation_sigma_px)
    fine_angles = c_angle + np.radians(config.fine_step_deg) * np.arange(
        -int(round(config.coarse_step_deg / config.fine_step_deg)), int(round(config.coarse_step_deg / config.fine_step_deg)) + 1)
    A_f = np.vstack([A, [0, 0, 1.0]])
    S = np.array([[ff, 0, (ff - 1) / 2.0], [0, ff, (ff - 1) / 2.0], [0, 0, 1.0]])
    A_level = (np.linalg.inv(S) @ A_f @ S)[:2]  # fine-level query px → fine-level map px
    centre_q = np.array([(qf.shape[1] - 1) / 2.0, (qf.shape[0] - 1) / 2.0, 1.0])
    centre_m = A_level @ centre_q
    pad = config.fine_search_px + int(np.ceil(0.75 * max(qf.shape[:2]))) + 2
    c0 = int(max(0, np.floor(centre_m[0]) - pad))
    r0 = int(max(0, np.floor(centre_m[1]) - pad))
    c1 = int(min(mf_full.shape[1], np.ceil(centre_m[0]) + pad + 1))
    r1 = int(min(mf_full.shape[0], np.ceil(centre_m[1]) + pad + 1))
    fine = _sweep(mf_full[r0:r1, c0:c1], lambda a: qf_.template(ff, a), fine_angles)
    score = c_peak
    if fine is not None:
        f_peak, f_angle, f_loc, f_T, _ = fine
        A_fine = _scaled_affine(_sweep_affine(f_T, (f_loc[0] + c0, f_loc[1] + r0)), ff)
        moved = np.hypot(*(A_fine @ np.array([(q.shape[1] - 1) / 2, (q.shape[0] - 1) / 2, 1.0]) - A @ np.array([(q.shape[1] - 1) / 2, (q.shape[0] - 1) / 2, 1.0])))
        if moved <= 2.0 * fc * (config.fine_search_px + 1):
            A, score = A_fine, f_peak

    # --- ECC affine ----------------------------------------------------------------------
    cov_px = np.eye(2) * 0.25 * (ff**2)  # a fine-level pixel, uniform: without ECC
    ecc_ok = False
    if config.ecc:
        got = _ecc(qf_.ecc_template(), qm, m, mm, A, config, gsd_m)
        if got is not None:
            A, score, cov_px = got
            ecc_ok = True
    floor_px2 = (config.covariance_floor_m / gsd_m) ** 2
    cov_px = cov_px + floor_px2 * np.eye(2)
    rotation = float(np.arctan2(A[1, 0], A[0, 0]))
    scale = float(np.sqrt(abs(np.linalg.det(A[:, :2]))))
    return Registration(A=A, score=float(score), sweep_peak=c_peak, second_peak=second, sharpness=c_peak - second,
                        rotation_rad=rotation, scale=scale, cov_px=cov_px, ecc_converged=ecc_ok)


def _ecc(tpl, qm, m, mm, A0, config: RegistrationConfig, gsd_m: float):
    """ECC affine from ``A0`` (query → map); returns (A, ecc coefficient, 2×2 cov px²) or None.

    ECC warps its *input* onto its *template*: template = query, input = map, and the
    warp maps query pixels to map pixels, as ``A``. The map is cropped around the
    query's footprint first (ECC's cost grows with the input image)."""
    import cv2

    h, w = tpl.shape
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float) @ A0.T
    pad = 8 + int(np.ceil(config.ecc_max_shift_m / gsd_m))
    c0 = int(max(0, np.floor(corners[:, 0].min()) - pad))
    r0 = int(max(0, np.floor(corners[:, 1].min()) - pad))
    c1 = int(min(m.shape[1], np.ceil(corners[:, 0].max()) + pad + 1))
    r1 = int(min(m.shape[0], np.ceil(corners[:, 1].max()) + pad + 1))
    if c1 - c0 < 16 or r1 - r0 < 16:
        return None
    inp = _ecc_image(m[r0:r1, c0:c1], config)
    inp_mask = np.ones(inp.shape, np.uint8) if mm is None else mm[r0:r1, c0:c1].astype(np.uint8)
    warp = A0.astype(np.float32).copy()
    warp[:, 2] -= (c0, r0)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, config.ecc_iterations, config.ecc_epsilon)
    try:
        rho, warp = cv2.findTransformECCWithMask(tpl, inp.astype(np.float32), qm.astype(np.uint8), inp_mask, warp,
                                                 cv2.MOTION_AFFINE, criteria, 1)
    except cv2.error:
        return None
    A = warp.astype(float)
    A[:, 2] += (c0, r0)
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0, 1.0])
    if not np.all(np.isfinite(A)) or np.hypot(*(A @ centre - A0 @ centre)) * gsd_m > config.ecc_max_shift_m:
        return None
    s = np.sqrt(abs(np.linalg.det(A[:, :2])))
    if abs(s - 1.0) > config.ecc_max_scale_change:
        # an affine that scales past what the height error allows has fitted facades or
        # a wrong structure: a rigid (Euclidean) ECC from the sweep instead
        warp = A0.astype(np.float32).copy()
        warp[:, 2] -= (c0, r0)
        try:
            rho, warp = cv2.findTransformECCWithMask(tpl, inp.astype(np.float32), qm.astype(np.uint8), inp_mask, warp,
                                                     cv2.MOTION_EUCLIDEAN, criteria, 1)
        except cv2.error:
            return None
        A = warp.astype(float)
        A[:, 2] += (c0, r0)
        if not np.all(np.isfinite(A)) or np.hypot(*(A @ centre - A0 @ centre)) * gsd_m > config.ecc_max_shift_m:
            return None
    return A, float(rho), _ecc_covariance(tpl, qm, inp, A, (c0, r0), float(rho), config.correlation_area_px)


def _ecc_image(grey: np.ndarray, config: RegistrationConfig) -> np.ndarray:
    """The image ECC aligns: smoothed gradient magnitude (default; on 12 drone-vs-satellite
    frames 0.36 m median ground-point error against 1.5 m on smoothed grey, whose
    colours differ between the captures) or smoothed grey."""
    import cv2

    img = grey
    if config.ecc_image == "gradient":
        gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
        img = np.sqrt(gx * gx + gy * gy)
    return cv2.GaussianBlur(img, (0, 0), config.ecc_blur_px) if config.ecc_blur_px > 0 else img


def _ecc_covariance(tpl, qm, inp, A, offset, rho: float, correlation_area_px: float) -> np.ndarray:
    """Translation covariance (map px², col/row) at the ECC solution.

    Gauss–Newton on the zero-mean, unit-variance images: residual variance ``1 − ρ²``
    (what the correlation coefficient leaves unexplained), normal matrix ``Σ ∇I ∇Iᵀ``
    of the warped map image over the valid pixels, scaled by the number of pixels per
    independent residual (``correlation_area_px``: neighbouring residuals are not
    independent after smoothing, JPEG and resampling)."""
    import cv2

    h, w = tpl.shape[:2]
    Aw = A.copy()
    Aw[:, 2] -= offset
    warped = cv2.warpAffine(inp.astype(np.float32), Aw.astype(np.float32), (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    valid = qm & (cv2.warpAffine(np.ones(inp.shape[:2], np.float32), Aw.astype(np.float32), (w, h),
                                 flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0.5)
    if valid.sum() < 16:
        return np.eye(2)
    channels = warped.reshape(h, w, -1)
    sd = float(channels[valid].std()) or 1e-6
    N = np.zeros((2, 2))
    for k in range(channels.shape[2]):
        ch = np.ascontiguousarray(channels[..., k])
        gx = cv2.Sobel(ch, cv2.CV_32F, 1, 0, ksize=3) / 8.0
        gy = cv2.Sobel(ch, cv2.CV_32F, 0, 1, ksize=3) / 8.0
        J = np.stack([gx[valid], gy[valid]], axis=1) / sd  # gradient of the normalised image, per query px
        N += J.T @ J
    resid_var = max(1.0 - rho * rho, 1e-4)
    try:
        cov_query = resid_var * correlation_area_px * np.linalg.inv(N)
    except np.linalg.LinAlgError:
        return np.eye(2) * 1e4
    # the gradients are taken in query pixels: to map pixels through A's linear part
    L = A[:, :2]
    return L @ cov_query @ L.T
