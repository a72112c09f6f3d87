"""CVGL fixes in the loop: render → rectify with the estimate → retrieve → register → Fix.

:class:`CvglFixSource` implements :class:`~navfuse.fixsources.InteractiveFixSource`. Per
exposure (``rate_hz``, ``t_first_s`` + k / rate):

1. **Render** the ``drone`` capture at the *truth* camera pose (``sim.camera.render``,
   the scenario's :class:`~sim.camera.model.CameraConfig`), RGB + depth, with the camera
   effects (blur from the truth body rates, noise, vignetting, JPEG) drawn from
   ``default_rng([seed, round(t·1000)])`` — the same exposure gives the same frame.
2. Ask :class:`mgs2net.localize.FrameLocalizer` with the camera pose built from the
   *estimate* (its position, height error included, and attitude), its horizontal
   covariance as the search prior, and its attitude covariance.
3. Fill the :class:`~navfuse.records.Fix`: the :class:`~navfuse.records.GroundPointObservation`
   (the map point on the optical-axis ray, ``ray_c`` = (0, 0, 1), with the camera mount
   of the configuration), the heading (estimated body yaw + the registration's rotation)
   with its σ, the pseudo-position (drone lat/lon with the estimate's attitude) for
   MAVLink's GPS path, the calibrated confidence, and the provenance. ``t_arrival = t +
   latency_s``.
4. **Correlated errors.** The registration meets the same structures in overlapping views, so
   the errors of consecutive fixes are correlated over tens of metres of ground (measured over
   the Helsinki OSM world: 0.70–0.74 between fixes 13 m apart, 0.17–0.31 at 61–64 m, an
   exponential of ≈ 40 m; ``docs/results/closed_loop.md``). An estimator fusing them as
   independent averages a bias as if it were noise. Each fix's covariances (ground point and
   pseudo-position) are therefore multiplied by ``(1 + ρ) / (1 − ρ)``, ``ρ = exp(−d / L)``,
   ``d`` the ground the measured point moved since the previous fix, ``L`` =
   ``error_correlation_m`` (:func:`correlated_error_inflation`): for a state that stays put,
   sequential fusion of the inflated fixes reports exactly the generalised-least-squares
   variance of the first-order Gauss–Markov error (the first fix full, every later one
   ``(1 − ρ)/(1 + ρ)`` of a fix's information). The factor, ``ρ`` and ``d`` are in the
   provenance (``details["error_correlation"]``).

Truth is used to render and, in ``FixOutcome.details``, to score (``truth_*`` keys) —
never to localise. Bad frames or estimates give ``FixOutcome(fix=None, reason=...)``;
``observe`` does not raise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from mgs2net.localize import FrameLocalizer, GeoMap, LocalizerConfig
from mgs2net.register import RegistrationConfig
from navfuse.fixsources import FixOutcome
from navfuse.records import Fix, FixProvenance, GeoOrigin, GroundPointObservation, NavEstimate
from sim.camera.effects import ExposureConfig
from sim.camera.model import CameraConfig


class CvglSourceConfig(BaseModel):
    """What a CVGL fix source needs (paths, s, Hz, m).

    ``model``: a checkpoint path, or ``"shipped"`` for the packaged model (loaded through
    ``mgs2net.shipped.load_shipped_model`` where it exists). ``gallery``: the gallery cache
    (``.npz`` + ``.json``, see :class:`mgs2net.index.Gallery`); ``map``: the map
    orthophoto cache (:class:`mgs2net.localize.GeoMap`); ``calibration``: a saved
    calibration (:func:`mgs2net.calibration.load_confidence_calibration`: a margin-only
    :class:`~mgs2net.calibration.ConfidenceCalibration`, a
    :class:`~mgs2net.calibration.RegistrationAwareCalibration`, or a
    :class:`~mgs2net.calibration.FixCalibration` holding both and its default, of which
    ``calibration_kind`` picks one). Without one, the packaged fix calibration of the
    shipped model (``mgs2net/weights/mgs2net_cpu_fix_calibration.json``) is used when it
    was fitted on this model's margins, else the checkpoint's margin calibration."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = "cvgl"
    model: str = "shipped"
    gallery: str | None = None
    map: str | None = None
    map_cache_dir: str | None = Field(
        None, description="where the map's derived arrays (grey image, DSM, coverage, orientation fields) are kept and "
                          "memory-mapped by later loads (mgs2net.localize.GeoMap.load); None: derived at every load")
    descriptor_cache_dir: str | None = Field(
        None, description="where the model's verified descriptor trace is kept and loaded from by later runs, with "
                          "torch alone (mgs2net.compiled); None: the checkpoint is loaded and traced at every start")
    calibration: str | None = None
    calibration_kind: Literal["default", "margin_only", "with_registration"] = Field(
        "default", description="which calibration of a FixCalibration file (calibration, or the packaged one) sets the confidence")
    rate_hz: float = Field(1.0, gt=0.0, le=30.0)
    t_first_s: float = Field(0.0, ge=0.0)
    latency_s: float = Field(0.25, ge=0.0, le=10.0, description="exposure → fix at the estimator")
    dropouts: list[tuple[float, float]] = []
    camera: CameraConfig = CameraConfig()
    exposure: ExposureConfig | None = ExposureConfig()
    render_gsd_m: float = Field(1.0, gt=0.0, description="DSM cell of the rendered terrain")
    max_range_m: float = Field(700.0, gt=0.0)
    localizer: LocalizerConfig = LocalizerConfig()
    registration: RegistrationConfig = RegistrationConfig()
    min_confidence: float = Field(0.0, ge=0.0, le=1.0, description="fixes below are not sent (reason low_confidence)")
    max_nodata_fraction: float = Field(0.5, ge=0.0, le=1.0, description="frame showing more map no-data → outside_coverage")
    error_correlation_m: float = Field(
        40.0, ge=0.0, description="ground distance over which consecutive fixes' errors decorrelate (exponential, m; "
                                  "0: fixes taken as independent); see correlated_error_inflation")
    max_error_inflation: float = Field(25.0, ge=1.0, description="cap on the covariance factor of a fix over the ground "
                                                                 "of the previous one (a hovering camera)")
    seed: int = Field(0, ge=0)


