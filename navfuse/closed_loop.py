"""The closed loop: flight, sensors, fix source and estimator on one simulated clock.

:class:`ClosedLoopRun` advances the JSBSim flight one guidance period at a time
(:class:`~sim.flight.simulator.FlightSimulator`). After each step it feeds the new IMU,
baro, heading and odometry samples and every fix that has *arrived* to the estimator in
arrival order; at each camera exposure it asks the fix source
(:class:`~navfuse.fixsources.InteractiveFixSource`) with the truth sample (to render and
score, never to localise) and ``estimator.estimate_at(t_exposure)``, and queues the fix
the source returns until its ``t_arrival``. Guidance steers by the fused estimate
(:class:`~navfuse.runner.FusedNavigation`), so drift shows as the aircraft leaving its
route; ``open_loop=True`` steers by the truth on the same seed (same sensor noise, same
fix draws per exposure).

GNSS-like fixes (the study's ``gnss`` source, asked at its own rate) reach the estimators
outside the denial windows. Beside the fused estimator runs an IMU-only one (the same
ESKF fed the same GNSS fixes and nothing else), the reference for what the aiding bought.

Nothing grows with flight time: every stream goes to disk as it is produced
(:class:`StreamWriter`: rows appended behind a ``.npy`` header whose row count is written
when the run closes), the estimators' aid logs are drained into ``aid_log.csv`` and the
IMU's bias truth into ``flight/imu_bias.npy`` after each step, the fix log is JSON lines,
and the metrics are computed from those files a chunk at a time (:func:`run_metrics`).
A Ctrl-C ends the loop at a step boundary; the folder is closed the same way
(``metrics.json`` says ``"status": "interrupted"`` and the time reached).

The run folder::

    flight/{truth,imu,baro,heading,airspeed,odometry}.npy + flight/metadata.json
    flight/imu_bias.npy  the IMU's total biases once per second (evaluation truth)
    estimates.npy      truth, fused (state, 3×3 position covariance, 15 variances), IMU-only, at estimate_rate_hz
    aid_log.csv        every aiding update of the fused estimator (PX4 EKF2-style status)
    fixes.jsonl        one line per exposure: fix or reason, accepted/rejected, provenance, truth error
    events.json        estimator events (resets, divergence)
    metrics.json       the metrics (see :func:`run_metrics`), timing, status
    config.json        the validated study file
"""

from __future__ import annotations

import csv
import dataclasses
import heapq
import json
import math
import os
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import AliasChoices, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from navfuse.estimators.base import EstimatorConfig
from navfuse.fixsources.parametric import ParametricFixConfig
from navfuse.records import Fix

# ------------------------------------------------------------------------------------------
# The study file
# ------------------------------------------------------------------------------------------


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class WorldConfig(_Strict):
    """The map the camera sees and the ground track is drawn on (see :mod:`sim.world.sources`).

    ``source``: ``procedural`` (``seed``), ``osm`` (``path`` to a .pbf, default the bundled
    Helsinki extract), ``geotiff`` (``path``, optional ``dsm``), ``xyz`` (``path`` to the
    ``z/x/y`` folder, ``zoom`` default its highest), ``mbtiles`` (``path``) — the CLI's
    ``--source --path --dsm --zoom``.

    A bounded map (GeoTIFF, XYZ, MBTiles) anchors the flight: the local frame's origin is
    the map's centre (the covered point farthest from every edge and hole, at the DSM's
    ground height), or ``lat``/``lon`` where given (``--lat/--lon``); it replaces the
    scenario's origin, and the route's north/east metres are read from there. The
    unbounded worlds take the scenario's origin.
    """

    source: Literal["procedural", "osm", "geotiff", "xyz", "mbtiles"] = "procedural"
    path: str | None = None
    dsm_path: str | None = Field(None, validation_alias=AliasChoices("dsm", "dsm_path"))
    zoom: int | None = Field(None, ge=0, le=24)
    lat: float | None = Field(None, ge=-90.0, le=90.0)
    lon: float | None = Field(None, ge=-180.0, le=180.0)
    seed: int = Field(0, ge=0)

    @property
    def bounded(self) -> bool:
        return self.source in BOUNDED_SOURCES

    @model_validator(mode="after")
    def _paths(self) -> "WorldConfig":
        if self.bounded and self.path is None:
            raise ValueError(f"world.path: world.source {self.source!r} needs a path")
        for name in ("path", "dsm_path"):
            value = getattr(self, name)
            if value is not None and not Path(value).exists():
                raise ValueError(f"world.{name}: {value} does not exist")
        if (self.lat is None) != (self.lon is None):
            raise ValueError("world.lat and world.lon: give both, or neither (the map's centre)")
        if self.lat is not None and not self.bounded:
            raise ValueError(f"world.lat/lon: world.source {self.source!r} takes the scenario's origin")
        return self


#: The world sources that are a user's map with an extent (they anchor the flight's origin).
BOUNDED_SOURCES = ("geotiff", "xyz", "mbtiles")


class CameraSettings(_Strict):
    """The camera (mount, resolution, field of view) and its frame rate (Hz); used by the CVGL source."""

    rate_hz: float = Field(1.0, gt=0.0, le=30.0)
    width: int = Field(256, ge=8, le=4096)
    height: int = Field(256, ge=8, le=4096)
    hfov_deg: float = Field(60.0, gt=1.0, lt=170.0)
    gimbal_pitch_deg: float = Field(0.0, ge=0.0, le=80.0)
    gimbal_yaw_deg: float = 0.0
    stabilized: bool = True
    lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def camera_config(self):
        from sim.camera.model import CameraConfig

        return CameraConfig(**self.model_dump(exclude={"rate_hz"}))


def _default_fixes() -> ParametricFixConfig:
    from navfuse.runner import acceptance_fixes

    return acceptance_fixes()


def _default_gnss() -> ParametricFixConfig:
    from navfuse.runner import default_gnss

    return default_gnss()


class CvglSettings(_Strict):
    """The CVGL source (:class:`navfuse.fixsources.cvgl.CvglSourceConfig`): ``model`` (a checkpoint
    path, or ``"shipped"``), the gallery and map caches (None → built over the route's box with
    :func:`mgs2net.localize.build_area_gallery` into ``cache_dir`` on first use, then reused), an
    optional confidence calibration, and any other :class:`CvglSourceConfig` field in ``options``.
    The camera and its rate come from the study's ``camera``, the seed from the study's seed."""

    model: str = "shipped"
    gallery: str | None = None
    map: str | None = None
    calibration: str | None = None
    cache_dir: str | None = None
    #: None → the tile size the model was trained on (200 m where its checkpoint does not say).
    gallery_tile_size_m: float | None = Field(None, gt=1.0)
    gallery_margin_m: float = Field(250.0, ge=0.0)
    options: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _files_exist(self) -> "CvglSettings":
        if self.model != "shipped" and not Path(self.model).exists():
            raise ValueError(f"fix_source.cvgl.model: {self.model} does not exist")
        for name in ("gallery", "map", "calibration"):
            value = getattr(self, name)
            if value is not None and not Path(value).exists():
                raise ValueError(f"fix_source.cvgl.{name}: {value} does not exist")
        if (self.gallery is None) != (self.map is None):
            raise ValueError("fix_source.cvgl.gallery and .map: give both caches, or neither (built over the route)")
        return self


class FixSourceSettings(_Strict):
    """Which fix source runs after GNSS is lost: ``parametric`` or ``cvgl``."""

    kind: Literal["parametric", "cvgl"] = "parametric"
    parametric: ParametricFixConfig = Field(default_factory=_default_fixes)
    cvgl: CvglSettings = CvglSettings()


class AidSettings(_Strict):
    """Which onboard aids the fused estimator takes (the IMU-only reference takes none)."""

    baro: bool = True
    heading: bool = True
    odometry: bool = True


class MavlinkSettings(_Strict):
    """Stream the fused estimate over MAVLink while flying (``navfuse stream``'s output and link)."""

    output: dict[str, Any] = Field(default_factory=dict)
    link: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _valid(self) -> "MavlinkSettings":
        from navfuse.mavlink.config import LinkConfig, OutputConfig

        OutputConfig.model_validate(self.output)
        LinkConfig.model_validate(self.link)
        return self


class ReportSettings(_Strict):
    """Plots and the HTML page. The map under the ground track is read from the world at
    ``map_gsd_m`` when the track's box is at most ``map_max_km2`` (the procedural city
    rasterises ≈ 25 s/km² on one core); beyond, the plot says it left the map out."""

    plots: bool = True
    html: bool = True
    map_background: bool = True
    map_gsd_m: float = Field(6.0, gt=0.0)
    map_max_km2: float = Field(2.0, ge=0.0)


class RunConfig(_Strict):
    """One closed-loop study file (``navfuse run``). Times s, distances m, rates Hz."""

    #: The flight: a scenario file path, an inline scenario mapping, or None (the shipped default).
    scenario: str | dict[str, Any] | None = None
    world: WorldConfig = WorldConfig()
    camera: CameraSettings = CameraSettings()
    fix_source: FixSourceSettings = FixSourceSettings()
    estimator: EstimatorConfig = EstimatorConfig()
    #: Set the estimator's IMU noise from the scenario's IMU grade.
    imu_noise_from_scenario: bool = True
    gnss: ParametricFixConfig = Field(default_factory=_default_gnss)
    #: GNSS-denial windows ``[start, end]`` (s); ``end`` null → until the end of the flight.
    gnss_denied: list[tuple[float, float | None]] = Field(default_factory=lambda: [(60.0, None)])
    aids: AidSettings = AidSettings()
    mavlink: MavlinkSettings | None = None
    #: Overrides the scenario seed and derives the fix sources' seeds from it.
    seed: int | None = Field(None, ge=0)
    #: Overrides the scenario's duration.
    duration_s: float | None = Field(None, gt=0.0, le=36000.0)
    #: False → guidance steers by the truth (``--open-loop``).
    closed_loop: bool = True
    estimate_rate_hz: float = Field(10.0, gt=0.0, le=200.0)
    #: Loop step, s: the estimator catches up with the flight every step, and guidance reads the
    #: estimate predicted to its own time in between (:class:`PredictedNavigation`). None → the
    #: airframe's default (:data:`DEFAULT_STEP_S`); the airframe's navigation period → no prediction.
    step_s: float | None = Field(None, gt=0.0, le=1.0)
    report: ReportSettings = ReportSettings()

    @field_validator("gnss_denied")
    @classmethod
    def _windows(cls, value):
        last_end = -math.inf
        for i, (a, b) in enumerate(value):
            if a < 0 or (b is not None and not b > a):
                raise ValueError(f"gnss_denied[{i}] = [{a}, {b}]: need 0 ≤ start < end")
            if a < last_end:
                raise ValueError(f"gnss_denied[{i}] starts at {a} s, before the previous window ends ({last_end} s)")
            last_end = math.inf if b is None else b
        return value

    @model_validator(mode="after")
    def _cvgl_available(self) -> "RunConfig":
        if self.fix_source.kind == "cvgl":
            import importlib.util

            if importlib.util.find_spec("navfuse.fixsources.cvgl") is None:
                raise ValueError("fix_source.kind: 'cvgl' needs navfuse.fixsources.cvgl, which this build lacks")
            if self.fix_source.cvgl.model == "shipped":
                from navfuse.commands.demo import cvgl_available

                ok, why = cvgl_available()
                if not ok:
                    raise ValueError(f"fix_source.cvgl.model: 'shipped' asked for, but {why}; give a checkpoint path")
        return self


