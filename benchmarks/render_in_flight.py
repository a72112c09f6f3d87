"""Rendering along a flight, world generation included: prints JSON (and writes it with --out).

Two measurements, each for the fast world build (compiled grain and shadows, bounding-box
rasteriser; the default) and the reference build (NumPy colouring over the padded
window, whole-tile masks; ``ProceduralCity.colour_method = raster_method = "reference"``)
as the baseline measured in the same run; both give the same pixels, which is checked:

* **in flight** (issue "CVGL as a navigation sensor", ``render_ms_per_frame_in_flight``):
  the flights of ``benchmarks/cvgl_fixes.py`` (straight legs at 33 m/s over its test area,
  one frame a second, AGL U(150, 300) m, gimbal pitch U(0, 30)°, any heading), each frame
  the ``drone`` capture with camera effects rendered by the CVGL fix source
  (``CvglFixSource.render``), from a **cold** procedural city: every tile the frames see
  is generated inside the timed loop. ``render_cpu_ms_per_frame_in_flight`` is process CPU
  time (all threads), the number that is comparable on a shared machine; wall beside it.
* **pairs** (issue "A trained (MGS)²-Net that ships", data generation ≥ 10 drone
  frames/s on 2 cores): ``sim.world.pairs.write_pairs`` in one process on a small grid
  (the settings of the shipped model's data: 128 px, rectified, effects, pitch ≤ 30°),
  cold city: ``cpu_s_per_drone_frame`` and ``drone_frames_per_cpu_s`` (per core); two
  worker processes on two idle cores give twice the latter.
* ``world_cost_s_per_km2``: CPU seconds per km² to read a box of the cold procedural
  city in the satellite capture at 6 m cells (geometry and colours built at 0.5 m, then
  resampled) — what the closed-loop report's map under a ground track costs.

Run: ``python benchmarks/render_in_flight.py --out render_in_flight.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _city(world_seed: int, method: str):
    from sim.world.sources import make_source

    city = make_source("procedural", seed=world_seed)
    city.colour_method = city.raster_method = method
    return city


def in_flight(world_seed: int, seed: int, frames: int, method: str) -> dict:
    import cvgl_fixes as cf

    from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig
    from sim.camera.model import CameraConfig

    area = cf.area_config(cf.TEST_BEARING_DEG, 800.0, 256)
    legs = cf.flights(np.random.default_rng(seed), area, frames, 10, 0.2)
    city = _city(world_seed, method)
    srcs = [CvglFixSource(CvglSourceConfig(model="given", camera=CameraConfig(gimbal_pitch_deg=leg["pitch_deg"]), seed=seed), city, None)
            for leg in legs]
    cpu, wall, digest = [], [], []
    for leg, src in zip(legs, srcs):
        for truth in leg["truth"]:
            t0, c0 = time.perf_counter(), time.process_time()
            rgb, depth, _ = src.render(float(truth["t"]), truth)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            digest.append((rgb, depth))
    return {"frames": len(cpu), "legs": len(legs),
            "render_cpu_ms_per_frame_in_flight": 1e3 * float(np.mean(cpu)),
            "render_ms_per_frame_in_flight": 1e3 * float(np.mean(wall)),
            "render_cpu_ms_per_frame_median": 1e3 * float(np.median(cpu)),
            "render_cpu_ms_first_frame_of_leg_mean": 1e3 * float(np.mean(cpu[:: 10])),
            "tiles_generated": len(city._tiles), "tiles_coloured": len(city._colours),
            "_frames": digest}


def pairs(world_seed: int, seed: int, classes: int, frames_per_class: int, method: str) -> dict:
    from sim.camera.effects import ExposureConfig
    from sim.world.pairs import PairConfig, write_pairs

    city = _city(world_seed, method)
    cfg = PairConfig(seed=seed, layout="grid", train_classes=classes, val_classes=0, test_classes=0, test_distractors=0,
                     frames_per_class=frames_per_class, image_px=128, tile_px=128, pitch_deg=(0.0, 30.0),
                     query="rectified", exposure=ExposureConfig())
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), time.process_time()
        write_pairs(city, cfg, tmp, workers=1)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        first = sorted((Path(tmp) / "train" / "drone").rglob("*.jpeg"))[:3]
        blobs = [p.read_bytes() for p in first]
    n = classes * frames_per_class
    return {"classes": classes, "drone_frames": n, "cpu_s": cpu, "wall_s": wall, "cpu_s_per_drone_frame": cpu / n,
            "drone_frames_per_cpu_s": n / cpu, "drone_frames_per_wall_s": n / wall, "_blobs": blobs}


def world_cost(world_seed: int, tiles: int, method: str, gsd_m: float = 6.0) -> dict:
    """CPU s per km² to read a square box of ``tiles`` × ``tiles`` tile sizes from a cold city
    in the satellite capture at ``gsd_m`` — what the closed-loop report does to draw the map
    under a ground track (``navfuse.report.closed_loop.map_background``, ``map_gsd_m`` 6 m)."""
    from sim.world.georef import GroundWindow

    city = _city(world_seed, method)
    half = tiles * city.config.tile_size_m / 2.0
    win = GroundWindow.covering(city.origin, -half, half, -half, half, gsd_m)
    c0 = time.process_time()
    city.read(win, "satellite")
    cpu = time.process_time() - c0
    km2 = (2.0 * half / 1000.0) ** 2
    return {"box_km2": km2, "gsd_m": gsd_m, "cpu_s": cpu, "world_cost_s_per_km2": cpu / km2}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--world-seed", type=int, default=3)
    parser.add_argument("--frames", type=int, default=60, help="frames along the flights (10 per leg)")
    parser.add_argument("--pair-classes", type=int, default=16)
    parser.add_argument("--frames-per-class", type=int, default=5)
    parser.add_argument("--cost-tiles", type=int, default=4, help="world cost on a box of N×N tile sizes")
    parser.add_argument("--methods", nargs="+", default=["fast", "reference"], choices=["fast", "reference"])
    parser.add_argument("--skip", nargs="*", default=[], choices=["flight", "pairs", "cost"])
    parser.add_argument("--out", default=None)
    args = parser.parse_args()

    import numba
    import torch

    torch.set_num_threads(1)
    import sim.camera._cast_numba  # noqa: F401  (picks the threading layer first)

    numba.set_num_threads(1)
    # compile / load the kernels outside the timed parts
    warm = _city(args.world_seed, "fast")
    warm.config = warm.config.model_copy(update={"tile_size_m": 32.0})
    warm.tile_colours(0, 0, "drone")
    from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig  # noqa: F401

    result = {"benchmark": "render_in_flight", "seed": args.seed, "world_seed": args.world_seed,
              "machine": {"cpus": os.cpu_count(), "load_average_start": list(os.getloadavg())}, "threads": 1}
    runs: dict[str, dict] = {}
    for method in args.methods:
        r = {}
        if "flight" not in args.skip:
            r["in_flight"] = in_flight(args.world_seed, args.seed, args.frames, method)
        if "pairs" not in args.skip:
            r["pairs"] = pairs(args.world_seed, args.seed, args.pair_classes, args.frames_per_class, method)
        if "cost" not in args.skip:
            r["world_cost"] = world_cost(args.world_seed, args.cost_tiles, method)
        runs[method] = r
        print(f"[{method}] done", file=sys.stderr, flush=True)
    if len(runs) == 2:
        f, ref = runs["fast"], runs["reference"]
        same = {}
        if "in_flight" in f:
            same["in_flight_frames_identical"] = all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
                                                     for a, b in zip(f["in_flight"]["_frames"], ref["in_flight"]["_frames"]))
            result["speedup_in_flight_cpu"] = ref["in_flight"]["render_cpu_ms_per_frame_in_flight"] / f["in_flight"]["render_cpu_ms_per_frame_in_flight"]
        if "pairs" in f:
            same["pairs_first_frames_identical"] = f["pairs"]["_blobs"] == ref["pairs"]["_blobs"]
            result["speedup_pairs_cpu"] = ref["pairs"]["cpu_s"] / f["pairs"]["cpu_s"]
        if "world_cost" in f:
            result["speedup_world_cost_cpu"] = ref["world_cost"]["cpu_s"] / f["world_cost"]["cpu_s"]
        result["identical_output"] = same
    for r in runs.values():
        for part in r.values():
            part.pop("_frames", None)
            part.pop("_blobs", None)
    result["runs"] = runs
    main_run = runs.get("fast") or next(iter(runs.values()))
    if "in_flight" in main_run:
        result["render_cpu_ms_per_frame_in_flight"] = main_run["in_flight"]["render_cpu_ms_per_frame_in_flight"]
        result["render_ms_per_frame_in_flight"] = main_run["in_flight"]["render_ms_per_frame_in_flight"]
    if "pairs" in main_run:
        result["drone_frames_per_cpu_s"] = main_run["pairs"]["drone_frames_per_cpu_s"]
    if "world_cost" in main_run:
        result["world_cost_s_per_km2"] = main_run["world_cost"]["world_cost_s_per_km2"]
    result["machine"]["load_average_end"] = list(os.getloadavg())
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
