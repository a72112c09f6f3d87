"""`navfuse run` over a user's own map: a GeoTIFF orthophoto with a DSM and a no-data
quarter (``sim.world.example_map``, 600 × 900 m in UTM 34 S, Cape Town), CVGL fixes
from a tiny (MGS)²-Net, a flight from covered ground into the hole.

Expected values come from the map's construction (its UTM corners and the hole's
rectangle) and hand geometry, converted with rasterio — not from the tile sources:

- the flight's origin is the map's centre: the centre of the largest circle inside the
  L-shaped cover, tangent to the west and south edges and to the hole's corner
  (300 m, 450 m from the south-west corner): (300 − r)² + (450 − r)² = r² → r = 230.4 m;
- a frame over the hole is the camera's nadir square of side 2·h·tan(hfov/2); its
  no-data share is counted on the hole's rectangle.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim.world import example_map as em

GSD = 1.0
ALT = 100.0
HFOV = 60.0
FOOTPRINT_M = 2 * ALT * math.tan(math.radians(HFOV / 2))  # 115.5 m
R_INSCRIBED = (1500.0 - math.sqrt(1500.0**2 - 4 * 292500.0)) / 2  # 230.4 m, see module doc


def _utm(lat, lon):
    from rasterio.warp import transform

    x, y = transform("EPSG:4326", em.CRS, list(np.ravel(lon)), list(np.ravel(lat)))
    return np.asarray(x), np.asarray(y)


def _from_sw_corner(x, y):
    """(east, north) m of UTM points from the map's south-west corner."""
    return np.asarray(x) - em.NW_CORNER_XY[0], np.asarray(y) - (em.NW_CORNER_XY[1] - em.SIZE_EN_M[1])


def _hole_share(origin, north, east, size_m=FOOTPRINT_M, n=40):
    """Share of the local north-up square (side ``size_m``, centred on north/east) that is
    off the map or in the hole, by the map's construction."""
    g = (np.arange(n) + 0.5) / n * size_m - size_m / 2
    nn, ee = np.meshgrid(north + g, east + g)
    lat, lon, _ = origin.to_geodetic(np.stack([nn.ravel(), ee.ravel(), np.zeros(nn.size)], axis=-1))
    e, s = _from_sw_corner(*_utm(lat, lon))
    w, h = em.SIZE_EN_M
    inside = (e >= 0) & (e <= w) & (s >= 0) & (s <= h)
    hole = (e >= w / 2) & (s >= h / 2)
    return float(1.0 - (inside & ~hole).mean())


def _local_of(origin, east_from_sw, north_from_sw):
    from rasterio.warp import transform

    x = em.NW_CORNER_XY[0] + east_from_sw
    y = em.NW_CORNER_XY[1] - em.SIZE_EN_M[1] + north_from_sw
    lon, lat = transform(em.CRS, "EPSG:4326", [x], [y])
    p = origin.to_ned(np.array(lat), np.array(lon), np.zeros(1))
    return float(p[0, 0]), float(p[0, 1])


def _study(root, **world):
    # an F450 at 100 m AGL, 2 m above the scenario's (Helsinki) origin's rows: the study's map moves
    # it to Cape Town. North 350 m from the map's centre is 580 m from the south edge: the latitude
    # of the hole (450–900 m). It starts over covered ground 100 m west of the centre and flies east
    # into the hole (whose west edge is 70 m east of the centre).
    return {
        "scenario": {"duration_s": 24.0, "seed": 3, "origin": {"lat_deg": 60.17, "lon_deg": 24.94}, "airframe": "F450",
                     "route": {"start_ne_m": [350.0, -100.0], "waypoints_ne_m": [[350.0, 330.0]], "altitude_agl_m": ALT,
                               "speed_mps": 12.0, "loop": False}},
        "world": {"source": "geotiff", "path": str(root / "ortho.tif"), "dsm": str(root / "dsm.tif"), **world},
        "camera": {"rate_hz": 1.0, "width": 128, "height": 128, "hfov_deg": HFOV},
        "gnss_denied": [[3.0, None]],
        "fix_source": {"kind": "cvgl", "cvgl": {"model": str(root / "tiny.pt"), "cache_dir": str(root / "cache"),
                                                "gallery_margin_m": 120.0}},
        "report": {"html": False},
    }


@pytest.fixture(scope="module")
def own_map(tmp_path_factory, save_tiny_cvgl_model):
    root = tmp_path_factory.mktemp("own_map_run")
    em.write_geotiffs(root, gsd_m=GSD)
    # 100 m tiles (the gallery takes the model's): smaller than the localizer's 128 m registered square
    save_tiny_cvgl_model(root / "tiny.pt")
    return root


@pytest.fixture(scope="module")
def run(own_map):
    """The run folder of ``navfuse run`` on the study (the CLI, in this process)."""
    import yaml

    from navfuse.cli import main

    (own_map / "study.yaml").write_text(yaml.safe_dump(_study(own_map)))
    out = own_map / "run"
    try:
        main(["run", str(own_map / "study.yaml"), "--out", str(out), "--cores", "1", "--no-progress"])
    except SystemExit as exit_:  # main() exits only on an error
        pytest.fail(f"navfuse run exited with {exit_.code}")
    return out


def test_navfuse_run_writes_the_run_folder(run):
    for name in ("metrics.json", "estimates.npy", "fixes.jsonl", "aid_log.csv", "config.json", "ground_track.png",
                 "errors.png", "flight/truth.npy", "flight/metadata.json"):
        assert (run / name).is_file(), name
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["status"] == "complete" and metrics["fix_source"] == "cvgl"
    assert metrics["fixes"]["exposures"] == 21  # 1 Hz from 3 s to 23 s


