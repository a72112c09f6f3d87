"""The CVGL fix in a worker process (:mod:`navfuse.fixworker`) gives the run the inline fix gives.

A short F450 flight over the GeoTIFF example map (``sim.world.example_map``) with CVGL fixes from
a tiny untrained (MGS)²-Net: the same study flown with the fix computed inline in the loop's
process and in the worker process must leave the same estimates to the last bit and the same fix
log (but the wall-clock ``ms`` of each stage). A Ctrl-C while the loop waits for the worker leaves
the folder readable and the worker gone.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from sim.world import example_map as em


@pytest.fixture(scope="module")
def own_map(tmp_path_factory, save_tiny_cvgl_model):
    root = tmp_path_factory.mktemp("fix_worker")
    em.write_geotiffs(root, gsd_m=1.0)
    save_tiny_cvgl_model(root / "tiny.pt")
    return root


def _fix_log(path):
    """The fix log without the wall-clock timings of each stage (``ms``), which differ run to run."""
    lines = []
    for line in path.read_text().splitlines():
        d = json.loads(line)
        for holder in (d, d.get("details", {}), d.get("provenance", {}), (d.get("provenance") or {}).get("details", {})):
            if isinstance(holder, dict):
                holder.pop("ms", None)
        lines.append(d)
    return lines


@pytest.mark.parametrize("lanes", [1, 2])
def test_worker_process_gives_the_inline_run(own_map, f450_map_study, tmp_path, lanes):
    """Also on two lanes (sim.lanes: ray cast, sweeps and noise on two threads), and with each
    frame rendered before the loop's estimator step up to its exposure (the ``frame`` message)."""
    from navfuse.closed_loop import ClosedLoopRun, run_config_from_dict

    cfg = run_config_from_dict(f450_map_study(own_map, "tiny.pt"))
    inline = ClosedLoopRun(cfg, tmp_path / "inline", cores=1, fix_worker="inline").run()
    worker = ClosedLoopRun(cfg, tmp_path / "process", cores=1, fix_worker="process", fix_worker_lanes=lanes).run()
    assert worker.metrics["timing"]["threads"]["fix_worker_lanes"] == lanes
    assert inline.metrics["timing"]["fix_worker"] == "inline" and worker.metrics["timing"]["fix_worker"] == "process"
    assert worker.status == "complete" and worker.metrics["fixes"]["exposures"] == 5  # 1 Hz from 3 s to 7 s
    a, b = np.load(inline.out_dir / "estimates.npy"), np.load(worker.out_dir / "estimates.npy")
    assert a.shape == b.shape and a.tobytes() == b.tobytes()
    log_a, log_b = _fix_log(inline.out_dir / "fixes.jsonl"), _fix_log(worker.out_dir / "fixes.jsonl")
    assert len(log_a) == 5 and log_a == log_b
    # the worker's CPU is accounted as the inline fix's is: render and localisation of every exposure
    t = worker.metrics["timing"]
    assert t["renders"] == 5 and t["cpu_s"]["render"] > 0 and t["cpu_s"]["fix_source"] > 0
    assert worker.metrics["fix_map"] == inline.metrics["fix_map"]
    # the sampled frames were written by the worker into the run folder
    named = [x["details"]["frame_png"] for x in log_b if "frame_png" in x.get("details", {})]
    assert named and all((worker.out_dir / n).is_file() for n in named)


def test_ctrl_c_while_waiting_for_the_worker_leaves_a_readable_folder(own_map, f450_map_study, tmp_path, monkeypatch):
    from navfuse import fixworker
    from navfuse.closed_loop import ClosedLoopRun, run_config_from_dict

    def interrupted(self):
        pids.append(self._proc.pid)
        raise KeyboardInterrupt  # Ctrl-C while the loop waits for the first exposure's outcome

    pids: list[int] = []
    monkeypatch.setattr(fixworker.FixProcess, "result", interrupted)
    r = ClosedLoopRun(run_config_from_dict(f450_map_study(own_map, "tiny.pt")), tmp_path, cores=1, fix_worker="process").run()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "interrupted" and r.status == "interrupted"
    # the exposure at 3 s is due at 3.25 s (its latency): the loop stopped before feeding the step to 3.25 s
    assert m["t_reached_s"] == pytest.approx(3.25, abs=1e-6)
    est = np.load(tmp_path / "estimates.npy")
    assert len(est) == 33 and np.all(np.isfinite(est["fused_p_ned"]))  # 10 Hz rows 0 … 3.2 s: the step to 3.25 s not fed
    assert len(np.load(tmp_path / "flight" / "truth.npy")) >= 3.25 * 200
    assert (tmp_path / "fixes.jsonl").read_text() == ""
    with pytest.raises(ProcessLookupError):  # the worker was stopped and reaped
        os.kill(pids[0], 0)


