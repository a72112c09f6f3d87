"""A rendering fix source (CVGL) in its own process, beside the closed loop.

The loop (JSBSim, guidance, sensors, the estimators) is one Python thread; a fix (render,
rectify, descriptor, registration) is mostly Python-driven numpy/OpenCV/torch work. In one
process the two share the GIL and the second core is barely used. :class:`FixProcess`
starts a worker process (a fresh interpreter, ``python -c``: no fork of a process holding
OpenMP/torch threads, and unlike ``multiprocessing``'s spawn it does not re-run the caller's
``__main__``) joined by a socket pair, which builds its own world, model, gallery and map from
the study (:func:`worker_main`), then
answers the loop's exposures in order: the loop sends ``(t_exposure, truth row, estimate
snapshot, sample)``, the worker renders, localises and, for a sampled exposure, writes the
report's frame, and sends back the :class:`~navfuse.fixsources.FixOutcome` with the thread
CPU seconds of each part.

What the worker computes depends only on what it is sent and on the study (its world, model
and seed), and it answers in exposure order, so a run gives the same fixes as with the fix
computed inline in the loop's process at the same thread counts. The world's tile cache
only memoises (a tile is a function of its coordinates and the world's seed), so the worker
warms it while it waits (:meth:`FixProcess.warm`: the terrain the next exposure is predicted
to see) without changing any frame.

The loop's process never imports the model (torch) or builds the world for the source: the
worker's set-up overlaps the flight up to the first exposure.

Ctrl-C: the worker runs in its own session, so the terminal's SIGINT reaches only the loop,
which ends at its step boundary as without a worker; :meth:`FixProcess.close` stops the worker,
and a worker whose loop went away ends at the closed socket.
"""

from __future__ import annotations

import os
import resource
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


#: Idle pool threads of the worker sleep instead of spinning: the worker's second thread shares a
#: core with the loop, which must get it back the moment the worker has answered (OpenMP: torch;
#: OpenCV's pthreads pool). Set in the worker's environment before those libraries load.
PASSIVE_WAIT_ENV = {"OMP_WAIT_POLICY": "PASSIVE", "OPENCV_THREAD_POOL_ACTIVE_WAIT_PAUSE_LIMIT": "0",
                    "OPENCV_THREAD_POOL_ACTIVE_WAIT_WORKER": "0", "OPENCV_THREAD_POOL_ACTIVE_WAIT_MAIN": "0"}


@dataclass
class WorkerCpu:
    """Thread CPU seconds the worker spent, per part (``metrics.json`` → ``timing.cpu_s``)."""

    render: float = 0.0
    localize: float = 0.0
    report_frames: float = 0.0
    warm: float = 0.0
    #: wall seconds from receiving a job to sending its outcome (beside the thread CPU above)
    busy_wall: float = 0.0
    renders: int = 0
    peak_rss_mb: float = 0.0


def serve(fd: int, entry: str = "fix") -> None:
    """Entry point of a worker interpreter: the socket ``fd``, whose first message is the
    arguments of :func:`worker_main` (``entry`` "fix") or :func:`terrain_main` ("terrain")."""
    from multiprocessing.connection import Connection

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from navfuse.closed_loop import bound_heap

    bound_heap()  # the worker makes and drops the tile and frame arrays (see bound_heap)
    conn = Connection(fd)
    try:
        args = conn.recv()
    except EOFError:
        return
    (worker_main if entry == "fix" else terrain_main)(conn, *args)
    # Done: everything the worker writes is closed as it goes (frames, tiles) and its outcomes
    # are sent. Leave without the interpreter's teardown — freeing the model, the map and the
    # libraries' pools took ≈ 1.7 s, which the loop spent waiting for the worker to exit.
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    conn.close()
    os._exit(0)


def _spawn(entry: str, args: tuple, env_extra: dict):
    """(process, connection) of a worker interpreter running :func:`serve` for ``entry``."""
    import json
    import socket
    import subprocess
    import sys
    from multiprocessing.connection import Connection

    mine, theirs = socket.socketpair()
    boot = ("import sys, json; sys.path[:] = json.loads(sys.argv[1]); "
            "from navfuse.fixworker import serve; serve(int(sys.argv[2]), sys.argv[3])")
    proc = subprocess.Popen([sys.executable, "-c", boot, json.dumps(sys.path), str(theirs.fileno()), entry],
                            pass_fds=(theirs.fileno(),), env={**os.environ, **env_extra}, start_new_session=True)
    theirs.close()
    conn = Connection(mine.detach())
    conn.send(args)
    return proc, conn


def _stop(proc, conn, wait: bool) -> None:
    import subprocess

    try:
        if wait and proc.poll() is None:
            conn.send(("stop",))
            proc.wait(timeout=10.0)
    except (OSError, subprocess.TimeoutExpired):
        pass
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    conn.close()