def correlated_error_inflation(ground_shift_m: float | None, correlation_m: float, cap: float) -> tuple[float, float]:
    """``(factor, ρ)`` for a fix whose measured ground point lies ``ground_shift_m`` from the
    previous fix's (None: no previous fix): errors correlated as ``ρ = exp(−d / correlation_m)``
    (a first-order Gauss–Markov process along the ground track), factor ``(1 + ρ)/(1 − ρ)``
    capped at ``cap``; ``correlation_m`` 0 → (1, 0)."""
    if ground_shift_m is None or correlation_m <= 0.0 or not np.isfinite(ground_shift_m):
        return 1.0, 0.0
    rho = float(np.exp(-max(float(ground_shift_m), 0.0) / float(correlation_m)))
    if rho >= 1.0:
        return float(cap), rho
    return float(min((1.0 + rho) / (1.0 - rho), cap)), rho


class CvglFixSource:
    """The CVGL sensor as an interactive fix source (see module doc)."""

    def __init__(self, config: CvglSourceConfig, source, localizer: FrameLocalizer) -> None:
        self.config = config
        self.name = config.name
        self.source = source
        self.localizer = localizer
        self.frames = 0
        self.last_result = None
        self.last_nodata_fraction = 0.0
        #: measured ground point (NE, m) of the last fix sent, for the error correlation
        self._last_ground_ne: np.ndarray | None = None

    @classmethod
    def from_config(cls, config: CvglSourceConfig, source, model=None, loaded=None) -> "CvglFixSource":
        """Load the model (unless given: ``model`` alone, or ``loaded``, what :func:`load_model_spec`
        returned for ``config.model``), gallery, map and calibration named in ``config``."""
        from mgs2net.index import Gallery, model_fingerprint

        shipped_calibration, data = None, None
        if loaded is None and model is None:
            loaded = load_model_spec(config.model, config.descriptor_cache_dir)
        if loaded is not None:
            model, shipped_calibration, data = loaded
            check_model_data_settings(data, config.model)
        if config.gallery is None or config.map is None:
            raise ValueError("CvglSourceConfig.gallery and .map must name the gallery and map caches "
                             "(build them with mgs2net.localize.build_area_gallery)")
        model_hash = model_fingerprint(model)
        gallery = Gallery.load(config.gallery, expected_model_hash=model_hash)
        trained_tile = getattr(data, "tile_size_m", None)
        if trained_tile is not None and abs(float(trained_tile) - gallery.tile_size_m) > 1e-6:
            raise ValueError(f"gallery {config.gallery} has {gallery.tile_size_m} m tiles, model {config.model!r} was trained on "
                             f"{trained_tile} m tiles")
        geomap = GeoMap.load(config.map, config.map_cache_dir)
        calibration, registration_calibration, localizer_config = resolve_calibration(config, model_hash, shipped_calibration)
        localizer = FrameLocalizer(model, gallery, geomap, localizer_config, config.registration, calibration,
                                   registration_calibration, model_hash=None)
        if config.descriptor_cache_dir is not None and loaded is not None and not hasattr(model, "stored_fingerprint"):
            from functools import partial

            from mgs2net.compiled import checkpoint_path, store_descriptor

            localizer.trace_store = partial(store_descriptor, config.descriptor_cache_dir, checkpoint_path(config.model),
                                            fingerprint=model_hash, config=model.config, calibration=shipped_calibration,
                                            data=data)
        return cls(config, source, localizer)

    # -- InteractiveFixSource ---------------------------------------------------------------
    def exposure_times(self, t_start: float, t_end: float) -> np.ndarray:
        period = 1.0 / self.config.rate_hz
        k0 = int(np.ceil((t_start - self.config.t_first_s) / period - 1e-9))
        k1 = int(np.ceil((t_end - self.config.t_first_s) / period - 1e-9))
        t = self.config.t_first_s + period * np.arange(max(k0, 0), max(k1, 0))
        t = t[(t >= t_start) & (t < t_end)]
        for a, b in self.config.dropouts:
            t = t[(t < a) | (t >= b)]
        return t

    def observe(self, t_exposure: float, truth_sample, estimate: NavEstimate | None, origin: GeoOrigin) -> FixOutcome:
        try:
            return self._observe(float(t_exposure), truth_sample, estimate, origin)
        except Exception as err:  # a flight must survive any one frame
            return FixOutcome(float(t_exposure), None, "bad_input", {"error": f"{type(err).__name__}: {err}"})

    # -- the work -----------------------------------------------------------------------------
    def render(self, t_exposure: float, truth_sample):
        """(rgb, depth, truth camera pose) of the exposure (drone capture, effects on)."""
        from sim.camera.effects import apply_exposure, noise_draw, omega_camera
        from sim.camera.model import camera_pose, quat_to_rot
        from sim.camera.render import render_view
        from sim.lanes import submit

        cam = self.config.camera
        pose = camera_pose(truth_sample["p_ned"], truth_sample["q_nb"], cam, t_exposure)
        noise = None
        ex = self.config.exposure
        if ex is not None:
            rng = np.random.default_rng([self.config.seed, int(round(t_exposure * 1000.0))])
            if ex.read_noise_dn > 0 or ex.shot_noise_gain > 0:  # drawn on another lane while the frame renders
                noise = submit(noise_draw, rng, (cam.height, cam.width, 3))
        frame = render_view(self.source, pose, "drone", gsd_m=self.config.render_gsd_m, max_range_m=self.config.max_range_m)
        self.last_nodata_fraction = float(getattr(frame, "nodata_fraction", 0.0))
        hit = np.isfinite(frame.depth_m)
        far = max(self.config.max_range_m, float(frame.depth_m[hit].max()) if hit.any() else 0.0)
        depth = np.where(hit, frame.depth_m, far).astype(np.float32)
        rgb = frame.rgb
        if ex is not None:
            omega_c = omega_camera(truth_sample["omega_ib_b"], quat_to_rot(truth_sample["q_nb"]), pose.R_nc)
            rgb = apply_exposure(rgb, pose.intrinsics, omega_c, ex, rng, None if noise is None else noise.result())
        self.frames += 1
        return rgb, depth, pose

    def _observe(self, t: float, truth_sample, estimate: NavEstimate | None, origin: GeoOrigin) -> FixOutcome:
        import time

        if estimate is None:
            return FixOutcome(t, None, "no_estimate")
        if not (np.all(np.isfinite(estimate.p_ned)) and np.all(np.isfinite(estimate.q_nb))):
            return FixOutcome(t, None, "bad_input", {"error": "estimate state is not finite"})
        if not np.all(np.isfinite(estimate.cov)):
            return FixOutcome(t, None, "bad_input", {"error": "estimate covariance is not finite"})
        t0 = time.perf_counter()
        rgb, depth, truth_pose = self.render(t, truth_sample)
        render_ms = 1e3 * (time.perf_counter() - t0)
        if self.last_nodata_fraction > self.config.max_nodata_fraction:
            return FixOutcome(t, None, "outside_coverage", {"nodata_fraction": self.last_nodata_fraction,
                                                            "ms": {"render": render_ms}})
        outcome = self.measure(t, rgb, depth, estimate, origin, truth_sample, render_ms)
        return self._with_correlated_errors(outcome) if outcome.fix is not None and self.config.error_correlation_m > 0 else outcome

    def _with_correlated_errors(self, outcome: FixOutcome) -> FixOutcome:
        """The outcome with its fix's covariances inflated for the error it shares with the
        previous fix (module doc, item 4)."""
        from dataclasses import replace

        ground_ne = np.asarray(self.last_result.ground_ne_m, float)
        shift = None if self._last_ground_ne is None else float(np.hypot(*(ground_ne - self._last_ground_ne)))
        self._last_ground_ne = ground_ne
        factor, rho = correlated_error_inflation(shift, self.config.error_correlation_m, self.config.max_error_inflation)
        fix = outcome.fix
        record = {"ground_shift_m": shift, "rho": rho, "inflation": factor}
        gp = replace(fix.ground_point, cov_ne_m2=np.asarray(fix.ground_point.cov_ne_m2) * factor)
        provenance = replace(fix.provenance, details={**fix.provenance.details, "error_correlation": record})
        fix = replace(fix, cov_ne=np.asarray(fix.cov_ne) * factor, ground_point=gp, provenance=provenance)
        return FixOutcome(outcome.t, fix, outcome.reason, {**outcome.details, "error_correlation": record})

    def measure(self, t: float, rgb, depth, estimate: NavEstimate, origin: GeoOrigin, truth_sample=None,
                render_ms: float | None = None, global_search: bool = False) -> FixOutcome:
        """Frame + estimate → outcome (the part after rendering; the benchmark calls it)."""
        from sim.camera.model import R_bc_mount, camera_pose, quat_to_rot, yaw_of

        cam = self.config.camera
        pose_est = camera_pose(estimate.p_ned, estimate.q_nb, cam, t)
        result = self.localizer.localize(rgb, depth, pose_est, estimate.cov[0:2, 0:2], estimate.cov[6:9, 6:9], global_search)
        self.last_result = result  # the full result (descriptor, registration) for benchmarks and debugging
        details = dict(result.details)
        if render_ms is not None:
            details.setdefault("ms", {})["render"] = render_ms
        truth = _score(truth_sample, cam, result, estimate, pose_est) if truth_sample is not None else {}
        details.update(truth)
        if not result.ok:
            return FixOutcome(t, None, result.reason, details)
        if result.confidence < self.config.min_confidence:
            return FixOutcome(t, None, "low_confidence", details)
        g = result.ground_ne_m
        g_lat, g_lon, g_alt = origin.to_geodetic(np.array([g[0], g[1], -result.ground_h_m]))
        ground = GroundPointObservation(
            lat_deg=float(g_lat), lon_deg=float(g_lon), alt_m=float(g_alt), cov_ne_m2=result.cov_ne_m2,
            ray_c=result.ray_c, R_bc_mount=R_bc_mount(np.radians(cam.gimbal_pitch_deg), np.radians(cam.gimbal_yaw_deg)),
            lever_arm_b_m=np.asarray(cam.lever_arm_b_m, float), stabilized=cam.stabilized)
        drone_ne = result.drone_ne_m - (pose_est.p_ned[:2] - np.asarray(estimate.p_ned)[:2])
        d_lat, d_lon, _ = origin.to_geodetic(np.array([drone_ne[0], drone_ne[1], estimate.p_ned[2]]))
        yaw = _wrap(yaw_of(quat_to_rot(estimate.q_nb)) + result.yaw_correction_rad)
        reg = result.registration
        provenance = FixProvenance(
            source=self.name, tile_id=result.tile_id, top1_similarity=result.top1_similarity,
            top2_similarity=result.top2_similarity, search_mode=result.search_mode, registration_score=reg.score,
            registration_second_peak=reg.second_peak,
            details={k: v for k, v in details.items() if not k.startswith("truth_")})
        fix = Fix(t=t, t_arrival=t + self.config.latency_s, lat_deg=float(d_lat), lon_deg=float(d_lon),
                  cov_ne=result.drone_cov_ne_m2, confidence=float(np.clip(result.confidence, 0.0, 1.0)), provenance=provenance,
                  ground_point=ground, yaw_rad=yaw, yaw_sigma_rad=result.yaw_sigma_rad)
        if truth:
            details["truth_yaw_error_deg"] = float(np.degrees(_wrap(yaw - yaw_of(quat_to_rot(truth_sample["q_nb"])))))
        return FixOutcome(t, fix, "", details)


