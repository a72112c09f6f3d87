"""Renderer and gallery throughput: prints JSON (and writes it with --out).

* ``frames_per_s``: 256×256 RGB + depth (+ normals) frames at 200 m AGL over the
  procedural city, nadir and 45°, from a prepared terrain (the terrain of a view is read
  once and reused by the following frames, as in flight). Numba backend (default path)
  and the torch backend as the baseline measured in the same run; ``speedup`` is their ratio.
* ``terrain_prepare_s``: reading the view's window from the (warm) source + building the
  clearance maps, per view.
* ``cpu_s_per_frame``: process CPU time of one frame (all threads) — less sensitive to
  other load than wall time; ``2 / cpu_s_per_frame`` bounds frames/s on two idle cores.
* ``tiles_per_s``: satellite-gallery tiles (200 m, 256 px) generated from a cold
  procedural city (tile generation + colouring + JPEG/depth/JSON writing).

Run: ``python benchmarks/render.py --out bench_render.json``. The machine's load average
is recorded: timings on a shared machine are upper bounds on the cost.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import numpy as np


def _time_frames(terrain, pose, backend: str, n: int) -> float:
    from sim.camera.render import render

    render(terrain, pose, backend=backend)  # warm (numba compile/cache load)
    times, cpu = [], []
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        render(terrain, pose, backend=backend)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(times)), float(np.median(cpu))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--gallery-tiles", type=int, default=3, help="gallery is N×N tiles")
    parser.add_argument("--terrain-gsd", type=float, nargs="+", default=[1.0, 0.5],
                        help="DSM cell sizes to render over, m (1.0 m matches the 0.9 m nadir pixel at 200 m)")
    args = parser.parse_args()

    import numba
    import torch

    # the numba path (march + shading) runs in numba threads; torch (the baseline backend)
    # on one thread — a second torch thread only adds contention on a shared 2-core machine
    torch.set_num_threads(1)
    # the renderer picks its numba threading layer on import (see sim.camera._cast_numba);
    # numba.set_num_threads launches the layer, so the import must come first
    import sim.camera._cast_numba  # noqa: F401

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))

    from navfuse.records import GeoOrigin
    from sim.camera.model import intrinsics_from_fov, look_at_pose
    from sim.camera.render import Terrain, view_window
    from sim.world.gallery import GalleryConfig, write_gallery
    from sim.world.procedural import ProceduralCity, ProceduralCityConfig

    origin = GeoOrigin(60.1699, 24.9384, 0.0)
    city = ProceduralCity(origin, ProceduralCityConfig(seed=args.seed))
    k = intrinsics_from_fov(256, 256, np.radians(60))
    result = {"seed": args.seed, "threads": args.threads, "image": "256x256 RGB+depth+normals", "altitude_agl_m": 200.0,
              "load_average_before": os.getloadavg(), "cpu_count": os.cpu_count(), "views": {}}
    for gsd in args.terrain_gsd:
        for view, pitch in (("nadir", 0.0), ("oblique_45", 45.0)):
            name = f"{view}_dsm_{gsd:g}m"
            pose = look_at_pose((0.0, 0.0), 200.0, np.radians(pitch), np.radians(30.0), k)
            window = view_window(pose, origin, gsd, max_range_m=900.0)
            city.read(window, "drone")  # warm the tile cache
            t0 = time.perf_counter()
            terrain = Terrain(city.read(window, "drone"))
            prep = time.perf_counter() - t0
            t_numba, cpu_numba = _time_frames(terrain, pose, "numba", args.frames)
            t_torch, _ = _time_frames(terrain, pose, "torch", max(2, args.frames // 3))
            result["views"][name] = {
                "pitch_deg": pitch,
                "dsm_gsd_m": gsd,
                "terrain_window_px": [window.width, window.height],
                "terrain_prepare_s": round(prep, 3),
                "frames_per_s": round(1.0 / t_numba, 2),
                # CPU seconds one frame costs (all threads): 2 / this = frames/s on two idle cores
                "cpu_s_per_frame": round(cpu_numba, 4),
                "frames_per_s_torch_baseline": round(1.0 / t_torch, 2),
                "speedup_vs_torch": round(t_torch / t_numba, 2),
            }
    cold = ProceduralCity(origin, ProceduralCityConfig(seed=args.seed + 1))
    n = args.gallery_tiles
    cfg = GalleryConfig(north_min_m=0.0, north_max_m=200.0 * n, east_min_m=0.0, east_max_m=200.0 * n, tile_size_m=200.0,
                        overlap=0.0, image_px=256)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        index = write_gallery(cold, cfg, tmp)
        dt = time.perf_counter() - t0
    result["gallery"] = {"tiles": len(index["tiles"]), "tile_size_m": 200.0, "image_px": 256, "tiles_per_s": round(len(index["tiles"]) / dt, 3)}
    result["frames_per_s"] = {v: result["views"][v]["frames_per_s"] for v in result["views"]}
    result["tiles_per_s"] = result["gallery"]["tiles_per_s"]
    result["numba_threading_layer"] = numba.threading_layer()
    result["load_average_after"] = os.getloadavg()
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
