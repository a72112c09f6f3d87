"""IMU noise for the filters from what a user has: a datasheet, a static log, or a simulator grade.

The filters take continuous-time densities in SI units (:class:`~navfuse.estimators.base.ImuNoise`):
white noise ``N`` (gyro rad/s/√Hz, accelerometer m/s²/√Hz) and a bias random walk ``K``
(rad/s²/√Hz, m/s³/√Hz). Datasheets give them in other units and sometimes as other
quantities (IEEE Std 952 / 1293 Allan-variance terms):

* angle random walk ARW in °/√h: ``N = ARW · (π/180) / 60`` (1/√h = 1/(60 √s));
* rate noise density in °/s/√Hz: ``N = x · π/180``;
* velocity random walk VRW in m/s/√h: ``N = VRW / 60``; accelerometer noise density in
  µg/√Hz (or mg/√Hz): ``N = x · 1e-6 · g₀``;
* rate random walk in °/h/√h: ``K = x · (π/180) / 3600 / 60``;
* bias instability ``B`` (°/h, µg): the floor of the Allan-deviation curve, a flicker
  process no finite random walk reproduces. The filter models it as the random walk whose
  Allan deviation ``K·√(τ/3)`` reaches ``B`` at the averaging time ``τ_B`` of the floor
  (``bias_instability_tau_s``, read off the datasheet's Allan plot; 100 s by default):
  ``K = B · √(3 / τ_B)``. Over shorter horizons this random walk is the conservative side
  of the flicker floor, which is what a filter between fixes needs.

From a static log, :func:`fit_allan` fits ``σ²(τ) = N²/τ + (2 ln2/π) B² + K² τ/3`` (white
noise, bias instability, random walk) by non-negative least squares to the overlapping
Allan variance of :func:`sim.sensors.allan.allan_deviation`.
"""

from __future__ import annotations

import math

import numpy as np

G0_MPS2 = 9.80665
DEG = math.pi / 180.0
#: Default averaging time of a datasheet's bias-instability floor, s.
BIAS_INSTABILITY_TAU_S = 100.0


def arw_deg_sqrt_h_to_si(arw_deg_sqrt_h: float) -> float:
    """Angle random walk °/√h → rad/s/√Hz."""
    return float(arw_deg_sqrt_h) * DEG / 60.0


def vrw_mps_sqrt_h_to_si(vrw_mps_sqrt_h: float) -> float:
    """Velocity random walk m/s/√h → m/s²/√Hz."""
    return float(vrw_mps_sqrt_h) / 60.0


def rate_random_walk_deg_h_sqrt_h_to_si(rrw: float) -> float:
    """Rate random walk °/h/√h → rad/s²/√Hz."""
    return float(rrw) * DEG / 3600.0 / 60.0


def bias_instability_to_random_walk(bias_instability: float, tau_s: float = BIAS_INSTABILITY_TAU_S) -> float:
    """The random walk density whose Allan deviation reaches ``bias_instability`` at ``tau_s``:
    ``K = B·√(3/τ)`` (same unit as ``B`` per √s)."""
    if not tau_s > 0:
        raise ValueError(f"bias_instability_tau_s must be > 0, got {tau_s}")
    return float(bias_instability) * math.sqrt(3.0 / float(tau_s))


def _one(name_a: str, a, name_b: str, b, what: str) -> float:
    if (a is None) == (b is None):
        raise ValueError(f"ImuNoise.from_datasheet: give exactly one of {name_a} or {name_b} for the {what}")
    return a if a is not None else b


