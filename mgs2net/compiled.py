"""A checkpoint's descriptor pass kept as a TorchScript trace, loaded later with torch alone.

The CVGL fix source runs the model's forward pass through a TorchScript trace made at the
first frame and kept only when it gives the eager pass's descriptor bit for bit
(:meth:`mgs2net.localize.FrameLocalizer._forward`). Building the eager model needs timm (and
through it torchvision): ≈ 2.5–3 s of a fix worker's start-up on 2 cores, plus ≈ 0.5 s to
trace. :func:`store_descriptor` writes that verified trace beside the gallery and map caches,
with everything a fix source reads from the checkpoint — the fingerprint its gallery and
calibrations are keyed by, the model configuration, the checkpoint's calibration and data
settings — and the first frame's inputs and eager descriptor. :func:`load_descriptor` gives a
:class:`StoredDescriptor` back only when the trace, run on those inputs, reproduces that
descriptor to the bit (three runs: the profiling executor re-plans during its first ones), so
a later run's fixes are the eager model's; anything else (another torch, another thread count,
another CPU that rounds differently, a damaged file) gives None and the caller loads the
checkpoint as before.

The key: the checkpoint file (resolved path, size, modification time), torch's version, the
intra-op thread count, the format, and the source of ``mgs2net/model/*.py`` and of this module.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: bumps the stored folders when their layout changes
FORMAT = 1
#: descriptor folders kept in one cache folder (≈ 25 MB each for the shipped model): the most recently loaded
KEEP = 4


@dataclass
class StoredDescriptor:
    """The descriptor pass of a checkpoint without the model's Python modules: what
    :class:`~mgs2net.localize.FrameLocalizer` needs of a model (``config``, the descriptor)
    and what :func:`mgs2net.index.model_fingerprint` returns for it (``stored_fingerprint``)."""

    config: Any  # mgs2net.model.presets.ModelConfig
    stored_fingerprint: str
    trace: Any  # torch.jit.ScriptModule: (image[, depth]) -> descriptor [B, D]
    image_shape: tuple
    depth_shape: tuple | None
    folder: Path
    training: bool = False

    def descriptor(self, image, depth=None):
        """``[B, D]`` descriptors of images shaped as the trace's (the shape it was traced for)."""
        if tuple(image.shape) != self.image_shape or (None if depth is None else tuple(depth.shape)) != self.depth_shape:
            raise ValueError(f"stored descriptor {self.folder.name} was traced for image {self.image_shape} / depth "
                             f"{self.depth_shape}, got {tuple(image.shape)} / {None if depth is None else tuple(depth.shape)}")
        return self.trace(image) if depth is None else self.trace(image, depth)


def checkpoint_path(spec: str) -> Path:
    """The checkpoint file a model spec (``"shipped"`` or a path) names."""
    if spec == "shipped":
        from mgs2net.shipped import SHIPPED_CHECKPOINT

        return SHIPPED_CHECKPOINT
    return Path(spec)


def descriptor_key(checkpoint: str | Path) -> str:
    """Key of a checkpoint's stored descriptor under this torch and thread count (see module doc)."""
    import torch

    path = Path(checkpoint)
    st = path.stat()
    h = hashlib.sha256(f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{FORMAT}|{torch.__version__}|"
                       f"{torch.get_num_threads()}".encode())
    for src in sorted((Path(__file__).parent / "model").glob("*.py")) + [Path(__file__)]:
        h.update(src.name.encode())
        h.update(src.read_bytes())
    return h.hexdigest()[:20]


