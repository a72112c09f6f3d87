"""The registration map's derived arrays (grey image, float32 DSM, coverage, orientation fields)
kept beside the caches and memory-mapped by later loads (`GeoMap.load(path, derived_dir)`): the
same arrays to the bit, the same fix to the bit, and a stale or damaged folder never used."""

from __future__ import annotations

import os

import numpy as np
import pytest

from tests.cvgl.conftest import AREA_CENTRE_NE
from tests.cvgl.test_fixsource import _estimate, _truth


def _map(seed: int = 0, size=(120, 160)):
    from mgs2net.localize import GeoMap
    from navfuse.records import GeoOrigin
    from sim.world.georef import GroundWindow

    rng = np.random.default_rng(seed)
    win = GroundWindow(GeoOrigin(60.17, 24.94, 10.0), 500.0, -300.0, 0.78, size[1], size[0])
    rgb = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
    dsm = rng.normal(5.0, 3.0, size).astype(np.float32)
    valid = rng.random(size) > 0.1
    return GeoMap(win, rgb, dsm, valid)


def _same(a, b) -> None:
    assert a.window == b.window
    for name in ("rgb", "grey", "dsm_m", "valid"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    for factor in (2, 4):
        assert np.array_equal(a.orientation(factor, 1.0), b.orientation(factor, 1.0))


def test_second_load_is_memory_mapped_and_gives_the_same_arrays(tmp_path):
    from mgs2net.localize import GeoMap

    path = _map().save(tmp_path / "map-a.npz")
    plain = GeoMap.load(path)
    first = GeoMap.load(path, tmp_path / "derived")
    first.orientation(4, 1.0)  # computed once, then kept with the other arrays
    (folder,) = (tmp_path / "derived").glob("geomap-*")
    assert sorted(p.name for p in folder.iterdir()) == ["dsm_m.npy", "grey.npy", "orientation-4-1.0.npy", "valid.npy",
                                                       "window.json"]
    second = GeoMap.load(path, tmp_path / "derived")
    for name in ("grey", "dsm_m", "valid"):
        arr = getattr(second, name)
        assert isinstance(arr.base, np.memmap) and not arr.flags.writeable, name
    assert isinstance(second.orientation(4, 1.0).base, np.memmap)
    _same(plain, second)
    _same(plain, first)
    assert plain.ground_height_m(450.0, -250.0) == second.ground_height_m(450.0, -250.0)
    crop_a, crop_b = plain.crop(480.0, -280.0, 40, 30, snap=4), second.crop(480.0, -280.0, 40, 30, snap=4)
    assert np.array_equal(crop_a[0], crop_b[0]) and np.array_equal(crop_a[1], crop_b[1]) and crop_a[2] == crop_b[2]


def test_a_changed_map_file_is_derived_again_not_read_from_the_old_folder(tmp_path):
    from mgs2net.localize import GeoMap

    path = _map(seed=0).save(tmp_path / "map.npz")
    GeoMap.load(path, tmp_path / "derived")
    st = path.stat()
    _map(seed=1).save(path)  # same name and size, new content
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    again = GeoMap.load(path, tmp_path / "derived")
    _same(GeoMap.load(path), again)
    assert len(list((tmp_path / "derived").glob("geomap-*"))) == 2


def test_a_damaged_folder_is_derived_again(tmp_path):
    from mgs2net.localize import GeoMap

    path = _map().save(tmp_path / "map.npz")
    GeoMap.load(path, tmp_path / "derived")
    (folder,) = (tmp_path / "derived").glob("geomap-*")
    grey = folder / "grey.npy"
    grey.write_bytes(grey.read_bytes()[: grey.stat().st_size // 2])  # a writer killed half-way
    _same(GeoMap.load(path), GeoMap.load(path, tmp_path / "derived"))
    assert isinstance(GeoMap.load(path, tmp_path / "derived").grey.base, np.memmap)  # and mapped again next time


def test_only_the_most_recently_loaded_folders_are_kept(tmp_path):
    from mgs2net.localize import GeoMap

    derived = tmp_path / "derived"
    paths = [_map(seed=i, size=(40, 50)).save(tmp_path / f"map-{i}.npz") for i in range(GeoMap.DERIVED_KEEP + 2)]
    for i, path in enumerate(paths):
        GeoMap.load(path, derived)
        os.utime(derived / f"geomap-{_key(path)}" / "window.json", (1000.0 + i, 1000.0 + i))  # loaded in this order
    GeoMap.load(paths[0], derived)  # re-derived (it was trimmed), now the most recent
    kept = {f.name for f in derived.glob("geomap-*")}
    assert len(kept) == GeoMap.DERIVED_KEEP
    assert {f"geomap-{_key(p)}" for p in [paths[0], *paths[-(GeoMap.DERIVED_KEEP - 1):]]} == kept


def _key(path):
    from mgs2net.localize import _derived_key

    return _derived_key(path)


def test_a_missing_map_is_a_clear_error(tmp_path):
    from mgs2net.localize import GeoMap

    with pytest.raises(ValueError, match="map-absent.npz"):
        GeoMap.load(tmp_path / "map-absent.npz", tmp_path / "derived")


def test_fix_with_the_memory_mapped_map_is_the_fix_with_the_loaded_one(area, city, tiny_model, tmp_path):
    from mgs2net.localize import LocalizerConfig
    from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig

    gallery = next(area["cache"].glob("gallery-*.npz"))
    geomap = next(area["cache"].glob("map-*.npz"))
    config = CvglSourceConfig(model="unused", gallery=str(gallery), map=str(geomap),
                              localizer=LocalizerConfig(min_sharpness=0.0))
    n, e = AREA_CENTRE_NE
    truth = _truth(n + 20.0, e - 30.0, 180.0)
    outcomes = []
    for map_cache in (None, tmp_path, tmp_path):  # loaded, derived and written, memory-mapped
        source = CvglFixSource.from_config(config.model_copy(update={"map_cache_dir": None if map_cache is None
                                                                     else str(map_cache)}), city, model=tiny_model)
        out = source.observe(5.0, truth, _estimate(truth, city.origin), city.origin)
        assert out.reason == "", out.details
        outcomes.append(out)
    assert isinstance(source.localizer.geomap.grey.base, np.memmap)
    for out in outcomes[1:]:
        assert out.fix.ground_point.lat_deg == outcomes[0].fix.ground_point.lat_deg
        assert out.fix.ground_point.lon_deg == outcomes[0].fix.ground_point.lon_deg
        assert np.array_equal(out.fix.ground_point.cov_ne_m2, outcomes[0].fix.ground_point.cov_ne_m2)
        assert out.fix.yaw_rad == outcomes[0].fix.yaw_rad and out.fix.confidence == outcomes[0].fix.confidence