PACKAGED_FIX_CALIBRATION = Path(__file__).resolve().parents[2] / "mgs2net" / "weights" / "mgs2net_cpu_fix_calibration.json"


def resolve_calibration(config: CvglSourceConfig, model_hash: str, fallback=None):
    """``(margin calibration, registration-aware calibration or None, localizer config)``
    for ``config``: its ``calibration`` file (any kind, see :class:`CvglSourceConfig`), or
    the packaged fix calibration when it was fitted on this model (``model_hash``), or
    ``fallback`` (the checkpoint's margin calibration). A fix calibration fitted on
    another model is refused: its margins mean something else."""
    from mgs2net.calibration import (ConfidenceCalibration, FixCalibration, RegistrationAwareCalibration,
                                     load_confidence_calibration)

    loaded, path = None, config.calibration
    if path is not None:
        loaded = load_confidence_calibration(path)
    elif PACKAGED_FIX_CALIBRATION.is_file():
        packaged = load_confidence_calibration(PACKAGED_FIX_CALIBRATION)
        if isinstance(packaged, FixCalibration) and packaged.model_hash == model_hash:
            loaded, path = packaged, PACKAGED_FIX_CALIBRATION
    loc = config.localizer
    if loaded is None:
        if config.calibration_kind == "with_registration":
            raise ValueError("calibration_kind 'with_registration' needs a calibration file that holds one "
                             "(CvglSourceConfig.calibration; fit it with benchmarks/cvgl_fixes.py --save-calibration)")
        return fallback, None, loc
    if isinstance(loaded, ConfidenceCalibration):
        if config.calibration_kind == "with_registration":
            raise ValueError(f"{path}: a margin-only calibration, but calibration_kind is 'with_registration'")
        return loaded, None, loc
    if isinstance(loaded, RegistrationAwareCalibration):
        if config.calibration_kind == "margin_only":
            raise ValueError(f"{path}: a registration-aware calibration, but calibration_kind is 'margin_only'")
        return fallback, loaded, loc
    if loaded.model_hash is not None and loaded.model_hash != model_hash:
        raise ValueError(f"{path}: fitted on the margins of model {loaded.model_hash}, this model is {model_hash}: "
                         "refit it (benchmarks/cvgl_fixes.py --save-calibration)")
    kind = loaded.default if config.calibration_kind == "default" else config.calibration_kind
    if kind == "with_registration" and loaded.with_registration is None:
        raise ValueError(f"{path}: holds no registration-aware calibration")
    loc = loc.model_copy(update={"confidence_margin": loaded.margin})
    return loaded.margin_only, loaded.with_registration if kind == "with_registration" else None, loc