#: How far ahead of the flight (s of simulated time) the terrain worker generates tiles.
TERRAIN_LOOKAHEAD_S = 60.0


def terrain_main(conn, config, folder: str, plan: list[tuple[float, int, int]], variant: str, keep: bool = False) -> None:
    """The terrain worker (``SCHED_IDLE``: it runs on the cycles the loop and the fix worker leave): generate
    the procedural world's tiles of ``plan`` — (route time, tile row, tile column), in time order —
    into ``folder`` for the fix worker's :attr:`~sim.world.procedural.ProceduralCity.tile_store`,
    at most :data:`TERRAIN_LOOKAHEAD_S` ahead of the time the loop last reported. Tiles the folder
    holds already (an earlier run's, ``keep``: a folder that outlives the run) are not made again."""
    _run_when_idle()
    from navfuse.closed_loop import configure_threads, load_run_scenario, make_world

    configure_threads(1)
    world = make_world(config, load_run_scenario(config))
    world.config = world.config.model_copy(update={"cache_tiles": 16})  # the tiles go to disk, not memory
    t_now, i = (plan[0][0] if plan else 0.0), 0
    while True:
        try:
            while conn.poll() or i >= len(plan) or plan[i][0] > t_now + TERRAIN_LOOKAHEAD_S:
                msg = conn.recv()
                if msg[0] == "stop":
                    return
                t_now = float(msg[1])
        except (EOFError, OSError):
            # the loop went away without stopping us (killed): nobody else will remove a run's own tiles
            if not keep:
                import shutil

                shutil.rmtree(folder, ignore_errors=True)
            return
        _, ti, tj = plan[i]
        i += 1
        if world._tile_path(Path(folder), ti, tj, variant).is_file():
            continue
        try:
            world.store_tile(ti, tj, variant, folder)
        except OSError:  # the folder went away: the run ended
            return


def _run_when_idle() -> str:
    """Schedule this process only on CPU time nobody else wants: Linux's ``SCHED_IDLE`` (a task of
    any other class that wakes takes the CPU at once), else ``nice 19``. A niced task keeps a
    core until the scheduler's wake-up granularity has passed, which on two cores delayed every
    wake-up of the fix worker's lanes by milliseconds. Returns the policy set."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return "idle"
    except (AttributeError, OSError):
        try:
            os.nice(19)
        except OSError:
            return "normal"
        return "nice 19"


def terrain_plan(config, scenario, world, t_first: float, radius_m: float) -> list[tuple[float, int, int]]:
    """(route time, tile row, tile column) of the procedural world's tiles within ``radius_m`` of
    the route flown from ``t_first`` to the end, each at the first time the route comes near it."""
    from navfuse.closed_loop import route_flown_ne

    t_end = float(scenario.duration_s)
    if t_end <= t_first:
        return []
    pts = route_flown_ne(scenario, t_first, t_end, slack=0.0)
    times = np.linspace(t_first, t_end, len(pts))  # evenly spaced along the route at its speed
    size = float(world.config.tile_size_m)
    seen: dict[tuple[int, int], float] = {}
    for (n, e), t in zip(pts, times):
        for ti in range(int(np.floor((n - radius_m) / size)), int(np.floor((n + radius_m) / size)) + 1):
            for tj in range(int(np.floor((e - radius_m) / size)), int(np.floor((e + radius_m) / size)) + 1):
                seen.setdefault((ti, tj), float(t))
    return sorted((t, ti, tj) for (ti, tj), t in seen.items())


def worker_main(conn, config, out_dir: str, threads: int, tile_store: str | None = None, lanes: int = 1) -> None:
    """The worker: build the study's fix source, then answer ``("frame", ...)`` (render an exposure
    ahead of its job), ``("job", ...)`` and ``("warm", ...)`` messages until ``("stop",)`` or the
    connection closes. ``threads``: the libraries' pools;
    ``lanes``: the threads a fix's large pieces are dealt to (:mod:`sim.lanes`)."""
    try:
        from navfuse.closed_loop import build_fix_source, configure_threads, load_run_scenario, sample_frame
        from sim.lanes import set_lanes

        configure_threads(threads)
        set_lanes(lanes)
        scenario = load_run_scenario(config)
        source = build_fix_source(config, scenario)
        if tile_store is not None and hasattr(source.source, "tile_store"):
            source.source.tile_store = tile_store  # tiles the terrain worker generated ahead
        import cv2  # noqa: F401  (the registration's; imported now so that its pool is limited too)

        configure_threads(threads)  # torch, numba and OpenCV are imported now: their pools too
        origin = scenario.origin.geo_origin()
        render = source.render
        last_frame: list[Any] = [None]

        def timed_render(t_exposure, truth_sample):
            out = render(t_exposure, truth_sample)
            last_frame[0] = (float(t_exposure), out[0])
            return out

        source.render = timed_render
        _warm_renderer(source)
        #: frames rendered on a ``("frame", ...)`` message before their job's estimate came, by exposure time
        early: dict[float, Any] = {}
        early_clock, early_wall = None, 0.0

        def render_or_early(t_exposure, truth_sample):
            got = early.pop(float(t_exposure), None)
            return got if got is not None else timed_render(t_exposure, truth_sample)
        conn.send(("ready", {"map": getattr(getattr(source, "config", None), "map", None), "pid": os.getpid(),
                             "threads": threads, "lanes": lanes}))
    except Exception:
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg[0] == "stop":
            return
        if msg[0] == "frame":  # an exposure's truth, sent before the loop has its estimate: render now
            f0 = time.perf_counter()
            _, t_exposure, truth_row = msg
            early_clock = _RenderClock(timed_render)
            early.clear()  # a frame whose job never came (the flight ended between the two messages)
            early[float(t_exposure)] = early_clock(t_exposure, truth_row)
            early_wall = time.perf_counter() - f0
            continue
        if msg[0] == "warm":
            if not conn.poll():  # a job waiting goes first
                c0 = time.thread_time()
                try:
                    _warm(source, msg[1], msg[2])
                except Exception:  # a guess at future terrain: nothing depends on it
                    pass
                conn.send(("warmed", time.thread_time() - c0))
            else:
                conn.send(("warmed", 0.0))
            continue
        w0 = time.perf_counter()
        _, t_exposure, truth_row, estimate, sample = msg
        job_render = early_clock if float(t_exposure) in early else None
        cpu = WorkerCpu()
        c0 = time.thread_time()
        r_cpu = _RenderClock(render_or_early)
        source.render = r_cpu
        outcome = source.observe(t_exposure, truth_row, estimate, origin)
        early.clear()  # not used: the estimate was unusable (the outcome says why)
        c1 = time.thread_time()
        if job_render is not None:  # the frame was rendered before the estimate came
            r_cpu.cpu_s, r_cpu.calls = r_cpu.cpu_s + job_render.cpu_s, max(r_cpu.calls, job_render.calls)
            c0 -= job_render.cpu_s
        if sample:
            frame = last_frame[0] if last_frame[0] is not None and abs(last_frame[0][0] - t_exposure) < 1e-9 else None
            sample_frame(Path(out_dir), origin, source, t_exposure, truth_row, outcome, frame)
        c2 = time.thread_time()
        cpu.render, cpu.renders = r_cpu.cpu_s, r_cpu.calls
        cpu.localize = (c1 - c0) - r_cpu.cpu_s
        cpu.report_frames = c2 - c1
        cpu.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        cpu.busy_wall = time.perf_counter() - w0 + (early_wall if job_render is not None else 0.0)
        conn.send(("outcome", outcome, cpu))


