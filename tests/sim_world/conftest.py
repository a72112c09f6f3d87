import numpy as np
import pytest

from navfuse.records import GeoOrigin

HELSINKI = GeoOrigin(60.1699, 24.9384, 0.0)


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    torch.set_num_threads(1)


@pytest.fixture
def origin():
    return HELSINKI


@pytest.fixture
def make_tower_world():
    return tower_world


def tower_world(origin, size_m=400.0, gsd=0.5, tower_half_m=20.0, tower_h_m=60.0):
    """A flat grey plane with one square tower (walls orange) at the origin."""
    from sim.world.array_source import ArraySource
    from sim.world.georef import GroundWindow

    win = GroundWindow.centred(origin, 0.0, 0.0, size_m, gsd)
    north, east = win.pixel_grid_ne()
    tower = (np.abs(north) < tower_half_m) & (np.abs(east) < tower_half_m)
    rgb = np.full((win.height, win.width, 3), 120, np.uint8)
    rgb[tower] = (200, 200, 200)
    dsm = np.where(tower, tower_h_m, 0.0).astype(np.float32)
    facade = np.zeros_like(rgb)
    facade[tower] = (220, 120, 40)
    return ArraySource(win, rgb, dsm, facade, name="tower")