class RunConfigError(ValueError):
    """A study file that does not validate; the message names the file and the field."""


def _describe(err: ValidationError) -> str:
    from sim.scenario import validation_details

    return validation_details(err)


def _resolve_paths(data: dict[str, Any], base: Path) -> dict[str, Any]:
    """Paths in a study file are relative to the file's folder."""
    data = dict(data)

    def rel(value):
        return value if value is None or Path(value).is_absolute() else str((base / value).resolve())

    if isinstance(data.get("scenario"), str):
        data["scenario"] = rel(data["scenario"])
    if isinstance(data.get("world"), dict):
        world = dict(data["world"])
        for key in ("path", "dsm", "dsm_path"):
            if isinstance(world.get(key), str):
                world[key] = rel(world[key])
        data["world"] = world
    fs = data.get("fix_source")
    if isinstance(fs, dict) and isinstance(fs.get("cvgl"), dict):
        cvgl = dict(fs["cvgl"])
        for key in ("model", "gallery", "map", "calibration", "cache_dir"):
            if isinstance(cvgl.get(key), str) and not (key == "model" and cvgl[key] == "shipped"):
                cvgl[key] = rel(cvgl[key])
        data["fix_source"] = {**fs, "cvgl": cvgl}
    return data


def run_config_from_dict(data: dict[str, Any], source: str = "<dict>", base: Path | None = None) -> RunConfig:
    """Validate a study mapping (paths relative to ``base``), then the scenario and the route against the map."""
    if not isinstance(data, dict):
        raise RunConfigError(f"study file {source} must hold a mapping at the top level, got {type(data).__name__}")
    data = _resolve_paths(data, base or Path.cwd())
    try:
        config = RunConfig.model_validate(data)
    except ValidationError as err:
        raise RunConfigError(f"invalid study file {source}: {_describe(err)}") from err
    scenario = load_run_scenario(config, source)
    _check_denial_within_flight(config, scenario, source)
    _check_route_inside_map(config, scenario, source)
    return config


def load_run_config(path: str | Path) -> RunConfig:
    """Read and validate a study YAML file (see :class:`RunConfig`); errors name the file and field."""
    import yaml

    path = Path(path)
    if not path.exists():
        raise RunConfigError(f"study file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise RunConfigError(f"study file {path} is not valid YAML: {err}") from err
    return run_config_from_dict(data or {}, source=str(path), base=path.parent)


def load_run_scenario(config: RunConfig, source: str = "<study>"):
    """The :class:`~sim.scenario.Scenario` the study flies (its seed and duration overrides applied;
    on a bounded map, the map's origin: see :class:`WorldConfig`)."""
    from sim.scenario import ScenarioError, load_scenario, scenario_from_dict

    try:
        if isinstance(config.scenario, dict):
            scenario = scenario_from_dict(config.scenario, source=f"{source}: scenario")
        else:
            scenario = load_scenario(config.scenario)
        update = {}
        if config.seed is not None:
            update["seed"] = config.seed
        if config.duration_s is not None:
            update["duration_s"] = config.duration_s
        if update:
            scenario = scenario_from_dict({**scenario.as_dict(), **update}, source=f"{source}: scenario")
        return _anchor_on_map(config, scenario, source)
    except ScenarioError as err:
        raise RunConfigError(f"study file {source}: scenario: {err}") from err


def _check_denial_within_flight(config: RunConfig, scenario, source: str) -> None:
    for i, (a, _) in enumerate(config.gnss_denied):
        if a >= scenario.duration_s:
            raise RunConfigError(f"study file {source}: gnss_denied[{i}] starts at {a} s, after the flight ends "
                                 f"({scenario.duration_s} s)")


def _check_route_inside_map(config: RunConfig, scenario, source: str) -> None:
    """Every waypoint and the start must lie inside a bounded map (procedural maps are unbounded)."""
    if config.world.source == "procedural":
        return
    try:
        extent = make_world(config, scenario).extent_ne()
    except Exception as err:  # a map that does not open is the study file's problem: name the field
        raise RunConfigError(f"study file {source}: world: {err}") from err
    if extent is None:
        return
    n0, n1, e0, e1 = extent
    points = [("route.start_ne_m", scenario.route.start_ne_m)]
    points += [(f"route.waypoints_ne_m[{i}]", wp) for i, wp in enumerate(scenario.route.waypoints_ne_m)]
    o = scenario.origin
    anchor = (f" around its {'given point' if config.world.lat is not None else 'centre'} {o.lat_deg:.6f}, {o.lon_deg:.6f}"
              if config.world.bounded else "")
    for name, (n, e) in points:
        if not (n0 <= n <= n1 and e0 <= e <= e1):
            raise RunConfigError(
                f"study file {source}: scenario.{name} = ({n:.0f}, {e:.0f}) m lies outside the {config.world.source} "
                f"map N[{n0:.0f}, {n1:.0f}] E[{e0:.0f}, {e1:.0f}] m{anchor}: move the route onto the map")


_WORLDS: dict[tuple, Any] = {}


def make_world(config: RunConfig, scenario):
    """The world's tile source (one per process and map: an OSM extract is parsed once, however
    many runs a campaign validates or flies over it). A bounded map is anchored at its centre
    or ``world.lat/lon`` (:class:`WorldConfig`), the other worlds at the scenario's origin."""
    from sim.world.sources import make_source

    w = config.world
    origin = None if w.bounded else scenario.origin.geo_origin()
    key = (w.source, w.path, w.dsm_path, w.zoom, w.lat, w.lon, w.seed, origin)
    if key not in _WORLDS:
        _WORLDS[key] = make_source(w.source, origin, path=w.path, dsm_path=w.dsm_path, zoom=w.zoom, seed=w.seed,
                                   lat=w.lat, lon=w.lon)
    return _WORLDS[key]


def _anchor_on_map(config: RunConfig, scenario, source: str):
    """The scenario with its origin moved to a bounded map's origin (its centre or
    ``world.lat/lon``, at the ground height there); other worlds leave it as it is."""
    if not config.world.bounded:
        return scenario
    from sim.scenario import scenario_from_dict

    try:
        o = make_world(config, scenario).origin
    except Exception as err:  # a map that does not open is the study file's problem: name the field
        raise RunConfigError(f"study file {source}: world: {err}") from err
    origin = {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "ground_elevation_m": o.h_m}
    return scenario_from_dict({**scenario.as_dict(), "origin": origin}, source=f"{source}: scenario")


# ------------------------------------------------------------------------------------------
# Threads
# ------------------------------------------------------------------------------------------

_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


#: Allocations at least this large get their own mapping (glibc ``M_MMAP_THRESHOLD``, see :func:`bound_heap`).
MMAP_THRESHOLD_BYTES = 1 << 20
#: Free memory at the top of the heap kept for the next allocations rather than returned to the
#: system (glibc ``M_TRIM_THRESHOLD``, see :func:`bound_heap`).
TRIM_THRESHOLD_BYTES = 256 << 20


def bound_heap() -> bool:
    """Give every allocation ≥ :data:`MMAP_THRESHOLD_BYTES` its own mapping, returned to the
    system when freed (glibc ``mallopt(M_MMAP_THRESHOLD)``; the same as ``MALLOC_MMAP_THRESHOLD_``
    in the environment). By default glibc raises that threshold to the size of each large block
    freed, after which blocks of that size come from the heap, whose freed holes the process keeps:
    a CVGL flight, making and dropping tile arrays of a few MB all along, reached 1924 MB RSS in
    10 minutes and 2331 MB in an hour that way; with the threshold fixed, 1859 and 1901 MB.

    A fixed threshold also fixes glibc's trim threshold, at 128 KiB unless set: the heap's free top
    went back to the system after nearly every frame, and the next frame faulted the same pages in
    again, 10 000 minor faults per frame in the fix worker of a CVGL flight (about 20 ms of a 121 ms
    exposure period on the 2-core VM of ``docs/results/closed_loop.md``). So the heap keeps up to
    :data:`TRIM_THRESHOLD_BYTES` of free top (``M_TRIM_THRESHOLD``): the period fell to 101 ms, the
    worker's peak RSS stayed the same (1543 vs 1545 MB on a 240 s flight). Peak RSS counts memory
    in use, which a trim does not lower. True when set (glibc), False elsewhere (nothing changed)."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


def configure_threads(cores: int | None = None) -> dict[str, int]:
    """One thread budget for the whole run: BLAS (threadpoolctl), numba, torch and OpenCV share ``cores``.

    ``cores`` None → the CPUs this process may use (its affinity mask). Sets the
    environment for libraries imported later, limits the BLAS/OpenMP pools already loaded,
    and sets numba's, torch's and OpenCV's thread counts when those are imported (a renderer or a
    model loaded afterwards starts from the environment; OpenCV from its default, all CPUs, so the
    fix source calls this again once built). Returns what was set.
    """
    n = max(1, int(cores if cores is not None else len(os.sched_getaffinity(0))))
    for name in _THREAD_ENV:
        os.environ[name] = str(n)
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=n)
    out = {"cores": n}
    if "numba" in sys.modules:
        import numba

        out["numba"] = min(n, numba.config.NUMBA_NUM_THREADS)
        numba.set_num_threads(out["numba"])
    if "torch" in sys.modules:
        import torch

        torch.set_num_threads(n)
        out["torch"] = n
    if "cv2" in sys.modules:  # OpenCV's own pthreads pool (registration), not governed by OMP_NUM_THREADS
        import cv2

        cv2.setNumThreads(n)
        out["opencv"] = n
    return out


# ------------------------------------------------------------------------------------------
# Streams to disk
# ------------------------------------------------------------------------------------------


class StreamWriter:
    """Appends rows of one structured dtype to ``PATH.part`` as they come, behind a ``.npy``
    header of fixed size; :meth:`close` writes the row count into that header and renames the
    file to ``PATH`` (a standard ``.npy``). Nothing is kept or copied: memory stays constant
    however long the stream."""

    def __init__(self, path: Path, dtype: np.dtype) -> None:
        self.path = Path(path)
        self.dtype = np.dtype(dtype)
        self._part = self.path.with_name(self.path.name + ".part")
        self._fh = self._part.open("wb")
        self.rows = 0
        self._header_len = len(_npy_header(self.dtype, 0))
        self._fh.write(_npy_header(self.dtype, 0, self._header_len))

    def write(self, rows: np.ndarray) -> None:
        if len(rows):
            self._fh.write(np.ascontiguousarray(rows, dtype=self.dtype).tobytes())
            self.rows += len(rows)

    def close(self) -> Path:
        if self._fh.closed:
            return self.path
        self._fh.seek(0)
        self._fh.write(_npy_header(self.dtype, self.rows, self._header_len))
        self._fh.close()
        os.replace(self._part, self.path)
        return self.path


def _npy_header(dtype: np.dtype, rows: int, length: int | None = None) -> bytes:
    """A version 1.0 ``.npy`` header of a 1-d array of ``rows`` rows of ``dtype``, padded with spaces
    to ``length`` bytes (default: the multiple of 64 that holds any row count up to 20 digits)."""
    from numpy.lib import format as npy

    text = repr({"descr": npy.dtype_to_descr(dtype), "fortran_order": False, "shape": (int(rows),)})
    if length is None:
        longest = len(text) - len(str(int(rows))) + 20
        length = -(-(10 + longest + 1) // 64) * 64
    body = text.ljust(length - 10 - 1) + "\n"
    if 10 + len(body) != length:
        raise ValueError(f"npy header of {rows} rows does not fit in {length} bytes")
    return b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body.encode("latin1")


def iter_npy_rows(path: str | Path, chunk_rows: int = 1024):
    """The rows of a 1-d ``.npy`` file, ``chunk_rows`` at a time, read through one reused buffer
    (memory stays constant however long the file; each chunk is valid until the next is read)."""
    from numpy.lib import format as npy

    with Path(path).open("rb") as fh:
        version = npy.read_magic(fh)
        read_header = npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0
        shape, fortran, dtype = read_header(fh)
        if len(shape) != 1 or fortran:
            raise ValueError(f"{path}: expected a 1-d C-ordered array, got shape {shape}")
        left = shape[0]
        buf = bytearray(max(1, min(chunk_rows, left)) * dtype.itemsize)
        view = memoryview(buf)
        while left > 0:
            n = min(chunk_rows, left)
            got = fh.readinto(view[: n * dtype.itemsize])
            if got != n * dtype.itemsize:
                raise ValueError(f"{path}: file ends {left} rows before its header's {shape[0]}")
            yield np.frombuffer(buf, dtype=dtype, count=n)
            left -= n


#: One row of ``estimates.npy``: truth, fused and IMU-only at the estimate rate.
ESTIMATE_DTYPE = np.dtype([
    ("t", "f8"),
    ("truth_p_ned", "f8", (3,)), ("truth_v_ned", "f8", (3,)), ("truth_q_nb", "f8", (4,)),
    ("fused_p_ned", "f8", (3,)), ("fused_v_ned", "f8", (3,)), ("fused_q_nb", "f8", (4,)),
    ("fused_b_a", "f8", (3,)), ("fused_b_g", "f8", (3,)),
    ("fused_cov_p", "f8", (3, 3)), ("fused_var", "f8", (15,)),
    ("imu_only_p_ned", "f8", (3,)), ("imu_only_v_ned", "f8", (3,)), ("imu_only_cov_p", "f8", (3, 3)),
    ("denied", "?"),
])


#: One row of ``flight/imu_bias.npy``: the IMU's total biases once per second (evaluation truth).
IMU_BIAS_DTYPE = np.dtype([("t", "f8"), ("b_g", "f8", (3,)), ("b_a", "f8", (3,))])


def _drain_bias_history(imu_model, writer: StreamWriter | None) -> None:
    """Move the IMU model's once-a-second bias rows (``ImuModel.bias_history``) to ``writer``."""
    if writer is None or not imu_model.bias_history:
        return
    h = np.asarray(imu_model.bias_history, float)
    rows = np.zeros(len(h), IMU_BIAS_DTYPE)
    rows["t"], rows["b_g"], rows["b_a"] = h[:, 0], h[:, 1:4], h[:, 4:7]
    writer.write(rows)
    imu_model.bias_history.clear()