class _RenderClock:
    def __init__(self, render) -> None:
        self._render, self.cpu_s, self.calls = render, 0.0, 0

    def __call__(self, t_exposure, truth_sample):
        c0 = time.thread_time()
        try:
            return self._render(t_exposure, truth_sample)
        finally:
            self.cpu_s += time.thread_time() - c0
            self.calls += 1


def _warm_renderer(source) -> None:
    """Render one frame over a flat synthetic square so that the renderer's compiled kernels are
    loaded during set-up, not at the first exposure (≈ 1.5 s). Nothing of it is kept."""
    from sim.camera.model import camera_pose
    from sim.camera.render import Terrain, render
    from sim.world.base import OrthoRaster
    from sim.world.georef import GroundWindow

    cfg = getattr(source, "config", None)
    if cfg is None or not hasattr(cfg, "camera"):
        return
    n, g = 64, 8.0
    win = GroundWindow(source.source.origin, n * g / 2, -n * g / 2, g, n, n)
    raster = OrthoRaster(win, np.full((n, n, 3), 128, np.uint8), np.zeros((n, n), np.float32),
                         np.zeros((n, n, 3), np.uint8), np.zeros((n, n), np.uint8))
    try:
        render(Terrain(raster), camera_pose(np.array([0.0, 0.0, -200.0]), np.array([1.0, 0.0, 0.0, 0.0]), cfg.camera, 0.0))
    except Exception:  # a warm-up only
        pass


def _warm(source, t_exposure: float, truth_row) -> None:
    """Read the terrain the camera would see at ``truth_row``'s pose (a predicted one) into the
    world's tile cache: the tiles of the window :func:`sim.camera.render.render_view` reads, for a
    world that has ``prefetch`` (the procedural city); nothing for the others."""
    from sim.camera.model import camera_pose
    from sim.camera.render import _clip_to_map, view_window

    cfg, world = source.config, source.source
    pose = camera_pose(truth_row["p_ned"], truth_row["q_nb"], cfg.camera, t_exposure)
    if not callable(getattr(world, "prefetch", None)):  # a world without a tile cache to fill
        return
    world.prefetch(_clip_to_map(view_window(pose, world.origin, cfg.render_gsd_m, max_range_m=cfg.max_range_m), world), "drone")