def _score(truth_sample, cam: CameraConfig, result, estimate: NavEstimate, pose_est) -> dict:
    """Scoring against truth, for logs and benchmarks only."""
    from mgs2net.localize import centre_ground_point
    from sim.camera.model import camera_pose

    pose = camera_pose(truth_sample["p_ned"], truth_sample["q_nb"], cam)
    g_true = centre_ground_point(pose, -result.details.get("ground_h_m", 0.0))
    out = {"truth_ground_ne_m": None if g_true is None else g_true.tolist(),
           "truth_estimate_error_m": float(np.hypot(*(np.asarray(estimate.p_ned)[:2] - truth_sample["p_ned"][:2])))}
    if result.ok and g_true is not None:
        out["truth_ground_error_m"] = float(np.hypot(*(result.ground_ne_m - g_true)))
        drone = result.drone_ne_m - (pose_est.p_ned[:2] - np.asarray(estimate.p_ned)[:2])
        out["truth_fix_error_m"] = float(np.hypot(*(drone - truth_sample["p_ned"][:2])))
    return out


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def load_model_spec(spec: str, descriptor_cache_dir: str | Path | None = None):
    """``(model, calibration or None, data settings or None)`` from ``"shipped"`` (the
    packaged model) or a checkpoint path. With ``descriptor_cache_dir``, the checkpoint's
    descriptor stored there by an earlier run (:mod:`mgs2net.compiled`: loaded with torch alone,
    and only when it reproduces its reference descriptor to the bit) stands in for the model."""
    if descriptor_cache_dir is not None:
        from mgs2net.compiled import checkpoint_path, load_descriptor

        stored = load_descriptor(descriptor_cache_dir, checkpoint_path(spec))
        if stored is not None:
            return stored
    try:
        import mgs2net.shipped as shipped
    except ImportError:
        shipped = None
    if spec == "shipped":
        if shipped is None:
            raise ValueError("model 'shipped' asked for, but this installation has no mgs2net.shipped: give a checkpoint path")
        bundle = shipped.load_shipped_model()
        return bundle.model, bundle.calibration, bundle.data
    if shipped is not None and hasattr(shipped, "load_checkpoint_bundle"):
        bundle = shipped.load_checkpoint_bundle(Path(spec))
        return bundle.model, bundle.calibration, bundle.data
    from mgs2net.model.net import load_model

    return load_model(Path(spec)), None, None


def check_model_data_settings(data, model_spec: str) -> None:
    """A model trained on raw oblique frames cannot read rectified views (and back):
    ``data`` is the checkpoint's recorded :class:`~mgs2net.shipped.DataSettings` (None: not recorded)."""
    if data is None:
        return
    if getattr(data, "query", "rectified") != "rectified":
        raise ValueError(f"model {model_spec!r} was trained on {data.query!r} queries; the CVGL source feeds rectified views")


def cvgl_source_from_scenario(scenario, source, config: CvglSourceConfig | None = None, model=None) -> CvglFixSource:
    """A CVGL source for a :class:`~sim.scenario.Scenario`: the scenario's seed and, where
    the scenario names one, its camera; everything else from ``config``."""
    config = config or CvglSourceConfig()
    updates = {"seed": int(scenario.seed)}
    camera = getattr(scenario, "camera", None)
    if isinstance(camera, CameraConfig):
        updates["camera"] = camera
    return CvglFixSource.from_config(config.model_copy(update=updates), source, model)