def datasheet_densities(
    *,
    gyro_arw_deg_sqrt_h: float | None = None,
    gyro_noise_density_deg_s_sqrt_hz: float | None = None,
    gyro_bias_instability_deg_h: float | None = None,
    gyro_rate_random_walk_deg_h_sqrt_h: float | None = None,
    accel_vrw_mps_sqrt_h: float | None = None,
    accel_noise_density_ug_sqrt_hz: float | None = None,
    accel_bias_instability_ug: float | None = None,
    accel_bias_rw_mps3_sqrt_hz: float | None = None,
    gyro_turn_on_bias_deg_s: float | None = None,
    accel_turn_on_bias_mg: float | None = None,
    bias_instability_tau_s: float = BIAS_INSTABILITY_TAU_S,
) -> dict[str, float]:
    """SI densities (the :class:`~navfuse.estimators.base.ImuNoise` field names) from datasheet units.

    White noise: ARW *or* the rate noise density (gyro), VRW *or* the noise density
    (accelerometer). Bias: a rate random walk / random walk density when the datasheet
    gives one, else the bias instability (converted with ``bias_instability_tau_s``).
    Turn-on bias σ (optional): °/s and mg.
    """
    g_arw = _one("gyro_arw_deg_sqrt_h", gyro_arw_deg_sqrt_h, "gyro_noise_density_deg_s_sqrt_hz",
                 gyro_noise_density_deg_s_sqrt_hz, "gyro white noise")
    gyro_noise = arw_deg_sqrt_h_to_si(g_arw) if gyro_arw_deg_sqrt_h is not None else g_arw * DEG
    a_n = _one("accel_vrw_mps_sqrt_h", accel_vrw_mps_sqrt_h, "accel_noise_density_ug_sqrt_hz",
               accel_noise_density_ug_sqrt_hz, "accelerometer white noise")
    accel_noise = vrw_mps_sqrt_h_to_si(a_n) if accel_vrw_mps_sqrt_h is not None else a_n * 1e-6 * G0_MPS2
    g_b = _one("gyro_rate_random_walk_deg_h_sqrt_h", gyro_rate_random_walk_deg_h_sqrt_h, "gyro_bias_instability_deg_h",
               gyro_bias_instability_deg_h, "gyro bias")
    if gyro_rate_random_walk_deg_h_sqrt_h is not None:
        gyro_bias_rw = rate_random_walk_deg_h_sqrt_h_to_si(g_b)
    else:
        gyro_bias_rw = bias_instability_to_random_walk(g_b * DEG / 3600.0, bias_instability_tau_s)
    a_b = _one("accel_bias_rw_mps3_sqrt_hz", accel_bias_rw_mps3_sqrt_hz, "accel_bias_instability_ug",
               accel_bias_instability_ug, "accelerometer bias")
    if accel_bias_rw_mps3_sqrt_hz is not None:
        accel_bias_rw = float(a_b)
    else:
        accel_bias_rw = bias_instability_to_random_walk(a_b * 1e-6 * G0_MPS2, bias_instability_tau_s)
    out = {"gyro_noise": gyro_noise, "gyro_bias_rw": gyro_bias_rw, "accel_noise": accel_noise, "accel_bias_rw": accel_bias_rw}
    if gyro_turn_on_bias_deg_s is not None:
        out["gyro_bias_sigma0"] = float(gyro_turn_on_bias_deg_s) * DEG
    if accel_turn_on_bias_mg is not None:
        out["accel_bias_sigma0"] = float(accel_turn_on_bias_mg) * 1e-3 * G0_MPS2
    bad = {k: v for k, v in out.items() if not (math.isfinite(v) and v > 0)}
    if bad:
        raise ValueError(f"ImuNoise.from_datasheet: values must be positive and finite, got {bad}")
    return out


