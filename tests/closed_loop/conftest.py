"""One pair of short flights (closed and open loop, same seed) shared by the closed-loop tests.

The post-denial fixes are deliberately biased 40 m east (σ 2 m, no outliers): a closed loop
that steers by the fused estimate must then fly ≈ 40 m west of the route, an open loop on it.
"""

from __future__ import annotations

import pytest

#: 42 s flight of the default c172x loop, GNSS denied from 10 s, 1 Hz parametric fixes biased 40 m east.
BIASED_STUDY = {
    "duration_s": 42.0, "seed": 4, "gnss_denied": [[10.0, None]],
    "fix_source": {"parametric": {"rate_hz": 1.0, "sigma_m": 2.0, "bias_ne_m": [0.0, 40.0], "outlier_probability": 0.0,
                                  "dropouts": [], "latency_s": 0.3}},
    "report": {"map_background": False},
}
FIX_BIAS_EAST_M = 40.0


@pytest.fixture(scope="session")
def biased_runs(tmp_path_factory):
    """{True: closed-loop RunResult, False: open-loop RunResult} of :data:`BIASED_STUDY` (no plots yet)."""
    from navfuse.closed_loop import run_config_from_dict, run_study_file

    out = {}
    for closed in (True, False):
        cfg = run_config_from_dict({**BIASED_STUDY, "closed_loop": closed})
        out[closed] = run_study_file(cfg, tmp_path_factory.mktemp(f"run_closed_{closed}"), report=False)
    return out


@pytest.fixture(scope="session")
def save_tiny_cvgl_model():
    """``save(path, query="rectified")``: an untrained ``tiny`` (MGS)²-Net checkpoint (seed 0) recording
    100 m tiles and the query protocol ``query`` (the CVGL source feeds rectified views)."""

    def save(path, query: str = "rectified") -> None:
        import torch

        from mgs2net.model.net import MGS2Net, save_checkpoint
        from mgs2net.model.presets import get_preset
        from mgs2net.shipped import DataSettings

        torch.set_num_threads(1)
        with torch.random.fork_rng():
            torch.manual_seed(0)
            model = MGS2Net(get_preset("tiny")[0]).eval()
        data = DataSettings(image_size=model.config.img_size_test, query=query, tile_size_m=100.0)
        save_checkpoint(path, model, {"data_settings": data.to_dict()})

    return save


@pytest.fixture(scope="session")
def f450_map_study():
    """``study(root, model, duration_s=8.0)``: the F450 at 100 m over the covered part of the GeoTIFF
    example map in ``root`` (``sim.world.example_map``), 128 px camera at 1 Hz, GNSS lost at 3 s, CVGL
    fixes from the checkpoint ``root / model``, no report."""

    def study(root, model: str, duration_s: float = 8.0) -> dict:
        return {
            "scenario": {"duration_s": duration_s, "seed": 3, "origin": {"lat_deg": 60.17, "lon_deg": 24.94},
                         "airframe": "F450",
                         "route": {"start_ne_m": [150.0, -100.0], "waypoints_ne_m": [[150.0, 60.0]],
                                   "altitude_agl_m": 100.0, "speed_mps": 12.0, "loop": False}},
            "world": {"source": "geotiff", "path": str(root / "ortho.tif"), "dsm": str(root / "dsm.tif")},
            "camera": {"rate_hz": 1.0, "width": 128, "height": 128, "hfov_deg": 60.0},
            "gnss_denied": [[3.0, None]],
            "fix_source": {"kind": "cvgl", "cvgl": {"model": str(root / model), "cache_dir": str(root / "cache"),
                                                    "gallery_margin_m": 120.0}},
            "report": {"plots": False, "html": False},
        }

    return study