def _fix_line(outcome, status, p_true_ned: np.ndarray, origin) -> dict[str, Any]:
    """A ``fixes.jsonl`` line: the outcome, what the estimator did with the fix, the error against the truth."""
    from navfuse.aiding.fix import fix_position_ne

    line: dict[str, Any] = {"t": outcome.t, "reason": outcome.reason, "details": outcome.details}
    fix = outcome.fix
    if fix is not None:
        ne = fix_position_ne(fix, origin)
        prov = fix.provenance
        line.update({
            "t_arrival": fix.t_arrival, "lat_deg": fix.lat_deg, "lon_deg": fix.lon_deg,
            "p_ne_m": [float(ne[0]), float(ne[1])], "cov_ne_m2": np.asarray(fix.cov_ne).tolist(),
            "confidence": fix.confidence, "source": prov.source, "tile_id": prov.tile_id,
            "top1_similarity": prov.top1_similarity, "top2_similarity": prov.top2_similarity,
            "refinement_inliers": prov.refinement_inliers, "search_mode": prov.search_mode,
            "registration_score": prov.registration_score, "registration_second_peak": prov.registration_second_peak,
            "truth_outlier": prov.truth_outlier, "has_ground_point": fix.ground_point is not None,
            "yaw_rad": fix.yaw_rad,
            "truth_error_m": float(np.hypot(*(np.asarray(ne) - p_true_ned[:2]))),
        })
    if status is not None:
        line.update({"accepted": bool(status.fused), "test_ratio": float(status.test_ratio), "gate_reason": status.reason})
    else:
        line["accepted"] = False
    return line


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


# ------------------------------------------------------------------------------------------
# The loop
# ------------------------------------------------------------------------------------------

#: Loop step per airframe, s. The c172x's guidance runs at 20 Hz and the estimate it reads is
#: predicted over ≤ 0.2 s (p + v·Δt: at 33 m/s and 0.3 g of turn, ½·a·Δt² ≈ 6 cm); the F450's
#: velocity loop runs at 50 Hz and reads a velocity at most 0.05 s old.
DEFAULT_STEP_S = {"c172x": 0.2, "F450": 0.05}

#: A fix worker process reads the terrain of the next exposure's predicted pose once the loop is
#: this close to it (s of flight) and no exposure is out (:meth:`FixJobs.warm`).
WARM_AHEAD_S = 1.0

#: Frames (with their matched tiles) a rendering fix source keeps for the report's strip.
N_SAMPLE_FRAMES = 6


class _AskSchedule:
    """The fix source's and the GNSS source's exposure times merged in time order (GNSS first at
    equal times): two sorted arrays and a cursor each, not a list of every exposure of the flight."""

    def __init__(self, fix_times: np.ndarray, gnss_times: np.ndarray) -> None:
        self._times = {"gnss": np.sort(np.asarray(gnss_times, float)), "fix": np.sort(np.asarray(fix_times, float))}
        self._next = {"gnss": 0, "fix": 0}

    def peek(self) -> tuple[float, str] | None:
        """(time, kind) of the next exposure, or None when none is left."""
        best = None
        for kind, times in self._times.items():
            i = self._next[kind]
            if i < len(times) and (best is None or float(times[i]) < best[0]):
                best = (float(times[i]), kind)
        return best

    def due(self, t_now: float) -> list[tuple[float, str]]:
        """(time, kind) of the exposures at or before ``t_now``, in the order :meth:`pop` gives them
        (the schedule does not move)."""
        saved = dict(self._next)
        out = []
        try:
            while (nxt := self.peek()) is not None and nxt[0] <= t_now + 1e-9:
                out.append(self.pop())
        finally:
            self._next = saved
        return out

    def next_time(self, kind: str) -> float | None:
        """Time of the next exposure of ``kind``, or None."""
        i, times = self._next[kind], self._times[kind]
        return float(times[i]) if i < len(times) else None

    def pop(self) -> tuple[float, str]:
        t, kind = self.peek()
        self._next[kind] += 1
        return t, kind