def allan_taus(n_samples: int, dt_s: float, per_decade: int = 8) -> np.ndarray:
    """Log-spaced averaging times from 2 samples to a ninth of the log, s (unique sample multiples)."""
    m_max = max(2, (n_samples - 1) // 9)
    m = np.unique(np.round(np.logspace(math.log10(2), math.log10(m_max), per_decade * 6)).astype(int))
    return m * dt_s


def fit_allan(rate: np.ndarray, dt_s: float) -> dict[str, np.ndarray]:
    """White noise ``N``, bias instability ``B`` and random walk ``K`` per axis of a static log.

    ``rate``: ``[n]`` or ``[n, k]`` samples (rad/s or m/s²) every ``dt_s``. Non-negative least
    squares of the Allan variance (relative weights: each τ's variance divided by its value)
    on ``[1/τ, 2 ln2/π, τ/3]``. Returns ``{"N", "B", "K", "taus", "adev"}`` (arrays of ``k``).
    """
    from scipy.optimize import nnls

    from sim.sensors.allan import allan_deviation

    y = np.asarray(rate, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if len(y) < 100 or not np.all(np.isfinite(y)):
        raise ValueError(f"fit_allan: need ≥ 100 finite samples, got {len(y)} (finite: {bool(np.all(np.isfinite(y)))})")
    y = y - y.mean(axis=0)
    taus = allan_taus(len(y), dt_s)
    adev = allan_deviation(y, dt_s, taus)
    A = np.column_stack([1.0 / taus, np.full_like(taus, 2.0 * math.log(2.0) / math.pi), taus / 3.0])
    N, B, K = (np.zeros(y.shape[1]) for _ in range(3))
    for axis in range(y.shape[1]):
        var = adev[:, axis] ** 2
        w = 1.0 / var  # relative residuals: every decade of τ counts alike
        coef, _ = nnls(A * w[:, None], var * w)
        N[axis], B[axis], K[axis] = np.sqrt(coef)
    return {"N": N, "B": B, "K": K, "taus": taus, "adev": adev}


def densities_from_allan(gyro_rate: np.ndarray, accel_rate: np.ndarray, dt_s: float,
                         bias_instability_tau_s: float = BIAS_INSTABILITY_TAU_S) -> dict[str, float]:
    """Filter densities from a static log (worst axis of each triad): ``N`` as fitted; the bias
    random walk is the larger of the fitted ``K`` and the bias instability converted as a
    datasheet's (:func:`bias_instability_to_random_walk`) — a log too short to show the
    random walk still shows the floor."""
    out = {}
    for name, rate in (("gyro", gyro_rate), ("accel", accel_rate)):
        fit = fit_allan(rate, dt_s)
        out[f"{name}_noise"] = float(np.max(fit["N"]))
        k_floor = bias_instability_to_random_walk(float(np.max(fit["B"])), bias_instability_tau_s)
        out[f"{name}_bias_rw"] = float(max(np.max(fit["K"]), k_floor))
    return out


def grade_densities(grade: str) -> dict[str, float]:
    """The simulator grade's densities and turn-on σ (``sim.sensors.imu.IMU_GRADES``), floored at
    tiny values for the ``ideal`` grade (a filter needs some process noise). The gyro scale
    factor is left unmodelled (``gyro_scale_sigma0`` 0), measured with the grade's 0.5 % on seed 1
    of the fusion study: 2.85 → 2.67 m with odometry (beside the consensus hold), but without
    odometry 15.9 → 22.8 m (16.2 m with the consensus hold and no scale states); and the yaw error
    at the dropout's end on seed 0 of ``benchmarks/reacquisition.py`` stayed 8.2° at σ 2.7°."""
    from sim.sensors.imu import IMU_GRADES

    if grade not in IMU_GRADES:
        raise ValueError(f"unknown IMU grade {grade!r}; known: {sorted(IMU_GRADES)}")
    g, a = IMU_GRADES[grade].gyro, IMU_GRADES[grade].accel
    return {
        "gyro_noise": max(g.noise_density, 1e-6), "gyro_bias_rw": max(g.bias_random_walk, 1e-7),
        "accel_noise": max(a.noise_density, 1e-5), "accel_bias_rw": max(a.bias_random_walk, 1e-6),
        "gyro_bias_sigma0": max(g.turn_on_bias_sigma, 1e-5), "accel_bias_sigma0": max(a.turn_on_bias_sigma, 1e-4),
    }
