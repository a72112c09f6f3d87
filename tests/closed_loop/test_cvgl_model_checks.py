"""A study's CVGL model is checked before anything slow is built.

A model trained on raw oblique frames cannot read the rectified views the CVGL source feeds it.
The study must stop with an error naming the model and its query protocol *before* the gallery
along the route is rendered and described (minutes on a large map), and leave nothing in the
gallery cache.
"""

from __future__ import annotations

import pytest

from sim.world import example_map as em


def test_a_raw_query_model_stops_the_study_before_the_gallery_is_built(tmp_path, save_tiny_cvgl_model, f450_map_study):
    from navfuse.closed_loop import build_cvgl_source, load_run_scenario, make_world, run_config_from_dict

    em.write_geotiffs(tmp_path, gsd_m=1.0)
    save_tiny_cvgl_model(tmp_path / "raw.pt", query="raw")
    cfg = run_config_from_dict(f450_map_study(tmp_path, "raw.pt"))
    scenario = load_run_scenario(cfg)
    world = make_world(cfg, scenario)
    with pytest.raises(ValueError, match=r"raw\.pt' was trained on 'raw' queries; the CVGL source feeds rectified views"):
        build_cvgl_source(cfg, scenario, world)
    cache = tmp_path / "cache"
    assert not cache.exists() or not any(cache.iterdir())