class PredictedNavigation:
    """The fused estimate as guidance's :class:`~sim.flight.guidance.NavigationSource`, predicted
    from the estimator's latest time to the time guidance asks: ``p + v·(t − t_est)``, ``v``.

    With a loop step equal to the airframe's navigation period, ``t_est = t`` and this is
    :class:`navfuse.runner.FusedNavigation`.
    """

    def __init__(self, estimator) -> None:
        self.estimator = estimator

    def position_velocity(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        e = self.estimator.estimate()
        return e.p_ned + e.v_ned * max(float(t) - e.t, 0.0), e.v_ned


@dataclass
class RunResult:
    """What a run left: its folder, metrics, and the files written (name → path)."""

    out_dir: Path
    metrics: dict[str, Any]
    paths: dict[str, Path] = field(default_factory=dict)

    @property
    def status(self) -> str:
        return self.metrics.get("status", "unknown")


def derived_seed(seed: int | None, salt: int, cfg: ParametricFixConfig) -> ParametricFixConfig:
    """``cfg`` with its seed derived from the study seed (as the open-loop study runner does)."""
    if seed is None:
        return cfg
    return cfg.model_copy(update={"seed": int(np.random.SeedSequence([seed, salt]).generate_state(1)[0])})


def cvgl_cache_dir(cvgl_config) -> Path:
    """Where a CVGL source keeps what it computes once per area: ``cache_dir``, default
    ``~/.cache/navfuse/cvgl``."""
    return Path(cvgl_config.cache_dir) if cvgl_config.cache_dir else Path.home() / ".cache" / "navfuse" / "cvgl"


#: The procedural world's tiles a CVGL flight's terrain worker generated are kept for later runs over
#: the same world (:func:`terrain_store`), at most this many MB in all (the oldest files go first);
#: the environment's ``NAVFUSE_TERRAIN_CACHE_MB`` overrides it, 0 keeps nothing between runs.
TERRAIN_CACHE_MB = 4096


def terrain_store(config: RunConfig, scenario) -> Path | None:
    """The folder of the procedural world's tiles that outlives the run (None: a temporary one):
    ``terrain-<key>`` beside the CVGL caches (:func:`cvgl_cache_dir`). A tile is a function of its
    indices, the world's settings and the code that makes it, so the key hashes the world's
    fingerprint and the source of ``sim/world``: changed code, a new folder. Measured on a 240 s
    CVGL flight (2-core VM, three alternating pairs): real-time factor 8.4–9.1 with the tiles
    there, 6.4–8.4 generating them (the terrain worker's ≈ 15 s of CPU, 93 tiles, 443 MB)."""
    import hashlib

    if config.world.source != "procedural" or _terrain_cache_mb() <= 0:
        return None
    world = make_world(config, scenario)
    h = hashlib.sha256(world.fingerprint().encode())
    import sim.world

    for path in sorted(Path(sim.world.__file__).resolve().parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return cvgl_cache_dir(config.fix_source.cvgl) / f"terrain-{h.hexdigest()[:20]}"


def _terrain_cache_mb() -> float:
    raw = os.environ.get("NAVFUSE_TERRAIN_CACHE_MB")
    try:
        return TERRAIN_CACHE_MB if raw is None else float(raw)
    except ValueError:
        raise RunConfigError(f"NAVFUSE_TERRAIN_CACHE_MB={raw!r}: expected a number of MB (0: no cache)") from None


def trim_terrain_cache(root: Path, limit_mb: float | None = None) -> int:
    """Delete the oldest tile files of every ``terrain-*`` folder under ``root`` until they hold at
    most ``limit_mb`` (default :data:`TERRAIN_CACHE_MB` or the environment's); returns how many went."""
    limit = (_terrain_cache_mb() if limit_mb is None else limit_mb) * 1e6
    files = []
    for folder in Path(root).glob("terrain-*"):
        for f in folder.glob("tile_*.npz"):
            try:
                st = f.stat()
            except OSError:
                continue
            files.append((st.st_mtime, st.st_size, f))
    total = sum(size for _, size, _ in files)
    removed = 0
    for _, size, f in sorted(files, key=lambda x: (x[0], str(x[2]))):
        if total <= limit:
            break
        try:
            f.unlink()
        except OSError:
            continue
        total -= size
        removed += 1
    return removed


def build_fix_source(config: RunConfig, scenario, world=None):
    """The study's post-denial :class:`~navfuse.fixsources.InteractiveFixSource`."""
    from navfuse.fixsources.parametric import ParametricFixSource

    fs = config.fix_source
    if fs.kind == "parametric":
        return ParametricFixSource(derived_seed(config.seed, 2, fs.parametric))
    return build_cvgl_source(config, scenario, world if world is not None else make_world(config, scenario))


def route_flown_ne(scenario, t0: float, t1: float, slack: float = 0.1) -> np.ndarray:
    """Points (N, E) of the route the aircraft can fly over between ``t0`` and ``t1`` at the
    route's speed: the stretch from ``(1 − slack)·v·t0`` to ``(1 + slack)·v·t1`` along the
    polyline start → waypoints (→ again, looped), sampled every ≤ 50 m. The CVGL gallery
    covers these (plus a margin), not the whole route's box: a 120 s flight needs a tenth
    of the default loop's tiles."""
    r = scenario.route
    wps = [tuple(w) for w in r.waypoints_ne_m]
    pts = [tuple(r.start_ne_m), *wps]
    v = float(r.speed_mps)
    s0, s1 = max(0.0, (1.0 - slack) * v * t0), (1.0 + slack) * v * t1
    length = lambda p: float(sum(np.hypot(*np.subtract(b, a)) for a, b in zip(p[:-1], p[1:])))
    while r.loop and wps and length(pts) < s1:
        pts += [*wps]
    a, b = np.asarray(pts[:-1], float), np.asarray(pts[1:], float)
    seg = np.hypot(*(b - a).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(s0, min(s1, cum[-1]), max(2, int((min(s1, cum[-1]) - s0) / 50.0) + 2))
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    u = np.clip((s - cum[i]) / np.maximum(seg[i], 1e-9), 0.0, 1.0)[:, None]
    return a[i] + u * (b[i] - a[i])


def map_from_tiles(tiles_dir: str | Path, origin, margin_m: float = 100.0):
    """The registration map (:class:`mgs2net.localize.GeoMap`) of a gallery, mosaicked from its
    tiles (RGB, DSM = ``h_ref`` − stored depth) on their common pixel grid; pixels no tile
    covers are invalid. For a corridor gallery this reads no more of the world than the
    tiles did (the box around an L-shaped route is mostly outside the corridor)."""
    from PIL import Image

    from mgs2net.localize import GeoMap
    from sim.world.georef import GroundWindow

    tiles_dir = Path(tiles_dir)
    index = json.loads((tiles_dir / "index.json").read_text())
    p, gsd = index["params"], float(index["gsd_m"])
    win = GroundWindow.covering(origin, p["north_min_m"] - margin_m, p["north_max_m"] + margin_m,
                                p["east_min_m"] - margin_m, p["east_max_m"] + margin_m, gsd)
    rgb = np.zeros((win.height, win.width, 3), np.uint8)
    dsm = np.zeros((win.height, win.width), np.float32)
    valid = np.zeros((win.height, win.width), bool)
    for t in index["tiles"]:
        image = tiles_dir / t["image"]
        tile_rgb = np.asarray(Image.open(image).convert("RGB"))
        depth = np.load(image.with_suffix(".depth.npy"))
        r0 = int(round((win.north_max_m - t["north_max_m"]) / gsd))
        c0 = int(round((t["east_min_m"] - win.east_min_m) / gsd))
        h, w = tile_rgb.shape[:2]
        rgb[r0:r0 + h, c0:c0 + w] = tile_rgb
        dsm[r0:r0 + h, c0:c0 + w] = float(t["h_ref_m"]) - depth
        valid[r0:r0 + h, c0:c0 + w] = True
    return GeoMap(win, rgb, dsm, valid)


def registration_map(world, area, tiles_dir: str | Path, margin_m: float = 100.0):
    """The registration map of a corridor gallery. A bounded map (a user's raster, cheap to
    read) is read over the gallery's box + ``margin_m`` (within the map's extent) with its
    coverage as the valid mask: registration then reaches covered ground beyond the written
    tiles, up to a hole's or the map's edge, and never a hole inside a written tile. Other
    worlds: :func:`map_from_tiles`."""
    if world.bounds_lonlat() is None:
        return map_from_tiles(tiles_dir, world.origin, margin_m)
    from mgs2net.localize import GeoMap
    from sim.world.georef import GroundWindow

    n0, n1, e0, e1 = world.extent_ne()  # nothing beyond the map's extent is valid: not read
    win = GroundWindow.covering(world.origin, max(area.north_min_m - margin_m, n0), min(area.north_max_m + margin_m, n1),
                                max(area.east_min_m - margin_m, e0), min(area.east_max_m + margin_m, e1), area.gsd_m)
    return GeoMap.from_source(world, win, area.variant)


def build_cvgl_source(config: RunConfig, scenario, world):
    """The CVGL source of the study: its model, and its gallery and map caches (built over the route when not given)."""
    from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig, check_model_data_settings, load_model_spec

    c = config.fix_source.cvgl
    fields = _cvgl_fields(config, scenario)
    loaded = None
    if c.gallery is None:
        from mgs2net.localize import build_area_gallery
        from sim.world.gallery import GalleryConfig

        loaded = load_model_spec(c.model, cvgl_cache_dir(c))  # the stored descriptor when an earlier run kept it
        model, _, data = loaded
        check_model_data_settings(data, c.model)  # before the gallery is built, not after
        tile_size_m = c.gallery_tile_size_m or float(getattr(data, "tile_size_m", None) or 200.0)
        t_first = min((a for a, _ in config.gnss_denied), default=0.0)
        pts = route_flown_ne(scenario, t_first, scenario.duration_s)
        m = c.gallery_margin_m
        area = GalleryConfig(north_min_m=float(pts[:, 0].min() - m), north_max_m=float(pts[:, 0].max() + m),
                             east_min_m=float(pts[:, 1].min() - m), east_max_m=float(pts[:, 1].max() + m),
                             tile_size_m=tile_size_m,
                             corridor_ne_m=[(round(float(n), 1), round(float(e), 1)) for n, e in pts], corridor_radius_m=m)
        cache = cvgl_cache_dir(c)
        from mgs2net.index import model_fingerprint
        from sim.world.gallery import gallery_key, write_gallery

        key = gallery_key(world, area)
        if not (cache / f"map-{key}.npz").is_file():
            write_gallery(world, area, cache / f"tiles-{key}")
            registration_map(world, area, cache / f"tiles-{key}").save(cache / f"map-{key}.npz")
        gallery = cache / f"gallery-{key}-{model_fingerprint(model)}.npz"
        if not (gallery.is_file() and gallery.with_suffix(".json").is_file()):
            if hasattr(model, "stored_fingerprint"):  # the gallery's tiles need the whole model (another input shape)
                loaded = load_model_spec(c.model)
                model = loaded[0]
            build_area_gallery(model, world, area, cache)  # the area's descriptors, once per model
        fields["gallery"] = str(gallery)
        fields["map"] = str(cache / f"map-{key}.npz")
    cfg = CvglSourceConfig.model_validate(fields)
    # the model as loaded above (with its shipped calibration and training settings), the gallery
    # and map from their caches, each read once (≈ 1.4 s of a fix worker's start-up when read twice)
    return CvglFixSource.from_config(cfg, world, loaded=loaded)


def _cvgl_fields(config: RunConfig, scenario) -> dict[str, Any]:
    c = config.fix_source.cvgl
    seed = scenario.seed if config.seed is None else config.seed
    cache = str(cvgl_cache_dir(c))
    return {"map_cache_dir": cache, "descriptor_cache_dir": cache, **c.options, "model": c.model, "gallery": c.gallery,
            "map": c.map, "calibration": c.calibration,
            "rate_hz": config.camera.rate_hz, "camera": config.camera.camera_config(), "seed": int(seed)}


class CvglSchedule:
    """The study's CVGL source as far as the loop needs it when a worker process computes the
    fixes (:class:`navfuse.fixworker.FixProcess`): its configuration (latency) and exposure times."""

    def __init__(self, config) -> None:
        self.config = config
        self.name = config.name

    def exposure_times(self, t_start: float, t_end: float) -> np.ndarray:
        from navfuse.fixsources.cvgl import CvglFixSource

        return CvglFixSource.exposure_times(self, t_start, t_end)


def cvgl_schedule(config: RunConfig, scenario) -> CvglSchedule:
    """:class:`CvglSchedule` of the study's CVGL source (no model, gallery or map loaded)."""
    from navfuse.fixsources.cvgl import CvglSourceConfig

    return CvglSchedule(CvglSourceConfig.model_validate({**_cvgl_fields(config, scenario), "gallery": None, "map": None}))


def sample_frame(out_dir: Path, origin, source, t: float, truth_row, outcome, frame: tuple[float, Any] | None = None) -> None:
    """For a rendering source (CVGL): save this exposure's frame and its matched gallery tile under
    ``out_dir/frames/`` and name them in the outcome's details (the report's frame strip). The frame is
    the one the exposure rendered (``frame`` = (t, rgb)); the tile is the gallery's own image when its
    tile folder sits beside the gallery cache, else read from the world. PNGs at zlib level 1: the
    strip's frames are written inside the loop."""
    if not hasattr(source, "render"):
        return
    from PIL import Image

    folder = Path(out_dir) / "frames"
    folder.mkdir(exist_ok=True)
    try:
        if frame is not None and abs(frame[0] - t) < 1e-9:
            rgb = frame[1]
        else:
            rgb, _, _ = source.render(t, truth_row)
        name = f"frame_{t:08.2f}.png"
        Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(folder / name, compress_level=1)
        outcome.details["frame_png"] = f"frames/{name}"
        tile_id = outcome.fix.provenance.tile_id if outcome.fix is not None else None
        gallery = getattr(getattr(source, "localizer", None), "gallery", None)
        if tile_id is not None and gallery is not None and tile_id in gallery.tile_ids:
            tile = _gallery_tile_image(source, gallery, tile_id)
            if tile is None:
                from sim.world.georef import GroundWindow

                n, e = gallery.centres_ne_m[gallery.tile_ids.index(tile_id)]
                size = float(gallery.tile_size_m)
                win = GroundWindow.centred(origin, float(n), float(e), size, size / 256.0)
                tile = source.source.read(win, "satellite").rgb
            Image.fromarray(np.asarray(tile, dtype=np.uint8)).save(folder / f"tile_{t:08.2f}.png", compress_level=1)
            outcome.details["tile_png"] = f"frames/tile_{t:08.2f}.png"
    except Exception as err:  # a sample frame is for people; the flight goes on without it
        outcome.details["frame_error"] = f"{type(err).__name__}: {err}"


def _gallery_tile_image(source, gallery, tile_id: str):
    """The gallery tile's image from ``tiles-<key>/`` beside the gallery cache, or None."""
    from PIL import Image

    key = gallery.metadata.get("tiles_key")
    path = getattr(getattr(source, "config", None), "gallery", None)
    if not key or not path:
        return None
    image = Path(path).parent / f"tiles-{key}" / "tiles" / f"{tile_id}.jpg"
    return np.asarray(Image.open(image).convert("RGB")) if image.is_file() else None


class _TimedRender:
    """Wraps a rendering source's ``render``: keeps the last frame (the report's strip saves it
    instead of rendering the exposure again) and adds the calling thread's CPU seconds."""

    def __init__(self, render) -> None:
        self._render = render
        self.cpu_s = 0.0
        self.calls = 0
        self.last: tuple[float, Any] | None = None

    def __call__(self, t_exposure: float, truth_sample):
        c0 = time.thread_time()
        try:
            out = self._render(t_exposure, truth_sample)
        finally:
            self.cpu_s += time.thread_time() - c0
            self.calls += 1
        self.last = (float(t_exposure), out[0])
        return out


@dataclass
class _FixJob:
    t_exposure: float
    #: sim time by which the outcome must be known: exposure + the source's declared latency
    deadline: float
    truth_row: Any
    sample: bool
    future: Any = None
    result: Any = None


class FixJobs:
    """The fix source's exposures, computed in order in a worker (``mode``) while the flight and
    the estimator go on, or ``"inline"``.

    ``mode``: ``"process"`` — a worker process that builds its own source from the study
    (:class:`navfuse.fixworker.FixProcess`; ``source`` is then only the schedule: its
    ``exposure_times`` and ``config.latency_s``); ``"thread"`` — a worker thread in this
    process (it shares the GIL with the loop); ``"inline"`` — at the exposure.

    An exposure's outcome is needed only when its fix can reach the estimator: at
    ``t_exposure + latency_s`` (the source's declared latency, ``source.config.latency_s``;
    0 when it declares none, which makes the job inline in effect). The loop collects a job
    before it feeds the step in which that time falls, so the estimator sees every fix at
    the same point of its input stream as when the exposure is computed inline: same seed,
    same result.
    """

    def __init__(self, source, origin, run: "ClosedLoopRun", mode: str, config: "RunConfig | None" = None,
                 threads: int = 1, lanes: int = 1) -> None:
        self.source, self.origin, self.run = source, origin, run
        self.latency_s = float(getattr(getattr(source, "config", None), "latency_s", 0.0) or 0.0)
        self.render = None
        self.cpu_s = 0.0  # worker CPU of the whole job (render, localisation, sample frame)
        self.frame_cpu_s = 0.0  # of which the report's sample frames
        self.warm_cpu_s = 0.0  # the worker process's reads of predicted terrain while idle
        self.worker_busy_wall_s = 0.0  # the worker process's wall time on jobs (receipt to answer)
        self.worker_peak_rss_mb = 0.0  # the worker process's peak resident memory (the model, gallery, map, tiles)
        self.wait_s = 0.0  # wall time the loop waited for a job
        self.setup_wait_s = 0.0  # of which for the worker process to build its source (set-up, not loop)
        self.jobs: list[_FixJob] = []
        self._pool = None
        self._process = None
        #: what the worker process reported once it had built the source (its map, pid, threads)
        self.worker_info: dict | None = None
        #: a worker only when a fix cannot arrive at its exposure (latency > 0)
        self.mode = mode if self.latency_s > 0.0 else "inline"
        self.threaded = self.mode != "inline"
        if self.mode == "process":
            from navfuse.fixworker import FixProcess

            self._process = FixProcess(config, run.out_dir, threads, self._terrain_plan(config, run.scenario), lanes,
                                       terrain_store(config, run.scenario))
            self.render = _TimedRender(None)  # counts only: the worker renders
        else:
            if callable(getattr(source, "render", None)):
                self.render = _TimedRender(source.render)
                source.render = self.render  # the source's observe calls it through the instance
            if self.mode == "thread":
                from concurrent.futures import ThreadPoolExecutor

                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="navfuse-fix")

    @staticmethod
    def _terrain_plan(config: "RunConfig", scenario):
        """The procedural city's tiles near the route flown while denied, for the terrain worker
        (:func:`navfuse.fixworker.terrain_main`); None for other worlds (nothing to generate)."""
        if config.world.source != "procedural" or not config.gnss_denied:
            return None
        from navfuse.fixworker import terrain_plan

        cam = config.camera.camera_config()
        # the footprint's half-diagonal at the route's height, plus the cross-track error of the turns
        radius = 1.5 * float(scenario.route.altitude_agl_m) * math.tan(math.radians(cam.hfov_deg) / 2.0) + 100.0
        t_first = min(a for a, _ in config.gnss_denied)
        return terrain_plan(config, scenario, make_world(config, scenario), t_first, radius), "drone"

    def _work(self, job: _FixJob, estimate):
        c0 = time.thread_time()
        outcome = self.source.observe(job.t_exposure, job.truth_row, estimate, self.origin)
        if job.sample:
            c1 = time.thread_time()
            self.run._sample_frame(self.source, job.t_exposure, job.truth_row, outcome, self.render)
            self.frame_cpu_s += time.thread_time() - c1
        self.cpu_s += time.thread_time() - c0
        return outcome

    def submit(self, t_exposure: float, truth_row, estimate, sample: bool) -> None:
        job = _FixJob(float(t_exposure), float(t_exposure) + self.latency_s, truth_row, sample)
        if estimate is not None:  # a snapshot: the estimator goes on while the job runs
            estimate = dataclasses.replace(estimate, p_ned=np.array(estimate.p_ned, float), v_ned=np.array(estimate.v_ned, float),
                                           q_nb=np.array(estimate.q_nb, float), cov=np.array(estimate.cov, float))
        if self._process is not None:
            self._process.submit(job.t_exposure, truth_row, estimate, sample)
            job.future = self._process
        elif self._pool is None:
            job.result = self._work(job, estimate)
        else:
            job.future = self._pool.submit(self._work, job, estimate)
        self.jobs.append(job)

    def frame(self, t_exposure: float, truth_row) -> None:
        """The exposure's truth, known before the estimator has taken the step up to it: a worker
        process renders the frame meanwhile (its :meth:`submit` follows with the same truth)."""
        if self._process is not None:
            self._process.frame(t_exposure, truth_row)

    def warm(self, t_exposure: float, truth_row) -> bool:
        """While no exposure is out, let a worker process read the terrain of ``truth_row`` moved
        ahead to ``t_exposure`` (the next exposure's predicted pose) into its tile cache; True when asked."""
        if self._process is None or self.jobs:
            return False
        from navfuse.fixworker import predicted_truth_row

        return self._process.warm(t_exposure, predicted_truth_row(truth_row, t_exposure - float(truth_row["t"])))

    def due(self, t_now: float, everything: bool = False) -> list[tuple[_FixJob, Any]]:
        """(job, outcome) of the jobs whose fix can arrive by ``t_now`` (all with ``everything``), in exposure order."""
        out = []
        while self.jobs and (everything or self.jobs[0].deadline <= t_now + 1e-9):
            job = self.jobs.pop(0)
            if job.future is not None:
                w0 = time.perf_counter()
                building = self._process is not None and self._process.ready is None
                job.result = self._process.result() if job.future is self._process else job.future.result()
                w1 = time.perf_counter()
                self.wait_s += w1 - w0
                if building and self._process.t_ready is not None:  # the part spent on the worker's set-up
                    self.setup_wait_s += max(0.0, min(w1, self._process.t_ready) - w0)
            fix = job.result.fix
            if fix is not None and fix.t_arrival < job.deadline - 1e-9:
                raise RuntimeError(f"fix source {getattr(self.source, 'name', self.source)!r}: a fix of t = {fix.t:.3f} s "
                                   f"arrives at {fix.t_arrival:.3f} s, before its declared latency "
                                   f"({self.latency_s} s) allows")
            out.append((job, job.result))
        if self._process is not None:
            c = self._process.cpu
            self.render.cpu_s, self.render.calls = c.render, c.renders
            self.frame_cpu_s = c.report_frames
            self.cpu_s = c.render + c.localize + c.report_frames
            self.warm_cpu_s = c.warm
            self.worker_peak_rss_mb = c.peak_rss_mb
            self.worker_busy_wall_s = c.busy_wall
        return out

    def close(self, interrupted: bool = False) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._process is not None:
            self.worker_info = self._process.ready
            self._process.close(wait=not interrupted)
            self._process = None


class ClosedLoopRun:
    """One closed-loop (or ``open_loop``) flight of a :class:`RunConfig`, written into ``out_dir``."""

    def __init__(self, config: RunConfig, out_dir: str | Path, *, open_loop: bool | None = None,
                 fix_source=None, progress: bool = False, cores: int | None = None, fix_thread: bool = True,
                 fix_worker: Literal["auto", "process", "thread", "inline"] = "auto",
                 fix_worker_threads: int | None = None, fix_worker_lanes: int | None = None) -> None:
        self.config = config
        #: where each exposure's fix is computed while the flight goes on (see :class:`FixJobs`):
        #: ``auto`` → a worker process for the study's own CVGL source on ≥ 2 cores, else a worker
        #: thread; ``fix_thread=False`` → inline
        self.fix_thread = fix_thread
        self.fix_worker = self._fix_worker_mode(fix_worker if fix_thread else "inline", config, fix_source, cores)
        self.out_dir = Path(out_dir)
        self.closed = config.closed_loop if open_loop is None else not open_loop
        self.progress = progress
        self.threads = configure_threads(cores)
        if self.fix_worker == "process":
            # this process does the loop's small algebra on one thread; the fix worker takes the rest
            # the fix's large pieces (ray-cast lanes, sweep rotations, the frame's noise) run on every core:
            # while a fix is computed the loop waits for it (sim.lanes)
            self.threads = {**configure_threads(1), "cores": self.threads["cores"],
                            "fix_worker": int(fix_worker_threads or max(1, self.threads["cores"] - 1)),
                            "fix_worker_lanes": self.threads["cores"] if fix_worker_lanes is None else int(fix_worker_lanes)}
        self.scenario = load_run_scenario(config)
        self.origin = self.scenario.origin.geo_origin()
        self._fix_source = fix_source

    # ---------------------------------------------------------------- set-up
    @staticmethod
    def _fix_worker_mode(mode: str, config: RunConfig, fix_source, cores: int | None) -> str:
        if mode not in ("auto", "process", "thread", "inline"):
            raise ValueError(f"fix_worker must be auto, process, thread or inline, got {mode!r}")
        if mode == "process" and (fix_source is not None or config.fix_source.kind != "cvgl"):
            raise ValueError("fix_worker 'process' builds the study's own CVGL source: not with fix_source given "
                             f"or fix_source.kind {config.fix_source.kind!r}")
        if mode != "auto":
            return mode
        n = max(1, int(cores if cores is not None else len(os.sched_getaffinity(0))))
        return "process" if fix_source is None and config.fix_source.kind == "cvgl" and n >= 2 else "thread"

    def _estimator_config(self) -> EstimatorConfig:
        from navfuse.runner import imu_noise_for_grade

        est = self.config.estimator
        if self.config.imu_noise_from_scenario:
            est = est.model_copy(update={"imu": imu_noise_for_grade(self.scenario.sensors.imu.grade.value, est.imu)})
        return est

    def denied(self, t: float) -> bool:
        end = self.scenario.duration_s
        return any(a <= t < (end + 1.0 if b is None else b) for a, b in self.config.gnss_denied)

    def denied_windows(self) -> list[tuple[float, float]]:
        end = self.scenario.duration_s
        return [(a, end if b is None else min(b, end)) for a, b in self.config.gnss_denied]

    # ---------------------------------------------------------------- run
    def run(self) -> RunResult:
        cfg, sc = self.config, self.scenario
        out = self.out_dir
        (out / "flight").mkdir(parents=True, exist_ok=True)
        for stale in ("metrics.json", "report.html"):
            (out / stale).unlink(missing_ok=True)
        (out / "config.json").write_text(json.dumps(
            {"study": cfg.model_dump(mode="json"), "scenario": sc.as_dict(), "closed_loop": self.closed,
             "threads": self.threads}, indent=2, default=_json_default))
        wall0, cpu0 = time.perf_counter(), time.process_time()
        bound_heap()
        if self.fix_worker == "process":
            source = cvgl_schedule(cfg, sc)  # the worker process builds the source itself
        else:
            source = self._fix_source if self._fix_source is not None else build_fix_source(cfg, sc)
            if self._fix_source is None and cfg.fix_source.kind == "cvgl":
                import cv2  # noqa: F401  (the registration's pool, imported now so that the budget holds for it)

                configure_threads(self.threads["cores"])
        # the worker process first: its start-up (torch, the model, the map: seconds) is the longest part
        # of the set-up, and it goes on while the rest of the set-up and the flight's first minute run here
        jobs = FixJobs(source, self.origin, self, self.fix_worker, cfg, self.threads.get("fix_worker", 1),
                       self.threads.get("fix_worker_lanes", 1))
        try:
            return self._fly(source, jobs, wall0, cpu0)
        except BaseException:
            jobs.close(interrupted=True)  # idempotent: a flight that started closed it already
            raise

    def _fly(self, source, jobs: "FixJobs", wall0: float, cpu0: float) -> RunResult:
        """The rest of :meth:`run`, once the fix worker is starting: set-up, the flight, its outputs."""
        from navfuse.estimators import create
        from navfuse.fixsources.parametric import ParametricFixSource
        from navfuse.records import TRUTH_DTYPE
        from navfuse.runner import InitSigma, initial_covariance
        from sim.flight.simulator import FlightError, FlightSimulator
        from sim.sensors.suite import STREAM_DTYPES

        cfg, sc, out = self.config, self.scenario, self.out_dir
        est_cfg = self._estimator_config()
        fused = create(self.origin, est_cfg)
        imu_only = create(self.origin, est_cfg.model_copy(update={"backend": "eskf"}))
        gnss = ParametricFixSource(derived_seed(cfg.seed, 1, cfg.gnss))
        sim = FlightSimulator(sc, navigation_source=PredictedNavigation(fused) if self.closed else None)
        nav_period = cfg.step_s or DEFAULT_STEP_S.get(sc.airframe, type(sim.controller).navigation_period_s)
        streams = {name: StreamWriter(out / "flight" / f"{name}.npy", dt)
                   for name, dt in {"truth": TRUTH_DTYPE, **STREAM_DTYPES}.items()}
        est_writer = StreamWriter(out / "estimates.npy", ESTIMATE_DTYPE)
        imu_model = sim.sensors.models.get("imu")
        bias_writer = StreamWriter(out / "flight" / "imu_bias.npy", IMU_BIAS_DTYPE) if imu_model is not None else None
        aid_fh = (out / "aid_log.csv").open("w", newline="")
        aid_csv = csv.writer(aid_fh)
        aid_csv.writerow(["t", "source", "fused", "reason", "test_ratio", "observation", "observation_variance",
                          "innovation", "innovation_variance"])
        fix_fh = (out / "fixes.jsonl").open("w")
        streamer = self._open_mavlink()
        if streamer is not None:  # the geoid window is read now, not in the first published estimate
            streamer.encoder.prepare(self.origin.lat_deg, self.origin.lon_deg)

        import scipy.special  # noqa: F401  (the estimators' χ² gates import it at their first fix: here, in set-up, not in the loop)

        first = sim.run_until(0.0)  # the initial state row
        t0_row = first.truth[0]
        P0 = initial_covariance(InitSigma(), est_cfg.imu)
        for est in (fused, imu_only):
            est.initialize(float(t0_row["t"]), t0_row["p_ned"], t0_row["v_ned"], t0_row["q_nb"], P0)
        for name, w in streams.items():
            w.write(getattr(first, name))
        est_writer.write(np.array([self._estimate_row(float(t0_row["t"]), t0_row, fused, imu_only)], dtype=ESTIMATE_DTYPE))

        duration = sc.duration_s
        exposures = source.exposure_times(0.0, duration + 1e-9)
        exposures = exposures[[self.denied(float(t)) for t in exposures]] if len(exposures) else exposures
        gnss_times = gnss.exposure_times(0.0, duration + 1e-9)
        gnss_times = gnss_times[[not self.denied(float(t)) for t in gnss_times]] if len(gnss_times) else gnss_times
        ask = _AskSchedule(exposures, gnss_times)
        sample_every = max(1, len(exposures) // N_SAMPLE_FRAMES)
        pending: list[tuple[float, int, str, Fix, Any, np.ndarray]] = []  # (t_arrival, seq, kind, fix, outcome, p_true)
        seq = 0
        rec_dt = 1.0 / cfg.estimate_rate_hz
        next_rec = float(t0_row["t"]) + rec_dt
        stats = {"exposures": 0, "fixes_delivered": 0, "fixes_accepted": 0, "gnss_fixes": 0, "reasons": {},
                 "sim_s": 0.0, "estimator_s": 0.0, "fix_source_s": 0.0, "aid_log_rows": 0,
                 "last_fused_fix_t": None}
        #: CPU seconds of the loop's thread per component (the fix worker's are in ``jobs``)
        cpu = {"flight": 0.0, "estimator": 0.0, "logging": 0.0, "gnss": 0.0}
        bar = self._bar(duration)
        last_bar_t = 0.0
        warmed_for = None  # the exposure whose predicted terrain the fix worker was last asked to read
        status, flight_error = "complete", ""
        t_now = 0.0
        setup_wall, setup_cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        loop_wall0, loop_cpu0 = time.perf_counter(), time.process_time()

        def collect(everything: bool = False) -> None:
            """Outcomes of the exposures whose fixes can arrive by now, queued until they arrive."""
            nonlocal seq
            for job, outcome in jobs.due(t_now, everything):
                if outcome.fix is None:
                    stats["reasons"][outcome.reason] = stats["reasons"].get(outcome.reason, 0) + 1
                    fix_fh.write(json.dumps(_fix_line(outcome, None, job.truth_row["p_ned"], self.origin),
                                            default=_json_default) + "\n")
                    continue
                heapq.heappush(pending, (outcome.fix.t_arrival, seq, "fix", outcome.fix, outcome,
                                         np.asarray(job.truth_row["p_ned"], float).copy()))
                seq += 1

        try:
            while not sim.done:
                t_target = min(sim.t + nav_period, duration)
                if (nxt := ask.peek()) is not None and nxt[0] < t_target - 1e-9:
                    t_target = max(nxt[0], sim.t + sim.dt_s)
                w0, c0 = time.perf_counter(), time.thread_time()
                chunk = sim.run_until(t_target)
                w1, c1 = time.perf_counter(), time.thread_time()
                stats["sim_s"] += w1 - w0
                cpu["flight"] += c1 - c0
                for name, w in streams.items():
                    w.write(getattr(chunk, name))
                c2 = time.thread_time()
                cpu["logging"] += c2 - c1
                if len(chunk.imu) == 0:
                    break
                t_now = float(chunk.imu["t"][-1])
                exposure_rows = {}  # this step's exposures: their truth rows
                for t_exp, kind in ask.due(t_now):
                    k = min(int(np.searchsorted(chunk.truth["t"], t_exp - 1e-9)), len(chunk.truth) - 1)
                    exposure_rows[t_exp] = chunk.truth[k : k + 1].copy()[0]
                    if kind == "fix":  # the worker renders while the estimator takes this step
                        jobs.frame(t_exp, exposure_rows[t_exp])
                collect()  # before the estimator takes this step's inputs: a fix due in it is queued
                w1, c2 = time.perf_counter(), time.thread_time()
                events = self._chunk_events(chunk, pending, t_now)
                rows = self._feed(chunk, events, fused, imu_only, fix_fh, stats, next_rec, rec_dt)
                c3 = time.thread_time()
                cpu["estimator"] += c3 - c2
                if rows is not None and len(rows):
                    est_writer.write(rows)
                    next_rec = float(rows["t"][-1]) + rec_dt
                    if streamer is not None:
                        streamer.publish(fused.estimate(), fix_t=stats["last_fused_fix_t"])
                stats["estimator_s"] += time.perf_counter() - w1
                cpu["logging"] += time.thread_time() - c3
                # exposures due now: ask the sources with the state the estimator has at that time
                while (nxt := ask.peek()) is not None and nxt[0] <= t_now + 1e-9:
                    t_exp, kind = ask.pop()
                    truth_row = exposure_rows[t_exp]
                    w2, c4 = time.perf_counter(), time.thread_time()
                    if kind == "gnss":
                        outcome = gnss.observe(t_exp, truth_row, None, self.origin)
                        cpu["gnss"] += time.thread_time() - c4
                        if outcome.fix is None:
                            stats["reasons"][outcome.reason] = stats["reasons"].get(outcome.reason, 0) + 1
                        else:
                            heapq.heappush(pending, (outcome.fix.t_arrival, seq, kind, outcome.fix, outcome,
                                                     np.asarray(truth_row["p_ned"], float).copy()))
                            seq += 1
                        continue
                    estimate = fused.estimate_at(min(t_exp, t_now)) if fused.initialized else None
                    cpu["estimator"] += time.thread_time() - c4
                    stats["exposures"] += 1
                    jobs.submit(t_exp, truth_row, estimate, stats["exposures"] % sample_every == 1 % sample_every)
                    stats["fix_source_s"] += time.perf_counter() - w2
                c5 = time.thread_time()
                t_next = ask.next_time("fix")
                if jobs.mode == "process" and t_next is not None and t_next - t_now <= WARM_AHEAD_S and t_next != warmed_for:
                    if jobs.warm(t_next, chunk.truth[-1]):
                        warmed_for = t_next
                self._drain_aid_log(fused, aid_csv, stats)
                _drain_bias_history(imu_model, bias_writer)
                imu_only.aid_log.clear()
                if bar is not None and t_now - last_bar_t >= 1.0:
                    self._bar_update(bar, t_now, last_bar_t, stats, fused, chunk)
                    last_bar_t = t_now
                cpu["logging"] += time.thread_time() - c5
        except KeyboardInterrupt:
            status = "interrupted"
        except FlightError as err:  # the aircraft left the envelope (drift into the ground, a NaN state)
            status, flight_error = "flight_error", str(err)
        finally:
            try:
                if status == "complete":
                    collect(everything=True)  # exposures still in the worker when the flight ended
            finally:
                jobs.close(interrupted=status != "complete")
            loop_wall, loop_cpu = time.perf_counter() - loop_wall0, time.process_time() - loop_cpu0
            if bar is not None:
                bar.close()
            for heap_item in pending:  # fixes still in flight when the flight ended
                _, _, kind, _, outcome, p_true = heap_item
                if kind == "fix":
                    line = _fix_line(outcome, None, p_true, self.origin)
                    line["reason"] = "not_delivered"
                    fix_fh.write(json.dumps(line, default=_json_default) + "\n")
            self._drain_aid_log(fused, aid_csv, stats)
            aid_fh.close()
            fix_fh.close()
            paths = {name: w.close() for name, w in streams.items()}
            paths["estimates"] = est_writer.close()
            if bias_writer is not None:
                _drain_bias_history(imu_model, bias_writer)
                paths["imu_bias"] = bias_writer.close()
            if streamer is not None:
                streamer.link.close()
            meta = sim.metadata()
            meta["origin"] = self.origin.as_dict()
            imu_meta = meta.get("sensor_constants_truth", {}).get("imu")
            if imu_meta is not None:  # streamed to flight/imu_bias.npy instead of kept in memory
                imu_meta.pop("bias_history", None)
                imu_meta.pop("bias_history_columns", None)
                imu_meta["bias_history_file"] = "imu_bias.npy"
            (out / "flight" / "metadata.json").write_text(json.dumps(meta, indent=2, default=_json_default))
            (out / "events.json").write_text(json.dumps(
                [{"t": e.t, "kind": e.kind, "detail": e.detail} for e in fused.events], indent=2))
        wall = time.perf_counter() - wall0
        metrics = run_metrics(paths["estimates"], out / "fixes.jsonl", self.denied_windows(), sc, stats)
        metrics.update({
            "status": status, "error": flight_error, "t_reached_s": t_now, "duration_s": duration, "closed_loop": self.closed,
            "fix_source": cfg.fix_source.kind, "backend": est_cfg.backend, "seed": sc.seed,
            "fix_map": (jobs.worker_info or {}).get("map") if jobs.mode == "process"
            else getattr(getattr(source, "config", None), "map", None),
            "route": {"waypoints_reached": meta["route"]["waypoints_reached"]},
            "navigation_bad_samples": meta["navigation_bad_samples"],
            "estimator": {"counters": dict(fused.counters), "reset_counter": int(fused.reset_counter),
                          "events": len(fused.events)},
            "timing": {"wall_s": wall, "realtime_factor": t_now / wall if wall > 0 else float("nan"),
                       "sim_s": stats["sim_s"], "estimator_s": stats["estimator_s"],
                       "fix_source_s": stats["fix_source_s"],
                       **self._cpu_breakdown(t_now, cpu, jobs, setup_wall, setup_cpu, loop_wall, loop_cpu),
                       "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                       "threads": self.threads, "pid": os.getpid()},
        })
        paths["metrics"] = out / "metrics.json"
        paths["metrics"].write_text(json.dumps(metrics, indent=2, default=_json_default))
        return RunResult(out, metrics, paths)

    # ---------------------------------------------------------------- helpers
    @staticmethod
    def _cpu_breakdown(t_sim: float, cpu: dict, jobs: FixJobs, setup_wall: float, setup_cpu: float, loop_wall: float,
                       loop_cpu: float) -> dict[str, Any]:
        """CPU seconds per simulated second of each part of the loop (thread CPU time), the loop's
        own real-time factor (set-up — world, model, gallery — excluded, also where a worker process
        built them while the loop flew: ``fix_worker_setup_wait_s``) and its CPU utilisation."""
        parts = {**cpu, "fix_source": jobs.cpu_s}
        if jobs.render is not None:
            parts["render"] = jobs.render.cpu_s
            parts["fix_source"] = jobs.cpu_s - jobs.render.cpu_s - jobs.frame_cpu_s
            parts["report_frames"] = jobs.frame_cpu_s
        per_s = {k: v / t_sim if t_sim > 0 else float("nan") for k, v in parts.items()}
        # a worker process builds the source while the loop flies: what the loop waited for that is set-up
        loop_only = loop_wall - jobs.setup_wait_s
        return {"setup_wall_s": setup_wall, "setup_cpu_s": setup_cpu, "loop_wall_s": loop_wall, "loop_cpu_s": loop_cpu,
                "fix_worker_setup_wait_s": jobs.setup_wait_s,
                "loop_realtime_factor": t_sim / loop_only if loop_only > 0 else float("nan"),
                "loop_cpu_per_sim_s": loop_cpu / t_sim if t_sim > 0 else float("nan"),
                "cpu_s": parts, "cpu_per_sim_s": per_s, "renders": jobs.render.calls if jobs.render is not None else 0,
                "fix_thread": jobs.threaded, "fix_worker": jobs.mode, "fix_wait_s": jobs.wait_s,
                "fix_warm_cpu_s": jobs.warm_cpu_s, "fix_worker_peak_rss_mb": jobs.worker_peak_rss_mb,
                "fix_worker_busy_wall_s": jobs.worker_busy_wall_s, "load_avg": list(os.getloadavg())}

    def _sample_frame(self, source, t: float, truth_row, outcome, render: "_TimedRender | None" = None) -> None:
        frame = render.last if render is not None else None
        sample_frame(self.out_dir, self.origin, source, t, truth_row, outcome, frame)

    def _open_mavlink(self):
        if self.config.mavlink is None:
            return None
        from navfuse.mavlink.config import LinkConfig, OutputConfig
        from navfuse.mavlink.streamer import Streamer

        m = self.config.mavlink
        return Streamer.open(OutputConfig.model_validate(m.output), LinkConfig.model_validate(m.link))

    def _chunk_events(self, chunk, pending, t_now: float) -> list[tuple]:
        """(t, order, kind, payload) of every aiding input arriving up to ``t_now``, sorted."""
        ev: list[tuple] = []
        while pending and pending[0][0] <= t_now + 1e-9:
            t_arr, s, kind, fix, outcome, p_true = heapq.heappop(pending)
            ev.append((t_arr, 0, kind, (fix, outcome, p_true)))
        aids = self.config.aids
        if aids.baro:
            ev += [(float(r["t"]), 1, "baro", r) for r in chunk.baro]
        if aids.heading:
            ev += [(float(r["t"]), 2, "heading", r) for r in chunk.heading]
        if aids.odometry:
            ev += [(float(r["t"]), 3, "odometry", r) for r in chunk.odometry]
        ev.sort(key=lambda e: (e[0], e[1]))
        return ev

    def _feed(self, chunk, events, fused, imu_only, fix_fh, stats, next_rec: float, rec_dt: float):
        """Feed one step's IMU samples and arrived aiding inputs in arrival order; the estimate rows recorded."""
        from navfuse.runner import feed_log_row, imu_block_end, imu_float_rows

        imu = chunk.imu
        t_list = imu["t"].tolist()
        imu_rows = imu_float_rows(imu)
        truth = chunk.truth
        rows = []
        ev_i, n = 0, len(t_list)
        i = 0
        while i < n or ev_i < len(events):
            t_ev = events[ev_i][0] if ev_i < len(events) else math.inf
            while i < n and t_list[i] <= t_ev:
                # the samples up to the next aiding input, in blocks that end at each recorded one
                rec_t = next_rec - 1e-9
                j = imu_block_end(t_list, i, t_ev, rec_t)
                fused.feed_imu_rows(imu_rows, i, j)
                imu_only.feed_imu_rows(imu_rows, i, j)
                i = j
                if t_list[i - 1] >= rec_t:
                    rows.append(self._estimate_row(t_list[i - 1], truth[min(i - 1, len(truth) - 1)], fused, imu_only))
                    next_rec += rec_dt
            if ev_i >= len(events):
                break
            _, _, kind, payload = events[ev_i]
            ev_i += 1
            if kind in ("fix", "gnss"):
                fix, outcome, p_true = payload
                status = fused.feed_fix(fix)
                if status.fused:
                    stats["last_fused_fix_t"] = float(fix.t)
                if kind == "gnss":
                    imu_only.feed_fix(fix)
                    stats["gnss_fixes"] += 1
                else:
                    stats["fixes_delivered"] += 1
                    stats["fixes_accepted"] += int(status.fused)
                    fix_fh.write(json.dumps(_fix_line(outcome, status, p_true, self.origin), default=_json_default) + "\n")
            else:
                feed_log_row(fused, kind, payload)
        if not rows:
            return None
        return np.array(rows, dtype=ESTIMATE_DTYPE)

    def _estimate_row(self, t: float, truth_row, fused, imu_only) -> tuple:
        f, d = fused.estimate(), imu_only.estimate()
        return (t, truth_row["p_ned"], truth_row["v_ned"], truth_row["q_nb"], f.p_ned, f.v_ned, f.q_nb, f.b_a, f.b_g,
                f.cov[0:3, 0:3], np.diag(f.cov), d.p_ned, d.v_ned, d.cov[0:3, 0:3], self.denied(t))

    @staticmethod
    def _drain_aid_log(est, writer, stats) -> None:
        for a in est.aid_log:
            writer.writerow([f"{a.t:.3f}", a.source, int(a.fused), a.reason, f"{a.test_ratio:.4g}",
                             " ".join(f"{x:.6g}" for x in np.atleast_1d(a.observation)),
                             " ".join(f"{x:.4g}" for x in np.atleast_1d(a.observation_variance)),
                             " ".join(f"{x:.4g}" for x in np.atleast_1d(a.innovation)),
                             " ".join(f"{x:.4g}" for x in np.atleast_1d(a.innovation_variance))])
        stats["aid_log_rows"] += len(est.aid_log)
        est.aid_log.clear()

    def _bar(self, duration: float):
        if not self.progress:
            return None
        from tqdm import tqdm

        mode = "closed loop" if self.closed else "open loop"
        return tqdm(total=round(duration), unit="sim s", desc=f"{mode} ({self.config.fix_source.kind})",
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {n}/{total} sim s [{elapsed}<{remaining}]{postfix}")

    def _bar_update(self, bar, t_now, last_t, stats, fused, chunk) -> None:
        e = fused.estimate()
        sigma_h = math.sqrt(max(e.cov[0, 0] + e.cov[1, 1], 0.0))
        p_true = chunk.truth["p_ned"][-1]
        err_h = float(np.hypot(*(e.p_ned[:2] - p_true[:2])))
        denied_s = sum(max(0.0, min(b, t_now) - a) for a, b in self.denied_windows())
        rate = stats["fixes_accepted"] / denied_s if denied_s > 0 else 0.0
        bar.set_postfix_str(f"fixes {rate:.2f}/s, σ_h {sigma_h:.1f} m, error {err_h:.1f} m", refresh=False)
        bar.update(round(t_now) - round(last_t))


def iter_fix_log(path: str | Path):
    """The lines of a run's ``fixes.jsonl``, one at a time (a torn last line of an interrupted run is skipped)."""
    with Path(path).open() as fh:
        for raw in fh:
            try:
                yield json.loads(raw)
            except json.JSONDecodeError:
                continue


def read_fix_log(path: str | Path) -> list[dict[str, Any]]:
    """The lines of a run's ``fixes.jsonl`` (a torn last line of an interrupted run is skipped)."""
    return list(iter_fix_log(path))


def cross_track_m(p_ne: np.ndarray, scenario) -> np.ndarray:
    """Horizontal distance (m) of each point to the nearest leg of the route (start → waypoints, looped)."""
    route = scenario.route
    pts = [tuple(route.start_ne_m), *[tuple(w) for w in route.waypoints_ne_m]]
    if route.loop:
        pts.append(tuple(route.waypoints_ne_m[0]))
    a = np.asarray(pts[:-1], float)
    b = np.asarray(pts[1:], float)
    if len(a) == 0:
        return np.hypot(*(p_ne - np.asarray(pts[0])).T)
    p = np.asarray(p_ne, float)[:, None, :]
    ab = (b - a)[None]
    length2 = np.maximum(np.sum(ab**2, axis=-1), 1e-12)
    s = np.clip(np.sum((p - a[None]) * ab, axis=-1) / length2, 0.0, 1.0)
    closest = a[None] + s[..., None] * ab
    return np.min(np.hypot(*(p - closest).transpose(2, 0, 1)), axis=1)


class _Moments:
    """Running count, Σx², max and last value of a series fed in chunks."""

    def __init__(self) -> None:
        self.n, self.sum2, self.max, self.last = 0, 0.0, -math.inf, math.nan

    def add(self, x: np.ndarray) -> None:
        if len(x):
            self.n += len(x)
            self.sum2 += float(np.sum(np.square(x, dtype=float)))
            self.max = max(self.max, float(np.max(x)))
            self.last = float(x[-1])

    @property
    def rms(self) -> float:
        return math.sqrt(self.sum2 / self.n) if self.n else math.nan

    @property
    def maximum(self) -> float:
        return self.max if self.n else math.nan


class _ErrorBlock:
    """The ``fused``/``imu_only`` block of :func:`run_metrics`, accumulated over chunks of denied samples."""

    def __init__(self) -> None:
        self.h, self.v = _Moments(), _Moments()
        self.flown = 0.0
        self._prev_ne: np.ndarray | None = None  # the last denied truth position (distance across chunks)

    def add(self, p: np.ndarray, p_true: np.ndarray) -> None:
        from navfuse import metrics as M

        if not len(p):
            return
        h, v = M.horizontal_vertical_error(p, p_true)
        self.h.add(h)
        self.v.add(v)
        ne = p_true[:, :2] if self._prev_ne is None else np.vstack([self._prev_ne, p_true[:, :2]])
        self.flown += M.distance_flown(ne) if len(ne) > 1 else 0.0
        self._prev_ne = p_true[-1:, :2].copy()

    def as_dict(self) -> dict[str, float]:
        final = self.h.last if self.h.n else math.nan
        return {"horizontal_rmse_m": self.h.rms, "horizontal_max_m": self.h.maximum, "vertical_rmse_m": self.v.rms,
                "final_horizontal_m": final, "distance_flown_m": self.flown,
                "drift_pct_of_distance": 100.0 * final / self.flown if self.flown > 0 and self.h.n else math.nan}


def run_metrics(estimates: str | Path, fixes: str | Path, windows, scenario, stats: dict,
                chunk_rows: int = 1024) -> dict[str, Any]:
    """Metrics of a run over its GNSS-denied samples (JSON-ready), read from its ``estimates.npy``
    and ``fixes.jsonl`` (``chunk_rows`` rows at a time: memory does not grow with flight time).

    ``fused``/``imu_only``: horizontal RMSE and max, vertical RMSE, final error, drift as %
    of the distance flown while denied. ``cross_track``: the truth's distance to the route
    (how far drift pushed the aircraft off its path). ``consistency``: position NEES
    (3 dof) with its 95 % band. ``fixes``: exposures, fixes delivered/accepted,
    ``fix_availability`` (accepted fixes per exposure), raw fix error against the truth,
    reasons for frames without a fix.
    """
    from navfuse import metrics as M

    lo, hi = M.nees_band()
    fused, imu_only = _ErrorBlock(), _ErrorBlock()
    xt_denied, xt_before = _Moments(), _Moments()
    nees_n, nees_sum, nees_in, var_h_sum = 0, 0.0, 0, 0.0
    for chunk in iter_npy_rows(estimates, chunk_rows):
        m = chunk["denied"]
        xt = cross_track_m(chunk["truth_p_ned"][:, :2], scenario)
        xt_denied.add(xt[m])
        xt_before.add(xt[~m])
        if not np.any(m):
            continue
        d = chunk[m]
        fused.add(d["fused_p_ned"], d["truth_p_ned"])
        imu_only.add(d["imu_only_p_ned"], d["truth_p_ned"])
        nees = M.position_nees(d["fused_p_ned"], d["truth_p_ned"], d["fused_cov_p"])
        nees_n += len(nees)
        nees_sum += float(np.sum(nees))
        nees_in += int(np.sum((nees >= lo) & (nees <= hi)))
        var_h_sum += float(np.sum(d["fused_var"][:, 0] + d["fused_var"][:, 1]))
    exposures = accepted = delivered = delivered_accepted = 0
    fix_err, inlier_err = _Moments(), _Moments()
    reasons: dict[str, int] = {}
    for x in iter_fix_log(fixes):
        exposures += 1
        accepted += int(bool(x.get("accepted")))
        if x.get("reason"):
            reasons[x["reason"]] = reasons.get(x["reason"], 0) + 1
        if "t_arrival" in x and x.get("reason") != "not_delivered":
            delivered += 1
            delivered_accepted += int(bool(x.get("accepted")))
            fix_err.add(np.array([x["truth_error_m"]], float))
            if not x.get("truth_outlier"):
                inlier_err.add(np.array([x["truth_error_m"]], float))
    return {
        "denied_windows_s": [list(w) for w in windows],
        "denied_samples": nees_n,
        "fused": fused.as_dict(),
        "imu_only": imu_only.as_dict(),
        "cross_track": {"rmse_m": xt_denied.rms, "max_m": xt_denied.maximum, "rmse_before_denial_m": xt_before.rms},
        "consistency": {"nees_band": [lo, hi], "nees_mean": nees_sum / nees_n if nees_n else math.nan,
                        "nees_in_band_fraction": nees_in / nees_n if nees_n else math.nan,
                        "predicted_horizontal_rms_m": math.sqrt(var_h_sum / nees_n) if nees_n else math.nan},
        "fixes": {"exposures": exposures, "delivered": delivered, "accepted": accepted,
                  "rejected": delivered - delivered_accepted,
                  "fix_availability": accepted / exposures if exposures else math.nan,
                  "horizontal_rmse_m": fix_err.rms, "inlier_horizontal_rmse_m": inlier_err.rms,
                  "reasons": reasons},
        "gnss_fixes": stats.get("gnss_fixes", 0),
        "aid_log_rows": stats.get("aid_log_rows", 0),
    }


def load_estimates(run_dir: str | Path, max_rows: int | None = None) -> np.ndarray:
    """``estimates.npy`` of a run folder (ESTIMATE_DTYPE); with ``max_rows``, every k-th row
    (k = ⌈rows / max_rows⌉, the first row kept), read a chunk at a time: the report of a long
    flight holds at most ``max_rows`` rows."""
    from numpy.lib import format as npy

    path = Path(run_dir) / "estimates.npy"
    if max_rows is None:
        return np.load(path)
    with path.open("rb") as fh:
        version = npy.read_magic(fh)
        shape = (npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0)(fh)[0]
    stride = max(1, -(-shape[0] // max(1, int(max_rows))))
    if stride == 1:
        return np.load(path)
    parts = []
    for chunk in iter_npy_rows(path, stride * max(1, 1024 // stride)):  # a multiple of the stride: the phase stays 0
        parts.append(chunk[::stride].copy())
    return np.concatenate(parts) if parts else np.zeros(0, ESTIMATE_DTYPE)


def run_study_file(config: RunConfig, out_dir: str | Path, *, open_loop: bool | None = None, progress: bool = False,
                   cores: int | None = None, report: bool = True, fix_source=None) -> RunResult:
    """Fly ``config`` in the loop into ``out_dir`` and (``report``) write its plots and HTML page."""
    result = ClosedLoopRun(config, out_dir, open_loop=open_loop, progress=progress, cores=cores,
                           fix_source=fix_source).run()
    if report and (config.report.plots or config.report.html):
        from navfuse.report.closed_loop import write_run_report

        result.paths.update(write_run_report(result.out_dir, config))
    return result