def store_descriptor(cache_dir: str | Path, checkpoint: str | Path, traced, image, depth, eager, *, fingerprint: str,
                     config, calibration=None, data=None) -> Path | None:
    """Keep a verified trace (``eager``: the eager descriptor of ``image``/``depth``, which the
    trace reproduced) for later loads; the folder, or None when it could not be written (a full
    disk, or no checkpoint file to key it by: nothing depends on it). Written through a temporary
    folder renamed into place, so a concurrent load sees all of it or none."""
    import torch

    if not Path(checkpoint).is_file():
        return None
    folder = Path(cache_dir) / f"descriptor-{descriptor_key(checkpoint)}"
    if (folder / "meta.json").is_file():
        return folder
    tmp = folder.with_name(f"{folder.name}.part-{os.getpid()}")
    try:
        tmp.mkdir(parents=True, exist_ok=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch.jit.save's pointer to torch.export
            torch.jit.save(traced, str(tmp / "trace.pt"))
        torch.save({"image": image.detach().clone(), "depth": None if depth is None else depth.detach().clone(),
                    "descriptor": eager.detach().clone()}, tmp / "reference.pt")
        (tmp / "meta.json").write_text(json.dumps({
            "format": FORMAT, "checkpoint": str(Path(checkpoint).resolve()), "fingerprint": fingerprint,
            "model_config": json.loads(config.model_dump_json()),
            "calibration": None if calibration is None else calibration.to_dict(),
            "data_settings": None if data is None else data.to_dict(),
            "torch": torch.__version__, "threads": torch.get_num_threads(),
            "image_shape": list(image.shape), "depth_shape": None if depth is None else list(depth.shape)}, indent=1))
        os.rename(tmp, folder)
    except OSError:  # another process put it there first, or the disk is full
        shutil.rmtree(tmp, ignore_errors=True)
        return folder if (folder / "meta.json").is_file() else None
    trim_cache_folders(folder.parent, "descriptor-*", "meta.json", KEEP)
    return folder


def load_descriptor(cache_dir: str | Path, checkpoint: str | Path):
    """``(StoredDescriptor, calibration or None, DataSettings)`` of ``checkpoint`` from
    ``cache_dir``, or None: none stored for this key, or the stored trace does not reproduce its
    reference descriptor to the bit here (see module doc)."""
    import torch

    path = Path(checkpoint)
    if not path.is_file():
        return None
    folder = Path(cache_dir) / f"descriptor-{descriptor_key(path)}"
    if not (folder / "meta.json").is_file():
        return None
    try:
        from mgs2net.calibration import ConfidenceCalibration
        from mgs2net.model.presets import ModelConfig
        from mgs2net.shipped import DataSettings

        meta = json.loads((folder / "meta.json").read_text())
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch.jit.load's pointer to torch.export
            trace = torch.jit.load(str(folder / "trace.pt"), map_location="cpu")
        ref = torch.load(folder / "reference.pt", map_location="cpu", weights_only=True)
        trace.eval()
        with torch.inference_mode():
            for _ in range(3):
                got = trace(ref["image"]) if ref["depth"] is None else trace(ref["image"], ref["depth"])
                if not torch.equal(got, ref["descriptor"]):
                    return None
        config = ModelConfig.model_validate(meta["model_config"])
        cal = meta.get("calibration")
        calibration = ConfidenceCalibration.from_dict(cal, f"{folder} calibration") if cal else None
        d = meta.get("data_settings")
        data = DataSettings.from_dict(d, f"{folder}") if d else DataSettings(image_size=config.img_size_test)
        stored = StoredDescriptor(config, str(meta["fingerprint"]), trace, tuple(meta["image_shape"]),
                                  None if meta["depth_shape"] is None else tuple(meta["depth_shape"]), folder)
    except Exception:  # noqa: BLE001  (a damaged or foreign folder: the checkpoint is loaded instead)
        return None
    os.utime(folder / "meta.json")  # most recently used: the last to be trimmed
    return stored, calibration, data


def trim_cache_folders(root: Path, pattern: str, marker: str, keep: int) -> None:
    """Remove all but the ``keep`` most recently used folders ``root/pattern`` (by the
    modification time of their ``marker`` file, which a load touches); part folders being written
    by another process are left alone."""
    folders = []
    for folder in Path(root).glob(pattern):
        if ".part-" in folder.name:
            continue
        try:
            folders.append(((folder / marker).stat().st_mtime, folder.name, folder))
        except OSError:  # one being removed
            continue
    for _, _, folder in sorted(folders, reverse=True)[keep:]:
        shutil.rmtree(folder, ignore_errors=True)
