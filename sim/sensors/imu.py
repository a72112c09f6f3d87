"""Strapdown IMU error model and grade presets.

Measurement model, per axis triad (gyro and accelerometer alike)::

    y = Q( clip( (I + S + M) x + b_on + b_rw(t) + n ) )

* ``x``: truth (specific force ``f_b`` m/s² or inertial rate ``omega_ib_b`` rad/s, body FRD);
* ``S = diag(s)``: scale-factor errors, ``M``: small non-orthogonality (off-diagonal,
  rad), both drawn once at turn-on;
* ``b_on``: turn-on bias, drawn once; ``b_rw``: bias random walk,
  ``b_k = b_{k-1} + σ_b √Δt · w_k`` (``σ_b`` in unit/s/√Hz);
* ``n``: white noise, ``σ_d = σ / √Δt`` (``σ`` the continuous density, unit/√Hz);
* ``clip``: the full-scale range; ``Q``: rounding to the least significant bit.

Every process draws from its own generator, so a flight produced block by block gives
bit-identical output to one produced in a single block.

Grade presets (continuous densities; see also ``/work/shared/REFERENCE.md``):

* ``consumer`` — InvenSense MPU-6000 class (PX4/ArduPilot flight controllers).
  White noise from the MPU-6000 datasheet (PS-MPU-6000A-00 rev 3.4): gyro rate noise
  0.005 °/s/√Hz = 8.73e-5 rad/s/√Hz, accelerometer 400 µg/√Hz = 3.92e-3 m/s²/√Hz. The
  datasheet gives no bias random walk; we use the rotors_simulator defaults
  (3.88e-5 rad/s²/√Hz, 6e-3 m/s³/√Hz), which are the usual MEMS figures in simulation.
  Turn-on bias and scale/misalignment are *residuals after the usual start-up gyro
  calibration and factory accelerometer trim* (the untrimmed datasheet tolerances are
  ±20 °/s, ±50 mg, ±3 % sensitivity, ±2 % cross-axis): gyro 0.1 °/s, accel 10 mg (1σ),
  scale 0.5 %, misalignment 2 mrad. LSB: ±2000 °/s → 1/16.4 °/s; ±16 g → 1/2048 g.
* ``tactical`` — Analog Devices ADIS16448 as characterised for the EuRoC MAV datasets
  (``sensor.yaml`` of EuRoC, Burri et al. 2016): gyro 1.6968e-4 rad/s/√Hz,
  bias RW 1.9393e-5 rad/s²/√Hz; accel 2.0e-3 m/s²/√Hz, bias RW 3.0e-3 m/s³/√Hz.
  Turn-on residuals 0.01 °/s, 1 mg; scale 0.1 %; misalignment 0.05° (datasheet
  axis-to-axis). LSB 0.01 °/s (±1000 °/s), 0.833 mg (±18 g).
* ``ideal`` — no error of any kind: the output equals the truth exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navfuse.records import IMU_DTYPE

G0_MPS2 = 9.80665  # standard gravity, m/s²


@dataclass(frozen=True)
class ImuTriadSpec:
    """Error parameters of one sensor triad (gyro: rad/s; accelerometer: m/s²)."""

    noise_density: float  # unit/√Hz
    bias_random_walk: float  # unit/s/√Hz
    turn_on_bias_sigma: float  # unit, 1σ
    scale_factor_sigma: float  # dimensionless, 1σ
    misalignment_sigma_rad: float  # rad, 1σ of each off-diagonal term
    lsb: float  # unit per least significant bit (0 → no quantization)
    full_scale: float  # unit (inf → no clipping)


@dataclass(frozen=True)
class ImuSpec:
    """An IMU grade: gyro and accelerometer triads."""

    name: str
    gyro: ImuTriadSpec
    accel: ImuTriadSpec


_NO_ERROR = ImuTriadSpec(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.inf)

IMU_GRADES: dict[str, ImuSpec] = {
    "ideal": ImuSpec("ideal", _NO_ERROR, _NO_ERROR),
    "consumer": ImuSpec(
        "consumer",
        gyro=ImuTriadSpec(
            noise_density=math.radians(0.005),  # 0.005 °/s/√Hz
            bias_random_walk=3.88e-5,
            turn_on_bias_sigma=math.radians(0.1),
            scale_factor_sigma=5e-3,
            misalignment_sigma_rad=2e-3,
            lsb=math.radians(1.0 / 16.4),
            full_scale=math.radians(2000.0),
        ),
        accel=ImuTriadSpec(
            noise_density=400e-6 * G0_MPS2,  # 400 µg/√Hz
            bias_random_walk=6.0e-3,
            turn_on_bias_sigma=10e-3 * G0_MPS2,
            scale_factor_sigma=5e-3,
            misalignment_sigma_rad=2e-3,
            lsb=G0_MPS2 / 2048.0,
            full_scale=16.0 * G0_MPS2,
        ),
    ),
    "tactical": ImuSpec(
        "tactical",
        gyro=ImuTriadSpec(
            noise_density=1.6968e-4,
            bias_random_walk=1.9393e-5,
            turn_on_bias_sigma=math.radians(0.01),
            scale_factor_sigma=1e-3,
            misalignment_sigma_rad=math.radians(0.05),
            lsb=math.radians(0.01),
            full_scale=math.radians(1000.0),
        ),
        accel=ImuTriadSpec(
            noise_density=2.0e-3,
            bias_random_walk=3.0e-3,
            turn_on_bias_sigma=1e-3 * G0_MPS2,
            scale_factor_sigma=1e-3,
            misalignment_sigma_rad=math.radians(0.05),
            lsb=0.833e-3 * G0_MPS2,
            full_scale=18.0 * G0_MPS2,
        ),
    ),
}


class TriadErrorModel:
    """Stateful error model of one triad at a fixed sample interval ``dt_s``."""

    def __init__(self, spec: ImuTriadSpec, dt_s: float, seed_seq: np.random.SeedSequence) -> None:
        self.spec = spec
        self.dt_s = float(dt_s)
        const_ss, white_ss, walk_ss = seed_seq.spawn(3)
        const_rng = np.random.default_rng(const_ss)
        self._white_rng = np.random.default_rng(white_ss)
        self._walk_rng = np.random.default_rng(walk_ss)
        self.turn_on_bias = spec.turn_on_bias_sigma * const_rng.standard_normal(3)
        scale = spec.scale_factor_sigma * const_rng.standard_normal(3)
        off_diag = spec.misalignment_sigma_rad * const_rng.standard_normal((3, 3))
        np.fill_diagonal(off_diag, 0.0)
        self.transfer = np.eye(3) + np.diag(scale) + off_diag  # (I + S + M)
        self.bias_walk = np.zeros(3)
        self._error_free = spec == _NO_ERROR
        self._white_sigma = spec.noise_density / math.sqrt(self.dt_s)
        self._walk_step_sigma = spec.bias_random_walk * math.sqrt(self.dt_s)

    @property
    def bias(self) -> np.ndarray:
        """Current total bias (turn-on + random walk), unit of the triad."""
        return self.turn_on_bias + self.bias_walk

    def apply(self, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measure ``truth`` ``[n, 3]``; returns (measurement ``[n, 3]``, bias per sample ``[n, 3]``)."""
        n = len(truth)
        spec = self.spec
        if self._error_free:
            return truth.copy(), np.zeros((n, 3))
        steps = self._walk_step_sigma * self._walk_rng.standard_normal((n, 3))
        # carry the state as the first summand: sequential sums, bit-identical however the stream is chunked
        walk = np.cumsum(np.vstack([self.bias_walk, steps]), axis=0)[1:]
        if n:
            self.bias_walk = walk[-1].copy()
        bias = self.turn_on_bias + walk
        y = truth @ self.transfer.T + bias + self._white_sigma * self._white_rng.standard_normal((n, 3))
        y = np.clip(y, -spec.full_scale, spec.full_scale)
        if spec.lsb > 0.0:
            y = np.round(y / spec.lsb) * spec.lsb
        return y, bias


