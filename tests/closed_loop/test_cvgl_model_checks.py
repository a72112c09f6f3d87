"""A study's CVGL model is checked before anything slow is built.

A model trained on raw oblique frames cannot read the rectified views the CVGL source feeds it.
The study must stop with an error naming the model and its query protocol *before* the gallery
along the route is rendered and described (minutes on a large map), and leave nothing in the
gallery cache.
"""

from __future__ import annotations

import pytest

from sim.world import example_map as em


def _study(root):
    return {
        "scenario": {"duration_s": 8.0, "seed": 3, "origin": {"lat_deg": 60.17, "lon_deg": 24.94}, "airframe": "F450",
                     "route": {"start_ne_m": [150.0, -100.0], "waypoints_ne_m": [[150.0, 60.0]], "altitude_agl_m": 100.0,
                               "speed_mps": 12.0, "loop": False}},
        "world": {"source": "geotiff", "path": str(root / "ortho.tif"), "dsm": str(root / "dsm.tif")},
        "camera": {"rate_hz": 1.0, "width": 128, "height": 128, "hfov_deg": 60.0},
        "gnss_denied": [[3.0, None]],
        "fix_source": {"kind": "cvgl", "cvgl": {"model": str(root / "raw.pt"), "cache_dir": str(root / "cache"),
                                                "gallery_margin_m": 120.0}},
        "report": {"plots": False, "html": False},
    }


def _tiny_checkpoint(path, query: str) -> None:
    import torch

    from mgs2net.model.net import MGS2Net, save_checkpoint
    from mgs2net.model.presets import get_preset
    from mgs2net.shipped import DataSettings

    with torch.random.fork_rng():
        torch.manual_seed(0)
        model = MGS2Net(get_preset("tiny")[0]).eval()
    data = DataSettings(image_size=model.config.img_size_test, query=query, tile_size_m=100.0)
    save_checkpoint(path, model, {"data_settings": data.to_dict()})


def test_a_raw_query_model_stops_the_study_before_the_gallery_is_built(tmp_path):
    from navfuse.closed_loop import build_cvgl_source, load_run_scenario, make_world, run_config_from_dict

    em.write_geotiffs(tmp_path, gsd_m=1.0)
    _tiny_checkpoint(tmp_path / "raw.pt", query="raw")
    cfg = run_config_from_dict(_study(tmp_path))
    scenario = load_run_scenario(cfg)
    world = make_world(cfg, scenario)
    with pytest.raises(ValueError, match=r"raw\.pt' was trained on 'raw' queries; the CVGL source feeds rectified views"):
        build_cvgl_source(cfg, scenario, world)
    cache = tmp_path / "cache"
    assert not cache.exists() or not any(cache.iterdir())