def test_terrain_plan_lists_the_tiles_near_the_route_at_the_time_it_reaches_them():
    from types import SimpleNamespace

    from navfuse.fixworker import terrain_plan

    # 10 m/s north from (0, 0) for 50 s: the route covers north 0 … 500 m, sampled every ≤ 50 m (12 points,
    # 500 / 11 = 45.45 m apart, 4.545 s apart); tiles of 256 m, row i = north 256·i … 256·(i + 1), column j =
    # east 256·j … 256·(j + 1). Within 100 m of the route: rows floor(−100 / 256) = −1 … floor(600 / 256) = 2,
    # columns −1 … 0. Rows −1 and 0 from the first sample (t = 0); row 1 (from 256 m) once a sample is north
    # of 156 m: the 5th, 181.8 m, t = 18.18 s; row 2 (from 512 m) north of 412 m: the 11th, 454.5 m, t = 45.45 s.
    route = SimpleNamespace(start_ne_m=(0.0, 0.0), waypoints_ne_m=[(2000.0, 0.0)], speed_mps=10.0, loop=False)
    scenario = SimpleNamespace(route=route, duration_s=50.0)
    world = SimpleNamespace(config=SimpleNamespace(tile_size_m=256.0))
    plan = terrain_plan(None, scenario, world, 0.0, 100.0)
    assert {(ti, tj) for _, ti, tj in plan} == {(i, j) for i in range(-1, 3) for j in (-1, 0)}
    first = {(ti, tj): t for t, ti, tj in plan}
    assert first[(-1, -1)] == first[(0, 0)] == 0.0
    assert first[(1, -1)] == pytest.approx(4 * 50.0 / 11) and first[(1, 0)] == pytest.approx(4 * 50.0 / 11)
    assert first[(2, -1)] == pytest.approx(10 * 50.0 / 11)
    assert [t for t, _, _ in plan] == sorted(t for t, _, _ in plan)


def test_terrain_worker_removes_its_tiles_when_the_loop_is_killed(tmp_path):
    """A loop killed with SIGKILL never calls ``close``: the kernel closes its end of the socket,
    and the terrain worker, seeing it closed, removes the tile folder itself."""
    import time

    from navfuse.closed_loop import run_config_from_dict
    from navfuse.fixworker import _spawn

    folder = tmp_path / "navfuse-terrain-x"
    folder.mkdir()
    (folder / "0_0_drone.npz").write_bytes(b"tile")
    plan = [(1.0e6, 0, 0)]  # far ahead of the loop's time: the worker only listens
    proc, conn = _spawn("terrain", (run_config_from_dict({"duration_s": 120.0}), str(folder), plan, "drone"),
                        {"OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"})
    try:
        conn.close()  # what the kernel does for a killed loop
        proc.wait(timeout=60)
        for _ in range(50):
            if not folder.exists():
                break
            time.sleep(0.1)
        assert not folder.exists()
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_terrain_store_is_one_folder_per_world_and_none_when_switched_off(tmp_path, monkeypatch):
    from navfuse.closed_loop import load_run_scenario, run_config_from_dict, terrain_store

    def store(world_seed: int, **extra):
        cfg = run_config_from_dict({"duration_s": 120.0, "world": {"source": "procedural", "seed": world_seed, **extra},
                                    "fix_source": {"kind": "cvgl", "cvgl": {"cache_dir": str(tmp_path)}}})
        return terrain_store(cfg, load_run_scenario(cfg))

    a, b = store(0), store(1)
    assert a is not None and a.parent == tmp_path and a.name.startswith("terrain-")
    assert store(0) == a and b != a  # the same world, the same folder; another seed, another
    monkeypatch.setenv("NAVFUSE_TERRAIN_CACHE_MB", "0")
    assert store(0) is None


def test_trim_terrain_cache_removes_the_oldest_tiles_until_under_the_limit(tmp_path):
    from navfuse.closed_loop import trim_terrain_cache

    sizes = {"terrain-a/tile_0_0_drone.npz": (300_000, 100), "terrain-a/tile_0_1_drone.npz": (300_000, 300),
             "terrain-b/tile_5_5_drone.npz": (300_000, 200), "terrain-b/tile_5_6_drone.npz": (300_000, 400)}
    for name, (size, mtime) in sizes.items():
        f = tmp_path / name
        f.parent.mkdir(exist_ok=True)
        f.write_bytes(b"\0" * size)
        os.utime(f, (mtime, mtime))
    (tmp_path / "gallery-x.npz").write_bytes(b"\0" * 900_000)  # not a tile: never removed
    assert trim_terrain_cache(tmp_path, limit_mb=0.65) == 2  # 1.2 MB of tiles → 0.6 MB: the two oldest go
    left = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*.npz"))
    assert left == ["gallery-x.npz", "terrain-a/tile_0_1_drone.npz", "terrain-b/tile_5_6_drone.npz"]


def test_terrain_worker_keeps_a_lasting_folder_and_does_not_make_its_tiles_again(tmp_path):
    """A tile an earlier run stored is left as it is (not generated again); the missing one is made;
    and the loop going away leaves a lasting folder (``keep``) in place."""
    import time

    from navfuse.closed_loop import run_config_from_dict
    from navfuse.fixworker import _spawn

    folder = tmp_path / "terrain-x"
    folder.mkdir()
    earlier = folder / "tile_0_0_drone.npz"
    earlier.write_bytes(b"an earlier run's tile")
    plan = [(0.0, 0, 0), (0.0, 0, 1)]
    proc, conn = _spawn("terrain", (run_config_from_dict({"duration_s": 120.0}), str(folder), plan, "drone", True),
                        {"OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"})
    try:
        made = folder / "tile_0_1_drone.npz"
        for _ in range(600):
            if made.is_file():
                break
            time.sleep(0.1)
        assert made.is_file()
        with np.load(made) as z:
            assert z["rgb"].shape == (512, 512, 3)
        assert earlier.read_bytes() == b"an earlier run's tile"
        conn.close()  # the loop went away
        proc.wait(timeout=60)
        assert proc.returncode == 0 and earlier.is_file() and made.is_file()
    finally:
        if proc.poll() is None:
            proc.kill()