class ImuModel:
    """An IMU of a given grade sampled at ``rate_hz``; turns truth blocks into ``IMU_DTYPE`` rows."""

    def __init__(self, spec: ImuSpec, rate_hz: float, seed_seq: np.random.SeedSequence) -> None:
        self.spec = spec
        self.rate_hz = float(rate_hz)
        gyro_ss, accel_ss = seed_seq.spawn(2)
        self.gyro = TriadErrorModel(spec.gyro, 1.0 / rate_hz, gyro_ss)
        self.accel = TriadErrorModel(spec.accel, 1.0 / rate_hz, accel_ss)
        #: (t s, gyro bias x y z rad/s, accel bias x y z m/s²) once per second
        self.bias_history: list[tuple[float, ...]] = []
        self._samples = 0

    @classmethod
    def from_grade(cls, grade: str, rate_hz: float, seed_seq: np.random.SeedSequence) -> "ImuModel":
        if grade not in IMU_GRADES:
            raise ValueError(f"unknown IMU grade {grade!r}; known: {sorted(IMU_GRADES)}")
        return cls(IMU_GRADES[grade], rate_hz, seed_seq)

    def measure(self, t: np.ndarray, f_b: np.ndarray, omega_ib_b: np.ndarray) -> np.ndarray:
        """IMU output at times ``t`` (s) for truth ``f_b`` (m/s²) and ``omega_ib_b`` (rad/s), ``[n, 3]``.

        The total biases are also kept once per second in :attr:`bias_history` (evaluation truth).
        """
        out = np.zeros(len(t), dtype=IMU_DTYPE)
        out["t"] = t
        out["f_b"], accel_bias = self.accel.apply(np.asarray(f_b, dtype=float))
        out["omega_b"], gyro_bias = self.gyro.apply(np.asarray(omega_ib_b, dtype=float))
        every = max(1, round(self.rate_hz))
        keep = (np.arange(self._samples, self._samples + len(t)) % every) == 0
        for k in np.flatnonzero(keep):
            self.bias_history.append((float(t[k]), *gyro_bias[k].tolist(), *accel_bias[k].tolist()))
        self._samples += len(t)
        return out
