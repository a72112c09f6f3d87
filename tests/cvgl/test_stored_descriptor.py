"""The model's verified descriptor trace kept beside the caches (`mgs2net.compiled`): a later
fix source loads it with torch alone and gives the eager model's fixes to the bit; a trace
that does not reproduce its reference descriptor, or one of another checkpoint file, is never used."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.cvgl.conftest import AREA_CENTRE_NE
from tests.cvgl.test_fixsource import _estimate, _truth

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def checkpoint(tiny_model, tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    _save(path, tiny_model)
    return path


def _save(path, model) -> None:
    from mgs2net.model.net import save_checkpoint
    from mgs2net.shipped import DataSettings

    data = DataSettings(image_size=model.config.img_size_test, query="rectified")  # what the fix source feeds
    save_checkpoint(path, model, extra={"data_settings": data.to_dict()})


def _config(area, checkpoint, cache):
    from mgs2net.localize import LocalizerConfig
    from navfuse.fixsources.cvgl import CvglSourceConfig

    return CvglSourceConfig(model=str(checkpoint), gallery=str(next(area["cache"].glob("gallery-*.npz"))),
                            map=str(next(area["cache"].glob("map-*.npz"))), localizer=LocalizerConfig(min_sharpness=0.0),
                            error_correlation_m=0.0, descriptor_cache_dir=None if cache is None else str(cache))


def _fix(source, city, north_off=20.0, east_off=-30.0):
    n, e = AREA_CENTRE_NE
    truth = _truth(n + north_off, e + east_off, 180.0)
    out = source.observe(5.0, truth, _estimate(truth, city.origin), city.origin)
    assert out.reason == "", out.details
    return out


def _same_fix(a, b) -> None:
    assert a.fix.ground_point.lat_deg == b.fix.ground_point.lat_deg
    assert a.fix.ground_point.lon_deg == b.fix.ground_point.lon_deg
    assert np.array_equal(a.fix.ground_point.cov_ne_m2, b.fix.ground_point.cov_ne_m2)
    assert a.fix.yaw_rad == b.fix.yaw_rad and a.fix.confidence == b.fix.confidence
    assert a.details["similarities"] == b.details["similarities"]


def test_a_later_source_runs_the_stored_trace_and_gives_the_same_fixes(area, city, checkpoint, tmp_path):
    from mgs2net.compiled import StoredDescriptor
    from mgs2net.index import model_fingerprint
    from mgs2net.model.net import MGS2Net
    from navfuse.fixsources.cvgl import CvglFixSource

    plain = CvglFixSource.from_config(_config(area, checkpoint, None), city)
    first = CvglFixSource.from_config(_config(area, checkpoint, tmp_path), city)
    assert isinstance(first.localizer.model, MGS2Net)  # nothing stored yet: the checkpoint
    fixes = {"plain": [_fix(plain, city)], "first": [_fix(first, city)]}
    (folder,) = tmp_path.glob("descriptor-*")  # the first frame's verified trace, kept
    assert sorted(p.name for p in folder.iterdir()) == ["meta.json", "reference.pt", "trace.pt"]
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["fingerprint"] == model_fingerprint(plain.localizer.model) and meta["threads"] == torch.get_num_threads()

    later = CvglFixSource.from_config(_config(area, checkpoint, tmp_path), city)
    assert isinstance(later.localizer.model, StoredDescriptor)
    assert model_fingerprint(later.localizer.model) == meta["fingerprint"]
    fixes["later"] = [_fix(later, city)]
    for src, name in ((plain, "plain"), (first, "first"), (later, "later")):
        fixes[name].append(_fix(src, city, 55.0, 10.0))  # a second frame: the trace beyond its reference input
    for name in ("first", "later"):
        for a, b in zip(fixes["plain"], fixes[name]):
            _same_fix(a, b)
    assert fixes["later"][0].details["similarities"] != fixes["later"][1].details["similarities"]  # two views


def test_the_stored_trace_loads_without_timm(area, city, checkpoint, tmp_path):
    from navfuse.fixsources.cvgl import CvglFixSource

    cfg = _config(area, checkpoint, tmp_path)
    _fix(CvglFixSource.from_config(cfg, city), city)  # stores the trace
    script = (
        "import json, sys, torch\n"
        f"torch.set_num_threads({torch.get_num_threads()})\n"
        "from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig\n"
        "from sim.world.sources import make_source\n"
        "src = CvglFixSource.from_config(CvglSourceConfig.model_validate_json(sys.argv[1]), make_source('procedural', seed=0))\n"
        "print(json.dumps([type(src.localizer.model).__name__, 'timm' in sys.modules, 'torchvision' in sys.modules]))\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", script, cfg.model_dump_json()], env=env, capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert json.loads(out.strip().splitlines()[-1]) == ["StoredDescriptor", False, False]


def test_a_trace_that_misses_its_reference_is_not_used(area, city, checkpoint, tmp_path):
    from mgs2net.compiled import load_descriptor
    from mgs2net.model.net import MGS2Net
    from navfuse.fixsources.cvgl import CvglFixSource

    cfg = _config(area, checkpoint, tmp_path)
    _fix(CvglFixSource.from_config(cfg, city), city)
    assert load_descriptor(tmp_path, checkpoint) is not None
    (folder,) = tmp_path.glob("descriptor-*")
    ref = torch.load(folder / "reference.pt", weights_only=True)
    d = ref["descriptor"].clone()
    d.view(-1)[0] = torch.nextafter(d.view(-1)[0], torch.tensor(2.0))  # one ulp off
    torch.save({**ref, "descriptor": d}, folder / "reference.pt")
    assert load_descriptor(tmp_path, checkpoint) is None
    source = CvglFixSource.from_config(cfg, city)
    assert isinstance(source.localizer.model, MGS2Net)  # the checkpoint instead
    (folder / "trace.pt").write_bytes(b"not a trace")  # a damaged file: the same
    assert load_descriptor(tmp_path, checkpoint) is None


def test_another_checkpoint_file_or_thread_count_has_its_own_key(tiny_model, checkpoint, tmp_path):
    from mgs2net.compiled import descriptor_key

    key = descriptor_key(checkpoint)
    assert descriptor_key(checkpoint) == key
    other = tmp_path / "tiny.pt"
    _save(other, tiny_model)  # the same weights in another file
    assert descriptor_key(other) != key
    os.utime(other, ns=(os.stat(other).st_atime_ns, os.stat(other).st_mtime_ns + 1_000_000))
    assert descriptor_key(other) != descriptor_key(checkpoint)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(threads + 1)
        assert descriptor_key(checkpoint) != key
    finally:
        torch.set_num_threads(threads)


def test_a_stored_descriptor_refuses_another_input_shape(area, city, checkpoint, tmp_path):
    from mgs2net.compiled import load_descriptor
    from navfuse.fixsources.cvgl import CvglFixSource

    _fix(CvglFixSource.from_config(_config(area, checkpoint, tmp_path), city), city)
    stored, _, _ = load_descriptor(tmp_path, checkpoint)
    image = torch.zeros(stored.image_shape)
    depth = None if stored.depth_shape is None else torch.zeros(stored.depth_shape)
    assert stored.descriptor(image, depth).shape[0] == stored.image_shape[0]
    with pytest.raises(ValueError, match="was traced for image"):
        stored.descriptor(torch.zeros((1, 3, 2 * stored.image_shape[2], 2 * stored.image_shape[3])), depth)


def test_only_the_most_recently_used_descriptor_folders_are_kept(tmp_path):
    from mgs2net.compiled import KEEP, trim_cache_folders

    for k in range(KEEP + 2):
        folder = tmp_path / f"descriptor-{k:02d}"
        folder.mkdir()
        (folder / "meta.json").write_text("{}")
        os.utime(folder / "meta.json", (1_000_000 + k, 1_000_000 + k))
    (tmp_path / "descriptor-99.part-1234").mkdir()  # another process writing one
    trim_cache_folders(tmp_path, "descriptor-*", "meta.json", KEEP)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"descriptor-{k:02d}" for k in range(2, KEEP + 2)] + [
        "descriptor-99.part-1234"]