class FixProcess:
    """The parent side: start the worker, send exposures, receive outcomes in order."""

    def __init__(self, config, out_dir: Path, threads: int, terrain: tuple[list, str] | None = None, lanes: int = 1,
                 store: Path | None = None) -> None:
        """``terrain``: the terrain worker's plan and capture; ``store``: the folder its tiles go to and
        stay in after the run (:func:`navfuse.closed_loop.terrain_store`), None for a temporary one."""
        import tempfile

        env = {k: str(threads) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")}
        env.update(PASSIVE_WAIT_ENV)
        self._terrain = None
        self.tile_store: str | None = None
        self._keep_store = False
        if terrain is not None and terrain[0]:
            if store is not None:
                try:
                    Path(store).mkdir(parents=True, exist_ok=True)
                    self.tile_store, self._keep_store = str(store), True
                except OSError:  # an unwritable cache: a run's own folder, as without one
                    pass
            if self.tile_store is None:
                self.tile_store = tempfile.mkdtemp(prefix="navfuse-terrain-")
            self._terrain = _spawn("terrain", (config, self.tile_store, terrain[0], terrain[1], self._keep_store),
                                   {**env, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"})
        self._proc, self._conn = _spawn("fix", (config, str(out_dir), int(threads), self.tile_store, int(lanes)), env)
        self.ready: dict | None = None
        self.t_ready: float | None = None  # time.perf_counter() when the worker said it was ready
        self.cpu = WorkerCpu()
        self._warms_out = 0

    def _recv(self):
        """The next message that is not a warm-up acknowledgement; raises if the worker failed."""
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, ConnectionError):
                raise RuntimeError(f"fix worker process ended (exit code {self._proc.poll()})") from None
            if msg[0] == "warmed":
                self._warms_out -= 1
                self.cpu.warm += msg[1]
                continue
            if msg[0] == "error":
                raise RuntimeError(f"fix worker process failed to build the fix source:\n{msg[1]}")
            if msg[0] == "ready":
                self.ready, self.t_ready = msg[1], time.perf_counter()
                continue
            return msg

    def frame(self, t_exposure: float, truth_row) -> None:
        """Send an exposure's truth ahead of its job (:meth:`submit`, with the same truth, next):
        the worker renders the frame while the loop's estimator takes the step up to the exposure."""
        self._conn.send(("frame", float(t_exposure), truth_row))

    def submit(self, t_exposure: float, truth_row, estimate, sample: bool) -> None:
        self._conn.send(("job", float(t_exposure), truth_row, estimate, bool(sample)))
        if self._terrain is not None:
            try:
                self._terrain[1].send(("time", float(t_exposure)))
            except OSError:  # the terrain worker ended (its plan done, or failed): the fix worker generates
                self._terrain = None

    def warm(self, t_exposure: float, truth_row) -> bool:
        """Ask the idle worker to read the terrain of a predicted pose (at most one request in
        flight); True when asked."""
        if self._warms_out > 0:
            return False
        self._conn.send(("warm", float(t_exposure), truth_row))
        self._warms_out += 1
        return True

    def result(self):
        """The outcome of the oldest exposure not yet returned."""
        _, outcome, cpu = self._recv()
        for name in ("render", "localize", "report_frames", "busy_wall"):
            setattr(self.cpu, name, getattr(self.cpu, name) + getattr(cpu, name))
        self.cpu.renders += cpu.renders
        self.cpu.peak_rss_mb = max(self.cpu.peak_rss_mb, cpu.peak_rss_mb)
        return outcome

    def close(self, wait: bool = True) -> None:
        if self._proc is None:
            return
        _stop(self._proc, self._conn, wait)
        self._proc = None
        if self._terrain is not None:
            _stop(*self._terrain, wait=False)
            self._terrain = None
        if self.tile_store is not None:
            if self._keep_store:
                from navfuse.closed_loop import trim_terrain_cache

                trim_terrain_cache(Path(self.tile_store).parent)
            else:
                import shutil

                shutil.rmtree(self.tile_store, ignore_errors=True)
            self.tile_store = None


def predicted_truth_row(truth_row, dt: float):
    """``truth_row`` moved ``dt`` seconds ahead at its velocity (attitude kept): where the next
    exposure is expected, for :meth:`FixProcess.warm`."""
    row = truth_row.copy()
    row["p_ned"] = np.asarray(truth_row["p_ned"], float) + np.asarray(truth_row["v_ned"], float) * dt
    return row