def test_the_flight_is_anchored_at_the_maps_centre(run):
    origin = json.loads((run / "flight" / "metadata.json").read_text())["origin"]
    e, n = _from_sw_corner(*_utm(origin["lat_deg"], origin["lon_deg"]))
    assert abs(e - R_INSCRIBED) < 8.0 and abs(n - R_INSCRIBED) < 8.0  # coarse coverage grid: 3.6 m cells
    assert 35.0 <= origin["h_m"] <= 37.5  # the DSM's ground (35 m + 2·sin(east/200 m)), not the scenario's 0 m


def test_no_fix_comes_from_a_hole_and_frames_over_it_say_why(run):
    from navfuse.closed_loop import read_fix_log
    from navfuse.records import GeoOrigin

    o = json.loads((run / "flight" / "metadata.json").read_text())["origin"]
    origin = GeoOrigin(o["lat_deg"], o["lon_deg"], o["h_m"])
    truth = np.load(run / "flight" / "truth.npy")
    lines = read_fix_log(run / "fixes.jsonl")
    shares = []
    for line in lines:
        p = truth["p_ned"][np.searchsorted(truth["t"], line["t"] - 1e-9)]
        shares.append(_hole_share(origin, p[0], p[1]))
        if "t_arrival" in line:  # a fix was made: the frame saw mostly map ground
            assert shares[-1] <= 0.5, (line["t"], shares[-1])
        if shares[-1] >= 0.6:
            assert line["reason"] == "outside_coverage" and not line["accepted"], (line["t"], line["reason"])
    shares = np.array(shares)
    fixed = np.array([bool(x.get("accepted")) for x in lines])
    # fixes on the covered ground, within metres of the truth
    assert fixed.sum() >= 5 and max(x["truth_error_m"] for x in lines if x.get("accepted")) < 3.0
    assert (shares >= 0.6).sum() >= 4  # the flight did reach the hole
    recorded = [x["details"]["nodata_fraction"] for x in lines if "nodata_fraction" in x["details"]]
    assert recorded and max(recorded) > 0.9  # the frame's own no-data share is in the log


def test_a_route_off_the_map_is_named(own_map):
    from navfuse.closed_loop import RunConfigError, run_config_from_dict

    study = _study(own_map)
    study["scenario"]["route"]["waypoints_ne_m"] = [[350.0, 330.0], [900.0, 0.0]]  # the map ends 670 m north
    with pytest.raises(RunConfigError, match=r"scenario\.route\.waypoints_ne_m\[1\] = \(900, 0\) m lies outside the geotiff map"):
        run_config_from_dict(study, source="study.yaml")


def test_world_lat_lon_anchor_the_flight_instead_of_the_centre(own_map):
    from navfuse.closed_loop import RunConfig, load_run_scenario

    cfg = RunConfig.model_validate(_study(own_map, lat=-33.928, lon=18.421))
    o = load_run_scenario(cfg).origin
    assert (o.lat_deg, o.lon_deg) == (-33.928, 18.421) and 35.0 <= o.ground_elevation_m <= 37.5


def test_cvgl_source_gives_no_fix_for_a_frame_mostly_off_the_coverage(run, own_map):
    """Through the fix source: a nadir frame centred on the hole's west edge sees half hole;
    ``max_nodata_fraction`` decides whether it is refused as ``outside_coverage``."""
    from mgs2net.localize import LocalizerConfig
    from navfuse.closed_loop import load_run_config, make_world
    from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig
    from navfuse.records import TRUTH_DTYPE, NavEstimate

    cfg = load_run_config(own_map / "study.yaml")
    world = make_world(cfg, None)
    cache = own_map / "cache"
    gallery, geomap = next(cache.glob("gallery-*.npz")), next(cache.glob("map-*.npz"))
    n, e = _local_of(world.origin, 300.0, 700.0)  # on the hole's west edge, 250 m below the map's north edge
    assert abs(_hole_share(world.origin, n, e) - 0.5) < 0.02

    truth = np.zeros((), TRUTH_DTYPE)
    truth["t"], truth["p_ned"], truth["q_nb"] = 5.0, (n, e, -ALT), (1.0, 0.0, 0.0, 0.0)
    cov = np.diag([25.0, 25.0, 4.0] + [0.25] * 3 + [1e-4] * 3 + [1e-6] * 6)
    estimate = NavEstimate(t=5.0, origin=world.origin, p_ned=truth["p_ned"] + np.array([3.0, -2.0, 1.0]), v_ned=np.zeros(3),
                           q_nb=truth["q_nb"].copy(), b_a=np.zeros(3), b_g=np.zeros(3), cov=cov)

    def observe(max_nodata):
        c = CvglSourceConfig(model=str(own_map / "tiny.pt"), gallery=str(gallery), map=str(geomap), max_nodata_fraction=max_nodata,
                             camera=cfg.camera.camera_config(), localizer=LocalizerConfig(min_valid_fraction=0.3))
        return CvglFixSource.from_config(c, world).observe(5.0, truth, estimate, world.origin)

    strict = observe(0.4)
    assert strict.fix is None and strict.reason == "outside_coverage"
    assert abs(strict.details["nodata_fraction"] - 0.5) < 0.05
    lenient = observe(0.6)
    assert lenient.reason != "outside_coverage" and "nodata_fraction" not in lenient.details
